"""Worker settings (``--workers``) read or refused with a reason, without Ray installed."""

import sys

import pytest

from glados.workers import EmbeddedWorkers, WorkersError, make_workers, parse_workers


def test_worker_settings_are_read_or_refused_with_a_reason():
    assert parse_workers(None).kind == "embedded" and parse_workers("embedded").kind == "embedded"
    assert parse_workers("ray").kind == "ray" and parse_workers("ray").address is None
    assert parse_workers("ray://head:10001").address == "ray://head:10001"
    assert parse_workers("ray:10.0.0.2:6379").address == "10.0.0.2:6379"
    for bad in ("rya", "ray:", "ray://", "threads"):
        with pytest.raises(WorkersError, match="use embedded, ray"):
            parse_workers(bad)
    assert isinstance(make_workers("embedded"), EmbeddedWorkers)


def test_ray_workers_without_ray_say_how_to_get_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails, as where the extra is not installed
    with pytest.raises(WorkersError, match=r"pip install 'glados\[ray\]'"):
        make_workers("ray")


def test_the_app_refuses_to_start_on_workers_it_cannot_use(monkeypatch, tmp_path, capsys):
    from app.main import main

    monkeypatch.setitem(sys.modules, "ray", None)
    assert main(["--sessions", str(tmp_path), "--workers", "ray"]) == 3
    assert "pip install 'glados[ray]'" in capsys.readouterr().err
