"""GLADOS: one 3D Gaussian Splatting scene from photos that share no pixels.

The public surface::

    from glados import Pipeline, SessionStore, InputSpec, load_config, render, Gaussians, Camera

Each name is imported on first use: importing any part of the library (the stages, the
renderer, the config) never pulls in the pipeline that drives them, and the command line's
session commands start without torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .camera import Camera
    from .pipeline import Pipeline
    from .render import render
    from .sessions.store import InputSpec, Session, SessionStore
    from .settings.config import Config
    from .settings.files import load_config
    from .splats import Gaussians

_HOMES = {"Pipeline": "pipeline", "SessionStore": "sessions.store", "Session": "sessions.store",
          "InputSpec": "sessions.store", "load_config": "settings.files", "Config": "settings.config",
          "render": "render", "Gaussians": "splats",
          "Camera": "camera"}
__all__ = list(_HOMES)


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module 'glados' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_HOMES[name]}", __name__), name)
