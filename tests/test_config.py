import pytest

import dataclasses

from glados.settings.config import Config, ConfigError, preset
from glados.settings.files import describe_settings, iter_settings, load_config


def test_presets_differ_where_they_should():
    cpu, paper = preset("cpu"), preset("paper")
    assert paper.bridge.m == 3 and paper.mcs.n_views == 8 and paper.inputs.scene_long_side == 512
    assert paper.mcs.start_step == 10 and paper.mcs.schedule_steps == 50
    assert paper.mcs.start_step * paper.mcs.fit_steps == 2560
    assert paper.expand.fit_steps == 256 and paper.refine.cycles == 5 and paper.refine.fit_steps == 300
    assert (paper.refine.noise_start, paper.refine.noise_end) == (0.20, 0.0005)
    assert cpu.inputs.working_long_side == paper.inputs.working_long_side == 512
    assert all(v == "classical" for v in cpu.priors.values())
    # the default builds what the paper builds, 512 px, each fit step on a 256-px crop
    fast, quality = preset("fast"), preset("quality")
    assert (fast.inputs.scene_long_side, cpu.inputs.scene_long_side, quality.inputs.scene_long_side) == (256, 512, 1024)
    assert cpu.inputs.scene_long_side == paper.inputs.scene_long_side and paper.fit.crop is None
    assert (fast.fit.crop, cpu.fit.crop) == (None, 256) and quality.inputs.working_long_side >= 1024
    assert cpu.coarse.fit_steps < fast.coarse.fit_steps  # fewer steps at four times the pixels


def test_toml_then_overrides_then_priors(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('seed = 7\n[expand]\nmax_views = 3\n[priors]\ndepth = "onnx:/models/d.onnx"\n')
    cfg = load_config("cpu", toml, ["expand.max_views=5", "mcs.restart=true",
                                    "prior_settings.anchor.gap_fractions=[0.2, 0.4]"],
                      ["inpaint=diffusers:/models/sd"])
    assert cfg.seed == 7 and cfg.expand.max_views == 5 and cfg.mcs.restart is True
    assert cfg.prior_settings.anchor.gap_fractions == (0.2, 0.4)
    assert cfg.priors["depth"] == "onnx:/models/d.onnx" and cfg.priors["inpaint"] == "diffusers:/models/sd"
    assert Config.from_dict(cfg.to_dict()).to_dict() == cfg.to_dict()


@pytest.mark.parametrize(
    "overrides,priors,fragment",
    [
        (["expand.nonsense=1"], [], "unknown setting"),
        (["expand.max_views=many"], [], "expected int"),
        (["nosuch.x=1"], [], "not a section"),
        (["novalue"], [], "key=value"),
        ([], ["telepathy=classical"], "unknown role"),
        ([], ["depth"], "role=backend"),
    ],
)
def test_bad_settings_are_refused_clearly(overrides, priors, fragment):
    with pytest.raises(ConfigError) as err:
        load_config("cpu", None, overrides, priors)
    assert fragment in str(err.value)


def test_unknown_preset():
    with pytest.raises(ConfigError):
        preset("turbo")


def test_every_setting_says_what_it_means():
    rows = list(iter_settings(preset("cpu")))
    keys = [k for k, _, _ in rows]
    assert "expand.max_views" in keys and "prior_settings.anchor.gap_fractions" in keys and "cover_alpha" in keys
    assert len(keys) == len(set(keys))
    missing = [k for k, _, meaning in rows if not meaning.strip()]
    assert not missing, f"settings without a meaning: {missing}"
    text = describe_settings("test")
    assert "inputs.scene_long_side" in text and " 64 " in text  # the test preset's value is listed


def test_a_session_written_with_old_setting_names_still_opens():
    old = preset("cpu").to_dict()
    old["coarse"]["cover_alpha"] = 0.7          # moved to the top level
    old["bridge"]["gap_fractions"] = [0.3]       # moved to prior_settings.anchor
    old["vlm"] = {"model": "x"}                  # moved to prior_settings.vlm
    cfg = Config.from_dict(old, strict=False)
    assert cfg.cover_alpha == 0.7 and dataclasses.asdict(cfg) == preset("cpu").to_dict()


def test_glados_help_settings_lists_them(capsys):
    from glados.cli import main

    with pytest.raises(SystemExit) as done:
        main(["--help-settings", "test"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "expand.max_views" in out and "verified matches a view needs" in out
