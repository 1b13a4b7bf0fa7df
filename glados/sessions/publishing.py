"""What an author adds to a session for its tour page: a name per photo ("Living room") and
annotations, labelled points of the scene ("South-facing window").

Kept in the manifest under ``"tour_page"``; changing them changes no stage's output (the
scene is the same), only what the exported page shows. Positions are in the scene's world
(the frame of scene.ply and cameras.json).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import PurePath

from .store import Session, SessionError

__all__ = ["Annotation", "photo_names", "set_photo_names", "annotations", "add_annotation",
           "remove_annotation", "parse_names", "MAX_LABEL"]

MAX_LABEL = 80        # characters: a label sits on a map and over the 3D view
MAX_ANNOTATIONS = 200


@dataclass(frozen=True)
class Annotation:
    label: str
    position: tuple[float, float, float]
    note: str = ""

    def to_dict(self) -> dict:
        return {**asdict(self), "position": list(self.position)}


def _clean_label(text: str, what: str) -> str:
    text = " ".join(str(text).split())
    if not text:
        raise SessionError(f"{what} is empty: give a few words")
    if len(text) > MAX_LABEL:
        raise SessionError(f"{what} is {len(text)} characters long: keep it to {MAX_LABEL}")
    return text


def _page(session: Session) -> dict:
    return session.manifest.setdefault("tour_page", {})


def photo_names(session: Session) -> list[str]:
    """Each photo's name in the tour's order: the author's, else its file's name without extension."""
    given = session.manifest.get("tour_page", {}).get("names") or []
    keys = session.photo_keys
    files = [PurePath(session.manifest["inputs"][k]["original_name"]).stem for k in keys]
    return [given[i] if i < len(given) and given[i] else files[i] for i in range(len(keys))]


def parse_names(text: str) -> list[str]:
    """``--names "Living room,Kitchen"``: comma-separated, in the tour's order."""
    return [part.strip() for part in str(text).split(",")]


def set_photo_names(session: Session, names: list[str]) -> list[str]:
    """Name the photos, in the tour's order (one name per photo; needs the session's lock)."""
    session.require_lock()
    n = len(session.photo_keys)
    if len(names) != n:
        raise SessionError(f"{len(names)} names for {n} photos: give one name per photo, in the tour's order")
    cleaned = [_clean_label(name, f"the name of photo {i + 1}") for i, name in enumerate(names)]
    _page(session)["names"] = cleaned
    session.save()
    return cleaned


def annotations(session: Session) -> list[Annotation]:
    return [Annotation(a["label"], tuple(a["position"]), a.get("note", ""))
            for a in session.manifest.get("tour_page", {}).get("annotations", [])]


def add_annotation(session: Session, label: str, position, note: str = "") -> Annotation:
    """A labelled point of the scene for the tour page (needs the session's lock)."""
    session.require_lock()
    try:
        xyz = tuple(float(v) for v in position)
    except (TypeError, ValueError):
        raise SessionError("an annotation's point is three numbers (x, y, z in the scene's frame)") from None
    if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
        raise SessionError("an annotation's point is three finite numbers (x, y, z in the scene's frame)")
    items = _page(session).setdefault("annotations", [])
    if len(items) >= MAX_ANNOTATIONS:
        raise SessionError(f"this tour has {len(items)} annotations, the most it can hold: remove one first")
    note = " ".join(str(note).split())[: 4 * MAX_LABEL]
    made = Annotation(_clean_label(label, "the annotation's label"), xyz, note)
    items.append(made.to_dict())
    session.save()
    return made


def remove_annotation(session: Session, index: int) -> None:
    session.require_lock()
    items = _page(session).get("annotations", [])
    if not isinstance(index, int) or not 0 <= index < len(items):
        raise SessionError(f"no annotation {index}: this tour has {len(items)}")
    del items[index]
    session.save()
