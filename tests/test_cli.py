"""The glados command line, run as a real subprocess on photos the tests make."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from glados.io.ply import read_ply
from glados.io.cameras import read_cameras_json

from helpers.images import textured, write

ROOT = Path(__file__).resolve().parents[1]


def glados(*args, cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "glados.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture
def photos(tmp_path):
    a = write(tmp_path / "living room.png", textured(200, 150, seed=81), format="PNG")
    b = write(tmp_path / "kitchen.jpg", textured(200, 150, seed=82), format="JPEG", quality=90)
    return a, b


@pytest.mark.slow
def test_run_writes_the_scene_and_the_session_can_be_inspected(tmp_path, photos):
    a, b = photos
    out = tmp_path / "out"
    proc = glados("--sessions", str(tmp_path / "s"), "run", str(a), str(b), "-o", str(out), "--preset", "test",
                  cwd=tmp_path)
    sid = proc.stdout.split()[1]
    g = read_ply(out / "scene.ply")
    assert len(g) > 1000 and (out / "scene.splat").stat().st_size == 32 * len(g)
    names = [n for n, _ in read_cameras_json(out / "cameras.json")]
    assert names[:2] == ["living room.png", "kitchen.jpg"]
    assert "[refine] done" in proc.stderr  # quiet progress lines when not a terminal
    listed = glados("--sessions", str(tmp_path / "s"), "session", "list", cwd=tmp_path).stdout
    assert sid in listed and "refine:done" in listed
    shown = json.loads(glados("--sessions", str(tmp_path / "s"), "session", "show", sid, cwd=tmp_path).stdout)
    assert shown["stages"]["coarse"]["status"] == "done" and shown["stages"]["coarse"]["report"]["failed"] is False
    again = glados("--sessions", str(tmp_path / "s"), "session", "resume", sid, cwd=tmp_path).stdout
    assert "nothing to do" in again
    rerun = glados("--sessions", str(tmp_path / "s"), "stage", sid, "coarse", "--anchor", "1", "-q", cwd=tmp_path)
    assert rerun.returncode == 0
    shown = json.loads(glados("--sessions", str(tmp_path / "s"), "session", "show", sid, cwd=tmp_path).stdout)
    assert shown["choices"]["links"][0]["anchor"] == 1 and shown["stages"]["expand"]["status"] == "stale"
    exported = glados("--sessions", str(tmp_path / "s"), "export", sid, "-o", str(tmp_path / "exp"), "--zip",
                      cwd=tmp_path).stdout
    assert "scene after the coarse stage" in exported  # later stages are stale: the newest valid scene
    assert list((tmp_path / "exp").glob("session-*.zip"))


@pytest.mark.parametrize("args,code,fragment", [
    (["run", "missing.jpg", "missing.jpg"], 3, "file not found"),
    (["session", "show", "../../etc"], 3, "invalid session id"),
    (["session", "show", "A" * 22], 1, "no session"),
    (["run", "a.png", "a.png", "--set", "expand.nonsense=1"], 3, "unknown setting"),
    (["run", "a.png", "a.png", "--prior", "depth=onnx:/no/such.onnx"], 5, "/no/such.onnx"),
    (["run", "a.png"], 3, "give 2 to 8 photos, in the tour's order (got 1)"),
    (["run", *["a.png"] * 9], 3, "give 2 to 8 photos, in the tour's order (got 9)"),
    (["run", "a.png", "a.png", "a.png", "--anchor", "2:1"], 1, "links are 0 to 1"),
    (["run", "a.png", "a.png", "--anchor", "x"], 1, "give a candidate K, or LINK:K"),
    (["run", "a.png", "a.png", "a.png", "--intrinsics", "3:500,500,99.5,74.5"], 3, "names view_3 but the tour has 3"),
])
def test_errors_are_one_clear_line_with_an_exit_code(tmp_path, args, code, fragment):
    write(tmp_path / "a.png", textured(200, 150, seed=83), format="PNG")
    proc = glados("--sessions", str(tmp_path / "s"), *args, cwd=tmp_path, check=False)
    assert proc.returncode == code, proc.stderr
    assert fragment in proc.stderr
    assert "Traceback" not in proc.stderr
    last = [line for line in proc.stderr.strip().splitlines() if line.startswith("glados: error")]
    assert len(last) == 1
