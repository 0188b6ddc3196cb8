//! The HTTP API: the router, its layers and the handlers.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::{DefaultBodyLimit, Path, Query, State};
use axum::http::{header, Method, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post, put, MethodRouter};
use axum::{Extension, Json, Router};
use pendulab_control::closed_loop::{simulate, LoopCore};
use pendulab_protocol::session::{
    AnalysisRequest, CreateSession, SessionList, SimulateRequest, SimulateResponse,
};
use pendulab_protocol::{
    ControllerSpec, LoopSpec, Maneuver, PendulumParams, RunConfig, SensorSpec, SessionState,
    ValidationErrors, SCHEMA_VERSION,
};
use serde::Deserialize;
use tokio::sync::Semaphore;

use crate::metrics::Metrics;
use crate::plant::PlantKind;
use crate::problem::{ApiError, ApiJson, BodyLimit};
use crate::session::{check_config, Part, PutOutcome, Sessions};
use crate::store::{now_ms, RunKind, Store, StoreMsg};

/// What every handler sees.
#[derive(Clone)]
pub struct AppState {
    /// The sessions.
    pub sessions: Arc<Sessions>,
    /// The run store.
    pub store: Arc<Store>,
    /// Request and batch counters.
    pub metrics: Arc<Metrics>,
    /// This node's name.
    pub node: Arc<str>,
    /// Longest run, in periods.
    pub max_run_steps: u64,
    /// Batch runs in flight at most (one per core): the blocking pool is not a CPU limit.
    pub batch_permits: Arc<Semaphore>,
    /// The OpenAPI document, built once.
    pub openapi: Arc<serde_json::Value>,
}

/// The router plus the list of (method, path) it registered, for the OpenAPI check.
pub struct Api {
    router: Router<AppState>,
    /// Every registered route, as `METHOD path`.
    pub routes: Vec<(String, String)>,
}

impl Api {
    fn add(mut self, method: Method, path: &str, handler: MethodRouter<AppState>) -> Self {
        self.routes.push((method.to_string(), path.to_string()));
        self.router = self.router.route(path, handler);
        self
    }
}

fn routes() -> Api {
    let s = "/api/v1/sessions/{id}";
    Api {
        router: Router::new(),
        routes: Vec::new(),
    }
    .add(Method::GET, "/healthz", get(healthz))
    .add(Method::GET, "/metrics", get(metrics))
    .add(Method::GET, "/api/v1/openapi.json", get(openapi))
    .add(Method::POST, "/api/v1/sessions", post(create_session))
    .add(Method::GET, "/api/v1/sessions", get(list_sessions))
    .add(Method::GET, s, get(get_session))
    .add(Method::DELETE, s, delete(delete_session))
    .add(Method::PUT, "/api/v1/sessions/{id}/params", put(put_params))
    .add(
        Method::PUT,
        "/api/v1/sessions/{id}/controller",
        put(put_controller),
    )
    .add(
        Method::PUT,
        "/api/v1/sessions/{id}/maneuver",
        put(put_maneuver),
    )
    .add(Method::PUT, "/api/v1/sessions/{id}/sensor", put(put_sensor))
    .add(Method::PUT, "/api/v1/sessions/{id}/loop", put(put_loop))
    .add(Method::POST, "/api/v1/sessions/{id}/start", post(start))
    .add(Method::POST, "/api/v1/sessions/{id}/stop", post(stop))
    .add(Method::POST, "/api/v1/sessions/{id}/pause", post(pause))
    .add(Method::POST, "/api/v1/sessions/{id}/resume", post(resume))
    .add(Method::POST, "/api/v1/sessions/{id}/reset", post(reset))
    .add(Method::GET, "/api/v1/sessions/{id}/state", get(frame))
    .add(Method::GET, "/api/v1/sessions/{id}/stats", get(stats))
    .add(
        Method::GET,
        "/api/v1/sessions/{id}/analysis",
        get(session_analysis),
    )
    .add(Method::POST, "/api/v1/analysis", post(analysis))
    .add(Method::POST, "/api/v1/runs/simulate", post(simulate_run))
    .add(Method::GET, "/api/v1/runs", get(list_runs))
    .add(Method::GET, "/api/v1/runs/{id}", get(get_run))
    .add(Method::GET, "/api/v1/runs/{id}/samples", get(run_samples))
    // telemetry: WebSocket streams.
    .add(
        Method::GET,
        "/api/v1/sessions/{id}/stream",
        get(crate::ws::stream),
    )
    // foxglove: the Foxglove WebSocket protocol.
    .add(Method::GET, "/foxglove", get(crate::foxglove::serve))
}

/// Every (method, path) the router serves.
pub fn served_routes() -> Vec<(String, String)> {
    routes().routes
}

/// The application: routes, auth hook, metrics, body limit, a problem for unknown routes.
pub fn router(state: AppState, max_body_bytes: usize) -> Router {
    routes()
        .router
        .fallback(|| async {
            ApiError::NotFound {
                what: "route",
                id: "(no such route)".into(),
            }
        })
        .layer(axum::middleware::from_fn(crate::auth::layer))
        .layer(DefaultBodyLimit::max(max_body_bytes))
        .layer(Extension(BodyLimit(max_body_bytes)))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            crate::metrics::layer,
        ))
        .with_state(state)
}

type ApiResult<T> = Result<T, ApiError>;

async fn healthz(State(st): State<AppState>) -> Json<serde_json::Value> {
    Json(serde_json::json!({"status": "ok", "node": &*st.node}))
}

async fn metrics(State(st): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        crate::metrics::render(&st),
    )
        .into_response()
}

async fn openapi(State(st): State<AppState>) -> Json<serde_json::Value> {
    Json((*st.openapi).clone())
}

async fn create_session(
    State(st): State<AppState>,
    ApiJson(req): ApiJson<CreateSession>,
) -> ApiResult<(StatusCode, Json<pendulab_protocol::session::SessionInfo>)> {
    Ok((StatusCode::CREATED, Json(st.sessions.create(req)?)))
}

async fn list_sessions(State(st): State<AppState>) -> ApiResult<Json<SessionList>> {
    Ok(Json(SessionList {
        sessions: st.sessions.list()?,
    }))
}

async fn get_session(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.sessions.get(&id)?).into_response())
}

async fn delete_session(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult<StatusCode> {
    st.sessions.delete(&id)?;
    Ok(StatusCode::NO_CONTENT)
}

async fn put_part(st: AppState, id: String, part: Part) -> ApiResult<Response> {
    match st.sessions.put(&id, part)? {
        PutOutcome::Done(info) => Ok(Json(info).into_response()),
        PutOutcome::Target { commands, config } => {
            Ok(Json(st.sessions.set_target(&id, commands, *config).await?).into_response())
        }
    }
}

async fn put_params(
    State(st): State<AppState>,
    Path(id): Path<String>,
    ApiJson(p): ApiJson<PendulumParams>,
) -> ApiResult<Response> {
    put_part(st, id, Part::Params(p)).await
}

async fn put_controller(
    State(st): State<AppState>,
    Path(id): Path<String>,
    ApiJson(c): ApiJson<ControllerSpec>,
) -> ApiResult<Response> {
    put_part(st, id, Part::Controller(c)).await
}

async fn put_maneuver(
    State(st): State<AppState>,
    Path(id): Path<String>,
    ApiJson(m): ApiJson<Maneuver>,
) -> ApiResult<Response> {
    put_part(st, id, Part::Maneuver(m)).await
}

async fn put_sensor(
    State(st): State<AppState>,
    Path(id): Path<String>,
    ApiJson(s): ApiJson<SensorSpec>,
) -> ApiResult<Response> {
    put_part(st, id, Part::Sensor(s)).await
}

async fn put_loop(
    State(st): State<AppState>,
    Path(id): Path<String>,
    ApiJson(l): ApiJson<LoopSpec>,
) -> ApiResult<Response> {
    put_part(st, id, Part::Loop(l)).await
}

async fn start(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.sessions.start(&id).await?).into_response())
}

async fn stop(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.sessions.stop(&id).await?).into_response())
}

async fn pause(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.sessions.pause_resume(&id, true)?).into_response())
}

async fn resume(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.sessions.pause_resume(&id, false)?).into_response())
}

async fn reset(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.sessions.reset(&id)?).into_response())
}

async fn frame(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.sessions.frame(&id)?).into_response())
}

async fn stats(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    Ok(Json(st.sessions.stats(&id)?).into_response())
}

async fn run_analysis(cfg: RunConfig, theta1: Option<f64>) -> ApiResult<Response> {
    let a = tokio::task::spawn_blocking(move || pendulab_control::analysis::analyze(&cfg, theta1))
        .await
        .map_err(|e| ApiError::Internal(format!("analysis task: {e}")))?
        .map_err(|e| ApiError::Control(e.to_string()))?;
    Ok(Json(a).into_response())
}

async fn session_analysis(
    State(st): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let cfg = st.sessions.config(&id)?;
    check_config(&cfg, u64::MAX)?;
    run_analysis(cfg, None).await
}

async fn analysis(ApiJson(req): ApiJson<AnalysisRequest>) -> ApiResult<Response> {
    check_config(&req.config, u64::MAX)?;
    if let Some(t) = req.theta1 {
        let mut e = ValidationErrors::new();
        let two_pi = 2.0 * std::f64::consts::PI;
        e.range(
            "theta1",
            t,
            pendulab_protocol::validate::Bound::Incl(-two_pi),
            pendulab_protocol::validate::Bound::Incl(two_pi),
        );
        e.into_result()?;
    }
    run_analysis(req.config, req.theta1).await
}

/// Samples per recorder batch of a batch run.
const BATCH_SAMPLES: usize = 2_000;

async fn simulate_run(
    State(st): State<AppState>,
    ApiJson(req): ApiJson<SimulateRequest>,
) -> ApiResult<Response> {
    let (cfg, session_id) = match (req.session, req.config) {
        (Some(_), Some(_)) => {
            let mut e = ValidationErrors::new();
            e.push("session", "give either session or config, not both");
            return Err(e.into());
        }
        (Some(id), None) => (st.sessions.config(&id)?, Some(id)),
        (None, Some(cfg)) => (cfg, None),
        (None, None) => (RunConfig::default(), None),
    };
    check_config(&cfg, st.max_run_steps)?;
    let _permit = st
        .batch_permits
        .clone()
        .acquire_owned()
        .await
        .map_err(|_| ApiError::Unavailable("shutting down".into()))?;
    let store = st.store.clone();
    let (run_id, summary, ack) =
        tokio::task::spawn_blocking(move || batch(&store, cfg, session_id))
            .await
            .map_err(|e| ApiError::Internal(format!("batch task: {e}")))??;
    match tokio::time::timeout(Duration::from_secs(60), ack).await {
        Ok(Ok(Ok(()))) => {}
        Ok(Ok(Err(e))) => return Err(ApiError::Internal(format!("recording the run: {e}"))),
        Ok(Err(_)) | Err(_) => {
            return Err(ApiError::Internal(
                "the run store did not confirm the run".into(),
            ))
        }
    }
    st.metrics
        .batch_runs
        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    st.metrics
        .batch_steps
        .fetch_add(summary.steps, std::sync::atomic::Ordering::Relaxed);
    let body = SimulateResponse {
        v: SCHEMA_VERSION,
        run_id,
        summary,
    };
    Ok((StatusCode::CREATED, Json(body)).into_response())
}

type BatchResult = (
    String,
    pendulab_protocol::RunSummary,
    tokio::sync::oneshot::Receiver<Result<(), String>>,
);

/// One batch run on a worker thread: design check, record start, simulate with samples
/// streamed to the recorder (waiting for room: nothing is dropped), record the end.
fn batch(store: &Store, cfg: RunConfig, session_id: Option<String>) -> ApiResult<BatchResult> {
    LoopCore::new(&cfg).map_err(|e| ApiError::Control(e.to_string()))?;
    let tx = store
        .handle()
        .map_err(|e| ApiError::Unavailable(e.to_string()))?;
    let run_id = uuid::Uuid::new_v4().to_string();
    let closed = |_| ApiError::Unavailable("the run store is closed".into());
    tx.send_blocking(StoreMsg::RunStart {
        id: run_id.clone(),
        session_id,
        kind: RunKind::Batch,
        plant: PlantKind::Simulated.as_str().into(),
        started_ms: now_ms(),
        config: Box::new(cfg.clone()),
    })
    .map_err(closed)?;
    let lost = Mutex::new(false);
    let mut buf = Vec::with_capacity(BATCH_SAMPLES);
    let result = simulate(&cfg, |s| {
        buf.push(*s);
        if buf.len() >= BATCH_SAMPLES {
            let samples = std::mem::replace(&mut buf, Vec::with_capacity(BATCH_SAMPLES));
            if tx
                .send_blocking(StoreMsg::Samples {
                    run_id: run_id.clone(),
                    samples,
                })
                .is_err()
            {
                if let Ok(mut l) = lost.lock() {
                    *l = true;
                }
            }
        }
    });
    if !buf.is_empty() {
        tx.send_blocking(StoreMsg::Samples {
            run_id: run_id.clone(),
            samples: buf,
        })
        .map_err(closed)?;
    }
    if lost.lock().map(|l| *l).unwrap_or(true) {
        return Err(ApiError::Unavailable(
            "the run store closed during the run".into(),
        ));
    }
    let (summary, state, reason) = match result {
        Ok(s) => {
            let state = if s.diverged {
                SessionState::Faulted
            } else {
                SessionState::Finished
            };
            let reason = s.divergence.clone();
            (s, state, reason)
        }
        Err(e) => return Err(ApiError::Control(e.to_string())),
    };
    let (ack_tx, ack_rx) = tokio::sync::oneshot::channel();
    tx.send_blocking(StoreMsg::RunEnd {
        id: run_id.clone(),
        state,
        reason,
        ended_ms: now_ms(),
        summary: Box::new(summary.clone()),
        ack: Some(ack_tx),
    })
    .map_err(closed)?;
    Ok((run_id, summary, ack_rx))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RunsQuery {
    session: Option<String>,
    limit: Option<u64>,
    offset: Option<u64>,
}

fn bad_query(e: impl std::fmt::Display) -> ApiError {
    ApiError::BadBody {
        status: StatusCode::BAD_REQUEST,
        detail: e.to_string(),
        field: None,
    }
}

async fn read<T: Send + 'static>(
    st: &AppState,
    f: impl FnOnce(crate::store::Reader) -> Result<T, crate::store::StoreError> + Send + 'static,
) -> ApiResult<T> {
    let store = st.store.clone();
    tokio::task::spawn_blocking(move || store.reader().and_then(f))
        .await
        .map_err(|e| ApiError::Internal(format!("read task: {e}")))?
        .map_err(|e| ApiError::Internal(e.to_string()))
}

async fn list_runs(
    State(st): State<AppState>,
    q: Result<Query<RunsQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(bad_query)?;
    let limit = q.limit.unwrap_or(50);
    if !(1..=1000).contains(&limit) {
        return Err(bad_query("limit must satisfy 1 <= limit <= 1000"));
    }
    let offset = q.offset.unwrap_or(0);
    let list = read(&st, move |r| {
        r.list_runs(q.session.as_deref(), limit, offset)
    })
    .await?;
    Ok(Json(list).into_response())
}

async fn get_run(State(st): State<AppState>, Path(id): Path<String>) -> ApiResult<Response> {
    let key = id.clone();
    match read(&st, move |r| r.run(&key)).await? {
        Some(run) => Ok(Json(run).into_response()),
        None => Err(ApiError::NotFound { what: "run", id }),
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SamplesQuery {
    format: Option<String>,
}

async fn run_samples(
    State(st): State<AppState>,
    Path(id): Path<String>,
    q: Result<Query<SamplesQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(bad_query)?;
    let format = q.format.unwrap_or_else(|| "csv".into());
    if !matches!(format.as_str(), "csv" | "json" | "mcap") {
        return Err(bad_query("format must be one of: csv, json, mcap"));
    }
    let key = id.clone();
    let found = read(&st, move |r| {
        let Some(run) = r.run(&key)? else {
            return Ok(None);
        };
        Ok(Some((run, r.samples(&key)?)))
    })
    .await?;
    let Some((run, samples)) = found else {
        return Err(ApiError::NotFound { what: "run", id });
    };
    let run_name = run.id.clone();
    let disposition = |ext: &str| format!("attachment; filename=\"run-{run_name}.{ext}\"");
    match format.as_str() {
        "json" => Ok(Json(samples).into_response()),
        "mcap" => {
            let bytes = tokio::task::spawn_blocking(move || crate::export::mcap(&run, &samples))
                .await
                .map_err(|e| ApiError::Internal(format!("export task: {e}")))?
                .map_err(|e| ApiError::Internal(e.to_string()))?;
            let d = disposition("mcap");
            Ok((
                [
                    (header::CONTENT_TYPE, "application/x-mcap".to_string()),
                    (header::CONTENT_DISPOSITION, d),
                ],
                bytes,
            )
                .into_response())
        }
        _ => {
            let d = disposition("csv");
            let text = crate::export::csv(&samples);
            Ok((
                [
                    (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
                    (header::CONTENT_DISPOSITION, d),
                ],
                text,
            )
                .into_response())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_served_route_is_documented_and_back() {
        let doc = crate::openapi::document();
        let served = served_routes();
        for (m, p) in &served {
            assert!(
                doc["paths"][p.as_str()][m.to_ascii_lowercase()].is_object(),
                "{m} {p} is served but not in the OpenAPI document"
            );
        }
        for o in crate::openapi::OPERATIONS {
            assert!(
                served.iter().any(|(m, p)| m == o.method && p == o.path),
                "{} {} is documented but not served",
                o.method,
                o.path
            );
        }
    }
}
