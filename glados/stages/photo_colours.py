"""A colour per direction for the photos' splats, solved from the photos before their last fit.

Where a tour's photos overlap, one splat draws a pixel of two or three photos that disagree
(their depths and colours; a rotation a few tenths of a degree off moves a 512-px photo by
pixels). The last photo fit gives such splats degree-1 harmonics and finds them by Adam steps
from one colour, which is most of its work: on the bundled three-photo tour (tum_office_desk,
cpu preset) the photos came to it at 21.2 / 16.6 / 19.3 dB and it took 40 steps (63 s) to
pass 36 dB in each.

The colours alone are a linear least-squares problem once the splats' shapes are fixed: a
splat's colour seen along direction d is b(d) . c (b = the DC and degree-1 basis), and a
photo asks of it the blend-weighted mean of the pixels it draws. So:

1. per splat, c solves sum_k w_k b(d_k) b(d_k)^T c = sum_k w_k b(d_k) m_k, where w_k is the
   splat's blending weight summed over photo k and m_k that photo's mean under it (a splat
   seen by one photo takes its colour; by two or three, a colour per direction);
2. then a few Gauss-Newton steps on the photos' squared error, the per-splat 4x4 blocks of
   the same matrix standing in for the Hessian, half a step each (a pixel is shared by the
   splats that draw it, so a full step per splat overshoots: measured, it fell after one).

Measured on that tour (the scene before its last fit, stages re-run on one session): the
projection took the photos to 25.4 / 22.7 / 23.6 dB, four steps after it to 26.6 / 25.6 /
26.4 (3.8 s in all, cProfile of the stage); the fit from there stopped after 20 steps at
38.4 / 37.7 / 36.7 dB (from the 40 steps above). Beyond ~26 dB what is left is the splats'
shapes and opacities, which only the fit moves.
"""

from __future__ import annotations

import torch

from ..fitting.fit import Frame
from ..render import blend_weights, render, view_directions
from ..render.sh import C0, eval_sh
from ..splats import Gaussians

__all__ = ["colours_from_photos", "MIN_WEIGHT", "MAX_WEIGHT", "STEPS", "DAMPING"]

# A photo asks a colour of a splat that draws at least this many of its pixels' worth: less
# is a splat behind others or at the frame's edge, whose mean pixel says little.
MIN_WEIGHT = 0.3
# ... and weighs it by at most this many pixels, so a large splat seen by two photos is not
# made the colour of the one where it happens to cover more
MAX_WEIGHT = 4.0
# The degree-1 terms are pulled towards zero by this share of the DC term's weight: a splat
# two photos see from nearly one direction gets their mean, not a steep turn of colour.
TURN_PENALTY = 0.1
STEPS = 4
DAMPING = 0.5


def _basis(g: Gaussians, frame: Frame) -> torch.Tensor:
    """[N,4] the DC and degree-1 basis functions along each splat's direction from the camera:
    the renderer's own harmonics (:func:`glados.render.sh.eval_sh`) of each unit coefficient."""
    dirs = view_directions(g.means.detach(), frame.camera)
    columns = []
    for term in range(4):
        unit = torch.zeros(len(g), 4, 3)
        unit[:, term] = 1.0
        columns.append(eval_sh(unit, dirs, 1)[:, 0])
    return torch.stack(columns, -1)


def _drawn_sums(g: Gaussians, frame: Frame, backend: str | None) -> torch.Tensor:
    """[N,3] per splat, the sum over the frame's pixels of its blending weight times the
    pixel: the gradient of <render, image> with respect to a colour per splat."""
    dc = torch.zeros(len(g), 1, 3, requires_grad=True)  # colour 0.5 everywhere: the clamp at 0 passes it
    flat = Gaussians(**{**g.detach().tensors(), "sh": dc})
    (render(flat, frame.camera, backend=backend).rgb * frame.image).sum().backward()
    return dc.grad[:, 0] / C0


def colours_from_photos(g: Gaussians, frames: list[Frame], which: torch.Tensor, *, steps: int = STEPS,
                        damping: float = DAMPING, backend: str | None = None) -> tuple[Gaussians, dict]:
    """``g`` (degree 1 at least) with the DC and degree-1 colour of the splats in ``which``
    ([N] bool) that some frame asks a colour of solved from ``frames`` (see the module's
    docstring); the rest as they are. Returns the scene and how many splats were solved."""
    if g.sh_degree < 1:
        raise ValueError("colours_from_photos needs degree-1 harmonics at least (Gaussians.with_sh_degree)")
    n = len(g)
    normal = torch.zeros(n, 4, 4)
    target = torch.zeros(n, 4, 3)
    for frame in frames:
        weight = blend_weights(g.detach(), frame.camera, backend=backend)
        asked = weight > MIN_WEIGHT
        mean = _drawn_sums(g, frame, backend) / weight.clamp_min(1e-6)[:, None]
        w = torch.where(asked, weight.clamp(max=MAX_WEIGHT), torch.zeros(n))
        b = _basis(g, frame)
        normal += w[:, None, None] * b[:, :, None] * b[:, None, :]
        target += w[:, None, None] * b[:, :, None] * (mean - 0.5)[:, None, :]
    solved = which.to(torch.bool) & (normal[:, 0, 0] > 0)
    if not bool(solved.any()):
        return g, {"solved": 0, "steps": 0}
    penalty = torch.diag(torch.tensor([1e-4, TURN_PENALTY, TURN_PENALTY, TURN_PENALTY]))
    normal = normal[solved] + penalty * normal[solved, :1, :1]
    inverse = torch.linalg.inv(normal)
    sh = g.sh.detach().clone()
    sh[solved, :4] = inverse @ target[solved]
    for _ in range(steps):
        leaf = sh.clone().requires_grad_(True)
        current = Gaussians(**{**g.detach().tensors(), "sh": leaf})
        loss = sum(0.5 * (render(current, f.camera, backend=backend).rgb - f.image).square().sum() for f in frames)
        (grad,) = torch.autograd.grad(loss, [leaf])
        sh[solved, :4] -= damping * (inverse @ grad[solved, :4])
    out = g.clone()
    out.sh = sh
    return out, {"solved": int(solved.sum()), "steps": steps}
