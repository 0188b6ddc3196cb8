"""Every HTTP operation the client uses, in one table.

The client is written by hand and checked against the served OpenAPI document:
``tests/test_openapi.py`` walks :data:`OPERATIONS` and asserts, for each, that the path
and method exist, that the request media type and every query parameter the client
sends are documented, that the success status and media type are the documented ones,
and that the fields the client reads (:mod:`pendulab.types`) are in the response schema.
Requests go through :meth:`pendulab.client.Lab._call`, which takes only an :class:`Op`
of this table, so an operation cannot be used without being checked.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import types as t


@dataclass(frozen=True)
class Op:
    """One HTTP operation as the client calls it."""

    method: str
    #: The path template, as in the OpenAPI document (``{id}`` placeholders).
    path: str
    #: The status of success.
    status: int
    #: The success body's ``TypedDict`` (named after its component schema), or ``None``
    #: for no JSON body; ``"Analysis"`` names a schema read by a dataclass.
    reads: type | str | None = None
    #: The request body's media type, when the client sends one.
    body: str | None = None
    #: Query parameters the client may send.
    query: tuple[str, ...] = ()
    #: The success media types the client accepts (the first is asked for by default).
    media: tuple[str, ...] = ("application/json",)


S = "/api/v1/sessions/{id}"
JSON = "application/json"

OPERATIONS: dict[str, Op] = {
    "healthz": Op("GET", "/healthz", 200, t.Health),
    "openapi": Op("GET", "/api/v1/openapi.json", 200, None),
    "whoami": Op("GET", "/api/v1/whoami", 200, t.WhoAmI),
    "create_token": Op("POST", "/api/v1/tokens", 201, t.CreatedToken, body=JSON),
    "list_tokens": Op("GET", "/api/v1/tokens", 200, t.TokenList),
    "revoke_token": Op("DELETE", "/api/v1/tokens/{id}", 204, None, media=()),
    "list_presets": Op("GET", "/api/v1/presets", 200, t.PresetList),
    "get_preset": Op("GET", "/api/v1/presets/{name}", 200, t.Preset),
    "create_session": Op("POST", "/api/v1/sessions", 201, t.SessionInfo, body=JSON),
    "list_sessions": Op("GET", "/api/v1/sessions", 200, t.SessionList),
    "get_session": Op("GET", S, 200, t.SessionInfo),
    "patch_session": Op("PATCH", S, 200, t.SessionInfo, body="application/merge-patch+json"),
    "delete_session": Op("DELETE", S, 204, None, media=()),
    "start_session": Op("POST", S + "/start", 200, t.SessionInfo),
    "pause_session": Op("POST", S + "/pause", 200, t.SessionInfo),
    "resume_session": Op("POST", S + "/resume", 200, t.SessionInfo),
    "stop_session": Op("POST", S + "/stop", 200, t.SessionInfo),
    "estop_session": Op("POST", S + "/estop", 200, t.SessionInfo),
    "reset_session": Op("POST", S + "/reset", 200, t.SessionInfo),
    "session_state": Op("GET", S + "/state", 200, t.SessionFrame),
    "session_stats": Op("GET", S + "/stats", 200, t.SessionStats),
    "session_analysis": Op("GET", S + "/analysis", 200, "Analysis"),
    "analysis": Op("POST", "/api/v1/analysis", 200, "Analysis", body=JSON),
    "simulate": Op("POST", "/api/v1/runs/simulate", 201, t.SimulateResponse, body=JSON),
    "list_runs": Op("GET", "/api/v1/runs", 200, t.RunList, query=("session", "limit", "offset")),
    "get_run": Op("GET", "/api/v1/runs/{id}", 200, t.RunInfo),
    "run_samples": Op(
        "GET",
        "/api/v1/runs/{id}/samples",
        200,
        t.Sample,
        query=("format",),
        media=("application/json", "text/csv", "application/x-mcap"),
    ),
    # A WebSocket upgrade (101); see pendulab.stream for the messages.
    "session_stream": Op(
        "GET",
        S + "/stream",
        101,
        None,
        query=("batch_hz", "decimation", "fields", "queue", "observations"),
        media=(),
    ),
}

#: The export formats of ``…/samples`` and their media types.
EXPORT_MEDIA: dict[str, str] = {
    "json": "application/json",
    "csv": "text/csv",
    "mcap": "application/x-mcap",
}
