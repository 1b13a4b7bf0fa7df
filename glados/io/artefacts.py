"""How each kind of stage output is stored as plain files (no pickles).

text -> .txt, json -> .json, images -> PNGs, cameras -> JSON, arrays -> .npz,
gaussians -> our .ply, masks -> PNG + camera JSON. Every write is atomic.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import Camera
from .atomic import atomic_open, atomic_write_text
from .images import read_png, save_png
from .pixels import from_uint8, to_uint8
from .ply import read_ply, write_ply

__all__ = ["write_field", "read_field"]


def write_field(kind: str, folder: Path, name: str, value: Any) -> dict:
    """Write ``value`` under ``folder``; return the manifest entry that finds it again."""
    folder.mkdir(parents=True, exist_ok=True)
    if kind == "text":
        atomic_write_text(folder / f"{name}.txt", "" if value is None else str(value))
        return {"kind": kind, "files": [f"{name}.txt"], "none": value is None}
    if kind == "json":
        atomic_write_text(folder / f"{name}.json", json.dumps(value, indent=2))
        return {"kind": kind, "files": [f"{name}.json"]}
    if kind == "images":
        files = []
        for i, img in enumerate(value or []):
            fn = f"{name}_{i}.png"
            save_png(folder / fn, to_uint8(img))
            files.append(fn)
        return {"kind": kind, "files": files, "none": value is None}
    if kind == "cameras":
        data = {k: cam.to_dict() for k, cam in (value or {}).items()}
        atomic_write_text(folder / f"{name}.json", json.dumps(data, indent=2))
        return {"kind": kind, "files": [f"{name}.json"], "none": value is None}
    if kind == "arrays":
        with atomic_open(folder / f"{name}.npz") as fh:
            np.savez_compressed(fh, **{k: np.asarray(v) for k, v in (value or {}).items()})
        return {"kind": kind, "files": [f"{name}.npz"], "none": value is None}
    if kind == "gaussians":
        if value is None:
            return {"kind": kind, "files": [], "none": True}
        write_ply(folder / f"{name}.ply", value)
        return {"kind": kind, "files": [f"{name}.ply"]}
    raise ValueError(f"unknown artefact kind {kind!r}")


def read_field(folder: Path, entry: dict) -> Any:
    kind, files = entry["kind"], entry["files"]
    if entry.get("none"):
        return None
    if kind == "text":
        return (folder / files[0]).read_text()
    if kind == "json":
        return json.loads((folder / files[0]).read_text())
    if kind == "images":
        return [from_uint8(read_png(folder / f)) for f in files]
    if kind == "cameras":
        return {k: Camera.from_dict(v) for k, v in json.loads((folder / files[0]).read_text()).items()}
    if kind == "arrays":
        with np.load(folder / files[0], allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    if kind == "gaussians":
        return read_ply(folder / files[0])
    raise ValueError(f"unknown artefact kind {kind!r}")

