"""The real app, but named stages wait at a gate before they start, so a test can act
mid-build: kill the server while a stage waits, or open a second page while it does.

Run as ``python -m helpers.slow_stages_app <glados-app arguments>`` with
``GLADOS_TEST_STAGE_GATES="mcs=/tmp/x/open"``: the MCS stage starts once that file exists
(at most ``GATE_TIMEOUT_S`` later). A gate, not a delay: the test says when, so the build's
timing no longer hangs on the machine's speed.
"""

import dataclasses
import os
import sys
import time
from pathlib import Path

GATE_TIMEOUT_S = 180.0


def _gates() -> dict[str, Path]:
    pairs = [p.split("=", 1) for p in os.environ.get("GLADOS_TEST_STAGE_GATES", "").split(",") if p]
    return {name.strip(): Path(path) for name, path in pairs}


def _gated(run, gate: Path):
    def run_when_open(state, priors, cfg, emit):
        deadline = time.time() + GATE_TIMEOUT_S
        while not gate.exists() and time.time() < deadline:
            time.sleep(0.1)
        return run(state, priors, cfg, emit)
    return run_when_open


def install() -> None:
    import importlib

    for name, gate in _gates().items():
        module = importlib.import_module(f"glados.stages.{name}")
        module.SPEC = dataclasses.replace(module.SPEC, run=_gated(module.SPEC.run, gate))


install()

if __name__ == "__main__":
    from app.main import main

    sys.exit(main())
