//! The OpenAPI 3.1 document, generated from the route table in [`OPERATIONS`] and from the
//! wire types themselves.
//!
//! The protocol crate stays free of HTTP libraries, so its types carry no OpenAPI derive;
//! each component schema here is derived from a fully populated value of the real type
//! (every optional field filled in), so a renamed or added field changes the document.
//! [`super::router`] records every route it registers, and a test checks that the
//! two lists agree.

use pendulab_protocol::external::ExternalStats;
use pendulab_protocol::session::{
    AnalysisRequest, CreateSession, Percentiles, RunInfo, RunList, SessionFrame, SessionInfo,
    SessionList, SessionStats, SimulateRequest, SimulateResponse,
};
use pendulab_protocol::{
    Analysis, ControllerSpec, ExternalSpec, FieldError, LoopSpec, LqgSpec, LqrSpec, Maneuver,
    OpenLoopSpec, PendulumParams, PolePlacementSpec, Problem, RunConfig, RunSummary, Sample,
    SensorSpec, SessionState, SCHEMA_VERSION,
};
use serde::Serialize;
use serde_json::{json, Map, Value};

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
    /// Request body component, if any.
    pub body: Option<&'static str>,
    /// Success status and its component (`None`: no body; `"text"`: text/plain).
    pub ok: (u16, Option<&'static str>),
    /// Error statuses that return a Problem.
    pub errors: &'static [u16],
    /// Query parameters: name, type, description.
    pub query: &'static [(&'static str, &'static str, &'static str)],
    /// Longer description (Markdown), empty for none.
    pub description: &'static str,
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
    }
}

const MUT: &[u16] = &[400, 404, 409, 413, 422];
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
        "Create a session (missing parts are Table 1)",
        Some("CreateSession"),
        (201, Some("SessionInfo")),
        &[400, 413, 422, 429],
    ),
    op(
        "GET",
        "/api/v1/sessions",
        "list_sessions",
        "List sessions",
        None,
        (200, Some("SessionList")),
        &[],
    ),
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
        TRANSITION,
    ),
    op(
        "POST",
        "/api/v1/sessions/{id}/resume",
        "resume_session",
        "paused → running",
        None,
        (200, Some("SessionInfo")),
        TRANSITION,
    ),
    op(
        "POST",
        "/api/v1/sessions/{id}/reset",
        "reset_session",
        "finished | stopped | faulted → idle",
        None,
        (200, Some("SessionInfo")),
        TRANSITION,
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
        "Run a session's or a given configuration as fast as possible and record it",
        Some("SimulateRequest"),
        (201, Some("SimulateResponse")),
        &[400, 404, 413, 422, 503],
    ),
    Operation {
        query: &[
            ("session", "string", "only runs of this session"),
            ("limit", "integer", "page size (1..=1000, default 50)"),
            ("offset", "integer", "runs to skip (default 0)"),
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
        query: &[("format", "string", "csv (default), json or mcap")],
        ..op(
            "GET",
            "/api/v1/runs/{id}/samples",
            "run_samples",
            "Every sample of a run as CSV, JSON or MCAP",
            None,
            (200, Some("samples")),
            &[400, 404],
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
            (101, Some("websocket")),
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
        "number",
        "messages per second, 0.1..=1000 (default 50), counted in loop periods",
    ),
    (
        "decimation",
        "integer",
        "send the samples whose k is a multiple of N (default 1: every sample)",
    ),
    (
        "fields",
        "string",
        "comma-separated: k, t, x, x_hat, y, r, u, ns (server timestamp), all (default: k,t,x,x_hat,y,r,u)",
    ),
    (
        "queue",
        "integer",
        "messages the server keeps for this client before dropping the oldest, 1..=4096 (default 64)",
    ),
    (
        "observations",
        "boolean",
        "external controller: also send each period's {\"type\":\"observation\",\"k\",\"t\",\"y\",\"x_hat\",\"r\",\"server_ns\"} at once (not batched); answer with {\"type\":\"torque\",\"k\",\"u\"} (no ack; late or stale torques are counted in …/stats)",
    ),
];

const STREAM_DESCRIPTION: &str = "Upgrades to a WebSocket (JSON text messages; every message \
has `v`, the schema version, and `type`). The server first sends `subscribed` (the options in \
force), then `frames` (schema TelemetryFrames: `seq`, `session`, `run`, `t0`, `k0`, `ns` = when \
the loop produced the last sample, Unix ns, and `samples` with the chosen fields), `event` \
(TelemetryEvent: `run_started`, `state_changed` (paused/running), `run_ended` (finished, \
stopped with its reason, e.g. `e-stop`, or faulted with the fault), `session_closed`) and \
`dropped` (TelemetryDropped: `count` messages this client lost because it read too slowly; \
its queue drops the oldest frames, never the loop's deadline or another client's stream). \
`seq` counts the messages of one subscription without gaps. The client may send \
(StreamCommand): `{\"type\":\"subscribe\",\"batch_hz\":…,\"decimation\":…,\"fields\":\"x,u\",\"queue\":…}` \
(replaces the subscription; `seq` restarts), `{\"type\":\"set_reference\",\"theta1\":…}` (new \
final θ1, rad), `{\"type\":\"estop\"}` (zero torque now; the run ends as stopped, reason \
`e-stop`) and `{\"type\":\"torque\",\"k\":…,\"u\":…}` (external controllers). Commands are \
answered with `ack` or `error` (StreamReply); a malformed message gets `error` and the socket \
stays open. The server pings every 5 s and drops a client silent for 20 s or whose send \
blocks for 10 s. The same documents are published over zenoh. The Foxglove WebSocket \
protocol (`foxglove.websocket.v1`) is served at `/foxglove`: one JSON channel \
`/pendulab/<session>/state` per session.";

/// A JSON Schema of the shape of `v`: types, properties and array items.
fn shape(v: &Value) -> Value {
    match v {
        Value::Null => json!({}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::Number(n) if n.is_f64() => json!({"type": "number"}),
        Value::Number(_) => json!({"type": "integer"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Array(a) => {
            json!({"type": "array", "items": a.first().map(shape).unwrap_or(json!({}))})
        }
        Value::Object(m) => {
            let props: Map<String, Value> = m.iter().map(|(k, v)| (k.clone(), shape(v))).collect();
            json!({"type": "object", "properties": props, "additionalProperties": false})
        }
    }
}

fn component<T: Serialize>(description: &str, example: &T) -> Value {
    let ex = serde_json::to_value(example).unwrap_or(Value::Null);
    let mut s = shape(&ex);
    if let Value::Object(m) = &mut s {
        m.insert("description".into(), json!(description));
        m.insert("example".into(), ex);
    }
    s
}

fn states() -> Value {
    json!({"type": "string", "enum": SessionState::ALL.iter().map(|s| s.as_str()).collect::<Vec<_>>()})
}

fn examples() -> (RunConfig, RunSummary, Sample) {
    let cfg = RunConfig {
        loop_: LoopSpec {
            u_max: Some(5.0),
            ..LoopSpec::default()
        },
        ..RunConfig::default()
    };
    let summary = RunSummary {
        steps: 25_000,
        duration_s: 25.0,
        max_abs_u: 1.9,
        rms_u: 1.1,
        saturated_steps: 0,
        settling_time_s: Some(14.2),
        max_theta2_dev: 0.02,
        final_state: [2.356, 0.0, std::f64::consts::FRAC_PI_2, 0.0],
        diverged: false,
        divergence: Some("only present when diverged".into()),
    };
    let sample = Sample {
        k: 1,
        t: 0.001,
        x: [0.78, 0.0, 1.57, 0.0],
        x_hat: [0.78, 0.0, 1.57, 0.0],
        y: [0.78, 1.57],
        r: [0.78, 0.0, 1.57, 0.0],
        u: 1.2,
    };
    (cfg, summary, sample)
}

fn components() -> Map<String, Value> {
    let (cfg, summary, sample) = examples();
    let m44 = vec![vec![0.0; 4]; 4];
    let analysis = Analysis {
        v: SCHEMA_VERSION,
        theta1: 2.356,
        u0: -0.5,
        ts: 0.001,
        f: m44.clone(),
        g: vec![vec![0.0]; 4],
        phi: m44.clone(),
        gamma: vec![vec![0.0]; 4],
        h: vec![vec![1.0, 0.0, 0.0, 0.0], vec![0.0, 0.0, 1.0, 0.0]],
        open_loop_poles_s: vec![[0.0, 0.0]; 4],
        k: vec![0.0; 4],
        closed_loop_poles: vec![[0.9, 0.0]; 4],
        closed_loop_poles_s: vec![[-2.0, 0.0]; 4],
        riccati_residual: Some(1e-12),
        controllability_rank: 4,
        controllability_condition: 10.0,
        observability_rank: 4,
        observability_condition: 10.0,
        kalman_gain: vec![vec![0.0; 2]; 4],
        controller: "lqg".into(),
    };
    let session = SessionInfo {
        v: SCHEMA_VERSION,
        id: "3f1c…".into(),
        state: SessionState::Idle,
        reason: Some("why the last run stopped or faulted".into()),
        plant: "simulated".into(),
        real_time_factor: 1.0,
        config: cfg.clone(),
        run_id: Some("9a2b…".into()),
        created_at_ms: 1_700_000_000_000,
    };
    let run = RunInfo {
        v: SCHEMA_VERSION,
        id: "9a2b…".into(),
        session_id: Some("3f1c…".into()),
        kind: "batch".into(),
        plant: "simulated".into(),
        state: SessionState::Finished,
        reason: Some("why it stopped or faulted".into()),
        started_at_ms: 1_700_000_000_000,
        ended_at_ms: Some(1_700_000_000_500),
        samples: 25_000,
        config: cfg.clone(),
        summary: Some(summary.clone()),
    };
    let pct = Percentiles {
        p50: 1000.0,
        p99: 1010.0,
        max: 1050.0,
    };
    let mut c = Map::new();
    let mut add = |name: &str, v: Value| {
        c.insert(name.to_string(), v);
    };
    add(
        "RunConfig",
        component(
            "A whole experiment; every part optional (Table 1 defaults)",
            &cfg,
        ),
    );
    add(
        "PendulumParams",
        component(
            "Physical parameters, SI units (g, i_o1, i_g2 optional)",
            &PendulumParams {
                i_o1: Some(0.009),
                i_g2: Some(0.00375),
                ..PendulumParams::default()
            },
        ),
    );
    let kinds = [
        ControllerSpec::Lqr(LqrSpec::default()),
        ControllerSpec::Lqg(LqgSpec::default()),
        ControllerSpec::PolePlacement(PolePlacementSpec::default()),
        ControllerSpec::OpenLoop(OpenLoopSpec { u: 0.0 }),
        ControllerSpec::External(ExternalSpec::default()),
    ];
    add(
        "ControllerSpec",
        json!({
            "description": "The controller, tagged by `kind`. `external`: the operator's own \
                controller in the loop. Each period k the server publishes an observation \
                `{\"v\":1,\"type\":\"observation\",\"session\",\"k\",\"t\",\"y\",\"x_hat\",\"r\",\"server_ns\"}` \
                (WebSocket stream clients that subscribed with `observations`; zenoh key \
                `pendulab/<node>/sessions/<id>/observation`) and waits until `deadline_us` \
                after the period's start (< loop.ts) for the torque of that k (WebSocket \
                `{\"type\":\"torque\",\"k\",\"u\"}`, zenoh put `{\"k\",\"u\"}` on `…/cmd/torque`). \
                A late or missing torque takes the `fallback` (`hold`: last torque, `zero`, \
                `lqr`: the server's scheduled LQR with `rho`, `eta` on its EKF estimate); \
                torques for another k are ignored. Counters and round-trip latency: \
                GET …/stats → `external`.",
            "oneOf": kinds.iter().map(|k| component(k.kind(), k)).collect::<Vec<_>>(),
            "discriminator": {"propertyName": "kind"},
        }),
    );
    add(
        "Maneuver",
        component(
            "Initial state, final equilibrium, gain schedule, duration",
            &Maneuver::default(),
        ),
    );
    add(
        "SensorSpec",
        component("Simulated sensor noise and seed", &SensorSpec::default()),
    );
    add(
        "LoopSpec",
        component(
            "Sampling period, sub-steps, torque limit, safety envelope",
            &cfg.loop_,
        ),
    );
    add(
        "CreateSession",
        component(
            "A new session; every part optional",
            &CreateSession {
                plant: Some("simulated".into()),
                params: Some(cfg.params),
                controller: Some(cfg.controller.clone()),
                maneuver: Some(cfg.maneuver.clone()),
                sensor: Some(cfg.sensor.clone()),
                loop_: Some(cfg.loop_.clone()),
                real_time_factor: Some(1.0),
            },
        ),
    );
    let mut s = component("A session", &session);
    s["properties"]["state"] = states();
    add("SessionInfo", s);
    add(
        "SessionList",
        component(
            "Sessions, oldest first",
            &SessionList {
                sessions: vec![session.clone()],
            },
        ),
    );
    let frame = SessionFrame {
        v: SCHEMA_VERSION,
        state: SessionState::Running,
        k: Some(sample.k),
        t: Some(sample.t),
        x: Some(sample.x),
        x_hat: Some(sample.x_hat),
        y: Some(sample.y),
        r: Some(sample.r),
        u: Some(sample.u),
    };
    let mut s = component(
        "The latest frame (fields absent before the first step)",
        &frame,
    );
    s["properties"]["state"] = states();
    add("SessionFrame", s);
    add(
        "SessionStats",
        component(
            "Loop timing; `external` (external controllers only): observations published, \
             torques applied (`commands`), periods left to the fallback (`fallbacks`: late or \
             missing torque), ignored torques (`late_commands` after the deadline, \
             `stale_commands` for another k, `duplicate_commands`), and the round trip \
             observation published → torque received (`rtt_us`, µs)",
            &SessionStats {
                v: SCHEMA_VERSION,
                steps: 2000,
                wall_s: 2.0,
                target_period_us: 1000.0,
                period_us: pct,
                lateness_us: pct,
                deadline_misses: 0,
                skipped_periods: 0,
                queue_drops: 0,
                recorder_backlog: 0,
                external: Some(ExternalStats {
                    observations: 2000,
                    observation_drops: 0,
                    commands: 1990,
                    fallbacks: 10,
                    late_commands: 8,
                    stale_commands: 0,
                    duplicate_commands: 0,
                    rtt_us: Percentiles {
                        p50: 150.0,
                        p99: 420.0,
                        max: 900.0,
                    },
                }),
            },
        ),
    );
    add(
        "SimulateRequest",
        component(
            "Exactly one of session or config (neither: Table 1)",
            &SimulateRequest {
                session: Some("3f1c…".into()),
                config: Some(cfg.clone()),
            },
        ),
    );
    add(
        "SimulateResponse",
        component(
            "A recorded batch run",
            &SimulateResponse {
                v: SCHEMA_VERSION,
                run_id: "9a2b…".into(),
                summary: summary.clone(),
            },
        ),
    );
    add("RunSummary", component("How a run went", &summary));
    let mut s = component("A recorded run", &run);
    s["properties"]["state"] = states();
    add("RunInfo", s);
    add(
        "RunList",
        component(
            "A page of runs",
            &RunList {
                runs: vec![run],
                total: 1,
                limit: 50,
                offset: 0,
            },
        ),
    );
    add("Sample", component("One control period", &sample));
    add(
        "AnalysisRequest",
        component(
            "A configuration and an optional equilibrium θ1",
            &AnalysisRequest {
                config: cfg.clone(),
                theta1: Some(2.356),
            },
        ),
    );
    add(
        "Analysis",
        component(
            "Linearization, discretization, gains, poles, ranks",
            &analysis,
        ),
    );
    let mut s = component(
        "RFC 9457 problem (application/problem+json)",
        &Problem {
            type_: "https://pendulab.invalid/problems/validation".into(),
            title: "Invalid configuration".into(),
            status: 422,
            detail: "params.m1: must satisfy 0 < value <= 1000".into(),
            errors: vec![FieldError {
                field: "params.m1".into(),
                message: "must satisfy 0 < value <= 1000".into(),
            }],
            state: Some(SessionState::Running),
        },
    );
    s["properties"]["state"] = states();
    add("Problem", s);
    telemetry_components(&mut add, &sample);
    add(
        "Health",
        component("Liveness", &json!({"status": "ok", "node": "lab-1"})),
    );
    add(
        "OpenApi",
        json!({"type": "object", "description": "An OpenAPI 3.1 document"}),
    );
    device_components(&mut c); // devices
    c
}

fn reference(name: &str) -> Value {
    json!({"$ref": format!("#/components/schemas/{name}")})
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
        404 => "no such session, run or device",
        409 => "invalid in the current state (the body names it)",
        413 => "body over the size limit",
        426 => "not a WebSocket upgrade request",
        422 => "validation failed; `errors` names each field",
        429 => "a limit was reached",
        503 => "busy or shutting down",
        _ => "error",
    }
}

/// Every documented operation: [`OPERATIONS`] and [`DEVICE_OPERATIONS`].
pub fn operations() -> impl Iterator<Item = &'static Operation> {
    OPERATIONS.iter().chain(DEVICE_OPERATIONS)
}

/// The whole document.
pub fn document() -> Value {
    let mut paths = Map::new();
    for o in operations() {
        let mut params: Vec<Value> = Vec::new();
        if o.path.contains("{id}") {
            params.push(
                json!({"name": "id", "in": "path", "required": true, "schema": {"type": "string"}}),
            );
        }
        for (name, ty, description) in o.query {
            params.push(json!({"name": name, "in": "query", "required": false, "description": description, "schema": {"type": ty}}));
        }
        let mut responses = Map::new();
        responses.insert(o.ok.0.to_string(), success(o.ok.1));
        for e in o.errors {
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
        if let Some(body) = o.body {
            operation["requestBody"] = json!({"required": true, "content": {"application/json": {"schema": reference(body)}}});
        }
        let item = paths.entry(o.path.to_string()).or_insert_with(|| json!({}));
        item[o.method.to_ascii_lowercase()] = operation;
    }
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "pendulab",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Remote lab for rotary inverted pendulums: sessions, the 1 kHz loop, recorded runs.",
        },
        "paths": paths,
        "components": {"schemas": components()},
    })
}

/// telemetry: example-derived schemas of the stream's messages.
fn telemetry_components(add: &mut impl FnMut(&str, Value), sample: &Sample) {
    use pendulab_protocol::telemetry::{
        ClientMsg, DroppedMsg, EventKind, EventMsg, FrameSample, FramesMsg, ReplyMsg,
        SubscribeRequest, TelemetryMsg,
    };
    let frames = TelemetryMsg::Frames(FramesMsg {
        v: SCHEMA_VERSION,
        seq: 12,
        session: "3f1c…".into(),
        run: "9a2b…".into(),
        t0: sample.t,
        k0: sample.k,
        ns: 1_700_000_000_000_000_000,
        samples: vec![FrameSample {
            k: Some(sample.k),
            t: Some(sample.t),
            x: Some(sample.x),
            x_hat: Some(sample.x_hat),
            y: Some(sample.y),
            r: Some(sample.r),
            u: Some(sample.u),
            ns: Some(1_700_000_000_000_000_000),
        }],
    });
    add(
        "TelemetryFrames",
        component(
            "A batch of samples (only the subscribed fields present)",
            &frames,
        ),
    );
    let event = TelemetryMsg::Event(EventMsg {
        v: SCHEMA_VERSION,
        seq: 13,
        session: "3f1c…".into(),
        event: EventKind::RunEnded,
        run: Some("9a2b…".into()),
        state: SessionState::Stopped,
        reason: Some("e-stop".into()),
        steps: Some(2000),
        ns: 1_700_000_000_000_000_000,
    });
    let mut e = component("A state change of the session or its run", &event);
    e["properties"]["state"] = states();
    e["properties"]["event"] = json!({"type": "string", "enum": ["run_started", "state_changed", "run_ended", "session_closed"]});
    add("TelemetryEvent", e);
    add(
        "TelemetryDropped",
        component(
            "Messages this client lost (its queue was full)",
            &TelemetryMsg::Dropped(DroppedMsg {
                v: SCHEMA_VERSION,
                seq: 14,
                count: 3,
            }),
        ),
    );
    let commands = [
        ClientMsg::Subscribe(SubscribeRequest {
            batch_hz: Some(50.0),
            decimation: Some(1),
            fields: Some(pendulab_protocol::telemetry::Fields::all()),
            queue: Some(64),
        }),
        ClientMsg::SetReference { theta1: 2.0 },
        ClientMsg::Estop {},
        ClientMsg::Torque { k: 1234, u: 0.5 },
    ];
    add(
        "StreamCommand",
        json!({
            "description": "What a client may send on the stream, tagged by `type`",
            "oneOf": commands.iter().map(|c| component(c.name(), c)).collect::<Vec<_>>(),
            "discriminator": {"propertyName": "type"},
        }),
    );
    let replies = [
        ReplyMsg::Subscribed {
            v: SCHEMA_VERSION,
            session: "3f1c…".into(),
            batch_hz: 50.0,
            decimation: 1,
            fields: pendulab_protocol::telemetry::Fields::all(),
            queue: 64,
        },
        ReplyMsg::Ack {
            v: SCHEMA_VERSION,
            command: "estop".into(),
        },
        ReplyMsg::Error {
            v: SCHEMA_VERSION,
            message: "malformed command: …".into(),
        },
    ];
    add(
        "StreamReply",
        json!({
            "description": "The server's answers on the stream, tagged by `type`",
            "oneOf": replies.iter().map(|r| component("reply", r)).collect::<Vec<_>>(),
            "discriminator": {"propertyName": "type"},
        }),
    );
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
];

/// devices: the device documents' schemas, and `CreateSession.plant`'s two forms.
fn device_components(c: &mut Map<String, Value>) {
    use pendulab_protocol::rig::{
        CreateDevice, DeviceHello, DeviceInfo, DeviceLinkStats, DeviceList,
    };
    let create = CreateDevice {
        url: "udp://127.0.0.1:9000".into(),
        name: Some("rig 1".into()),
        offset_rad: Some([0.0, 0.0]),
        sign: Some([1.0, 1.0]),
        torque_sign: Some(1.0),
        torque_limit_nm: Some(2.0),
        max_measurement_age_ms: Some(20.0),
        crc_burst: Some(10),
    };
    let info = DeviceInfo {
        v: pendulab_protocol::SCHEMA_VERSION,
        id: "5d0e…".into(),
        name: create.name.clone(),
        url: create.url.clone(),
        link: "up".into(),
        link_detail: Some("why it is lost or down".into()),
        session: Some("3f1c…".into()),
        hello: Some(DeviceHello {
            firmware_version: 0x0001_0000,
            device_id: 1,
            counts_per_rev: [4096, 4096],
            torque_limit_nm: 5.0,
            max_rate_hz: 1000,
        }),
        fault: Some("watchdog".into()),
        last_seen_ms: Some(0.4),
        stats: DeviceLinkStats {
            measurement_rate_hz: 1000.0,
            heartbeat_rtt_us: Some(150),
            ..DeviceLinkStats::default()
        },
        config: create.clone(),
    };
    let mut info_schema = component("A rig and its link", &info);
    info_schema["properties"]["link"] =
        json!({"type": "string", "enum": ["connecting", "up", "lost", "down", "closed"]});
    let list = DeviceList {
        devices: vec![info.clone()],
    };
    c.insert(
        "CreateDevice".into(),
        component("A rig to register; only url is required", &create),
    );
    c.insert("DeviceInfo".into(), info_schema);
    c.insert("DeviceList".into(), component("Rigs, oldest first", &list));
    if let Some(p) = c.get_mut("CreateSession") {
        p["properties"]["plant"] = json!({"oneOf": [
            {"type": "string", "enum": ["simulated"]},
            {"type": "object", "additionalProperties": false, "required": ["kind"], "properties": {
                "kind": {"type": "string", "enum": ["simulated", "device"]},
                "device": {"type": "string", "description": "a registered device's id"},
            }},
        ]});
    }
}
