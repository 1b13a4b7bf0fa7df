"""Which sessions to remove so a sessions folder stays within an age and a size.

``plan_prune`` is the policy, a pure function over what is on disk; ``prune_sessions``
measures the folder, asks the policy and removes what it names. A session that is being
run (its lock is held, by this process or another) or that waits for a build
(``build-requested``) is never removed, whatever its age: it counts towards the total
and the oldest idle sessions go first instead.

Age is the time since the session was last written (its manifest's ``updated``), so a
session a visitor keeps working on stays.
"""

from __future__ import annotations

import datetime as _dt
import fcntl
import os
import re
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from .basics import BUILD_REQUEST, ID_RE

__all__ = ["RetentionPolicy", "SessionOnDisk", "PruneResult", "plan_prune", "prune_sessions", "scan_sessions",
           "parse_age", "parse_size"]

STALE_TEMP_S = 3600.0  # a half-made session folder (".new-*") older than this was left by a crash


@dataclass(frozen=True)
class RetentionPolicy:
    """``max_age_s``: idle sessions older than this go; ``max_total_bytes``: then the oldest
    idle ones go until the folder is within it. None: no limit of that kind."""

    max_age_s: float | None = None
    max_total_bytes: int | None = None

    def __post_init__(self) -> None:
        if self.max_age_s is not None and self.max_age_s < 0:
            raise ValueError("the age limit must not be negative")
        if self.max_total_bytes is not None and self.max_total_bytes < 0:
            raise ValueError("the size limit must not be negative")


@dataclass(frozen=True)
class SessionOnDisk:
    id: str
    updated: float  # seconds since the epoch
    size_bytes: int
    busy: bool      # running or queued: never removed


@dataclass
class PruneResult:
    removed: list[str] = field(default_factory=list)
    freed_bytes: int = 0
    kept: int = 0
    kept_busy: list[str] = field(default_factory=list)
    total_bytes: int = 0  # what is left
    over_limit: bool = False  # busy sessions alone exceed the size limit

    def describe(self) -> str:
        gb = lambda b: f"{b / 1e9:.2f} GB"  # noqa: E731
        text = (f"removed {len(self.removed)} session(s), freed {gb(self.freed_bytes)}; kept {self.kept} "
                f"({gb(self.total_bytes)})")
        if self.kept_busy:
            text += f", {len(self.kept_busy)} of them running or queued"
        if self.over_limit:
            text += "; still over the size limit: the running and queued sessions alone exceed it"
        return text


def plan_prune(sessions: list[SessionOnDisk], policy: RetentionPolicy, now: float) -> list[str]:
    """The ids to remove, oldest first."""
    idle = sorted((s for s in sessions if not s.busy), key=lambda s: s.updated)
    remove: list[str] = []
    gone: set[str] = set()
    if policy.max_age_s is not None:
        for s in idle:
            if now - s.updated > policy.max_age_s:
                remove.append(s.id)
                gone.add(s.id)
    if policy.max_total_bytes is not None:
        total = sum(s.size_bytes for s in sessions if s.id not in gone)
        for s in idle:
            if total <= policy.max_total_bytes:
                break
            if s.id not in gone:
                remove.append(s.id)
                gone.add(s.id)
                total -= s.size_bytes
    return remove


def folder_bytes(path: Path) -> int:
    """The bytes of the files under ``path`` (links not followed)."""
    total = 0
    for dirpath, _, files in os.walk(path):
        for name in files:
            try:
                total += os.lstat(os.path.join(dirpath, name)).st_size
            except OSError:  # removed while we walked
                pass
    return total


def _updated(path: Path) -> float:
    import json

    try:
        stamp = json.loads((path / "manifest.json").read_text()).get("updated")
        return _dt.datetime.fromisoformat(stamp).timestamp()
    except (OSError, ValueError, TypeError, AttributeError):
        return (path / "manifest.json").stat().st_mtime if (path / "manifest.json").exists() else path.stat().st_mtime


def _try_lock(path: Path):
    """The session's lock, held, or None when someone holds it (flock: also another thread
    or handle of this process)."""
    lock = path / ".lock"
    if not lock.exists():
        return open(os.devnull)  # nothing ever ran it: nothing to wait for
    fh = open(lock, "a+")
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        return None
    return fh


def _busy(path: Path) -> bool:
    if (path / BUILD_REQUEST).exists():
        return True
    fh = _try_lock(path)
    if fh is None:
        return True
    fh.close()
    return False


def scan_sessions(root: Path) -> list[SessionOnDisk]:
    if not root.is_dir():
        return []
    out = []
    for p in root.iterdir():
        if ID_RE.fullmatch(p.name) and (p / "manifest.json").is_file():
            out.append(SessionOnDisk(p.name, _updated(p), folder_bytes(p), _busy(p)))
    return out


def _remove(path: Path) -> bool:
    """Remove one session under its lock (a runner that starts meanwhile wins: kept)."""
    fh = _try_lock(path)
    if fh is None or (path / BUILD_REQUEST).exists():
        if fh is not None:
            fh.close()
        return False
    try:
        trash = path.with_name(f".trash-{path.name}")
        os.rename(path, trash)  # one step: the id is gone for every reader at once
    except OSError:
        fh.close()
        return False
    fh.close()
    shutil.rmtree(trash, ignore_errors=True)
    return True


def prune_sessions(root: str | os.PathLike, policy: RetentionPolicy, now: float | None = None,
                   dry_run: bool = False) -> PruneResult:
    """Apply ``policy`` to the sessions under ``root`` (and clear crash leftovers)."""
    root = Path(root)
    now = time.time() if now is None else now
    sessions = scan_sessions(root)
    by_id = {s.id: s for s in sessions}
    result = PruneResult()
    for sid in plan_prune(sessions, policy, now):
        if dry_run or _remove(root / sid):
            result.removed.append(sid)
            result.freed_bytes += by_id[sid].size_bytes
    left = [s for s in sessions if s.id not in set(result.removed)]
    result.kept = len(left)
    result.kept_busy = [s.id for s in left if s.busy]
    result.total_bytes = sum(s.size_bytes for s in left)
    result.over_limit = policy.max_total_bytes is not None and result.total_bytes > policy.max_total_bytes
    if not dry_run and root.is_dir():
        for p in list(root.glob(".new-*")) + list(root.glob(".trash-*")):
            if p.is_dir() and now - p.stat().st_mtime > STALE_TEMP_S:
                shutil.rmtree(p, ignore_errors=True)
    return result


_AGE_UNITS = {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 7 * 86400}
_SIZE_UNITS = {"": 1, "b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12,
               "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}


def parse_age(text: str) -> float:
    """``"7d"``, ``"12h"``, ``"30m"``, ``"90s"``, ``"2w"`` (a bare number: days) -> seconds."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([smhdw]?)\s*", text.lower())
    if not m:
        raise ValueError(f"cannot read the age {text!r}: use e.g. 7d, 12h, 30m")
    return float(m.group(1)) * _AGE_UNITS[m.group(2) or "d"]


def parse_size(text: str) -> int:
    """``"20GB"``, ``"500MB"``, ``"1.5GiB"`` (a bare number: bytes) -> bytes."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([kmgt]?i?b?)\s*", text.lower())
    if not m or m.group(2) not in _SIZE_UNITS:
        raise ValueError(f"cannot read the size {text!r}: use e.g. 20GB, 500MB")
    return int(float(m.group(1)) * _SIZE_UNITS[m.group(2)])
