import json
import math

import numpy as np
import pytest
import torch
from plyfile import PlyData

from glados.camera import look_at
from glados.io.cameras import read_cameras_json, write_cameras_json
from glados.io.ply import PlyFormatError, ply_property_names, read_ply, write_ply
from glados.io.splat import SPLAT_DTYPE, read_splat, write_splat
from glados.render import render
from glados.splats import SH_C0, Gaussians, Provenance

from conftest import random_gaussians


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_ply_round_trip_is_bit_exact(tmp_path, degree):
    g = random_gaussians(257, seed=degree, sh_degree=degree)
    g.provenance[::3] = Provenance.generated("expand")
    path = write_ply(tmp_path / "s.ply", g)
    back = read_ply(path)
    for name, tensor in g.tensors().items():
        assert torch.equal(tensor, getattr(back, name)), name


def test_ply_layout_is_the_inria_one(tmp_path):
    g = random_gaussians(10, sh_degree=3)
    path = write_ply(tmp_path / "s.ply", g)
    head = path.read_bytes()[:2000].split(b"end_header")[0].decode()
    assert "format binary_little_endian 1.0" in head
    # how it is meant to be drawn, as Brush writes it and splat-transform >= 3.2 reads it
    assert "\ncomment SplatRenderMode: default\n" in head
    ply = PlyData.read(str(path))
    props = ply["vertex"].properties
    assert [p.name for p in props] == ply_property_names(3)
    assert all(p.val_dtype in ("f4", "float32", "<f4", "float") for p in props)
    assert len(ply_property_names(3, with_provenance=False)) == 62


def _inria_activate(path):
    """What the INRIA loader does with a file: read by name, sort suffixes, activate."""
    v = PlyData.read(str(path))["vertex"]
    names = [p.name for p in v.properties]
    xyz = np.stack([v["x"], v["y"], v["z"]], 1)
    dc = np.stack([v["f_dc_0"], v["f_dc_1"], v["f_dc_2"]], 1)
    rest = sorted([n for n in names if n.startswith("f_rest_")], key=lambda n: int(n.split("_")[-1]))
    assert len(rest) == 3 * (0 + 1) ** 2 - 3 or len(rest) == 45
    scales = np.exp(np.stack([v[f"scale_{i}"] for i in range(3)], 1))
    rots = np.stack([v[f"rot_{i}"] for i in range(4)], 1)
    rots = rots / np.linalg.norm(rots, axis=1, keepdims=True)
    opac = 1 / (1 + np.exp(-np.asarray(v["opacity"])))
    rgb = np.clip(0.5 + SH_C0 * dc, 0, 1)
    return xyz, scales, rots, opac, rgb


def test_independent_reader_renders_the_same_scene(tmp_path):
    g = random_gaussians(3000, seed=21)
    path = write_ply(tmp_path / "scene.ply", g)
    xyz, scales, rots, opac, rgb = _inria_activate(path)
    independent = Gaussians.from_params(
        torch.from_numpy(xyz), torch.from_numpy(scales), torch.from_numpy(rgb),
        torch.from_numpy(opac), quats=torch.from_numpy(rots),
    )
    cam = look_at((0.2, 0.1, 0.0), (0, 0, 4), width=128, height=96)
    with torch.no_grad():
        a, b = render(g, cam).rgb, render(independent, cam).rgb
    mse = float(((a - b) ** 2).mean())
    assert a.std() > 0.05
    assert mse == 0 or -10 * math.log10(mse) >= 40


def test_gsplat_exporter_writes_the_same_values(tmp_path):
    from gsplat.exporter import export_splats

    g = random_gaussians(50, sh_degree=1)
    ours = PlyData.read(str(write_ply(tmp_path / "ours.ply", g)))["vertex"]
    theirs_path = tmp_path / "gsplat.ply"
    export_splats(
        means=g.means, scales=g.log_scales, quats=g.quats, opacities=g.opacity_logits,
        sh0=g.sh[:, :1], shN=g.sh[:, 1:], format="ply", save_to=str(theirs_path),
    )
    theirs = PlyData.read(str(theirs_path))["vertex"]
    shared = [p.name for p in theirs.properties]
    assert len(shared) >= 20
    for name in shared:
        assert np.array_equal(np.asarray(ours[name]), np.asarray(theirs[name])), name


def _good_ply_bytes(tmp_path) -> bytes:
    return write_ply(tmp_path / "good.ply", random_gaussians(5)).read_bytes()


@pytest.mark.parametrize(
    "kind",
    ["empty", "text", "truncated", "missing_property", "bad_rest_count", "nan", "zero_quat", "bad_provenance"],
)
def test_malformed_ply_is_rejected_with_a_reason(tmp_path, kind):
    good = _good_ply_bytes(tmp_path)
    path = tmp_path / f"{kind}.ply"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("hello, I am not a ply\n")
    elif kind == "truncated":
        path.write_bytes(good[: len(good) - 40])
    else:
        g = random_gaussians(5)
        from plyfile import PlyElement

        import numpy.lib.recfunctions as rf

        v = PlyData.read(str(write_ply(tmp_path / "base.ply", g)))["vertex"].data
        if kind == "missing_property":
            v = rf.drop_fields(v, "scale_1", usemask=False)
        elif kind == "bad_rest_count":
            v = rf.append_fields(v, ["f_rest_0", "f_rest_1"], [np.zeros(5, "f4")] * 2, usemask=False)
        elif kind == "nan":
            v["x"][2] = np.nan
        elif kind == "zero_quat":
            for i in range(4):
                v[f"rot_{i}"][1] = 0
        elif kind == "bad_provenance":
            v["provenance"][0] = 1.5
        PlyData([PlyElement.describe(np.asarray(v), "vertex")]).write(str(path))
    with pytest.raises(PlyFormatError) as err:
        read_ply(path)
    assert str(path) in str(err.value)


def test_splat_decodes_within_quantisation(tmp_path):
    g = random_gaussians(500, seed=22)
    path = write_splat(tmp_path / "s.splat", g)
    assert path.stat().st_size == 32 * 500
    assert np.frombuffer(path.read_bytes(), SPLAT_DTYPE).shape == (500,)
    back = read_splat(path)
    # match records to the originals by position (exact float32)
    order = {tuple(p): i for i, p in enumerate(g.means.numpy().tolist())}
    idx = torch.tensor([order[tuple(p)] for p in back.means.numpy().tolist()])
    src = g.select(idx)
    importance = (src.scales().prod(1) * src.opacities()).numpy()
    assert np.all(np.diff(importance) <= 0)  # big, opaque splats first, as the viewer expects
    assert torch.equal(back.means, src.means)
    assert torch.allclose(back.scales(), src.scales(), rtol=1e-5)
    assert (back.rgb() - src.rgb()).abs().max() <= 0.5 / 255 + 1e-6
    assert (back.opacities() - src.opacities()).abs().max() <= 0.5 / 255 + 1e-5
    dots = (back.unit_quats() * src.unit_quats()).sum(-1).abs()
    assert dots.min() > 0.995


def test_cameras_json_inria_fields(tmp_path):
    cam = look_at((1, -0.5, -2), (0, 0, 0), width=320, height=200, fov_y_deg=47)
    path = write_cameras_json(tmp_path / "cameras.json", [("view_a.png", cam)])
    entry = json.loads(path.read_text())[0]
    assert set(entry) >= {"id", "img_name", "width", "height", "position", "rotation", "fx", "fy"}
    assert np.allclose(entry["position"], cam.center)
    assert np.allclose(np.array(entry["rotation"]), cam.cam_to_world[:3, :3])
    # INRIA recovers the field of view as 2 atan(size / (2 f)) per axis
    assert 2 * math.atan(200 / (2 * entry["fy"])) == pytest.approx(math.radians(47))
    assert 2 * math.atan(320 / (2 * entry["fx"])) == pytest.approx(cam.fov_x)
    name, back = read_cameras_json(path)[0]
    assert name == "view_a.png" and np.allclose(back.world_to_cam, cam.world_to_cam) and np.allclose(back.K, cam.K)
    # the ecosystem's pixel convention: a centred camera has cx = W/2, cy = H/2
    assert entry["glados_cameras"] == 2
    assert entry["cx"] == pytest.approx(160.0) and entry["cy"] == pytest.approx(100.0)


def test_cameras_json_of_every_version_reads_back(tmp_path):
    cam = look_at((1, -0.5, -2), (0, 0, 0), width=320, height=200, fov_y_deg=47)
    entry = json.loads(write_cameras_json(tmp_path / "new.json", [("a.png", cam)]).read_text())[0]
    old = {k: v for k, v in entry.items() if k != "glados_cameras"}    # GLADOS before version 2
    old["cx"], old["cy"] = cam.cx, cam.cy
    inria = {k: v for k, v in old.items() if k not in ("cx", "cy")}    # INRIA's own: no cx, cy
    for version, e in (("old", old), ("inria", inria)):
        (tmp_path / f"{version}.json").write_text(json.dumps([e]))
        _, back = read_cameras_json(tmp_path / f"{version}.json")[0]
        assert np.allclose(back.K, cam.K), version


def test_cameras_json_read_as_gsplat_reads_it_renders_view_a(tmp_path):
    # K exactly as written, pixel centres at +0.5 (gsplat, nerfstudio): the reference
    # rasteriser takes K in that convention, so no GLADOS code converts anything here
    from glados.render import reference

    g = random_gaussians(3000, seed=22)
    cam = look_at((0.2, 0.1, 0.0), (0, 0, 4), width=128, height=96)
    e = json.loads(write_cameras_json(tmp_path / "cameras.json", [("view_a.png", cam)]).read_text())[0]
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = np.array(e["rotation"]), np.array(e["position"])
    viewmat = torch.from_numpy(np.linalg.inv(c2w)).float()
    K = torch.tensor([[e["fx"], 0, e["cx"]], [0, e["fy"], e["cy"]], [0, 0, 1]], dtype=torch.float32)
    with torch.no_grad():
        theirs = reference.rasterize(g.means, g.unit_quats(), g.scales(), g.opacities(), g.rgb(), viewmat, K,
                                     e["width"], e["height"], torch.zeros(3)).rgb
        ours = render(g, cam).rgb
    mse = float(((theirs - ours) ** 2).mean())
    assert ours.std() > 0.05
    assert mse == 0 or -10 * math.log10(mse) >= 40, -10 * math.log10(mse)


def test_the_export_check_draws_degree_one_colour_as_our_renderer_does(tmp_path):
    """A tour whose photos overlap exports degree-1 colour. The export check reads f_rest as
    other viewers do (channel-major, the first-order basis along the direction from the camera):
    its render of the file must be ours, and far from the DC colour alone (which it drew before:
    the three-photo tours' photos came out at 24-26 dB there against 37-41 in our renderer)."""
    from glados.eval.export_check import photo_views_as_others_see_them

    g = random_gaussians(3000, seed=23).with_sh_degree(1)
    gen = torch.Generator().manual_seed(24)
    g.sh[:, 1:] = 0.6 * torch.randn(len(g), 3, 3, generator=gen)  # a different turn per channel
    cams = [look_at((0.6, 0.1, 0.0), (0, 0, 4), width=128, height=96),
            look_at((-0.5, -0.3, 0.5), (0, 0, 4), width=128, height=96)]
    ply = write_ply(tmp_path / "scene.ply", g)
    cameras = write_cameras_json(tmp_path / "cameras.json", [("view_0.png", cams[0]), ("view_1.png", cams[1])])
    views = photo_views_as_others_see_them(ply, cameras, 2)
    assert [name for name, _ in views] == ["view_0.png", "view_1.png"]
    flat = g.with_sh_degree(0)
    for cam, (_, theirs) in zip(cams, views):
        with torch.no_grad():
            ours, dc_only = render(g, cam).rgb.clamp(0, 1), render(flat, cam).rgb.clamp(0, 1)
        db = lambda a, b: -10 * math.log10(max(float(((a - b) ** 2).mean()), 1e-12))  # noqa: E731
        assert db(theirs, ours) >= 40, db(theirs, ours)
        assert db(dc_only, ours) < 30, db(dc_only, ours)  # the turn shows (measured 25.3 dB at view 0)
