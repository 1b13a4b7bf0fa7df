"""The photos are a hard constraint: no splat that is not a photo's own may show in a
photo's view.

Every stage that adds or moves content (the anchor's splats, expansion, MCS, refinement,
a user's painted fill) passes through ``guard_photos`` before it is saved, and so does
every export: a splat made by the anchor or generated whose blending weights in view A or
view B sum to more than ``bound`` pixels is removed (not frozen: frozen, it would still
paint over the photo).
"""

from __future__ import annotations

from typing import Callable

import torch

from ..camera import Camera
from ..splats import Gaussians, Provenance
from .common import seen_among

__all__ = ["guard_photos", "photo_intrusions", "until_unseen"]

MAX_ROUNDS = 6


def photo_intrusions(gaussians: Gaussians, cameras: list[Camera], bound: float, backend=None) -> torch.Tensor:
    """[N] bool: the splats that are not a photo's own and show in one of the photos' views
    ``cameras`` with blending weights summing to more than ``bound`` pixels."""
    return seen_among(gaussians, ~Provenance.is_observed(gaussians.provenance), cameras, bound, backend)


def until_unseen(gaussians: Gaussians, asked: Callable[[Gaussians], torch.Tensor], cameras: list[Camera],
                 bound: float, resolve: Callable[[Gaussians, torch.Tensor], Gaussians],
                 backend=None) -> tuple[Gaussians, int]:
    """Flag the ``asked`` splats that show in ``cameras`` with blending weights over
    ``bound`` pixels and ``resolve`` them (remove, restore); what they hid may show now,
    so weigh again, at most ``MAX_ROUNDS`` times. Returns the scene and how many were resolved."""
    resolved = 0
    for _ in range(MAX_ROUNDS):
        flagged = seen_among(gaussians, asked(gaussians), cameras, bound, backend)
        if not bool(flagged.any()):
            break
        gaussians, resolved = resolve(gaussians, flagged), resolved + int(flagged.sum())
    return gaussians, resolved


def guard_photos(gaussians: Gaussians, cameras: list[Camera], bound: float | None,
                 backend=None) -> tuple[Gaussians, int]:
    """``gaussians`` without the splats ``photo_intrusions`` flags, and how many went
    (``bound`` None: the guard is off). A layer of intruders hides the ones behind it, so
    the guard weighs again after each removal, until none is over the bound."""
    if bound is None or len(gaussians) == 0:
        return gaussians, 0
    return until_unseen(gaussians, lambda g: ~Provenance.is_observed(g.provenance), cameras, bound,
                        lambda g, drop: g.select(~drop), backend)
