"""Issue 42: the photos' names and the author's annotations, kept in the session for its tour
page, and what the command line says of bad ones."""

from __future__ import annotations

import json

import numpy as np
import pytest

from glados.sessions.publishing import add_annotation, annotations, photo_names, remove_annotation, set_photo_names
from glados.sessions.store import SessionError, SessionStore
from glados.settings.config import preset

from helpers.images import write_pair


@pytest.fixture
def session(tmp_path):
    a, b = write_pair(tmp_path, 96, 72, seed=5)
    return SessionStore(tmp_path / "sessions").create([a, b], preset("test"), seed=0)


def test_names_default_to_the_files_and_keep_what_the_author_gave(session):
    files = [session.manifest["inputs"][k]["original_name"].rsplit(".", 1)[0] for k in session.photo_keys]
    assert photo_names(session) == files
    with session.locked():
        assert set_photo_names(session, ["  Living   room ", "Kitchen"]) == ["Living room", "Kitchen"]
    reopened = SessionStore(session.path.parent).open(session.id)
    assert photo_names(reopened) == ["Living room", "Kitchen"]
    assert all(reopened.status(s) == "pending" for s in reopened.manifest["stages"])  # no stage touched


@pytest.mark.parametrize("names, said", [(["Only one"], "2 photos"), (["Hall", ""], "empty"),
                                         (["Hall", "x" * 81], "80")])
def test_bad_names_say_what_is_wrong(session, names, said):
    with session.locked(), pytest.raises(SessionError, match=said):
        set_photo_names(session, names)


def test_annotations_are_kept_in_order_and_bad_points_refused(session):
    with session.locked():
        add_annotation(session, "South-facing window", (1.0, -0.5, 3.0), note="morning sun")
        add_annotation(session, "New oven", [0, 0, 2])
        for bad in ((1, 2), (1, 2, float("nan")), "here"):
            with pytest.raises(SessionError, match="three"):
                add_annotation(session, "x", bad)
        with pytest.raises(SessionError, match="empty"):
            add_annotation(session, "   ", (0, 0, 1))
        remove_annotation(session, 0)
        with pytest.raises(SessionError, match="no annotation 5"):
            remove_annotation(session, 5)
    items = annotations(SessionStore(session.path.parent).open(session.id))
    assert [(a.label, a.position) for a in items] == [("New oven", (0.0, 0.0, 2.0))]
    with pytest.raises(SessionError, match="lock"):
        add_annotation(session, "no lock", (0, 0, 1))


def test_the_command_line_refuses_a_wrong_number_of_names_before_any_work(tmp_path, capsys):
    from glados.cli import main

    a, b = write_pair(tmp_path, 96, 72, seed=6)
    code = main(["--sessions", str(tmp_path / "s"), "run", str(a), str(b), "--preset", "test", "--names", "Hall"])
    err = capsys.readouterr().err
    assert code == 1 and "give 2 names" in err and "Traceback" not in err, err
    assert not (tmp_path / "s").exists() or not any((tmp_path / "s").iterdir())  # no session made


def test_export_records_names_and_annotations_and_refuses_a_bad_one(session, tmp_path, capsys):
    from glados.cli import main

    root = str(session.path.parent)
    code = main(["--sessions", root, "export", session.id, "-o", str(tmp_path / "o"), "--annotation", "Oven@1,2"])
    err = capsys.readouterr().err
    assert code == 1 and "LABEL@X,Y,Z" in err, err
    manifest = json.loads((session.path / "manifest.json").read_text())
    assert "annotations" not in manifest.get("tour_page", {})  # nothing half-recorded


def test_a_click_ray_meets_the_nearest_opaque_splat_and_the_background_nothing():
    import torch

    from app.viewer_data import point_on_ray
    from glados.splats import Gaussians

    means = torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [1.0, 0.0, 1.5]])
    g = Gaussians.from_params(means, torch.full((4, 3), 0.02), torch.rand(4, 3),
                              torch.tensor([0.9, 0.9, 0.05, 0.9]))  # the nearest on the ray is all but clear
    hit = point_on_ray(g, (0, 0, 0), (0, 0, 2))
    assert np.allclose(hit, [0, 0, 2.0])
    assert np.allclose(point_on_ray(g, (0.0, 0, 0), (1.0, 0, 1.5)), [1.0, 0, 1.5])
    assert point_on_ray(g, (0, 0, 0), (0, 1, 0)) is None  # up: nothing there
