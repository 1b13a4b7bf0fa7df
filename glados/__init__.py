"""GLADOS: one 3D Gaussian Splatting scene from photos that share no pixels.

The public surface::

    from glados import Pipeline, SessionStore, InputSpec, load_config, render, Gaussians, Camera

``Pipeline`` is imported on first use, so that importing any part of the library (the
stages, the renderer, the config) never pulls in the pipeline that drives them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .camera import Camera
from .config import Config
from .config_files import load_config
from .render import render
from .session import InputSpec, Session, SessionStore
from .splats import Gaussians

if TYPE_CHECKING:
    from .pipeline import Pipeline

__all__ = ["Pipeline", "SessionStore", "Session", "InputSpec", "load_config", "Config", "render", "Gaussians",
           "Camera"]


def __getattr__(name: str) -> Any:
    if name == "Pipeline":
        from .pipeline import Pipeline

        return Pipeline
    raise AttributeError(f"module 'glados' has no attribute {name!r}")
