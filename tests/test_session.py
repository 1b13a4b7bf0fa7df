import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from glados.settings.config import preset
from glados.pipeline import Pipeline, StageFailed
from glados.sessions.store import (
    InvalidSessionId,
    SessionBusyError,
    SessionError,
    SessionStore,
    validate_session_id,
)

from helpers.fake_stages import fake_stages
from helpers.images import textured, write

TESTS_DIR = Path(__file__).resolve().parent


@pytest.fixture
def photos(tmp_path):
    a = write(tmp_path / "room.jpg", textured(120, 80, seed=1), format="JPEG", quality=92)
    b = write(tmp_path / "kitchen.png", textured(100, 90, seed=2), format="PNG")
    return a, b


@pytest.fixture
def store(tmp_path):
    return SessionStore(tmp_path / "sessions")


def _cfg():
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False  # made-up photos: plain SIFT matches them
    cfg.inputs.working_long_side = 64
    return cfg


def _pipe(session):
    return Pipeline(session, stages=fake_stages(), priors=object())


def _digest(session) -> dict:
    """Every output file of every stage, by stage and field (run folder names aside)."""
    out = {}
    for name, st in session.manifest["stages"].items():
        if not st.get("run"):
            continue
        folder = session.path / "stages" / name / st["run"]
        for f in sorted(folder.iterdir()):
            out[f"{name}/{f.name}"] = f.read_bytes()
    return out


def test_create_keeps_originals_and_records_everything(store, photos):
    a, b = photos
    s = store.create([a, b], _cfg(), seed=5)
    m = s.manifest
    assert validate_session_id(s.id) == s.id and len(s.id) == 22
    assert (s.path / m["inputs"]["view_0"]["original"]).read_bytes() == a.read_bytes()
    assert (s.path / m["inputs"]["view_1"]["original"]).read_bytes() == b.read_bytes()
    assert m["inputs"]["view_0"]["working_size"] == [64, 43] and m["inputs"]["view_1"]["working_size"] == [64, 58]
    assert m["seed"] == 5 and m["config"]["preset"] == "test"
    assert all(st["status"] == "pending" for st in m["stages"].values())
    assert not list(s.path.rglob("*.pkl")) and not list(s.path.rglob("*.pt"))
    assert a.read_bytes() == (a.parent / "room.jpg").read_bytes()


@pytest.mark.parametrize("bad", ["../x", "/etc/passwd", "", "a" * 1000, "x/../y", "abc", "A" * 21 + "/", None, 12])
def test_bad_session_ids_are_refused_before_touching_disk(store, tmp_path, bad):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "manifest.json").write_text("{}")  # a target a traversal would reach
    with pytest.raises(InvalidSessionId):
        store.open(bad)
    with pytest.raises(InvalidSessionId):
        store.delete(bad)
    assert (tmp_path / "x" / "manifest.json").exists()


def test_well_formed_but_unknown_id(store):
    with pytest.raises(SessionError):
        store.open("A" * 22)


def test_run_all_and_artefacts_are_plain_files(store, photos):
    s = store.create(list(photos), _cfg(), seed=1)
    events = []
    pipe = Pipeline(s, stages=fake_stages(), priors=object(), on_event=events.append)
    assert pipe.run_all() == ["bridge", "coarse", "expand", "mcs", "refine"]
    s.reload()
    assert all(st["status"] == "done" for st in s.manifest["stages"].values())
    kinds = {e.kind for e in events}
    assert {"stage_started", "progress", "stage_done"} <= kinds
    suffixes = {p.suffix for p in (s.path / "stages").rglob("*") if p.is_file()}
    assert suffixes <= {".png", ".json", ".txt", ".npz", ".ply"}
    assert s.manifest["stages"]["expand"]["seconds"] > 0


def test_rerunning_a_stage_marks_later_stale_and_leaves_earlier_untouched(store, photos):
    s = store.create(list(photos), _cfg(), seed=2)
    pipe = _pipe(s)
    pipe.run_all()
    s.reload()
    before = _digest(s)
    manifest_before = json.loads(json.dumps(s.manifest["stages"]))
    pipe.run_stage("coarse")
    s.reload()
    st = s.manifest["stages"]
    assert st["bridge"] == manifest_before["bridge"]
    assert st["coarse"]["status"] == "done" and st["coarse"]["run"] != manifest_before["coarse"]["run"]
    assert [st[n]["status"] for n in ("expand", "mcs", "refine")] == ["stale"] * 3
    after = _digest(s)
    assert {k: v for k, v in after.items() if k.startswith("bridge/")} == \
        {k: v for k, v in before.items() if k.startswith("bridge/")}
    # the same seed gives the same coarse outputs
    assert {k: v for k, v in after.items() if k.startswith("coarse/")} == \
        {k: v for k, v in before.items() if k.startswith("coarse/")}
    assert pipe.next_stage() == "expand"
    with pytest.raises(SessionError):
        pipe.load_state("mcs")  # expand is stale: mcs cannot start from it
    assert pipe.run_all() == ["expand", "mcs", "refine"]


def test_picking_another_anchor_redoes_only_what_follows(store, photos):
    s = store.create(list(photos), _cfg(), seed=3)
    pipe = _pipe(s)
    pipe.run_all()
    bridge_run = s.manifest["stages"]["bridge"]["run"]
    with s.locked():
        s.set_choice("anchor", 2)
        with pytest.raises(SessionError):
            s.set_choice("anchor", 7)
    s.reload()
    assert s.manifest["stages"]["bridge"]["status"] == "done" and s.manifest["stages"]["bridge"]["run"] == bridge_run
    assert s.manifest["stages"]["coarse"]["status"] == "stale"
    assert pipe.run_all() == ["coarse", "expand", "mcs", "refine"]
    assert pipe.final_state().links[0].anchor_index == 2


def test_lock_refuses_a_second_runner(store, photos):
    s = store.create(list(photos), _cfg())
    code = (
        "import sys, time; from glados.sessions.store import SessionStore\n"
        f"s = SessionStore({str(store.root)!r}).open({s.id!r})\n"
        "with s.locked():\n    print('locked', flush=True); time.sleep(30)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(SessionBusyError) as err:
            _pipe(s).run_stage("bridge")
        assert "pid" in str(err.value)
    finally:
        proc.kill()
        proc.wait()
    _pipe(s).run_stage("bridge")  # the dead holder's lock is gone


def _env(**extra):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS_DIR), str(TESTS_DIR.parent), env.get("PYTHONPATH", "")])
    env.update(extra)
    return env


@pytest.mark.slow
def test_kill_minus_9_mid_stage_then_resume_gives_the_uninterrupted_result(store, photos):
    reference = store.create(list(photos), _cfg(), seed=11)
    _pipe(reference).run_all()
    reference.reload()

    victim = store.create(list(photos), _cfg(), seed=11)
    proc = subprocess.Popen([sys.executable, "-m", "helpers.fake_stages", str(store.root), victim.id],
                            env=_env(GLADOS_TEST_SLOW="0.1"), cwd=TESTS_DIR)
    deadline = time.time() + 120
    while time.time() < deadline:
        victim.reload()
        if victim.manifest["stages"]["expand"]["status"] == "running":
            break
        time.sleep(0.05)
    else:
        proc.kill()
        pytest.fail("the subprocess never reached the expand stage")
    time.sleep(0.4)  # well inside the stage's 1.2 s of steps
    proc.kill()  # SIGKILL
    proc.wait()
    victim.reload()
    st = victim.manifest["stages"]
    assert st["bridge"]["status"] == st["coarse"]["status"] == "done"
    assert st["expand"]["status"] == "running" and st["expand"]["run"] is None
    with victim.locked():  # the next runner sees the interrupted stage for what it is
        pass
    victim.reload()
    assert victim.manifest["stages"]["expand"]["status"] == "pending"
    assert "interrupted" in victim.manifest["stages"]["expand"]["note"]
    assert _pipe(victim).run_all() == ["expand", "mcs", "refine"]
    victim.reload()
    assert _digest(victim) == _digest(reference)


@pytest.mark.slow
def test_two_sessions_in_parallel_processes_stay_apart(store, tmp_path):
    a1 = write(tmp_path / "a1.png", textured(90, 60, seed=21), format="PNG")
    b1 = write(tmp_path / "b1.png", textured(90, 60, seed=22), format="PNG")
    a2 = write(tmp_path / "a2.png", textured(90, 60, seed=23), format="PNG")
    b2 = write(tmp_path / "b2.png", textured(90, 60, seed=24), format="PNG")
    s1 = store.create([a1, b1], _cfg(), seed=4)
    s2 = store.create([a2, b2], _cfg(), seed=4)
    procs = [subprocess.Popen([sys.executable, "-m", "helpers.fake_stages", str(store.root), s.id],
                              env=_env(GLADOS_TEST_SLOW="0.02"), cwd=TESTS_DIR) for s in (s1, s2)]
    assert [p.wait(timeout=180) for p in procs] == [0, 0]
    # each equals a solo run of the same inputs, so neither saw the other's files
    solo = store.create([a1, b1], _cfg(), seed=4)
    _pipe(solo).run_all()
    for s in (s1, s2, solo):
        s.reload()
    assert _digest(s1) == _digest(solo)
    assert _digest(s2) != _digest(s1)
    assert {p.name for p in store.root.iterdir()} == {s1.id, s2.id, solo.id}


def test_a_failing_stage_is_recorded_and_reraised(store, photos):
    s = store.create(list(photos), _cfg())
    stages = fake_stages()

    def boom(state, priors, cfg, emit):
        raise RuntimeError("the model ran out of ideas")

    stages[1] = stages[1].__class__("coarse", "coarse", boom, stages[1].outputs)
    pipe = Pipeline(s, stages=stages, priors=object())
    with pytest.raises(StageFailed) as err:
        pipe.run_all()
    assert "ran out of ideas" in str(err.value)
    s.reload()
    assert s.manifest["stages"]["bridge"]["status"] == "done"
    assert s.manifest["stages"]["coarse"]["status"] == "failed"
    assert "ran out of ideas" in s.manifest["stages"]["coarse"]["error"]


def test_user_masks_are_recorded_inputs(store, photos):
    s = store.create(list(photos), _cfg())
    pipe = _pipe(s)
    pipe.run_all()
    cam = pipe.final_state().cameras["view_0"]
    mask = np.zeros((cam.height, cam.width), bool)
    mask[5:20, 10:30] = True
    with s.locked():
        mid = s.add_user_mask(cam, mask)
    (mid2, cam2, mask2), = s.user_masks()
    assert mid2 == mid and np.array_equal(mask2, mask) and np.allclose(cam2.K, cam.K)
    state = pipe.load_state("refine")
    assert len(state.user_masks) == 1 and state.user_masks[0].mask.sum() == mask.sum()


def test_the_session_zip_holds_everything_but_its_own_exports(tmp_path, photos):
    import zipfile

    from glados.export import zip_session

    # a sessions root that itself lies under a folder named "exports"
    session = SessionStore(tmp_path / "exports" / "sessions").create(list(photos), preset("test"), seed=1)
    (session.path / "exports").mkdir()
    (session.path / "exports" / "scene.ply").write_bytes(b"not part of the session's record")
    with zipfile.ZipFile(zip_session(session, tmp_path / "s.zip")) as zf:
        names = set(zf.namelist())
    assert f"{session.id}/manifest.json" in names
    assert any(n.startswith(f"{session.id}/inputs/original_0") for n in names)
    assert not any("/exports/" in n for n in names)


def test_new_ids_never_start_with_a_dash_so_a_command_line_takes_them(monkeypatch):
    """A CLI run failed once on "unrecognized arguments: -7MBdaOMYZ4BC5LkpbHW4g"."""
    import glados.sessions.store as session_module

    tokens = iter(["-7MBdaOMYZ4BC5LkpbHW4g", "-abcdefghijklmnopqrstu", "A7MBdaOMYZ4BC5LkpbHW4g"])
    monkeypatch.setattr(session_module.secrets, "token_urlsafe", lambda n: next(tokens))
    assert session_module.new_session_id() == "A7MBdaOMYZ4BC5LkpbHW4g"
