"""Issue 42 item 2: the views' depth maps as one triangle mesh, written as .glb and read back
by trimesh (a third-party reader)."""

from __future__ import annotations

import numpy as np
import pytest

from glados.camera import Camera
from glados.geometry.surface_mesh import SurfaceView, depth_surface, grid_step_for, merged_surface
from glados.io.glb import GLTF_FROM_SCENE, read_glb, write_glb


def _camera(width=40, height=30, center=(0.0, 0.0, 0.0)) -> Camera:
    cam = Camera.from_fov(width, height, 60.0)
    pose = np.eye(4)
    pose[:3, 3] = -np.asarray(center, float)  # no rotation: t = -C
    return cam.with_pose(pose)


def _wall(cam: Camera, z: float) -> np.ndarray:
    """The z-depth of the plane world z = ``z`` in ``cam`` (which looks down +z)."""
    return np.full((cam.height, cam.width), z - cam.center[2])


def test_a_plane_becomes_a_full_grid_on_the_plane():
    cam = _camera()
    mesh = depth_surface(SurfaceView(_wall(cam, 2.0), cam, np.full((30, 40, 3), 0.5)))
    assert len(mesh) == 2 * 39 * 29
    assert np.allclose(mesh.vertices[:, 2], 2.0, atol=1e-5)
    assert (mesh.colours == 128).all()
    # every triangle faces the camera (its normal points back towards the origin)
    v = mesh.vertices[mesh.faces].astype(np.float64)
    normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert (normals[:, 2] < 0).all()


def test_a_depth_edge_is_a_gap_not_a_stretched_wall():
    cam = _camera()
    depth = _wall(cam, 2.0)
    depth[:, 20:] = 4.0  # a step: the right half twice as far
    depth[5, 5] = np.nan  # and a pixel with no depth
    mesh = depth_surface(SurfaceView(depth, cam))
    z = mesh.vertices[mesh.faces][..., 2]
    assert (np.ptp(z, axis=1) < 1e-4).all()  # no triangle joins the two depths
    assert len(mesh) == 2 * (19 * 29 + 19 * 29) - 2 * 4  # the nan pixel's four squares are gone
    assert np.isfinite(mesh.vertices[np.unique(mesh.faces)]).all()


def test_a_second_view_adds_only_what_the_first_does_not_hold():
    first, second = _camera(), _camera(center=(1.0, 0.0, 0.0))  # moved right: sees more of the wall's right
    views = [SurfaceView(_wall(first, 2.0), first), SurfaceView(_wall(second, 2.0), second)]
    alone = depth_surface(views[0])
    merged = merged_surface(views, max_triangles=100_000)
    extra = len(merged) - len(alone)
    assert 0 < extra < 0.6 * len(depth_surface(views[1]))
    # what the second added lies right of what the first sees
    added = merged.vertices[merged.faces[len(alone):]].reshape(-1, 3)
    assert added[:, 0].max() > alone.vertices[:, 0].max()
    assert np.allclose(merged.vertices[:, 2], 2.0, atol=1e-5)


def test_the_triangle_budget_is_kept_by_a_coarser_grid():
    cams = [_camera(200, 150), _camera(200, 150, center=(0.0, 0.0, -1.0))]
    views = [SurfaceView(_wall(c, 2.0 + k), c) for k, c in enumerate(cams)]  # two walls: nothing shared
    assert grid_step_for(views, 10_000) == 4  # 2 x 2 x 199 x 149 triangles at step 1
    mesh = merged_surface(views, max_triangles=10_000)
    assert 5_000 < len(mesh) <= 10_000
    with pytest.raises(ValueError):
        merged_surface(views, max_triangles=1)


def test_glb_reads_back_in_trimesh_upright_and_in_our_frame(tmp_path):
    import trimesh

    cam = _camera()
    depth = _wall(cam, 2.0)
    depth[:10] = 1.5  # the top rows nearer (y down: the top of the picture has y < 0)
    image = np.zeros((30, 40, 3), np.uint8)
    image[..., 0] = np.arange(40)[None, :] * 6
    mesh = merged_surface([SurfaceView(depth, cam, image)])
    write_glb(tmp_path / "mesh.glb", mesh)
    write_glb(tmp_path / "collider.glb", mesh, coloured=False)
    for name in ("mesh.glb", "collider.glb"):
        loaded = trimesh.load(str(tmp_path / name), force="mesh", process=False)
        assert len(loaded.faces) == len(mesh)
        # glTF's frame: y up, the camera looking down -z; the picture's top has y > 0 there
        want = trimesh.transform_points(mesh.vertices.astype(np.float64), GLTF_FROM_SCENE)
        assert np.allclose(loaded.bounds, [want.min(0), want.max(0)], atol=1e-5)
        assert loaded.bounds[1, 2] < 0 and loaded.vertices[:, 1].max() > 0
    back = read_glb(tmp_path / "mesh.glb")
    assert np.allclose(back.vertices, mesh.vertices, atol=1e-6) and (back.faces == mesh.faces).all()
    assert (back.colours == mesh.colours).all()
