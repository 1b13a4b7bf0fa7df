"""What a visitor is told when the app refuses a request, from the page or through its named API
endpoints: what was wrong and what to do, in words, naming no path of the server's.

``guarded`` wraps an event handler: a ``gr.Error`` passes (its message cleaned of paths), a refusal
the app knows (a session's, a photo's, the queue's, a malformed value's) becomes a ``gr.Error``
with its message, and anything else is logged here, traceback and all, and answered with one
line. The parsers below turn what a client sends into values or into such a refusal.
"""

from __future__ import annotations

import functools
import inspect
import json
import logging
import math
import re
from typing import Any, Callable

import gradio as gr
import numpy as np

from glados.camera import Camera
from glados.settings.config import ConfigError
from glados.io.images import ImageInputError
from glados.sessions.store import InvalidSessionId, SessionError, UnknownSession

from .jobs import QueueFull

__all__ = ["BadRequest", "guarded", "refusal", "visitor_message", "without_paths", "camera_from_json", "whole_number",
           "path_position", "START_NEW", "MAX_CAMERA_SIDE"]

log = logging.getLogger(__name__)

START_NEW = "start a new session: upload two photos, or use the example"
CAPTURE_AGAIN = "press Capture view, paint over the holes, then Fill"
MAX_CAMERA_SIDE = 4096  # pixels a side of a view to fill (Capture view gives 512)
# an absolute path (/a/b, ~/a): not after a word character, a dot or a slash (1/2, km/h, http://)
_PATH = re.compile(r"(?<![\w.:/~-])~?(?:/[^\s'\"`/,;:()\[\]{}<>|]+)+/?")


class BadRequest(ValueError):
    """A value an endpoint cannot use; the message says which, and what it takes."""


def without_paths(text: str) -> str:
    """``text`` with every absolute path in it replaced by a word (a visitor has no use for the
    server's folders, and should not learn them)."""
    return _PATH.sub("(a place on the server)", text)


def _sentence(text: str) -> str:
    """``text`` starting with a capital, unless it starts with a file's name (``broken.png: ...``),
    which stays as the visitor wrote it."""
    text = text.strip()
    first = text.split(maxsplit=1)[0] if text else ""
    if not text or "." in first.rstrip(".:,;") or "/" in first:
        return text
    return text[:1].upper() + text[1:]


def visitor_message(exc: BaseException) -> str | None:
    """What to tell a visitor of ``exc``; None for an error the app does not expect."""
    if isinstance(exc, gr.Error):
        return without_paths(str(exc.message))
    if isinstance(exc, UnknownSession):
        return (f"There is no session {exc.session_id} on this server: the id may be mistyped, or the session "
                f"was removed after a while unused. Check the id, or {START_NEW}.")
    if isinstance(exc, InvalidSessionId):
        return (f"{_sentence(str(exc))}. Check the session id (a session's link carries it after ?session=), "
                f"or {START_NEW}.")
    if isinstance(exc, (SessionError, ImageInputError, ConfigError, QueueFull, BadRequest)):
        return without_paths(_sentence(str(exc)))
    return None


def refusal(exc: BaseException) -> gr.Error:
    """``exc`` as the ``gr.Error`` a visitor sees (an unexpected one is logged here first)."""
    if isinstance(exc, gr.Error):
        exc.message = visitor_message(exc)
        return exc
    message = visitor_message(exc)
    if message is None:
        log.error("unexpected error answering a request", exc_info=exc)
        what = without_paths(str(exc)).strip() or "no message"
        message = (f"The server could not do that ({type(exc).__name__}: {what}). Try again; if it fails again, "
                   f"{START_NEW}.")
    return gr.Error(message, print_exception=False)


def guarded(fn: Callable) -> Callable:
    """``fn`` (a handler, or a generator of updates), its errors answered as ``refusal`` says.
    Gradio reads the same signature and type hints (``gr.Request``, ``gr.SelectData``) from it."""
    if inspect.isgeneratorfunction(fn):
        @functools.wraps(fn)
        def updates(*args, **kwargs):
            try:
                yield from fn(*args, **kwargs)
            except Exception as exc:
                raise refusal(exc) from None
        return updates

    @functools.wraps(fn)
    def call(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:
            raise refusal(exc) from None
    return call


def whole_number(value: Any, what: str) -> int:
    """``value`` as an int (a whole float or a numeral too); BadRequest naming ``what`` otherwise."""
    try:
        number = float(value) if not isinstance(value, bool) else math.nan
    except (TypeError, ValueError):
        number = math.nan
    if not (math.isfinite(number) and number.is_integer()):
        raise BadRequest(f"{what} must be a whole number, got {_shown(value)}")
    return int(number)


def path_position(value: Any) -> float:
    """Where on the path a capture looks from: a finite number (below 0: the viewer's camera)."""
    try:
        number = float(value) if not isinstance(value, bool) else math.nan
    except (TypeError, ValueError):
        number = math.nan
    if not math.isfinite(number):
        raise BadRequest(f"the path position must be a number from 0 (the first photo) to 1 (the last), or -1 for "
                         f"the viewer's camera; got {_shown(value)}")
    return number


def camera_from_json(text: Any) -> Camera:
    """The camera of a capture, as ``capture_view`` wrote it (``Camera.to_dict`` in JSON), checked
    before anything is sized by it."""
    try:
        d = json.loads(text)
    except (TypeError, ValueError):
        raise BadRequest(f"the captured camera is not JSON: {CAPTURE_AGAIN}") from None
    if not isinstance(d, dict) or not {"K", "world_to_cam", "width", "height"} <= set(d):
        raise BadRequest("the captured camera must be a JSON object with K (3 x 3), world_to_cam (4 x 4), width and "
                         f"height, as Capture view gives it: {CAPTURE_AGAIN}")
    try:
        K, pose = np.asarray(d["K"], dtype=float), np.asarray(d["world_to_cam"], dtype=float)
    except (TypeError, ValueError):
        K = pose = np.zeros(0)
    if K.shape != (3, 3) or pose.shape != (4, 4) or not (np.isfinite(K).all() and np.isfinite(pose).all()) \
            or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise BadRequest("the captured camera's K must be a 3 x 3 matrix with positive focal lengths and its "
                         f"world_to_cam a 4 x 4 matrix, of finite numbers: {CAPTURE_AGAIN}")
    size = []
    for key in ("width", "height"):
        try:
            n = whole_number(d[key], f"the captured camera's {key}")
        except BadRequest:
            n = 0
        if not 1 <= n <= MAX_CAMERA_SIDE:
            raise BadRequest(f"the captured camera's width and height must be whole numbers of pixels from 1 to "
                             f"{MAX_CAMERA_SIDE}, got {_shown(d['width'])} x {_shown(d['height'])}: {CAPTURE_AGAIN}")
        size.append(n)
    try:
        return Camera(K, pose, *size)
    except ValueError as exc:
        raise BadRequest(f"the captured camera cannot be used ({without_paths(str(exc))}): {CAPTURE_AGAIN}") from None


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
