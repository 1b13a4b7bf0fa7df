"""Stage 4: the annealing schedule, grid inpainting (classical and diffusion), upscalers,
the stage itself and user masks."""

import numpy as np
import pytest
import torch

from glados.camera import trajectory
from glados.settings.config import preset
from glados.settings.files import load_config
from glados.pipeline import Pipeline
from glados.priors import build_priors
from glados.priors.adapters.grid_diffusion import cell_permutations, permute_cells, unpermute_cells
from glados.priors.classical.grid import ClassicalGridInpainter
from glados.priors.classical.upscale import LanczosUpscaler
from glados.render import render
from glados.sessions.store import SessionStore
from glados.splats import Provenance
from glados.stages.common import psnr
from glados.stages.refine import grid_pairs, noise_schedule

from helpers.images import textured, write_pair
from helpers.tiny_models import save_tiny_esrgan, save_tiny_sd_inpaint


def test_noise_anneals_linearly_from_the_first_cycle_to_the_last():
    s = noise_schedule(5, 0.20, 0.0005)
    assert s[0] == 0.20 and s[-1] == pytest.approx(0.0005)
    assert np.allclose(np.diff(s), (0.0005 - 0.20) / 4)
    assert noise_schedule(1, 0.2, 0.0005) == [0.2]
    assert grid_pairs([1, 2, 3, 4, 5]) == [(1, 2), (3, 4), (5, 5)]


def _cells(seed=0):
    rng = np.random.default_rng(seed)
    grey = torch.full((48, 64, 3), 0.5)
    photo_a = torch.from_numpy(np.tile([0.9, 0.1, 0.1], (48, 64, 1)).astype(np.float32))
    photo_a += torch.from_numpy(rng.normal(0, 0.05, (48, 64, 3)).astype(np.float32))
    photo_b = torch.from_numpy(textured(64, 48, seed=3).astype(np.float32) / 255)
    holes = [torch.zeros(48, 64, dtype=torch.bool) for _ in range(2)]
    holes[0][10:30, 20:40] = True
    holes[1][5:15, 5:60] = True
    return [grey.clone(), grey.clone(), photo_a.clamp(0, 1), photo_b], holes + [torch.zeros(48, 64, dtype=torch.bool)] * 2


def test_classical_grid_fill_keeps_photos_exact_and_draws_on_them():
    cells, masks = _cells()
    out = ClassicalGridInpainter().inpaint_grid(cells, masks, "", 0.2, seed=1)
    assert torch.equal(out[2], cells[2]) and torch.equal(out[3], cells[3])
    for k in (0, 1):
        assert torch.equal(out[k][~masks[k]], cells[k][~masks[k]])
        assert not torch.equal(out[k][masks[k]], cells[k][masks[k]])
    # a rendered view that is all hole can only be filled from the photo cells
    empty = [torch.ones(48, 64, dtype=torch.bool)] * 2 + masks[2:]
    out = ClassicalGridInpainter().inpaint_grid(cells, empty, "", 0.2, seed=1)
    top_left = out[0].reshape(-1, 3)
    assert (top_left[:, 0] - top_left[:, 1]).mean() > 0.2  # the red photo below it supplied the patches


def test_cell_permutations_are_inverted_exactly():
    x = torch.arange(2 * 3 * 8 * 8, dtype=torch.float32).reshape(2, 3, 8, 8)
    perms = cell_permutations(4, seed=0)
    assert perms[0] == (0, 1, 2, 3) and len(set(perms)) == 4
    for p in perms:
        assert torch.equal(unpermute_cells(permute_cells(x, p), p), x)
    moved = permute_cells(x, (3, 2, 1, 0))
    assert torch.equal(moved[:, :, :4, :4], x[:, :, 4:, 4:])


@pytest.fixture(scope="module")
def tiny_sd(tmp_path_factory):
    return save_tiny_sd_inpaint(tmp_path_factory.mktemp("sd") / "tiny-sd-inpaint")


def test_diffusion_grid_inpainter_averages_k_passes_per_step(tiny_sd):
    cfg = load_config("cpu", priors=[f"grid_inpaint=diffusers:{tiny_sd}"])
    cfg.prior_options = {"grid_inpaint": {"cell": 32, "steps": 10}}
    cfg.prior_settings.grid_inpaint.passes = 3
    gi = build_priors(cfg).grid_inpaint
    cells, masks = _cells()
    out = gi.inpaint_grid(cells, masks, "a hallway", strength=0.5, seed=4)
    assert gi.step_calls == 5 and gi.unet_calls == 15  # 50% of 10 steps, 3 passes each, one step each
    assert torch.equal(out[2], cells[2]) and torch.equal(out[3], cells[3])
    assert torch.equal(out[0][~masks[0]], cells[0][~masks[0]])
    assert (out[0][masks[0]] - cells[0][masks[0]]).abs().mean() > 1e-3
    gi.step_calls = gi.unet_calls = 0
    gi.inpaint_grid(cells, masks, "", strength=0.0005, seed=4)
    assert gi.step_calls == 1  # a tiny start noise still ends at 0 %, in one step


def test_upscalers(tmp_path):
    img = torch.from_numpy(textured(40, 30, seed=5).astype(np.float32) / 255)
    big = LanczosUpscaler().upscale(img, 2)
    assert big.shape == (60, 80, 3)
    small_again = torch.nn.functional.avg_pool2d(big.permute(2, 0, 1)[None], 2)[0].permute(1, 2, 0)
    assert (small_again - img).abs().mean() < 0.03
    weights = save_tiny_esrgan(tmp_path / "RealESRGAN_tiny.pth")
    up = build_priors(load_config("cpu", priors=[f"upscale=spandrel:{weights}"])).upscale
    assert up.model.architecture.id == "ESRGAN" and up.model.scale == 4
    out = up.upscale(img, 2)
    assert out.shape == (60, 80, 3) and torch.isfinite(out).all()
    import sys
    assert "torchvision" not in sys.modules  # the stand-in did not linger


def test_onnx_upscaler(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, "H", "W"])
    y = helper.make_tensor_value_info("output", TensorProto.FLOAT, [1, 3, "H2", "W2"])
    scales = helper.make_tensor("scales", TensorProto.FLOAT, [4], [1, 1, 2, 2])
    node = helper.make_node("Resize", ["input", "", "scales"], ["output"], mode="nearest")
    model = helper.make_model(helper.make_graph([node], "sr", [x], [y], initializer=[scales]),
                              opset_imports=[helper.make_opsetid("", 18)], ir_version=9)
    onnx.save(model, str(tmp_path / "sr.onnx"))
    up = build_priors(load_config("cpu", priors=[f"upscale=onnx:{tmp_path / 'sr.onnx'}"])).upscale
    img = torch.from_numpy(textured(20, 16, seed=6).astype(np.float32) / 255)
    out = up.upscale(img, 2)
    assert out.shape == (32, 40, 3)
    assert torch.allclose(out[::2, ::2], img, atol=1e-6)


def _refined_pipeline(tmp_path):
    a, b = write_pair(tmp_path, 192, 144, seed=71)
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False  # made-up photos: plain SIFT matches them
    cfg.inputs.working_long_side = 192
    cfg.inputs.scene_long_side = 64
    cfg.refine.cycles = 2
    session = SessionStore(tmp_path / "s").create([a, b], cfg, seed=3)
    pipe = Pipeline(session)
    pipe.run_all()
    return pipe


def test_refine_leaves_observed_content_alone_and_user_masks_stay_local(tmp_path):
    pipe = _refined_pipeline(tmp_path)
    before_refine = pipe.load_state("refine")
    state = pipe.final_state()
    obs_before = before_refine.gaussians.select(Provenance.is_observed(before_refine.gaussians.provenance))
    obs_after = state.gaussians.select(Provenance.is_observed(state.gaussians.provenance))
    assert torch.equal(obs_before.sh, obs_after.sh) and torch.equal(obs_before.means, obs_after.means)
    assert state.reports["refine"]["schedule"] == [0.2, pytest.approx(0.0005)]

    path = trajectory(state.cameras["view_0"], state.cameras["view_1"], 12)
    cam = path[6]
    mask = np.zeros((cam.height, cam.width), bool)
    mask[10:30, 20:44] = True
    with torch.no_grad():
        before = [render(state.gaussians, c).rgb for c in path]
    after_state = pipe.fill_user_mask(cam, mask)
    info = after_state.reports["refine"]["user_masks"][-1]
    assert info["added"] > 0
    new = after_state.gaussians.provenance == Provenance.generated("user")
    # what of the fill would show in a photo's view is taken out by the photo guard
    guarded = after_state.reports["refine"]["photo_guard"]["removed"]
    assert int(new.sum()) == info["added"] - guarded and guarded < 0.5 * info["added"]
    # other views change only where the mask projects: the new Gaussians and the ones it removed
    kept = {tuple(m) for m in after_state.gaussians.means.numpy().tolist()}
    removed = torch.tensor([tuple(m) not in kept for m in state.gaussians.means.numpy().tolist()])
    assert int(removed.sum()) == info["removed"]
    changed = [after_state.gaussians.select(new), state.gaussians.select(removed)]
    with torch.no_grad():
        # the painted view changes where it was painted, within a pixel of splat footprint,
        # and the painted region has no hole left
        r0, r1 = render(state.gaussians, cam), render(after_state.gaussians, cam)
        redrawn = ((r1.rgb - r0.rgb).abs().amax(-1) > 0.05).numpy()
        near = np.zeros_like(mask)
        near[9:31, 19:45] = True
        assert not (redrawn & ~near).any() and redrawn[mask].mean() > 0.5
        assert (r1.alpha.numpy()[mask] >= 0.5).all()
        for i, c in enumerate(path):
            if i == 6:
                continue
            footprint = sum(render(g, c).alpha for g in changed if len(g)) > 0.01
            after = render(after_state.gaussians, c).rgb
            assert psnr(after, before[i], ~footprint) > 40.0, i  # well within 1 dB of before: unchanged
    # the mask is a recorded input: re-running refine replays it
    session = pipe.session
    session.reload()
    assert len(session.choices["masks"]) == 1
    replay = pipe.run_stage("refine")
    assert replay.reports["refine"]["user_masks"][0]["mask"] == info["mask"]
    # with the same seed, so the replay is the scene the user saw after the fill
    assert torch.equal(replay.gaussians.means, after_state.gaussians.means)
    # a mask painted on a capture four times the scene's size is filled at the scene's size:
    # no denser than the scene's own splats, and every painted pixel filled
    big = cam.resized(4 * cam.width, 4 * cam.height)
    big_mask = np.zeros((big.height, big.width), bool)
    big_mask[41:119, 81:175] = True  # not on the 4-px grid: partly painted scene pixels count
    filled_big = pipe.fill_user_mask(big, big_mask).reports["refine"]["user_masks"][-1]
    assert filled_big["size"] == [cam.width, cam.height]
    scene_pixels = (29 - 10 + 1) * (43 - 20 + 1)  # rows 10..29, columns 20..43 at the scene's size
    upscale = pipe.session.config.refine.upscale
    assert 0 < filled_big["added"] <= upscale ** 2 * scene_pixels
    # a path whose holes are at most refine.stop_ratio is left as it is: no cycle runs
    import copy
    import dataclasses

    from glados.events import Emitter
    from glados.stages import refine

    g = before_refine.gaussians
    holed = dataclasses.replace(before_refine, user_masks=[], gaussians=g.select(Provenance.is_observed(g.provenance)))
    cfg = copy.deepcopy(pipe.session.config)
    cfg.refine.cycles, cfg.refine.stop_ratio = 1, 1.0
    kept = refine.run(holed, pipe.priors, cfg, Emitter("refine"))
    assert [c["stopped"] for c in kept.reports["refine"]["cycles"]] == [True]
    assert torch.equal(kept.gaussians.means, holed.gaussians.means)
    cfg.refine.stop_ratio = 0.0
    ran = refine.run(holed, pipe.priors, cfg, Emitter("refine")).reports["refine"]["cycles"]
    assert ran[0]["holes_before"] > 0 and not ran[0].get("stopped") and ran[0]["added"] > 0
    # a cycle that took the holes down by less than refine.min_gain of them is the last: here
    # the path's holes stay as they were, whatever the fills
    same_holes = refine._holes(holed.gaussians, refine.state_path(holed, max(cfg.refine.n_views, 2) + 2).interior().cameras,
                               cfg.refine.hole_alpha, cfg.render_backend)
    cfg.refine.cycles, cfg.refine.min_gain = 3, 0.25
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(refine, "_holes", lambda *args: same_holes)
        ran = refine.run(holed, pipe.priors, cfg, Emitter("refine")).reports["refine"]["cycles"]
    assert len(ran) == 2 and ran[0]["added"] > 0 and ran[1]["stopped"] and ran[1]["added"] == 0
    assert ran[1]["holes_before"] == ran[0]["holes_before"] > 0 and "25%" in ran[1]["reason"]
