"""The report's layout section: where each candidate places view B, what the judge picked,
and what the best candidate (the one a person could pick) would have given."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

__all__ = ["layout_lines", "placed_right", "write_layout_report", "MIN_MATCHES"]

MIN_MATCHES = 30  # verified matches a candidate needs with each photo to bridge them


def _f(v: Any, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}f}" if isinstance(v, (int, float)) else str(v)


def _mid(m: dict[str, Any] | None) -> float | None:
    mids = [v["psnr"] for v in ((m or {}).get("mid_frames") or {}).values()]
    return sum(mids) / len(mids) if mids else None


def placed_right(rows: list[dict[str, Any]], rotation_deg: float = 15.0, baseline_deg: float = 30.0) -> bool:
    """Some candidate has B's rotation within ``rotation_deg`` and its direction from A
    within ``baseline_deg`` of the dataset's."""
    return any((r.get("rotation_error_deg") is not None and r["rotation_error_deg"] <= rotation_deg)
               and (r.get("baseline_error_deg") is not None and r["baseline_error_deg"] <= baseline_deg) for r in rows)


def layout_lines(results: list[dict[str, Any]]) -> list[str]:
    lines = ["## Layouts: where the bridge places view B", "",
             "Rotation errors are of B relative to A against the dataset's: *layout* is the rotation the "
             "candidate's layout encodes, *coarse* what the coarse stage recovered from it. The best candidate "
             "is the one whose layout is nearest the truth (what a person could pick); when it is not the "
             "judge's pick the coarse stage is run with it too. Mid PSNR is at the held-out frames after the "
             "coarse stage. Frame: both photos have a confident Manhattan frame. Baseline error: the angle "
             "between the direction from A to B a candidate says and the dataset's (n/a: B at A's spot).", "",
             "| scene | frame | candidates | judge pick | judge err ° layout / coarse | best | best err ° layout / "
             "coarse | mid PSNR judge | mid PSNR best | min matches A / B | a candidate ≤ 15° and baseline ≤ 30° |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        rows = r.get("layouts") or []
        if not rows:
            continue
        pick, best = r.get("judge_pick"), r.get("best_candidate")
        by = {row["candidate"]: row for row in rows}
        coarse = r.get("coarse only") or {}
        best_m = r.get("best candidate") or {}
        same = best_m.get("same_as_judge") or best is None or best == pick
        best_coarse = coarse if same else best_m
        judge_err = by.get(pick, {}).get("rotation_error_deg")
        best_err = by.get(best, {}).get("rotation_error_deg") if best is not None else None
        ma = min((row["matches_a"] for row in rows if row["matches_a"] is not None), default=None)
        mb = min((row["matches_b"] for row in rows if row["matches_b"] is not None), default=None)
        lines.append(
            f"| {r['scene']} | {'yes' if r.get('frame_confident') else 'no'} | {len(rows)} | {pick} | "
            f"{_f(judge_err)} / {_f(coarse.get('rotation_error_deg'))} | {_f(best)} | "
            f"{_f(best_err)} / {_f(best_coarse.get('rotation_error_deg'))} | {_f(_mid(coarse), 2)} | "
            f"{_f(_mid(best_coarse), 2)} | {_f(ma, 0)} / {_f(mb, 0)} | {'yes' if placed_right(rows) else 'no'} |")
    lines += ["", "Per candidate (a candidate with fewer than 30 verified matches with a photo is marked):", ""]
    for r in results:
        rows = r.get("layouts") or []
        if not rows:
            continue
        lines += [f"**{r['scene']}**", "", "| # | layout | score | matches A / B | rot. err ° | baseline err ° |",
                  "|---|---|---|---|---|---|"]
        for row in rows:
            weak = [k for k in ("matches_a", "matches_b") if (row[k] or 0) < MIN_MATCHES]
            mark = f" (under {MIN_MATCHES} with {' and '.join(k[-1].upper() for k in weak)})" if weak else ""
            lines.append(f"| {row['candidate']}{' (judge)' if row['candidate'] == r.get('judge_pick') else ''} | "
                         f"{row['layout']} | {_f(row['score'], 3)} | {row['matches_a']} / {row['matches_b']}{mark} | "
                         f"{_f(row['rotation_error_deg'])} | {_f(row.get('baseline_error_deg'))} |")
        lines.append("")
    return lines


def write_layout_report(results: list[dict[str, Any]], md: Path, header: dict[str, Any]) -> Path:
    """``glados eval --layouts-only``: the layout section alone, and its numbers as JSON."""
    md = Path(md)
    md.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"# GLADOS layouts — {header.get('title', 'scenes')}", ""]
    lines += [f"- {k}: {v}" for k, v in header.items() if k != "title"] + [""]
    lines += layout_lines(results)
    md.write_text("\n".join(lines) + "\n")
    md.with_suffix(".json").write_text(json.dumps({"header": header, "scenes": results}, indent=1, default=str))
    return md
