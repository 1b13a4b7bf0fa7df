"""sha256 of every stage output of a session, for checking that a refactor changed nothing.

    python tests/tools/stage_hashes.py SESSION_DIR > hashes.txt

Reports are hashed without their timings (wall-clock seconds differ from run to run).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path


def _untimed(value):
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items()
                if not (k == "timings" or k == "seconds" or k.endswith("_s"))}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def stage_hashes(session_dir: Path) -> dict[str, str]:
    out = {}
    for path in sorted((session_dir / "stages").glob("*/*/*")):
        stage = path.parent.parent.name
        data = path.read_bytes()
        if path.name == "reports.json":
            data = json.dumps(_untimed(json.loads(data)), sort_keys=True).encode()
        out[f"{stage}/{path.name}"] = hashlib.sha256(data).hexdigest()
    return out


if __name__ == "__main__":
    for name, digest in stage_hashes(Path(sys.argv[1])).items():
        print(f"{digest}  {name}")
