"""A session's telemetry, observations and commands over zenoh (``pip install 'pendulab[zenoh]'``).

The server publishes under ``pendulab/<node>/sessions/<id>/``: ``telemetry`` (every
sample in ``frames`` batches, and ``dropped`` notices), ``events``, ``observation`` (for
an external controller), and subscribes to ``cmd/torque``, ``cmd/reference`` and
``cmd/estop``. Payloads are the WebSocket's JSON documents; ``seq`` counts the
messages of ``telemetry`` and ``events`` together.

This client joins as a zenoh *client* of the server's ``--zenoh-listen`` endpoint, with
multicast and gossip scouting off, so nothing leaves the machine unless the endpoint
does. The binding is ``eclipse-zenoh`` 1.10.x, the series the server's Rust zenoh 1.10
speaks.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, cast

from . import errors
from .stream import frames_until_end
from .types import FramesMsg, ObservationMsg, StreamMsg

try:
    import zenoh
except ImportError as _e:  # pragma: no cover - exercised only without the extra
    raise ImportError("zenoh support needs eclipse-zenoh 1.10: pip install 'pendulab[zenoh]'") from _e

__all__ = ["ROOT", "open_session", "session_key", "ZenohFeed", "ZenohController"]

#: The first chunk of every pendulab key.
ROOT = "pendulab"


def session_key(node: str, session_id: str, *rest: str) -> str:
    """``pendulab/<node>/sessions/<id>[/rest…]`` (``protocol/src/keys.rs``)."""
    for chunk in (node, session_id):
        if not chunk or any(c in chunk for c in "/*$#? ") or any(ch.isspace() for ch in chunk):
            raise ValueError(f"{chunk!r} cannot be a zenoh key chunk")
    return "/".join((ROOT, node, "sessions", session_id, *rest))


def open_session(connect: str | list[str], mode: str = "client") -> zenoh.Session:
    """A zenoh session connected to ``connect`` (``tcp/127.0.0.1:7447``), scouting off,
    listening nowhere."""
    endpoints = [connect] if isinstance(connect, str) else list(connect)
    conf = zenoh.Config()
    for key, value in (
        ("mode", mode),
        ("connect/endpoints", endpoints),
        ("listen/endpoints", []),
        ("scouting/multicast/enabled", False),
        ("scouting/gossip/enabled", False),
    ):
        conf.insert_json5(key, json.dumps(value))
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        raise errors.ConnectionFailed(f"zenoh: cannot connect to {endpoints}: {e}") from e


def _close(z: zenoh.Session) -> None:
    """Closes a zenoh session (undeclaring everything it declared)."""
    z.close()  # type: ignore[no-untyped-call]  # the binding's stub has no return type


def _wait_ready(z: zenoh.Session, node: str, session_id: str, timeout: float) -> None:
    """Returns once the session is on zenoh and this client's subscriptions have reached
    the server.

    The server declares the session's liveliness token after its publishers; a query
    answered by the session's ``state`` queryable travels the same link after this
    client's subscriber declarations, so its reply proves they arrived.
    """
    deadline = time.monotonic() + timeout
    token = session_key(node, session_id)
    while True:
        alive = any(r.ok is not None for r in z.liveliness().get(token, timeout=1.0))
        if alive:
            break
        if time.monotonic() > deadline:
            raise errors.Timeout(
                f"zenoh: no liveliness token {token} within {timeout} s (wrong node or endpoint?)"
            )
        time.sleep(0.05)
    left = max(deadline - time.monotonic(), 1.0)
    if not any(r.ok is not None for r in z.get(session_key(node, session_id, "state"), timeout=left)):
        raise errors.Timeout(f"zenoh: {token}/state did not answer within {timeout} s")


class ZenohFeed:
    """The session's ``telemetry`` and ``events``, in arrival order.

    Iterate it, :meth:`recv` with a timeout, or take :meth:`frames` of one run. Messages
    are queued by zenoh's callback into a bounded queue of ``queue`` messages; if the
    reader falls that far behind, newer messages are lost and counted in
    :attr:`local_drops` (the server's own ``dropped`` notices add to :attr:`dropped`).
    The constructor returns once the subscription is in place (see
    :func:`_wait_ready`): every message of a run started after that is delivered.
    """

    def __init__(
        self,
        session_id: str,
        connect: str | list[str],
        node: str,
        *,
        queue_size: int = 65536,
        ready_timeout: float = 10.0,
        mode: str = "client",
    ) -> None:
        self.session_id = session_id
        self.node = node
        self.dropped = 0
        self.local_drops = 0
        self._q: queue.Queue[bytes] = queue.Queue(maxsize=queue_size)
        self._lock = threading.Lock()
        self._keys = {session_key(node, session_id, k) for k in ("telemetry", "events")}
        self._z = open_session(connect, mode)
        try:
            # One subscriber for both keys: zenoh-python runs each subscriber's callback
            # on its own thread, so two subscribers would lose the order between the
            # keys that `seq` counts across.
            self._sub = self._z.declare_subscriber(session_key(node, session_id, "*"), self._on_sample)
            _wait_ready(self._z, node, session_id, ready_timeout)
        except BaseException:
            _close(self._z)
            raise

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # zenoh's callback thread: copy and hand over, never block.
        if str(sample.key_expr) not in self._keys:
            return  # …/observation (an external session's), not telemetry
        try:
            self._q.put_nowait(sample.payload.to_bytes())
        except queue.Full:
            with self._lock:
                self.local_drops += 1

    def recv(self, timeout: float | None = None) -> StreamMsg:
        """The next message; :class:`~pendulab.Timeout` after ``timeout`` seconds."""
        try:
            payload = self._q.get(timeout=timeout)
        except queue.Empty as e:
            raise errors.Timeout(f"zenoh: no message on {self.session_id} within {timeout} s") from e
        return cast(StreamMsg, json.loads(payload))

    def __iter__(self) -> Iterator[StreamMsg]:
        while True:
            yield self.recv()

    def frames(self, run: str | None = None, idle_timeout: float | None = 10.0) -> Iterator[FramesMsg]:
        """The ``frames`` of run ``run`` (if given) until it ends (``run_ended`` on
        ``…/events``), as :meth:`pendulab.stream.Stream.frames`."""
        return frames_until_end(self, run, idle_timeout)

    def close(self) -> None:
        """Undeclares the subscribers and closes the zenoh session."""
        _close(self._z)

    def __enter__(self) -> ZenohFeed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ZenohController:
    """An external controller's end on zenoh: each ``…/observation`` is handed to
    ``law(observation) -> torque`` inside zenoh's callback and the torque put on
    ``…/cmd/torque`` at once (express, real-time priority): no thread hop on the round
    trip. The server counts a late or missing torque as a fallback (``GET …/stats``).
    """

    def __init__(
        self,
        session_id: str,
        connect: str | list[str],
        node: str,
        law: Callable[[ObservationMsg], float],
        *,
        ready_timeout: float = 10.0,
        mode: str = "client",
    ) -> None:
        self.answered = 0
        self.gaps = 0
        #: The first exception the law raised (the controller stops answering then).
        self.error: BaseException | None = None
        self._law = law
        self._last_k: int | None = None
        self._z = open_session(connect, mode)
        try:
            self._torque = self._z.declare_publisher(
                session_key(node, session_id, "cmd", "torque"),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            self._sub = self._z.declare_subscriber(
                session_key(node, session_id, "observation"), self._on_observation
            )
            _wait_ready(self._z, node, session_id, ready_timeout)
        except BaseException:
            _close(self._z)
            raise

    def _on_observation(self, sample: zenoh.Sample) -> None:
        if self.error is not None:
            return
        try:
            obs: dict[str, Any] = json.loads(sample.payload.to_bytes())
            k = obs["k"]
            u = self._law(cast(ObservationMsg, obs))
            self._torque.put(f'{{"k":{k:d},"u":{float(u)!r}}}')
        except Exception as e:  # reported by whoever owns the controller
            self.error = e
            return
        if self._last_k is not None and k != self._last_k + 1:
            self.gaps += 1
        self._last_k = k
        self.answered += 1

    def close(self) -> None:
        """Stops answering and closes the zenoh session."""
        _close(self._z)

    def __enter__(self) -> ZenohController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
