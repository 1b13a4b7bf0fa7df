"""``glados bench WHAT``: run one benchmark, print its table, append it to docs/benchmarks.md."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .bench import Table, append_to_benchmarks

__all__ = ["run_bench"]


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


def run_bench(args: argparse.Namespace) -> int:
    table = _table(args)
    print(f"\n{table.title}\n")
    print(table.markdown())
    for note in table.notes:
        print(note)
    if not args.no_record:
        append_to_benchmarks(Path(args.record), table, "glados " + " ".join(sys.argv[1:]))
        print(f"\nappended to {args.record}")
    return 0
