"""What the page writes: the stage bars, the candidates' score table and gallery, the status
line, the tour's order. Plain functions of the workflow's answers."""

from __future__ import annotations

import html
from pathlib import Path

from .layout_map import beside_map, layout_reading
from .page_files import page_file
from .workflow import BUILD_STAGES, Workflow

__all__ = ["bars", "layouts_of", "score_table", "gallery_items", "status_of", "building_status",
           "link_choices", "tour_items", "moved"]


def bars(fractions: dict[str, float], message: str = "") -> str:
    rows = []
    for name in BUILD_STAGES:
        f = fractions.get(name, 0.0)
        rows.append(f'<div class="stage-bar" data-stage="{name}"><span class="stage-name">{name}</span>'
                    f'<progress value="{f:.3f}" max="1"></progress><span class="stage-pct">{100 * f:.0f}%</span></div>')
    msg = f'<div class="stage-message">{html.escape(message)}</div>'
    return '<div class="stage-bars">' + "".join(rows) + msg + "</div>"


def layouts_of(cands: dict) -> list[dict | None]:
    return cands.get("layouts") or [None] * len(cands["images"])


def score_table(cands: dict) -> str:
    if cands.get("overlap"):
        o = cands["overlap"]
        return (f"These two photos overlap ({o.get('verified')} verified matches): they are placed by their own "
                "geometry and need no anchor.")
    lines = ["| # | score | support | consistency | seam | colour | texture | matches A / B | layout |",
             "|---|---|---|---|---|---|---|---|---|"]
    for i, (s, lay) in enumerate(zip(cands["scores"], layouts_of(cands))):
        t, d = s.get("terms", {}), s.get("details", {})
        mark = " **(chosen)**" if i == cands["anchor"] else (" (judge)" if i == cands["judge_pick"] else "")
        cells = [f"{t.get(k, float('nan')):.2f}" if k in t else "—" for k in ("support", "consistency", "seam",
                                                                                "colour", "texture")]
        match = f"{d.get('matches_a', '—')} / {d.get('matches_b', '—')}"
        reading = layout_reading(lay) if lay is not None else "—"
        lines.append(f"| {i}{mark} | {s['total']:.3f} | " + " | ".join(cells) + f" | {match} | {reading} |")
    return "\n".join(lines)


def gallery_items(cands: dict) -> list[tuple[str, str]]:
    """Each candidate beside a top-down map of its layout, captioned with the layout's reading
    and the judge's score (candidates of sessions without layouts: the image and the score)."""
    items = []
    for i, (img, s, lay) in enumerate(zip(cands["images"], cands["scores"], layouts_of(cands))):
        if lay is None:
            items.append((page_file(img), f"#{i}  score {s['total']:.2f}"))
        else:
            items.append((page_file(beside_map(img, lay)), f"#{i}  score {s['total']:.2f} · {layout_reading(lay)}"))
    return items


def status_of(workflow: Workflow, sid: str) -> str:
    summary = workflow.summary(sid)
    stages = " · ".join(f"{n}: {st}" for n, st in summary["stages"].items())
    return f"Session `{sid}` — {' + '.join(summary['inputs'])} — {stages}"


def building_status(sid: str, message: str, ahead: int | None = None) -> str:
    """The status line while a build waits or runs: which session (a page following a build
    it opened from a link must still say whose it is), then its place (the job's message
    while ``ahead`` is set) or how far it is."""
    return f"Session `{sid}` — {message}" if ahead is not None else f"Session `{sid}` — building: {message}"


def link_choices(n_photos: int) -> list[tuple[str, int]]:
    """The links of a tour of ``n_photos`` for the link picker: "photo 1 → photo 2", ..."""
    return [(f"photo {l + 1} → photo {l + 2}", l) for l in range(max(n_photos - 1, 1))]


def tour_items(paths: list[str]) -> list[tuple[str, str]]:
    """The tour's photos for its order gallery, captioned with their place and file name."""
    return [(p, f"{i + 1} · {Path(p).name}") for i, p in enumerate(paths)]


def moved(paths: list[str], index: int | None, step: int) -> tuple[list[str], int | None]:
    """``paths`` with the photo at ``index`` moved ``step`` places (kept inside the list), and
    its new index."""
    if index is None or not 0 <= index < len(paths):
        return list(paths), index
    to = min(max(index + step, 0), len(paths) - 1)
    out = list(paths)
    out.insert(to, out.pop(index))
    return out, to

