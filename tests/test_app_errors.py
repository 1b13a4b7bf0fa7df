"""app/errors.py: what a visitor is told of a refusal (no server paths), and the captured camera
a client sends checked before it is used. Plain functions: no server."""

import json

import numpy as np
import pytest

from app.errors import BadRequest, camera_from_json, refusal, visitor_message, whole_number, without_paths
from glados.sessions.store import InvalidSessionId, SessionStore, UnknownSession

GOOD = {"K": [[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]], "world_to_cam": np.eye(4).tolist(), "width": 64, "height": 48}


@pytest.mark.parametrize("text, gone", [
    ("no session X under /tmp/pytest-of-u/sessions", "/tmp"),
    ("cannot read '/srv/glados/sessions/abc/inputs/a.png': truncated", "/srv"),
    ("see ~/glados/log.txt", "~/glados"),
])
def test_without_paths_removes_absolute_paths(text, gone):
    out = without_paths(text)
    assert gone not in out and "on the server" in out, out


@pytest.mark.parametrize("text", ["1/2 of the frame", "50 km/h", "see https://example.org/a/b", "3/4 done"])
def test_without_paths_keeps_what_is_not_a_path(text):
    assert without_paths(text) == text


def test_camera_from_json_reads_what_capture_view_writes():
    cam = camera_from_json(json.dumps(GOOD))
    assert (cam.width, cam.height) == (64, 48) and np.allclose(cam.K, GOOD["K"])


@pytest.mark.parametrize("bad", [
    '{"K": 1}', "{}", "not json", None, "[1, 2]",
    json.dumps({**GOOD, "K": [[1, 2], [3, 4]]}),
    json.dumps({**GOOD, "K": [[-1.0, 0, 0], [0, 1, 0], [0, 0, 1]]}),
    json.dumps({**GOOD, "K": "abc"}),
    json.dumps({**GOOD, "width": 10 ** 9}),
    json.dumps({**GOOD, "height": 0}),
    json.dumps({**GOOD, "width": True}),
    json.dumps({**GOOD, "width": 12.5}),
    json.dumps({**GOOD, "world_to_cam": (2 * np.eye(4)).tolist()}),
])
def test_camera_from_json_refuses_made_up_cameras_saying_what_to_do(bad):
    with pytest.raises(BadRequest) as err:
        camera_from_json(bad)
    said = visitor_message(err.value)
    assert "camera" in said and "Capture view" in said, said
    assert said[0].isupper()


def test_whole_number():
    assert whole_number("3", "the link") == 3 and whole_number(2.0, "the link") == 2
    for bad in ("x", 1.5, None, True, float("nan"), float("inf")):
        with pytest.raises(BadRequest, match="the link must be a whole number"):
            whole_number(bad, "the link")


def test_session_refusals_name_the_id_not_the_folder(tmp_path):
    store = SessionStore(tmp_path / "sessions")
    with pytest.raises(UnknownSession) as err:
        store.open("A" * 22)
    assert str(tmp_path) in str(err.value)  # the command line is told where it looked
    said = visitor_message(err.value)
    assert "A" * 22 in said and str(tmp_path) not in said and "/tmp" not in said
    assert "start a new session" in said
    with pytest.raises(InvalidSessionId) as err:
        store.open("../../etc/passwd")
    assert "Check the session id" in visitor_message(err.value)


def test_an_unexpected_error_is_one_line_without_paths():
    said = refusal(FileNotFoundError(2, "No such file or directory", "/srv/glados/x.png")).message
    assert "/srv" not in said and "FileNotFoundError" in said and "Try again" in said
    said = refusal(KeyError("K")).message
    assert said != "'K'" and "Try again" in said


def test_a_message_that_starts_with_a_file_name_keeps_its_case():
    from glados.io.images import ImageInputError

    from app.errors import BadRequest, visitor_message

    assert visitor_message(ImageInputError("/srv/up/broken.png", "is truncated or corrupt")).startswith("broken.png: is")
    assert visitor_message(BadRequest("the link must be a whole number")).startswith("The link must")
