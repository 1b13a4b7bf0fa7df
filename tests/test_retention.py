"""Retention: old and surplus sessions go, running and queued ones never (glados.sessions.retention,
``glados session prune``, the app's scheduled prune). Real session folders on disk whose
dates and sizes the tests set."""

import datetime as dt
import json
import os
import subprocess
import sys
import time

import pytest

from glados.cli import main as glados_main
from glados.settings.config import preset
from glados.sessions.retention import (
    RetentionPolicy,
    SessionOnDisk,
    parse_age,
    parse_size,
    plan_prune,
    prune_sessions,
)
from glados.sessions.store import BUILD_REQUEST, SessionStore

from helpers.images import textured, write

DAY = 86400.0
NOW = dt.datetime(2026, 12, 17, 12, 0, tzinfo=dt.timezone.utc).timestamp()


def test_the_policy_removes_the_old_then_the_oldest_until_within_size_and_never_a_busy_one():
    s = [SessionOnDisk("old-idle", NOW - 10 * DAY, 100, False),
         SessionOnDisk("old-busy", NOW - 30 * DAY, 100, True),
         SessionOnDisk("mid", NOW - 3 * DAY, 300, False),
         SessionOnDisk("new", NOW - 1 * DAY, 300, False),
         SessionOnDisk("newest", NOW - 60, 300, False)]
    assert plan_prune(s, RetentionPolicy(max_age_s=7 * DAY), NOW) == ["old-idle"]
    # 1100 bytes in all; within 700: the old one by age, then mid (oldest idle) -> 700 left
    assert plan_prune(s, RetentionPolicy(7 * DAY, 700), NOW) == ["old-idle", "mid"]
    # size alone: oldest idle first, the busy one counted but kept
    assert plan_prune(s, RetentionPolicy(max_total_bytes=400), NOW) == ["old-idle", "mid", "new"]
    assert plan_prune(s, RetentionPolicy(), NOW) == []


@pytest.mark.parametrize("text,seconds", [("7d", 7 * DAY), ("12h", 43200), ("30m", 1800), ("90s", 90),
                                          ("2w", 14 * DAY), ("1.5", 1.5 * DAY)])
def test_ages_read(text, seconds):
    assert parse_age(text) == seconds


@pytest.mark.parametrize("text,size", [("20GB", 20 * 10**9), ("500MB", 5 * 10**8), ("1.5GiB", int(1.5 * 2**30)),
                                       ("4096", 4096)])
def test_sizes_read(text, size):
    assert parse_size(text) == size


@pytest.mark.parametrize("bad", ["seven days", "-1d", "7y", ""])
def test_an_unreadable_age_is_refused(bad):
    with pytest.raises(ValueError, match="age"):
        parse_age(bad)


def _session(store, tmp_path, days_old: float, padding: int = 0, seed: int = 0, now: float = NOW):
    cfg = preset("test")
    a = write(tmp_path / f"a{seed}.png", textured(80, 60, seed=seed), format="PNG")
    b = write(tmp_path / f"b{seed}.png", textured(80, 60, seed=seed + 100), format="PNG")
    s = store.create([a, b], cfg)
    manifest = json.loads((s.path / "manifest.json").read_text())
    stamp = dt.datetime.fromtimestamp(now - days_old * DAY, dt.timezone.utc).isoformat(timespec="seconds")
    manifest["created"] = manifest["updated"] = stamp
    (s.path / "manifest.json").write_text(json.dumps(manifest))
    if padding:
        (s.path / "padding.bin").write_bytes(b"\0" * padding)
    return s


@pytest.fixture
def store(tmp_path):
    return SessionStore(tmp_path / "sessions")


def test_prune_removes_old_sessions_and_keeps_running_and_queued_ones(store, tmp_path):
    old = _session(store, tmp_path, 10, seed=1)
    running = _session(store, tmp_path, 20, seed=2)
    queued = _session(store, tmp_path, 30, seed=3)
    fresh = _session(store, tmp_path, 1, seed=4)
    (queued.path / BUILD_REQUEST).write_text("2026-11-17T00:00:00")
    (store.root / ".new-crashed").mkdir()  # a half-made session a crash left a day ago
    os.utime(store.root / ".new-crashed", (NOW - DAY, NOW - DAY))
    with running.locked():
        result = prune_sessions(store.root, RetentionPolicy(max_age_s=7 * DAY), now=NOW + 2 * DAY)
        assert running.path.is_dir()  # the runner's folder is still there while it runs
    assert result.removed == [old.id]
    assert sorted(result.kept_busy) == sorted([running.id, queued.id])
    assert not old.path.exists()
    assert {p.name for p in store.root.iterdir()} == {running.id, queued.id, fresh.id}
    assert [s["id"] for s in store.list()] == [fresh.id, running.id, queued.id]  # nothing half-removed


def test_prune_to_a_size_removes_the_oldest_idle_sessions_first(store, tmp_path):
    sessions = [_session(store, tmp_path, days, padding=1_000_000, seed=i) for i, days in enumerate((5, 4, 3, 2))]
    with sessions[0].locked():  # the oldest runs: it stays, and counts
        result = prune_sessions(store.root, RetentionPolicy(max_total_bytes=2_500_000), now=NOW)
    assert result.removed == [sessions[1].id, sessions[2].id]
    assert result.total_bytes <= 2_500_000 and not result.over_limit
    assert {p.name for p in store.root.iterdir()} == {sessions[0].id, sessions[3].id}


def test_prune_command_dry_run_then_for_real(store, tmp_path, capsys):
    old = _session(store, tmp_path, 10, seed=5, now=time.time())  # the command goes by the clock
    fresh = _session(store, tmp_path, 0, seed=6, now=time.time())
    root = str(store.root)
    assert glados_main(["--sessions", root, "session", "prune", "--older-than", "7d", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"would remove {old.id}" in out and fresh.id not in out
    assert old.path.is_dir()
    assert glados_main(["--sessions", root, "session", "prune", "--older-than", "7d", "--max-total", "20GB"]) == 0
    out = capsys.readouterr().out
    assert f"removed {old.id}" in out and "removed 1 session(s)" in out
    assert not old.path.exists()
    assert glados_main(["--sessions", root, "session", "prune"]) == 2
    assert "--older-than" in capsys.readouterr().err
    assert glados_main(["--sessions", root, "session", "prune", "--older-than", "a week"]) == 2


def test_a_session_locked_by_another_process_is_never_removed(store, tmp_path):
    held = _session(store, tmp_path, 100, seed=7)
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from glados.sessions.store import SessionStore; "
        f"s = SessionStore({str(store.root)!r}).open({held.id!r}); "
        "cm = s.locked(); cm.__enter__(); print('locked', flush=True); time.sleep(60)")],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        result = prune_sessions(store.root, RetentionPolicy(max_age_s=DAY, max_total_bytes=0), now=NOW)
        assert result.removed == [] and result.kept_busy == [held.id] and result.over_limit
        assert held.path.is_dir()
    finally:
        holder.kill()
        holder.wait()
    assert prune_sessions(store.root, RetentionPolicy(max_age_s=DAY), now=NOW).removed == [held.id]


def test_the_app_prunes_at_start_and_on_its_schedule(store, tmp_path):
    from app.main import start_pruning

    first = _session(store, tmp_path, 30, seed=8)
    stop = start_pruning(store.root, RetentionPolicy(max_age_s=7 * DAY), every_s=0.2)
    try:
        deadline = time.monotonic() + 20
        while first.path.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not first.path.exists()
        later = _session(store, tmp_path, 30, seed=9)  # made old after the first pass
        while later.path.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not later.path.exists()
    finally:
        stop.set()
