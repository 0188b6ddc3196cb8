//! The OpenAPI 3.1 document, assembled from the route table in [`OPERATIONS`] and from
//! the JSON Schemas the protocol crate's wire types derive (`schemars`).
//!
//! Components are generated from the types themselves (draft 2020-12, with every `$ref`
//! under `#/components/schemas`), so an optional, nullable or renamed field, a tagged
//! union or an unknown-field rule reads in the document exactly as serde treats it.
//! Request bodies that are merged over a preset or a session (RFC 7396) are described by
//! `…Patch` components derived from the same schemas: nothing required, members nullable
//! (`null` removes), `oneOf` relaxed to `anyOf`; arrays are replaced whole, so their items
//! keep the full schema. [`super::router`] records every route it registers, and a test
//! checks that the two lists agree; the end-to-end contract test validates real responses
//! of every operation against the served document.

use pendulab_protocol::external::{ExternalMsg, ObservationMsg, TorqueCmd};
use pendulab_protocol::presets::{Preset, PresetList};
use pendulab_protocol::session::{
    AnalysisRequest, CreateSession, RunInfo, RunList, SessionConfig, SessionFrame, SessionInfo,
    SessionList, SessionStats, SimulateRequest, SimulateResponse,
};
use pendulab_protocol::telemetry::{ClientMsg, ReplyMsg, StreamMsg, TelemetryMsg};
use pendulab_protocol::{Analysis, Problem, RunConfig, Sample};
use schemars::generate::{SchemaGenerator, SchemaSettings};
use serde_json::{json, Map, Value};

/// Where every component lives, as a `$ref` prefix.
pub const REF_PREFIX: &str = "#/components/schemas/";

/// One documented operation.
pub struct Operation {
    /// HTTP method, upper case.
    pub method: &'static str,
    /// Path template with `{id}` parameters.
    pub path: &'static str,
    /// operationId.
    pub id: &'static str,
    /// One-line summary.
    pub summary: &'static str,
    /// Request body component, if any (a `…Patch` component: a partial document merged
    /// over a preset or the session's configuration; `"csv"`: a `text/csv` file).
    pub body: Option<&'static str>,
    /// Success status and its component (`None`: no body; `"text"`: text/plain).
    pub ok: (u16, Option<&'static str>),
    /// Error statuses that return a Problem.
    pub errors: &'static [u16],
    /// Query parameters: name, type (a JSON type name, or a whole JSON Schema when it
    /// starts with `{`), description.
    pub query: &'static [(&'static str, &'static str, &'static str)],
    /// Longer description (Markdown), empty for none.
    pub description: &'static str,
    /// Other success statuses and their components (`202` of a queued lease).
    pub also_ok: &'static [(u16, &'static str)],
    /// Whether the body may be left out (empty).
    pub body_optional: bool,
}

const fn op(
    method: &'static str,
    path: &'static str,
    id: &'static str,
    summary: &'static str,
    body: Option<&'static str>,
    ok: (u16, Option<&'static str>),
    errors: &'static [u16],
) -> Operation {
    Operation {
        method,
        path,
        id,
        summary,
        body,
        ok,
        errors,
        query: &[],
        description: "",
        also_ok: &[],
        body_optional: false,
    }
}

const MUT: &[u16] = &[400, 404, 409, 413, 422, 503];
const TRANSITION: &[u16] = &[404, 409, 503];

/// Every route the server serves.
pub const OPERATIONS: &[Operation] = &[
    op(
        "GET",
        "/healthz",
        "healthz",
        "Liveness: 200 while the server runs",
        None,
        (200, Some("Health")),
        &[],
    ),
    op(
        "GET",
        "/metrics",
        "metrics",
        "Prometheus metrics (text format)",
        None,
        (200, Some("text")),
        &[],
    ),
    op(
        "GET",
        "/api/v1/openapi.json",
        "openapi",
        "This document",
        None,
        (200, Some("OpenApi")),
        &[],
    ),
    op(
        "POST",
        "/api/v1/sessions",
        "create_session",
        "Create a session: the body is merged (RFC 7396) over its `preset` (default table1)",
        Some("CreateSessionPatch"),
        (201, Some("SessionInfo")),
        &[400, 413, 422, 429],
    ),
    Operation {
        query: &[
            (
                "limit",
                r#"{"type":"integer","minimum":1,"maximum":1000}"#,
                "sessions per page, 1..=1000 (default 1000)",
            ),
            (
                "offset",
                r#"{"type":"integer","minimum":0}"#,
                "sessions to skip, oldest first (default 0)",
            ),
        ],
        ..op(
            "GET",
            "/api/v1/sessions",
            "list_sessions",
            "List sessions, oldest first, a page at a time (`total` counts them all)",
            None,
            (200, Some("SessionList")),
            &[400],
        )
    },
    op(
        "GET",
        "/api/v1/sessions/{id}",
        "get_session",
        "One session",
        None,
        (200, Some("SessionInfo")),
        &[404],
    ),
    op(
        "DELETE",
        "/api/v1/sessions/{id}",
        "delete_session",
        "Delete a session (a running one is stopped first; its runs stay)",
        None,
        (204, None),
        &[404, 409, 503],
    ),
    Operation {
        description: "An RFC 7396 merge patch (`Content-Type: application/merge-patch+json`) \
            over the session's configuration and pacing: `{\"params\":{\"m2\":0.1}}` changes \
            one field and keeps the rest, `null` removes a member (back to its default), a \
            controller of another `kind` replaces the controller. The result is validated \
            whole; on any error nothing changes. While running or paused only the maneuver's \
            final θ1 may change (a new reference for the same controller), as with PUT.",
        ..op(
            "PATCH",
            "/api/v1/sessions/{id}",
            "patch_session",
            "Change part of the configuration (RFC 7396 merge patch)",
            Some("SessionConfigPatch"),
            (200, Some("SessionInfo")),
            &[400, 404, 409, 413, 415, 422, 503],
        )
    },
    op(
        "PUT",
        "/api/v1/sessions/{id}/params",
        "put_params",
        "Replace the pendulum parameters (idle only)",
        Some("PendulumParams"),
        (200, Some("SessionInfo")),
        MUT,
    ),
    op(
        "PUT",
        "/api/v1/sessions/{id}/controller",
        "put_controller",
        "Replace the controller (idle only)",
        Some("ControllerSpec"),
        (200, Some("SessionInfo")),
        MUT,
    ),
    op(
        "PUT",
        "/api/v1/sessions/{id}/maneuver",
        "put_maneuver",
        "Replace the maneuver; while running only its final θ1 may change (a new reference)",
        Some("Maneuver"),
        (200, Some("SessionInfo")),
        MUT,
    ),
    op(
        "PUT",
        "/api/v1/sessions/{id}/sensor",
        "put_sensor",
        "Replace the simulated sensors (idle only)",
        Some("SensorSpec"),
        (200, Some("SessionInfo")),
        MUT,
    ),
    op(
        "PUT",
        "/api/v1/sessions/{id}/loop",
        "put_loop",
        "Replace the loop timing and safety (idle only)",
        Some("LoopSpec"),
        (200, Some("SessionInfo")),
        MUT,
    ),
    op(
        "POST",
        "/api/v1/sessions/{id}/start",
        "start_session",
        "idle → running",
        None,
        (200, Some("SessionInfo")),
        &[404, 409, 422, 503],
    ),
    op(
        "POST",
        "/api/v1/sessions/{id}/stop",
        "stop_session",
        "running | paused → stopped (zero torque)",
        None,
        (200, Some("SessionInfo")),
        TRANSITION,
    ),
    op(
        "POST",
        "/api/v1/sessions/{id}/pause",
        "pause_session",
        "running → paused",
        None,
        (200, Some("SessionInfo")),
        &[404, 409],
    ),
    op(
        "POST",
        "/api/v1/sessions/{id}/resume",
        "resume_session",
        "paused → running",
        None,
        (200, Some("SessionInfo")),
        &[404, 409],
    ),
    op(
        "POST",
        "/api/v1/sessions/{id}/reset",
        "reset_session",
        "finished | stopped | faulted → idle",
        None,
        (200, Some("SessionInfo")),
        &[404, 409],
    ),
    op(
        "GET",
        "/api/v1/sessions/{id}/state",
        "session_state",
        "The latest frame of the loop",
        None,
        (200, Some("SessionFrame")),
        &[404],
    ),
    op(
        "GET",
        "/api/v1/sessions/{id}/stats",
        "session_stats",
        "Loop timing: steps, period p50/p99/max, deadline misses, drops; external controller: fallbacks, stale commands, round trip p50/p99/max",
        None,
        (200, Some("SessionStats")),
        &[404],
    ),
    op(
        "GET",
        "/api/v1/sessions/{id}/analysis",
        "session_analysis",
        "Linear analysis of the session's configuration at its initial θ1",
        None,
        (200, Some("Analysis")),
        &[404, 422],
    ),
    op(
        "GET",
        "/api/v1/presets",
        "list_presets",
        "The named configurations a creation or simulate request may start from",
        None,
        (200, Some("PresetList")),
        &[],
    ),
    op(
        "GET",
        "/api/v1/presets/{name}",
        "get_preset",
        "One preset",
        None,
        (200, Some("Preset")),
        &[404],
    ),
    op(
        "POST",
        "/api/v1/analysis",
        "analysis",
        "Linear analysis of a configuration (stateless)",
        Some("AnalysisRequest"),
        (200, Some("Analysis")),
        &[400, 413, 422],
    ),
    op(
        "POST",
        "/api/v1/runs/simulate",
        "simulate",
        "Run a session's configuration, or a preset with `config` merged over it (RFC 7396), as fast as possible and record it",
        Some("SimulateRequestPatch"),
        (201, Some("SimulateResponse")),
        &[400, 404, 413, 422, 503],
    ),
    Operation {
        query: &[(
            "session",
            "string",
            "file the run under this session (one the caller may drive): its design model is the run's, the prior an identification starts from (default: none, Table 1's)",
        )],
        description: IMPORT_DESCRIPTION,
        ..op(
            "POST",
            "/api/v1/runs/import",
            "import_run",
            "Import a trajectory recorded elsewhere (CSV) as a finished run",
            Some("csv"),
            (201, Some("RunInfo")),
            &[400, 403, 404, 413, 422, 503],
        )
    },
    Operation {
        query: &[
            ("session", "string", "only runs of this session"),
            (
                "limit",
                r#"{"type":"integer","minimum":1,"maximum":1000}"#,
                "page size (1..=1000, default 50)",
            ),
            (
                "offset",
                r#"{"type":"integer","minimum":0,"maximum":9223372036854775807}"#,
                "runs to skip (default 0)",
            ),
        ],
        ..op(
            "GET",
            "/api/v1/runs",
            "list_runs",
            "Recorded runs, newest first",
            None,
            (200, Some("RunList")),
            &[400],
        )
    },
    op(
        "GET",
        "/api/v1/runs/{id}",
        "get_run",
        "One recorded run",
        None,
        (200, Some("RunInfo")),
        &[404],
    ),
    Operation {
        query: &[(
            "format",
            r#"{"type":"string","enum":["csv","json","mcap"]}"#,
            "csv (default), json or mcap",
        )],
        ..op(
            "GET",
            "/api/v1/runs/{id}/samples",
            "run_samples",
            "Every sample of a run as CSV, JSON or MCAP, streamed from the store (two \
             exports at a time: a third gets 503 with Retry-After; a client that reads \
             nothing for 30 s is cut off)",
            None,
            (200, Some("samples")),
            &[400, 404, 503],
        )
    },
    // telemetry: the WebSocket streams.
    Operation {
        query: STREAM_QUERY,
        description: STREAM_DESCRIPTION,
        ..op(
            "GET",
            "/api/v1/sessions/{id}/stream",
            "session_stream",
            "WebSocket: the session's live telemetry and operator commands",
            None,
            (101, Some("stream")),
            &[400, 404, 426],
        )
    },
    // foxglove: the Foxglove WebSocket protocol.
    Operation {
        query: super::foxglove::OPENAPI_QUERY,
        description: super::foxglove::OPENAPI_DESCRIPTION,
        ..op(
            "GET",
            "/foxglove",
            "foxglove",
            "WebSocket (subprotocol foxglove.websocket.v1): every session as a Foxglove channel",
            None,
            (101, Some("websocket")),
            &[400, 426],
        )
    },
];

const STREAM_QUERY: &[(&str, &str, &str)] = &[
    (
        "batch_hz",
        r#"{"type":"number","minimum":0.1,"maximum":1000}"#,
        "messages per second, 0.1..=1000 (default 50), counted in loop periods",
    ),
    (
        "decimation",
        r#"{"type":"integer","minimum":1,"maximum":4294967295}"#,
        "send the samples whose k is a multiple of N (default 1: every sample)",
    ),
    (
        "fields",
        "string",
        "comma-separated: k, t, x, x_hat, y, r, u, ns (server timestamp), all (default: k,t,x,x_hat,y,r,u)",
    ),
    (
        "queue",
        r#"{"type":"integer","minimum":1,"maximum":4096}"#,
        "messages the server keeps for this client before dropping the oldest, 1..=4096 (default 64)",
    ),
    (
        "observations",
        "boolean",
        "external controller: also send each period's {\"type\":\"observation\",\"k\",\"t\",\"y\",\"x_hat\",\"r\",\"server_ns\"} at once (not batched); answer with {\"type\":\"torque\",\"k\",\"u\"} (no ack; late or stale torques are counted in …/stats)",
    ),
];

const STREAM_DESCRIPTION: &str = "Upgrades to a WebSocket (JSON text messages; every message \
has `v`, the schema version, and `type`). The server first sends `subscribed` (ReplyMsg: the options in \
force), then `frames` (TelemetryMsg / FramesMsg: `seq`, `session`, `run`, `t0`, `k0`, `ns` = when \
the loop produced the last sample, Unix ns, and `samples` with the chosen fields), `event` \
(EventMsg: `run_started`, `state_changed` (paused/running), `run_ended` (finished, \
stopped with its reason, e.g. `e-stop`, or faulted with the fault), `session_closed`) and \
`dropped` (DroppedMsg: `count` messages this client lost because it read too slowly; \
its queue drops the oldest frames, never the loop's deadline or another client's stream). \
`seq` counts the messages of one subscription without gaps. The client may send \
(ClientMsg): `{\"type\":\"subscribe\",\"batch_hz\":…,\"decimation\":…,\"fields\":\"x,u\",\"queue\":…}` \
(replaces the subscription; `seq` restarts), `{\"type\":\"set_reference\",\"theta1\":…}` (new \
final θ1, rad), `{\"type\":\"estop\"}` (zero torque now; the run ends as stopped, reason \
`e-stop`) and `{\"type\":\"torque\",\"k\":…,\"u\":…}` (external controllers). Commands are \
answered with `ack` or `error` (ReplyMsg); a malformed message gets `error` and the socket \
stays open. The server pings every 5 s and drops a client silent for 20 s or whose send \
blocks for 10 s. External controllers: ObservationMsg (ExternalMsg) out, TorqueCmd in. \
The same documents are published over zenoh. The Foxglove WebSocket \
protocol (`foxglove.websocket.v1`) is served at `/foxglove`: one JSON channel \
`/pendulab/<session>/state` per session.";

/// The component schemas: every wire type, each `…Patch` form, and one hand-written one.
fn components() -> Map<String, Value> {
    let mut g = SchemaGenerator::new(SchemaSettings::draft2020_12().with(|s| {
        s.definitions_path = "/components/schemas".into();
        s.meta_schema = None;
    }));
    // Roots: every body, response and stream message; their parts come along.
    let _ = (
        g.subschema_for::<RunConfig>(),
        g.subschema_for::<CreateSession>(),
        g.subschema_for::<SessionConfig>(),
        g.subschema_for::<SessionInfo>(),
        g.subschema_for::<SessionList>(),
        g.subschema_for::<SessionFrame>(),
        g.subschema_for::<SessionStats>(),
        g.subschema_for::<SimulateRequest>(),
        g.subschema_for::<SimulateResponse>(),
        g.subschema_for::<RunInfo>(),
        g.subschema_for::<RunList>(),
        g.subschema_for::<Sample>(),
        g.subschema_for::<AnalysisRequest>(),
        g.subschema_for::<Analysis>(),
        g.subschema_for::<Problem>(),
        g.subschema_for::<Preset>(),
        g.subschema_for::<PresetList>(),
        g.subschema_for::<pendulab_protocol::rig::CreateDevice>(),
        g.subschema_for::<pendulab_protocol::rig::DeviceInfo>(),
        g.subschema_for::<pendulab_protocol::rig::DeviceList>(),
    );
    let _ = (
        g.subschema_for::<pendulab_protocol::access::CreateToken>(),
        g.subschema_for::<pendulab_protocol::access::CreatedToken>(),
        g.subschema_for::<pendulab_protocol::access::TokenList>(),
        g.subschema_for::<pendulab_protocol::access::WhoAmI>(),
        g.subschema_for::<pendulab_protocol::rig::LeaseRequest>(),
        g.subschema_for::<pendulab_protocol::rig::LeaseInfo>(),
        g.subschema_for::<pendulab_protocol::health::Health>(),
        g.subschema_for::<pendulab_protocol::sites::SiteList>(),
        g.subschema_for::<pendulab_protocol::sites::NodeInfo>(),
    );
    let _ = (
        g.subschema_for::<TelemetryMsg>(),
        g.subschema_for::<ClientMsg>(),
        g.subschema_for::<ReplyMsg>(),
        g.subschema_for::<StreamMsg>(),
        g.subschema_for::<ExternalMsg>(),
        g.subschema_for::<ObservationMsg>(),
        g.subschema_for::<TorqueCmd>(),
    );
    let _ = (
        g.subschema_for::<pendulab_protocol::study::StudyRequest>(),
        g.subschema_for::<pendulab_protocol::study::StudyInfo>(),
        g.subschema_for::<pendulab_protocol::study::StudyList>(),
        g.subschema_for::<pendulab_protocol::study::StudyProgress>(),
        g.subschema_for::<pendulab_protocol::study::PointResult>(),
    );
    let _ = (
        g.subschema_for::<pendulab_protocol::identify::IdentifyOptions>(),
        g.subschema_for::<pendulab_protocol::identify::IdentifyJob>(),
    );
    let mut c = g.take_definitions(true);
    for name in ["CreateSession", "SimulateRequest", "SessionConfig"] {
        add_patch(&mut c, name);
    }
    if let Some(Value::Object(spec)) = c.get_mut("ControllerSpec") {
        spec.insert("description".into(), json!(CONTROLLER_DESCRIPTION));
    }
    c.insert(
        "OpenApi".into(),
        json!({"type": "object", "description": "An OpenAPI 3.1 document"}),
    );
    c
}

const CONTROLLER_DESCRIPTION: &str = "The controller, tagged by `kind`. `external`: the \
operator's own controller in the loop. Each period k the server publishes an observation \
(ObservationMsg; WebSocket stream clients that subscribed with `observations`; zenoh key \
`pendulab/<node>/sessions/<id>/observation`) and waits until `deadline_us` after the period's \
start (< loop.ts) for the torque of that k (WebSocket `{\"type\":\"torque\",\"k\",\"u\"}`, zenoh \
put TorqueCmd `{\"k\",\"u\"}` on `…/cmd/torque`). A late or missing torque takes the `fallback` \
(`hold`: last torque, `zero`, `lqr`: the server's scheduled LQR with `rho`, `eta` on its EKF \
estimate); torques for another k are ignored. Counters and round-trip latency: GET …/stats → \
`external`.";

/// Adds `{name}Patch`, the merge-patch form of component `name` (and of every component
/// it refers to), and returns its name; a component that does not exist is returned as is.
fn add_patch(defs: &mut Map<String, Value>, name: &str) -> String {
    let patch_name = format!("{name}Patch");
    if defs.contains_key(&patch_name) {
        return patch_name;
    }
    let Some(schema) = defs.get(name).cloned() else {
        return name.to_string();
    };
    // A plain enum or scalar has no members to leave out: its own schema serves.
    if !["properties", "$ref", "anyOf", "oneOf", "allOf"]
        .iter()
        .any(|k| schema.get(k).is_some())
    {
        return name.to_string();
    }
    defs.insert(patch_name.clone(), json!(true)); // a guard against cycles
    let patch = partial(schema, defs);
    defs.insert(patch_name.clone(), patch);
    patch_name
}

/// The merge-patch form of one schema: nothing required, every member nullable, `oneOf`
/// relaxed to `anyOf` (a partial variant may match several), references to `…Patch`.
/// Array items keep the full schema: a patch replaces an array whole.
fn partial(schema: Value, defs: &mut Map<String, Value>) -> Value {
    let Value::Object(mut m) = schema else {
        return schema;
    };
    m.remove("required");
    if let Some(one) = m.remove("oneOf") {
        m.insert("anyOf".into(), one);
    }
    if let Some(Value::String(r)) = m.get("$ref") {
        if let Some(target) = r.strip_prefix(REF_PREFIX).map(str::to_string) {
            let patched = add_patch(defs, &target);
            m.insert("$ref".into(), json!(format!("{REF_PREFIX}{patched}")));
        }
    }
    for key in ["anyOf", "allOf"] {
        if let Some(Value::Array(branches)) = m.remove(key) {
            let branches: Vec<Value> = branches.into_iter().map(|b| partial(b, defs)).collect();
            m.insert(key.into(), Value::Array(branches));
        }
    }
    if let Some(Value::Object(props)) = m.remove("properties") {
        let props: Map<String, Value> = props
            .into_iter()
            .map(|(k, p)| (k, json!({"anyOf": [partial(p, defs), {"type": "null"}]})))
            .collect();
        m.insert("properties".into(), Value::Object(props));
    }
    Value::Object(m)
}

fn reference(name: &str) -> Value {
    json!({"$ref": format!("{REF_PREFIX}{name}")})
}

fn success(ok: Option<&str>) -> Value {
    match ok {
        None => json!({"description": "done, no body"}),
        Some("text") => {
            json!({"description": "ok", "content": {"text/plain": {"schema": {"type": "string"}}}})
        }
        Some("samples") => json!({"description": "the samples", "content": {
            "text/csv": {"schema": {"type": "string"}},
            "application/json": {"schema": {"type": "array", "items": reference("Sample")}},
            "application/x-mcap": {"schema": {"type": "string", "format": "binary"}},
        }}),
        Some("points") => json!({"description": "the study's points", "content": {
            "text/csv": {"schema": {"type": "string"}},
            "application/json": {"schema": {"type": "array", "items": reference("PointResult")}},
        }}),
        Some("stream") => json!({
            "description": "switching protocols: a WebSocket (see the operation's description). \
                The server sends StreamMsg (TelemetryMsg or ReplyMsg) and, to clients that asked \
                for `observations`, ExternalMsg; the client sends ClientMsg.",
            "x-websocket-messages": {
                "server": [reference("StreamMsg"), reference("ExternalMsg")],
                "client": reference("ClientMsg"),
            },
        }),
        Some("websocket") => {
            json!({"description": "switching protocols: a WebSocket (see the operation's description)"})
        }
        Some(name) => {
            json!({"description": "ok", "content": {"application/json": {"schema": reference(name)}}})
        }
    }
}

fn error_text(status: u16) -> &'static str {
    match status {
        400 => "malformed body or query",
        404 => "no such session, run, preset, device or study",
        409 => "invalid in the current state (the body names it)",
        413 => "body over the size limit",
        415 => "a missing or wrong Content-Type (bodies are application/json; PATCH takes application/merge-patch+json; an import takes text/csv)",
        422 => "validation failed; `errors` names each field",
        426 => "not a WebSocket upgrade request",
        401 => "no token, or a bad, expired or revoked one (`WWW-Authenticate: Bearer`)",
        403 => "the token's role may not do this, it is another owner's session, or the request came from a foreign page (Origin)",
        429 => "a limit was reached (a rate limit says when to retry in `Retry-After`)",
        503 => "busy or shutting down",
        _ => "error",
    }
}

/// The path parameters of a template such as `/api/v1/presets/{name}`.
fn path_params(path: &str) -> impl Iterator<Item = &str> {
    path.split('/')
        .filter_map(|seg| seg.strip_prefix('{').and_then(|s| s.strip_suffix('}')))
}

/// The request body's media type of an operation.
fn body_media_type(method: &str) -> &'static str {
    if method == "PATCH" {
        "application/merge-patch+json"
    } else {
        "application/json"
    }
}

/// Every documented operation: [`OPERATIONS`], [`DEVICE_OPERATIONS`],
/// [`ACCESS_OPERATIONS`], [`STUDY_OPERATIONS`] and [`SITE_OPERATIONS`].
pub fn operations() -> impl Iterator<Item = &'static Operation> {
    OPERATIONS
        .iter()
        .chain(DEVICE_OPERATIONS)
        .chain(ACCESS_OPERATIONS)
        .chain(STUDY_OPERATIONS)
        .chain(IDENTIFY_OPERATIONS)
        .chain(SITE_OPERATIONS)
}

const IDENTIFY_DESCRIPTION: &str = "Fits the run's design model (`params`) to its recording by least squares on the model's linear-in-parameters form (docs/identification.md): nine base parameters (M11, M22, m2r2, m1r1_m2l1, ir, d1, d2, cf1, cf2) from the measured angles (Savitzky–Golay) and the torque, each with its standard error, the regressor's condition number, the RMS torque residual, predicted-versus-measured series, and `params`, a parameter block ready for `PUT /api/v1/sessions/{id}/params`. A parameter the run does not excite is held at the prior and named with its reason; if one of the four rigid-body ones is, the fit fails. The body is IdentifyOptions (`{}` for the defaults). 202 with the job (poll GET /api/v1/identify/{job}); `?wait=true` answers 200 with the ended job, or 422 naming each parameter that could not be identified (`identify.M22`, …) and why. 409 while the run is still recording; 422 for options out of range or a run too short; 429 with two fits running.";

const IMPORT_DESCRIPTION: &str = "The body is a CSV file (`Content-Type: text/csv`, at most 32 MiB): pendulab's own export (`t`, `y1`, `y2`, `u`, the speeds `omega1`, `omega2` and `u2` when present) or RealAIGym's trajectory layout (`time, pos1, pos2, vel1, vel2, tau_con1, tau_con2`, and `pos_meas*`, `vel_meas*`, `tau_meas*` where present, which win; angles relative from hanging, converted to pendulab's absolute ones). Rows keep their own times (irregular sampling is kept), and the torque at A is kept beside the samples: an identification of the run uses both joints' torque, and its CSV export carries it as `u2`. The run is `kind` `imported`, `state` `finished`, `plant` `imported:<layout>`; its samples' state, estimate and reference columns all hold the recorded angles and speeds. A malformed file is a 422 whose error (field `csv`) names the line and column and the rule; nothing is stored then, and a stored run is wholly there (one transaction). 201 with the run and its `Location`.";

/// identification: the operations of `super::identify`.
const IDENTIFY_OPERATIONS: &[Operation] = &[
    Operation {
        query: &[(
            "wait",
            r#"{"type":"boolean"}"#,
            "answer once the fit has ended (default false)",
        )],
        description: IDENTIFY_DESCRIPTION,
        ..op(
            "POST",
            "/api/v1/runs/{id}/identify",
            "identify_run",
            "Identify the model's base parameters from a recorded run (a job)",
            Some("IdentifyOptions"),
            (202, Some("IdentifyJob")),
            &[400, 404, 409, 413, 422, 429, 503],
        )
    },
    op(
        "GET",
        "/api/v1/identify/{id}",
        "get_identification",
        "One identification job: state, progress and, once done, the result",
        None,
        (200, Some("IdentifyJob")),
        &[404],
    ),
    op(
        "POST",
        "/api/v1/identify/{id}/cancel",
        "cancel_identification",
        "Cancel an identification job (an ended one is left as it is)",
        None,
        (200, Some("IdentifyJob")),
        &[404],
    ),
];

/// The zenoh network's nodes and a remote session's stream.
const SITE_OPERATIONS: &[Operation] = &[
    Operation {
        description: "Every node whose liveliness token `pendulab/<node>` is on the zenoh \
network, asked now (nothing cached), each with its session list (`pendulab/<node>/sessions`), \
its rigs and the base URL of its own API and dashboard (`pendulab/<node>/info`, the node's \
`--public-url`). A node that stops leaves at once; one that dies or is cut off leaves within \
zenoh's lease (10 s by default). A node that does not answer a query within 1 s is listed \
with `error` saying which. Under `--no-zenoh` the list is this node alone (`zenoh`: false).",
        ..op(
            "GET",
            "/api/v1/sites",
            "list_sites",
            "Every node of the zenoh network, with its rigs and sessions",
            None,
            (200, Some("SiteList")),
            &[503],
        )
    },
    Operation {
        query: &[(
            "queue",
            r#"{"type":"integer","minimum":1,"maximum":4096}"#,
            "messages held for a slow reader before the newest are dropped (default 256)",
        )],
        description: "Upgrades to a read-only WebSocket of session `id` of node `node`, fed \
from zenoh: the TelemetryMsg JSON the owning node puts on `…/telemetry` and `…/events` (every \
sample, at that node's zenoh batch rate), and `dropped` notices for messages this reader lost. \
Commands are refused with an `error` message: they go to the owning node's own API, with a \
token of that node. Closed normally (1000) when the session's liveliness token goes. A token \
in the Authorization header or `{\"type\":\"auth\",\"token\":…}` first; an observer's is enough.",
        ..op(
            "GET",
            "/api/v1/sites/{node}/sessions/{id}/stream",
            "site_session_stream",
            "WebSocket: a remote session's live telemetry, read-only",
            None,
            (101, Some("websocket")),
            &[400, 404, 426, 503],
        )
    },
];

const STUDY_DESCRIPTION: &str = "A design study: a base run (`preset` or `base`, optionally \
a `rig` by materials) swept over `axes` (l1, l2, m1, m2, material1/2, section1/2, rho, eta, \
u_max, dwell_s, rule, step_rad, noise_std, seed; the rig's d1, d2, cf1, cf2, ir, gr in the \
design model and the simulated truth alike; plant_m1, plant_m2, plant_l1, plant_l2, plant_d1, \
plant_d2, plant_cf1, plant_cf2, plant_ir in the truth only: `from`/`to`/`count` or a list), with \
`seeds_per_point` runs per point (seeds innermost; the first axis outermost) and, with \
`bisect`, each point's smallest successful torque limit found by bisection on u_max to \
`tol_nm` (an axis or bisection over u_max sets both `loop.u_max` and a swing_up's \
`u_max_nm`). At most 100000 points (422 naming `axes`); one study runs at a time, a few \
wait behind it (429 beyond). Points run on the server's study pool (low priority; never the \
real-time shards). **Success rule** per point: no fault (link 2 inside the envelope, every \
number finite), the run reached its end, θ1 settled into the 1° band around its final value \
at least 1 s before the end and stayed there, and link 2 ends within 1° of upright; a torque \
limit clips u and the rule judges what the clipping did. Per point: max |u|, RMS u, the \
motor's net work ∫uω1 dt and ∫|uω1| dt, settling time, max |θ2 − π/2|, saturated periods, \
the largest controllability condition number of [Γ ΦΓ Φ²Γ Φ³Γ] over the schedule's \
linearization points, and min u_max. The summary (when done or cancelled): the feasible set \
at `feasible_at_nm`, the least-torque point, and the paper's trade-offs (heavier m2 needs \
more torque and is better conditioned; longer links need more torque) judged along the \
study's own axes. Progress: GET …/{id}, the WebSocket …/{id}/events, and zenoh \
`pendulab/<node>/studies/<id>/progress` (StudyProgress).";

/// studies: the design-study operations of `super::studies`.
const STUDY_OPERATIONS: &[Operation] = &[
    Operation {
        description: STUDY_DESCRIPTION,
        ..op(
            "POST",
            "/api/v1/studies",
            "create_study",
            "Start a design study (202: queued; `Location` is the study)",
            Some("StudyRequest"),
            (202, Some("StudyInfo")),
            &[400, 413, 415, 422, 503],
        )
    },
    Operation {
        query: &[
            (
                "limit",
                r#"{"type":"integer","minimum":1,"maximum":1000}"#,
                "page size (1..=1000, default 50)",
            ),
            (
                "offset",
                r#"{"type":"integer","minimum":0,"maximum":9223372036854775807}"#,
                "studies to skip (default 0)",
            ),
        ],
        ..op(
            "GET",
            "/api/v1/studies",
            "list_studies",
            "Studies, newest first, a page at a time (`total` counts them all)",
            None,
            (200, Some("StudyList")),
            &[400],
        )
    },
    op(
        "GET",
        "/api/v1/studies/{id}",
        "get_study",
        "One study: progress (done/total, points/s, ETA) and, once ended, its summary",
        None,
        (200, Some("StudyInfo")),
        &[404],
    ),
    op(
        "POST",
        "/api/v1/studies/{id}/cancel",
        "cancel_study",
        "Cancel a study (its owner or an admin); finished points are kept and summarized",
        None,
        (200, Some("StudyInfo")),
        &[404, 503],
    ),
    Operation {
        query: &[(
            "format",
            r#"{"type":"string","enum":["csv","json"]}"#,
            "csv (default) or json",
        )],
        ..op(
            "GET",
            "/api/v1/studies/{id}/results",
            "study_results",
            "The study's stored points as CSV (index, one column per axis, seed, metrics, error) or a JSON array of PointResult",
            None,
            (200, Some("points")),
            &[400, 404],
        )
    },
    Operation {
        description: "Upgrades to a WebSocket of StudyProgress JSON text messages: the current progress at once, then one per stored chunk and state change; closed normally (1000) once the study has ended. A token in the Authorization header or `{\"type\":\"auth\",\"token\":…}` first.",
        ..op(
            "GET",
            "/api/v1/studies/{id}/events",
            "study_events",
            "WebSocket: the study's progress events",
            None,
            (101, Some("websocket")),
            &[404, 426],
        )
    },
];

/// Operations that need no token (the rest need `Authorization: Bearer`).
fn is_public(o: &Operation) -> bool {
    let method = axum::http::Method::from_bytes(o.method.as_bytes()).unwrap_or_default();
    super::auth::need(&method, o.path) == super::auth::Need::Public
}

/// access: the token and identity operations of `super::tokens`.
const ACCESS_OPERATIONS: &[Operation] = &[
    Operation {
        description: "Admin only. The response carries the secret (`plb_…`) this once; the server keeps only its SHA-256. The name must be unique among live tokens: it names the sessions the holder owns.",
        ..op(
            "POST",
            "/api/v1/tokens",
            "create_token",
            "Mint a token with a name, a role (observer, operator, admin) and an optional lifetime",
            Some("CreateToken"),
            (201, Some("CreatedToken")),
            &[400, 413, 415, 422],
        )
    },
    op(
        "GET",
        "/api/v1/tokens",
        "list_tokens",
        "List live tokens (never their secrets); admin only",
        None,
        (200, Some("TokenList")),
        &[],
    ),
    Operation {
        description: "Admin only. The token is refused from the next request on; its open WebSockets are closed with code 1008.",
        ..op(
            "DELETE",
            "/api/v1/tokens/{id}",
            "revoke_token",
            "Revoke a token",
            None,
            (204, None),
            &[404],
        )
    },
    op(
        "GET",
        "/api/v1/whoami",
        "whoami",
        "The caller as the server sees them: name, role, and whether auth is on",
        None,
        (200, Some("WhoAmI")),
        &[],
    ),
];

/// The whole document.
pub fn document() -> Value {
    let mut paths = Map::new();
    for o in operations() {
        let mut params: Vec<Value> = Vec::new();
        for name in path_params(o.path) {
            params.push(
                json!({"name": name, "in": "path", "required": true, "schema": {"type": "string"}}),
            );
        }
        for (name, ty, description) in o.query {
            let schema = if ty.starts_with('{') {
                serde_json::from_str(ty).unwrap_or_else(|_| json!({}))
            } else {
                json!({"type": ty})
            };
            params.push(json!({"name": name, "in": "query", "required": false, "description": description, "schema": schema}));
        }
        let mut responses = Map::new();
        responses.insert(o.ok.0.to_string(), success(o.ok.1));
        for (status, component) in o.also_ok {
            responses.insert(status.to_string(), success(Some(component)));
        }
        let public = is_public(o);
        let access: &[u16] = if public { &[] } else { &[401, 403, 429] };
        // Every body is read by one extractor, which answers 415 to a missing or foreign
        // Content-Type before it reads a byte, whatever the operation.
        let media: &[u16] = if o.body.is_some() { &[415] } else { &[] };
        for e in o.errors.iter().chain(media).chain(access) {
            responses.insert(
                e.to_string(),
                json!({"description": error_text(*e), "content": {"application/problem+json": {"schema": reference("Problem")}}}),
            );
        }
        let mut operation = json!({
            "operationId": o.id,
            "summary": o.summary,
            "parameters": params,
            "responses": responses,
        });
        if !o.description.is_empty() {
            operation["description"] = json!(o.description);
        }
        if public {
            operation["security"] = json!([]);
        }
        if let Some(body) = o.body {
            let mut content = Map::new();
            if body == "csv" {
                content.insert("text/csv".into(), json!({"schema": {"type": "string"}}));
            } else {
                content.insert(
                    body_media_type(o.method).into(),
                    json!({"schema": reference(body)}),
                );
            }
            operation["requestBody"] = json!({"required": !o.body_optional, "content": content});
        }
        let item = paths.entry(o.path.to_string()).or_insert_with(|| json!({}));
        item[o.method.to_ascii_lowercase()] = operation;
    }
    json!({
        "openapi": "3.1.0",
        "jsonSchemaDialect": "https://json-schema.org/draft/2020-12/schema",
        "info": {
            "title": "pendulab",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Remote lab for rotary inverted pendulums: sessions, the 1 kHz loop, recorded runs.",
        },
        "paths": paths,
        "security": [{"bearer": []}],
        "components": {
            "schemas": components(),
            "securitySchemes": {"bearer": {
                "type": "http",
                "scheme": "bearer",
                "description": "A token `plb_…` from POST /api/v1/tokens, or the first start's `<data dir>/admin.token`. Roles: observer reads and streams; operator creates and drives their own sessions; admin does everything. WebSockets take it in the Authorization header, or as the first message `{\"type\":\"auth\",\"token\":…}`.",
            }},
        },
    })
}

/// devices: the operations of `super::devices` (and the session e-stop).
const DEVICE_OPERATIONS: &[Operation] = &[
        op(
            "POST",
            "/api/v1/devices",
            "create_device",
            "Register a rig (transport URL, calibration overrides, limits) and open its link",
            Some("CreateDevice"),
            (201, Some("DeviceInfo")),
            &[400, 413, 422, 503],
        ),
        op(
            "GET",
            "/api/v1/devices",
            "list_devices",
            "List rigs",
            None,
            (200, Some("DeviceList")),
            &[],
        ),
        op(
            "GET",
            "/api/v1/devices/{id}",
            "get_device",
            "A rig: link state, rates, last-seen age, error counts, its Hello",
            None,
            (200, Some("DeviceInfo")),
            &[404],
        ),
        op(
            "DELETE",
            "/api/v1/devices/{id}",
            "delete_device",
            "Remove a rig (refused while a session uses it)",
            None,
            (204, None),
            &[404, 409],
        ),
        op(
            "POST",
            "/api/v1/devices/{id}/connect",
            "connect_device",
            "Reopen a rig's link and wait for its Hello",
            None,
            (200, Some("DeviceInfo")),
            &[404, 409, 503],
        ),
        op(
            "POST",
            "/api/v1/sessions/{id}/estop",
            "estop_session",
            "Emergency stop: zero torque at the next period (then Disable to a rig); ends as stopped, reason e-stop",
            None,
            (200, Some("SessionInfo")),
            &[404, 409, 503],
        ),
        Operation {
            also_ok: &[(202, "LeaseInfo")],
            body_optional: true,
            description: "Operator or above. 200: the caller holds the rig (new, or renewed from now) until `expires_at_ms`. 202: someone else holds it; the caller is queued (`position`, from 1) with `estimate_at_ms`. The next in the queue gets the rig when the lease ends or is released. Only the holder (below admin) may create or start a session on the rig; a run still going when the lease ends is stopped with zero torque, reason `lease expired`. The body may be empty (15 minutes).",
            ..op(
                "POST",
                "/api/v1/devices/{id}/lease",
                "lease_device",
                "Hold a rig for some minutes (1..=240, default 15), renew it, or queue for it",
                Some("LeaseRequest"),
                (200, Some("LeaseInfo")),
                &[400, 404, 413, 415, 422],
            )
        },
        op(
            "GET",
            "/api/v1/devices/{id}/lease",
            "get_device_lease",
            "A rig's booking: holder, expiry, queue, and the caller's place",
            None,
            (200, Some("LeaseInfo")),
            &[404],
        ),
        op(
            "DELETE",
            "/api/v1/devices/{id}/lease",
            "release_device_lease",
            "Give the rig back or leave its queue (an admin ends whoever's lease it is); a run under it stops",
            None,
            (200, Some("LeaseInfo")),
            &[404],
        ),
];

#[cfg(test)]
mod tests {
    use super::*;

    fn refs(v: &Value, out: &mut Vec<String>) {
        match v {
            Value::Object(m) => {
                if let Some(Value::String(r)) = m.get("$ref") {
                    out.push(r.clone());
                }
                m.values().for_each(|x| refs(x, out));
            }
            Value::Array(a) => a.iter().for_each(|x| refs(x, out)),
            _ => {}
        }
    }

    #[test]
    fn every_ref_resolves_under_components() {
        let doc = document();
        let mut all = Vec::new();
        refs(&doc, &mut all);
        assert!(all.len() > 50, "{}", all.len());
        for r in all {
            let name = r.strip_prefix(REF_PREFIX).unwrap_or_else(|| panic!("{r}"));
            assert!(
                doc["components"]["schemas"][name].is_object(),
                "{r} does not resolve"
            );
        }
    }

    #[test]
    fn every_query_schema_is_a_schema() {
        let doc = document();
        for item in doc["paths"]
            .as_object()
            .into_iter()
            .flat_map(|m| m.values())
        {
            for op in item.as_object().into_iter().flat_map(|m| m.values()) {
                for p in op["parameters"].as_array().into_iter().flatten() {
                    assert!(p["schema"]["type"].is_string(), "{p}");
                }
            }
        }
    }

    #[test]
    fn schemas_follow_serde() {
        let c = components();
        // Optional fields are not required; nullable ones admit null.
        let params = &c["PendulumParams"];
        let required: Vec<&str> = params["required"]
            .as_array()
            .map(|a| a.iter().filter_map(Value::as_str).collect())
            .unwrap_or_default();
        assert!(
            required.contains(&"m1") && !required.contains(&"i_g2"),
            "{params}"
        );
        assert_eq!(params["additionalProperties"], false);
        let settling = c["RunSummary"]["properties"]["settling_time_s"].to_string();
        assert!(settling.contains("null"), "{settling}");
        // serde renames.
        assert!(c["RunConfig"]["properties"]["loop"].is_object());
        assert!(c["Problem"]["properties"]["type"].is_object());
        // Partial documents: nothing required, down to the parts.
        assert!(c["PendulumParamsPatch"].get("required").is_none());
        assert!(c["CreateSessionPatch"]["properties"]["preset"].is_object());
    }
}
