"""Builds that outlive their page: a late follower starts where the job is and sees it end."""

import threading

from app.jobs import JobRegistry
from glados.events import Event


def _progress(stage: str, step: int, total: int, message: str = "") -> Event:
    return Event(kind="progress", stage=stage, step=step, total=total, message=message)


def test_a_page_that_comes_late_follows_the_build_from_where_it_is():
    registry = JobRegistry()
    go_on, halfway = threading.Event(), threading.Event()

    def work(on_event):
        on_event(_progress("coarse", 1, 2, "pointmaps"))
        on_event(Event(kind="stage_done", stage="coarse"))
        on_event(Event(kind="preview", stage="expand", gaussians="splats after coarse"))
        halfway.set()
        go_on.wait(10)
        on_event(_progress("expand", 1, 4, "view 1"))
        on_event(Event(kind="stage_done", stage="expand"))

    job = registry.start("s1", {"coarse": 0.0, "expand": 0.0}, work)
    assert halfway.wait(10)
    assert registry.running("s1") is job
    assert registry.start("s1", {"coarse": 0.0, "expand": 0.0}, work) is job  # followed, not started twice
    late = job.follow()
    first = next(late)
    assert first.fractions == {"coarse": 1.0, "expand": 0.0}       # the current state, not zeros
    assert first.gaussians == "splats after coarse"                   # and the splats so far
    go_on.set()
    rest = list(late)
    assert rest[-1].done and rest[-1].error is None and rest[-1].fractions == {"coarse": 1.0, "expand": 1.0}
    assert all(p.gaussians is None for p in rest)                     # the same splats are not sent twice
    assert registry.running("s1") is None


def test_a_failing_build_tells_every_follower():
    registry = JobRegistry()

    def work(on_event):
        on_event(_progress("coarse", 1, 2))
        raise RuntimeError("registration failure: view_b")

    job = registry.start("s2", {"coarse": 0.0}, work)
    last = list(job.follow())[-1]
    assert not last.done and last.error == "registration failure: view_b"
    assert list(job.follow())[-1].error == "registration failure: view_b"   # also for a page that comes after


def test_remote_workers_run_as_many_builds_at_once_as_they_have_and_queue_the_rest():
    # --workers ray with two actors: two builds run together, the third waits behind them,
    # and none holds the machine's worker lock (the bridge may run here meanwhile)
    registry = JobRegistry(concurrency=2, local=False)
    started = {sid: threading.Event() for sid in ("a", "b", "c")}
    release = threading.Event()

    def work_for(sid):
        def work(on_event):
            started[sid].set()
            assert release.wait(10)
        return work

    jobs = {sid: registry.start(sid, {"coarse": 0.0}, work_for(sid)) for sid in ("a", "b", "c")}
    assert started["a"].wait(5) and started["b"].wait(5)
    assert not started["c"].wait(0.5)
    assert jobs["c"].message == "waiting in the queue: 1 build ahead"
    assert registry.worker_lock.acquire(timeout=1)  # free while remote builds run
    registry.worker_lock.release()
    release.set()
    assert list(jobs["c"].follow())[-1].done and started["c"].is_set()


def test_the_embedded_worker_runs_one_build_at_a_time_under_the_worker_lock():
    registry = JobRegistry()
    inside, release = threading.Event(), threading.Event()

    def work(on_event):
        inside.set()
        assert release.wait(10)

    registry.start("a", {"coarse": 0.0}, work)
    second = registry.start("b", {"coarse": 0.0}, lambda on_event: None)
    assert inside.wait(5)
    assert not registry.worker_lock.acquire(timeout=0.3)  # the build holds it
    assert second.message == "waiting in the queue: 1 build ahead"
    release.set()
    assert list(second.follow())[-1].done
