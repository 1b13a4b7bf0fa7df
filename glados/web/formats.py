"""Web-sized scene formats (.spz, .sog, .compressed.ply) through PlayCanvas's splat-transform.

No maintained Python encoder installs here (PyPI's ``spz`` builds from Rust sources that
need crates.io), so the conversion runs the npm CLI ``@playcanvas/splat-transform`` as an
optional external tool: ``npm ci --prefix web`` in this checkout installs the pinned version,
or ``GLADOS_SPLAT_TRANSFORM`` names a command, or one on ``PATH`` is used. Without any, a
conversion says how to get it.

What the formats keep of our scenes (measured in docs/benchmarks.md): positions,
scales, rotations, opacity and colour (SH degree as the PLY's), quantised; the PLY's
extra ``provenance`` property does not survive. ``.spz`` is written in the SPZ spec's axes
(right, up, back: our world turned 180 degrees about x), as SPZ readers expect; Spark reads
an ``.spz`` without turning it back, so use ``.sog`` for Spark pages (the tour page does).
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
from pathlib import Path

__all__ = ["FORMATS", "SplatTransformMissing", "find_splat_transform", "convert", "to_ply"]

FORMATS = {"spz": ".spz", "sog": ".sog", "compressed-ply": ".compressed.ply"}
ENV = "GLADOS_SPLAT_TRANSFORM"
PINNED = "2.7.1"  # web/package.json: the last release that runs on Node 20
_CHECKOUT_BIN = Path(__file__).resolve().parents[2] / "web" / "node_modules" / ".bin" / "splat-transform"


class SplatTransformMissing(RuntimeError):
    """The splat-transform CLI (or Node to run it) is not installed."""


def find_splat_transform() -> list[str] | None:
    """The command that runs splat-transform, or None where there is none."""
    if os.environ.get(ENV):
        return shlex.split(os.environ[ENV])
    if shutil.which("node") is None:
        return None
    if _CHECKOUT_BIN.exists():
        return [str(_CHECKOUT_BIN)]
    found = shutil.which("splat-transform")
    return [found] if found else None


def _missing_message() -> str:
    node = "" if shutil.which("node") else "Node.js is not installed (apt-get install nodejs npm); "
    return (f"{node}the web formats need PlayCanvas's splat-transform {PINNED}: run `npm ci --prefix web` "
            f"in the GLADOS checkout, or `npm install -g @playcanvas/splat-transform@{PINNED}`, "
            f"or set {ENV} to its command")


def convert(ply: str | os.PathLike, out: str | os.PathLike, fmt: str, *, timeout_s: float = 900) -> Path:
    """Write ``ply`` as ``fmt`` (a key of :data:`FORMATS`) at ``out``; returns ``out``."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown web format {fmt!r}; choose from {', '.join(FORMATS)}")
    out = Path(out)
    if not out.name.endswith(FORMATS[fmt]):
        raise ValueError(f"a {fmt} file's name ends in {FORMATS[fmt]}: {out.name}")
    gpu = ["-g", "cpu"] if fmt == "sog" else []  # SOG's clustering would look for a WebGPU adapter
    return _run(ply, out, gpu, timeout_s)


def to_ply(path: str | os.PathLike, out: str | os.PathLike, *, timeout_s: float = 900) -> Path:
    """Any format splat-transform reads, decoded by it into a plain .ply at ``out`` (what a
    third-party reader makes of a file, for checks)."""
    return _run(path, Path(out), [], timeout_s)


def _run(src: str | os.PathLike, out: Path, extra: list[str], timeout_s: float) -> Path:
    tool = find_splat_transform()
    if tool is None:
        raise SplatTransformMissing(_missing_message())
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".part-{os.getpid()}-{out.name}")  # the name keeps the extension the tool reads
    cmd = [*tool, "-q", "-w", *extra, str(src), str(tmp)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        if proc.returncode != 0 or not tmp.is_file():
            detail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            raise RuntimeError(f"splat-transform could not write {out.name}: {' | '.join(detail) or proc.returncode}")
        os.replace(tmp, out)
    except FileNotFoundError as exc:  # the command named is not there
        raise SplatTransformMissing(f"{exc}; {_missing_message()}") from exc
    finally:
        tmp.unlink(missing_ok=True)
    return out
