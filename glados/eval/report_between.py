"""The evaluation report's "between the photos" sections: the export at the real in-between
frames against the baselines that use no 3D, after each stage, off the path, and a contact
sheet of real frames over our renders (see :mod:`.between` for what each number is)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from ..io.pixels import to_uint8
from ..stages.common import resize_image

__all__ = ["between_lines", "between_sheet"]


def _f(v: Any, digits: int = 2, sign: bool = False) -> str:
    if not isinstance(v, (int, float)) or not math.isfinite(v):
        return "n/a"
    return f"{v:+.{digits}f}" if sign else f"{v:.{digits}f}"


def _mean(rows: list[dict[str, Any]], key: str) -> float:
    vals = [r[key] for r in rows if isinstance(r.get(key), (int, float)) and math.isfinite(r[key])]
    return float(np.mean(vals)) if vals else float("nan")


def _per_frame(frames: dict[str, dict[str, Any]]) -> str:
    return " · ".join(f"{k} {_f(v['psnr'], 1)} / {_f(v['psnr_nearer_photo'], 1)} / α {_f(v['coverage'])}"
                      for k, v in frames.items())


def between_lines(results: list[dict[str, Any]]) -> list[str]:
    """Markdown of the three tables (empty when no scene has posed in-between frames)."""
    posed = [r for r in results if (r.get("between") or {}).get("summary")]
    if not posed:
        return []
    lines = ["## Between the photos", "",
             "The export (`scene.ply` and `cameras.json` read as another program reads them) rendered at the "
             "real frames taken between the photos (`mid_*` with the dataset's poses, placed relative to our "
             "photos on their link, the translation scaled by our link length over the dataset's). Baselines "
             "that use no 3D: the nearer input photo shown as it is, and the frame's own mean colour. Margin: "
             "ours − nearer photo (dB). Coverage: the render's mean alpha (1: covered, 0: looking into "
             "nothing). Per frame: ours / nearer photo dB / coverage.", "",
             "| scene | ours dB | nearer photo dB | mean colour dB | margin | min coverage | SSIM ours / photo | "
             "per frame |", "|---|---|---|---|---|---|---|---|"]
    sums = []
    for r in posed:
        s = r["between"]["summary"]
        sums.append(s)
        lines.append(f"| {r['scene']} | {_f(s['psnr'])} | {_f(s['psnr_nearer_photo'])} | {_f(s['psnr_mean_colour'])} | "
                     f"**{_f(s['margin'], sign=True)}** | {_f(s['min_coverage'])} | {_f(s['ssim'], 3)} / "
                     f"{_f(s['ssim_nearer_photo'], 3)} | {_per_frame(r['between']['frames'])} |")
    lines.append(f"| **mean ({len(sums)})** | {_f(_mean(sums, 'psnr'))} | {_f(_mean(sums, 'psnr_nearer_photo'))} | "
                 f"{_f(_mean(sums, 'psnr_mean_colour'))} | **{_f(_mean(sums, 'margin'), sign=True)}** | "
                 f"{_f(min(s['min_coverage'] for s in sums))} | {_f(_mean(sums, 'ssim'), 3)} / "
                 f"{_f(_mean(sums, 'ssim_nearer_photo'), 3)} | |")
    stages = [name for r in posed for name in (r.get("between_after_stage") or {})]
    stages = list(dict.fromkeys(stages))
    if stages:
        lines += ["", "### Between the photos, after each stage", "",
                  "Each stage's splats written as the exporter writes them and read back as above: mean margin over "
                  "the nearer photo (dB) / lowest coverage. A stage that tears the geometry shows here.", "",
                  "| scene | " + " | ".join(stages) + " |", "|---|" + "---|" * len(stages)]
        for r in posed:
            after = r.get("between_after_stage") or {}
            cells = []
            for name in stages:
                s = (after.get(name) or {}).get("summary") or {}
                cells.append(f"{_f(s.get('margin'), sign=True)} / {_f(s.get('min_coverage'))}" if s else "n/a")
            lines.append(f"| {r['scene']} | " + " | ".join(cells) + " |")
    probed = [r for r in results if r.get("off_path")]
    if probed:
        variants = list(probed[0]["off_path"])
        lines += ["", "### Off the path", "",
                  "Poses along the path through the photos (12 inside each link), shifted sideways and forward by "
                  "10 % of the link's length (10 % of view A's median depth where the photos share one spot) and "
                  "turned ±15°, rendered at half size: mean coverage / lowest coverage / consistency of "
                  "neighbouring probes (mean absolute RGB error where both see one surface, 0..1).", "",
                  "| scene | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
        for r in probed:
            cells = [f"{_f(v['coverage'])} / {_f(v['min_coverage'])} / {_f(v['consistency'], 4)}"
                     for v in (r["off_path"].get(k, {}) for k in variants) if v]
            lines.append(f"| {r['scene']} | " + " | ".join(cells) + " |")
    return lines + [""]


def between_sheet(pairs: list[tuple[Any, Any]], out: Path, height: int = 160) -> Path:
    """Real frames in the top row, our renders of them below."""
    def tile(img) -> np.ndarray:
        w = round(img.shape[1] * height / img.shape[0])
        return np.pad(to_uint8(resize_image(img, (w, height))), ((0, 4), (0, 4), (0, 0)), constant_values=255)

    rows = [np.concatenate([tile(p[k]) for p in pairs], 1) for k in (0, 1)]
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    Image.fromarray(np.concatenate(rows, 0)).save(out)
    return out
