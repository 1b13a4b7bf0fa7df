"""Stage 2 in a session: on photos the tests make, and on a real pair that overlaps."""

import json

import numpy as np
import pytest
import torch

from glados.camera import rotation_angle_deg
from glados.settings.config import preset
from glados.settings.files import load_config
from glados.pipeline import Pipeline
from glados.render import render
from glados.sessions.store import InputSpec, SessionStore
from glados.splats import Provenance
from glados.stages.common import psnr, resize_image

from helpers.images import write_pair


def _check_views(state, min_psnr):
    with torch.no_grad():
        for key, photo in zip(("view_0", "view_1"), state.photos):
            cam = state.cameras[key]
            target = resize_image(photo, (cam.width, cam.height))
            assert psnr(render(state.gaussians, cam).rgb, target) >= min_psnr, key


def test_coarse_stage_on_disjoint_made_up_photos(tmp_path):
    a, b = write_pair(tmp_path, 256, 192, seed=31)
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False  # made-up photos: plain SIFT matches them
    cfg.inputs.working_long_side = 256
    cfg.inputs.scene_long_side = 96
    cfg.coarse.fit_steps = 120
    session = SessionStore(tmp_path / "s").create([a, b], cfg, seed=1)
    events = []
    pipe = Pipeline(session, on_event=events.append)
    pipe.run_stage("bridge")
    state = pipe.run_stage("coarse")
    rep = state.reports["coarse"]
    assert not rep["failed"], rep["failures"]
    assert rep["direct_pair"]["model"] == "none"  # nothing shared: A and B meet through the anchor
    assert set(state.cameras) == {"view_0", "view_1", "anchor_0"}
    assert state.cameras["view_0"].width == 96
    codes = set(state.gaussians.provenance.unique().tolist())
    assert {Provenance.observed(0), Provenance.observed(1), Provenance.anchor()} <= codes
    _check_views(state, 30.0)
    assert any(e.kind == "preview" and e.gaussians is not None for e in events)
    # persisted: the next stage sees the same cameras and scaffold
    again = pipe.load_state("expand")
    assert np.allclose(again.cameras["view_1"].world_to_cam, state.cameras["view_1"].world_to_cam)
    assert len(again.gaussians) == len(state.gaussians)


def test_a_view_without_support_is_a_registration_failure(tmp_path):
    a, b = write_pair(tmp_path, 256, 192, seed=41)
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False  # made-up photos: plain SIFT matches them
    cfg.inputs.working_long_side = 256
    cfg.coarse.min_matches = 10**6  # no pair can ever have that many
    session = SessionStore(tmp_path / "s").create([a, b], cfg)
    pipe = Pipeline(session)
    pipe.run_stage("bridge")
    state = pipe.run_stage("coarse")
    rep = state.reports["coarse"]
    assert rep["failed"] and set(rep["failures"]) == {"view_0", "anchor_0", "view_1"}
    assert "verified correspondences" in rep["failures"]["view_0"]
    assert rep["links"][0]["registered"] is False and set(rep["links"][0]["failures"]) == set(rep["failures"])
    session.reload()
    assert session.manifest["stages"]["coarse"]["report"]["failed"] is True


@pytest.mark.slow
def test_overlapping_real_pair_uses_the_direct_pair(shared_scenes, tmp_path):
    """tnt_family: the two views share the statue, 36 degrees apart."""
    d = shared_scenes / "tnt_family"
    meta = json.loads((d / "scene.json").read_text())
    va, vb = meta["views"]["view_a"], meta["views"]["view_b"]
    # the 256-px preset with a short fit: what is tested is where B goes. At 160 px the
    # registration passed or failed with the matcher's random draws (2 of 4 seeds); at 256 px
    # it held for the two seeds tried
    cfg = load_config("fast")
    cfg.coarse.fit_steps = 80
    session = SessionStore(tmp_path / "s").create([InputSpec(d / "view_a.jpg", np.array(va["K"])),
                                                   InputSpec(d / "view_b.jpg", np.array(vb["K"]))], cfg, seed=0)
    pipe = Pipeline(session)
    pipe.run_stage("bridge")
    state = pipe.run_stage("coarse")
    rep = state.reports["coarse"]
    assert not rep["failed"], rep["failures"]
    assert rep["direct_pair"]["model"] == "essential" and rep["direct_pair"]["trusted"]
    # its anchor (A turned part of the way to B) disagrees by 5.7 % at this preset: left out, the
    # photos register to each other
    for anchor, reason in rep["anchors_left_out"].items():
        assert "disagree" in reason and anchor not in state.cameras
    Ta, Tb = np.array(va["world_to_camera"]), np.array(vb["world_to_camera"])
    err = rotation_angle_deg(Tb[:3, :3] @ Ta[:3, :3].T, state.cameras["view_1"].R @ state.cameras["view_0"].R.T)
    assert err < 5.0
    # 29.5-31 dB across draws with the matches' depth; 27.3 with stereo depth (26.6 with the fit held to
    # the rays, coarse.keep_depth=0.03); refine's last fit brings the photos back (34-36 dB at the cpu preset)
    _check_views(state, 26.0)


def test_an_anchor_that_disagrees_is_left_out_only_where_its_photos_hold_together():
    from types import SimpleNamespace

    from glados.stages.coarse import _anchors_to_leave_out

    state = SimpleNamespace(n_links=2)
    ok = {"registered": True, "reason": None}
    bad = {"registered": False, "reason": "aligned pointmaps disagree by 5.7% of depth (limit 5%)"}
    trusted = SimpleNamespace(info={"model": "essential", "trusted": True})
    untrusted = SimpleNamespace(info={"model": "essential", "trusted": False})
    pairs = {("view_0", "view_1"): trusted, ("view_1", "view_2"): untrusted}
    reg = {"view_0": ok, "view_1": ok, "view_2": ok, "anchor_0": bad, "anchor_1": bad}
    # link 1's photos have only an untrusted pair: its anchor is what holds them, so it stays failed
    assert _anchors_to_leave_out(state, pairs, reg, [True, True]) == {0: bad["reason"]}
    # an anchor that registered stays; a link without anchor has nothing to leave out
    assert _anchors_to_leave_out(state, pairs, {**reg, "anchor_0": ok}, [True, True]) == {}
    assert _anchors_to_leave_out(state, pairs, reg, [False, True]) == {}
    # a photo that failed too: leaving the anchor out would hide the failure
    assert _anchors_to_leave_out(state, pairs, {**reg, "view_1": bad}, [True, True]) == {}


def test_no_anchor_ablation_fails_to_register_disjoint_photos(tmp_path):
    """Without the bridge, two photos that share nothing cannot be put in one frame."""
    from glados.events import Emitter
    from glados.stages import coarse

    a, b = write_pair(tmp_path, 256, 192, seed=51)
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False  # made-up photos: plain SIFT matches them
    cfg.inputs.working_long_side = 256
    session = SessionStore(tmp_path / "s").create([a, b], cfg)
    pipe = Pipeline(session)
    pipe.run_stage("bridge")
    state = coarse.run(pipe.load_state("coarse"), pipe.priors, cfg, Emitter("coarse"), use_anchor=False)
    rep = state.reports["coarse"]
    assert rep["failed"] and set(rep["failures"]) == {"view_0", "view_1"}
    assert "anchor_0" not in state.cameras


class _RecordingPointmaps:
    """Pairs with nothing in common, as for two disjoint photos whose focal nobody knows: the
    A-B pair reports the focal guess it fell back to. Records the K each pair was asked with."""

    def __init__(self):
        self.asked: dict[tuple[int, int], tuple] = {}

    def pair(self, image_i, image_j, K_i=None, K_j=None):
        from glados.priors.base import PairPointmaps

        h, w = image_i.shape[:2]
        guess = np.array([[0.9 * w, 0, (w - 1) / 2], [0, 0.9 * w, (h - 1) / 2], [0, 0, 1.0]])
        self.asked[(id(image_i), id(image_j))] = (K_i, K_j)
        zeros = np.zeros((h, w, 3)), np.zeros(image_j.shape[:2] + (3,))
        return PairPointmaps(*zeros, np.zeros((h, w)), np.zeros(image_j.shape[:2]),
                             {"model": "none", "K_i": guess.tolist(), "K_j": guess.tolist(), "intrinsics": "guess"})


def test_unknown_focal_takes_the_layouts_not_the_guess_of_a_pair_that_shares_nothing():
    from types import SimpleNamespace

    from glados.events import Emitter
    from glados.state import Link, SceneState
    from glados.stages.coarse import _pointmaps

    a, b, anchor = torch.rand(48, 64, 3), torch.rand(48, 64, 3), torch.rand(48, 80, 3)
    K_layout = [[41.0, 0, 31.5], [0, 41.0, 23.5], [0, 0, 1]]
    K_anchor = [[30.0, 0, 39.5], [0, 30.0, 23.5], [0, 0, 1]]
    state = SceneState(photos=[a, b], links=[Link(candidates=[anchor], anchor_index=0,
                                                   layouts=[{"K_a": K_layout, "K_b": K_layout, "K_anchor": K_anchor}])])
    pm = _RecordingPointmaps()
    _, K, _ = _pointmaps(state, SimpleNamespace(pointmap=pm), Emitter("coarse"), 0.9)
    assert np.allclose(K["view_0"], K_layout) and np.allclose(K["view_1"], K_layout)  # not 0.9 * 64
    assert np.allclose(K["anchor_0"], K_anchor)
    assert np.allclose(pm.asked[(id(anchor), id(a))][1], K_layout)   # the anchor pairs are asked with them
