"""Web-sized scene formats (.spz, .sog, .compressed.ply) through PlayCanvas's splat-transform.

No maintained Python encoder installs here (PyPI's ``spz`` builds from Rust sources that
need crates.io), so the conversion runs the npm CLI ``@playcanvas/splat-transform`` as an
optional external tool: ``npm ci --prefix web`` in this checkout installs the pinned version
and the Node it needs (>= 22, npm's ``node`` package: Debian's is 20), or
``GLADOS_SPLAT_TRANSFORM`` names a command, or one on ``PATH`` is used. Without any, a
conversion says how to get it.

What each file says of how it is drawn: ``.spz`` is written as SPZ version 3 (what Spark
2.4 reads; splat-transform 3's default, version 4, it cannot); the classic 3DGS model our
``scene.ply`` declares (``comment SplatRenderMode: default``) is what splat-transform reads
from it (:func:`splat_model`) and carries into the ``.sog`` it writes.

What the formats keep of our scenes (measured in docs/benchmarks.md): positions,
scales, rotations, opacity and colour (SH degree as the PLY's), quantised; the PLY's
extra ``provenance`` property does not survive. Spark 2.4 draws the ``.spz`` of splat-transform
3.13.1 as the ``.ply`` (44.9 dB against our render of it at view A, tests/test_web_tour.py);
the tour page loads the ``.sog``, the smaller.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
from pathlib import Path

__all__ = ["FORMATS", "SplatTransformMissing", "find_splat_transform", "convert", "to_ply", "splat_model"]

FORMATS = {"spz": ".spz", "sog": ".sog", "compressed-ply": ".compressed.ply"}
ENV = "GLADOS_SPLAT_TRANSFORM"
PINNED = "3.13.1"  # web/package.json, with the Node 22 it runs on
_CHECKOUT_BINS = Path(__file__).resolve().parents[2] / "web" / "node_modules" / ".bin"
SPZ_VERSION = "3"


class SplatTransformMissing(RuntimeError):
    """The splat-transform CLI (or Node to run it) is not installed."""


def find_splat_transform() -> list[str] | None:
    """The command that runs splat-transform, or None where there is none."""
    if os.environ.get(ENV):
        return shlex.split(os.environ[ENV])
    node, tool = _CHECKOUT_BINS / "node", _CHECKOUT_BINS / "splat-transform"
    if tool.exists():  # the checkout's own, on the checkout's own Node
        return [str(node), str(tool)] if node.exists() else ([str(tool)] if shutil.which("node") else None)
    found = shutil.which("splat-transform")
    return [found] if found and shutil.which("node") else None


def _missing_message() -> str:
    node = "" if shutil.which("npm") else "npm is not installed (apt-get install nodejs npm); "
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
    extra = {"sog": ["-g", "cpu"],  # SOG's clustering would look for a WebGPU adapter
             "spz": ["--spz-version", SPZ_VERSION]}.get(fmt, [])
    return _run(ply, out, extra, timeout_s)


def to_ply(path: str | os.PathLike, out: str | os.PathLike, *, timeout_s: float = 900) -> Path:
    """Any format splat-transform reads, decoded by it into a plain .ply at ``out`` (what a
    third-party reader makes of a file, for checks)."""
    return _run(path, Path(out), [], timeout_s)


def splat_model(path: str | os.PathLike, *, timeout_s: float = 300) -> str:
    """How splat-transform says ``path`` is meant to be drawn: "default" (classic 3DGS) or
    "antialiased" (from a PLY's ``SplatRenderMode`` comment, a SOG's model flag)."""
    import json

    tool = find_splat_transform()
    if tool is None:
        raise SplatTransformMissing(_missing_message())
    proc = subprocess.run([*tool, "-q", str(path), "--info", "json", "null"], capture_output=True, text=True,
                          timeout=timeout_s)
    if proc.returncode != 0:
        raise RuntimeError(f"splat-transform could not read {Path(path).name}: {proc.stderr.strip()[-300:]}")
    return str(json.loads(proc.stdout)["model"])


def _run(src: str | os.PathLike, out: Path, extra: list[str], timeout_s: float) -> Path:
    tool = find_splat_transform()
    if tool is None:
        raise SplatTransformMissing(_missing_message())
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".part-{os.getpid()}-{out.name}")  # the name keeps the extension the tool reads
    cmd = [*tool, "-q", "-w", str(src), str(tmp), *extra]  # 3.x: an output's options follow it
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
