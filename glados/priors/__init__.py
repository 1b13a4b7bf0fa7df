"""The paper's models, one small interface per role (``base``), classical defaults
(``classical/``), real adapters (``adapters/``), built from the config (``registry``)."""

from .base import PriorError
from .registry import Priors, build_priors

__all__ = ["build_priors", "Priors", "PriorError"]
