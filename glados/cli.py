"""The ``glados`` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DEFAULT_BENCH_FILE = Path("docs/benchmarks.md")


def _cmd_bench(args: argparse.Namespace) -> int:
    from .eval.bench import append_to_benchmarks

    if args.what == "render":
        from .eval import bench_render

        table = bench_render.run(reps=args.reps)
    else:  # pragma: no cover - argparse restricts the choices
        raise SystemExit(f"unknown benchmark {args.what}")
    print(f"\n{table.title}\n")
    print(table.markdown())
    for note in table.notes:
        print(note)
    if not args.no_record:
        append_to_benchmarks(Path(args.record), table, "glados " + " ".join(sys.argv[1:]))
        print(f"\nappended to {args.record}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="glados", description="Generative 3D reconstruction from disjoint views.")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("bench", help="speed and memory benchmarks")
    b.add_argument("what", choices=["render"])
    b.add_argument("--reps", type=int, default=5)
    b.add_argument("--record", default=str(DEFAULT_BENCH_FILE), help="markdown file the table is appended to")
    b.add_argument("--no-record", action="store_true", help="print only")
    b.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # one clear line unless --debug
        if args.debug:
            raise
        print(f"glados: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
