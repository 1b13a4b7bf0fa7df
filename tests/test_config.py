import pytest

from glados.config import Config, ConfigError, load_config, preset


def test_presets_differ_where_they_should():
    cpu, paper = preset("cpu"), preset("paper")
    assert paper.bridge.m == 3 and paper.mcs.n_views == 8 and paper.inputs.scene_long_side == 512
    assert paper.mcs.start_step == 10 and paper.mcs.schedule_steps == 50
    assert paper.mcs.start_step * paper.mcs.fit_steps == 2560
    assert paper.expand.fit_steps == 256 and paper.refine.cycles == 5 and paper.refine.fit_steps == 300
    assert (paper.refine.noise_start, paper.refine.noise_end) == (0.20, 0.0005)
    assert cpu.inputs.scene_long_side < paper.inputs.scene_long_side
    assert cpu.inputs.working_long_side == paper.inputs.working_long_side == 512
    assert all(v == "classical" for v in cpu.priors.values())


def test_toml_then_overrides_then_priors(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('seed = 7\n[expand]\nmax_views = 3\n[priors]\ndepth = "onnx:/models/d.onnx"\n')
    cfg = load_config("cpu", toml, ["expand.max_views=5", "mcs.restart=true", "bridge.gap_fractions=[0.2, 0.4]"],
                      ["inpaint=diffusers:/models/sd"])
    assert cfg.seed == 7 and cfg.expand.max_views == 5 and cfg.mcs.restart is True
    assert cfg.bridge.gap_fractions == (0.2, 0.4)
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
