"""app/workflow.py without Gradio: what the panels call, on real session folders."""

from glados.settings.config import preset
from glados.io.ply import read_ply
from glados.pipeline import Pipeline
from glados.sessions.store import SessionStore

from app.workflow import SCENE_CACHE_SIZE, Workflow
from glados.workers import EmbeddedWorkers
from helpers.fake_stages import fake_stages
from helpers.images import write_pair


def _session(store: SessionStore, tmp_path, seed: int):
    """A new session of two made-up photos, and its pipeline of the fake stages."""
    cfg = preset("test")
    cfg.prior_settings.pointmap.affine_features = False  # made-up photos: plain SIFT matches them
    cfg.inputs.working_long_side = 64
    folder = tmp_path / f"photos{seed}"
    folder.mkdir()
    s = store.create(list(write_pair(folder, 96, 64, seed=seed)), cfg, seed=seed)
    return s, Pipeline(s, stages=fake_stages(), priors=object())


def _built_session(store: SessionStore, tmp_path, seed: int):
    s, pipe = _session(store, tmp_path, seed)
    pipe.run_all()
    return s, pipe


def test_scene_is_read_once_per_change_of_the_scene(tmp_path):
    store = SessionStore(tmp_path / "sessions")
    s, pipe = _built_session(store, tmp_path, seed=3)
    wf = Workflow(store, preset="test")
    g1, cams = wf.scene(s.id)
    assert wf.scene(s.id)[0] is g1  # a capture asks three times: one read
    on_disk = read_ply(s.output_path("refine", "gaussians"))
    assert len(g1) == len(on_disk) and set(cams) >= {"view_0", "view_1"}
    old_file = s.output_path("refine", "gaussians")
    pipe.run_stage("refine")  # a new run: the next call must see it
    s.reload()
    assert s.output_path("refine", "gaussians") != old_file
    g2, _ = wf.scene(s.id)
    assert g2 is not g1 and wf.scene(s.id)[0] is g2


def test_scene_cache_keeps_only_the_recent_sessions(tmp_path):
    store = SessionStore(tmp_path / "sessions")
    wf = Workflow(store, preset="test")
    ids = []
    for k in range(SCENE_CACHE_SIZE + 2):
        s, _ = _built_session(store, tmp_path, seed=20 + k)
        wf.scene(s.id)
        ids.append(s.id)
    assert list(wf._scenes) == ids[-SCENE_CACHE_SIZE:]


class _ServerDied(BaseException):
    """Ends a build's thread the way a killed process ends it: no ``except Exception`` sees it."""


class _FakeWorkers(EmbeddedWorkers):
    """The embedded worker on the fake stages; a build goes through ``hook(session id,
    run_all)``, which may hold it, count it or end it."""

    def __init__(self, hook):
        self.hook = hook

    def run_build(self, root, session_id, on_event=None, priors=None):
        pipe = Pipeline(SessionStore(root).open(session_id), stages=fake_stages(), priors=object(), on_event=on_event)
        return self.hook(session_id, pipe.run_all)


class _FakeBuildWorkflow(Workflow):
    """The real workflow and job queue, its builds on the fake stages (``_FakeWorkers``)."""

    def __init__(self, store, run_build, **kw):
        super().__init__(store, preset="test", workers=_FakeWorkers(run_build), **kw)


def test_builds_taken_on_before_a_restart_run_after_it_in_the_order_asked(tmp_path, monkeypatch):
    import threading

    from app.workflow import BUILD_REQUEST, QueueFull
    from glados.sessions.store import StageStatus

    store = SessionStore(tmp_path / "sessions")
    sids = []
    for k in range(4):
        s, pipe = _session(store, tmp_path, seed=40 + k)
        pipe.run_stage("bridge")
        sids.append(s.id)
    # the first server: one build running (held), two waiting, a fourth refused (queue of 2)
    hold, started = threading.Event(), threading.Event()

    def then_die(sid, run_all):
        started.set()
        hold.wait(30)
        raise _ServerDied

    monkeypatch.setattr(threading, "excepthook", lambda args: None)  # the dying build's thread
    first = _FakeBuildWorkflow(store, then_die, queue_size=2)
    jobs = [first.enqueue(sid) for sid in sids[:3]]
    assert started.wait(30)
    assert [job.ahead for job in jobs] == [None, 1, 2]  # the one running, then the places in the queue
    assert [job.message for job in jobs[1:]] == ["waiting in the queue: 1 build ahead",
                                                 "waiting in the queue: 2 builds ahead"]  # what the pages show
    assert first.jobs.worker_lock.locked()  # the bridge, a fill or a video would wait for it
    assert first.enqueue(sids[1]) is jobs[1]  # asked again: the same job, not a second one
    try:
        first.enqueue(sids[3])
        raise AssertionError("a full queue took a build")
    except QueueFull as exc:
        assert "full" in str(exc)
    requested = sorted(p.parent.name for p in store.root.glob(f"*/{BUILD_REQUEST}"))
    assert requested == sorted(sids[:3])  # the refused one left no request
    hold.set()  # the server dies mid-build: its queue is gone, the requests are not
    # the next server takes them on, oldest first, one at a time
    ran, at_once, running = [], [], [0]

    def counted(sid, run_all):
        running[0] += 1
        at_once.append(running[0])
        ran.append(sid)
        try:
            return run_all()
        finally:
            running[0] -= 1

    second = _FakeBuildWorkflow(store, counted)
    assert second.resume_requested_builds() == sids[:3]
    for sid in sids[:3]:
        job = second.jobs.running(sid)
        if job is not None:
            assert list(job.follow())[-1].done
    assert ran == sids[:3] and max(at_once) == 1
    for sid in sids[:3]:
        s = store.open(sid)
        assert all(s.status(n) == StageStatus.DONE for n in ("coarse", "expand", "mcs", "refine"))
    assert not list(store.root.glob(f"*/{BUILD_REQUEST}"))  # built: nothing left to take on
    assert second.resume_requested_builds() == []


def test_a_session_over_its_size_bound_takes_no_more_writes_and_says_why(tmp_path):
    # issue 17 item 2: the session folder's own size is bounded (--max-session-mb)
    import json

    import numpy as np
    import pytest

    from glados.camera import look_at
    from glados.sessions.store import SessionFull

    store = SessionStore(tmp_path / "sessions")
    s, pipe = _built_session(store, tmp_path, seed=0)
    wf = Workflow(store, preset="test", max_session_mb=1.0)
    assert wf.export(s.id)["ply"].is_file()  # under the bound: as before
    (s.path / "exports" / "big.bin").write_bytes(b"\0" * 1_200_000)  # what exports and fills would add up to
    before = json.loads((s.path / "manifest.json").read_text())
    cam = look_at((0, 0, -1), (0, 0, 1), width=32, height=24)
    for attempt in (lambda: wf.export(s.id), lambda: wf.export(s.id, video=True), lambda: wf.web_page(s.id),
                    lambda: wf.generate(s.id, new_seed=True), lambda: wf.fill(s.id, cam, np.ones((24, 32), bool))):
        with pytest.raises(SessionFull, match=r"this session holds [0-9]+ MB, over the 1 MB"):
            attempt()
    assert json.loads((s.path / "manifest.json").read_text()) == before  # nothing was recorded
    assert Workflow(store, preset="test").export(s.id)["ply"].is_file()  # no bound: as before


def test_an_edited_prompt_becomes_the_links_choice_and_an_unchanged_one_does_not(tmp_path):
    store = SessionStore(tmp_path / "sessions")
    wf = Workflow(store, preset="test")
    s = wf.create(*write_pair(tmp_path, 96, 64, seed=5))
    first = wf.generate(s.id)
    wf.generate(s.id, prompt=first["prompt"])  # the prompt the bridge wrote, sent back as it was
    assert wf.open(s.id).link_choice(0, "prompt") is None
    wf.generate(s.id, prompt="a narrow hallway")
    assert wf.open(s.id).link_choice(0, "prompt") == "a narrow hallway"
    assert wf.candidates(s.id)["prompt"] == "a narrow hallway"
