"""Vanishing-point layout table on the shared scenes ("Where is view B?").

For each posed scene: Manhattan frames of view A and view B (with the dataset's K, then
with K unknown), the layout hypotheses, and the rotation error of the best hypothesis
against the dataset's R_b w2c . R_a w2c^T; also the estimated focal against the true one.

Run from the repository root: ``python tests/tools/vp_table.py`` (needs ../shared/data/scenes).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SCENES_DIR = ROOT.parent / "shared" / "data" / "scenes"
sys.path[:0] = [str(ROOT)]

from glados.geometry.layout import decompose, gravity_shared, relative_rotations, rotation_angle_deg  # noqa: E402
from glados.geometry.vanishing import frame_from_image  # noqa: E402


CONFIDENT = 0.3


def _load(scene: Path, view: str):
    meta = json.loads((scene / "scene.json").read_text())["views"][view]
    img = cv2.cvtColor(cv2.imread(str(scene / meta["file"]), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    K, w2c = meta.get("K"), meta.get("world_to_camera")
    return (img, None if K is None else np.array(K, dtype=np.float64),
            None if w2c is None else np.array(w2c, dtype=np.float64)[:3, :3])


def _fmt(frame) -> str:
    return "-" if frame is None else f"{frame.confidence:.2f}"


def main() -> int:
    if not SCENES_DIR.is_dir():
        print(f"no shared scenes at {SCENES_DIR}: this table needs them", file=sys.stderr)
        return 2
    print("| scene | K | confident | conf A | conf B | gravity | hyps | best # | best err ° | its yaw ° | true yaw ° "
          "| f A est/true | f B est/true | s/img |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for scene in sorted(p for p in SCENES_DIR.iterdir() if (p / "scene.json").is_file()):
        img_a, K_a, R_a = _load(scene, "view_a")
        img_b, K_b, R_b = _load(scene, "view_b")
        if R_a is None or R_b is None or K_a is None or K_b is None:  # unposed scenes: nothing to compare
            continue
        R_true = R_b @ R_a.T
        for mode in ("given", "unknown"):
            t = time.perf_counter()
            fa = frame_from_image(img_a, K_a if mode == "given" else None)
            fb = frame_from_image(img_b, K_b if mode == "given" else None)
            dt = (time.perf_counter() - t) / 2
            if fa is None or fb is None:
                print(f"| {scene.name} | {mode} | no | {_fmt(fa)} | {_fmt(fb)} | - | 0 | - | - | - | - | - | - "
                      f"| {dt:.1f} |")
                continue
            shared = gravity_shared(fa, fb)
            hyps = relative_rotations(fa, fb, use_vertical=shared)
            errs = [rotation_angle_deg(h.R_ba, R_true) for h in hyps]
            best = hyps[int(np.argmin(errs))]
            true_yaw = decompose(R_true, fa.gravity)[0]

            def focal(fr, K):
                return f"{fr.focal:.0f}{'' if fr.focal_source != 'guess' else '?'}/{K[0, 0]:.0f}"

            confident = "yes" if min(fa.confidence, fb.confidence) >= CONFIDENT else "no"
            print(f"| {scene.name} | {mode} | {confident} | {fa.confidence:.2f} | {fb.confidence:.2f} "
                  f"| {'yes' if shared else 'no'} | {len(hyps)} | {best.index} | {min(errs):.1f} | {best.yaw_deg:.0f} "
                  f"| {true_yaw:.0f} | {focal(fa, K_a)} | {focal(fb, K_b)} | {dt:.2f} |", flush=True)
    print(f"\nconfident: both frames' confidence >= {CONFIDENT}; best #: the rank of the best hypothesis; "
          "f: '?' marks the fallback guess (0.9 x long side) where the focal could not be estimated; "
          "'true yaw' is the dataset's relative rotation decomposed about A's detected vertical.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
