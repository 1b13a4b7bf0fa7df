"""Between the photos: placing the real in-between frames in our scene, and what is measured there."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from glados.camera import Camera, rotation_angle_deg
from glados.eval.between import (between_photos, measure_frames, off_path_probes, photo_entries_of,
                                 place_mid_frames, probe_poses, summary)
from glados.eval.export_check import read_ply_as_others_do
from glados.eval.protocol import SceneData
from glados.io.cameras import cameras_to_json, write_cameras_json
from glados.io.images import save_png
from glados.io.ply import write_ply
from glados.render import render
from glados.splats import Gaussians

from helpers.synthetic_scene import textured_room, three_cameras

SIZE = (192, 144)


def _rgb(g: Gaussians, cam: Camera) -> torch.Tensor:
    with torch.no_grad():
        return render(g, cam).rgb.clamp(0, 1)


def _similarity(s: float, yaw_deg: float, t: np.ndarray):
    a = math.radians(yaw_deg)
    R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def move(w2c: np.ndarray) -> np.ndarray:
        """The same camera in a world X' = s R X + t (its image unchanged up to the scale of depth)."""
        out = np.eye(4)
        out[:3, :3] = w2c[:3, :3] @ R.T
        out[:3, 3] = -w2c[:3, :3] @ R.T @ t + s * w2c[:3, 3]
        return out
    return move


def _scene(tmp: Path, cams: list[Camera], photo_idx: list[int], g: Gaussians) -> SceneData:
    """A scene folder: the cameras at ``photo_idx`` are the photos, the others mid frames."""
    tmp.mkdir(parents=True, exist_ok=True)
    photos, mids, poses, Ks, sizes = [], [], {}, {}, {}
    for i, cam in enumerate(cams):
        rgb = (255 * _rgb(g, cam).numpy()).round().astype(np.uint8)
        if i in photo_idx:
            key, name = f"view_{photo_idx.index(i)}", f"photo_{i}"
        else:
            key = name = f"mid_{i}"
        path = tmp / f"{name}.png"
        save_png(path, rgb)
        (photos if i in photo_idx else mids).append(path if i in photo_idx else (key, path))
        poses[key], Ks[key], sizes[key] = cam.world_to_cam, cam.K, (cam.width, cam.height)
    return SceneData("room", tmp, photos, reference_K=Ks, poses=poses, sizes=sizes, mids=mids)


def test_a_mid_frame_lands_where_the_dataset_put_it_in_any_world_frame(tmp_path):
    g = textured_room()
    cams = three_cameras(*SIZE)
    scene = _scene(tmp_path, cams, [0, 2], g)
    move = _similarity(2.5, 40.0, np.array([1.0, -2.0, 0.5]))
    ours = [c.with_pose(move(c.world_to_cam)) for c in (cams[0], cams[2])]
    frames = place_mid_frames(scene, cameras_to_json([("a", ours[0]), ("b", ours[1])]))
    assert [f.name for f in frames] == ["mid_1"] and frames[0].link == 0
    entry = frames[0].entry
    want = Camera(cams[1].K, move(cams[1].world_to_cam), *SIZE)
    assert np.allclose(entry["position"], want.center, atol=1e-9)
    assert np.allclose(np.array(entry["rotation"]), want.cam_to_world[:3, :3], atol=1e-9)
    assert entry["cx"] == pytest.approx(cams[1].K[0, 2] + 0.5)  # cameras.json's centres, as the file's readers take them
    assert frames[0].target.shape == (SIZE[1], SIZE[0], 3)


def test_photos_at_one_spot_put_the_frames_there_turned_as_the_real_ones(tmp_path):
    g = textured_room()
    cams = three_cameras(*SIZE)
    scene = _scene(tmp_path, cams, [0, 2], g)
    spot = cams[2].world_to_cam.copy()
    spot[:3, 3] = -spot[:3, :3] @ cams[0].center  # our B turned as the real one, at A's spot
    frames = place_mid_frames(scene, cameras_to_json([("a", cams[0]), ("b", cams[0].with_pose(spot))]))
    assert np.allclose(frames[0].entry["position"], cams[0].center, atol=1e-9)
    assert np.allclose(np.array(frames[0].entry["rotation"]), cams[1].cam_to_world[:3, :3], atol=1e-9)


def test_a_tour_places_each_frame_on_its_own_link(tmp_path):
    g = textured_room()
    base = three_cameras(*SIZE)
    cams = [base[0], base[0].with_pose(_halfway(base[0], base[1])), base[1], base[2]]
    scene = _scene(tmp_path, cams, [0, 2, 3], g)
    # our photos: the dataset's, but the second link twice as long as it should be
    ours = [cams[0], cams[2], cams[3]]
    stretched = ours[2].world_to_cam.copy()
    stretched[:3, 3] = -stretched[:3, :3] @ (ours[1].center + 2 * (ours[2].center - ours[1].center))
    ours[2] = ours[2].with_pose(stretched)
    frames = place_mid_frames(scene, cameras_to_json([(str(i), c) for i, c in enumerate(ours)]))
    assert [f.link for f in frames] == [0]
    # placed on link 0: relative to photo 0 with link 0's scale (1), so exactly where it was
    assert np.allclose(frames[0].entry["position"], cams[1].center, atol=1e-9)
    assert frames[0].nearer_photo in (0, 1)


def _halfway(a: Camera, b: Camera) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_matrix([a.world_to_cam[:3, :3], b.world_to_cam[:3, :3]])
    R = Slerp([0, 1], rots)(0.5).as_matrix()
    w2c = np.eye(4)
    w2c[:3, :3] = R
    w2c[:3, 3] = -R @ (0.5 * (a.center + b.center))
    return w2c


def test_the_true_scene_beats_the_nearer_photo_and_an_empty_one_does_not(tmp_path):
    g = textured_room()
    cams = three_cameras(*SIZE)
    scene = _scene(tmp_path / "s", cams, [0, 2], g)
    photos = [_rgb(g, cams[0]), _rgb(g, cams[2])]
    entries = cameras_to_json([("a", cams[0]), ("b", cams[2])])
    frames = place_mid_frames(scene, entries)
    truth = measure_frames(read_ply_as_others_do(write_ply(tmp_path / "room.ply", g)), frames, photos)["mid_1"]
    with torch.no_grad():
        seen = float(render(g, cams[1]).alpha.mean())  # the room has no ceiling: not every pixel is covered
    assert truth["psnr"] > 35 and truth["coverage"] == pytest.approx(seen, abs=0.01) and seen > 0.8
    assert truth["margin"] > 10 and truth["ssim"] > truth["ssim_nearer_photo"]
    assert truth["psnr_nearer_photo"] > truth["psnr_mean_colour"]  # the room's photos share what mid_1 sees
    # a scene that is elsewhere: nothing covered, no better than the frame's mean colour
    away = Gaussians(g.means + torch.tensor([0.0, 0.0, -50.0]), g.log_scales, g.quats, g.opacity_logits, g.sh,
                     g.provenance)
    void = measure_frames(read_ply_as_others_do(write_ply(tmp_path / "away.ply", away)), frames, photos)["mid_1"]
    assert void["coverage"] < 0.01 and void["margin"] < -5 and void["psnr"] < void["psnr_mean_colour"]
    s = summary({"mid_1": truth, "mid_x": void})
    assert s["min_coverage"] == void["coverage"] and s["margin"] == pytest.approx((truth["margin"] + void["margin"]) / 2)


def test_between_photos_reads_the_files_on_disk(tmp_path):
    g = textured_room()
    cams = three_cameras(*SIZE)
    scene = _scene(tmp_path / "s", cams, [0, 2], g)
    ply = write_ply(tmp_path / "scene.ply", g)
    cj = write_cameras_json(tmp_path / "cameras.json", [("a.png", cams[0]), ("b.png", cams[2]), ("anchor", cams[1])])
    assert len(photo_entries_of(cj, 2)) == 2
    out = between_photos(scene, ply, cj, [_rgb(g, cams[0]), _rgb(g, cams[2])])
    assert out["summary"]["frames"] == 1 and out["frames"]["mid_1"]["psnr"] > 35
    real, ours = out["_sheet"][0]
    assert real.shape == ours.shape
    # a scene folder without poses has nothing between its photos to measure
    scene.poses.clear()
    assert between_photos(scene, ply, cj, []) == {}


def test_off_path_probes_stand_where_they_say_and_see_the_room():
    g = textured_room()
    cams = three_cameras(*SIZE)
    photos = [cams[0], cams[2]]
    probes = probe_poses(photos, g, per_link=4)
    assert set(probes) == {"left", "right", "forward", "turn -15°", "turn +15°"}
    baseline = np.linalg.norm(photos[1].center - photos[0].center)
    for left, right, fwd, turned in zip(probes["left"], probes["right"], probes["forward"], probes["turn +15°"]):
        assert np.linalg.norm(right.center - left.center) == pytest.approx(0.2 * baseline)
        assert np.dot(right.center - left.center, right.cam_to_world[:3, 0]) > 0  # right is +x
        assert rotation_angle_deg(turned.R, left.R) == pytest.approx(15.0, abs=1e-6)
        assert np.linalg.norm(turned.center - 0.5 * (left.center + right.center)) < 1e-9
        assert np.dot(fwd.center - 0.5 * (left.center + right.center), fwd.forward) == pytest.approx(0.1 * baseline)
    out = off_path_probes(g, photos, per_link=4)
    assert out["forward"]["probes"] == 4 and out["forward"]["coverage"] > 0.8
    assert all(math.isfinite(v["consistency"]) and v["consistency"] < 0.05 for v in out.values())
    # half the room gone: the probes turned towards where it was see less of it
    keep = g.means[:, 0] < 0.0
    half = Gaussians(g.means[keep], g.log_scales[keep], g.quats[keep], g.opacity_logits[keep], g.sh[keep],
                     g.provenance[keep])
    cut = off_path_probes(half, photos, per_link=4)
    assert cut["turn +15°"]["coverage"] < out["turn +15°"]["coverage"] - 0.1
