"""Global alignment of pairwise pointmaps into one world frame (DUSt3R's idea, our code).

Each ordered pair e = (i, j) gives pointmaps of both views in i's frame, up to scale.
We look for per-view poses, focal lengths and depth maps, and per-pair rigid motions
P_e and scales s_e, such that every view's own world points agree with every pair's
pointmaps of it:

    min  sum_e sum_{v in e} sum_p C_{v,e}(p) || X_v(p) - s_e P_e X_{v,e}(p) ||

with X_v(p) = cam_to_world_v(depth_v(p) K_v^-1 p). A view's depth is its initial depth
times exp(a_v + g_v(p)), g_v a coarse bilinear grid, so it can bend to reconcile the
pairs. View 0 fixes the gauge (pose and depth scale). Initialisation follows a
maximum-confidence spanning tree, chaining weighted similarity (Umeyama) fits.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from ..fitting.adam import Adam
from .two_view import pixel_rays

__all__ = ["AlignView", "AlignPair", "AlignResult", "global_align", "umeyama"]


@dataclass
class AlignView:
    name: str
    width: int
    height: int
    K: np.ndarray
    fix_focal: bool = True
    world_to_cam: np.ndarray | None = None   # pinned pose (else free)


@dataclass
class AlignPair:
    i: int
    j: int
    pts_i: np.ndarray   # [H_i,W_i,3] in i's camera frame
    pts_j: np.ndarray   # [H_j,W_j,3] in i's camera frame
    conf_i: np.ndarray  # [H_i,W_i]
    conf_j: np.ndarray

    @property
    def weight(self) -> float:
        return float(self.conf_i.mean() + self.conf_j.mean())


@dataclass
class AlignResult:
    world_to_cam: list[np.ndarray]
    K: list[np.ndarray]
    depth: list[np.ndarray]
    residual: list[float]          # per view: mean |error| / depth at measured pixels (confidence >= 0.5)
    residual_dense: list[float]    # per view: confidence-weighted over every sampled pixel
    support: list[float]           # per view: total confidence of the maps that constrain it
    pair_scale: dict[tuple[int, int], float]
    tree: list[tuple[int, int]]
    losses: list[float] = field(default_factory=list)


def umeyama(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """Weighted similarity (s, R, t) minimising sum w ||dst - (s R src + t)||^2."""
    w = np.ones(len(src)) if w is None else w
    w = w / w.sum()
    mu_s, mu_d = (w[:, None] * src).sum(0), (w[:, None] * dst).sum(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = (w[:, None] * xd).T @ xs
    U, S, Vt = np.linalg.svd(cov)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    var = (w * (xs**2).sum(1)).sum()
    s = float(np.trace(np.diag(S) @ D) / max(var, 1e-12))
    t = mu_d - s * R @ mu_s
    return s, R, t


def _maps_of(pairs: list[AlignPair], v: int) -> list[tuple[AlignPair, np.ndarray, np.ndarray]]:
    out = []
    for e in pairs:
        if e.i == v:
            out.append((e, e.pts_i, e.conf_i))
        if e.j == v:
            out.append((e, e.pts_j, e.conf_j))
    return out


def _spanning_tree(n: int, pairs: list[AlignPair]) -> list[tuple[int, int]]:
    """Prim's maximum spanning tree from view 0 over the summed pair confidences."""
    w = np.zeros((n, n))
    for e in pairs:
        w[e.i, e.j] += e.weight
        w[e.j, e.i] += e.weight
    inside, edges = {0}, []
    while len(inside) < n:
        best = None
        for a in inside:
            for b in range(n):
                if b not in inside and w[a, b] > 0 and (best is None or w[a, b] > best[2]):
                    best = (a, b, w[a, b])
        if best is None:
            break  # the rest is disconnected
        edges.append((best[0], best[1]))
        inside.add(best[1])
    return edges


def _quat_to_R(q: torch.Tensor) -> torch.Tensor:
    q = q / q.norm()
    w, x, y, z = q
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
    ])


def _quats_to_R(q: torch.Tensor) -> torch.Tensor:
    """[N,4] quaternions (w, x, y, z, any norm) -> [N,3,3] rotations."""
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(-1, 3, 3)


def _R_to_quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _initialise(views, pairs, tree):
    """Depth, cam-to-world and pair (scale, cam-to-world) from the spanning tree."""
    n = len(views)
    depth: list[np.ndarray | None] = [None] * n
    for v in range(n):  # the depth of the most confident map where the view is first
        own = [(e.conf_i.mean(), e) for e in pairs if e.i == v and e.conf_i.mean() > 0]
        if own:
            e = max(own, key=lambda x: x[0])[1]
            depth[v] = np.maximum(e.pts_i[..., 2], 1e-6)
    c2w = [np.eye(4) for _ in range(n)]
    if views[0].world_to_cam is not None:
        c2w[0] = np.linalg.inv(views[0].world_to_cam)
    placed = {0}
    for parent, child in tree:
        e = next((p for p in pairs if p.i == parent and p.j == child), None)
        rev = next((p for p in pairs if p.i == child and p.j == parent), None)
        if e is None:  # only (child, parent): child's frame holds both maps
            e, flip = rev, True
        else:
            flip = False
        if depth[child] is None:
            depth[child] = np.maximum((e.pts_i if flip else e.pts_j)[..., 2], 1e-6)
        if depth[parent] is None:
            depth[parent] = np.maximum((e.pts_j if flip else e.pts_i)[..., 2], 1e-6)
        pv, cv = views[parent], views[child]
        if not flip:
            # the child's points in the parent's frame (parent's depth units) <- its own points
            s_pair = _robust_ratio(depth[parent], e.pts_i[..., 2], e.conf_i)
            src = pixel_rays(cv.width, cv.height, cv.K) * depth[child][..., None]
            dst, conf = s_pair * e.pts_j, e.conf_j
        else:
            # the parent's points in the child's frame (child's units) <- the parent's own points
            s_pair = _robust_ratio(depth[child], e.pts_i[..., 2], e.conf_i)
            src = pixel_rays(pv.width, pv.height, pv.K) * depth[parent][..., None]
            dst, conf = s_pair * e.pts_j, e.conf_j
        wgt = conf.reshape(-1)
        keep = wgt > 0
        s, R, t = umeyama(src.reshape(-1, 3)[keep], dst.reshape(-1, 3)[keep], wgt[keep])
        if not flip:  # x_parent = R (s x_child) + t: rescale the child's depth, chain the pose
            depth[child] = depth[child] * s
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, t
        else:  # x_child = s R x_parent + t, so in parent units x_child/s = R x_parent + t/s
            depth[child] = depth[child] / s
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R.T, -R.T @ t / s
        c2w[child] = c2w[parent] @ T
        placed.add(child)
    for v in range(n):
        if depth[v] is None:
            depth[v] = np.ones((views[v].height, views[v].width))
    return depth, c2w, placed


def _pinned_units(views, c2w: list[np.ndarray], placed: set[int]) -> float:
    """Units of the pinned poses per unit of the pairs' chain (``c2w``, view 0's depth): the
    median ratio of the pinned views' distances from view 0 to the chain's (1 without any)."""
    origin = np.linalg.inv(views[0].world_to_cam)[:3, 3] if views[0].world_to_cam is not None else np.zeros(3)
    ratios = []
    for v in sorted(placed - {0}):
        if views[v].world_to_cam is None:
            continue
        chain = float(np.linalg.norm(c2w[v][:3, 3] - c2w[0][:3, 3]))
        held = float(np.linalg.norm(np.linalg.inv(views[v].world_to_cam)[:3, 3] - origin))
        if chain > 1e-9 and held > 1e-9:
            ratios.append(held / chain)
    return float(np.median(ratios)) if ratios else 1.0


def _robust_ratio(a: np.ndarray, b: np.ndarray, conf: np.ndarray) -> float:
    m = (conf > 0) & (b > 1e-9) & np.isfinite(a) & np.isfinite(b)
    if not m.any():
        return 1.0
    return float(np.median(a[m] / b[m]))


def global_align(
    views: list[AlignView],
    pairs: list[AlignPair],
    *,
    iters: int = 300,
    lr: float = 0.01,
    samples: int = 4096,
    grid: tuple[int, int] = (6, 8),
    seed: int = 0,
    progress=None,
) -> AlignResult:
    n = len(views)
    if min(grid) < 2:
        raise ValueError(f"the depth correction grid needs at least 2 x 2 nodes, got {grid}")
    pairs = [e for e in pairs if e.conf_i.sum() > 0 or e.conf_j.sum() > 0]
    tree = _spanning_tree(n, pairs)
    depth0, c2w0, placed = _initialise(views, pairs, tree)
    rng = np.random.default_rng(seed)
    pinned = [vw.world_to_cam is not None for vw in views]
    # the pairs' chain counts in view 0's depth; pinned poses in their own units: start every
    # depth and free position in those (an alignment left to find a factor of ten or a
    # hundred in its scales stops short: strecha_fountain placed by its poses ended with its
    # maps 105-482 % apart)
    units = _pinned_units(views, c2w0, placed)
    depth0 = [d * units for d in depth0]
    for v in range(n):
        c2w0[v][:3, 3] *= units
        if pinned[v]:
            c2w0[v] = np.linalg.inv(views[v].world_to_cam)
    # work in units of view 0's median depth, unless pinned poses fix the units
    scale_ref = 1.0 if any(pinned) else (float(np.median(depth0[0])) or 1.0)

    # --- parameters --------------------------------------------------------------------------
    free_pose = [v != 0 and not pinned[v] for v in range(n)]
    q = [torch.tensor(_R_to_quat(c2w0[v][:3, :3]), dtype=torch.float64, requires_grad=free_pose[v]) for v in range(n)]
    c = [torch.tensor(c2w0[v][:3, 3] / scale_ref, dtype=torch.float64, requires_grad=free_pose[v]) for v in range(n)]
    log_f = [torch.tensor(np.log(views[v].K[0, 0]), dtype=torch.float64, requires_grad=not views[v].fix_focal)
             for v in range(n)]
    a = [torch.zeros((), dtype=torch.float64, requires_grad=v != 0 or any(pinned[1:])) for v in range(n)]
    g = [torch.zeros(1, 1, *grid, dtype=torch.float64, requires_grad=True) for _ in range(n)]
    pq, pt, ps = {}, {}, {}
    for e in pairs:
        key = (e.i, e.j)
        pq[key] = torch.tensor(_R_to_quat(c2w0[e.i][:3, :3]), dtype=torch.float64, requires_grad=True)
        pt[key] = torch.tensor(c2w0[e.i][:3, 3] / scale_ref, dtype=torch.float64, requires_grad=True)
        ps[key] = torch.tensor(np.log(_robust_ratio(depth0[e.i], e.pts_i[..., 2], e.conf_i) / scale_ref),
                               dtype=torch.float64, requires_grad=True)

    # --- samples: fixed pixels of every map, all maps' in one batch ------------------------
    keys = list(pq)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("v", "pair", "u", "w", "D", "X", "C")}
    for v in range(n):
        vw = views[v]
        D = depth0[v] / scale_ref
        for e, pts, conf in _maps_of(pairs, v):
            flat = conf.reshape(-1)
            idx = np.flatnonzero(flat > 0)
            if idx.size == 0:
                continue
            if idx.size > samples:
                idx = rng.choice(idx, samples, replace=False, p=flat[idx] / flat[idx].sum())
            for name, value in (("v", np.full(idx.size, v)), ("pair", np.full(idx.size, keys.index((e.i, e.j)))),
                                ("u", idx % vw.width), ("w", idx // vw.width), ("D", D.reshape(-1)[idx]),
                                ("X", pts.reshape(-1, 3)[idx]), ("C", flat[idx])):
                cols[name].append(value)
    has_terms = bool(cols["v"])
    batch = {k: torch.tensor(np.concatenate(vals) if vals else np.zeros((0, 3) if k == "X" else 0),
                             dtype=torch.long if k in ("v", "pair") else torch.float64) for k, vals in cols.items()}
    sv, sp = batch["v"], batch["pair"]
    size = torch.tensor([[vw.width, vw.height] for vw in views], dtype=torch.float64)
    # the grid's coordinates of each sample (align_corners: the grid's corners at the image's)
    gxy = torch.stack([batch["u"], batch["w"]], -1) / (size[sv] - 1).clamp_min(1) * \
        torch.tensor([grid[1] - 1, grid[0] - 1], dtype=torch.float64)
    cell = gxy.floor().clamp(min=0).minimum(torch.tensor([grid[1] - 2, grid[0] - 2])).long()
    frac = gxy - cell
    corner = sv * (grid[0] * grid[1]) + cell[:, 1] * grid[1] + cell[:, 0]
    Kt = torch.tensor(np.array([vw.K for vw in views]), dtype=torch.float64)
    cx, cy, aspect = Kt[:, 0, 2], Kt[:, 1, 2], Kt[:, 1, 1] / Kt[:, 0, 0]

    params = [p for p in q + c + log_f + a + g + list(pq.values()) + list(pt.values()) + list(ps.values())
              if p.requires_grad]
    optimizers = [Adam(p.data, lr) for p in params]

    def grid_correction() -> torch.Tensor:
        """Each sample's depth correction: its view's grid, bilinear."""
        flat, w = torch.cat(g).reshape(-1), grid[1]
        fx, fy = frac[:, 0], frac[:, 1]
        return ((1 - fx) * (1 - fy) * flat[corner] + fx * (1 - fy) * flat[corner + 1]
                + (1 - fx) * fy * flat[corner + w] + fx * fy * flat[corner + w + 1])

    def residuals() -> torch.Tensor:
        """|| X_v(p) - s_e P_e X_{v,e}(p) || of every sample."""
        f = torch.exp(torch.stack(log_f))[sv]
        d = batch["D"] * torch.exp(torch.stack(a)[sv] + grid_correction())
        cam = torch.stack([(batch["u"] - cx[sv]) / f * d, (batch["w"] - cy[sv]) / (f * aspect[sv]) * d, d], -1)
        world = torch.einsum("sij,sj->si", _quats_to_R(torch.stack(q))[sv], cam) + torch.stack(c)[sv]
        moved = torch.einsum("sij,sj->si", _quats_to_R(torch.stack([pq[k] for k in keys]))[sp], batch["X"])
        target = torch.exp(torch.stack([ps[k] for k in keys]))[sp, None] * moved + torch.stack([pt[k] for k in keys])[sp]
        return (world - target).norm(dim=-1)

    losses = []
    C = batch["C"]
    for it in range(iters if has_terms else 0):  # nothing to align without a single confident pair
        for p, opt in zip(params, optimizers):
            p.grad = None
            opt.lr = lr * max(0.05, 1 - it / max(iters, 1))  # linear decay to a twentieth
        loss = (C * residuals()).sum() / C.sum() + 1e-3 * sum((gv**2).mean() for gv in g)
        loss.backward()
        for p, opt in zip(params, optimizers):
            if p.grad is not None:
                opt.step(p.grad)
        losses.append(float(loss.detach()))
        if progress is not None:
            progress(it + 1, iters)

    # --- results -------------------------------------------------------------------------------
    with torch.no_grad():
        res_num, res_den = np.zeros(n), np.zeros(n)
        meas_num, meas_den = np.zeros(n), np.zeros(n)
        if has_terms:
            rel = (residuals() / (batch["D"] * torch.exp(torch.stack(a)[sv]))).numpy()
            Cn, vn = C.numpy(), sv.numpy()
            measured = Cn >= 0.5
            res_num += np.bincount(vn, Cn * rel, n)
            res_den += np.bincount(vn, Cn, n)
            meas_num += np.bincount(vn[measured], rel[measured], n)
            meas_den += np.bincount(vn[measured], minlength=n)
        w2c, Ks, depths = [], [], []
        for v in range(n):
            vw = views[v]
            c2w = np.eye(4)
            c2w[:3, :3] = _quat_to_R(q[v]).numpy()
            c2w[:3, 3] = c[v].numpy()
            w2c.append(vw.world_to_cam.copy() if pinned[v] else np.linalg.inv(c2w))
            K = vw.K.copy()
            f = float(np.exp(log_f[v].item()))
            K[1, 1] *= f / K[0, 0]
            K[0, 0] = f
            Ks.append(K)
            corr = F.interpolate(g[v], size=(vw.height, vw.width), mode="bilinear", align_corners=True)[0, 0].numpy()
            depths.append((depth0[v] / scale_ref * np.exp(a[v].item() + corr)).astype(np.float32))
        pair_scale = {k: float(np.exp(ps[k].item())) for k in ps}
    dense = [float(res_num[v] / res_den[v]) if res_den[v] > 0 else float("inf") for v in range(n)]
    residual = [float(meas_num[v] / meas_den[v]) if meas_den[v] > 0 else dense[v] for v in range(n)]
    for v in range(n):
        if v not in placed:
            residual[v] = dense[v] = float("inf")
    return AlignResult(w2c, Ks, depths, residual, dense, res_den.tolist(), pair_scale, tree, losses)
