"""``glados eval``: the benchmark protocol over scene folders, and its report."""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

from ..settings.files import load_config
from ..sessions.store import SessionStore
from ..workers import make_workers
from .bench import git_commit, machine_description
from .protocol import evaluate_layouts, evaluate_scene, find_scenes
from .report import write_report
from .report_layouts import write_layout_report

__all__ = ["run_eval"]


def _report_path(output: Path) -> Path:
    """``-o report/`` writes report/report.md; ``-o docs/eval/x.md`` writes that file."""
    return output if output.suffix == ".md" else output / "report.md"


def _evaluate_one(layouts_only: bool, scene, store: SessionStore, cfg, seed: int) -> dict:
    """One scene, where the workers run it (this process, or a Ray actor)."""
    print(f"{scene.name} ...", flush=True)
    evaluate = evaluate_layouts if layouts_only else evaluate_scene
    return evaluate(scene, store, cfg, seed=seed)


def run_eval(args: argparse.Namespace) -> int:
    """`glados eval`: the protocol (or the bridge alone) on every scene folder, then the report."""
    tour = [t.strip() for t in args.tour.split(",")] if getattr(args, "tour", None) else None
    if tour is not None and not 2 <= len(tour) <= 8:
        print(f"glados eval: --tour names 2 to 8 images, got {len(tour)}", file=sys.stderr)
        return 2
    try:
        scenes = find_scenes(Path(args.scenes_dir), args.only.split(",") if args.only else None,
                             intrinsics=not args.no_intrinsics, tour=tour)
    except FileNotFoundError as exc:
        print(f"glados eval: {exc}", file=sys.stderr)
        return 3
    for scene in scenes:
        scene.placed = getattr(args, "placement", "inferred") == "dataset"
    if not scenes:
        print(f"glados eval: no scene folders (with view_a and view_b, or view_0, view_1, ...) under "
              f"{args.scenes_dir}", file=sys.stderr)
        return 3  # bad input
    cfg = load_config(args.preset, args.config, args.set, args.prior)
    md_path = _report_path(Path(args.output))
    out = md_path.parent
    # the eval's own sessions stay beside the report unless --sessions puts them elsewhere
    store = SessionStore((Path(args.sessions) if args.sessions else out / f"{md_path.stem}-sessions").resolve())
    results = []
    commit = git_commit()  # the code the numbers come from, before anyone edits it mid-run
    t0 = time.perf_counter()
    workers = make_workers(getattr(args, "workers", None))
    try:
        results = workers.map(_evaluate_one, [(args.layouts_only, scene, store, cfg, args.seed or 0) for scene in scenes])
    finally:
        workers.close()
    wall = time.perf_counter() - t0
    header = {"title": Path(args.scenes_dir).name, "date": datetime.date.today().isoformat(),
              "command": "glados " + " ".join(sys.argv[1:]), "preset": args.preset, "machine": machine_description(),
              "commit": commit, "wall time": f"{wall / 60:.1f} min for {len(scenes)} scenes",
              "intrinsics": "dropped (--no-intrinsics): every focal estimated from the photos, else the focal guess"
              if args.no_intrinsics else "from scene.json where given (views whose K is unknown use the focal guess)",
              "placement": "the dataset's poses, as an author's --camera-poses" if getattr(args, "placement", None)
              == "dataset" else "inferred by the program (layout hypotheses, the pairs' geometry)"}
    pictures = set(args.pictures_for.split(",")) if args.pictures_for is not None else None
    if pictures is not None:
        header["pictures"] = f"contact sheets and videos only for {', '.join(sorted(pictures)) or 'no scene'} (licences)"
    if args.layouts_only:
        md = write_layout_report(results, md_path, header)
    else:
        md = write_report(results, md_path, header=header, video=not args.no_video, pictures_for=pictures)
    print(f"wrote {md} and {md.with_suffix('.json')} ({wall / 60:.1f} min)")
    return 0
