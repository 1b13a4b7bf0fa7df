"""Triangle meshes of a scene's depth maps: each view's depth as a grid of triangles, torn
where the depth jumps, merged over views and thinned to a triangle budget.

The splats draw the scene; a mesh is what a page walks against (collision) and what users of
mesh tools ask for. Every view's z-depth (the coarse stage's, in the scene's world) becomes a
surface: the pixels of every ``step``-th row and column are vertices, and two triangles join
each square of four whose depths agree (the largest within ``max_jump`` of the smallest, in
ratio): a depth edge is a gap, not a wall of stretched triangles between a chair and the wall
behind it. A later view's triangles that a former view already holds (all three corners seen
by it at the depth it has there) are left out, so the photos' surfaces win over the anchors'.
Pure numpy: the file formats live in :mod:`glados.io.glb`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import Camera

__all__ = ["SurfaceMesh", "SurfaceView", "depth_surface", "merged_surface", "grid_step_for"]

MAX_TRIANGLES = 200_000
MAX_JUMP = 0.05      # a square whose depths differ by more than 5 % is a depth edge: no triangles
SEEN_TOLERANCE = 0.03  # a point within 3 % of a former view's depth there is that view's surface


@dataclass(frozen=True)
class SurfaceView:
    """One view's depth map with its camera (at the depth map's size) and colours."""

    depth: np.ndarray            # [H, W] z-depth; <= 0 or not finite: no surface there
    camera: Camera
    image: np.ndarray | None = None  # [H, W, 3] floats in [0, 1] or uint8; None: grey


@dataclass
class SurfaceMesh:
    """Triangles in the scene's world (the frame of scene.ply and cameras.json)."""

    vertices: np.ndarray  # [V, 3] float32
    faces: np.ndarray     # [F, 3] int32 indices into vertices
    colours: np.ndarray   # [V, 3] uint8

    @staticmethod
    def empty() -> "SurfaceMesh":
        return SurfaceMesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.uint8))

    def __len__(self) -> int:
        return len(self.faces)

    def without_unused_vertices(self) -> "SurfaceMesh":
        used = np.unique(self.faces)
        remap = np.full(len(self.vertices), -1, np.int64)
        remap[used] = np.arange(len(used))
        return SurfaceMesh(self.vertices[used], remap[self.faces].astype(np.int32), self.colours[used])


def _colours(image: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    if image is None:
        return np.full((*shape, 3), 160, np.uint8)
    img = np.asarray(image)
    if img.shape[:2] != shape:
        raise ValueError(f"image {img.shape[:2]} does not match its depth map {shape}")
    if img.dtype != np.uint8:
        img = np.clip(np.rint(img.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    return img[..., :3]


def depth_surface(view: SurfaceView, step: int = 1, max_jump: float = MAX_JUMP) -> SurfaceMesh:
    """``view``'s depth map as triangles on every ``step``-th pixel (see the module's docstring)."""
    if step < 1:
        raise ValueError(f"step must be >= 1, got {step}")
    depth = np.asarray(view.depth, np.float64)
    if depth.shape != (view.camera.height, view.camera.width):
        raise ValueError(f"depth {depth.shape} does not match the camera's {view.camera.height}x{view.camera.width}")
    points = view.camera.unproject(np.where(np.isfinite(depth), depth, 0.0))[::step, ::step]
    colours = _colours(view.image, depth.shape)[::step, ::step]
    d = depth[::step, ::step]
    rows, cols = d.shape
    valid = np.isfinite(d) & (d > 0)
    index = np.arange(rows * cols).reshape(rows, cols)
    # the four corners of every square: top-left, top-right, bottom-left, bottom-right
    tl, tr, bl, br = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]
    corners = np.stack([d[:-1, :-1], d[:-1, 1:], d[1:, :-1], d[1:, 1:]], axis=-1)
    ok = np.stack([valid[:-1, :-1], valid[:-1, 1:], valid[1:, :-1], valid[1:, 1:]], axis=-1).all(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ok &= corners.max(-1) <= corners.min(-1) * (1.0 + max_jump)
    # two triangles per kept square, wound counter-clockwise as the camera sees them (y down)
    upper = np.stack([tl[ok], bl[ok], tr[ok]], axis=-1)
    lower = np.stack([tr[ok], bl[ok], br[ok]], axis=-1)
    faces = np.concatenate([upper, lower]).astype(np.int32)
    return SurfaceMesh(points.reshape(-1, 3).astype(np.float32), faces, colours.reshape(-1, 3))


def _seen_by(points: np.ndarray, view: SurfaceView, tolerance: float) -> np.ndarray:
    """Which of ``points`` [N, 3] lie on ``view``'s surface: in its picture, at its depth there."""
    uv, z = view.camera.project(points)
    h, w = view.depth.shape
    with np.errstate(invalid="ignore"):
        u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    seen = np.zeros(len(points), bool)
    ui, vi = u[inside].astype(np.int64), v[inside].astype(np.int64)
    there = np.asarray(view.depth, np.float64)[vi, ui]
    seen[inside] = np.isfinite(there) & (there > 0) & (np.abs(z[inside] - there) <= tolerance * there)
    return seen


def grid_step_for(views: list[SurfaceView], max_triangles: int = MAX_TRIANGLES) -> int:
    """The smallest sampling step at which every view's full grid of triangles fits the budget."""
    if max_triangles < 2:
        raise ValueError(f"max_triangles must be >= 2, got {max_triangles}")
    squares = sum(max(v.depth.shape[0] - 1, 0) * max(v.depth.shape[1] - 1, 0) for v in views)
    return max(1, math.ceil(math.sqrt(2 * squares / max_triangles)))


def merged_surface(views: list[SurfaceView], max_triangles: int = MAX_TRIANGLES, max_jump: float = MAX_JUMP,
                   seen_tolerance: float = SEEN_TOLERANCE) -> SurfaceMesh:
    """Every view's surface in one mesh of at most ``max_triangles``: the views in order (the
    photos first), a view's faces that an earlier view already holds left out; the grid step
    is the smallest that fits the budget (a coarser grid, not a hole, where it is tight)."""
    step = grid_step_for(views, max_triangles)
    while True:
        parts: list[SurfaceMesh] = []
        for k, view in enumerate(views):
            mesh = depth_surface(view, step, max_jump)
            if k and len(mesh):
                seen = np.zeros(len(mesh.vertices), bool)
                for earlier in views[:k]:
                    seen |= _seen_by(mesh.vertices.astype(np.float64), earlier, seen_tolerance)
                keep = ~seen[mesh.faces].all(axis=1)
                mesh = SurfaceMesh(mesh.vertices, mesh.faces[keep], mesh.colours)
            parts.append(mesh.without_unused_vertices())
        merged = _concatenated(parts)
        if len(merged) <= max_triangles:
            return merged
        step += 1  # only where the seen-faces rule left out too few: one step coarser


def _concatenated(parts: list[SurfaceMesh]) -> SurfaceMesh:
    if not parts:
        return SurfaceMesh.empty()
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return SurfaceMesh(np.concatenate([p.vertices for p in parts]),
                       np.concatenate([p.faces + o for p, o in zip(parts, offsets)]).astype(np.int32),
                       np.concatenate([p.colours for p in parts]))
