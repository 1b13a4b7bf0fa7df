"""Keeps loaded models resident, once each, and releases them on request.

Peers that moved every model between CPU and GPU on every call ran ~10x slower than
claimed; here a model is loaded on first use and stays until memory runs short (least
recently used goes first) or someone calls ``release``.
"""

from __future__ import annotations

import gc
import os
import threading
from collections import OrderedDict
from contextlib import contextmanager
from typing import Any, Callable, Iterator

__all__ = ["ModelManager", "MODELS", "offline", "available_memory_bytes"]

_OFFLINE_VARS = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE", "HF_DATASETS_OFFLINE", "DIFFUSERS_OFFLINE")


@contextmanager
def offline() -> Iterator[None]:
    """Hugging Face libraries may not touch the network inside this block."""
    saved = {k: os.environ.get(k) for k in _OFFLINE_VARS}
    for k in _OFFLINE_VARS:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def available_memory_bytes() -> int | None:
    try:
        for line in open("/proc/meminfo"):
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


class ModelManager:
    def __init__(self, min_free_bytes: int = 2 << 30, max_models: int | None = None):
        self.min_free_bytes = min_free_bytes
        self.max_models = max_models
        self._models: OrderedDict[str, Any] = OrderedDict()
        self._lock = threading.RLock()
        self.loads: dict[str, int] = {}  # how many times each key was loaded (for tests and logs)

    def get(self, key: str, loader: Callable[[], Any]) -> Any:
        """The model for ``key``, loading it with ``loader`` (offline) the first time."""
        with self._lock:
            if key in self._models:
                self._models.move_to_end(key)
                return self._models[key]
            self._make_room()
            with offline():
                model = loader()
            self._models[key] = model
            self.loads[key] = self.loads.get(key, 0) + 1
            return model

    def _make_room(self) -> None:
        while self._models:
            too_many = self.max_models is not None and len(self._models) >= self.max_models
            free = available_memory_bytes()
            low = free is not None and free < self.min_free_bytes
            if not (too_many or low):
                return
            self._evict_oldest()

    def _evict_oldest(self) -> None:
        key, _ = self._models.popitem(last=False)
        self._collect()

    @staticmethod
    def _collect() -> None:
        gc.collect()
        try:
            import torch

            if torch.cuda.is_available():
                torch.cuda.empty_cache()
        except ImportError:  # pragma: no cover
            pass

    def release(self, key: str) -> bool:
        with self._lock:
            found = self._models.pop(key, None) is not None
            if found:
                self._collect()
            return found

    def release_all(self) -> None:
        with self._lock:
            self._models.clear()
            self._collect()

    def resident(self) -> list[str]:
        with self._lock:
            return list(self._models)


MODELS = ModelManager()
