"""How each kind of stage output is stored as plain files (no pickles).

text -> .txt, json -> .json, images -> PNGs, cameras -> JSON, arrays -> .npz,
gaussians -> our .ply, links -> links.json + each link's candidate PNGs, masks -> PNG +
camera JSON. Every write is atomic.

Entries of a version-1 session (two photos, see ``glados.sessions.migrate``) read through
the same function: ``legacy_keys`` renames view_a / view_b / anchor to a tour's names, and
kind ``links_v1`` makes the one link out of the old bridge stage's separate fields.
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
    if kind == "links":
        return _write_links(folder, name, value)
    if kind == "gaussians":
        if value is None:
            return {"kind": kind, "files": [], "none": True}
        write_ply(folder / f"{name}.ply", value)
        return {"kind": kind, "files": [f"{name}.ply"]}
    raise ValueError(f"unknown artefact kind {kind!r}")


def _write_links(folder: Path, name: str, links) -> dict:
    if links is None:
        return {"kind": "links", "files": [], "none": True}
    records, files = [], []
    for l, link in enumerate(links):
        names = []
        for i, img in enumerate(link.candidates or []):
            fn = f"{name}_{l}_{i}.png"
            save_png(folder / fn, to_uint8(img))
            names.append(fn)
        files += names
        records.append({"prompt": link.prompt, "candidates": names if link.candidates is not None else None,
                        "scores": link.scores, "anchor_index": link.anchor_index, "layouts": link.layouts,
                        "seed": link.seed, "overlap": link.overlap})
    atomic_write_text(folder / f"{name}.json", json.dumps(records, indent=2))
    return {"kind": "links", "files": [f"{name}.json"] + files,
            "candidates_per_link": [len(link.candidates or []) for link in links]}


def _read_links(folder: Path, entry: dict):
    from ..state import Link

    out = []
    for r in json.loads((folder / entry["files"][0]).read_text()):
        cands = None if r["candidates"] is None else [from_uint8(read_png(folder / f)) for f in r["candidates"]]
        out.append(Link(prompt=r["prompt"], candidates=cands, scores=r["scores"], anchor_index=r["anchor_index"],
                        layouts=r["layouts"], seed=int(r.get("seed", 0)), overlap=r.get("overlap")))
    return out


def _read_links_v1(folder: Path, entry: dict):
    """A version-1 bridge stage's separate fields, as the one link of a two-photo tour."""
    from ..state import Link

    fields = {f: read_field(folder, e) for f, e in entry["entries"].items()}
    return [Link(prompt=fields.get("prompt"), candidates=fields.get("candidates"), scores=fields.get("scores"),
                 anchor_index=fields.get("anchor_index"), layouts=fields.get("layouts"),
                 seed=int(entry.get("seed", 0)))]


def read_field(folder: Path, entry: dict) -> Any:
    value = _read(folder, entry)
    if entry.get("legacy_keys") and isinstance(value, dict):
        from ..tour import legacy_key

        value = {legacy_key(k): v for k, v in value.items()}
    return value


def _read(folder: Path, entry: dict) -> Any:
    kind, files = entry["kind"], entry["files"]
    if entry.get("none"):
        return None
    if kind == "links":
        return _read_links(folder, entry)
    if kind == "links_v1":
        return _read_links_v1(folder, entry)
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

