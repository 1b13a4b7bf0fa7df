"""Keys for memos of work on arrays: the same pixels give the same key."""

from __future__ import annotations

import hashlib

import numpy as np

__all__ = ["content_key"]


def content_key(arr: np.ndarray) -> tuple:
    """(shape, sha1 of every byte): two arrays share a key only when their contents are equal."""
    return (arr.shape, hashlib.sha1(np.ascontiguousarray(arr).tobytes()).hexdigest())
