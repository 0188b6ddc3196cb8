"""Errors: every failed request raises a :class:`PendulabError` carrying the server's
RFC 9457 problem document (``application/problem+json``).

The subclass follows the HTTP status, so a script can catch what it can handle::

    try:
        lab.sessions.create(params={"m1": -1})
    except pendulab.Invalid as e:
        print(e.fields)          # {'params.m1': 'must satisfy 0 < value <= 1000'}
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import httpx

from .types import Problem

__all__ = [
    "FieldError",
    "PendulabError",
    "Invalid",
    "Unauthorized",
    "Forbidden",
    "NotFound",
    "Conflict",
    "ConnectionFailed",
    "StreamError",
    "Timeout",
]


@dataclass(frozen=True)
class FieldError:
    """One broken rule of a request body: the dotted field path and what it must be."""

    field: str
    message: str


class PendulabError(Exception):
    """A request the server refused or could not carry out.

    ``status`` is the HTTP status (``None`` when no response came back), ``title`` the
    kind of problem, ``detail`` what went wrong this time, ``errors`` each broken rule
    naming its field, ``state`` the session's state for conflicts, ``problem`` the whole
    problem document as the server sent it.
    """

    def __init__(
        self,
        message: str,
        *,
        status: int | None = None,
        title: str = "",
        detail: str = "",
        errors: list[FieldError] | None = None,
        state: str | None = None,
        problem: dict[str, Any] | None = None,
        method: str = "",
        url: str = "",
    ) -> None:
        super().__init__(message)
        self.status = status
        self.title = title
        self.detail = detail
        self.errors: list[FieldError] = errors or []
        self.state = state
        self.problem: dict[str, Any] = problem or {}
        self.method = method
        self.url = url

    @property
    def fields(self) -> dict[str, str]:
        """The broken rules as ``{field: message}`` (empty unless a validation problem)."""
        return {e.field: e.message for e in self.errors}


class Invalid(PendulabError):
    """400 or 422: a malformed or invalid request; ``errors`` names each field."""


class Unauthorized(PendulabError):
    """401: no token, or a bad, expired or revoked one."""


class Forbidden(PendulabError):
    """403: the token's role is too low, the session is another operator's, or a foreign Origin."""


class NotFound(PendulabError):
    """404: no such session, run, preset, device or route."""


class Conflict(PendulabError):
    """409: not possible in the current state (``state`` says which)."""


class ConnectionFailed(PendulabError):
    """The server could not be reached, or the connection broke (no HTTP status)."""


class StreamError(PendulabError):
    """A telemetry stream (WebSocket or zenoh) failed or was refused."""


class Timeout(PendulabError):
    """Waiting for something (a run's end, a message) took longer than allowed."""


_BY_STATUS: dict[int, type[PendulabError]] = {
    400: Invalid,
    401: Unauthorized,
    403: Forbidden,
    404: NotFound,
    409: Conflict,
    422: Invalid,
}


def error_class(status: int) -> type[PendulabError]:
    """The exception class for an HTTP status (the base class for unmapped ones)."""
    return _BY_STATUS.get(status, PendulabError)


def from_response(resp: httpx.Response) -> PendulabError:
    """The exception for a non-2xx response, from its problem document when it has one."""
    method = resp.request.method if resp.request is not None else ""
    url = str(resp.request.url) if resp.request is not None else ""
    problem: dict[str, Any] = {}
    try:
        body = resp.json()
        if isinstance(body, dict):
            problem = body
    except ValueError:
        pass
    p: Problem = problem  # type: ignore[assignment]
    title = str(p.get("title") or resp.reason_phrase)
    detail = str(p.get("detail") or resp.text.strip()[:500])
    errors = [
        FieldError(field=str(e.get("field", "")), message=str(e.get("message", "")))
        for e in p.get("errors") or []
        if isinstance(e, dict)
    ]
    state = p.get("state")
    message = f"{method} {url}: {resp.status_code} {title}: {detail}"
    return error_class(resp.status_code)(
        message,
        status=resp.status_code,
        title=title,
        detail=detail,
        errors=errors,
        state=str(state) if state is not None else None,
        problem=problem,
        method=method,
        url=url,
    )
