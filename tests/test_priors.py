import numpy as np
import pytest
import torch

from glados.settings.config import preset
from glados.settings.files import load_config
from glados.priors import PriorError, build_priors
from glados.priors.manager import ModelManager, offline


def test_classical_everywhere_by_default():
    priors = build_priors(preset("cpu"))
    assert type(priors.prompt).__name__ == "ClassicalPromptWriter"
    assert type(priors.judge).__name__ == "ClassicalJudge"
    assert priors.prompt is priors.prompt  # built once


@pytest.mark.parametrize("role,spec,fragment", [
    ("depth", "onnx:/nonexistent/depth.onnx", "/nonexistent/depth.onnx"),
    ("anchor", "diffusers:/nonexistent/sd-inpaint", "/nonexistent/sd-inpaint"),
    ("upscale", "spandrel", "needs a location"),
    ("inpaint", "telepathy", "unknown inpaint prior"),
])
def test_missing_or_unknown_models_fail_when_the_priors_are_built(role, spec, fragment):
    cfg = load_config("cpu", priors=[f"{role}={spec}"])
    with pytest.raises(PriorError) as err:
        build_priors(cfg)
    assert fragment in str(err.value)


def test_model_manager_loads_once_and_releases(monkeypatch):
    # the suite runs with HF_HUB_OFFLINE=1 (conftest): unset it, so that only the manager can set it
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    mgr = ModelManager(min_free_bytes=0)
    calls = []

    def loader():
        import os

        calls.append(os.environ.get("HF_HUB_OFFLINE"))
        return torch.nn.Linear(2, 2)

    m1 = mgr.get("tiny", loader)
    m2 = mgr.get("tiny", loader)
    assert m1 is m2 and calls == ["1"] and mgr.loads["tiny"] == 1
    assert "HF_HUB_OFFLINE" not in __import__("os").environ  # offline only while loading
    assert mgr.release("tiny") and mgr.resident() == []
    mgr.get("tiny", loader)
    assert mgr.loads["tiny"] == 2


def test_model_manager_evicts_least_recently_used_when_full():
    mgr = ModelManager(min_free_bytes=0, max_models=2)
    for k in ("a", "b"):
        mgr.get(k, lambda: object())
    mgr.get("a", lambda: object())  # a is now the most recent
    mgr.get("c", lambda: object())
    assert mgr.resident() == ["a", "c"]


def test_offline_restores_the_environment(monkeypatch):
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    import os

    with offline():
        assert os.environ["HF_HUB_OFFLINE"] == "1"
    assert "HF_HUB_OFFLINE" not in os.environ



def test_plain_sift_pointmaps_never_compute_affine_features(monkeypatch):
    from glados.priors.classical import pointmap as pm
    from helpers.images import textured

    calls = []
    monkeypatch.setattr(pm, "asift", lambda img: calls.append(img) or pm.sift(img))
    a, b = textured(96, 72, seed=301), textured(96, 72, seed=302)
    plain = pm.ClassicalPointmaps(affine_features=False).matches(a, b)
    assert plain[2]["features"] == "sift" and not calls
    pm.ClassicalPointmaps().matches(a, b)   # unrelated photos: plain SIFT fails, ASIFT is tried
    assert len(calls) == 2


def test_the_bridge_and_the_coarse_stage_describe_each_photo_once(monkeypatch):
    # the classical bridge matches A with B; the coarse stage's pointmaps match the same photos
    from glados.priors.classical import pointmap as pm
    from helpers.images import textured

    calls = []
    monkeypatch.setattr(pm, "sift", lambda img, *a, **k: calls.append(1) or pm.asift(img))
    priors = build_priors(preset("test"))
    a, b = textured(96, 72, seed=303), textured(96, 72, seed=304)
    priors.anchor.pointmaps.matches(a, b)
    first = len(calls)
    priors.pointmap.matches(a, b)
    assert first == 2 and len(calls) == first
    assert priors.anchor.pointmaps is not priors.pointmap  # the matches and depths stay each one's own
    # a pointmap backend of the caller's own lends the classical bridge nothing
    own = pm.ClassicalPointmaps()
    borrowed = build_priors(preset("test"), overrides={"pointmap": own}).anchor.pointmaps
    assert borrowed is not own and borrowed._features is not own._features


def _bundled_tour(long_side: int = 512):
    from glados.eval.bench_pipeline import default_tour
    from glados.io.images import load_image, resize_long_side

    return [resize_long_side(load_image(p).rgb, long_side) for p in default_tour(3)]


def test_a_pair_answers_the_same_whatever_scene_the_prior_saw_before():
    # the classical prior keeps each view's depth in the units of the first pair that made it
    # (within one scene every pair then agrees on its shape); a photo shared with an earlier
    # scene (the middle photo of a tour, a booth's example) must not carry that scene's depth
    from glados.geometry.panorama import default_K
    from glados.priors.classical.pointmap import ClassicalPointmaps

    a, mid, b = _bundled_tour()
    K = default_K(a.shape[1], a.shape[0], 0.8)  # one camera, as the coarse stage asks its pairs
    first = ClassicalPointmaps()
    fresh = first.pair(mid, b, K, K)
    assert fresh.info["model"] == "essential"  # a pair with a baseline: its depths are cached

    seen_before = ClassicalPointmaps().sharing_features_of(first)  # (ASIFT once: the test's time)
    seen_before.pair(a, mid, K, K)              # another scene made mid's depth first
    stale = seen_before.pair(mid, b, K, K)
    assert not np.array_equal(stale.pts_j, fresh.pts_j) or not np.array_equal(stale.pts_i, fresh.pts_i)
    seen_before.new_scene()
    again = seen_before.pair(mid, b, K, K)
    for name in ("pts_i", "pts_j", "conf_i", "conf_j"):
        assert np.array_equal(getattr(again, name), getattr(fresh, name)), name
