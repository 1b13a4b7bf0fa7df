"""`glados bench` plumbing: one current section per benchmark, rewritten only with --record; the
measurers measure."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from glados.eval.bench import BENCHMARKS_INTRO, Table, record_benchmark, split_sections
from glados.eval.bench_pipeline import RssSampler, run_fit

REPO_BENCHMARKS = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"


def test_a_record_rewrites_its_benchmarks_one_section_and_keeps_the_others(tmp_path):
    path = tmp_path / "docs" / "benchmarks.md"
    record_benchmark(path, "render", Table("render: first", ["a", "b"], [["1", "2"]], ["a note"]), "glados bench render")
    record_benchmark(path, "fit", Table("fit: steps", ["c"], [["3"]], ["fit's note"]), "glados bench fit")
    fit_before = dict(split_sections(path.read_text())[1])["fit"]
    record_benchmark(path, "render", Table("render: second", ["a", "b"], [["5", "6"]], []),
                     "glados bench render --reps 2")
    text = path.read_text()
    assert text.startswith(BENCHMARKS_INTRO.strip())
    preamble, sections = split_sections(text)
    assert [k for k, _ in sections] == ["render", "fit"]  # one each, in place
    render = dict(sections)["render"]
    assert "| 5 | 6 |" in render and "Second" in render and "`glados bench render --reps 2`" in render
    assert "| 1 | 2 |" not in text and "a note" not in text  # the first table is gone (git keeps history)
    assert re.search(r"- machine: .*cores", render) and re.search(r"- commit: \S+", render)
    assert re.search(r"- date: \d{4}-\d\d-\d\d \d\d:\d\d", render)
    assert dict(sections)["fit"] == fit_before  # another benchmark's section untouched


def test_a_record_folds_an_appended_files_sections_of_that_benchmark_into_one(tmp_path):
    path = tmp_path / "benchmarks.md"
    path.write_text("# GLADOS benchmarks\n\nAppended; newest last.\n\n"
                    "## e2e: photos to scene.ply — 2026-12-01 10:00\n\n| wall s |\n|---|\n| 300 |\n\n"
                    "## app: first page — 2026-12-01 11:00\n\n| s |\n|---|\n| 4 |\n\n"
                    "## e2e: photos to scene.ply — 2026-12-02 10:00\n\n| wall s |\n|---|\n| 200 |\n")
    record_benchmark(path, "e2e", Table("e2e: photos to scene.ply", ["wall s"], [["100"]], []), "glados bench e2e",
                     machine="m", commit="abc1234", date="2026-12-03 10:00")
    preamble, sections = split_sections(path.read_text())
    assert preamble.startswith("# GLADOS benchmarks")
    assert [k for k, _ in sections] == ["e2e", "app"]
    assert "| 100 |" in sections[0][1] and "| 300 |" not in path.read_text() and "| 200 |" not in path.read_text()
    assert "| 4 |" in sections[1][1]


def test_the_checked_in_file_holds_one_section_per_benchmark():
    from glados.cli import BENCHMARKS

    keys = [k for k, _ in split_sections(REPO_BENCHMARKS.read_text())[1]]
    assert len(keys) == len(set(keys)) and set(keys) <= set(BENCHMARKS), keys
    for _, text in split_sections(REPO_BENCHMARKS.read_text())[1]:
        assert all(f"- {field}: " in text for field in ("command", "machine", "commit", "date")), text[:80]


def _cheap_table(monkeypatch):
    from glados.eval import bench_command

    calls = []

    def table(args):
        calls.append(args.what)
        return Table(f"{args.what}: canned", ["x"], [[str(len(calls))]], ["a canned note"])

    monkeypatch.setattr(bench_command, "_table", table)
    return calls


def test_bench_without_record_prints_and_writes_nothing(tmp_path, monkeypatch, capsys):
    from glados.cli import main

    calls = _cheap_table(monkeypatch)
    monkeypatch.chdir(tmp_path)
    before = REPO_BENCHMARKS.read_bytes()
    assert main(["bench", "render", "--reps", "1"]) == 0
    assert calls == ["render"]
    assert "| 1 |" in capsys.readouterr().out  # the table is printed
    assert list(tmp_path.iterdir()) == []  # no docs/benchmarks.md made where it ran
    assert REPO_BENCHMARKS.read_bytes() == before  # nor the checkout's touched
    assert main(["bench", "render", "--no-record"]) == 0  # (deprecated; still accepted)
    assert "not needed" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_bench_record_writes_its_section_with_the_command_that_measured_it(tmp_path, monkeypatch):
    from glados.cli import main

    _cheap_table(monkeypatch)
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "fit", "--record"]) == 0  # the default place, relative to where it runs
    assert main(["bench", "render", "--reps", "2", "--record", "other.md"]) == 0
    assert main(["bench", "render", "--record=other.md"]) == 0
    default = dict(split_sections((tmp_path / "docs" / "benchmarks.md").read_text())[1])
    assert list(default) == ["fit"] and "- command: `glados bench fit`" in default["fit"]
    other = dict(split_sections((tmp_path / "other.md").read_text())[1])
    assert list(other) == ["render"] and "| 3 |" in other["render"]  # the second render run's table
    assert "- command: `glados bench render`" in other["render"]


def test_rss_sampler_sees_an_allocation():
    with RssSampler(period=0.005) as idle:
        pass
    with RssSampler(period=0.005) as busy:
        block = np.ones(300 * 2**20 // 8)  # 300 MiB, touched
        block.sum()
        del block
    assert busy.peak - idle.peak > 200 * 2**20


def test_fit_bench_reports_each_size_and_resolution():
    table = run_fit(sizes=(2_000,), resolutions=(32, 48), steps=3)
    assert [r[:2] for r in table.rows] == [["2k", "32²"], ["2k", "48²"]]
    for row in table.rows:
        steps_per_s, ms = float(row[2]), float(row[3])
        assert steps_per_s > 0 and abs(1000 / steps_per_s - ms) <= 0.02 * ms + 1


def test_app_startup_is_timed_to_a_page_that_answers(tmp_path):
    from glados.eval.bench_app import time_to_first_page

    seconds = time_to_first_page(tmp_path / "sessions")
    assert 0 < seconds < 120
    assert (tmp_path / "sessions").is_dir()  # the app really started on that folder


def test_the_load_bench_reads_queue_waits_and_listening_ports():
    import socket

    from glados.eval.bench_load import _listening, queue_wait

    updates = [(10.0, "s — waiting in the queue: 2 ahead"), (12.5, "s — 1 ahead"), (14.0, "s — building: coarse"),
               (20.0, "s — refine: done")]
    assert queue_wait(updates) == 4.0
    assert queue_wait([(1.0, "waiting in the queue")]) is None and queue_wait([]) is None
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        assert _listening(range(port, port + 1)) == 0
        s.listen()
        assert _listening(range(port, port + 1)) == 1
