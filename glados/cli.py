"""The ``glados`` command line.

Exit codes: 0 success, 1 unexpected error, 2 bad usage, 3 bad input (image, config,
session id), 4 session busy, 5 a stage failed, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .cli_inputs import add_page_args, anchor_choices, apply_page_args, camera_placement, input_specs, page_names
from .stages import STAGES

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INPUT, EXIT_BUSY, EXIT_STAGE, EXIT_INTERRUPT = 0, 1, 2, 3, 4, 5, 130
DEFAULT_BENCH_FILE = Path("docs/benchmarks.md")  # one current section per benchmark, rewritten by --record
BENCHMARKS = ("render", "fit", "stages", "e2e", "app", "web", "load", "viewer")  # what `glados bench` measures


def _sessions_root(args: argparse.Namespace) -> Path:
    return Path(args.sessions or os.environ.get("GLADOS_SESSIONS", "sessions"))


class ProgressPrinter:
    """Turns pipeline events into a progress bar (terminal) or quiet lines (logs)."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self._bar = None
        self._last_decile: dict[str, int] = {}

    def __call__(self, event) -> None:
        if event.kind == "stage_started":
            self._close()
            self._line(f"[{event.stage}] started")
        elif event.kind == "progress" and event.total:
            if self.tty:
                from tqdm import tqdm

                if self._bar is None:
                    self._bar = tqdm(total=event.total, desc=event.stage, file=self.stream, leave=False)
                self._bar.total = event.total
                self._bar.n = event.step
                self._bar.set_postfix_str(event.message[:40], refresh=True)
            else:
                decile = int(10 * event.step / event.total)
                if decile > self._last_decile.get(event.stage, -1):
                    self._last_decile[event.stage] = decile
                    self._line(f"[{event.stage}] {event.step}/{event.total} {event.message}".rstrip())
        elif event.kind == "message":
            self._line(f"[{event.stage}] {event.message}")
        elif event.kind == "stage_done":
            self._close()
            self._line(f"[{event.stage}] done in {event.seconds:.1f} s")
        elif event.kind == "stage_failed":
            self._close()
            self._line(f"[{event.stage}] failed: {event.message}")

    def _line(self, text: str) -> None:
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def _close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _config_from_args(args: argparse.Namespace):
    from .settings.files import load_config

    cfg = load_config(args.preset, args.config, args.set, args.prior)
    if args.seed is not None:
        cfg.seed = args.seed
    return cfg


def _pipeline(session, quiet: bool = False):
    from .pipeline import Pipeline

    return Pipeline(session, on_event=None if quiet else ProgressPrinter())


def _export(session, out: Path, video: bool, formats: tuple[str, ...] = (), web: str | None = None,
            mesh: bool = False) -> None:
    from .export import export_scene

    paths = export_scene(session, out, video=video, formats=formats, web=web, mesh=mesh)
    stage = paths.pop("stage")
    for kind, p in paths.items():
        print(f"wrote {p}  ({kind}, scene after the {stage} stage)")


def _cmd_run(args: argparse.Namespace) -> int:
    from .io.images import ImageInputError
    from .sessions.store import SessionStore
    from .tour import MAX_PHOTOS, MIN_PHOTOS

    if not MIN_PHOTOS <= len(args.photos) <= MAX_PHOTOS:
        raise ImageInputError("photos", f"give {MIN_PHOTOS} to {MAX_PHOTOS} photos, in the tour's order "
                                        f"(got {len(args.photos)})")
    anchors = anchor_choices(args.anchor, args.link, len(args.photos) - 1)  # bad choices fail first too
    specs = input_specs(args)  # bad --intrinsics fail before anything else
    placement, _ = camera_placement(args), page_names(args, len(args.photos))  # and bad --camera-poses, --names
    cfg = _config_from_args(args)
    session = SessionStore(_sessions_root(args)).create(specs, cfg, seed=args.seed, placement=placement)
    apply_page_args(session, args)
    print(f"session {session.id} ({session.path}), {len(specs)} photos", flush=True)
    pipe = _pipeline(session, args.quiet)
    if anchors:
        pipe.run_stage("bridge")
        with session.locked():
            for link, anchor in anchors.items():
                session.set_choice("anchor", anchor, link=link)
    pipe.run_all()
    _export(session, Path(args.output), args.video)
    return EXIT_OK


def _prune(root: Path, args: argparse.Namespace) -> int:
    from .sessions.retention import RetentionPolicy, parse_age, parse_size, prune_sessions

    if args.older_than is None and args.max_total is None:
        print("glados session prune: say what to remove: --older-than AGE and/or --max-total SIZE", file=sys.stderr)
        return EXIT_USAGE
    try:
        policy = RetentionPolicy(None if args.older_than is None else parse_age(args.older_than),
                                 None if args.max_total is None else parse_size(args.max_total))
    except ValueError as exc:
        print(f"glados session prune: {exc}", file=sys.stderr)
        return EXIT_USAGE
    result = prune_sessions(root, policy, dry_run=args.dry_run)
    for sid in result.removed:
        print(f"{'would remove' if args.dry_run else 'removed'} {sid}")
    print(("dry run: " if args.dry_run else "") + result.describe())
    return EXIT_OK


def _cmd_session(args: argparse.Namespace) -> int:
    from .sessions.store import SessionStore

    store = SessionStore(_sessions_root(args))
    if args.action == "prune":
        return _prune(store.root, args)
    if args.action == "list":
        rows = store.list()
        if not rows:
            print(f"no sessions under {store.root}")
        for s in rows:
            stages = " ".join(f"{k}:{v}" for k, v in s["stages"].items())
            print(f"{s['id']}  {s['created']}  {' + '.join(s['inputs'])}  {stages}")
        return EXIT_OK
    if not args.id:
        print("glados session: this action needs a session ID", file=sys.stderr)
        return EXIT_USAGE
    session = store.open(args.id)
    if args.action == "show":
        m = session.manifest
        view = {k: m[k] for k in ("id", "created", "updated", "seed", "inputs", "choices")}
        view["stages"] = {
            n: {k: st.get(k) for k in ("status", "seconds", "error", "note", "report") if st.get(k) is not None}
            for n, st in m["stages"].items()
        }
        print(json.dumps(view, indent=2))
        return EXIT_OK
    if args.action == "resume":
        ran = _pipeline(session, args.quiet).run_all()
        print(f"ran {', '.join(ran)}" if ran else "nothing to do: every stage is done")
        if args.output:
            _export(session, Path(args.output), False)
        return EXIT_OK
    if args.action == "delete":
        store.delete(args.id)
        print(f"deleted {args.id}")
        return EXIT_OK
    raise AssertionError(args.action)


def _cmd_stage(args: argparse.Namespace) -> int:
    from .sessions.store import SessionStore

    session = SessionStore(_sessions_root(args)).open(args.id)
    n_links = session.n_photos - 1
    link = args.link or 0
    anchors = anchor_choices(args.anchor, args.link, n_links)
    with session.locked():
        if args.prompt is not None:
            session.set_choice("prompt", args.prompt, link=link)
        if args.new_seed:
            session.set_choice("bridge_seed", int(session.link_choice(link, "bridge_seed", 0) or 0) + 1, link=link)
        for l, anchor in anchors.items():
            session.set_choice("anchor", anchor, link=l)
    _pipeline(session, args.quiet).run_stage(args.stage)
    return EXIT_OK


def _cmd_export(args: argparse.Namespace) -> int:
    from .export import zip_session
    from .sessions.store import SessionStore

    session = SessionStore(_sessions_root(args)).open(args.id)
    apply_page_args(session, args)
    out = Path(args.output or f"out/{session.id}")
    _export(session, out, args.video, tuple(args.format), args.web, args.mesh)
    if args.zip:
        print(f"wrote {zip_session(session, out / f'session-{session.id}.zip')}  (zip of the session)")
    return EXIT_OK


def _cmd_bench(args: argparse.Namespace) -> int:
    from .eval.bench_command import run_bench

    return run_bench(args)


def _cmd_eval(args: argparse.Namespace) -> int:
    from .eval.command import run_eval

    return run_eval(args)


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="cpu", help="cpu (default, 512 px), fast (256 px), quality (1024 px), paper or test")
    p.add_argument("--config", help="a TOML file of settings")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a setting")
    p.add_argument("--prior", action="append", default=[], metavar="ROLE=BACKEND[:PATH]",
                   help="choose a model for a role, e.g. depth=onnx:/models/depth.onnx")
    p.add_argument("--seed", type=int, default=None)


class _SettingsHelp(argparse.Action):
    """``--help-settings [PRESET]``: every setting, its value in the preset and its meaning."""

    def __call__(self, parser, namespace, values, option_string=None):
        from .settings.config import ConfigError
        from .settings.files import describe_settings

        try:
            print(describe_settings(values or "cpu"))
        except ConfigError as exc:
            parser.exit(EXIT_USAGE, f"glados: error: {exc}\n")
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="glados", description="Generative 3D reconstruction from disjoint views.")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    p.add_argument("--help-settings", nargs="?", metavar="PRESET", action=_SettingsHelp,
                   help="list every setting (for --set and TOML files) with its meaning, and exit")
    p.add_argument("--sessions", help="sessions folder (default: $GLADOS_SESSIONS or ./sessions)")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="2 to 8 photos in (a tour, in order), a 3DGS scene out (new session, every stage)")
    r.add_argument("photos", nargs="+", metavar="PHOTO", help="the photos in the tour's order (two for a pair)")
    r.add_argument("-o", "--output", default="out", help="folder for scene.ply, scene.splat, cameras.json")
    r.add_argument("--anchor", action="append", metavar="[LINK:]K",
                   help="use anchor candidate K instead of the judge's pick, for link LINK (photos LINK and "
                        "LINK + 1; default --link or 0); repeat for other links")
    r.add_argument("--link", type=int, help="the link --anchor means when it gives no LINK")
    r.add_argument("--video", action="store_true", help="also render path.mp4 along the path through the photos "
                                                         "(200 poses per link)")
    r.add_argument("--intrinsics", action="append", metavar="SPEC",
                   help="the photos' pinhole intrinsics in pixels of the original files (after EXIF orientation), "
                        "OpenCV convention (pixel centres at integers): fx,fy,cx,cy for every photo; "
                        "0:fx,fy,cx,cy, 1:..., ... per photo (A: and B: for 0 and 1); or a JSON file "
                        "{\"view_0\": {\"K\": [[...]]} or {\"fx\":..,\"fy\":..,\"cx\":..,\"cy\":..}, \"view_1\": ..., "
                        "\"convention\": \"opencv\" "
                        "or \"colmap\" (pixel centres at +0.5)}. Views without one use their EXIF focal length")
    r.add_argument("--no-exif", action="store_true", help="ignore the photos' EXIF focal lengths")
    r.add_argument("--camera-poses", metavar="JSON", help="where each photo was taken: {\"convention\": \"opencv\", "
                   "\"metric\": false, \"views\": {\"view_0\": {\"world_to_camera\": [[4x4]]}, ...}} "
                   "(camera_to_world too; view_a/view_b = photos 0 and 1; view_0 needed; others placed by the program)")
    r.add_argument("-q", "--quiet", action="store_true")
    add_page_args(r)
    _add_config_args(r)
    r.set_defaults(func=_cmd_run)

    s = sub.add_parser("session", help="list, show, resume, delete or prune sessions")
    s.add_argument("action", choices=["list", "show", "resume", "delete", "prune"])
    s.add_argument("id", nargs="?")
    s.add_argument("-o", "--output", help="resume: export here afterwards")
    s.add_argument("--older-than", metavar="AGE", help="prune: remove sessions not written for this long (7d, 12h)")
    s.add_argument("--max-total", metavar="SIZE", help="prune: then remove the oldest until the folder is "
                                                         "within this size (20GB, 500MB)")
    s.add_argument("--dry-run", action="store_true", help="prune: only say what would go")
    s.add_argument("-q", "--quiet", action="store_true")
    s.set_defaults(func=_cmd_session)

    st = sub.add_parser("stage", help="run (or re-run) one stage of a session")
    st.add_argument("id")
    st.add_argument("stage", choices=STAGES)
    st.add_argument("--link", type=int, help="the link (photos LINK and LINK + 1) that --anchor, --prompt and "
                                             "--new-seed mean (default 0)")
    st.add_argument("--anchor", action="append", metavar="[LINK:]K", help="pick anchor candidate K (from the "
                                                                         "bridge stage) for the link")
    st.add_argument("--prompt", help="replace the link's stage-1 prompt")
    st.add_argument("--new-seed", action="store_true", help="bridge: regenerate the link's candidates with a new seed")
    st.add_argument("-q", "--quiet", action="store_true")
    st.set_defaults(func=_cmd_stage)

    e = sub.add_parser("export", help="write a session's scene.ply, scene.splat, cameras.json")
    e.add_argument("id")
    e.add_argument("-o", "--output")
    e.add_argument("--video", action="store_true")
    e.add_argument("--zip", action="store_true", help="also a zip of the whole session")
    e.add_argument("--format", action="append", default=[], choices=["spz", "sog", "compressed-ply"],
                   help="also a web-sized scene (repeatable), written by splat-transform (npm)")
    e.add_argument("--web", metavar="DIR", help="also a tour page to publish: a static folder that opens from any "
                                                "web server, starts at view A and plays the path to view B")
    e.add_argument("--mesh", action="store_true", help="also scene_mesh.glb (vertex-coloured) and scene_collider.glb: "
                                                       "the surfaces of the views' depth maps, at most 200k triangles")
    add_page_args(e, annotations=True)
    e.set_defaults(func=_cmd_export)

    ev = sub.add_parser("eval", help="the benchmark protocol on folders of photos with known cameras")
    ev.add_argument("scenes_dir")
    ev.add_argument("-o", "--output", default="eval-report",
                    help="report folder, or the report's .md path (images go in a folder of its name)")
    ev.add_argument("--only", help="comma-separated scene names")
    ev.add_argument("--no-video", action="store_true")
    ev.add_argument("--tour", metavar="STEMS", help="build each scene as a tour of these images in order, e.g. "
                                                    "view_a,mid_2,view_b (default: view_a, view_b or view_0, view_1, ...)")
    ev.add_argument("--layouts-only", action="store_true",
                    help="run the bridge stage alone and report where each candidate places view B")
    ev.add_argument("--placement", choices=("inferred", "dataset"), default="inferred",
                    help="dataset: place the photos by scene.json's poses, as an author's --camera-poses would")
    ev.add_argument("--no-intrinsics", action="store_true",
                    help="ignore the scenes' K, as for photos whose cameras nobody knows")
    ev.add_argument("--pictures-for", metavar="NAMES",
                    help="comma-separated scenes whose contact sheet and video may be written (default: all); "
                         "for reports you publish, name only scenes whose photos you may pass on")
    ev.add_argument("--workers", default="embedded", help="embedded (default) or ray[://ADDRESS]: scenes spread over a Ray cluster")
    _add_config_args(ev)
    ev.set_defaults(func=_cmd_eval)

    b = sub.add_parser("bench", help="speed and memory benchmarks")
    b.add_argument("what", choices=BENCHMARKS)
    b.add_argument("--splats", type=float, nargs="+", default=[1e6, 2e6], help="viewer: scene sizes sent to a browser")
    b.add_argument("--views", type=int, default=2, choices=[2, 3], help="e2e: 3 runs the example's pair, then its "
                                                                          "three-photo tour, and compares")
    for flag, default, what in (("--visitors", 12, "visitors at once"), ("--soak", 40, "sessions in a row after"),
                                ("--queue-size", 8, "the app's build queue"),
                                ("--page-sessions", 16, "the app's --max-page-sessions")):
        b.add_argument(flag, type=int, default=default, help=f"load: {what}")
    b.add_argument("--reps", type=int, default=5)
    b.add_argument("--preset", default="cpu")
    b.add_argument("--pair", nargs=2, metavar=("VIEW_A", "VIEW_B"), help="photos to use (default: the bundled example)")
    rec = b.add_mutually_exclusive_group()
    rec.add_argument("--record", nargs="?", const=str(DEFAULT_BENCH_FILE), default=None, metavar="PATH",
                     help=f"also rewrite this benchmark's section of PATH (default {DEFAULT_BENCH_FILE}) with the "
                          "table, the machine, the commit, the date and the command; without it nothing is written")
    rec.add_argument("--no-record", action="store_true", help=argparse.SUPPRESS)  # the default now; deprecated
    b.set_defaults(func=_cmd_bench)
    return p


def _exit_code(exc: BaseException) -> int:
    from .settings.config import ConfigError
    from .io.images import ImageInputError
    from .io.intrinsics import IntrinsicsError
    from .io.placement import PlacementError
    from .sessions.store import InvalidSessionId, SessionBusyError

    pipeline = sys.modules.get(f"{__package__}.pipeline")  # a stage can only fail once it is imported

    if isinstance(exc, (ImageInputError, ConfigError, InvalidSessionId, IntrinsicsError, PlacementError)):
        return EXIT_INPUT
    if isinstance(exc, SessionBusyError):
        return EXIT_BUSY
    if pipeline is not None and isinstance(exc, pipeline.StageFailed):
        return EXIT_STAGE
    return EXIT_ERROR


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # what ran, for `glados bench --record` to write beside its table
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("glados: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    except Exception as exc:  # one clear line unless --debug
        if args.debug:
            raise
        print(f"glados: error: {exc}", file=sys.stderr)
        return _exit_code(exc)


if __name__ == "__main__":
    sys.exit(main())
