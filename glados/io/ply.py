"""The INRIA 3DGS ``.ply`` layout, read and written with plyfile.

Binary little-endian, one ``vertex`` element, every property float32, in the order
``x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3``, storing the raw
optimiser values (log-scales, logit opacity, wxyz quaternion) and channel-major
``f_rest``. Provenance follows as one extra float32 property that other readers ignore
(float32 rather than an integer type, because some readers assume every property is a
4-byte float). The header says how the splats are meant to be drawn, as Brush writes it and
PlayCanvas's splat-transform (3.2 on) reads it: ``comment SplatRenderMode: default`` (classic
3DGS: EWA splatting, no anti-aliasing filter).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData, PlyElement

from ..splats import Gaussians, sh_coeffs
from .atomic import atomic_open

__all__ = ["write_ply", "read_ply", "PlyFormatError", "ply_property_names", "IMPORTED_PROVENANCE"]

IMPORTED_PROVENANCE = 250  # Gaussians from a file without our provenance property
RENDER_MODE_COMMENT = "SplatRenderMode: default"  # classic 3DGS, what every scene of ours is fitted for


class PlyFormatError(ValueError):
    """A file is not a readable 3DGS PLY; the message says why."""


def ply_property_names(sh_degree: int, with_provenance: bool = True) -> list[str]:
    n_rest = 3 * (sh_coeffs(sh_degree) - 1)
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(n_rest)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    if with_provenance:
        names.append("provenance")
    return names


def _columns(g: Gaussians) -> np.ndarray:
    n = len(g)
    sh = g.sh.detach().cpu().to(torch.float32)
    k = sh.shape[1]
    rest = sh[:, 1:].transpose(1, 2).reshape(n, 3 * (k - 1))  # channel-major
    cols = [
        g.means.detach().cpu().float(),
        torch.zeros(n, 3),
        sh[:, 0],
        rest,
        g.opacity_logits.detach().cpu().float()[:, None],
        g.log_scales.detach().cpu().float(),
        g.quats.detach().cpu().float(),
        g.provenance.detach().cpu().float()[:, None],
    ]
    return torch.cat(cols, dim=1).numpy().astype("<f4")


def write_ply(path: str | os.PathLike, gaussians: Gaussians) -> Path:
    """Write ``gaussians`` as an INRIA-layout binary PLY (atomically: temp file + rename)."""
    path = Path(path)
    names = ply_property_names(gaussians.sh_degree)
    data = _columns(gaussians)
    vertex = np.empty(len(gaussians), dtype=[(nm, "<f4") for nm in names])
    for i, nm in enumerate(names):
        vertex[nm] = data[:, i]
    with atomic_open(path) as fh:
        PlyData([PlyElement.describe(vertex, "vertex")], text=False, byte_order="<",
                comments=[RENDER_MODE_COMMENT]).write(fh)
    return path


def _suffix_sorted(names: list[str], prefix: str) -> list[str]:
    pat = re.compile(re.escape(prefix) + r"(\d+)$")
    found = [(int(m.group(1)), nm) for nm in names if (m := pat.match(nm))]
    return [nm for _, nm in sorted(found)]


def read_ply(path: str | os.PathLike) -> Gaussians:
    """Read a 3DGS PLY (ours or any INRIA-layout file) into Gaussians.

    Raises :class:`PlyFormatError` with the reason for anything else.
    """
    path = Path(path)
    try:
        ply = PlyData.read(str(path))
    except FileNotFoundError:
        raise
    except Exception as exc:  # plyfile raises several types for broken headers and data
        raise PlyFormatError(f"{path}: not a readable PLY file ({exc})") from exc
    if "vertex" not in ply:
        raise PlyFormatError(f"{path}: no 'vertex' element")
    v = ply["vertex"].data
    names = list(v.dtype.names or ())
    required = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
                "rot_0", "rot_1", "rot_2", "rot_3"]
    missing = [nm for nm in required if nm not in names]
    if missing:
        raise PlyFormatError(f"{path}: not a 3D Gaussian Splatting PLY, missing properties {missing}")
    rest_names = _suffix_sorted(names, "f_rest_")
    n_rest = len(rest_names)
    degree = {0: 0, 9: 1, 24: 2, 45: 3}.get(n_rest)
    if degree is None:
        raise PlyFormatError(f"{path}: {n_rest} f_rest properties do not match an SH degree (0, 9, 24 or 45)")
    n = len(v)

    def col(nm: str) -> np.ndarray:
        return np.asarray(v[nm], dtype=np.float32)

    means = np.stack([col("x"), col("y"), col("z")], 1)
    dc = np.stack([col(f"f_dc_{i}") for i in range(3)], 1)
    k = sh_coeffs(degree)
    sh = np.zeros((n, k, 3), np.float32)
    sh[:, 0] = dc
    if n_rest:
        rest = np.stack([col(nm) for nm in rest_names], 1).reshape(n, 3, k - 1)
        sh[:, 1:] = rest.transpose(0, 2, 1)
    opacity = col("opacity")
    scales = np.stack([col(f"scale_{i}") for i in range(3)], 1)
    quats = np.stack([col(nm) for nm in _suffix_sorted(names, "rot_")], 1)
    arrays = {"means": means, "sh": sh, "opacity": opacity, "scales": scales, "quats": quats}
    for nm, arr in arrays.items():
        if not np.all(np.isfinite(arr)):
            raise PlyFormatError(f"{path}: non-finite values in {nm}")
    if n and np.any(np.linalg.norm(quats, axis=1) == 0):
        raise PlyFormatError(f"{path}: zero-length rotation quaternion")
    if "provenance" in names:
        prov = col("provenance")
        if not np.all(np.isfinite(prov)) or np.any(prov != np.round(prov)) or np.any(prov < 0):
            raise PlyFormatError(f"{path}: provenance values must be non-negative integers")
        provenance = prov.astype(np.int32)
    else:
        provenance = np.full(n, IMPORTED_PROVENANCE, np.int32)
    return Gaussians(
        means=torch.from_numpy(means),
        log_scales=torch.from_numpy(scales),
        quats=torch.from_numpy(quats),
        opacity_logits=torch.from_numpy(opacity),
        sh=torch.from_numpy(sh),
        provenance=torch.from_numpy(provenance),
    )
