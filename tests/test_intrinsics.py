"""Each photo's K: EXIF focal lengths, ``glados run --intrinsics``, and what the session records."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageOps

from glados import cli
from glados.settings.files import load_config
from glados.io.exif import focal_from_exif, oriented_size
from glados.io.images import load_image
from glados.io.intrinsics import IntrinsicsError, check_K, choose_intrinsics, parse_intrinsics
from glados.sessions.store import InputSpec, SessionStore

from helpers.images import textured, write_pair

ROOT = Path(__file__).resolve().parents[1]
ORIENTATION, EXIF_IFD = 0x0112, 0x8769
F35, FOCAL, FP_XRES, FP_UNIT, PIXEL_X = 0xA405, 0x920A, 0xA20E, 0xA210, 0xA002
DIAG_35 = math.hypot(36, 24)


def jpeg(path: Path, width: int = 400, height: int = 300, orientation: int | None = None, **tags) -> Path:
    """A JPEG whose Exif IFD carries ``tags`` (tag id -> value), IFD0 the orientation."""
    exif = Image.Exif()
    if orientation is not None:
        exif[ORIENTATION] = orientation
    ifd = exif.get_ifd(EXIF_IFD)
    for tag, value in tags.items():
        ifd[int(tag)] = value
    Image.fromarray(textured(width, height, seed=3)).save(path, format="JPEG", quality=85, exif=exif)
    return path


def exif_tags(*pairs) -> dict:
    return {str(tag): value for tag, value in pairs}


# --- EXIF ------------------------------------------------------------------------------

def test_35mm_equivalent_uses_the_diagonal_and_a_centred_principal_point(tmp_path):
    f = focal_from_exif(jpeg(tmp_path / "a.jpg", **exif_tags((F35, 26))))
    assert f is not None and f.source == "FocalLengthIn35mmFilm"
    assert f.focal_px == pytest.approx(26 * 500 / DIAG_35)  # hypot(400, 300) = 500 px
    assert (f.width, f.height) == (400, 300)
    np.testing.assert_allclose(f.K(), [[f.focal_px, 0, 199.5], [0, f.focal_px, 149.5], [0, 0, 1]])
    half = f.K(200, 150)  # for a half-size copy: focal halves, principal point stays centred
    np.testing.assert_allclose(half, [[f.focal_px / 2, 0, 99.5], [0, f.focal_px / 2, 74.5], [0, 0, 1]])


@pytest.mark.parametrize("orientation", [6, 8, 5, 7])
def test_a_photo_turned_by_exif_swaps_its_size_not_its_focal(tmp_path, orientation):
    path = jpeg(tmp_path / "a.jpg", 400, 300, orientation=orientation, **exif_tags((F35, 26)))
    f = focal_from_exif(path)
    loaded = load_image(path)
    assert loaded.size == (300, 400) and oriented_size(path) == (300, 400)
    assert (f.width, f.height) == loaded.size
    assert f.focal_px == pytest.approx(26 * 500 / DIAG_35)
    np.testing.assert_allclose(f.K()[:2, 2], [149.5, 199.5])
    # an open PIL image, as stored or already turned upright, gives the same answer
    with Image.open(path) as im:
        assert focal_from_exif(im) == f
        upright = ImageOps.exif_transpose(im)
    assert upright.size == (300, 400) and focal_from_exif(upright) == f


def test_an_upright_orientation_keeps_the_size(tmp_path):
    path = jpeg(tmp_path / "a.jpg", 400, 300, orientation=3, **exif_tags((F35, 26)))  # 180°
    assert (focal_from_exif(path).width, focal_from_exif(path).height) == (400, 300) == oriented_size(path)


@pytest.mark.parametrize("unit,xres", [(4, 625.0), (3, 6250.0), (2, 625.0 * 25.4)])
def test_focal_length_with_the_focal_plane_resolution(tmp_path, unit, xres):
    # a 4.25 mm lens, 625 sensor px/mm for the 4000 px wide original; the file is 400 wide
    path = jpeg(tmp_path / "a.jpg", 400, 300, **exif_tags((FOCAL, 4.25), (FP_XRES, xres), (FP_UNIT, unit),
                                                          (PIXEL_X, 4000)))
    f = focal_from_exif(path)
    assert f.source == "FocalLength+FocalPlaneXResolution"
    assert f.focal_px == pytest.approx(4.25 * 625 * 400 / 4000)


def test_focal_plane_resolution_without_the_pixel_dimension_is_for_the_stored_image(tmp_path):
    path = jpeg(tmp_path / "a.jpg", 400, 300, orientation=6, **exif_tags((FOCAL, 4.0), (FP_XRES, 70.0), (FP_UNIT, 4)))
    f = focal_from_exif(path)
    assert f.focal_px == pytest.approx(280.0) and (f.width, f.height) == (300, 400)


def test_the_35mm_equivalent_wins_over_the_focal_plane(tmp_path):
    path = jpeg(tmp_path / "a.jpg", **exif_tags((F35, 30), (FOCAL, 4.0), (FP_XRES, 70.0), (FP_UNIT, 4)))
    assert focal_from_exif(path).source == "FocalLengthIn35mmFilm"


@pytest.mark.parametrize("tags", [
    {},                                                          # no EXIF at all
    exif_tags((FOCAL, 4.25)),                                    # a focal length but no sensor size
    exif_tags((FOCAL, 4.25), (FP_XRES, 70.0), (FP_UNIT, 1)),     # a resolution with no absolute unit
    exif_tags((F35, 0)),                                         # zero
    exif_tags((F35, 1)),                                         # 11.6 px for a 400 px photo: absurd
    exif_tags((F35, 2000)),                                      # 23 000 px: absurd
    exif_tags((FOCAL, 4.0), (FP_XRES, 0.5), (FP_UNIT, 4)),       # 2 px: absurd
])
def test_missing_or_absurd_focal_lengths_give_none(tmp_path, tags):
    assert focal_from_exif(jpeg(tmp_path / "a.jpg", **tags)) is None


def test_unreadable_files_give_none(tmp_path):
    (tmp_path / "text.jpg").write_text("hello")
    assert focal_from_exif(tmp_path / "text.jpg") is None and focal_from_exif(tmp_path / "missing.jpg") is None
    assert oriented_size(tmp_path / "missing.jpg") is None


# --- the --intrinsics parser -----------------------------------------------------------

def test_four_numbers_apply_to_every_photo():
    Ks = parse_intrinsics(["500,510.5,199.5,149.5"])
    for key in ("view_0", "view_1", "view_7"):
        np.testing.assert_allclose(Ks[key], [[500, 0, 199.5], [0, 510.5, 149.5], [0, 0, 1]])
    Ks["view_0"][0, 0] = 1  # two arrays, not one shared
    assert Ks["view_1"][0, 0] == 500
    assert parse_intrinsics(None) == {} and parse_intrinsics([]) == {}


def test_per_photo_values_of_a_tour():
    Ks = parse_intrinsics(["0:500,500,199.5,149.5", "2:600,610,100,75"])
    assert set(Ks) == {"view_0", "view_2"}
    np.testing.assert_allclose(Ks["view_2"][:2], [[600, 0, 100], [0, 610, 75]])
    assert set(parse_intrinsics(["A:1,1,1,1", "B:2,2,2,2"])) == {"view_0", "view_1"}


def test_per_view_values():
    Ks = parse_intrinsics(["A:500,500,199.5,149.5", "b: 600, 610, 100, 75"])
    np.testing.assert_allclose(Ks["view_0"][:2], [[500, 0, 199.5], [0, 500, 149.5]])
    np.testing.assert_allclose(Ks["view_1"][:2], [[600, 0, 100], [0, 610, 75]])
    assert set(parse_intrinsics(["B:600,600,100,75"])) == {"view_1"}


def test_a_json_file_with_a_matrix_or_four_numbers(tmp_path):
    path = tmp_path / "K.json"
    path.write_text(json.dumps({"view_a": {"K": [[500, 0, 199.5], [0, 505, 149.5], [0, 0, 1]]},
                                "view_b": {"fx": 600, "fy": 600, "cx": 100, "cy": 75.25}}))
    Ks = parse_intrinsics([str(path)])
    np.testing.assert_allclose(Ks["view_0"], [[500, 0, 199.5], [0, 505, 149.5], [0, 0, 1]])
    np.testing.assert_allclose(Ks["view_1"], [[600, 0, 100], [0, 600, 75.25], [0, 0, 1]])


def test_colmap_convention_moves_the_principal_point_by_half_a_pixel(tmp_path):
    body = {"view_a": {"K": [[500, 0, 200], [0, 500, 150], [0, 0, 1]]},
            "view_b": {"fx": 600, "fy": 600, "cx": 100, "cy": 75}}
    (tmp_path / "colmap.json").write_text(json.dumps({**body, "convention": "colmap"}))
    (tmp_path / "opencv.json").write_text(json.dumps({**body, "convention": "opencv"}))
    (tmp_path / "default.json").write_text(json.dumps(body))
    colmap = parse_intrinsics([str(tmp_path / "colmap.json")])
    np.testing.assert_allclose(colmap["view_0"], [[500, 0, 199.5], [0, 500, 149.5], [0, 0, 1]])
    np.testing.assert_allclose(colmap["view_1"], [[600, 0, 99.5], [0, 600, 74.5], [0, 0, 1]])
    for name in ("opencv.json", "default.json"):
        Ks = parse_intrinsics([str(tmp_path / name)])
        np.testing.assert_allclose(Ks["view_0"][:2, 2], [200, 150])
        np.testing.assert_allclose(Ks["view_1"][:2, 2], [100, 75])


@pytest.mark.parametrize("values,fragment", [
    (["abc"], "neither fx,fy,cx,cy nor an existing JSON file"),
    (["missing.json"], "neither fx,fy,cx,cy nor an existing JSON file"),
    (["1,2,3"], "four numbers"),
    (["1,2,3,4,5"], "four numbers"),
    (["500,x,199.5,149.5"], "fy is 'x', not a number"),
    (["nan,500,199.5,149.5"], "not a finite number"),
    (["-500,500,199.5,149.5"], "must be positive"),
    (["500,0,199.5,149.5"], "must be positive"),
    (["A:500,500,1,1", "A:500,500,1,1"], "A: view_0 given more than once"),
    (["500,500,1,1", "500,500,1,1"], "more than one value"),
    (["500,500,1,1", "B:500,500,1,1"], "more than one value"),
    (["C:500,500,1,1"], "fx is 'C:500', not a number"),
    (["1:500,500,1,1", "B:500,500,1,1"], "B: view_1 given more than once"),
])
def test_bad_command_line_values(values, fragment):
    with pytest.raises(IntrinsicsError, match=fragment):
        parse_intrinsics(values)


@pytest.mark.parametrize("body,fragment", [
    ("{not json", "not valid JSON"),
    ("[1, 2]", "expected a JSON object"),
    ('{"view_c": {"fx": 1}}', "unknown keys view_c"),
    ('{"convention": "opencv"}', "names no photo"),
    ('{"view_a": {"fx": 1, "fy": 1, "cx": 1, "cy": 1}, "view_0": {"fx": 1, "fy": 1, "cx": 1, "cy": 1}}',
     "names photo 0 a second time"),
    ('{"view_a": {"fx": 500, "fy": 500, "cx": 1}}', "missing cy"),
    ('{"view_a": {"fx": 500, "fy": 500, "cx": 1, "cy": 1, "k1": 0}}', "unknown keys k1"),
    ('{"view_a": {"fx": "500", "fy": true, "cx": 1, "cy": 1}}', "fy is True, not a number"),
    ('{"view_a": {"K": [[500, 0, 1], [0, 500, 1]]}}', "3x3"),
    ('{"view_a": {"K": [[500, 0, 1], [0, 500, 1], [0, 0, 2]]}}', "must look like"),
    ('{"view_a": {"K": [[-500, 0, 1], [0, 500, 1], [0, 0, 1]]}}', "must be positive"),
    ('{"view_a": {"K": [[500, 0, 1], [0, 500, 1], [0, 0, 1]], "fx": 3}}', "not both"),
    ('{"view_a": {"fx": 500, "fy": 500, "cx": 1, "cy": 1}, "convention": "opengl"}', "convention must be"),
])
def test_bad_json_files(tmp_path, body, fragment):
    path = tmp_path / "K.json"
    path.write_text(body)
    with pytest.raises(IntrinsicsError, match=fragment) as info:
        parse_intrinsics([str(path)])
    assert "\n" not in str(info.value)


def test_the_principal_point_must_be_near_the_photo():
    K = lambda cx, cy: np.array([[500, 0, cx], [0, 500, cy], [0, 0, 1.0]])  # noqa: E731
    for cx, cy in ((199.5, 149.5), (0, 0), (399, 299), (-50, 350)):
        check_K(K(cx, cy), 400, 300, "view_a")
    for cx, cy in ((-150, 149.5), (600, 149.5), (199.5, 400), (199.5, -100)):
        with pytest.raises(IntrinsicsError, match="far outside the 400x300 photo"):
            check_K(K(cx, cy), 400, 300, "view_a")


def test_choose_prefers_the_user_then_exif(tmp_path):
    a = jpeg(tmp_path / "a.jpg", 400, 300, **exif_tags((F35, 26)))
    b = jpeg(tmp_path / "b.jpg", 400, 300, orientation=6, **exif_tags((F35, 30)))
    user = parse_intrinsics(["A:800,800,200,150"])
    (Ka, sa), (Kb, sb) = choose_intrinsics([a, b], user)
    assert sa == "user" and Ka[0, 0] == 800
    assert sb == "exif:FocalLengthIn35mmFilm"
    np.testing.assert_allclose(Kb, [[30 * 500 / DIAG_35, 0, 149.5], [0, 30 * 500 / DIAG_35, 199.5], [0, 0, 1]])
    assert choose_intrinsics([a, b], user, use_exif=False)[1] == (None, None)
    with pytest.raises(IntrinsicsError, match="principal point"):  # checked against the portrait 300x400 size
        choose_intrinsics([a, b], parse_intrinsics(["B:800,800,380,150"]))


# --- sessions and the command line -----------------------------------------------------

class _NoPipeline:
    def run_all(self):
        return []


@pytest.fixture
def no_stages(monkeypatch):
    """``glados run`` up to the new session: no stage runs, nothing is exported."""
    monkeypatch.setattr(cli, "_pipeline", lambda session, quiet=False: _NoPipeline())
    monkeypatch.setattr(cli, "_export", lambda session, out, video: None)


def _only_session(root: Path):
    (sid,) = [p.name for p in root.iterdir() if not p.name.startswith(".")]
    return SessionStore(root).open(sid)


def test_run_records_the_users_K_for_the_working_copy(tmp_path, no_stages):
    a, b = write_pair(tmp_path, 200, 150, seed=5)  # the test preset's working copies are 128 x 96
    code = cli.main(["--sessions", str(tmp_path / "s"), "run", str(a), str(b), "--preset", "test", "-q",
                     "--intrinsics", "A:250,260,110,70", "--intrinsics", "B:300,300,99.5,74.5"])
    assert code == 0
    s = _only_session(tmp_path / "s")
    entry = s.manifest["inputs"]["view_0"]
    assert entry["working_size"] == [128, 96] and entry["intrinsics"] == "user"
    s_ = 128 / 200
    np.testing.assert_allclose(s.input_K("view_0"), [[250 * s_, 0, 110.5 * s_ - 0.5], [0, 260 * s_, 70.5 * s_ - 0.5],
                                                     [0, 0, 1]])
    np.testing.assert_allclose(s.input_K("view_1"), [[300 * s_, 0, 63.5], [0, 300 * s_, 47.5], [0, 0, 1]])


def test_run_uses_exif_unless_told_not_to(tmp_path, no_stages):
    a, _ = write_pair(tmp_path, 200, 150, seed=6)
    b = jpeg(tmp_path / "b.jpg", 200, 150, orientation=6, **exif_tags((F35, 26)))  # loads 150 x 200
    cli.main(["--sessions", str(tmp_path / "s1"), "run", str(a), str(b), "--preset", "test", "-q"])
    s = _only_session(tmp_path / "s1")
    assert s.manifest["inputs"]["view_0"]["intrinsics"] is None and s.input_K("view_0") is None  # a PNG, no EXIF
    assert s.manifest["inputs"]["view_1"]["intrinsics"] == "exif:FocalLengthIn35mmFilm"
    assert s.manifest["inputs"]["view_1"]["working_size"] == [96, 128]
    f = 26 * 250 / DIAG_35 * 128 / 200
    np.testing.assert_allclose(s.input_K("view_1"), [[f, 0, 47.5], [0, f, 63.5], [0, 0, 1]])
    cli.main(["--sessions", str(tmp_path / "s2"), "run", str(a), str(b), "--preset", "test", "-q", "--no-exif"])
    s = _only_session(tmp_path / "s2")
    assert s.input_K("view_1") is None and s.manifest["inputs"]["view_1"]["intrinsics"] is None


def test_run_with_a_json_file_in_colmap_convention(tmp_path, no_stages):
    a, b = write_pair(tmp_path, 200, 150, seed=7)
    (tmp_path / "K.json").write_text(json.dumps({"convention": "colmap",
                                                 "view_a": {"K": [[250, 0, 100], [0, 250, 75], [0, 0, 1]]}}))
    cli.main(["--sessions", str(tmp_path / "s"), "run", str(a), str(b), "--preset", "test", "-q",
              "--intrinsics", str(tmp_path / "K.json")])
    s = _only_session(tmp_path / "s")
    np.testing.assert_allclose(s.input_K("view_0")[:2, 2], [63.5, 47.5])  # centred in the working copy
    assert s.input_K("view_1") is None


def test_a_K_without_a_source_is_recorded_as_given_and_old_manifests_still_read(tmp_path):
    a, b = write_pair(tmp_path, 200, 150, seed=8)
    store = SessionStore(tmp_path / "s")
    s = store.create([InputSpec(a, np.array([[250, 0, 99.5], [0, 250, 74.5], [0, 0, 1.0]])), InputSpec(b)],
                     load_config("test"))
    assert s.manifest["inputs"]["view_0"]["intrinsics"] == "given"
    assert s.manifest["inputs"]["view_1"]["intrinsics"] is None
    m = json.loads((s.path / "manifest.json").read_text())
    for entry in m["inputs"].values():
        del entry["intrinsics"]  # a session written before the field existed
    (s.path / "manifest.json").write_text(json.dumps(m))
    old = store.open(s.id)
    assert old.input_K("view_0")[0, 0] == pytest.approx(160) and old.input_K("view_1") is None


@pytest.mark.parametrize("extra,fragment", [
    (["--intrinsics", "250,x,100,75"], "fy is 'x', not a number"),
    (["--intrinsics", "250,250,900,75"], "far outside the 200x150 photo"),
])
def test_bad_intrinsics_fail_with_exit_code_3_before_a_session_exists(tmp_path, no_stages, capsys, extra, fragment):
    a, b = write_pair(tmp_path, 200, 150, seed=9)
    code = cli.main(["--sessions", str(tmp_path / "s"), "run", str(a), str(b), "--preset", "test", *extra])
    err = capsys.readouterr().err
    assert code == 3 and fragment in err
    assert [line for line in err.splitlines() if line.startswith("glados: error")] == [err.strip()]
    assert not (tmp_path / "s").exists() or not [p for p in (tmp_path / "s").iterdir()]


def test_bad_intrinsics_exit_code_from_the_real_command(tmp_path):
    a, b = write_pair(tmp_path, 200, 150, seed=10)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "glados.cli", "--sessions", str(tmp_path / "s"), "run", str(a),
                           str(b), "--intrinsics=-250,250,100,75"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 3, proc.stderr
    assert proc.stderr.strip() == "glados: error: --intrinsics: the focal lengths must be positive (fx=-250, fy=250)"
