"""Writing the evaluation: markdown tables, a JSON file of every number, a contact
sheet and a path video per scene, and plots drawn with Pillow (no plotting stack)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image, ImageDraw

from ..io.video import render_path_video
from ..io.pixels import to_uint8
from ..render import render
from ..stages import STAGES
from ..stages.common import resize_image
from .protocol import finite_mean
from .report_between import between_lines, between_sheet
from .report_layouts import layout_lines

__all__ = ["write_report", "contact_sheet", "line_plot", "VARIANTS"]

VARIANTS = ("full", "coarse only", "no anchor")
# A is the first photo, B the last (a pair's two; a tour's per-photo numbers are in their own table)
COLUMNS = [("fail", None), ("PSNR A", "psnr_first"), ("PSNR B", "psnr_last"), ("SSIM A", "ssim_first"),
           ("SSIM B", "ssim_last"), ("holes %", "holes"), ("Photo", "photo"), ("consistency", "consistency"),
           ("generated area", None), ("rot. err °", "rotation_error_deg"), ("mid PSNR", None)]


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, str):
        return v
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else "n/a"
    return f"{v:.{digits}f}"


def per_photo(m: dict[str, Any], metric: str = "psnr") -> list[float]:
    """``metric`` at each photo's view, in the tour's order (``psnr_view_0``, ...)."""
    out, i = [], 0
    while f"{metric}_view_{i}" in m:
        out.append(m[f"{metric}_view_{i}"])
        i += 1
    return out


def _with_ends(m: dict[str, Any]) -> dict[str, Any]:
    """``m`` with the first and last photo's PSNR and SSIM under their own keys."""
    m = dict(m)
    for metric in ("psnr", "ssim"):
        values = per_photo(m, metric)
        if values:
            m[f"{metric}_first"], m[f"{metric}_last"] = values[0], values[-1]
    return m


def tour_lines(results: list[dict[str, Any]]) -> list[str]:
    """For scenes of more than two photos: PSNR at every photo, and per link its holes and
    the rotation error between its photos (full pipeline)."""
    tours = [r for r in results if r.get("photos", 2) > 2 and "full" in r]
    if not tours:
        return []
    lines = ["## Tours", "", "Full pipeline. PSNR at each photo's view, in the tour's order; per link (photo l to "
             "l + 1) the holes along its stretch of the path (alpha < 0.5) and the error of the rotation between "
             "its photos against scene.json.", "",
             "| scene | PSNR per photo | holes % per link | rot. err ° per link | holes % (tour) |", "|---|---|---|---|---|"]
    for r in tours:
        m = r["full"]
        links = m.get("links", [])
        lines.append(f"| {r['scene']} | {' / '.join(_fmt(v) for v in per_photo(m))} | "
                     f"{' / '.join(_fmt(100 * ln['holes'], 3) for ln in links)} | "
                     f"{' / '.join(_fmt(ln.get('rotation_error_deg')) for ln in links)} | {_fmt(100 * m['holes'], 3)} |")
    return lines + [""]


def _row_values(m: dict[str, Any]) -> list[str]:
    if m.get("failed") and "psnr_view_0" not in m and "psnr_first" not in m:
        return ["yes"] + ["—"] * (len(COLUMNS) - 1)
    m = _with_ends(m)
    mids = [v["psnr"] for v in (m.get("mid_frames") or {}).values()]
    vals = []
    for title, key in COLUMNS:
        if title == "fail":
            vals.append("yes" if m.get("failed") else "no")
        elif title == "generated area":
            vals.append(_fmt(m.get("share", {}).get("generated_area"), 3))
        elif title == "mid PSNR":
            vals.append(_fmt(finite_mean(mids)) if mids else "n/a")
        elif key == "holes":
            vals.append(_fmt(100 * m[key], 3))
        elif key in ("photo", "consistency"):
            vals.append(_fmt(m.get(key), 4))
        else:
            vals.append(_fmt(m.get(key)))
    return vals


def line_plot(series: dict[str, list[float]], path: Path, title: str, ylabel: str, size=(640, 300)) -> Path:
    W, H = size
    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    left, right, top, bottom = 60, W - 20, 30, H - 40
    d.rectangle([left, top, right, bottom], outline=(120, 120, 120))
    d.text((left, 8), title, fill=(0, 0, 0))
    d.text((4, top), ylabel, fill=(0, 0, 0))
    vmax = max([max(v) for v in series.values() if v] + [1e-9])
    d.text((4, top + 14), f"{vmax:.3g}", fill=(80, 80, 80))
    d.text((4, bottom - 10), "0", fill=(80, 80, 80))
    d.text((left, bottom + 8), "view A", fill=(80, 80, 80))
    d.text((right - 40, bottom + 8), "view B", fill=(80, 80, 80))
    palette = [(220, 60, 50), (50, 120, 220), (40, 160, 80), (150, 80, 200), (230, 150, 30)]
    for k, (name, vals) in enumerate(series.items()):
        if not vals:
            continue
        xs = np.linspace(left, right, len(vals))
        ys = bottom - (np.asarray(vals) / vmax) * (bottom - top)
        col = palette[k % len(palette)]
        d.line(list(zip(xs.tolist(), ys.tolist())), fill=col, width=2)
        d.text((right - 150, top + 6 + 14 * k), name, fill=col)
    img.save(path)
    return path


def contact_sheet(state, path_cams, out: Path, n: int = 6) -> Path:
    """Inputs, anchor, a few path renders and their holes."""
    cams = state.cameras
    tiles = []
    h = cams["view_0"].height
    order = [state.photos[0]]
    for link, anchor in enumerate(state.anchors()):  # (a link whose photos overlap has no anchor)
        order += ([anchor] if anchor is not None else []) + [state.photos[link + 1]]
    for img in order:
        t = img if img.shape[0] == h else resize_image(img, (round(img.shape[1] * h / img.shape[0]), h))
        tiles.append(to_uint8(t))
    top = np.concatenate([np.pad(t, ((0, 0), (0, 4), (0, 0)), constant_values=255) for t in tiles], 1)
    picks = [path_cams[i] for i in np.linspace(0, len(path_cams) - 1, n).round().astype(int)]
    renders, holes = [], []
    with torch.no_grad():
        for c in picks:
            o = render(state.gaussians, c)
            renders.append(to_uint8(o.rgb))
            mask = (o.alpha.numpy() < 0.5)
            vis = to_uint8(o.rgb) // 3
            vis[mask] = (255, 0, 255)
            holes.append(vis)
    pad = lambda row: np.concatenate([np.pad(t, ((0, 4), (0, 4), (0, 0)), constant_values=255) for t in row], 1)  # noqa: E731
    rows = [pad(renders), pad(holes)]
    width = max(top.shape[1], rows[0].shape[1])
    grow = lambda a: np.pad(a, ((0, 4), (0, width - a.shape[1]), (0, 0)), constant_values=255)  # noqa: E731
    Image.fromarray(np.concatenate([grow(top)] + [grow(r) for r in rows], 0)).save(out)
    return out


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items() if not k.startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else "inf"
    if isinstance(obj, (np.floating, np.integer)):
        return _clean(obj.item())
    return obj


def write_report(results: list[dict[str, Any]], md: Path, *, header: dict[str, Any], video: bool = True,
                 pictures_for: set[str] | None = None) -> Path:
    """Writes ``md``, the same numbers as ``md.json`` and the images in a folder beside it
    (``images/`` for ``report.md``, ``<stem>/`` for any other name).

    ``pictures_for``: the scenes whose contact sheet and path video may be written (None: all).
    They show the input photos, which most datasets' licences forbid passing on."""
    md = Path(md)
    img_rel = "images" if md.stem == "report" else md.stem
    img_dir = md.parent / img_rel
    img_dir.mkdir(parents=True, exist_ok=True)
    lines = [f"# GLADOS evaluation — {header.get('title', 'scenes')}", ""]
    for k, v in header.items():
        if k != "title":
            lines.append(f"- {k}: {v}")
    lines += ["", "Metrics on the 200-pose path between the two input cameras (LERP + SLERP); holes are "
              "pixels with alpha < 0.5; PSNR/SSIM at the input views from their cameras; Photo is the "
              "paper's reprojection MSE into the real cameras; consistency is the mean absolute error "
              "between neighbouring path views warped into each other with their rendered depth. "
              "Failed scenes are excluded from the means.", ""]
    for variant in VARIANTS:
        lines += [f"## {variant}", "", "| scene | " + " | ".join(t for t, _ in COLUMNS) + " |",
                  "|---|" + "|".join("---" for _ in COLUMNS) + "|"]
        ok = []
        for r in results:
            m = r.get(variant, {"failed": True})
            lines.append(f"| {r['scene']} | " + " | ".join(_row_values(m)) + " |")
            if not m.get("failed"):
                ok.append(m)
        if ok:
            mean = {k: finite_mean([_with_ends(m).get(k) for m in ok]) for _, k in COLUMNS if k}
            mean["share"] = {"generated_area": finite_mean([m["share"]["generated_area"] for m in ok])}
            mean["mid_frames"] = {f"{i}": {"psnr": v} for i, v in enumerate(
                [v["psnr"] for m in ok for v in (m.get("mid_frames") or {}).values()])}
            vals = _row_values({**mean, "failed": False})
            vals[0] = f"{len(results) - len(ok)}"
            lines.append(f"| **mean ({len(ok)} ok)** | " + " | ".join(vals) + " |")
        lines.append("")
    lines += tour_lines(results)
    lines += between_lines(results)
    lines += ["## After each stage", "",
              "Every 5th path pose. Holes at alpha < 0.5 (the benchmark's threshold) and < 0.7 (the one "
              "expansion works to); consistency as above; PSNR at the input views. Observed Δ is the largest "
              "change of an observed Gaussian's colour from the coarse scaffold to the final scene.", "",
              "| scene | stage | holes % | holes α<0.7 % | consistency | PSNR A | PSNR B |", "|---|---|---|---|---|---|---|"]
    for r in results:
        for stage, m in r.get("after_stage", {}).items():
            lines.append(f"| {r['scene']} | {stage} | {_fmt(100 * m['holes'], 3)} | {_fmt(100 * m['holes_alpha_0.7'], 3)} | "
                         f"{_fmt(m['consistency'], 5)} | {_fmt(per_photo(m)[0])} | {_fmt(per_photo(m)[-1])} |")
    lines += ["", "| scene | observed Δ colour (max) |", "|---|---|"]
    for r in results:
        lines.append(f"| {r['scene']} | {_fmt(r.get('observed_colour_change'), 6)} |")
    lines += ["", "## The export as another program reads it", "",
              "`scene.ply` read with plyfile, `cameras.json` as written (pixel centres at +0.5), rasterised "
              "with those numbers: PSNR at the photos' views against the photos at the scene's size; splats "
              "not of a photo that still show in view A or B over the photo guard's bound (0 is the goal); "
              "the classic render of view A and B against Spark's default (antialiased, sorted by distance "
              "from the camera), both by our renderer, of the same file; "
              "the expand stage's share of the wall time and its time over the coarse stage's.", "",
              "| scene | PSNR A (export) | PSNR B (export) | intruding splats | classic vs Spark A | "
              "classic vs Spark B | expand / wall | expand / coarse |",
              "|---|---|---|---|---|---|---|---|"]
    for r in results:
        e, share = r.get("export") or {}, r.get("expand_share") or {}
        shown, alike = per_photo(e) or [None], per_photo(e, "conventions") or [None]
        lines.append(f"| {r['scene']} | {_fmt(shown[0])} | {_fmt(shown[-1])} | "
                     f"{e.get('intruding_splats', '—')} | {_fmt(alike[0])} | {_fmt(alike[-1])} | "
                     f"{_fmt(share.get('of_wall'), 3)} | {_fmt(share.get('of_coarse'), 2)} |")
    lines += [""] + layout_lines(results)
    timed = (*STAGES, "pipeline", "metrics")
    lines += ["", "## Time per stage (s)", "", "| scene | " + " | ".join(timed) + " |", "|---|" + "---|" * len(timed)]
    for r in results:
        t = r["timings_s"]
        lines.append(f"| {r['scene']} | " + " | ".join(_fmt(t.get(k), 1) for k in timed) + " |")
    lines += ["", "## Per scene", ""]
    for r in results:
        name = r["scene"]
        st = r.get("_states", {})
        lines.append(f"### {name}")
        lines.append("")
        lines.append(f"Prompt: {r.get('prompt')}")
        lines.append("")
        if "full" in r and not r["full"].get("failed") and st:
            pictures = pictures_for is None or name in pictures_for
            plot = line_plot({"coarse only": r["coarse only"]["holes_along_path"], "full": r["full"]["holes_along_path"]},
                             img_dir / f"{name}_holes.png", f"{name}: hole fraction along the path", "holes")
            if pictures:
                sheet = contact_sheet(st["final"], st["path"], img_dir / f"{name}_contact.png")
                lines.append(f"![contact sheet]({img_rel}/{sheet.name})")
            else:
                lines.append("No contact sheet or video here: they show this scene's photos, whose licence does not "
                             "allow passing them on. `glados eval` on your own copy writes them.")
            lines.append("")
            lines.append(f"![holes along the path]({img_rel}/{plot.name})")
            if video and pictures:
                vid = render_path_video(st["final"].gaussians, st["path"], img_dir / f"{name}_path.mp4")
                lines.append("")
                lines.append(f"[path video]({img_rel}/{vid.name})")
            sheet_pairs = (r.get("between") or {}).get("_sheet")
            if sheet_pairs and pictures:
                between = between_sheet(sheet_pairs, img_dir / f"{name}_between.png")
                lines.append("")
                lines.append(f"Real in-between frames (top) and the export rendered there (below):\n\n"
                             f"![between the photos]({img_rel}/{between.name})")
        else:
            lines.append(f"Reconstruction failed: {r.get('full', {}).get('failures')}")
        lines.append("")
    md.write_text("\n".join(lines) + "\n")
    md.with_suffix(".json").write_text(json.dumps(_clean({"header": header, "scenes": results}), indent=1))
    return md
