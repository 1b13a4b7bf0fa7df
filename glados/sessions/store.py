"""On-disk sessions: one folder per session, a JSON manifest, atomic writes, a lock.

Layout of ``<root>/<id>/``::

    manifest.json            the commit point: written last, atomically
    inputs/original_<i>.<ext> the user's files, byte for byte (photo i of the tour, from 0)
    inputs/view_<i>.png      the normalised working copies
    stages/<stage>/<run>/    each finished run of a stage, as plain files
    choices/                 user-painted masks
    .lock                    flock'ed by the process running the session
    build-requested          (written by the app) a build waits or runs: a restart takes it on

A stage's files go into a fresh ``<run>`` folder; only when they are all on disk does
the manifest point at it, so a process killed at any moment leaves the session at its
last finished stage. Folders the manifest does not name are removed on the next run.

The manifest names photos by index, in the tour's order (``view_0``, ``view_1``, ...);
the user's choices are per link (``choices["links"][l]``: prompt, anchor, bridge seed).
Sessions of manifest version 1 (two photos, ``view_a`` / ``view_b``) open through
``glados.sessions.migrate``; their files are not rewritten.
"""

from __future__ import annotations

import datetime as _dt
import fcntl
import json
import os
import secrets
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..camera import Camera
from ..settings.config import Config
from ..io.atomic import atomic_write_text, fsync_dir
from ..io.images import LoadedImage, load_image, read_png, save_png
from .basics import (BUILD_REQUEST, ID_RE, InvalidSessionId, SessionBusyError, SessionError, SessionFull,
                             StageStatus, UnknownSession, new_session_id, validate_session_id)
from .inputs import InputSpec, write_input
from .migrate import MANIFEST_VERSION, candidates_per_link, migrate_manifest
from ..stages.contract import STAGES
from ..tour import MAX_PHOTOS, MIN_PHOTOS, photo_key

__all__ = [
    "SessionStore", "Session", "SessionError", "SessionBusyError", "SessionFull", "InvalidSessionId", "UnknownSession",
    "STAGES", "new_session_id", "validate_session_id", "StageStatus", "InputSpec", "BUILD_REQUEST",
]

def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class Session:
    def __init__(self, path: Path):
        self.path = path
        self.id = path.name
        self.manifest: dict[str, Any] = migrate_manifest(json.loads((path / "manifest.json").read_text()))
        self._lock_fh = None

    # --- manifest ------------------------------------------------------------------
    def reload(self) -> None:
        self.manifest = migrate_manifest(json.loads((self.path / "manifest.json").read_text()))

    def save(self) -> None:
        self.manifest["updated"] = _now()
        atomic_write_text(self.path / "manifest.json", json.dumps(self.manifest, indent=2))

    @property
    def config(self) -> Config:
        return Config.from_dict(self.manifest["config"], strict=False)

    @property
    def seed(self) -> int:
        return int(self.manifest["seed"])

    @property
    def choices(self) -> dict[str, Any]:
        return self.manifest["choices"]

    @property
    def n_photos(self) -> int:
        return len(self.manifest["inputs"])

    @property
    def photo_keys(self) -> list[str]:
        """The photos' keys in the tour's order (``view_0``, ``view_1``, ...)."""
        return [photo_key(i) for i in range(self.n_photos)]

    def link_choice(self, link: int, key: str, default: Any = None) -> Any:
        """The user's ``key`` (prompt, anchor, bridge_seed) for link ``link``."""
        links = self.choices["links"]
        return links[link].get(key, default) if 0 <= link < len(links) else default

    def chosen_anchor(self, link: int, judge_pick: int | None) -> int | None:
        """Link ``link``'s anchor: the user's choice, else the judge's pick."""
        chosen = self.link_choice(link, "anchor")
        return int(chosen) if chosen is not None else judge_pick

    def stage(self, name: str) -> dict[str, Any]:
        if name not in self.manifest["stages"]:
            raise SessionError(f"unknown stage {name!r}; stages are {', '.join(STAGES)}")
        return self.manifest["stages"][name]

    def status(self, name: str) -> str:
        return self.stage(name)["status"]

    # --- inputs --------------------------------------------------------------------
    def input_image(self, key: str):
        from ..io.pixels import from_uint8

        return from_uint8(read_png(self.path / self.manifest["inputs"][key]["working"]))

    def input_K(self, key: str) -> np.ndarray | None:
        K = self.manifest["inputs"][key].get("K")
        return None if K is None else np.array(K, dtype=np.float64)

    def placement(self):
        """The author's placement of the photos (``--camera-poses``), or None."""
        from ..io.placement import Placement

        return Placement.from_dict(self.manifest.get("placement"))

    # --- locking -------------------------------------------------------------------
    @contextmanager
    def locked(self) -> Iterator["Session"]:
        """Exclusive use of the session by this process (released even on kill -9)."""
        fh = open(self.path / ".lock", "a+")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "another process"
            fh.close()
            raise SessionBusyError(f"session {self.id} is already being run by {holder}; wait for it to finish") from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}")
        fh.flush()
        self._lock_fh = fh
        try:
            self.reload()
            self._recover()
            yield self
        finally:
            self._lock_fh = None
            fh.seek(0)
            fh.truncate()
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
            fh.close()

    def require_lock(self) -> None:
        if self._lock_fh is None:
            raise SessionError("modifying a session needs its lock (use `with session.locked():`)")

    def _recover(self) -> None:
        """After a crash: a stage left 'running' goes back to pending; unreferenced runs go."""
        changed = False
        for name, st in self.manifest["stages"].items():
            if st["status"] == StageStatus.RUNNING:
                st["status"] = StageStatus.PENDING if st.get("run") is None else StageStatus.STALE
                st["note"] = f"interrupted at {_now()}; it will run again"
                changed = True
        if changed:
            self.save()
        referenced = {(n, st.get("run")) for n, st in self.manifest["stages"].items()}
        stages_dir = self.path / "stages"
        if stages_dir.is_dir():
            for stage_dir in stages_dir.iterdir():
                for run_dir in stage_dir.iterdir():
                    if (stage_dir.name, run_dir.name) not in referenced:
                        shutil.rmtree(run_dir, ignore_errors=True)

    # --- stage bookkeeping -----------------------------------------------------------
    def begin_stage(self, name: str) -> None:
        self.require_lock()
        st = self.stage(name)
        st.update(status=StageStatus.RUNNING, started=_now(), error=None)
        st.pop("note", None)
        self.save()

    def commit_stage(self, name: str, outputs: dict[str, tuple[str, Any]], seconds: float, report: Any = None) -> None:
        """Write ``outputs`` ({field: (kind, value)}) into a new run folder, then point the
        manifest at it and mark every later finished stage stale."""
        self.require_lock()
        run = f"r{secrets.token_hex(4)}"
        folder = self.path / "stages" / name / run
        from ..io.artefacts import write_field

        entries = {f: write_field(kind, folder, f, value) for f, (kind, value) in outputs.items()}
        fsync_dir(folder)
        st = self.stage(name)
        old_run = st.get("run")
        st.update(status=StageStatus.DONE, run=run, outputs=entries, finished=_now(), seconds=round(seconds, 3),
                  error=None, report=report)
        self._mark_later_stale(name)
        self.save()
        if old_run and old_run != run:
            shutil.rmtree(self.path / "stages" / name / old_run, ignore_errors=True)

    def fail_stage(self, name: str, error: str) -> None:
        self.require_lock()
        st = self.stage(name)
        st.update(status=StageStatus.FAILED if st.get("run") is None else StageStatus.STALE,
                  error=error, finished=_now())
        if st["status"] == StageStatus.STALE:
            st["note"] = "the last run failed; the outputs shown are from an earlier run"
        self.save()

    def _mark_later_stale(self, name: str) -> None:
        for later in STAGES[STAGES.index(name) + 1:]:
            st = self.stage(later)
            if st["status"] in (StageStatus.DONE, StageStatus.FAILED):
                st["status"] = StageStatus.STALE if st.get("run") else StageStatus.PENDING

    def invalidate_from(self, name: str) -> None:
        """Mark ``name`` and every later stage as needing a run (outputs are kept)."""
        self.require_lock()
        for stage in STAGES[STAGES.index(name):]:
            st = self.stage(stage)
            if st["status"] in (StageStatus.DONE, StageStatus.FAILED):
                st["status"] = StageStatus.STALE if st.get("run") else StageStatus.PENDING
        self.save()

    def read_outputs(self, name: str) -> dict[str, Any]:
        st = self.stage(name)
        if not st.get("run"):
            return {}
        folder = self.path / "stages" / name / st["run"]
        from ..io.artefacts import read_field

        return {f: read_field(folder, entry) for f, entry in st["outputs"].items()}

    def read_output(self, name: str, field: str) -> Any:
        """One output field of a stage's current run (None if it has none)."""
        st = self.stage(name)
        if not st.get("run") or field not in st.get("outputs", {}):
            return None
        from ..io.artefacts import read_field

        return read_field(self.path / "stages" / name / st["run"], st["outputs"][field])

    def output_path(self, name: str, field: str) -> Path | None:
        st = self.stage(name)
        if not st.get("run") or field not in st.get("outputs", {}):
            return None
        files = st["outputs"][field]["files"]
        return (self.path / "stages" / name / st["run"] / files[0]) if files else None

    # --- user choices ------------------------------------------------------------------
    def set_choice(self, key: str, value: Any, link: int = 0) -> None:
        """Record a user choice for one link of the tour and mark what it invalidates."""
        self.require_lock()
        first_affected = {"prompt": "bridge", "bridge_seed": "bridge", "anchor": "coarse"}.get(key)
        if first_affected is None:
            raise SessionError(f"unknown choice {key!r}")
        n_links = len(self.choices["links"])
        if not isinstance(link, int) or not 0 <= link < n_links:
            raise SessionError(f"link must be an index from 0 to {n_links - 1} (the tour has {n_links + 1} photos)")
        if key == "anchor":
            if self.status("bridge") != StageStatus.DONE:
                raise SessionError("pick an anchor after the bridge stage has produced candidates")
            n = candidates_per_link(self.stage("bridge")["outputs"])[link]
            if n == 0:
                raise SessionError(f"photos {link + 1} and {link + 2} overlap: their link is their own geometry, "
                                   "with no anchor to pick")
            if not isinstance(value, int) or not 0 <= value < n:
                raise SessionError(f"anchor must be an index from 0 to {n - 1}")
        choices = self.choices["links"][link]
        if choices.get(key) != value:
            choices[key] = value
            self.invalidate_from(first_affected)
        self.save()

    def add_user_mask(self, camera: Camera, mask: np.ndarray) -> str:
        self.require_lock()
        mask_id = f"m{len(self.choices['masks'])}_{secrets.token_hex(3)}"
        folder = self.path / "choices"
        save_png(folder / f"{mask_id}.png", (mask.astype(bool) * 255).astype(np.uint8))
        atomic_write_text(folder / f"{mask_id}.json", json.dumps(camera.to_dict()))
        self.choices["masks"].append({"id": mask_id, "mask": f"choices/{mask_id}.png",
                                      "camera": f"choices/{mask_id}.json", "added": _now()})
        self.save()
        return mask_id

    def user_masks(self) -> list[tuple[str, Camera, np.ndarray]]:
        out = []
        for m in self.choices["masks"]:
            cam = Camera.from_dict(json.loads((self.path / m["camera"]).read_text()))
            out.append((m["id"], cam, read_png(self.path / m["mask"]) > 0))
        return out

    def summary(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "created": self.manifest["created"],
            "updated": self.manifest.get("updated"),
            "inputs": [entry["original_name"] for entry in self.manifest["inputs"].values()],
            "stages": {n: st["status"] for n, st in self.manifest["stages"].items()},
        }


class SessionStore:
    """All sessions under one root folder (``sessions/`` by default)."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def _dir(self, session_id: str) -> Path:
        return self.root / validate_session_id(session_id)

    def open(self, session_id: str) -> Session:
        path = self._dir(session_id)
        if not (path / "manifest.json").is_file():
            raise UnknownSession(session_id, str(self.root))
        return Session(path)

    def exists(self, session_id: str) -> bool:
        try:
            return (self._dir(session_id) / "manifest.json").is_file()
        except InvalidSessionId:
            return False

    def list(self) -> list[dict[str, Any]]:
        if not self.root.is_dir():
            return []
        out = []
        for p in self.root.iterdir():
            if ID_RE.fullmatch(p.name) and (p / "manifest.json").is_file():
                try:
                    out.append(Session(p).summary())
                except (OSError, ValueError, KeyError):
                    continue
        return sorted(out, key=lambda s: s["created"], reverse=True)

    def delete(self, session_id: str) -> None:
        path = self._dir(session_id)
        if path.exists():
            shutil.rmtree(path)

    def create(
        self,
        photos: list[InputSpec | str | os.PathLike],
        config: Config,
        seed: int | None = None,
        placement=None,
    ) -> Session:
        """Validate and copy the photos (the tour's order), then create the session in one rename.
        ``placement`` (a :class:`~glados.io.placement.Placement`) is where the author says the
        photos were taken.

        Every input problem raises :class:`~glados.io.images.ImageInputError` before
        anything appears under the root.
        """
        from ..io.images import ImageInputError

        if not MIN_PHOTOS <= len(photos) <= MAX_PHOTOS:
            raise ImageInputError("photos", f"a session takes {MIN_PHOTOS} to {MAX_PHOTOS} photos, got {len(photos)}")
        specs = [v if isinstance(v, InputSpec) else InputSpec(Path(v)) for v in photos]
        loaded: list[LoadedImage] = [
            load_image(s.path, max_pixels=config.inputs.max_pixels, min_side=config.inputs.min_side) for s in specs
        ]
        self.root.mkdir(parents=True, exist_ok=True)
        session_id = new_session_id()
        tmp = Path(tempfile.mkdtemp(prefix=".new-", dir=self.root))
        try:
            inputs = {photo_key(i): write_input(tmp, photo_key(i), str(i), spec, img, config.inputs.working_long_side)
                      for i, (spec, img) in enumerate(zip(specs, loaded))}
            manifest = {
                "version": MANIFEST_VERSION,
                "id": session_id,
                "created": _now(),
                "updated": _now(),
                "seed": int(config.seed if seed is None else seed),
                "config": config.to_dict(),
                "priors": dict(config.priors),
                "inputs": inputs,
                "choices": {"links": [{"prompt": None, "anchor": None, "bridge_seed": 0} for _ in specs[1:]],
                            "masks": []},
                "stages": {n: {"status": StageStatus.PENDING, "run": None, "outputs": {}, "started": None,
                               "finished": None, "seconds": None, "error": None} for n in STAGES},
            }
            if placement is not None:  # (absent otherwise: read with .get, as older manifests lack it)
                manifest["placement"] = placement.to_dict()
            atomic_write_text(tmp / "manifest.json", json.dumps(manifest, indent=2))
            fsync_dir(tmp)
            os.rename(tmp, self.root / session_id)
            fsync_dir(self.root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return Session(self.root / session_id)
