"""One entry point, ``render(gaussians, camera)``, over swappable rasteriser backends.

Backends (all with the conventions in :mod:`glados.render.conventions`):
- ``cpu``: numba projection and tile compositor, each with a hand-written backward;
- ``gsplat``: gsplat's CUDA rasteriser, chosen automatically when CUDA is available;
- ``reference``: pure PyTorch, for tests and benchmarks.
``GLADOS_RENDER_BACKEND`` (or the ``backend`` argument) overrides the choice.
"""

from __future__ import annotations

import os
from typing import Callable

import torch

from ..camera import Camera
from ..splats import Gaussians
from . import conventions
from .sh import eval_sh
from .types import RasterResult, RenderOutput

__all__ = ["render", "render_modes", "render_many", "visible", "footprints", "footprint_box", "blend_weights", "coverage", "view_directions", "RenderOutput", "available_backends", "default_backend", "conventions"]

Backend = Callable[..., RasterResult]


def available_backends() -> list[str]:
    names = ["cpu", "reference"]
    if torch.cuda.is_available():
        names.insert(0, "gsplat")
    return names


def default_backend() -> str:
    env = os.environ.get("GLADOS_RENDER_BACKEND", "auto")
    if env != "auto":
        return env
    return "gsplat" if torch.cuda.is_available() else "cpu"


def _backend(name: str) -> Backend:
    if name == "cpu":
        from .cpu import rasterize
    elif name == "reference":
        from .reference import rasterize
    elif name == "gsplat":
        if not torch.cuda.is_available():
            raise RuntimeError("the gsplat backend needs CUDA; this machine has none (use backend='cpu')")
        from .gsplat_backend import rasterize
    else:
        raise ValueError(f"unknown render backend {name!r}; choose from {available_backends()}")
    return rasterize


def camera_tensors(camera: Camera, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """(viewmat, K) as float32 tensors, K moved to the half-pixel convention."""
    K = camera.K.copy()
    K[0, 2] += conventions.PIXEL_OFFSET
    K[1, 2] += conventions.PIXEL_OFFSET
    return (
        torch.tensor(camera.world_to_cam, dtype=torch.float32, device=device),
        torch.tensor(K, dtype=torch.float32, device=device),
    )


def view_directions(means: torch.Tensor, camera: Camera) -> torch.Tensor:
    """[N,3] unit directions from ``camera``'s centre to each mean: what the colour's
    harmonics are evaluated along."""
    centre = torch.as_tensor(camera.center, dtype=means.dtype, device=means.device)
    d = means - centre
    return d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def view_colors(gaussians: Gaussians, camera: Camera, sh_degree: int | None = None) -> torch.Tensor:
    """Per-Gaussian RGB seen from ``camera``: SH evaluated, +0.5, clamped at 0."""
    degree = gaussians.sh_degree if sh_degree is None else min(sh_degree, gaussians.sh_degree)
    dirs = view_directions(gaussians.means, camera) if degree > 0 else None
    return torch.clamp_min(eval_sh(gaussians.sh, dirs, degree) + 0.5, 0.0)


def _opacities(gaussians: Gaussians, camera: Camera, mode: str) -> torch.Tensor:
    """Each splat's opacity as the rasteriser takes it in ``mode`` (see :mod:`.conventions`)."""
    opacities = gaussians.opacities()
    if mode == "classic":
        return opacities
    _check_mode(mode)  # every mode but classic dims as the antialiased one does
    if gaussians.device.type == "cpu":  # the numba projection: one pass, culled splats get 0
        from ._project_grad import project_differentiable as project
    else:
        from .projection import project

    viewmat, K = camera_tensors(camera, gaussians.device)
    proj = project(gaussians.means, gaussians.quats, gaussians.scales(), opacities, viewmat, K,
                   camera.width, camera.height)
    return opacities * proj.compensation


def _check_mode(mode: str) -> None:
    if mode not in conventions.MODES:
        raise ValueError(f"unknown render mode {mode!r}; choose from {conventions.MODES}")


def _background(background, device: torch.device) -> torch.Tensor:
    if background is None:
        return torch.zeros(3, device=device)
    return torch.as_tensor(background, dtype=torch.float32, device=device)


def _rasterize(gaussians: Gaussians, camera: Camera, colours: torch.Tensor, background: torch.Tensor,
               backend: str, fixed: Gaussians | None = None, sh_degree: int | None = None,
               mode: str = "classic") -> RasterResult:
    """The backend's rasteriser on ``gaussians`` with the given per-Gaussian colours, and the
    ``fixed`` splats (no gradient) drawn with them."""
    viewmat, K = camera_tensors(camera, gaussians.device)
    opacities = _opacities(gaussians, camera, mode)
    radial = {"radial_order": True} if mode in conventions.RADIAL_MODES else {}
    if radial and backend == "gsplat":
        raise ValueError("gsplat sorts splats by camera z; render mode 'spark' needs backend 'cpu' or 'reference'")
    if fixed is not None and len(fixed):
        with torch.no_grad():
            fixed_colours = view_colors(fixed, camera, sh_degree)
            fixed_opacities = _opacities(fixed, camera, mode)
        if backend == "cpu":  # projects the fixed splats without autograd
            from .cpu import rasterize

            return rasterize(gaussians.means, gaussians.quats, gaussians.scales(), opacities, colours,
                             viewmat, K, camera.width, camera.height, background,
                             fixed=(fixed.means, fixed.quats, fixed.scales(), fixed_opacities, fixed_colours), **radial)
        gaussians = Gaussians.concat([fixed.detach(), gaussians])
        colours = torch.cat([fixed_colours, colours])
        opacities = torch.cat([fixed_opacities, opacities])
    return _backend(backend)(gaussians.means, gaussians.quats, gaussians.scales(), opacities, colours,
                             viewmat, K, camera.width, camera.height, background, **radial)


def footprints(gaussians: Gaussians, camera: Camera) -> tuple[torch.Tensor, torch.Tensor]:
    """(centres [N,2] in pixels, half-pixel convention; half-extents [N,2], 0 where culled):
    where on ``camera``'s image each Gaussian is binned, by the rasteriser's own culling."""
    from .cpu import footprints as cpu_footprints

    with torch.no_grad():
        viewmat, K = camera_tensors(camera, torch.device("cpu"))
        g = gaussians.detach().to("cpu")
        return cpu_footprints(g.means, g.quats, g.scales(), g.opacities(), viewmat, K, camera.width, camera.height)


def visible(gaussians: Gaussians, camera: Camera) -> torch.Tensor:
    """Indices of the Gaussians whose footprint reaches ``camera``'s image (in front, opaque
    enough, inside): a render of these alone is the render of all of them."""
    if len(gaussians) == 0:
        return torch.zeros(0, dtype=torch.long)
    _, radii = footprints(gaussians, camera)
    return torch.nonzero((radii > 0).all(-1)).squeeze(1).to(gaussians.device)


def footprint_box(gaussians: Gaussians, camera: Camera) -> tuple[int, int, int, int] | None:
    """(x0, y0, width, height) of the part of ``camera``'s image the Gaussians' footprints
    cover (None: none reaches it); a render of that crop holds all they draw."""
    if len(gaussians) == 0:
        return None
    centres, radii = footprints(gaussians, camera)
    on = (radii > 0).all(-1)
    if not bool(on.any()):
        return None
    lo = (centres[on] - radii[on]).floor().amin(0).clamp_min(0).long()
    hi = (centres[on] + radii[on]).ceil().amax(0).long()
    x0, y0 = int(lo[0]), int(lo[1])
    x1, y1 = min(int(hi[0]), camera.width), min(int(hi[1]), camera.height)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1 - x0, y1 - y0


def render(
    gaussians: Gaussians,
    camera: Camera,
    background: torch.Tensor | tuple[float, float, float] | None = None,
    *,
    backend: str | None = None,
    sh_degree: int | None = None,
    fixed: Gaussians | None = None,
    mode: str = "classic",
) -> RenderOutput:
    """Render ``gaussians`` from ``camera``: RGB [H,W,3], alpha [H,W], expected depth [H,W].

    Differentiable with respect to every Gaussian parameter (and the background).
    ``fixed``: more Gaussians drawn with them that take no gradient (frozen content; the
    cpu backend projects them without autograd). ``meta`` holds ``means2d`` (whose
    ``.grad`` densification reads), ``radii``, ``width``, ``height`` and ``n_cameras`` in
    the layout gsplat's strategies expect; with ``fixed``, they list the fixed ones first.
    ``mode``: "classic" (the conventions the scenes are fitted in), "antialiased" (gsplat's
    other mode, Mip-Splatting's) or "spark" (that one sorted by distance from the camera, as
    Spark draws by default; not on gsplat); see :mod:`.conventions`.
    """
    device = gaussians.device
    name = backend or default_backend()
    bg = _background(background, device)
    W, H = camera.width, camera.height
    if len(gaussians) == 0 and fixed is not None and len(fixed):
        gaussians, fixed = fixed.detach(), None
    if len(gaussians) == 0:
        rgb = bg.expand(H, W, 3).clone()
        zero = torch.zeros(H, W, device=device)
        return RenderOutput(rgb, zero, zero.clone(), {"width": W, "height": H, "n_cameras": 1})
    res = _rasterize(gaussians, camera, view_colors(gaussians, camera, sh_degree), bg, name, fixed, sh_degree, mode)
    return _output(res, W, H, name)


def _output(res: RasterResult, W: int, H: int, backend: str) -> RenderOutput:
    alpha = res.alpha
    depth = torch.where(alpha > 1e-6, res.depth_acc / alpha.clamp_min(1e-6), torch.zeros_like(alpha))
    meta = {
        "means2d": res.means2d,
        "radii": res.radii,
        "width": W,
        "height": H,
        "n_cameras": 1,
        "gaussian_ids": None,
        "backend": backend,
    }
    return RenderOutput(rgb=res.rgb, alpha=alpha, depth=depth, meta=meta)


def render_modes(gaussians: Gaussians, camera: Camera, modes: tuple[str, ...], background=None, *,
                 backend: str | None = None) -> dict[str, RenderOutput]:
    """``render(gaussians, camera, mode=m)`` for each of ``modes``, differentiable as it is;
    the cpu backend projects the splats once for all of them (a fit in two conventions pays
    for one projection and its backward, not three: the antialiased modes' opacity factor
    took a projection of its own)."""
    for mode in modes:
        _check_mode(mode)
    name = backend or default_backend()
    if name != "cpu" or len(gaussians) == 0:
        return {m: render(gaussians, camera, background, backend=name, mode=m) for m in modes}
    from .cpu import rasterize_modes

    g = gaussians
    bg = _background(background, g.device)
    viewmat, K = camera_tensors(camera, g.device)
    results = rasterize_modes(g.means, g.quats, g.scales(), g.opacities(), view_colors(g, camera), viewmat, K,
                              camera.width, camera.height, bg, tuple(modes))
    return {m: _output(r, camera.width, camera.height, name) for m, r in results.items()}


@torch.no_grad()
def render_many(gaussians: Gaussians, cameras: list[Camera], background=None, backend: str | None = None,
                mode: str = "classic") -> list[RenderOutput]:
    """Forward-only renders of several cameras (the viewer / evaluation path)."""
    return [render(gaussians, cam, background, backend=backend, mode=mode) for cam in cameras]


@torch.no_grad()
def coverage(gaussians: Gaussians, camera: Camera, *, backend: str | None = None) -> torch.Tensor:
    """[H,W] the classic render's alpha, 1 - prod(1 - alpha_i), for what needs only how covered
    each pixel is (hole searches). The CPU backend skips the colours and the depth sort, as
    coverage is the same in any order (faster than renders; docs/method.md, "Expansion", has
    the figures); it equals the render's alpha up to rounding
    wherever that is under 0.99 (see :mod:`._coverage`). Other backends render."""
    backend = backend or default_backend()
    if len(gaussians) == 0:
        return torch.zeros(camera.height, camera.width)
    if backend != "cpu":
        return render(gaussians, camera, backend=backend).alpha
    from .cpu import coverage as cpu_coverage

    g = gaussians.detach()
    viewmat, K = camera_tensors(camera, g.device)
    return cpu_coverage(g.means, g.quats, g.scales(), g.opacities(), viewmat, K, camera.width, camera.height)


def blend_weights(gaussians: Gaussians, camera: Camera, *, backend: str | None = None,
                  fixed: Gaussians | None = None) -> torch.Tensor:
    """[N] How many pixels' worth each Gaussian makes of the render from ``camera``: the sum
    over pixels of its blending weight alpha * T (they add up to the render's alpha sum).
    ``fixed``: the rest of the scene, drawn with them (it hides them or not), not weighed.

    The CPU backend sums them as it composites; the others read them off the gradient of the
    image with respect to a per-Gaussian colour (exact whatever the Gaussians' own colours).
    """
    if len(gaussians) == 0:
        return torch.zeros(0)
    backend = backend or default_backend()
    if backend == "cpu":  # the rasteriser sums the weights as it composites
        from .cpu import blend_weights as cpu_blend_weights

        with torch.no_grad():
            g = gaussians.detach()
            viewmat, K = camera_tensors(camera, g.device)
            rest = None if fixed is None or len(fixed) == 0 else (fixed.means, fixed.quats, fixed.scales(),
                                                                   fixed.opacities())
            return cpu_blend_weights(g.means, g.quats, g.scales(), g.opacities(), viewmat, K, camera.width,
                                     camera.height, fixed=rest)
    device = gaussians.device
    weighed = gaussians.detach()  # only the colours get a gradient
    colours = torch.zeros(len(gaussians), 3, device=device, requires_grad=True)
    res = _rasterize(weighed, camera, colours, torch.zeros(3, device=device), backend, fixed)
    (grad,) = torch.autograd.grad(res.rgb[..., 0].sum(), colours)
    return grad[:, 0]
