"""Manifests of older versions, read as the current one (in memory; the files stay).

Version 1 (before tours) had exactly two photos, ``view_a`` and ``view_b``, one anchor
and the bridge stage's outputs as separate fields. Version 2 names photos by index and
keeps one record per link. A version-1 session opens as a two-photo tour: its inputs
become ``view_0`` / ``view_1``, its choices link 0's, its bridge outputs the one link
(entry kind ``links_v1``), and its cameras and depths are read with the new names
(``legacy_keys``). The next save writes the manifest as version 2; the stage folders
are never rewritten, so an older GLADOS reading it back is not supported.
"""

from __future__ import annotations

import copy
from typing import Any

from ..tour import LEGACY_KEYS

__all__ = ["MANIFEST_VERSION", "migrate_manifest", "candidates_per_link"]

MANIFEST_VERSION = 2
_V1_BRIDGE_FIELDS = ("prompt", "candidates", "scores", "anchor_index", "layouts")


def _v1_to_v2(m: dict[str, Any]) -> dict[str, Any]:
    m = copy.deepcopy(m)
    m["inputs"] = {LEGACY_KEYS[k]: v for k, v in m["inputs"].items()}
    old = m["choices"]
    m["choices"] = {"links": [{"prompt": old.get("prompt"), "anchor": old.get("anchor"),
                               "bridge_seed": int(old.get("bridge_seed", 0) or 0)}],
                    "masks": old.get("masks", [])}
    bridge = m["stages"].get("bridge", {})
    outs = bridge.get("outputs") or {}
    if any(f in outs for f in _V1_BRIDGE_FIELDS):
        entries = {f: outs.pop(f) for f in _V1_BRIDGE_FIELDS if f in outs}
        seed = (bridge.get("report") or {}).get("seed", 0)
        outs["links"] = {"kind": "links_v1", "entries": entries, "seed": int(seed or 0),
                         "files": [f for e in entries.values() for f in e.get("files", [])],
                         "candidates_per_link": [len(entries.get("candidates", {}).get("files", []))]}
        bridge["outputs"] = outs
    for name in ("coarse",):
        for field in ("cameras", "depths"):
            entry = (m["stages"].get(name, {}).get("outputs") or {}).get(field)
            if entry is not None:
                entry["legacy_keys"] = True
    m["version"] = 2
    m["migrated_from"] = 1
    return m


def migrate_manifest(m: dict[str, Any]) -> dict[str, Any]:
    """``m`` as a current manifest (a copy when it was older; ``m`` itself when current)."""
    version = int(m.get("version", 1))
    if version > MANIFEST_VERSION:
        raise ValueError(f"the session was written by a newer GLADOS (manifest version {version}; "
                         f"this one reads up to {MANIFEST_VERSION})")
    if version == 1:
        m = _v1_to_v2(m)
    return m


def candidates_per_link(bridge_outputs: dict[str, Any]) -> list[int]:
    """How many candidates each link's bridge made, from its manifest entry."""
    entry = (bridge_outputs or {}).get("links")
    return list(entry.get("candidates_per_link", [])) if entry else []
