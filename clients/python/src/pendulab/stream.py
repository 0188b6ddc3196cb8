"""A session's live telemetry over its WebSocket (``GET /api/v1/sessions/{id}/stream``).

The server first answers ``subscribed`` (the options in force, kept in
:attr:`Stream.subscribed`), then sends ``frames``, ``event`` and ``dropped`` messages
(and ``observation`` ones with ``observations=True``, for an external controller). The
token travels in the upgrade request's ``Authorization`` header, as on every HTTP
request: a Python client can set headers, so it never needs the browsers' first-message
``auth``. ``seq`` counts one subscription's messages without gaps; a ``dropped`` notice
says how many a slow reader lost.

::

    with session.stream(batch_hz=50, fields="x,u") as s:
        for msg in s:
            if msg["type"] == "frames":
                ...
"""

from __future__ import annotations

import contextlib
import json
import socket
import ssl
import urllib.parse
from collections.abc import Iterator
from typing import Any, Protocol, cast

from websockets.exceptions import ConnectionClosed, ConnectionClosedOK, InvalidStatus, InvalidURI
from websockets.sync.client import ClientConnection, connect

from . import errors
from .api import OPERATIONS
from .types import EstopMsg, FramesMsg, SetReferenceMsg, StreamMsg, SubscribedMsg, SubscribeMsg, TorqueMsg

class Endpoint(Protocol):
    """Where a stream connects and with which token: a :class:`pendulab.Lab`, or anything
    with the same two attributes."""

    url: str
    token: str | None
    #: The TLS context for ``wss://`` (the lab's CA), or ``None`` for the system's.
    _ssl: ssl.SSLContext | None

__all__ = ["Stream", "frames_until_end"]

#: The close code the server sends for a missing or bad token (policy violation).
CLOSE_UNAUTHORIZED = 1008
#: Largest message accepted from the server (a 1 kHz batch of every field is ~40 KB).
MAX_MESSAGE = 16 * 1024 * 1024


def _ws_url(base: str, path: str, query: dict[str, str]) -> str:
    u = urllib.parse.urlsplit(base)
    scheme = {"http": "ws", "https": "wss"}[u.scheme]
    prefix = u.path.rstrip("/")
    return urllib.parse.urlunsplit((scheme, u.netloc, prefix + path, urllib.parse.urlencode(query), ""))


def _refused(e: InvalidStatus, url: str) -> errors.PendulabError:
    """The error for an upgrade the server answered with an HTTP status (its problem body)."""
    r = e.response
    problem: dict[str, Any] = {}
    with contextlib.suppress(ValueError):
        problem = json.loads(r.body or b"{}")
    title = str(problem.get("title") or r.reason_phrase)
    detail = str(problem.get("detail") or (r.body or b"").decode(errors="replace")[:500])
    fe = [
        errors.FieldError(str(x.get("field", "")), str(x.get("message", "")))
        for x in problem.get("errors") or []
    ]
    return errors.error_class(r.status_code)(
        f"GET {url}: {r.status_code} {title}: {detail}",
        status=r.status_code,
        title=title,
        detail=detail,
        errors=fe,
        problem=problem,
        method="GET",
        url=url,
    )


class Stream:
    """One subscription to a session's stream: iterate it, or :meth:`recv` with a timeout.

    Options (each optional, the server's defaults otherwise): ``batch_hz`` messages per
    second (0.1–1000, default 50), ``decimation`` (every Nth sample), ``fields``
    (``"x,u,r"``, … or ``"all"``), ``queue`` (messages kept for a slow reader, 1–4096),
    ``observations`` (also each period's observation, for an external controller).
    """

    def __init__(
        self,
        lab: Endpoint,
        session_id: str,
        *,
        batch_hz: float | None = None,
        decimation: int | None = None,
        fields: str | None = None,
        queue: int | None = None,
        observations: bool = False,
        open_timeout: float = 10.0,
    ) -> None:
        self.session_id = session_id
        op = OPERATIONS["session_stream"]
        opts = {
            "batch_hz": batch_hz,
            "decimation": decimation,
            "fields": fields,
            "queue": queue,
            "observations": "true" if observations else None,
        }
        assert set(opts) == set(op.query), "the stream options are the documented query"
        query = {k: str(v) for k, v in opts.items() if v is not None}
        path = op.path.format(id=urllib.parse.quote(session_id, safe=""))
        self.url = _ws_url(lab.url, path, query)
        headers = {"Authorization": f"Bearer {lab.token}"} if lab.token else {}
        # The connection is a context manager (websockets 17 warns about any other use);
        # the stack exits it in close().
        self._exit = contextlib.ExitStack()
        try:
            self._ws: ClientConnection = self._exit.enter_context(
                connect(
                    self.url,
                    additional_headers=headers,
                    compression=None,
                    open_timeout=open_timeout,
                    max_size=MAX_MESSAGE,
                    # The server pings every 5 s; the library answers from its own thread.
                    ping_interval=None,
                    # wss: the lab's CA when one was given (websockets refuses ssl= for ws://).
                    **({"ssl": lab._ssl} if lab._ssl is not None and self.url.startswith("wss:") else {}),
                )
            )
        except InvalidStatus as e:
            raise _refused(e, self.url) from e
        except (OSError, InvalidURI, TimeoutError) as e:
            raise errors.ConnectionFailed(f"GET {self.url}: cannot open the stream: {e}", url=self.url) from e
        # Telemetry and torques are small and latency-bound: no Nagle delay.
        sock = self._ws.socket
        if sock.family in (socket.AF_INET, socket.AF_INET6):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            first = self.recv(timeout=open_timeout)
            if first["type"] != "subscribed":
                raise errors.StreamError(f"{self.url}: expected 'subscribed' first, got {first['type']!r}")
        except BaseException:
            self.close()
            raise
        #: Messages the server said this subscription lost (``dropped`` notices).
        self.dropped = 0
        #: The subscription in force, as the server confirmed it.
        self.subscribed: SubscribedMsg = first

    def __enter__(self) -> Stream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Closes the socket (the server forgets the subscription)."""
        self._exit.close()

    def recv(self, timeout: float | None = None) -> StreamMsg:
        """The next message. Raises :class:`~pendulab.Timeout` after ``timeout`` seconds,
        :class:`~pendulab.Unauthorized` if the server closed for a bad token, and
        :class:`~pendulab.StreamError` when the stream ended (``closed`` is then true)."""
        try:
            text = self._ws.recv(timeout=timeout)
        except TimeoutError as e:
            raise errors.Timeout(f"{self.url}: no message within {timeout} s") from e
        except ConnectionClosed as e:
            rcvd = e.rcvd
            if rcvd is not None and rcvd.code == CLOSE_UNAUTHORIZED:
                raise errors.Unauthorized(f"{self.url}: closed: {rcvd.reason}", status=401) from e
            how = "closed" if isinstance(e, ConnectionClosedOK) else "broken"
            raise errors.StreamError(f"{self.url}: stream {how}: {e}") from e
        if isinstance(text, bytes):
            raise errors.StreamError(f"{self.url}: unexpected binary message")
        return cast(StreamMsg, json.loads(text))

    @property
    def closed(self) -> bool:
        """Whether the stream has ended."""
        return self._ws.state.name in ("CLOSING", "CLOSED")

    def __iter__(self) -> Iterator[StreamMsg]:
        """Every message until the server closes the stream (session deleted, shutdown)."""
        while True:
            try:
                yield self.recv()
            except errors.StreamError:
                if self.closed:
                    return
                raise

    def send(self, msg: TorqueMsg | SetReferenceMsg | EstopMsg | SubscribeMsg) -> None:
        """Sends one client message (``{"type": …}``) as JSON text."""
        self._ws.send(json.dumps(msg, allow_nan=False))

    def torque(self, k: int, u: float) -> None:
        """An external controller's torque for step ``k`` (unanswered unless refused).

        Formatted by hand: this is the one message sent every period, and ``!r`` of a
        float is its shortest round-trip repr (a non-finite u is refused by the server)."""
        self._ws.send(f'{{"type":"torque","k":{k:d},"u":{float(u)!r}}}')

    def set_reference(self, theta1: float) -> None:
        """A new final θ1 (rad) for the running controller (answered ``ack`` or ``error``)."""
        self.send(SetReferenceMsg(type="set_reference", theta1=theta1))

    def estop(self) -> None:
        """Emergency stop: zero torque now; the run ends stopped ("e-stop")."""
        self.send(EstopMsg(type="estop"))

    def frames(self, run: str | None = None, idle_timeout: float | None = 10.0) -> Iterator[FramesMsg]:
        """The ``frames`` messages (of run ``run``, if given) until that run ends; see
        :func:`frames_until_end`. ``dropped`` notices add to :attr:`dropped`."""
        return frames_until_end(self, run, idle_timeout)

    def subscribe(self, **opts: Any) -> None:
        """Replaces the subscription (``batch_hz``, ``decimation``, ``fields``, ``queue``);
        the server answers ``subscribed`` and ``seq`` restarts."""
        unknown = set(opts) - set(SubscribeMsg.__annotations__)
        if unknown:
            raise TypeError(f"subscribe takes no option {sorted(unknown)}")
        msg: dict[str, Any] = {"type": "subscribe", **{k: v for k, v in opts.items() if v is not None}}
        self.send(cast(SubscribeMsg, msg))


class _Source(Protocol):
    dropped: int

    def recv(self, timeout: float | None = None) -> StreamMsg: ...


def frames_until_end(source: _Source, run: str | None, idle_timeout: float | None) -> Iterator[FramesMsg]:
    """The ``frames`` messages of ``source`` (of one run, if given) until that run's
    ``run_ended`` event or the session's ``session_closed``. Each ``dropped`` notice adds
    its count to ``source.dropped``; waiting longer than ``idle_timeout`` for a message
    raises :class:`~pendulab.Timeout`."""
    while True:
        msg = source.recv(timeout=idle_timeout)
        if msg["type"] == "dropped":
            source.dropped += msg["count"]
        elif msg["type"] == "frames":
            if run is None or msg["run"] == run:
                yield msg
        elif msg["type"] == "event":
            if msg["event"] == "session_closed":
                return
            if msg["event"] == "run_ended" and (run is None or msg.get("run") == run):
                return
