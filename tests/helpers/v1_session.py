"""Rewrite a session folder into the layout GLADOS wrote before tours (manifest version 1):
two photos ``view_a`` / ``view_b`` (inputs/original_a.*, inputs/view_a.png), choices
``prompt`` / ``anchor`` / ``bridge_seed``, the bridge stage's outputs as separate fields
(prompt.txt, candidates_<i>.png, scores.json, anchor_index.json, layouts.json) and the
coarse stage's cameras and depths keyed ``view_a`` / ``view_b`` / ``anchor``.

``tests/data/manifest_v1.json`` is a manifest the version-1 code wrote (commit 5dcde82,
test preset): the test checks this rewrite has its shape.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from glados.io.artefacts import read_field, write_field

OLD_NAMES = {"view_0": "view_a", "view_1": "view_b", "anchor_0": "anchor"}


def _rename_keys(folder: Path, entry: dict, kind: str, field: str) -> dict:
    value = read_field(folder, entry)
    for f in entry["files"]:
        (folder / f).unlink()
    return write_field(kind, folder, field, {OLD_NAMES[k]: v for k, v in value.items()})


def to_v1_layout(session_dir: Path) -> dict:
    """Rewrite ``session_dir`` (two photos, the current layout) in place; returns the manifest."""
    m = json.loads((session_dir / "manifest.json").read_text())
    assert m["version"] == 2 and len(m["inputs"]) == 2
    inputs = {}
    for new_key, old_key, tag in (("view_0", "view_a", "a"), ("view_1", "view_b", "b")):
        entry = dict(m["inputs"][new_key])
        original = session_dir / entry["original"]
        moved = original.with_name(f"original_{tag}{original.suffix}")
        original.rename(moved)
        (session_dir / entry["working"]).rename(session_dir / f"inputs/{old_key}.png")
        entry.update(original=f"inputs/{moved.name}", working=f"inputs/{old_key}.png")
        inputs[old_key] = entry
    m["inputs"] = inputs
    link = m["choices"]["links"][0]
    m["choices"] = {"prompt": link["prompt"], "anchor": link["anchor"], "bridge_seed": link["bridge_seed"],
                    "masks": m["choices"]["masks"]}
    bridge = m["stages"]["bridge"]
    if bridge.get("run"):
        folder = session_dir / "stages" / "bridge" / bridge["run"]
        (ln,) = read_field(folder, bridge["outputs"]["links"])
        for f in bridge["outputs"]["links"]["files"]:
            (folder / f).unlink()
        reports = bridge["outputs"]["reports"]
        bridge["outputs"] = {
            "prompt": write_field("text", folder, "prompt", ln.prompt),
            "candidates": write_field("images", folder, "candidates", ln.candidates),
            "scores": write_field("json", folder, "scores", ln.scores),
            "anchor_index": write_field("json", folder, "anchor_index", ln.anchor_index),
            "layouts": write_field("json", folder, "layouts", ln.layouts),
            "reports": reports,
        }
    coarse = m["stages"]["coarse"]
    if coarse.get("run"):
        folder = session_dir / "stages" / "coarse" / coarse["run"]
        outs = coarse["outputs"]
        outs["cameras"] = _rename_keys(folder, outs["cameras"], "cameras", "cameras")
        outs["depths"] = _rename_keys(folder, outs["depths"], "arrays", "depths")
    m["version"] = 1
    (session_dir / "manifest.json").write_text(json.dumps(m, indent=2))
    return m


def copy_session(src: Path, dst_root: Path) -> Path:
    dst = dst_root / src.name
    shutil.copytree(src, dst)
    return dst
