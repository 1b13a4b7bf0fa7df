"""Parse ``glados run --intrinsics`` and choose each view's K (the user's, else EXIF's).

Accepted forms (pixels of the photo file as loaded, i.e. after its EXIF orientation, before
any resizing; OpenCV convention: pixel centres at integer coordinates, so a centred
principal point is ((W-1)/2, (H-1)/2)):

* ``fx,fy,cx,cy``                      the same K for every photo
* ``0:fx,fy,cx,cy``, ``1:...``, ...   per photo, by its place in the tour (each at most once);
  ``A:`` and ``B:`` are photos 0 and 1
* a JSON file ``{"view_0": {"K": [[fx,0,cx],[0,fy,cy],[0,0,1]]} | {"fx":..,"fy":..,"cx":..,"cy":..},
  "view_1": ..., "convention": "opencv" | "colmap"}`` (``view_a`` / ``view_b`` name photos 0
  and 1); ``colmap`` puts pixel centres at +0.5 (COLMAP, OpenGL-style), so
  ``c_opencv = c_colmap - 0.5``. Default ``opencv``.

A view with no K given falls back to its EXIF focal length (centred principal point), then
to none (the pipeline guesses).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..tour import MAX_PHOTOS, legacy_key, photo_key
from .exif import focal_from_exif, oriented_size

__all__ = ["IntrinsicsError", "VIEWS", "K_from_values", "parse_intrinsics", "check_K",
           "choose_intrinsics"]

VIEWS = tuple(photo_key(i) for i in range(MAX_PHOTOS))
CONVENTIONS = ("opencv", "colmap")
PP_MARGIN = 0.25  # the principal point may lie this fraction of the image size outside it


class IntrinsicsError(ValueError):
    """Unusable ``--intrinsics``; the message is one line naming the problem."""


def _float(x, what: str) -> float:
    if isinstance(x, bool):
        raise IntrinsicsError(f"{what} is {x!r}, not a number")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise IntrinsicsError(f"{what} is {x!r}, not a number") from None
    if not math.isfinite(v):
        raise IntrinsicsError(f"{what} is {x!r}, not a finite number")
    return v


def K_from_values(fx, fy, cx, cy, where: str = "intrinsics") -> np.ndarray:
    fx, fy, cx, cy = (_float(v, f"{where}: {n}") for v, n in zip((fx, fy, cx, cy), ("fx", "fy", "cx", "cy")))
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    _check_focal(K, where)
    return K


def _check_focal(K: np.ndarray, where: str) -> None:
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise IntrinsicsError(f"{where}: the focal lengths must be positive (fx={K[0, 0]:g}, fy={K[1, 1]:g})")


def _four(text: str, where: str) -> np.ndarray:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 4 or not all(parts):
        raise IntrinsicsError(f"{where}: expected fx,fy,cx,cy (four numbers), got {text!r}")
    return K_from_values(*parts, where=where)


def _matrix(value, where: str) -> np.ndarray:
    if not (isinstance(value, list) and len(value) == 3 and all(isinstance(r, list) and len(r) == 3 for r in value)):
        raise IntrinsicsError(f"{where}: K must be a 3x3 list of rows")
    K = np.array([[_float(x, f"{where}: K[{i}][{j}]") for j, x in enumerate(row)] for i, row in enumerate(value)])
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise IntrinsicsError(f"{where}: K must look like [[fx,s,cx],[0,fy,cy],[0,0,1]]")
    _check_focal(K, where)
    return K


def _view_from_json(value, where: str) -> np.ndarray:
    if not isinstance(value, dict):
        raise IntrinsicsError(f"{where}: expected an object with \"K\" or \"fx\", \"fy\", \"cx\", \"cy\"")
    if "K" in value:
        extra = set(value) - {"K"}
        if extra:
            raise IntrinsicsError(f"{where}: give either \"K\" or fx/fy/cx/cy, not both ({', '.join(sorted(extra))})")
        return _matrix(value["K"], where)
    keys = ("fx", "fy", "cx", "cy")
    missing = [k for k in keys if k not in value]
    extra = sorted(set(value) - set(keys))
    if missing or extra:
        problem = f"missing {', '.join(missing)}" if missing else f"unknown keys {', '.join(extra)}"
        raise IntrinsicsError(f"{where}: {problem} (expected \"K\" or \"fx\", \"fy\", \"cx\", \"cy\")")
    return K_from_values(*(value[k] for k in keys), where=where)


def _from_json_file(path: Path) -> dict[str, np.ndarray]:
    where = f"intrinsics file {path.name}"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise IntrinsicsError(f"{where} cannot be read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise IntrinsicsError(f"{where} is not valid JSON ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise IntrinsicsError(f"{where}: expected a JSON object with \"view_0\", \"view_1\", ... (or \"view_a\" "
                              "and/or \"view_b\")")
    unknown = sorted(k for k in data if k != "convention" and legacy_key(k) not in VIEWS)
    if unknown:
        raise IntrinsicsError(f"{where}: unknown keys {', '.join(unknown)} (expected view_0, view_1, ... or view_a, "
                              "view_b, and convention)")
    convention = data.get("convention", "opencv")
    if convention not in CONVENTIONS:
        raise IntrinsicsError(f"{where}: convention must be \"opencv\" or \"colmap\", not {convention!r}")
    out: dict[str, np.ndarray] = {}
    for key in data:
        if key == "convention":
            continue
        if legacy_key(key) in out:
            raise IntrinsicsError(f"{where}: {key} names photo {legacy_key(key)[5:]} a second time")
        out[legacy_key(key)] = _view_from_json(data[key], f"{where}, {key}")
    if not out:
        raise IntrinsicsError(f"{where}: names no photo (view_0, view_1, ... or view_a, view_b)")
    if convention == "colmap":  # COLMAP: pixel centres at +0.5 -> OpenCV: at integers
        for K in out.values():
            K[0, 2] -= 0.5
            K[1, 2] -= 0.5
    return out


_PER_VIEW = re.compile(r"^\s*([AaBb]|\d)\s*:(.*)$", re.S)


def _view_key(label: str) -> str:
    """``A`` / ``B`` / a digit -> the photo's key."""
    return photo_key(int(label) if label.isdigit() else "AB".index(label.upper()))


def parse_intrinsics(values: Sequence[str] | str | None) -> dict[str, np.ndarray]:
    """The K (3x3, OpenCV convention, pixels of the oriented original photo) of each view the
    ``--intrinsics`` values name; views not named are absent. Raises :class:`IntrinsicsError`."""
    if values is None:
        return {}
    if isinstance(values, str):
        values = [values]
    out: dict[str, np.ndarray] = {}
    per_view: set[str] = set()
    for text in values:
        m = _PER_VIEW.match(text)
        if m:
            key = _view_key(m.group(1))
            if key in out:
                raise IntrinsicsError(f"--intrinsics: {m.group(1).upper()}: {key} given more than once" if key in per_view
                                      else f"--intrinsics: more than one value for {key}; give fx,fy,cx,cy or a "
                                           "JSON file once, or 0:... 1:... (A:... and B:...) per photo")
            per_view.add(key)
            out[key] = _four(m.group(2), f"--intrinsics {m.group(1).upper()}:")
            continue
        path = Path(text)
        if path.is_file():
            Ks = _from_json_file(path)
        elif "," in text:
            K = _four(text, "--intrinsics")
            Ks = {key: K.copy() for key in VIEWS}
        else:
            raise IntrinsicsError(f"--intrinsics: {text!r} is neither fx,fy,cx,cy nor an existing JSON file")
        for key in Ks:
            if key in out:
                raise IntrinsicsError(f"--intrinsics: more than one value for {key}; give fx,fy,cx,cy or a JSON "
                                      "file once, or 0:... 1:... (A:... and B:...) per photo")
        out.update(Ks)
    return out


def check_K(K: np.ndarray, width: int, height: int, where: str) -> None:
    """Refuse a principal point far outside a ``width`` x ``height`` image (K meant for
    another image size, or a typo)."""
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (-PP_MARGIN * width <= cx <= (1 + PP_MARGIN) * width - 1
            and -PP_MARGIN * height <= cy <= (1 + PP_MARGIN) * height - 1):
        raise IntrinsicsError(f"{where}: principal point ({cx:g}, {cy:g}) is far outside the {width}x{height} photo "
                              "(intrinsics are in the original photo's pixels)")


def choose_intrinsics(paths: Sequence[str | Path], given: dict[str, np.ndarray], use_exif: bool = True
                      ) -> list[tuple[np.ndarray | None, str | None]]:
    """(K, source) per view: the user's K (``"user"``, checked against the photo's size),
    else the EXIF focal length (``"exif:<tag>"``), else ``(None, None)``."""
    out: list[tuple[np.ndarray | None, str | None]] = []
    for key, path in zip(VIEWS, paths):
        if key in given:
            size = oriented_size(path)
            if size is not None:  # an unreadable photo is the image loader's to report
                check_K(given[key], *size, f"--intrinsics for {key} ({Path(path).name})")
            out.append((np.array(given[key], dtype=np.float64), "user"))
            continue
        focal = focal_from_exif(path) if use_exif else None
        out.append((focal.K(), f"exif:{focal.source}") if focal is not None else (None, None))
    return out
