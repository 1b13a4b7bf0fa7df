"""`glados bench` plumbing: tables appended with date, machine and commit; the measurers measure."""

from __future__ import annotations

import re

import numpy as np

from glados.eval.bench import Table, append_to_benchmarks
from glados.eval.bench_pipeline import RssSampler, run_fit


def test_tables_are_appended_newest_last_with_machine_and_commit(tmp_path):
    path = tmp_path / "docs" / "benchmarks.md"
    append_to_benchmarks(path, Table("first", ["a", "b"], [["1", "2"]], ["a note"]), "glados bench x")
    append_to_benchmarks(path, Table("second", ["c"], [["3"]], []), "glados bench y")
    text = path.read_text()
    assert text.startswith("# GLADOS benchmarks")
    assert text.index("## first") < text.index("## second")
    assert "| 1 | 2 |" in text and "a note" in text and "`glados bench y`" in text
    assert len(re.findall(r"- machine: .*cores", text)) == 2
    assert len(re.findall(r"- commit: \S+", text)) == 2
    assert re.search(r"## first — \d{4}-\d\d-\d\d \d\d:\d\d", text)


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
