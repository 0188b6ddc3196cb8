"""The server's documents, as the client reads them.

Each ``TypedDict`` is named after the component schema of the served OpenAPI document
that it mirrors (``GET /api/v1/openapi.json``); keys marked ``NotRequired`` may be
absent. A key here is a field the client relies on: ``tests/test_openapi.py`` walks the
served document and checks that every key exists in its schema, and that every key this
module calls required is required there too. The configuration documents (``RunConfig``
and its parts) are passed through as plain dicts: the server validates them and its
problem documents name any field it refuses.

(No ``from __future__ import annotations`` here: Python 3.11 tells ``NotRequired``
keys apart only in evaluated annotations.)
"""

from typing import Any, Literal, NotRequired, TypedDict

#: A configuration part (``params``, ``controller``, ``maneuver``, ``sensor``, ``loop``)
#: or a whole ``RunConfig``, as JSON.
Config = dict[str, Any]

#: Session and run states, as on the wire.
SessionState = Literal["idle", "running", "paused", "finished", "stopped", "faulted"]

#: The states in which a run has ended.
TERMINAL_STATES: frozenset[str] = frozenset({"finished", "stopped", "faulted"})


class Health(TypedDict):
    """``GET /healthz``."""

    status: str
    node: str


class Preset(TypedDict):
    """A named configuration."""

    name: str
    description: str
    config: Config


class PresetList(TypedDict):
    """``GET /api/v1/presets``."""

    presets: list[Preset]


class SessionCommands(TypedDict):
    """Which transports besides HTTP and the WebSocket may command a session."""

    #: Accept ``…/cmd/*`` puts over zenoh (they carry no token: off unless the owner says).
    zenoh: NotRequired[bool]


class SessionInfo(TypedDict):
    """A session as the API shows it."""

    v: int
    id: str
    state: SessionState
    plant: str
    real_time_factor: float
    config: Config
    created_at_ms: int
    reason: NotRequired[str | None]
    run_id: NotRequired[str | None]
    #: The name of the token that created it (``anonymous`` without auth).
    owner: NotRequired[str]
    commands: NotRequired[SessionCommands]


class SessionList(TypedDict):
    """``GET /api/v1/sessions``."""

    sessions: list[SessionInfo]


class SessionFrame(TypedDict):
    """``GET …/state``: the latest frame of the loop (fields absent before the first step)."""

    v: int
    state: SessionState
    k: NotRequired[int | None]
    t: NotRequired[float | None]
    x: NotRequired[list[float] | None]
    x_hat: NotRequired[list[float] | None]
    y: NotRequired[list[float] | None]
    r: NotRequired[list[float] | None]
    u: NotRequired[float | None]


#: A token's role; each includes the ones before it.
Role = Literal["observer", "operator", "admin"]


class WhoAmI(TypedDict):
    """``GET /api/v1/whoami``: the caller as the server sees it."""

    name: str
    role: Role
    #: Whether the server checks tokens at all (false under ``--no-auth``).
    auth: bool


class TokenInfo(TypedDict):
    """A token as listed (never its secret)."""

    id: str
    name: str
    role: Role
    created_at_ms: int
    expires_at_ms: NotRequired[int | None]


class CreatedToken(TypedDict):
    """``POST /api/v1/tokens``: the token with its secret, shown this once."""

    id: str
    name: str
    role: Role
    created_at_ms: int
    token: str
    expires_at_ms: NotRequired[int | None]


class TokenList(TypedDict):
    """``GET /api/v1/tokens``: live tokens, oldest first."""

    tokens: list[TokenInfo]


class Percentiles(TypedDict):
    """A duration distribution (µs)."""

    p50: float
    p99: float
    max: float


class ExternalStats(TypedDict):
    """How an external controller kept up (every counter defaults to 0 on the wire)."""

    observations: NotRequired[int]
    observation_drops: NotRequired[int]
    commands: NotRequired[int]
    fallbacks: NotRequired[int]
    late_commands: NotRequired[int]
    stale_commands: NotRequired[int]
    duplicate_commands: NotRequired[int]
    rtt_us: NotRequired[Percentiles]


class SessionStats(TypedDict):
    """``GET …/stats``: how well the loop keeps time."""

    v: int
    steps: int
    wall_s: float
    target_period_us: float
    period_us: Percentiles
    lateness_us: Percentiles
    deadline_misses: int
    queue_drops: int
    recorder_backlog: int
    skipped_periods: NotRequired[int]
    external: NotRequired[ExternalStats | None]


class RunSummary(TypedDict):
    """How a run went."""

    steps: int
    duration_s: float
    max_abs_u: float
    rms_u: float
    saturated_steps: int
    max_theta2_dev: float
    final_state: list[float]
    diverged: bool
    settling_time_s: NotRequired[float | None]
    divergence: NotRequired[str | None]


class RunInfo(TypedDict):
    """A recorded run."""

    v: int
    id: str
    kind: str
    plant: str
    state: SessionState
    started_at_ms: int
    samples: int
    config: Config
    session_id: NotRequired[str | None]
    reason: NotRequired[str | None]
    ended_at_ms: NotRequired[int | None]
    summary: NotRequired[RunSummary | None]


class RunList(TypedDict):
    """``GET /api/v1/runs``: one page, newest first."""

    runs: list[RunInfo]
    total: int
    limit: int
    offset: int


class SimulateResponse(TypedDict):
    """``POST /api/v1/runs/simulate``."""

    v: int
    run_id: str
    summary: RunSummary


class Sample(TypedDict):
    """One recorded control period (``…/samples?format=json``)."""

    k: int
    t: float
    x: list[float]
    x_hat: list[float]
    y: list[float]
    r: list[float]
    u: float | None


class FieldError(TypedDict):
    """One broken rule in a problem document."""

    field: str
    message: str


class Problem(TypedDict):
    """An RFC 9457 problem document."""

    type: str
    title: str
    status: int
    detail: str
    errors: NotRequired[list[FieldError]]
    state: NotRequired[SessionState | None]


class FrameSample(TypedDict):
    """One sample in a frames message: only the subscribed fields are present."""

    k: NotRequired[int | None]
    t: NotRequired[float | None]
    x: NotRequired[list[float] | None]
    x_hat: NotRequired[list[float] | None]
    y: NotRequired[list[float] | None]
    r: NotRequired[list[float] | None]
    u: NotRequired[float | None]
    ns: NotRequired[int | None]


class FramesMsg(TypedDict):
    """``{"type":"frames"}``: consecutive (decimated) samples of one run."""

    type: Literal["frames"]
    v: int
    seq: int
    session: str
    run: str
    t0: float
    k0: int
    ns: int
    samples: list[FrameSample]


class EventMsg(TypedDict):
    """``{"type":"event"}``: a run started, paused/resumed or ended; the session closed."""

    type: Literal["event"]
    v: int
    seq: int
    session: str
    event: Literal["run_started", "state_changed", "run_ended", "session_closed"]
    state: SessionState
    ns: int
    run: NotRequired[str | None]
    reason: NotRequired[str | None]
    steps: NotRequired[int | None]


class DroppedMsg(TypedDict):
    """``{"type":"dropped"}``: this many messages were lost before this one."""

    type: Literal["dropped"]
    v: int
    seq: int
    count: int


class SubscribedMsg(TypedDict):
    """``{"type":"subscribed"}``: the subscription in force."""

    type: Literal["subscribed"]
    v: int
    session: str
    batch_hz: float
    decimation: int
    fields: str
    queue: int


class AckMsg(TypedDict):
    """``{"type":"ack"}``: a command was carried out."""

    type: Literal["ack"]
    v: int
    command: str


class ErrorMsg(TypedDict):
    """``{"type":"error"}``: a message could not be carried out; the stream goes on."""

    type: Literal["error"]
    v: int
    message: str


class ObservationMsg(TypedDict):
    """``{"type":"observation"}``: what the loop knows at the start of period k."""

    type: Literal["observation"]
    v: int
    session: str
    k: int
    t: float
    y: list[float]
    r: list[float]
    server_ns: int
    x_hat: NotRequired[list[float] | None]


class TorqueCmd(TypedDict):
    """An external controller's torque for step k (the zenoh ``cmd/torque`` payload)."""

    k: int
    u: float


#: Everything a session's stream can send, by its ``type``.
StreamMsg = FramesMsg | EventMsg | DroppedMsg | SubscribedMsg | AckMsg | ErrorMsg | ObservationMsg

#: The message documents by ``type``, and the oneOf schema of the served document each
#: is a branch of (checked by the OpenAPI test).
MESSAGES: dict[str, tuple[type, str]] = {
    "frames": (FramesMsg, "TelemetryMsg"),
    "event": (EventMsg, "TelemetryMsg"),
    "dropped": (DroppedMsg, "TelemetryMsg"),
    "subscribed": (SubscribedMsg, "ReplyMsg"),
    "ack": (AckMsg, "ReplyMsg"),
    "error": (ErrorMsg, "ReplyMsg"),
    "observation": (ObservationMsg, "ExternalMsg"),
}


class TorqueMsg(TypedDict):
    """``{"type":"torque"}``: an external controller's torque on the WebSocket."""

    type: Literal["torque"]
    k: int
    u: float


class SetReferenceMsg(TypedDict):
    """``{"type":"set_reference"}``: a new final θ1 (rad)."""

    type: Literal["set_reference"]
    theta1: float


class EstopMsg(TypedDict):
    """``{"type":"estop"}``: zero torque now; the run ends stopped."""

    type: Literal["estop"]


class SubscribeMsg(TypedDict):
    """``{"type":"subscribe"}``: new subscription options (``seq`` restarts)."""

    type: Literal["subscribe"]
    batch_hz: NotRequired[float]
    decimation: NotRequired[int]
    fields: NotRequired[str]
    queue: NotRequired[int]


#: What the client sends on a stream, by ``type`` (branches of the ``ClientMsg`` schema).
SENT_MESSAGES: dict[str, type] = {
    "torque": TorqueMsg,
    "set_reference": SetReferenceMsg,
    "estop": EstopMsg,
    "subscribe": SubscribeMsg,
}
