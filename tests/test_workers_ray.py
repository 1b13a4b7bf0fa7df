"""Builds and eval scenes on a local Ray cluster (issue 17 item 5): the same results as the
embedded worker, a stage whose process is killed is retried and ends the same, scenes of
an eval spread over the workers."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray", reason="the ray extra is not installed (pip install 'glados[ray]')")

from glados.settings.files import load_config  # noqa: E402
from glados.export import latest_gaussians_path  # noqa: E402
from glados.io.ply import read_ply  # noqa: E402
from glados.sessions.store import SessionStore  # noqa: E402
from glados.workers import EmbeddedWorkers  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[1] / "static" / "examples" / "tum_office_desk"
TINY = ["inputs.working_long_side=128", "inputs.scene_long_side=64", "prior_settings.pointmap.affine_features=false"]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    """A Ray head on this machine with two CPUs: two worker processes (one actor each)."""
    from glados.workers.ray_pool import RayWorkers

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    workers = RayWorkers()  # joins the cluster this process already has
    yield workers
    workers.close()
    ray.shutdown()


def _config():
    return load_config("test", None, TINY)


def _session(store: SessionStore, seed: int):
    return store.create([EXAMPLE / "view_a.jpg", EXAMPLE / "view_b.jpg"], _config(), seed=seed)


def _scene(store: SessionStore, sid: str) -> dict[str, torch.Tensor]:
    session = store.open(sid)
    g = read_ply(latest_gaussians_path(session)[0])
    return g.tensors()


def _same(a: dict, b: dict) -> bool:
    return all(a[k].shape == b[k].shape and torch.equal(a[k], b[k]) for k in a)


def test_two_sessions_on_ray_end_as_the_embedded_worker_ends_them(cluster, tmp_path):
    store = SessionStore(tmp_path / "sessions")
    on_ray = [_session(store, seed).id for seed in (0, 1)]
    embedded = [_session(store, seed).id for seed in (0, 1)]
    events: dict[str, list] = {sid: [] for sid in on_ray}
    t0 = time.perf_counter()
    threads = [threading.Thread(target=cluster.run_build, args=(store.root, sid, events[sid].append)) for sid in on_ray]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    t_ray = time.perf_counter() - t0
    # the embedded worker as Ray's actors run it: one thread for torch and numba (a one-CPU
    # actor's); with more, sums add up in another order and the scenes differ in the last bits
    import numba

    threads_before = torch.get_num_threads(), numba.get_num_threads()
    torch.set_num_threads(1)
    numba.set_num_threads(1)
    try:
        t0 = time.perf_counter()
        for sid in embedded:
            EmbeddedWorkers().run_build(store.root, sid)
        t_embedded = time.perf_counter() - t0
    finally:
        torch.set_num_threads(threads_before[0])
        numba.set_num_threads(threads_before[1])
    print(f"two builds: {t_ray:.1f} s on two Ray workers at once, {t_embedded:.1f} s one after the other here")
    for sid_ray, sid_here in zip(on_ray, embedded):
        assert all(st["status"] == "done" for st in store.open(sid_ray).manifest["stages"].values())
        assert _same(_scene(store, sid_ray), _scene(store, sid_here)), "Ray's scene differs from the embedded one"
        kinds = {ev.kind for ev in events[sid_ray]}
        assert {"stage_started", "progress", "stage_done", "preview"} <= kinds, kinds  # the page's progress
        assert any(ev.gaussians is not None for ev in events[sid_ray])  # and the viewer's splats
    assert not _same(_scene(store, on_ray[0]), _scene(store, on_ray[1]))  # the seeds matter: the check can fail


def test_a_killed_worker_has_its_stage_retried_and_the_session_ends_the_same(cluster, tmp_path):
    store = SessionStore(tmp_path / "sessions")
    reference, victim = _session(store, 0).id, _session(store, 0).id
    cluster.run_build(store.root, reference)
    pids = cluster.pids()
    started = threading.Event()
    bridge_run: list[str] = []

    def watch(ev):
        if ev.kind == "stage_done" and ev.stage == "bridge":
            bridge_run.append(store.open(victim).stage("bridge")["run"])
        if ev.kind == "progress" and ev.stage == "coarse":
            started.set()

    out: dict = {}
    build = threading.Thread(target=lambda: out.setdefault("ran", cluster.run_build(store.root, victim, watch)))
    build.start()
    assert started.wait(120), "the coarse stage never started"
    slot = cluster.running[victim]
    os.kill(pids[slot], signal.SIGKILL)  # the process that runs the coarse stage
    build.join(300)
    assert not build.is_alive()
    assert out.get("ran") and "coarse" in out["ran"], out
    assert cluster.pids()[slot] != pids[slot]  # Ray started the actor again
    manifest = store.open(victim).manifest
    assert all(st["status"] == "done" for st in manifest["stages"].values()), manifest["stages"]
    assert store.open(victim).stage("bridge")["run"] == bridge_run[0]  # the finished stage was kept, not redone
    assert _same(_scene(store, victim), _scene(store, reference))


def test_the_app_sends_a_build_to_ray_and_its_page_follows_it(cluster, tmp_path):
    # glados-app --workers ray: the page's queue, bars and viewer splats, the build on an actor
    from app.workflow import Workflow

    workflow = Workflow(SessionStore(tmp_path / "sessions"), preset="test", overrides=TINY, workers=cluster)
    assert workflow.jobs.concurrency == 2 and not workflow.jobs.local
    session = workflow.create(EXAMPLE / "view_a.jpg", EXAMPLE / "view_b.jpg")
    workflow.generate(session.id)  # the bridge runs in the app's process, as with the embedded worker
    updates = list(workflow.enqueue(session.id).follow())
    assert updates[-1].done and updates[-1].error is None, updates[-1]
    assert updates[-1].fractions == {name: 1.0 for name in updates[-1].fractions}
    assert any(u.gaussians is not None for u in updates)  # splats for the tab's viewer, from the actor
    assert any(0 < f < 1 for u in updates for f in u.fractions.values())  # progress on the way
    stages = workflow.open(session.id).manifest["stages"]
    assert all(st["status"] == "done" for st in stages.values()), stages


def test_eval_spreads_its_scenes_over_the_ray_workers(cluster, tmp_path, capsys):
    import json

    cluster.close()  # the eval makes its own workers on the cluster: they need its CPUs (the last test here)
    from glados.cli import main
    from tests.test_eval_command import _write_scene

    for name in ("room_1", "room_2"):
        _write_scene(tmp_path / "scenes" / name)
    report = tmp_path / "report" / "report.md"
    address = ray.get_runtime_context().gcs_address
    code = main(["--sessions", str(tmp_path / "sessions"), "eval", str(tmp_path / "scenes"), "-o", str(report),
                 "--preset", "test", "--no-video", "--workers", f"ray:{address}"])
    assert code == 0, capsys.readouterr().err
    scenes = json.loads(report.with_suffix(".json").read_text())["scenes"]
    assert len(scenes) == 2 and len({s["session"] for s in scenes}) == 2
    assert all(s["full"]["psnr_view_0"] > 20 for s in scenes), [s["full"] for s in scenes]
