"""The exported scene read the way another program reads it.

``scene.ply`` is read with plyfile and activated by hand (exp of the log-scales, sigmoid of
the opacity logits; the colour is the SH DC term + 0.5, plus, for a degree-1 file, the three
first-order terms of INRIA's channel-major ``f_rest_0..8`` along the direction from the
camera), ``cameras.json`` as written (cx, cy with pixel
centres at +0.5, COLMAP's and gsplat's convention), and the splats rasterised with those
numbers as they are: no GLADOS reader or camera conversion is on this path. What the photos'
views show there is what a user of another 3DGS tool sees.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..render import cpu

__all__ = ["read_ply_as_others_do", "render_as_others_do", "render_entry_as_others_do", "photo_views_as_others_see_them"]

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199  # the real degree-1 basis is C1 * (-y, z, -x) of the unit direction


def read_ply_as_others_do(path: Path) -> dict[str, torch.Tensor]:
    """Activated splats of an INRIA-layout PLY: means, unit quats (wxyz), scales, opacities,
    the DC colour coefficients [N,3] and, for degree 1, the first-order ones [N,3 basis,3 rgb]."""
    from plyfile import PlyData

    v = PlyData.read(str(path))["vertex"]
    col = lambda *names: torch.from_numpy(np.stack([np.asarray(v[n], np.float32) for n in names], -1))  # noqa: E731
    quats = col("rot_0", "rot_1", "rot_2", "rot_3")
    n_rest = sum(1 for name in v.data.dtype.names if name.startswith("f_rest_"))
    if n_rest not in (0, 9):
        raise ValueError(f"{path}: {n_rest} f_rest properties; this check reads SH degree 0 or 1")
    splats = {
        "means": col("x", "y", "z"),
        "quats": quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12),
        "scales": col("scale_0", "scale_1", "scale_2").exp(),
        "opacities": torch.sigmoid(col("opacity")[:, 0]),
        "dc": col("f_dc_0", "f_dc_1", "f_dc_2"),
    }
    if n_rest:  # f_rest_0..2 are red's three coefficients, 3..5 green's, 6..8 blue's
        splats["first_order"] = col(*(f"f_rest_{i}" for i in range(9))).reshape(-1, 3, 3).transpose(1, 2)
    return splats


def colours_from(splats: dict[str, torch.Tensor], camera_position: np.ndarray) -> torch.Tensor:
    """[N,3] each splat's colour as a camera at ``camera_position`` sees it."""
    rgb = splats["dc"] * SH_C0
    if "first_order" in splats:
        d = splats["means"] - torch.as_tensor(camera_position, dtype=torch.float32)
        x, y, z = (d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)).unbind(-1)
        basis = SH_C1 * torch.stack([-y, z, -x], -1)  # [N,3]
        rgb = rgb + (basis[:, :, None] * splats["first_order"]).sum(1)
    return (rgb + 0.5).clamp_min(0.0)


def render_as_others_do(splats: dict[str, torch.Tensor], entry: dict) -> torch.Tensor:
    """[H,W,3] of one cameras.json entry, its K and pose used as written."""
    return render_entry_as_others_do(splats, entry)[0]


def render_entry_as_others_do(splats: dict[str, torch.Tensor], entry: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """([H,W,3] colour, [H,W] alpha) of one camera in cameras.json's layout, used as written."""
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = np.array(entry["rotation"]), np.array(entry["position"])
    viewmat = torch.from_numpy(np.linalg.inv(c2w)).float()
    K = torch.tensor([[entry["fx"], 0, entry["cx"]], [0, entry["fy"], entry["cy"]], [0, 0, 1]], dtype=torch.float32)
    rgb = colours_from(splats, np.array(entry["position"], float))
    with torch.no_grad():
        out = cpu.rasterize(splats["means"], splats["quats"], splats["scales"], splats["opacities"], rgb,
                            viewmat, K, int(entry["width"]), int(entry["height"]), torch.zeros(3))
    return out.rgb.clamp(0, 1), out.alpha.reshape(out.rgb.shape[:2])


def photo_views_as_others_see_them(ply: Path, cameras_json: Path, n_photos: int = 2) -> list[tuple[str, torch.Tensor]]:
    """(file name, render) of the first ``n_photos`` entries of cameras.json: the photos, in
    the tour's order."""
    splats = read_ply_as_others_do(ply)
    entries = json.loads(Path(cameras_json).read_text())[:n_photos]
    return [(e["img_name"], render_as_others_do(splats, e)) for e in entries]
