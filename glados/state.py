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
from .splats import Gaussians

__all__ = ["SceneState", "UserMask", "FIELD_KINDS"]


@dataclass
class UserMask:
    """A hole mask the user painted on a rendered view (non-zero = fill)."""

    camera: Camera
    mask: np.ndarray  # [H,W] bool
    id: str = ""


@dataclass
class SceneState:
    view_a: torch.Tensor                         # [H,W,3] float in [0,1], working copy
    view_b: torch.Tensor
    K_a: np.ndarray | None = None                # known intrinsics of the working copies
    K_b: np.ndarray | None = None
    seed: int = 0
    prompt: str | None = None
    candidates: list[torch.Tensor] | None = None
    scores: list[dict] | None = None
    anchor_index: int | None = None
    layouts: list[dict] | None = None            # per candidate: where it places B, its anchor's camera
    cameras: dict[str, Camera] | None = None     # "view_a", "view_b", "anchor", ...
    depths: dict[str, np.ndarray] | None = None  # per-view z-depth of the coarse stage
    gaussians: Gaussians | None = None
    reports: dict[str, Any] = field(default_factory=dict)  # per-stage JSON reports
    user_masks: list[UserMask] = field(default_factory=list)

    @property
    def anchor(self) -> torch.Tensor | None:
        if self.candidates is None or self.anchor_index is None:
            return None
        return self.candidates[self.anchor_index]


# How each output field is stored in a session (see session.py).
FIELD_KINDS = {
    "prompt": "text",
    "candidates": "images",
    "scores": "json",
    "anchor_index": "json",
    "layouts": "json",
    "cameras": "cameras",
    "depths": "arrays",
    "gaussians": "gaussians",
    "reports": "json",
}
