"""Issue 4's bridge table on the shared scenes, with tests/test_bridge.py's own functions.

Run from the repository root: ``python tests/tools/bridge_table.py`` (needs ../shared/data/scenes).
"""

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCENES_DIR = ROOT.parent / "shared" / "data" / "scenes"
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from glados.geometry.matching import match, sift, verify  # noqa: E402
from glados.io.pixels import to_uint8  # noqa: E402
from glados.priors.classical.anchor import PanoramicBridge  # noqa: E402
from glados.priors.classical.judge import ClassicalJudge  # noqa: E402
from test_bridge import SCENES, _scene_pair, _t, broken_candidates  # noqa: E402


def main() -> int:
    if not SCENES_DIR.is_dir():
        print(f"no shared scenes at {SCENES_DIR}: this table needs them", file=sys.stderr)
        return 2
    print("| scene | verified matches with A (min of 3) | with B (min of 3) | real scores | halves swapped "
          "| noise in gap | s |")
    print("|---|---|---|---|---|---|---|")
    for name in SCENES:
        a, b = _scene_pair(SCENES_DIR, name)
        t = time.perf_counter()
        cands = [c.image for c in PanoramicBridge().generate(_t(a), _t(b), "", 3, seed=0)]
        dt = time.perf_counter() - t
        fa, fb = sift(a), sift(b)
        ma = min(verify(*match(sift(to_uint8(c)), fa)).n_inliers for c in cands)
        mb = min(verify(*match(sift(to_uint8(c)), fb)).n_inliers for c in cands)
        broken = broken_candidates(a, b, to_uint8(cands[0]))
        cards = ClassicalJudge().score(_t(a), _t(b), cands + [_t(x) for x in broken.values()])
        real = ", ".join(f"{c.total:.2f}" for c in cards[:3])
        print(f"| {name} | {ma} | {mb} | {real} | {cards[3].total:.3f} | {cards[4].total:.3f} | {dt:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
