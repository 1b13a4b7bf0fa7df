"""What `glados run`, `glados stage` and `glados export` read off the command line: the
photos with their intrinsics, where the author placed them, the anchor picked per link, and
the tour page's names and annotations."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["input_specs", "anchor_choices", "camera_placement", "add_page_args", "page_names", "apply_page_args"]


def input_specs(args: argparse.Namespace) -> list:
    """The photos with their K: ``--intrinsics`` where given, else EXIF (unless --no-exif)."""
    from .io.intrinsics import VIEWS, IntrinsicsError, choose_intrinsics, parse_intrinsics
    from .sessions.store import InputSpec
    from .tour import photo_key

    paths = [Path(p) for p in args.photos]
    given = parse_intrinsics(args.intrinsics)
    # (a K given once for every photo names them all)
    beyond = sorted(k for k in given if int(k[5:]) >= len(paths)) if len(given) < len(VIEWS) else []
    if beyond:
        raise IntrinsicsError(f"--intrinsics names {', '.join(beyond)} but the tour has {len(paths)} photos "
                              f"(view_0 to view_{len(paths) - 1})")
    chosen = choose_intrinsics(paths, given, use_exif=not args.no_exif)
    if not args.quiet:
        for key, (K, source) in zip([photo_key(i) for i in range(len(paths))], chosen):
            if K is not None:
                print(f"[inputs] {key}: intrinsics from {source} (fx {K[0, 0]:.1f}, fy {K[1, 1]:.1f}, "
                      f"cx {K[0, 2]:.1f}, cy {K[1, 2]:.1f} px of the photo)", file=sys.stderr, flush=True)
    return [InputSpec(p, K, source) for p, (K, source) in zip(paths, chosen)]


def anchor_choices(values: list[str] | None, link: int | None, n_links: int) -> dict[int, int]:
    """``--anchor K`` (for ``--link``, default 0) or ``--anchor L:K`` (link L), repeatable ->
    {link: candidate}. Raises SessionError naming the problem."""
    from .sessions.store import SessionError

    out: dict[int, int] = {}
    for text in values or []:
        parts = str(text).split(":")
        try:
            l, k = (int(parts[0]), int(parts[1])) if len(parts) == 2 else (link or 0, int(parts[0]))
        except (ValueError, IndexError):
            raise SessionError(f"--anchor {text!r}: give a candidate K, or LINK:K") from None
        if len(parts) > 2 or not 0 <= l < n_links:
            raise SessionError(f"--anchor {text!r}: links are 0 to {n_links - 1} (link l joins photos l and l + 1)")
        if l in out:
            raise SessionError(f"--anchor: link {l} given more than once")
        out[l] = k
    return out


def camera_placement(args: argparse.Namespace):
    """``--camera-poses FILE`` -> the author's :class:`~glados.io.placement.Placement` (None
    without it); raises PlacementError naming the problem."""
    from .io.placement import read_camera_poses

    if getattr(args, "camera_poses", None) is None:
        return None
    placement = read_camera_poses(args.camera_poses, len(args.photos))
    if not args.quiet:
        print(f"[inputs] placed by the author: photos {', '.join(map(str, placement.placed))}"
              f"{' (metres)' if placement.metric else ' (positions up to scale)'}", file=sys.stderr, flush=True)
    return placement


def add_page_args(parser: argparse.ArgumentParser, annotations: bool = False) -> None:
    """``--names`` (and, for export, ``--annotation``): what the tour page shows."""
    parser.add_argument("--names", metavar="NAMES", help="the photos' names on the tour page, comma-separated in "
                                                         "the tour's order: \"Living room,Kitchen\"")
    if annotations:
        parser.add_argument("--annotation", action="append", default=[], metavar="LABEL@X,Y,Z",
                            help="add a labelled point (scene.ply's frame) to the tour page; repeatable")


def page_names(args: argparse.Namespace, n_photos: int) -> list[str] | None:
    """``--names`` checked against the tour's length (before any work); None without it."""
    from .sessions.publishing import parse_names
    from .sessions.store import SessionError

    if getattr(args, "names", None) is None:
        return None
    names = parse_names(args.names)
    if len(names) != n_photos or not all(names):
        raise SessionError(f"--names {args.names!r}: give {n_photos} names, comma-separated, one per photo in the "
                           "tour's order")
    return names


def apply_page_args(session, args: argparse.Namespace) -> None:
    """Record ``--names`` and ``--annotation`` in ``session`` (they change no stage)."""
    from .sessions.publishing import add_annotation, set_photo_names
    from .sessions.store import SessionError

    names = page_names(args, len(session.photo_keys))
    marks = []
    for text in getattr(args, "annotation", None) or []:
        label, sep, xyz = str(text).rpartition("@")
        try:
            point = [float(v) for v in xyz.split(",")]
        except ValueError:
            point = []
        if not sep or len(point) != 3:
            raise SessionError(f"--annotation {text!r}: give LABEL@X,Y,Z (a point in scene.ply's frame)")
        marks.append((label, point))
    if names is None and not marks:
        return
    with session.locked():
        if names is not None:
            set_photo_names(session, names)
        for label, point in marks:
            add_annotation(session, label, point)
