"""``glados-app``: the Gradio page and the viser viewers, in one process."""

from __future__ import annotations

import argparse
import os
import sys
import threading
from pathlib import Path

STATIC = Path(__file__).resolve().parents[1] / "static"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="glados-app", description="GLADOS in the browser.")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: this machine only)")
    p.add_argument("--port", type=int, default=7860, help="Gradio port")
    p.add_argument("--viser-ports", default="8100-8163",
                   help="port range on 127.0.0.1 for the per-tab 3D viewers (reached through the app's own port)")
    p.add_argument("--sessions", default=os.environ.get("GLADOS_SESSIONS", "sessions"), help="sessions folder")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--prior", action="append", default=[], metavar="ROLE=BACKEND[:PATH]")
    p.add_argument("--queue-size", type=int, default=16,
                   help="builds (and other requests) that may wait for the one worker")
    p.add_argument("--workers", default="embedded", metavar="embedded|ray[://ADDRESS]",
                   help="where builds run: this process (default) or a Ray cluster (the ray extra; ray:HOST:PORT "
                        "or ray://HOST:PORT, plain ray for RAY_ADDRESS or a new local cluster); the sessions folder "
                        "must be one every node reads")
    p.add_argument("--share", action="store_true", help="open a public Gradio share link (off by default)")
    p.add_argument("--max-upload-mb", type=float, default=50.0,
                   help="largest file a visitor may upload, in MB (refused before it is decoded)")
    p.add_argument("--max-session-mb", type=float, default=500.0,
                   help="a session whose folder is over this many MB takes no more regenerations, fills or exports "
                        "(0: no limit)")
    p.add_argument("--max-page-sessions", type=int, default=64,
                   help="browser sessions whose page state the server keeps in memory, the least recently used "
                        "forgotten first (Gradio keeps 10000, about 2 MB each here: memory grew with every visitor)")
    p.add_argument("--keep-days", type=float, default=7.0,
                   help="sessions nobody has written for this many days are removed (0: keep forever)")
    p.add_argument("--max-sessions-gb", type=float, default=20.0,
                   help="then the oldest sessions go until the sessions folder is within this size (0: no limit)")
    p.add_argument("--prune-every-min", type=float, default=60.0,
                   help="how often the sessions folder is pruned (also once at start)")
    return p.parse_args(argv)


def _retention_policy(args: argparse.Namespace):
    from glados.sessions.retention import RetentionPolicy

    return RetentionPolicy(args.keep_days * 86400 if args.keep_days > 0 else None,
                           int(args.max_sessions_gb * 1e9) if args.max_sessions_gb > 0 else None)


def start_pruning(root: Path, policy, every_s: float) -> threading.Event:
    """Prune now and every ``every_s`` seconds on a daemon thread; set the event to stop.
    Running and queued sessions are never touched (glados.sessions.retention)."""
    from glados.sessions.retention import prune_sessions

    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            try:
                result = prune_sessions(root, policy)
                if result.removed or result.over_limit:
                    print(f"glados-app: pruned the sessions folder: {result.describe()}", flush=True)
            except Exception as exc:  # a full or read-only disk must not stop the app
                print(f"glados-app: pruning the sessions folder failed: {exc}", file=sys.stderr, flush=True)
            stop.wait(every_s)

    threading.Thread(target=loop, name="glados-prune", daemon=True).start()
    return stop


def make_app(args: argparse.Namespace):
    os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from glados.sessions.store import SessionStore

    from .ui import build_ui
    from .viewer import ViewerPool
    from .workflow import Workflow

    lo, hi = (int(x) for x in args.viser_ports.split("-"))
    pool = ViewerPool(host="127.0.0.1", ports=range(lo, hi + 1))  # never exposed: see viewer_proxy
    root = Path(args.sessions).resolve()
    root.mkdir(parents=True, exist_ok=True)
    from glados.workers import make_workers

    workers = make_workers(args.workers)
    if workers.concurrency > 1 or args.workers != "embedded":
        print(f"glados-app: builds run on {args.workers} ({workers.concurrency} at once)", flush=True)
    workflow = Workflow(SessionStore(root), preset=args.preset, overrides=args.set, priors=args.prior,
                        queue_size=args.queue_size, workers=workers, max_session_mb=args.max_session_mb or None)
    workflow.config  # fail now on a bad --set or --prior, not at the first click
    demo = build_ui(workflow, pool)
    demo.queue(max_size=args.queue_size, default_concurrency_limit=1)
    policy = _retention_policy(args)
    if policy.max_age_s is not None or policy.max_total_bytes is not None:
        start_pruning(root, policy, max(1.0, args.prune_every_min * 60))
    resumed = workflow.resume_requested_builds()  # builds the last run had taken on, before it stopped
    if resumed:
        print(f"glados-app: queued again the builds of {len(resumed)} session(s): {', '.join(resumed)}", flush=True)
    return demo, pool, root


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        demo, pool, root = make_app(args)
    except Exception as exc:  # one clear line for a bad setting
        print(f"glados-app: error: {exc}", file=sys.stderr)
        return 3
    from .viewer_proxy import add_viewer_routes

    try:
        demo.launch(server_name=args.host, server_port=args.port, share=args.share, allowed_paths=[str(root)],
                    css_paths=[str(STATIC / "app.css")], favicon_path=str(STATIC / "icon.svg"), ssr_mode=False,
                    show_error=True, footer_links=["api"], max_file_size=int(args.max_upload_mb * 1024 * 1024),
                    state_session_capacity=max(1, args.max_page_sessions), prevent_thread_lock=True)
        add_viewer_routes(demo.server_app, pool.port_of)
        demo.block_thread()
    finally:
        pool.release_all()
    return 0


if __name__ == "__main__":
    sys.exit(main())
