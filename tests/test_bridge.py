"""Stage 1: prompt writer, panoramic bridge, judge, and the stage in a session."""

import numpy as np
import pytest
import torch

from glados.settings.config import preset
from glados.geometry.matching import match, sift, verify
from glados.io.pixels import to_uint8
from glados.io.images import load_image, resize_long_side
from glados.pipeline import Pipeline
from glados.priors import build_priors
from glados.priors.classical.anchor import PanoramicBridge, compose_anchor, fov_layouts
from glados.priors.classical.judge import ClassicalJudge
from glados.priors.classical.prompt import ClassicalPromptWriter
from glados.geometry.panorama import default_K
from glados.sessions.store import SessionStore

from helpers.images import textured, write_pair

# indoor clutter, an indoor room, a facade and an overlapping pair: the kinds of pair the
# generator treats differently (the eval runs every scene)
SCENES = ["vggt_bedroom", "mipnerf360_kitchen", "strecha_fountain", "tnt_family"]


def _t(rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(rgb.astype(np.float32) / 255.0)


def broken_candidates(a: np.ndarray, b: np.ndarray, real: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    """A real candidate with its halves swapped, and a layout whose gap is noise."""
    w = real.shape[1]
    swapped = np.concatenate([real[:, w // 2:], real[:, : w // 2]], axis=1)
    img, hole, _ = compose_anchor(a, b, default_K(a.shape[1], a.shape[0], 0.9), default_K(b.shape[1], b.shape[0], 0.9),
                                  fov_layouts((0.25, 0.4, 0.55), seed, 1)[0])
    noisy = img.copy()
    noisy[hole] = np.random.default_rng(seed).integers(0, 256, (int(hole.sum()), 3))
    return {"halves swapped": swapped, "noise in the gap": noisy}


def test_prompt_writer_reads_the_setting_and_is_deterministic():
    h, w = 96, 128
    outdoor = np.zeros((h, w, 3), np.uint8)
    outdoor[: h // 2] = (120, 170, 225)  # clear sky
    rng = np.random.default_rng(0)
    outdoor[h // 2:] = np.clip(np.array([60, 130, 60]) + rng.normal(0, 25, (h - h // 2, w, 3)), 0, 255)  # grass
    indoor = np.clip(np.full((h, w, 3), (205, 185, 150)) + rng.normal(0, 3, (h, w, 3)), 0, 255).astype(np.uint8)
    writer = ClassicalPromptWriter()
    p_out = writer.describe(_t(outdoor), _t(outdoor[:, ::-1].copy()))
    p_in = writer.describe(_t(indoor), _t(indoor))
    assert p_out.startswith("An outdoor") and ("sky" in p_out or "blue" in p_out) and "green" in p_out
    assert p_in.startswith("An indoor") and "beige" in p_in
    assert writer.describe(_t(indoor), _t(indoor)) == p_in


def test_bridge_is_deterministic_for_a_seed_and_changes_with_it():
    a, b = _t(textured(160, 120, seed=1)), _t(textured(160, 120, seed=2))
    gen = PanoramicBridge()
    first = [c.image for c in gen.generate(a, b, "", 3, seed=5)]
    again = [c.image for c in gen.generate(a, b, "", 3, seed=5)]
    other = [c.image for c in gen.generate(a, b, "", 3, seed=6)]
    assert all(torch.equal(x, y) for x, y in zip(first, again))
    assert any(not torch.equal(x, y) for x, y in zip(first, other))
    assert len({(round(float(c.mean()), 4)) for c in first}) == 3  # three different candidates


def test_candidates_carry_exact_pixels_of_both_views():
    a, b = textured(160, 120, seed=3), textured(150, 120, seed=4)
    lay = fov_layouts((0.4,), 0, 1)[0]
    img, hole, geo = compose_anchor(a, b, default_K(160, 120, 0.9), default_K(150, 120, 0.9), lay)
    assert 0.1 < geo["share_a"] < 0.5 and 0.1 < geo["share_b"] < 0.5
    assert hole.any() and not hole.all()
    # the columns at the anchor's sides come from the two views: verified matches with each
    fa, fb, fc = sift(a), sift(b), sift(img)
    assert verify(*match(fc, fa)).n_inliers >= 30 and verify(*match(fc, fb)).n_inliers >= 30


def _scene_pair(root, name):
    d = root / name
    a = resize_long_side(load_image(d / "view_a.jpg").rgb, 512)
    b = resize_long_side(load_image(d / "view_b.jpg").rgb, 512)
    return a, b


@pytest.mark.slow
@pytest.mark.parametrize("scene", SCENES)
def test_every_candidate_bridges_both_views_and_broken_ones_rank_last(shared_scenes, scene):
    a, b = _scene_pair(shared_scenes, scene)
    cands = [c.image for c in PanoramicBridge().generate(_t(a), _t(b), "", 3, seed=0)]
    fa, fb = sift(a), sift(b)
    for c in cands:
        fc = sift(to_uint8(c))
        assert verify(*match(fc, fa)).n_inliers >= 30
        assert verify(*match(fc, fb)).n_inliers >= 30
    broken = broken_candidates(a, b, to_uint8(cands[0]))
    cards = ClassicalJudge().score(_t(a), _t(b), cands + [_t(x) for x in broken.values()])
    real_scores = [c.total for c in cards[:3]]
    for card in cards:
        assert 0.0 <= card.total <= 1.0 and set(card.terms) >= {"support", "seam", "colour", "texture"}
    for name, card in zip(broken, cards[3:]):
        assert card.total < min(real_scores), f"{name}: {card.total:.3f} vs real {real_scores}"


def test_bridge_stage_in_a_session_records_scores_and_the_users_pick(tmp_path):
    a, b = write_pair(tmp_path, 200, 150, seed=7)
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False  # made-up photos: plain SIFT matches them
    cfg.inputs.working_long_side = 192
    session = SessionStore(tmp_path / "s").create([a, b], cfg, seed=3)
    events = []
    pipe = Pipeline(session, priors=build_priors(cfg), on_event=events.append)
    state = pipe.run_stage("bridge")
    assert len(state.links[0].candidates) == 3 and len(state.links[0].scores) == 3
    assert state.links[0].anchor_index == int(np.argmax([s["total"] for s in state.links[0].scores]))
    assert sum(1 for e in events if e.kind == "preview" and e.image is not None) == 3
    session.reload()
    assert session.manifest["stages"]["bridge"]["report"]["judge_pick"] == state.links[0].anchor_index
    pick = (state.links[0].anchor_index + 1) % 3
    with session.locked():
        session.set_choice("anchor", pick)
    session.reload()
    assert session.link_choice(0, "anchor") == pick
    assert pipe.load_state("coarse").links[0].anchor_index == pick
    # an edited prompt is an input: the bridge re-runs with it, the writer is not asked
    with session.locked():
        session.set_choice("prompt", "a narrow corridor with a red carpet")
    again = pipe.run_stage("bridge")
    assert again.links[0].prompt == "a narrow corridor with a red carpet"
    assert session.manifest["stages"]["bridge"]["report"]["prompt_source"] == "user"


def test_a_pair_with_few_verified_matches_is_an_overlap_link_only_when_its_frames_confirm_it():
    """The bundled tour's links verify 25-31 % of their matches (one plane): under the 50 %
    rule they would get anchors; the photos' vanishing points confirming the pair's rotation
    link them by their own geometry instead. Fewer than the minimum verified never do."""
    from glados.stages.bridge import overlap_of

    photo = np.zeros((8, 8, 3), np.uint8)
    info = {"verified": 101, "inlier_ratio": 0.245, "raw_matches": 412}
    matcher = lambda a, b: (None, None, info)  # noqa: E731
    asked = []

    def confirmed(verdict):
        return lambda a, b: asked.append(1) or verdict

    assert overlap_of(photo, photo, 80, 0.5, matcher) is None
    assert overlap_of(photo, photo, 80, 0.5, matcher, confirmed(False)) is None
    linked = overlap_of(photo, photo, 80, 0.5, matcher, confirmed(True))
    assert linked == {"verified": 101, "inlier_ratio": 0.245, "matches": 412, "confirmed_by": "vanishing points"}
    asked.clear()
    assert overlap_of(photo, photo, 120, 0.5, matcher, confirmed(True)) is None and not asked
    wide = {"verified": 300, "inlier_ratio": 0.7, "raw_matches": 430}
    assert overlap_of(photo, photo, 80, 0.5, lambda a, b: (None, None, wide), confirmed(False)) == \
        {"verified": 300, "inlier_ratio": 0.7, "matches": 430}
