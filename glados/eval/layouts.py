"""How well the bridge stage's layouts place view B: per candidate, the rotation of B its
layout encodes against the dataset's, and what the judge and a person could pick.

A layout's rotation is its ``R_b`` (vanishing-point hypotheses), the yaw of a
field-of-view guess, or, for photos that overlap, what the coarse stage measured; where it
stands B away from A (``centre_b``), the angle between its direction from A to B and the
dataset's is reported too.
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
    true_centre = None if true is None else _centre_b(true_b @ np.linalg.inv(true_a))
    for i, lay in enumerate(layouts or []):
        card = (scores or [{}] * (i + 1))[i] if scores and i < len(scores) else {}
        details = card.get("details", {})
        R = layout_rotation(lay)
        rows.append({
            "candidate": i, "layout": lay.get("layout", ""), "source": lay.get("source", "field of view"
                                                                                if "yaw_b_deg" in lay else "overlap"),
            "score": card.get("total"), "matches_a": details.get("matches_a"), "matches_b": details.get("matches_b"),
            "rotation_error_deg": None if R is None or true is None else round(rotation_angle_deg(R, true), 2),
            "baseline_error_deg": _baseline_error(lay, true_centre),
        })
    return rows


def _centre_b(b_in_a: np.ndarray) -> np.ndarray:
    return -b_in_a[:3, :3].T @ b_in_a[:3, 3]


def _baseline_error(layout: dict, true_centre: np.ndarray | None) -> float | None:
    """Angle between the direction from A to B that the layout says and the dataset's (None:
    the layout stands B at A's spot, or no poses)."""
    centre = np.asarray(layout.get("centre_b", (0.0, 0.0, 0.0)), float)
    if true_centre is None or np.linalg.norm(centre) == 0 or np.linalg.norm(true_centre) == 0:
        return None
    cosine = centre @ true_centre / np.linalg.norm(centre) / np.linalg.norm(true_centre)
    return round(float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))), 2)


def best_candidate(rows: list[dict[str, Any]]) -> int | None:
    """The candidate whose layout is nearest the truth (what a person could pick)."""
    scored = [r for r in rows if r["rotation_error_deg"] is not None]
    return min(scored, key=lambda r: r["rotation_error_deg"])["candidate"] if scored else None
