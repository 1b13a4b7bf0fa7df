"""What sessions are named and what they report: ids, stage statuses, the errors."""

from __future__ import annotations

import re
import secrets
from typing import Any

__all__ = ["SessionError", "SessionBusyError", "SessionFull", "InvalidSessionId", "UnknownSession", "StageStatus",
           "new_session_id", "validate_session_id", "ID_RE", "BUILD_REQUEST"]

ID_RE = re.compile(r"^[A-Za-z0-9_-]{22}$")
# in a session's folder while the app has a build of it waiting or running (see glados.sessions.store)
BUILD_REQUEST = "build-requested"


class StageStatus:
    PENDING = "pending"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    STALE = "stale"


class SessionError(RuntimeError):
    pass


class InvalidSessionId(SessionError, ValueError):
    pass


class UnknownSession(SessionError):
    """A well-formed id that names no session in the store. The message names the store's folder
    (for the command line); ``session_id`` is the id alone, for messages to visitors."""

    def __init__(self, session_id: str, where: str):
        self.session_id, self.where = session_id, where
        super().__init__(f"no session {session_id} under {where}")

    def __reduce__(self):  # (pickled with both arguments: builds on other workers raise it too)
        return type(self), (self.session_id, self.where)


class SessionBusyError(SessionError):
    pass


class SessionFull(SessionError):
    """The session's folder is over the server's bound for one session."""


def new_session_id() -> str:
    """22 URL-safe characters, 128 bits, never starting with "-" (a command line would read
    ``glados session show -7MB…`` as an option)."""
    while True:
        token = secrets.token_urlsafe(16)
        if not token.startswith("-"):
            return token


def validate_session_id(session_id: Any) -> str:
    """Refuse anything that is not a token of our own form, before touching the disk."""
    if not isinstance(session_id, str) or not ID_RE.fullmatch(session_id):
        shown = repr(session_id) if len(repr(session_id)) < 60 else repr(session_id)[:57] + "...'"
        raise InvalidSessionId(f"invalid session id {shown}: ids are 22 characters of A-Z a-z 0-9 _ -")
    return session_id
