"""One small interface per role of the paper.

Images are float32 tensors [H,W,3] in [0, 1]; masks are bool tensors [H,W] (True =
fill); depths are float tensors [H,W] of camera z. Every role has a classical, weight-
free backend (``priors/classical``) and real adapters that load local weights.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

__all__ = [
    "PromptWriter", "AnchorGenerator", "AnchorJudge", "ScoreCard", "PointmapModel", "PairPointmaps",
    "DepthEstimator", "Inpainter", "ConsistencyDenoiser", "GridInpainter", "Upscaler", "PriorError", "AnchorCandidate",
]


class PriorError(RuntimeError):
    """A prior could not be built or run; the message says what it wanted."""


class PromptWriter(ABC):
    """P_vlm: one descriptive prompt of the space between two views."""

    @abstractmethod
    def describe(self, image_a: torch.Tensor, image_b: torch.Tensor) -> str: ...


@dataclass
class AnchorCandidate:
    """One bridge image and how it was made (its layout of the two views, for the report
    and the UI)."""

    image: torch.Tensor                                    # [H,W,3] in [0, 1]
    layout: dict[str, Any] = field(default_factory=dict)


class AnchorGenerator(ABC):
    """P_diff: M candidate images that overlap both views."""

    @abstractmethod
    def generate(self, image_a: torch.Tensor, image_b: torch.Tensor, prompt: str, m: int, seed: int,
                 K_a: np.ndarray | None = None, K_b: np.ndarray | None = None,
                 layouts: list | None = None) -> list[AnchorCandidate]:
        """``m`` candidates; or, given ``layouts`` (B's rotations that the photos' geometry
        allows, each with its anchor view: ``geometry.bridge_layout.RotationLayout``), one
        candidate per layout, unless the two photos overlap (then their measured geometry
        is the layout)."""


@dataclass
class ScoreCard:
    total: float                                      # in [0, 1], higher is better
    terms: dict[str, float] = field(default_factory=dict)  # per-term scores in [0, 1]
    details: dict[str, Any] = field(default_factory=dict)  # raw measurements for the UI

    def to_dict(self) -> dict[str, Any]:
        return {"total": self.total, "terms": self.terms, "details": self.details}


class AnchorJudge(ABC):
    """P_eval: how well each candidate bridges the two views."""

    @abstractmethod
    def score(self, image_a: torch.Tensor, image_b: torch.Tensor, candidates: list[torch.Tensor],
              layouts: list[dict] | None = None) -> list[ScoreCard]:
        """One card per candidate; ``layouts`` (one dict per candidate, where it places B)
        lets a judge check the placement itself."""


@dataclass
class PairPointmaps:
    """DUSt3R's output shape for an ordered pair (i, j): both pointmaps in i's camera frame."""

    pts_i: np.ndarray    # [H_i,W_i,3]
    pts_j: np.ndarray    # [H_j,W_j,3]
    conf_i: np.ndarray   # [H_i,W_i] >= 0 (0 = no information)
    conf_j: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)  # e.g. matches, relative pose, model used


class PointmapModel(ABC):
    """P_geo: pairwise pointmaps."""

    def new_scene(self) -> None:
        """A new scene starts: forget whatever per-view state earlier pairs left (a model
        whose answer for a pair depends on the pairs asked before it clears that here), so a
        scene's pairs answer as they would in a fresh process."""

    @abstractmethod
    def pair(self, image_i: torch.Tensor, image_j: torch.Tensor, K_i: np.ndarray | None = None,
             K_j: np.ndarray | None = None) -> PairPointmaps: ...


class DepthEstimator(ABC):
    """P_dpt: a depth map for any photo (metric if the model knows how, else up to scale)."""

    @abstractmethod
    def depth(self, image: torch.Tensor, K: np.ndarray | None = None) -> torch.Tensor: ...


class Inpainter(ABC):
    """P_inp: fill the masked pixels of an image."""

    @abstractmethod
    def inpaint(self, image: torch.Tensor, mask: torch.Tensor, prompt: str = "", seed: int = 0) -> torch.Tensor: ...


class ConsistencyDenoiser(ABC):
    """P_lcm for multi-view consistency sampling, driven step by step by the MCS loop.

    Works on a batch of N views at once; the loop owns the schedule position and asks
    for one step at a time (schedulers are stateful, so never one step per view)."""

    @abstractmethod
    def timesteps(self, schedule_steps: int, start_step: int) -> list[int]:
        """The timesteps from ``start_step`` noise down to clean, on a grid of ``schedule_steps``."""

    @abstractmethod
    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """[N,H,W,3] images -> latents."""

    @abstractmethod
    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """latents -> [N,H,W,3] images."""

    @abstractmethod
    def alpha_bar(self, t: int) -> float:
        """Cumulative signal fraction at timestep t."""

    @abstractmethod
    def predict(self, noisy: torch.Tensor, t: int, prompt: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(predicted clean latents x0, predicted noise eps) for the batch at t."""

    @abstractmethod
    def step(self, eps: torch.Tensor, t: int, noisy: torch.Tensor, index: int, generator: torch.Generator) -> torch.Tensor:
        """One scheduler step of the whole batch from t (the ``index``-th timestep)."""


class GridInpainter(ABC):
    """P_mgi: joint inpainting of a 2x2 grid whose photo cells stay untouched."""

    @abstractmethod
    def inpaint_grid(self, cells: list[torch.Tensor], masks: list[torch.Tensor], prompt: str, strength: float,
                     seed: int) -> list[torch.Tensor]:
        """``cells``: 4 images of one size (two rendered views, then views A and B);
        ``masks``: where to fill (all False for the photos). Returns the 4 cells; only
        masked pixels may differ from the input."""


class Upscaler(ABC):
    """P_up: super-resolution."""

    @abstractmethod
    def upscale(self, image: torch.Tensor, factor: int) -> torch.Tensor: ...
