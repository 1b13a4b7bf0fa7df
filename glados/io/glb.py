"""Binary glTF (``.glb``) meshes of a scene, written with trimesh.

Conventions: the vertices are stored in the scene's own world (the frame of ``scene.ply``
and ``cameras.json``: photo 0's OpenCV camera, x right, y down, z forward), and the mesh's
one node carries the rotation diag(1, -1, -1) that turns that frame into glTF's (y up, the
viewer looking down -z), so a glTF viewer shows the scene upright as photo 0 saw it. A
program that wants the scene's own coordinates (the tour page, to walk among the splats)
undoes that node's matrix. Colours are per vertex, sRGB bytes as in the photos.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..geometry.surface_mesh import SurfaceMesh
from .atomic import atomic_write_bytes

__all__ = ["write_glb", "read_glb", "GLTF_FROM_SCENE"]

# the scene's world (OpenCV axes) to glTF's (y up, -z forward); a rotation, its own inverse
GLTF_FROM_SCENE = np.diag([1.0, -1.0, -1.0, 1.0])
NODE_NAME = "glados_scene"


def write_glb(path: str | os.PathLike, mesh: SurfaceMesh, *, coloured: bool = True) -> Path:
    """``mesh`` as a .glb at ``path`` (written whole or not at all); ``coloured=False`` leaves
    the vertex colours out (a collider needs none)."""
    import trimesh

    tri = trimesh.Trimesh(vertices=np.asarray(mesh.vertices, np.float64), faces=np.asarray(mesh.faces),
                          vertex_colors=mesh.colours if coloured else None, process=False)
    scene = trimesh.Scene()
    scene.add_geometry(tri, node_name=NODE_NAME, geom_name=NODE_NAME, transform=GLTF_FROM_SCENE)
    return atomic_write_bytes(Path(path), scene.export(file_type="glb"))


def read_glb(path: str | os.PathLike) -> SurfaceMesh:
    """A .glb written by :func:`write_glb`, back in the scene's world (the node's rotation undone)."""
    import trimesh

    loaded = trimesh.load(str(path), force="mesh", process=False)  # node transforms applied: glTF's frame
    vertices = trimesh.transform_points(np.asarray(loaded.vertices), np.linalg.inv(GLTF_FROM_SCENE))
    colours = getattr(loaded.visual, "vertex_colors", None)
    colours = np.asarray(colours)[:, :3] if colours is not None and len(colours) == len(vertices) \
        else np.full((len(vertices), 3), 160, np.uint8)
    return SurfaceMesh(vertices.astype(np.float32), np.asarray(loaded.faces, np.int32), colours.astype(np.uint8))
