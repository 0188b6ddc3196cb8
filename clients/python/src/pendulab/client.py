"""The lab over HTTP: :class:`Lab`, its sessions and runs.

Every request goes through :meth:`Lab._call` with an operation of
:data:`pendulab.api.OPERATIONS`; a non-2xx answer raises the
:class:`~pendulab.errors.PendulabError` subclass of its status, carrying the problem
document.
"""

from __future__ import annotations

import json
import os
import ssl
import time
import urllib.parse
from collections.abc import Iterator
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import httpx
import numpy as np
import numpy.typing as npt

from . import errors
from .api import EXPORT_MEDIA, OPERATIONS
from .columns import samples_array
from .types import (
    TERMINAL_STATES,
    Config,
    CreatedToken,
    Health,
    Preset,
    PresetList,
    Role,
    RunInfo,
    RunList,
    RunSummary,
    SessionCommands,
    SessionFrame,
    SessionInfo,
    SessionList,
    SessionStats,
    SimulateResponse,
    TokenInfo,
    TokenList,
    WhoAmI,
)

if TYPE_CHECKING:
    import pandas as pd  # type: ignore[import-untyped]

    from .stream import Stream
    from .zenoh_link import ZenohFeed

__all__ = ["Lab", "Session", "Sessions", "Run", "Runs", "Tokens", "Analysis", "resolve_token"]

#: Where the server writes its first admin token, relative to its data directory.
TOKEN_FILE = "admin.token"
#: The server's default data directory (relative to where it was started).
DEFAULT_DATA_DIR = "pendulab-data"
#: Page size when listing every run (the server's largest).
_RUNS_PAGE = 1000
#: How long to wait for the recorder to commit a run the loop has already ended.
_RECORD_GRACE_S = 10.0


def resolve_token(token: str | None = None) -> str | None:
    """The token to send: ``token`` if given (``""``: none), else ``PENDULAB_TOKEN``, else
    the first line of ``<PENDULAB_DATA_DIR or ./pendulab-data>/admin.token`` if that file
    exists, else ``None`` (no ``Authorization`` header) — the same order as the CLI's."""
    if token is not None:
        return token.strip() or None
    env = os.environ.get("PENDULAB_TOKEN", "").strip()
    if env:
        return env
    path = Path(os.environ.get("PENDULAB_DATA_DIR") or DEFAULT_DATA_DIR) / TOKEN_FILE
    try:
        text = path.read_text(encoding="utf-8").strip()
    except OSError:
        return None
    return text.splitlines()[0].strip() if text else None


def _complex(pairs: list[list[float]]) -> npt.NDArray[np.complex128]:
    return np.array([complex(re, im) for re, im in pairs], dtype=np.complex128)


def _matrix(rows: list[list[float]]) -> npt.NDArray[np.float64]:
    return np.array(rows, dtype=np.float64)


@dataclass(frozen=True)
class Analysis:
    """The linear analysis at one equilibrium (paper eqs. 13–30, 37–44), as the server
    computes it: ``GET …/analysis`` or ``POST /api/v1/analysis``.

    Attribute names are the document's (the paper's symbols); matrices are numpy arrays,
    poles complex arrays. ``raw`` keeps the document as sent.
    """

    v: int
    #: The equilibrium's θ1 (rad); θ2 = π/2, ω = 0.
    theta1: float
    #: Equilibrium torque u0 (N·m).
    u0: float
    #: Sampling period of Φ, Γ (s).
    ts: float
    #: Continuous state matrix F = ∂f/∂x (4×4, eq. 16).
    F: npt.NDArray[np.float64]
    #: Continuous input matrix G = ∂f/∂u (4×1).
    G: npt.NDArray[np.float64]
    #: Zero-order-hold Φ = e^{F Ts} (4×4, eq. 20).
    Phi: npt.NDArray[np.float64]
    #: Zero-order-hold Γ (4×1, eq. 20).
    Gamma: npt.NDArray[np.float64]
    #: Measurement matrix H (2×4, eq. 19).
    H: npt.NDArray[np.float64]
    #: Eigenvalues of F (1/s).
    open_loop_poles_s: npt.NDArray[np.complex128]
    #: The controller's gain K (length 4; empty for open loop).
    K: npt.NDArray[np.float64]
    #: Eigenvalues of Φ − ΓK (z-plane).
    closed_loop_poles: npt.NDArray[np.complex128]
    #: The same in the s-plane, ln(z)/Ts (1/s).
    closed_loop_poles_s: npt.NDArray[np.complex128]
    controllability_rank: int
    controllability_condition: float
    observability_rank: int
    observability_condition: float
    #: Steady-state EKF gain L (4×2).
    kalman_gain: npt.NDArray[np.float64]
    #: The controller kind the gain was designed for.
    controller: str
    #: Relative residual of the Riccati equation (LQR/LQG only).
    riccati_residual: float | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    #: Members of the document read as matrices, and as [re, im] pole lists.
    _MATRICES = ("F", "G", "Phi", "Gamma", "H", "kalman_gain")
    _POLES = ("open_loop_poles_s", "closed_loop_poles", "closed_loop_poles_s")

    @classmethod
    def document_fields(cls) -> tuple[list[str], list[str]]:
        """(required, optional) members of the document this class reads: every field but
        ``raw``, optional when it has a default."""
        required: list[str] = []
        optional: list[str] = []
        for f in fields(cls):
            if f.name == "raw":
                continue
            (required if f.default is MISSING else optional).append(f.name)
        return required, optional

    @classmethod
    def from_document(cls, doc: dict[str, Any]) -> Analysis:
        """Reads an analysis document."""
        required, optional = cls.document_fields()
        kw: dict[str, Any] = {}
        for name in required + optional:
            if name not in doc:
                if name in optional:
                    continue
                raise errors.PendulabError(f"analysis document without {name!r}")
            v = doc[name]
            if name in cls._MATRICES:
                v = _matrix(v)
            elif name in cls._POLES:
                v = _complex(v)
            elif name == "K":
                v = np.array(v, dtype=np.float64)
            kw[name] = v
        return cls(**kw, raw=doc)


def _controller(c: Config | str | None) -> Config | None:
    """A controller spec; a bare kind (``"lqr"``) stands for ``{"kind": "lqr"}``."""
    return {"kind": c} if isinstance(c, str) else c


def _parts(**parts: Any) -> dict[str, Any]:
    """The parts that were given (``None`` means not given; inside a part it is JSON null)."""
    out = {k: v for k, v in parts.items() if v is not None}
    if "controller" in out:
        out["controller"] = _controller(out["controller"])
    return out


class Lab:
    """A pendulab lab server.

    ``Lab("http://127.0.0.1:8080")`` takes its token from ``token``, else
    ``PENDULAB_TOKEN``, else ``./pendulab-data/admin.token`` (see :func:`resolve_token`;
    ``token=""`` sends none),
    and sends it as ``Authorization: Bearer …`` on every request and stream. Use it as a
    context manager, or call :meth:`close`.

    An ``https://`` server's certificate is checked against the system's roots, or against
    the CA file ``ca_cert`` (PEM; default ``PENDULAB_CA_CERT``), e.g. the lab's own CA; for
    requests and streams alike.
    """

    def __init__(
        self,
        url: str = "http://127.0.0.1:8080",
        token: str | None = None,
        *,
        timeout: float = 30.0,
        transport: httpx.BaseTransport | None = None,
        ca_cert: str | os.PathLike[str] | None = None,
    ) -> None:
        self.url = url.rstrip("/")
        parsed = httpx.URL(self.url)
        if parsed.scheme not in ("http", "https") or not parsed.host:
            raise ValueError(f"the lab URL must be http(s)://host[:port], not {url!r}")
        self.token = resolve_token(token)
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        ca = ca_cert if ca_cert is not None else os.environ.get("PENDULAB_CA_CERT") or None
        #: The TLS context of requests and streams when a CA file is given (else the defaults).
        self._ssl: ssl.SSLContext | None = ssl.create_default_context(cafile=os.fspath(ca)) if ca else None
        verify: ssl.SSLContext | bool = self._ssl if self._ssl is not None else True
        self._http = httpx.Client(
            base_url=self.url, headers=headers, timeout=timeout, transport=transport, verify=verify
        )
        self.sessions = Sessions(self)
        self.runs = Runs(self)
        self.tokens = Tokens(self)

    def close(self) -> None:
        """Closes the HTTP connections."""
        self._http.close()

    def __enter__(self) -> Lab:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Lab({self.url!r}, token={'set' if self.token else None})"

    def _call(
        self,
        name: str,
        path_params: dict[str, str] | None = None,
        *,
        body: Any = None,
        params: dict[str, Any] | None = None,
        accept: str | None = None,
        stream: bool = False,
    ) -> httpx.Response:
        """Sends operation ``name`` of :data:`OPERATIONS`; raises on a non-2xx answer."""
        op = OPERATIONS[name]
        path = op.path.format(
            **{k: urllib.parse.quote(str(v), safe="") for k, v in (path_params or {}).items()}
        )
        headers: dict[str, str] = {}
        content: bytes | None = None
        if body is not None:
            if op.body is None:
                raise TypeError(f"{name} takes no body")
            content = json.dumps(body, allow_nan=False).encode()
            headers["Content-Type"] = op.body
        if accept or op.media:
            headers["Accept"] = accept or op.media[0]
        if params:
            unknown = set(params) - set(op.query)
            if unknown:
                raise TypeError(f"{name} takes no query parameter {sorted(unknown)}")
            params = {k: _query_value(v) for k, v in params.items() if v is not None}
        req = self._http.build_request(op.method, path, content=content, headers=headers, params=params)
        try:
            resp = self._http.send(req, stream=stream)
        except httpx.TimeoutException as e:
            raise errors.Timeout(f"{op.method} {req.url}: {e}", method=op.method, url=str(req.url)) from e
        except httpx.TransportError as e:
            raise errors.ConnectionFailed(
                f"{op.method} {req.url}: cannot reach the lab: {e}", method=op.method, url=str(req.url)
            ) from e
        if not resp.is_success:
            if stream:
                resp.read()
                resp.close()
            raise errors.from_response(resp)
        return resp

    def _json(self, name: str, path_params: dict[str, str] | None = None, **kw: Any) -> Any:
        return self._call(name, path_params, **kw).json()

    def health(self) -> Health:
        """``GET /healthz``: status and node name (the zenoh key prefix)."""
        return cast(Health, self._json("healthz"))

    def whoami(self) -> WhoAmI:
        """``GET /api/v1/whoami``: this client's name and role, and whether auth is on."""
        return cast(WhoAmI, self._json("whoami"))

    def openapi(self) -> dict[str, Any]:
        """The served OpenAPI 3.1 document."""
        return cast(dict[str, Any], self._json("openapi"))

    def presets(self) -> list[Preset]:
        """Every preset (``table1``, ``figure6``, …) with its whole configuration."""
        return cast(PresetList, self._json("list_presets"))["presets"]

    def preset(self, name: str) -> Preset:
        """One preset."""
        return cast(Preset, self._json("get_preset", {"name": name}))

    def analysis(self, config: Config | None = None, theta1: float | None = None) -> Analysis:
        """``POST /api/v1/analysis``: the linear analysis of ``config`` (missing parts are
        Table 1) at the equilibrium θ1 (default: the maneuver's initial θ1)."""
        body: dict[str, Any] = {"config": config or {}}
        if theta1 is not None:
            body["theta1"] = theta1
        return Analysis.from_document(self._json("analysis", body=body))

    def simulate(
        self,
        preset: str | None = None,
        *,
        session: Session | str | None = None,
        config: Config | None = None,
        params: Config | None = None,
        controller: Config | str | None = None,
        maneuver: Config | None = None,
        sensor: Config | None = None,
        loop: Config | None = None,
    ) -> Run:
        """``POST /api/v1/runs/simulate``: one run as fast as possible, recorded.

        Either a session's configuration (``session``), or ``config`` and the parts given
        merged (RFC 7396) over ``preset`` (default ``table1``). Returns the recorded run.
        """
        body: dict[str, Any] = {}
        if session is not None:
            body["session"] = session.id if isinstance(session, Session) else session
        if preset is not None:
            body["preset"] = preset
        cfg = dict(config or {})
        cfg.update(_parts(params=params, controller=controller, maneuver=maneuver, sensor=sensor, loop=loop))
        if cfg:
            body["config"] = cfg
        res = cast(SimulateResponse, self._json("simulate", body=body))
        return self.runs.get(res["run_id"])


def _query_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


class Sessions:
    """``lab.sessions``: create, list and get sessions."""

    def __init__(self, lab: Lab) -> None:
        self._lab = lab

    def create(
        self,
        preset: str | None = None,
        *,
        params: Config | None = None,
        controller: Config | str | None = None,
        maneuver: Config | None = None,
        sensor: Config | None = None,
        loop: Config | None = None,
        real_time_factor: float | None = None,
        plant: Config | str | None = None,
        commands: SessionCommands | None = None,
    ) -> Session:
        """``POST /api/v1/sessions``: the parts given are merged (RFC 7396) over ``preset``
        (default ``table1``), so ``params={"m2": 0.1}`` changes one field. A controller of
        another ``kind`` replaces the preset's; ``controller="lqr"`` is ``{"kind": "lqr"}``.
        ``commands={"zenoh": True}`` lets zenoh ``cmd/*`` puts (which carry no token)
        command it; the session belongs to this client's token."""
        body = _parts(
            preset=preset,
            params=params,
            controller=controller,
            maneuver=maneuver,
            sensor=sensor,
            loop=loop,
            real_time_factor=real_time_factor,
            plant=plant,
            commands=commands,
        )
        return Session(self._lab, cast(SessionInfo, self._lab._json("create_session", body=body)))

    def list(self) -> list[Session]:
        """Every session, oldest first."""
        doc = cast(SessionList, self._lab._json("list_sessions"))
        return [Session(self._lab, s) for s in doc["sessions"]]

    def get(self, session_id: str) -> Session:
        """One session."""
        return Session(self._lab, cast(SessionInfo, self._lab._json("get_session", {"id": session_id})))

    def __iter__(self) -> Iterator[Session]:
        return iter(self.list())


class Session:
    """A session of the lab: its latest document in :attr:`info`, and what it can do.

    The lifecycle methods return the session itself, updated from the server's answer.
    """

    def __init__(self, lab: Lab, info: SessionInfo) -> None:
        self._lab = lab
        self.info: SessionInfo = info

    def __repr__(self) -> str:
        return f"Session({self.id!r}, state={self.state!r})"

    @property
    def id(self) -> str:
        """The session id."""
        return self.info["id"]

    @property
    def state(self) -> str:
        """The state when :attr:`info` was last read (``refresh`` reads it again)."""
        return self.info["state"]

    @property
    def run_id(self) -> str | None:
        """The current or last run's id."""
        return self.info.get("run_id")

    @property
    def reason(self) -> str | None:
        """Why the last run stopped or faulted."""
        return self.info.get("reason")

    @property
    def config(self) -> Config:
        """The configuration the next (or current) run uses."""
        return self.info["config"]

    @property
    def owner(self) -> str | None:
        """The name of the token that created it (``None`` from a server without auth)."""
        return self.info.get("owner")

    @property
    def zenoh_commands(self) -> bool:
        """Whether zenoh ``cmd/*`` puts (torques, e-stop, reference) reach this session."""
        return bool(self.info.get("commands", {}).get("zenoh", False))

    @property
    def lab(self) -> Lab:
        """The lab it lives on."""
        return self._lab

    def _update(self, name: str, **kw: Any) -> Session:
        self.info = cast(SessionInfo, self._lab._json(name, {"id": self.id}, **kw))
        return self

    def refresh(self) -> Session:
        """Reads the session again."""
        return self._update("get_session")

    def patch(self, patch: dict[str, Any] | None = None, /, **parts: Any) -> Session:
        """``PATCH`` (RFC 7396 merge patch) of the configuration: ``patch`` and the parts
        given (``params=``, ``controller=``, ``maneuver=``, ``sensor=``, ``loop=``,
        ``real_time_factor=``, ``commands=``) are merged over the current ones; ``None`` inside a part
        removes that member (back to its default). All or nothing; while running only
        ``maneuver.final`` may change."""
        body = dict(patch or {})
        body.update(_parts(**parts))
        if not body:
            raise ValueError("patch: nothing to change")
        return self._update("patch_session", body=body)

    def start(self) -> Session:
        """Starts a run (idle → running)."""
        return self._update("start_session")

    def pause(self) -> Session:
        """Holds the loop (running → paused)."""
        return self._update("pause_session")

    def resume(self) -> Session:
        """Resumes it (paused → running)."""
        return self._update("resume_session")

    def stop(self) -> Session:
        """Stops the run with zero torque; answers once the loop has ended it."""
        return self._update("stop_session")

    def estop(self) -> Session:
        """Emergency stop: zero torque at the next period; the run ends stopped ("e-stop")."""
        return self._update("estop_session")

    def reset(self) -> Session:
        """Back to idle after a run, so it can start again."""
        return self._update("reset_session")

    def delete(self) -> None:
        """Deletes the session (a running one is stopped first; its runs stay)."""
        self._lab._call("delete_session", {"id": self.id})

    def frame(self) -> SessionFrame:
        """``GET …/state``: the latest frame of the loop."""
        return cast(SessionFrame, self._lab._json("session_state", {"id": self.id}))

    def stats(self) -> SessionStats:
        """``GET …/stats``: loop timing and, for external controllers, their counters."""
        return cast(SessionStats, self._lab._json("session_stats", {"id": self.id}))

    def analysis(self) -> Analysis:
        """``GET …/analysis``: the linearization and gain at the maneuver's initial θ1."""
        return Analysis.from_document(self._lab._json("session_analysis", {"id": self.id}))

    def run(self) -> Run | None:
        """The current or last run, if any."""
        return self._lab.runs.get(self.run_id) if self.run_id else None

    def runs(self) -> list[Run]:
        """Every recorded run of this session, newest first."""
        return self._lab.runs.list(session=self.id)

    def stream(self, **opts: Any) -> Stream:
        """The session's WebSocket stream (see :class:`pendulab.stream.Stream` for the
        options: ``batch_hz``, ``decimation``, ``fields``, ``queue``, ``observations``)."""
        from .stream import Stream

        return Stream(self._lab, self.id, **opts)

    def zenoh_frames(self, connect: str, *, node: str | None = None, **opts: Any) -> ZenohFeed:
        """The session's telemetry over zenoh, from the server's ``--zenoh-listen``
        endpoint ``connect`` (e.g. ``tcp/127.0.0.1:7447``); ``node`` defaults to the
        server's (``GET /healthz``). See :class:`pendulab.zenoh_link.ZenohFeed`."""
        from .zenoh_link import ZenohFeed

        return ZenohFeed(self.id, connect, node or self._lab.health()["node"], **opts)

    def wait(self, timeout: float | None = None) -> Run:
        """Waits for the current run to end and returns it, recorded (summary included).

        It listens for the stream's ``run_ended`` event instead of polling the state; a
        run that already ended returns at once. Raises :class:`~pendulab.Timeout` after
        ``timeout`` seconds (``None``: no limit), :class:`~pendulab.Conflict` if the
        session has no run to wait for.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        # The stream first, then the state: an end after the subscription is announced
        # on it, an end before it shows in the state.
        with self.stream(batch_hz=1, decimation=4_294_967_295, fields="k") as s:
            self.refresh()
            run_id = self.run_id
            if run_id is None or self.state == "idle":
                raise errors.Conflict(
                    f"session {self.id} has no run to wait for (state {self.state}); start it first",
                    status=None,
                    state=self.state,
                )
            while self.state not in TERMINAL_STATES:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise errors.Timeout(
                        f"session {self.id}: run {run_id} still {self.state} after {timeout} s"
                    )
                msg = s.recv(timeout=left)
                if msg["type"] != "event":
                    continue
                if msg["event"] == "run_ended" and msg.get("run") == run_id:
                    self.info["state"] = msg["state"]
                elif msg["event"] == "session_closed":
                    self.refresh()
        return self._lab.runs.wait_recorded(run_id, deadline)


class Tokens:
    """``lab.tokens``: API tokens (admin only)."""

    def __init__(self, lab: Lab) -> None:
        self._lab = lab

    def create(self, name: str, role: Role, expires_in_s: int | None = None) -> CreatedToken:
        """A new token for ``name`` (its sessions' owner) with ``role``; the secret
        (``token``) is in this answer only."""
        body: dict[str, Any] = {"name": name, "role": role}
        if expires_in_s is not None:
            body["expires_in_s"] = expires_in_s
        return cast(CreatedToken, self._lab._json("create_token", body=body))

    def list(self) -> list[TokenInfo]:
        """Live tokens, oldest first (no secrets)."""
        return cast(TokenList, self._lab._json("list_tokens"))["tokens"]

    def revoke(self, token_id: str) -> None:
        """Revokes a token: its next request is refused, its open streams close."""
        self._lab._call("revoke_token", {"id": token_id})


class Runs:
    """``lab.runs``: the recorded runs."""

    def __init__(self, lab: Lab) -> None:
        self._lab = lab

    def list(
        self, session: Session | str | None = None, *, limit: int | None = None, offset: int = 0
    ) -> list[Run]:
        """Runs, newest first, optionally of one session: every one from ``offset`` on,
        or at most ``limit``."""
        sid = session.id if isinstance(session, Session) else session
        out: list[Run] = []
        while limit is None or len(out) < limit:
            page = _RUNS_PAGE if limit is None else min(_RUNS_PAGE, limit - len(out))
            doc = cast(
                RunList,
                self._lab._json("list_runs", params={"session": sid, "limit": page, "offset": offset}),
            )
            out.extend(Run(self._lab, r) for r in doc["runs"])
            offset += len(doc["runs"])
            if not doc["runs"] or offset >= doc["total"]:
                break
        return out

    def get(self, run_id: str) -> Run:
        """One run."""
        return Run(self._lab, cast(RunInfo, self._lab._json("get_run", {"id": run_id})))

    def wait_recorded(self, run_id: str, deadline: float | None = None) -> Run:
        """The run once the recorder has committed its end (state and summary).

        The loop announces a run's end before the recorder has written it, and the
        server has no notification for the commit, so this re-reads the run for a
        bounded grace period (a few ms in practice).
        """
        grace = time.monotonic() + _RECORD_GRACE_S
        limit = grace if deadline is None else min(grace, max(deadline, time.monotonic() + 1.0))
        pause = 0.005
        while True:
            run = self.get(run_id)
            if run.state in TERMINAL_STATES and run.summary is not None:
                return run
            if time.monotonic() > limit:
                raise errors.Timeout(f"run {run_id} ended but is not recorded yet (state {run.state})")
            time.sleep(pause)
            pause = min(pause * 2, 0.2)


class Run:
    """A recorded run: its document in :attr:`info`, its samples and exports."""

    def __init__(self, lab: Lab, info: RunInfo) -> None:
        self._lab = lab
        self.info: RunInfo = info

    def __repr__(self) -> str:
        return f"Run({self.id!r}, state={self.state!r}, samples={self.info['samples']})"

    @property
    def id(self) -> str:
        """The run id."""
        return self.info["id"]

    @property
    def state(self) -> str:
        """``running``, ``paused``, ``finished``, ``stopped`` or ``faulted``."""
        return self.info["state"]

    @property
    def summary(self) -> RunSummary | None:
        """How it went (once ended): max |u|, RMS u, settling time, final state, …"""
        return self.info.get("summary")

    @property
    def reason(self) -> str | None:
        """Why it stopped or faulted."""
        return self.info.get("reason")

    @property
    def session_id(self) -> str | None:
        """The session it ran in (``None`` for a batch run of a given configuration)."""
        return self.info.get("session_id")

    @property
    def config(self) -> Config:
        """The full configuration it ran with."""
        return self.info["config"]

    def refresh(self) -> Run:
        """Reads the run again."""
        self.info = cast(RunInfo, self._lab._json("get_run", {"id": self.id}))
        return self

    def samples(self, as_frame: bool = False) -> npt.NDArray[np.void] | pd.DataFrame:
        """Every sample, in step order: a numpy structured array with the CSV's columns
        (``k``, ``t``, ``theta1`` … ``u``; see :data:`pendulab.COLUMNS`), or a pandas
        DataFrame with ``as_frame=True`` (needs pandas)."""
        data = self._lab._json("run_samples", {"id": self.id}, params={"format": "json"})
        arr = samples_array(data)
        if not as_frame:
            return arr
        try:
            import pandas as pd
        except ImportError as e:
            raise ImportError("samples(as_frame=True) needs pandas: pip install 'pendulab[pandas]'") from e
        return pd.DataFrame(arr)

    def export(self, fmt: str, path: str | os.PathLike[str]) -> Path:
        """Writes the samples as ``csv``, ``json`` or ``mcap`` (the server's own export)
        to ``path``; returns the path. Nothing is written if the server refuses."""
        if fmt not in EXPORT_MEDIA:
            raise ValueError(f"format must be one of {', '.join(EXPORT_MEDIA)}, not {fmt!r}")
        out = Path(path)
        resp = self._lab._call(
            "run_samples", {"id": self.id}, params={"format": fmt}, accept=EXPORT_MEDIA[fmt], stream=True
        )
        tmp = out.with_name(out.name + ".part")
        try:
            with tmp.open("wb") as f:
                for chunk in resp.iter_bytes():
                    f.write(chunk)
            tmp.replace(out)
        finally:
            resp.close()
            tmp.unlink(missing_ok=True)
        return out
