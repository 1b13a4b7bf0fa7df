"""``glados bench WHAT``: run one benchmark and print its table; with ``--record [PATH]``, also
rewrite WHAT's section of PATH (docs/benchmarks.md). Without it nothing is written."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .bench import Table, record_benchmark

__all__ = ["run_bench", "bench_command_line"]


def _table(args: argparse.Namespace) -> Table:
    pair = (Path(args.pair[0]), Path(args.pair[1])) if args.pair else (None, None)
    if args.what == "render":
        from . import bench_render
        return bench_render.run(reps=args.reps)
    if args.what == "app":
        from . import bench_app
        return bench_app.run_app_startup(reps=min(args.reps, 3))
    if args.what == "load":
        from .bench_load import run_load
        return run_load(visitors=args.visitors, soak=args.soak, queue_size=args.queue_size,
                        page_sessions=args.page_sessions)
    if args.what == "viewer":
        from .bench_viewer import run_viewer
        return run_viewer(args.splats)
    if args.what == "web":
        from .bench_web import run_web
        return run_web(*pair, preset=args.preset)
    from . import bench_pipeline
    if args.what == "fit":
        return bench_pipeline.run_fit()
    if args.what == "stages":
        return bench_pipeline.run_stages(*pair, preset=args.preset)
    return bench_pipeline.run_e2e(*pair, preset=args.preset, views=args.views)


def bench_command_line(argv: list[str]) -> str:
    """The command that measured a table, as recorded beside it: ``argv`` (the words after
    ``glados``) without ``--record`` and its path, which say where it went, not what it measured."""
    words, skip = [], False
    for i, word in enumerate(argv):
        if skip:
            skip = False
            continue
        if word == "--record":
            nxt = argv[i + 1] if i + 1 < len(argv) else None
            skip = nxt is not None and not nxt.startswith("-")
            continue
        if word.startswith("--record=") or word == "--no-record":
            continue
        words.append(word)
    return "glados " + " ".join(words)


def run_bench(args: argparse.Namespace) -> int:
    if getattr(args, "no_record", False):
        print("glados bench: --no-record is not needed any more (nothing is written without --record) "
              "and will go", file=sys.stderr)
    table = _table(args)
    print(f"\n{table.title}\n")
    print(table.markdown())
    for note in table.notes:
        print(note)
    if args.record:
        argv = getattr(args, "argv", None)
        command = bench_command_line(sys.argv[1:] if argv is None else argv)
        record_benchmark(Path(args.record), args.what, table, command)
        print(f"\nrecorded as the {args.what} section of {args.record}")
    return 0
