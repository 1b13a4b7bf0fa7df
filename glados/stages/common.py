"""Small helpers the stages share: sizes, resampling, visibility tests."""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from ..camera import Camera
from ..fitting.fit import Frame
from ..render import blend_weights, footprint_box, render, visible
from ..splats import Gaussians, Provenance
from ..tour import TourPath, anchor_key, photo_keys, tour_path

if TYPE_CHECKING:
    from ..settings.config import Config
    from ..state import SceneState

__all__ = ["scene_size", "resize_image", "occludes_views", "psnr", "seen_by", "prune_visible_in", "unobserved_mask",
           "supervision", "photo_cameras", "photo_depths", "drop_hiding_photos", "push_behind", "behind_photos",
           "not_observed", "made_by",
           "path_cameras", "state_path", "nearest_link"]


def scene_size(size: tuple[int, int], long_side: int) -> tuple[int, int]:
    """(width, height) scaled so the long side is ``long_side`` (never enlarged)."""
    w, h = size
    s = min(1.0, long_side / max(w, h))
    return max(8, round(w * s)), max(8, round(h * s))


def resize_image(image: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    w, h = size
    if image.shape[1] == w and image.shape[0] == h:
        return image.clone()
    arr = image.detach().cpu().numpy().astype(np.float32)
    interp = cv2.INTER_AREA if w < image.shape[1] else cv2.INTER_LANCZOS4
    return torch.from_numpy(np.clip(cv2.resize(arr, (w, h), interpolation=interp), 0.0, 1.0))


IN_FRONT_MARGIN = 0.03  # a point this much nearer than a photo's surface hides it


def occludes_views(points: np.ndarray, cameras: list[Camera], depths: list[np.ndarray],
                   margin: float = IN_FRONT_MARGIN) -> np.ndarray:
    """Points that would sit in front of what a ground-truth view sees (and so hide it)."""
    hide = np.zeros(len(points), bool)
    for cam, depth in zip(cameras, depths):
        uv, z = cam.project(points.astype(np.float64))
        u = np.round(uv[:, 0]).astype(int)
        v = np.round(uv[:, 1]).astype(int)
        inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        d = np.full(len(points), np.inf)
        d[inside] = depth[v[inside], u[inside]]
        hide |= inside & (z < d * (1.0 - margin))
    return hide


def photo_cameras(state: "SceneState") -> list[Camera]:
    """The cameras of the photos (the ground-truth views), in the tour's order."""
    return [state.cameras[k] for k in photo_keys(len(state.photos))]


def photo_depths(gaussians: Gaussians, cameras: list[Camera], backend=None) -> list[np.ndarray]:
    """The scene's rendered depth in each photo's view: what new content must stay behind."""
    with torch.no_grad():
        return [render(gaussians, c, backend=backend).depth.numpy() for c in cameras]


def drop_hiding_photos(new: Gaussians, cameras: list[Camera], depths: list[np.ndarray]) -> tuple[Gaussians, int]:
    """``new`` without the splats that would sit in front of what a photo sees (generated
    content must never paint over a photo); and how many were dropped."""
    if not len(new):
        return new, 0
    hide = occludes_views(new.means.numpy(), cameras, depths)
    return new.select(torch.from_numpy(~hide)), int(hide.sum())


def push_behind(g: Gaussians, origin: Camera, cam: Camera, depth: np.ndarray,
                unless_like: tuple[torch.Tensor, float] | None = None, margin: float = 0.05) -> tuple[Gaussians, int]:
    """Move splats seen from ``origin`` that hide ``cam``'s surface (in front of its ``depth``
    by more than ``margin``) back along their ``origin`` rays until they are behind it. From
    ``origin`` they cover the same pixels (the scale grows with the distance). ``unless_like``
    (the photo, a tolerance): splats of about the photo's colour where they land stay (the
    coarse stage's remedy for depths that disagree where two photos overlap)."""
    means = g.means.detach().numpy().astype(np.float64)
    centre = origin.center
    rgb = g.rgb().detach().numpy() if unless_like is not None else None
    factor = np.ones(len(g))
    moved = np.zeros(len(g), bool)
    for _ in range(3):
        pts = centre + (means - centre) * factor[:, None]
        uv, z = cam.project(pts)
        u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        d = np.full(len(g), np.inf)
        d[inside] = depth[v[inside], u[inside]]
        hides = inside & (z < d * (1 - margin))
        if unless_like is not None:
            image, tol = unless_like
            wrong = np.zeros(len(g), bool)
            wrong[inside] = np.abs(rgb[inside] - image.numpy()[v[inside], u[inside]]).mean(-1) > tol
            hides &= wrong
        if not hides.any():
            break
        factor[hides] *= np.clip(d[hides] * (1 + margin) / np.maximum(z[hides], 1e-9), 1.0, 10.0)
        moved |= hides
    if not moved.any():
        return g, 0
    out = g.clone()
    out.means = torch.from_numpy((centre + (means - centre) * factor[:, None]).astype(np.float32))
    out.log_scales = out.log_scales + torch.from_numpy(np.log(factor).astype(np.float32))[:, None]
    return out, int(moved.sum())


def behind_photos(new: Gaussians, origin: Camera, cameras: list[Camera],
                  depths: list[np.ndarray]) -> tuple[Gaussians, dict[str, int]]:
    """Generated splats lifted from ``origin``'s view, with those that would sit in front of a
    photo's surface moved back along their rays behind it, and those that still would dropped.
    A hole in a view off the photos is most often a crack in a surface a photo sees (its splats,
    about a pixel each from the photo, part when seen from aside): the ray through it goes on to
    that surface, so the fill belongs there; the depth given to it stops short (strecha_fountain's
    tour, one expansion view: 16,505 of 23,964 fill splats were in front of a photo's surface)."""
    pushed = 0
    for cam, depth in zip(cameras, depths):
        new, n = push_behind(new, origin, cam, depth, margin=IN_FRONT_MARGIN)
        pushed += n
    new, dropped = drop_hiding_photos(new, cameras, depths)
    return new, {"pushed_behind_photos": pushed, "dropped_hiding_photos": dropped}


def not_observed(g: Gaussians) -> torch.Tensor:
    """Observed content was fitted to its photo by the coarse stage and stays as it is;
    what multi-view consistency sampling fits is everything else."""
    return ~Provenance.is_observed(g.provenance)


def made_by(g: Gaussians, *stages: str) -> torch.Tensor:
    """The Gaussians generated by the given stages: what a stage that adds content fits.
    (Refitting the anchor's splats to one newly filled view at a time makes them less
    consistent across views; consistency is what MCS fits them for.)"""
    mask = torch.zeros(len(g), dtype=torch.bool)
    for stage in stages:
        mask |= g.provenance == Provenance.generated(stage)
    return mask


def state_path(state: "SceneState", n: int) -> TourPath:
    """``n`` poses per link through every photo's camera in order (LERP of the centres,
    SLERP of the rotations), and the link of each."""
    return tour_path(photo_cameras(state), n)


def nearest_link(photos: list[Camera], cam: Camera) -> int:
    """The link whose stretch of path (between its two photos' centres) passes nearest
    ``cam``'s centre: the photos a view anywhere in the scene is filled beside."""
    c = cam.center
    best, best_d = 0, np.inf
    for link, (a, b) in enumerate(zip(photos[:-1], photos[1:])):
        ab = b.center - a.center
        t = float(np.clip(np.dot(c - a.center, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
        d = float(np.linalg.norm(c - (a.center + t * ab)))
        if d < best_d:
            best, best_d = link, d
    return best


def path_cameras(state: "SceneState", n: int) -> list[Camera]:
    """The poses of :func:`state_path`: with two photos, ``n`` poses from the first to the second."""
    return state_path(state, n).cameras


def psnr(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    err = (a.detach().float() - b.detach().float()) ** 2
    if mask is not None:
        err = err[mask.bool()]
    mse = float(err.mean())
    return float("inf") if mse == 0 else -10.0 * float(np.log10(mse))


def seen_by(gaussians, cameras: list[Camera], threshold: float, backend=None) -> torch.Tensor:
    """[N] bool: the Gaussians whose blending weights in any of ``cameras`` sum to more than
    ``threshold`` pixels."""
    seen = torch.zeros(len(gaussians), dtype=torch.bool)
    for cam in cameras:
        seen |= blend_weights(gaussians, cam, backend=backend) > threshold
    return seen


def seen_among(gaussians, which: torch.Tensor, cameras: list[Camera], threshold: float, backend=None) -> torch.Tensor:
    """``seen_by`` for the Gaussians flagged in ``which`` only (the others hide them or not):
    a camera none of them reaches costs nothing, and only the crop they reach is rendered."""
    seen = torch.zeros(len(gaussians), dtype=torch.bool)
    asked = torch.nonzero(which).squeeze(1)
    if len(asked) == 0:
        return seen
    them, rest = gaussians.select(asked), gaussians.select(~which)
    for cam in cameras:
        box = footprint_box(them, cam)
        if box is None:
            continue
        crop = cam.cropped(*box)
        near = visible(them, crop)
        w = blend_weights(them.select(near), crop, backend=backend, fixed=rest.select(visible(rest, crop)))
        seen[asked[near[w > threshold]]] = True
    return seen


def prune_visible_in(gaussians, cameras: list[Camera], which: torch.Tensor, max_weight: float = 0.25, backend=None):
    """Drop the Gaussians flagged in ``which`` that show in any of ``cameras`` (the
    ground-truth views: generated content must not paint over a photo), also those whose
    centre lies outside the photo: their footprint can still reach into it."""
    drop = seen_among(gaussians, which.to(torch.bool), cameras, max_weight, backend)
    return gaussians.select(~drop), int(drop.sum())


def unobserved_mask(gaussians, camera: Camera, threshold: float, backend=None) -> torch.Tensor:
    """Pixels of ``camera`` that the observed Gaussians do not cover: where an anchor
    shows something of its own (elsewhere it only repeats the photos, resampled)."""
    observed = gaussians.select(Provenance.is_observed(gaussians.provenance))
    with torch.no_grad():
        return render(observed, camera, backend=backend).alpha < threshold


def supervision(state: "SceneState", cfg: "Config") -> list[Frame]:
    """The ground-truth views, and each link's anchor where it shows what they do not, as
    fitting frames at the scene size."""
    frames = []
    for key, photo in zip(photo_keys(len(state.photos)), state.photos):
        cam = state.cameras[key]
        frames.append(Frame(resize_image(photo, (cam.width, cam.height)), cam, weight=2.0, name=key))
    for link, anchor in enumerate(state.anchors()):
        key = anchor_key(link)
        if anchor is None or key not in state.cameras:
            continue
        cam = state.cameras[key]
        own = unobserved_mask(state.gaussians, cam, cfg.cover_alpha, cfg.render_backend)
        frames.append(Frame(resize_image(anchor, (cam.width, cam.height)), cam, mask=own, weight=1.0, name=key))
    return frames
