"""The plain data that flows through the stages.

A stage receives a :class:`SceneState` and returns a new one (``dataclasses.replace``);
the pipeline persists the fields the stage declares as its outputs and rebuilds the
state from the session folder before every stage, so a resumed run sees exactly what
an uninterrupted one would.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .camera import Camera
from .io.placement import Placement
from .splats import Gaussians

__all__ = ["SceneState", "Link", "UserMask", "FIELD_KINDS"]


@dataclass
class UserMask:
    """A hole mask the user painted on a rendered view (non-zero = fill)."""

    camera: Camera
    mask: np.ndarray  # [H,W] bool
    id: str = ""


@dataclass
class Link:
    """What the bridge stage made for two consecutive photos of the tour: its prompt, the M
    candidate anchors, the judge's scores, the picked anchor and each candidate's layout."""

    prompt: str | None = None
    candidates: list[torch.Tensor] | None = None
    scores: list[dict] | None = None
    anchor_index: int | None = None
    layouts: list[dict] | None = None            # per candidate: where it places B, its anchor's camera
    seed: int = 0                                # the seed its candidates were drawn with
    # the photos overlap (verified matches): the link is their measured geometry, without anchor
    overlap: dict | None = None

    @property
    def anchor(self) -> torch.Tensor | None:
        if not self.candidates or self.anchor_index is None:
            return None
        return self.candidates[self.anchor_index]

    @property
    def layout(self) -> dict | None:
        """The picked candidate's layout (None before layouts)."""
        if not self.layouts or self.anchor_index is None or self.anchor_index >= len(self.layouts):
            return None
        return self.layouts[self.anchor_index]


@dataclass
class SceneState:
    photos: list[torch.Tensor]                   # [H,W,3] float in [0,1], working copies, tour order
    Ks: list[np.ndarray | None] = field(default_factory=list)  # known intrinsics of the working copies
    seed: int = 0
    # photo l -> photo l + 1: the bridge stage's outputs; its input is only each link's user
    # prompt (or None) and seed, set by the pipeline
    links: list[Link] | None = None
    cameras: dict[str, Camera] | None = None     # "view_0", ..., "anchor_0", ... (see glados.tour)
    depths: dict[str, np.ndarray] | None = None  # per-view z-depth of the coarse stage
    gaussians: Gaussians | None = None
    reports: dict[str, Any] = field(default_factory=dict)  # per-stage JSON reports
    user_masks: list[UserMask] = field(default_factory=list)
    placement: Placement | None = None           # where the author says the photos were taken

    def __post_init__(self) -> None:
        if len(self.photos) < 2:
            raise ValueError(f"a scene needs at least two photos, got {len(self.photos)}")
        if not self.Ks:
            self.Ks = [None] * len(self.photos)
        if len(self.Ks) != len(self.photos):
            raise ValueError(f"{len(self.Ks)} intrinsics for {len(self.photos)} photos")

    @property
    def n_links(self) -> int:
        return len(self.photos) - 1

    def link_photos(self, link: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.photos[link], self.photos[link + 1]

    def link_Ks(self, link: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        return self.Ks[link], self.Ks[link + 1]

    def anchors(self) -> list[torch.Tensor | None]:
        """Each link's picked anchor (None before the bridge stage, and for a link whose photos
        overlap)."""
        return [ln.anchor for ln in self.links] if self.links else [None] * self.n_links

    def view_images(self) -> dict[str, torch.Tensor]:
        """Every view's picture by key: the photos ("view_0", ...) and each link's picked
        anchor ("anchor_0", ...) where it has one."""
        from .tour import anchor_key, photo_key

        images = {photo_key(i): p for i, p in enumerate(self.photos)}
        images.update({anchor_key(l): a for l, a in enumerate(self.anchors()) if a is not None})
        return images

    def prompt_of(self, link: int) -> str:
        return (self.links[link].prompt if self.links else None) or ""


# How each output field is stored in a session (see session.py).
FIELD_KINDS = {
    "links": "links",
    "cameras": "cameras",
    "depths": "arrays",
    "gaussians": "gaussians",
    "reports": "json",
}
