"""The photos' colours solved per direction before the last photo fit of overlapping photos."""

import numpy as np
import pytest
import torch

from glados.camera import Camera, look_at
from glados.fitting.fit import Frame
from glados.render import render
from glados.splats import Gaussians, Provenance
from glados.stages.common import psnr
from glados.stages.photo_colours import colours_from_photos


def _wall(w: int = 48, h: int = 32, f: float = 40.0, depth: float = 2.0):
    """A wall of splats a pixel apart, 0.6 px wide, with a pattern: (splats, camera)."""
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    cam = Camera(K, np.eye(4), w, h)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    pts = torch.stack([(xs.flatten() + 0.5 - w / 2) / f * depth, (ys.flatten() + 0.5 - h / 2) / f * depth,
                       torch.full((w * h,), depth)], -1)
    colours = (0.5 + 0.4 * torch.sin(xs.flatten()[:, None] / 3 + ys.flatten()[:, None] / 5
                                     + torch.tensor([0.0, 1.0, 2.0]))).clamp(0, 1)
    g = Gaussians.from_params(pts, torch.full((len(pts), 3), 0.6 * depth / f), colours, torch.full((len(pts),), 0.95))
    return g, cam


def _two_photos_that_disagree():
    """The wall from the front and from 20 degrees aside, the second a tint warmer (two of a
    tour's overlapping photos), and the wall in one grey at degree 1 (what the solve starts from)."""
    g, front = _wall()
    side = look_at((2.0 * np.sin(np.radians(20)), 0.0, 2.0 - 2.0 * np.cos(np.radians(20))), (0.0, 0.0, 2.0),
                   width=48, height=32, K=front.K)
    with torch.no_grad():
        photo = render(g, front).rgb
        warmer = (render(g, side).rgb + torch.tensor([0.12, 0.04, -0.08])).clamp(0, 1)
    frames = [Frame(photo, front, name="view_0"), Frame(warmer, side, name="view_1")]
    grey = g.with_sh_degree(1).clone()
    grey.sh = torch.zeros_like(grey.sh)
    return grey, frames


def _psnrs(g: Gaussians, frames: list[Frame]) -> list[float]:
    with torch.no_grad():
        return [psnr(render(g, f.camera).rgb, f.image) for f in frames]


def test_the_solve_meets_two_photos_that_disagree_with_a_colour_per_direction():
    grey, frames = _two_photos_that_disagree()
    everyone = torch.ones(len(grey), dtype=torch.bool)
    projected, info = colours_from_photos(grey, frames, everyone, steps=0)
    stepped, _ = colours_from_photos(grey, frames, everyone)
    start, once, after = _psnrs(grey, frames), _psnrs(projected, frames), _psnrs(stepped, frames)
    print(start, once, after)
    assert info["solved"] > 0.8 * len(grey) and info["steps"] == 0
    assert projected.sh[:, 1:4].abs().amax() > 0.1  # the colour turns with the direction
    for s, o, a in zip(start, once, after):
        # measured: 11.3 / 11.5 dB grey, 29.7 / 27.1 from the projection, 39.5 / 31.1 four steps on
        assert o > s + 10.0 and a > o + 2.0, (s, o, a)
    # one colour per splat (the projection at degree 0 would give each the mean of both) cannot
    flat = projected.clone()
    flat.sh = torch.cat([flat.sh[:, :1], torch.zeros_like(flat.sh[:, 1:])], 1)
    assert all(a > f + 3.0 for a, f in zip(after, _psnrs(flat, frames)))


def test_only_the_chosen_splats_that_a_photo_draws_are_solved():
    grey, frames = _two_photos_that_disagree()
    far = Gaussians.from_params(torch.tensor([[0.0, 0.0, -5.0]]), torch.full((1, 3), 0.05), torch.tensor([[0.2, 0.9, 0.1]]),
                                torch.tensor([0.9]), provenance=Provenance.generated("refine")).with_sh_degree(1)
    scene = Gaussians.concat([grey, far])
    chosen = torch.ones(len(scene), dtype=torch.bool)
    chosen[::2] = False
    out, info = colours_from_photos(scene, frames, chosen)
    assert torch.equal(out.sh[~chosen], scene.sh[~chosen])     # left out: exactly as they were
    assert torch.equal(out.sh[-1], scene.sh[-1])                 # behind the cameras: no photo asks
    assert info["solved"] <= int(chosen[:-1].sum()) and not torch.equal(out.sh[chosen], scene.sh[chosen])
    with pytest.raises(ValueError, match="degree-1"):
        colours_from_photos(grey.with_sh_degree(0), frames, chosen[:len(grey)])


def test_the_last_photo_fit_solves_the_colours_only_where_the_photos_overlap():
    from glados.stages.both_conventions import fit_both_conventions

    grey, frames = _two_photos_that_disagree()
    _, overlapping = fit_both_conventions(grey, frames, 1, view_dependent=True)
    _, disjoint = fit_both_conventions(grey.with_sh_degree(0), frames[:1], 1)
    assert overlapping["colours_solved"]["solved"] > 0
    assert disjoint["colours_solved"] is None
