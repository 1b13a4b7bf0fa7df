"""The author's placement (``--camera-poses``): read as other tools write it, and held."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from glados.camera import rotation_angle_deg
from glados.settings.config import preset
from glados.io.placement import PlacementError, parse_camera_poses, read_camera_poses
from glados.pipeline import Pipeline
from glados.priors.base import DepthEstimator
from glados.priors.classical.depth import PopupDepth
from glados.priors.registry import build_priors
from glados.sessions.store import SessionStore

from helpers.images import write_pair


def _pose(yaw_deg: float, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """World-to-camera of a camera at ``centre`` turned ``yaw_deg`` to the right (OpenCV axes)."""
    R_c2w = Rotation.from_euler("y", yaw_deg, degrees=True).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R_c2w.T
    T[:3, 3] = -R_c2w.T @ np.asarray(centre, float)
    return T


def _some_world() -> np.ndarray:
    """An arbitrary world frame: where another tool put its origin and axes."""
    W = np.eye(4)
    W[:3, :3] = Rotation.from_euler("xyz", [20, -35, 50], degrees=True).as_matrix()
    W[:3, 3] = [3.0, -1.0, 7.5]
    return W


def test_poses_in_any_world_frame_come_out_relative_to_photo_0():
    a, b = _pose(0), _pose(70, centre=(1.0, 0, 0.5))
    W = _some_world()  # world coordinates x' = W x: a camera's world-to-camera becomes T W^-1
    doc = {"convention": "opencv", "views": {"view_a": {"world_to_camera": (a @ np.linalg.inv(W)).tolist()},
                                             "view_b": {"camera_to_world": np.linalg.inv(b @ np.linalg.inv(W)).tolist()}}}
    placement = parse_camera_poses(doc, 2)
    assert placement.placed == [0, 1] and not placement.metric
    assert np.allclose(placement.world_to_camera[0], np.eye(4), atol=1e-9)
    assert np.allclose(placement.world_to_camera[1], b, atol=1e-9)
    assert np.allclose(placement.relative(0, 1), b, atol=1e-9)
    # the round trip through the manifest keeps it
    again = type(placement).from_dict(json.loads(json.dumps(placement.to_dict())))
    assert np.allclose(again.world_to_camera[1], b, atol=1e-9)


def test_opengl_cameras_are_turned_into_opencv_axes():
    b = _pose(40, centre=(0.5, 0.2, -1.0))
    gl = np.diag([1.0, -1.0, -1.0, 1.0])  # an OpenGL camera's axes are OpenCV's with y and z flipped
    doc = {"convention": "opengl", "metric": True,
           "views": {"view_0": {"world_to_camera": (gl @ np.eye(4)).tolist()},
                     "view_1": {"world_to_camera": (gl @ b).tolist()}}}
    placement = parse_camera_poses(doc, 3)
    assert placement.metric and placement.placed == [0, 1]  # photo 2 is left to the program
    assert np.allclose(placement.world_to_camera[1], b, atol=1e-9)


@pytest.mark.parametrize("doc, says", [
    ({"views": {"view_0": {"world_to_camera": np.eye(4).tolist()}, "view_5": {"world_to_camera": np.eye(4).tolist()}}},
     "the tour has 2 photos"),
    ({"views": {"kitchen": {"world_to_camera": np.eye(4).tolist()}}}, "names no photo"),
    ({"views": {"view_1": {"world_to_camera": np.eye(4).tolist()}}}, "place view_0"),
    ({"views": {"view_0": {"world_to_camera": (2 * np.eye(4)).tolist()}}}, "last row"),
    ({"views": {"view_0": {"world_to_camera": np.diag([2.0, 2, 2, 1]).tolist()}}}, "is not a rotation"),
    ({"views": {"view_0": {"world_to_camera": np.diag([1.0, 1, -1, 1]).tolist()}}}, "is not a rotation"),
    ({"views": {"view_0": {"world_to_camera": np.eye(4).tolist(), "camera_to_world": np.eye(4).tolist()}}},
     "one of world_to_camera and camera_to_world"),
    ({"views": {"view_0": {"world_to_camera": [[1, 2], [3, 4]]}}}, "4 x 4"),
    ({"convention": "colmap", "views": {}}, "convention 'colmap'"),
    ({"view_0": {}}, "expected"),
    ({"views": {"view_a": {"world_to_camera": np.eye(4).tolist()}, "view_0": {"world_to_camera": np.eye(4).tolist()}}},
     "given twice"),
])
def test_a_file_that_cannot_be_used_says_what_to_change(doc, says):
    with pytest.raises(PlacementError, match=says):
        parse_camera_poses(doc, 2)


def test_a_missing_or_broken_file_is_named(tmp_path):
    with pytest.raises(PlacementError, match="does not exist"):
        read_camera_poses(tmp_path / "poses.json", 2)
    (tmp_path / "poses.json").write_text("{not json")
    with pytest.raises(PlacementError, match="is not JSON"):
        read_camera_poses(tmp_path / "poses.json", 2)


def test_the_command_line_refuses_a_bad_placement_before_making_a_session(tmp_path, capsys):
    from glados import cli

    a, b = write_pair(tmp_path, 160, 120, seed=3)
    (tmp_path / "poses.json").write_text(json.dumps({"views": {"view_b": {"world_to_camera": np.eye(4).tolist()}}}))
    code = cli.main(["--sessions", str(tmp_path / "s"), "run", str(a), str(b), "--camera-poses",
                     str(tmp_path / "poses.json"), "-q"])
    assert code == cli.EXIT_INPUT
    assert "place view_0" in capsys.readouterr().err
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").iterdir())


@pytest.mark.slow
def test_a_placed_pair_at_one_spot_is_bridged_and_held_where_the_author_put_it(tmp_path):
    """Two made-up photos that share nothing, B turned 75 degrees right at A's spot (the
    layouts' own guess would be a Manhattan turn)."""
    from glados.io.placement import Placement

    a, b = write_pair(tmp_path, 256, 192, seed=31)
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False
    cfg.inputs.working_long_side = 256
    cfg.coarse.fit_steps = 20
    placed = _pose(75)
    session = SessionStore(tmp_path / "s").create([a, b], cfg, seed=1, placement=Placement({0: np.eye(4), 1: placed}))
    assert session.placement().placed == [0, 1]
    pipe = Pipeline(session)
    links = pipe.run_stage("bridge").links
    layouts = links[0].layouts
    assert len(layouts) == cfg.bridge.m and all(lay["source"] == "placement" for lay in layouts)
    assert rotation_angle_deg(np.array(layouts[0]["R_b"]), placed[:3, :3]) < 1e-6
    assert "where the author placed it" in layouts[0]["layout"] and "anchor_in_a" not in links[0].layout
    state = pipe.run_stage("coarse")
    rep = state.reports["coarse"]
    assert not rep["failed"], rep["failures"]
    assert rep["placed_by_author"] == ["view_1"]
    cam_a, cam_b = state.cameras["view_0"], state.cameras["view_1"]
    assert rotation_angle_deg(cam_b.R @ cam_a.R.T, placed[:3, :3]) < 1e-6
    assert np.linalg.norm(cam_b.center - cam_a.center) < 1e-9


class _KnownDepth(DepthEstimator):
    """The room's own depth of the photos (a depth model that knows them well), the pop-up's
    of anything else: the made-up room's colours defeat the pop-up's floor line."""

    def __init__(self, photos, depths):
        self.photos, self.depths = photos, depths
        self.fallback = PopupDepth()

    def depth(self, image, K=None):
        for photo, d in zip(self.photos, self.depths):
            if photo.shape == image.shape and float((photo - image).abs().mean()) < 2 / 255:
                return d
        return self.fallback.depth(image, K)


@pytest.mark.slow
def test_a_pair_placed_apart_is_bridged_from_the_middle_of_its_baseline(tmp_path):
    """Two views of the synthetic room 1.4 units apart, turned 33 degrees, placed by their
    poses (in the room's units, metric): the anchor is made half-way along the baseline and
    held there with the photos."""
    import torch

    from glados.camera import look_at
    from glados.io.images import save_png
    from glados.io.placement import Placement
    from glados.render import render
    from glados.sessions.store import InputSpec

    from helpers.synthetic_scene import textured_room

    room = textured_room(seed=3)
    cams = [look_at([-0.7, -0.2, 0.0], [-1.2, 0.0, 3.0], width=256, height=192, fov_y_deg=55),
            look_at([0.7, -0.2, 0.0], [1.8, 0.0, 2.5], width=256, height=192, fov_y_deg=55)]
    paths, depths, photos = [], [], []
    for name, cam in zip("ab", cams):
        with torch.no_grad():
            out = render(room, cam)
        save_png(tmp_path / f"{name}.png", (255 * out.rgb.clamp(0, 1).numpy()).round().astype(np.uint8))
        paths.append(tmp_path / f"{name}.png")
        depths.append(torch.where(out.depth > 0, out.depth, out.depth.max()))
        photos.append(out.rgb.clamp(0, 1))
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False
    cfg.inputs.working_long_side = 256
    cfg.coarse.fit_steps = 20
    cfg.bridge.overlap_links = False  # they share a little of the back wall: bridged all the same
    cfg.prior_settings.pointmap.pair_min_matches = 30  # the made-up room has ~90 SIFT features a view
    placement = Placement.from_world_poses({0: cams[0].world_to_cam, 1: cams[1].world_to_cam}, metric=True)
    session = SessionStore(tmp_path / "s").create([InputSpec(p, c.K) for p, c in zip(paths, cams)], cfg, seed=1,
                                                  placement=placement)
    pipe = Pipeline(session, priors=build_priors(cfg, overrides={"depth": _KnownDepth(photos, depths)}))
    link = pipe.run_stage("bridge").links[0]
    layout = link.layout
    assert "anchor_in_a" in layout and layout["scale"] == "metric placement"
    assert layout["seen"] > 0.5, layout["seen"]  # the photos' pixels cover most of it before filling
    state = pipe.run_stage("coarse")
    rep = state.reports["coarse"]
    assert not rep["failed"], rep["failures"]
    assert rep["placed_by_author"] == ["anchor_0", "view_1"]
    cam_a, cam_b, anchor = (state.cameras[k] for k in ("view_0", "view_1", "anchor_0"))
    truth = placement.relative(0, 1)
    assert rotation_angle_deg(cam_b.R @ cam_a.R.T, truth[:3, :3]) < 1e-3
    centre, want = cam_b.center - cam_a.center, -truth[:3, :3].T @ truth[:3, 3]
    cosine = centre @ want / np.linalg.norm(centre) / np.linalg.norm(want)
    assert np.degrees(np.arccos(np.clip(cosine, -1, 1))) < 1e-2
    assert abs(float(np.median(state.depths["view_0"])) - 1.0) < 0.02  # the scene's unit: photo 0's median depth
    middle = 0.5 * (cam_a.center + cam_b.center)
    assert np.linalg.norm(anchor.center - middle) < 1e-4 * np.linalg.norm(centre)


def test_the_eval_places_a_scenes_photos_by_its_poses_only_when_asked(tmp_path):
    from glados.eval.protocol import SceneData

    W = _some_world()
    a, b = _pose(0) @ np.linalg.inv(W), _pose(-50, centre=(0.0, 0.0, 1.0)) @ np.linalg.inv(W)
    scene = SceneData("s", tmp_path, [tmp_path / "a.png", tmp_path / "b.png"], poses={"view_0": a, "view_1": b})
    assert scene.placement() is None  # inferred, unless --placement dataset
    scene.placed = True
    placement = scene.placement()
    assert placement.placed == [0, 1] and np.allclose(placement.world_to_camera[1], _pose(-50, centre=(0, 0, 1.0)))
    scene.poses.pop("view_0")
    assert scene.placement() is None  # photo 0's pose is the frame the others need


@pytest.mark.slow
def test_a_picked_orbit_layout_is_held_where_it_stands_b(tmp_path):
    """The box room photographed from two spots round its middle, B turned 100 degrees; with
    orbit layouts on and the orbit candidate of the right turn picked, the coarse stage holds
    B and the anchor where that layout put them (no author's placement)."""
    from glados.geometry.bridge_layout import orbit_centre
    from glados.io.images import save_png
    from glados.sessions.store import InputSpec

    import torch

    from helpers.box_room import EYE, camera_R, depth_room, intrinsics, render_room

    size = (256, 192)
    K = intrinsics(f=200.0, size=size)
    R_a, R_b = camera_R(0.0, -10.0), camera_R(100.0, -10.0)
    true = R_b @ R_a.T
    eye_b = EYE + 1.2 * (R_a.T @ orbit_centre(true))   # both look at a point 1.2 ahead of A
    paths, photos, depths = [], [], []
    for name, R, eye in (("a", R_a, EYE), ("b", R_b, eye_b)):
        rgb = render_room(R, K, size, eye=eye, texture=True)
        save_png(tmp_path / f"{name}.png", rgb)
        paths.append(tmp_path / f"{name}.png")
        photos.append(torch.from_numpy(rgb.astype(np.float32) / 255))
        depths.append(torch.from_numpy(depth_room(R, K, size, eye=eye)))
    cfg = preset("test")
    cfg.inputs.working_long_side = 256
    cfg.coarse.fit_steps = 20
    cfg.bridge.orbit_layouts = True
    cfg.bridge.overlap_links = False  # they share a corner of the room: bridged all the same
    cfg.prior_settings.pointmap.pair_min_matches = 30
    session = SessionStore(tmp_path / "s").create([InputSpec(p, K) for p in paths], cfg, seed=1)
    pipe = Pipeline(session, priors=build_priors(cfg, overrides={"depth": _KnownDepth(photos, depths)}))
    link = pipe.run_stage("bridge").links[0]
    orbits = [i for i, lay in enumerate(link.layouts) if lay.get("placement") == "orbit"
              and rotation_angle_deg(np.array(lay["R_b"]), true) < 5.0]
    assert orbits, [lay["layout"] for lay in link.layouts]
    with session.locked():
        session.set_choice("anchor", orbits[0])
    state = pipe.run_stage("coarse")
    rep = state.reports["coarse"]
    picked = link.layouts[orbits[0]]
    assert not rep["failed"], rep["failures"]
    assert rep["placed_by_author"] == [] and rep["placed_by_layout"] == ["anchor_0", "view_1"]
    assert rep["registration"]["view_1"]["held_by_layout"]
    cam_a, cam_b = state.cameras["view_0"], state.cameras["view_1"]
    assert rotation_angle_deg(cam_b.R @ cam_a.R.T, np.array(picked["R_b"])) < 1e-3
    centre = cam_a.R @ (cam_b.center - cam_a.center)   # in A's camera axes
    want = np.array(picked["centre_b"])
    cosine = centre @ want / np.linalg.norm(centre) / np.linalg.norm(want)
    assert np.degrees(np.arccos(np.clip(cosine, -1, 1))) < 1e-2
