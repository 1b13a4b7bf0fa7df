"""How well the bridge stage's layouts place view B: per candidate, the rotation of B its
layout encodes against the dataset's, and what the judge and a person could pick.

A layout's rotation is its ``R_b`` (vanishing-point hypotheses), the yaw of a
field-of-view guess, or, for photos that overlap, what the coarse stage measured.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry.layout import rotation_angle_deg
from ..geometry.panorama import yaw_matrix

__all__ = ["layout_rotation", "layout_table", "best_candidate"]


def layout_rotation(layout: dict | None) -> np.ndarray | None:
    """B's world-to-camera rotation with A as the world, as the layout says (None: not a rotation)."""
    if not layout:
        return None
    if "R_b" in layout:
        return np.array(layout["R_b"], float)
    if "yaw_b_deg" in layout:
        return yaw_matrix(float(layout["yaw_b_deg"])).T
    return None


def layout_table(layouts: list[dict] | None, scores: list[dict] | None, true_a: np.ndarray | None,
                 true_b: np.ndarray | None) -> list[dict[str, Any]]:
    """One row per candidate: its reading, the judge's total, its verified matches with each
    photo, and (with dataset poses) the error of the rotation its layout encodes."""
    rows = []
    true = None if true_a is None or true_b is None else true_b[:3, :3] @ true_a[:3, :3].T
    for i, lay in enumerate(layouts or []):
        card = (scores or [{}] * (i + 1))[i] if scores and i < len(scores) else {}
        details = card.get("details", {})
        R = layout_rotation(lay)
        rows.append({
            "candidate": i, "layout": lay.get("layout", ""), "source": lay.get("source", "field of view"
                                                                                if "yaw_b_deg" in lay else "overlap"),
            "score": card.get("total"), "matches_a": details.get("matches_a"), "matches_b": details.get("matches_b"),
            "rotation_error_deg": None if R is None or true is None else round(rotation_angle_deg(R, true), 2),
        })
    return rows


def best_candidate(rows: list[dict[str, Any]]) -> int | None:
    """The candidate whose layout is nearest the truth (what a person could pick)."""
    scored = [r for r in rows if r["rotation_error_deg"] is not None]
    return min(scored, key=lambda r: r["rotation_error_deg"])["candidate"] if scored else None
