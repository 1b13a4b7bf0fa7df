"""Config fields that carry their one-line meaning, for ``glados --help-settings``."""

from __future__ import annotations

from dataclasses import field
from typing import Any

__all__ = ["setting", "section"]


def setting(default: Any, help: str) -> Any:
    """A setting with its default and what it means."""
    return field(default=default, metadata={"help": help})


def section(factory: Any, help: str) -> Any:
    """A table of settings (a nested dataclass) or a mapping, made fresh per config."""
    return field(default_factory=factory, metadata={"help": help})
