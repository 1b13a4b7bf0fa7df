
import numpy as np
import pytest
import torch

from glados.camera import look_at
from glados.render import blend_weights, camera_tensors, render
from glados.render.projection import project
from glados.splats import Gaussians

from conftest import random_gaussians


def _grads(g: Gaussians, cam, backend: str, bg):
    params = {k: v.clone().requires_grad_(True) for k, v in g.tensors().items() if k != "provenance"}
    gg = Gaussians(provenance=g.provenance, **params)
    bg_t = torch.tensor(bg, requires_grad=True)
    out = render(gg, cam, bg_t, backend=backend)
    w = torch.randn(out.rgb.shape, generator=torch.Generator().manual_seed(7))
    wa = torch.randn(out.alpha.shape, generator=torch.Generator().manual_seed(8))
    loss = (out.rgb * w).sum() + (out.alpha * wa).sum() + 0.05 * (out.depth * out.alpha).sum()
    loss.backward()
    grads = {k: v.grad for k, v in params.items()}
    grads["background"] = bg_t.grad
    return out, grads


@pytest.mark.parametrize(
    "n,size,sh_degree,seed", [(3000, (128, 96), 0, 0), (1500, (80, 112), 3, 1), (400, (50, 37), 1, 2)]
)
def test_cpu_matches_reference_image_and_gradients(n, size, sh_degree, seed):
    g = random_gaussians(n, seed=seed, sh_degree=sh_degree)
    cam = look_at((0.1, -0.2, 0.0), (0.0, 0.0, 4.0), width=size[0], height=size[1], fov_y_deg=55)
    bg = (0.2, 0.5, 0.9)
    out_c, g_c = _grads(g, cam, "cpu", bg)
    out_r, g_r = _grads(g, cam, "reference", bg)
    assert (out_c.rgb - out_r.rgb).abs().max() < 1e-3
    assert (out_c.alpha - out_r.alpha).abs().max() < 1e-3
    seen = out_r.alpha > 0.05
    assert ((out_c.depth - out_r.depth).abs()[seen]).max() < 1e-3 * 5
    assert out_c.alpha.max() > 0.5  # the scene is really on screen
    for name, gr in g_r.items():
        rel = ((g_c[name] - gr).norm() / gr.norm()).item()
        assert gr.norm() > 0, name
        assert rel < 1e-4, f"{name}: relative gradient error {rel:.2e}"


def test_projection_matches_gsplat_torch_reference():
    from gsplat.cuda._torch_impl import _fully_fused_projection

    g = random_gaussians(500, seed=4)
    cam = look_at((0.3, 0.1, -0.5), (0.0, 0.0, 4.0), width=90, height=70, fov_y_deg=60)
    viewmat, K = camera_tensors(cam, torch.device("cpu"))
    ours = project(g.means, g.quats, g.scales(), g.opacities(), viewmat, K, 90, 70)
    radii, means2d, depths, conics, _ = _fully_fused_projection(
        g.means, g.covariances(), viewmat[None], K[None], 90, 70, eps2d=0.3, near_plane=0.01
    )
    vis = (ours.radii > 0).all(-1)
    assert vis.sum() > 400
    assert torch.allclose(ours.means2d[vis], means2d[0][vis], atol=1e-4)
    assert torch.allclose(ours.depths[vis], depths[0][vis], atol=1e-5)
    assert torch.allclose(ours.conics[vis], conics[0][vis], rtol=1e-3, atol=1e-5)


def test_pixel_convention_matches_opencv_intrinsics():
    """A Gaussian on the ray of OpenCV pixel (u, v) peaks in image[v, u]."""
    cam = look_at((0, 0, 0), (0, 0, 1), width=41, height=31, fov_y_deg=50)
    ray = cam.pixel_rays()[11, 27]
    p = torch.tensor(ray * 3.0, dtype=torch.float32)[None]
    g = Gaussians.from_params(p, torch.full((1, 3), 0.003), torch.ones(1, 3), torch.full((1,), 0.9))
    out = render(g, cam)
    v, u = np.unravel_index(int(out.alpha.argmax()), out.alpha.shape)
    assert (u, v) == (27, 11)
    assert out.depth[11, 27] == pytest.approx(3.0, rel=1e-4)


def test_empty_scene_and_background():
    cam = look_at((0, 0, 0), (0, 0, 1), width=20, height=10)
    out = render(Gaussians.empty(), cam, (0.1, 0.2, 0.3))
    assert out.rgb.shape == (10, 20, 3) and torch.allclose(out.rgb[3, 4], torch.tensor([0.1, 0.2, 0.3]))
    assert out.alpha.abs().max() == 0
    behind = random_gaussians(50)
    behind.means[:, 2] = -behind.means[:, 2]  # everything behind the camera
    assert render(behind, cam).alpha.max() == 0


def test_no_grad_path_equals_training_path():
    g = random_gaussians(2000, seed=5)
    cam = look_at((0, 0, 0), (0, 0, 1), width=64, height=64)
    with torch.no_grad():
        fast = render(g, cam)
    params = {k: v.clone().requires_grad_(True) for k, v in g.tensors().items() if k != "provenance"}
    slow = render(Gaussians(provenance=g.provenance, **params), cam)
    assert (fast.rgb - slow.rgb.detach()).abs().max() < 1e-4
    assert (fast.alpha - slow.alpha.detach()).abs().max() < 1e-4


def test_opaque_front_splat_hides_what_is_behind():
    cam = look_at((0, 0, 0), (0, 0, 1), width=32, height=32, fov_y_deg=40)
    means = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 4.0]])
    g = Gaussians.from_params(
        means, torch.tensor([[0.5, 0.5, 0.01], [1.0, 1.0, 0.01]]),
        torch.tensor([[1.0, 0, 0], [0, 0, 1.0]]), torch.tensor([0.999, 0.999]),
    )
    out = render(g, cam)
    centre = out.rgb[16, 16]
    assert centre[0] > 0.95 and centre[2] < 0.05  # alpha clamp 0.99 lets ~1% through
    assert out.depth[16, 16] == pytest.approx(2.0, rel=0.05)


@pytest.mark.parametrize("backend", ["cpu", "reference"])
def test_blend_weights_add_up_to_the_alpha_and_follow_occlusion(backend):
    g = random_gaussians(800, seed=3)
    g.sh[:, 0] = -5.0  # colours clamped to black: the weights must not depend on them
    cam = look_at((0, 0, 0), (0, 0, 1), width=64, height=48)
    w = blend_weights(g, cam, backend=backend)
    assert w.shape == (len(g),) and (w >= 0).all()
    assert float(w.sum()) == pytest.approx(float(render(g, cam, backend=backend).alpha.sum()), rel=1e-4)
    # an opaque splat in front takes most of the weight of a smaller one behind it
    two = Gaussians.from_params(torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 4.0]]),
                                torch.tensor([[0.5, 0.5, 0.01], [0.5, 0.5, 0.01]]),
                                torch.tensor([[1.0, 0, 0], [0, 0, 1.0]]), torch.tensor([0.999, 0.999]))
    small = look_at((0, 0, 0), (0, 0, 1), width=32, height=32, fov_y_deg=40)
    front, back = blend_weights(two, small, backend=backend).tolist()
    (alone,) = blend_weights(two.select(torch.tensor([1])), small, backend=backend).tolist()
    assert front > 50 and back < 0.2 * alone


@pytest.mark.skipif(not torch.cuda.is_available(), reason="the gsplat backend needs a CUDA GPU; none on this machine")
def test_gsplat_backend_matches_cpu():  # pragma: no cover - runs on GPU machines only
    g = random_gaussians(3000, seed=6).to("cuda")
    cam = look_at((0, 0, 0), (0, 0, 4), width=128, height=96)
    a = render(g, cam, backend="gsplat")
    b = render(g.to("cpu"), cam, backend="cpu")
    assert (a.rgb.cpu() - b.rgb).abs().mean() < 2e-3


@pytest.mark.parametrize("backend", ["cpu", "reference"])
def test_fixed_splats_render_as_part_of_the_scene_and_take_no_gradient(backend):
    # Frozen content drawn as `fixed` must look exactly as when it is part of the scene, and
    # the trainable splats' gradients must be those of the whole render.
    g = random_gaussians(1200, seed=5)
    cam = look_at((0.1, 0.2, 0.0), (0.0, 0.0, 4.0), width=72, height=56, fov_y_deg=55)
    bg = (0.3, 0.1, 0.7)
    frozen = torch.zeros(len(g), dtype=torch.bool)
    frozen[::3] = True
    out_all, grads_all = _grads(g, cam, backend, bg)

    moving = g.select(~frozen)
    params = {k: v.clone().requires_grad_(True) for k, v in moving.tensors().items() if k != "provenance"}
    gg = Gaussians(provenance=moving.provenance, **params)
    out = render(gg, cam, torch.tensor(bg), backend=backend, fixed=g.select(frozen))
    w = torch.randn(out.rgb.shape, generator=torch.Generator().manual_seed(7))
    wa = torch.randn(out.alpha.shape, generator=torch.Generator().manual_seed(8))
    ((out.rgb * w).sum() + (out.alpha * wa).sum() + 0.05 * (out.depth * out.alpha).sum()).backward()
    assert (out.rgb - out_all.rgb).abs().max() < 1e-5
    assert (out.alpha - out_all.alpha).abs().max() < 1e-5
    assert out.alpha.mean() > 0.15 and out_all.rgb.std() > 0.05  # the scene is on screen
    for name, p in params.items():
        want = grads_all[name][~frozen]
        assert (p.grad - want).norm() <= 1e-4 * want.norm(), name


def test_a_render_of_the_visible_splats_is_the_render_of_all():
    from glados.render import visible

    g = random_gaussians(3000, seed=6)
    cam = look_at((2.2, 0.0, 0.0), (2.2, 0.0, 4.0), width=64, height=48, fov_y_deg=40)  # sees part of them
    idx = visible(g, cam)
    assert 100 < len(idx) < 0.8 * len(g)
    with torch.no_grad():
        full, part = render(g, cam, backend="cpu"), render(g.select(idx), cam, backend="cpu")
    assert full.alpha.mean() > 0.1
    assert (full.rgb - part.rgb).abs().max() < 1e-6 and (full.alpha - part.alpha).abs().max() < 1e-6


def test_blend_weights_of_some_splats_in_the_crop_they_reach_are_those_of_the_whole_render():
    from glados.render import footprint_box
    from glados.stages.common import seen_among, seen_by

    g = random_gaussians(2500, seed=9)
    cam = look_at((0.0, 0.0, 0.0), (0.0, 0.0, 4.0), width=80, height=60, fov_y_deg=50)
    which = torch.zeros(len(g), dtype=torch.bool)
    which[torch.nonzero(g.means[:, 0] > 0.6).squeeze(1)[:40]] = True  # a few, on one side
    box = footprint_box(g.select(which), cam)
    assert box is not None and box[2] < cam.width  # the crop is smaller than the view
    full = blend_weights(g, cam, backend="cpu")
    assert full[which].max() > 0.5
    for t in (0.05, 0.25, 1.0):
        want = which & seen_by(g, [cam], t, "cpu")
        assert torch.equal(seen_among(g, which, [cam], t, "cpu"), want)
    behind = look_at((0.0, 0.0, 8.0), (0.0, 0.0, 12.0), width=80, height=60, fov_y_deg=50)  # sees none of them
    assert footprint_box(g.select(which), behind) is None
    assert not seen_among(g, which, [behind], 0.05, "cpu").any()


def test_the_cpu_backends_projection_and_its_gradients_are_the_torch_projections():
    """The numba projection against the torch one, output by output (the antialiased opacity
    factor included), on all the splats it keeps and on those whose Jacobian is clamped."""
    from glados.render._project_grad import project_differentiable

    g = random_gaussians(3000, seed=5, spread=2.5)
    cam = look_at((0.6, -0.3, 0.5), (0.0, 0.0, 4.0), width=96, height=72, fov_y_deg=30)
    viewmat, K = camera_tensors(cam, torch.device("cpu"))

    def projected(fn):
        params = [t.detach().clone().requires_grad_(True) for t in (g.means, g.quats, g.scales())]
        return fn(*params, g.opacities().detach(), viewmat, K, 96, 72), params

    torch_p, _ = projected(project)
    kept = (torch_p.radii > 0).any(-1)
    off = (torch_p.means2d - torch.tensor(cam.K[:2, 2], dtype=torch.float32)).abs()
    clamped = kept & ((off[:, 0] > 0.65 * 96) | (off[:, 1] > 0.65 * 72))  # beyond the Jacobian's bound
    assert 500 < kept.sum() < 3000 and clamped.sum() >= 5
    rng = torch.Generator().manual_seed(3)
    for field in ("means2d", "conics", "depths", "compensation"):
        # the rasteriser gives the culled splats no gradient
        upstream = torch.randn(getattr(torch_p, field).shape, generator=rng) * kept.view(-1, *[1] * (getattr(torch_p, field).dim() - 1))
        grads = []
        for fn in (project, project_differentiable):
            p, params = projected(fn)
            assert torch.equal((p.radii > 0).any(-1), kept)
            assert torch.allclose(getattr(p, field)[kept], getattr(torch_p, field)[kept], rtol=1e-4, atol=1e-4), field
            (getattr(p, field) * upstream).sum().backward()
            grads.append(params)
        for name, t, n in zip(("means", "quats", "scales"), *grads):
            t_grad = t.grad if t.grad is not None else torch.zeros_like(t)  # depths reach the means alone
            for rows in (kept, clamped):
                if t_grad[rows].norm() == 0:
                    assert n.grad[rows].norm() == 0, (field, name)
                    continue
                rel = ((n.grad[rows] - t_grad[rows]).norm() / t_grad[rows].norm()).item()
                assert rel < 1e-4, f"{field} -> {name}: relative gradient error {rel:.2e}"


def test_the_cpu_backends_blend_weights_are_the_gradient_of_the_image_by_a_colour_per_splat():
    """The weights the CPU rasteriser sums as it composites are those read off the reference
    backend's gradient, with the rest of the scene drawn as fixed splats that hide some."""
    g = random_gaussians(1200, seed=6)
    cam = look_at((0.0, 0.0, 0.0), (0.0, 0.0, 4.0), width=64, height=48, fov_y_deg=50)
    front, back = g.select(torch.arange(0, 400)), g.select(torch.arange(400, 1200))
    front.means[:, 2] -= 1.0  # in front of the weighed ones: they hide some of them
    ours = blend_weights(back, cam, backend="cpu", fixed=front)
    theirs = blend_weights(back, cam, backend="reference", fixed=front)
    alone = blend_weights(back, cam, backend="cpu")
    assert theirs.sum() > 50 and (alone - ours).sum() > 0.2 * alone.sum()  # the fixed ones hide
    assert torch.allclose(ours, theirs, atol=2e-3, rtol=1e-3)


def test_coverage_is_the_renders_alpha_without_its_sort():
    """The hole searches' coverage render: each pixel's 1 - prod(1 - alpha_i) over the pixels the
    compositor would draw each splat on, in any order. Where the compositor stopped a pixel
    (transmittance under 1e-4) both are at least 0.99; elsewhere they agree to rounding, seen
    from the front, from the side (splats off the picture and behind the camera) and close up."""
    from glados.render import coverage

    g = random_gaussians(1200, seed=11, spread=2.0)
    views = [look_at((0, 0, 0), (0, 0, 1), width=80, height=60),
             look_at((3.0, 0.5, 4.0), (0, 0, 4.0), width=64, height=48),
             look_at((0, 0, 2.5), (0.2, 0.1, 4.0), width=50, height=70)]
    for cam in views:
        alpha = render(g, cam).alpha
        cov = coverage(g, cam)
        assert cov.shape == alpha.shape and (cov >= 0).all() and (cov <= 1).all()
        # (holes: 37 / 37 / 0.5 % of the pixels; stopped ones, alpha over 0.99: 11 / 32 / 27 %)
        assert float((alpha < 0.7).float().mean()) > 0.3 or float((alpha > 0.99).float().mean()) > 0.2
        assert torch.allclose(cov.clamp(max=0.99), alpha.clamp(max=0.99), atol=2e-6)
        assert torch.equal(cov < 0.7, alpha < 0.7)
    # one splat: exactly its own alpha, which the compositor clamps at 0.99 and cuts at 1/255
    one = Gaussians.from_params(torch.tensor([[0.0, 0.0, 3.0]]), torch.full((1, 3), 0.6), torch.ones(1, 3),
                                torch.tensor([0.999]))
    cam = views[0]
    assert torch.equal(coverage(one, cam), render(one, cam).alpha)
    assert float(coverage(one, cam).max()) == pytest.approx(0.99)
    # other backends render; no splats cover nothing
    assert torch.equal(coverage(g, cam, backend="reference"), render(g, cam, backend="reference").alpha)
    assert not coverage(g.select(torch.zeros(len(g), dtype=torch.bool)), cam).any()
