//! The HTTP adapter: the axum router, its layers and the handlers under `/api/v1`. Every
//! handler only translates: a request into a [`pendulab_lab::Lab`] call, the answer into
//! JSON, a [`pendulab_lab::LabError`] into a problem document.
//!
//! # Layout
//! Each module imports only from those listed above it.
//! - [`web`]: the dashboard's page and assets at `/` and `/assets/…`, embedded at build time.
//! - [`problem`]: RFC 9457 problem responses, the JSON body extractor and the RFC 7396
//!   merge-patch body extractor (its media type checked, 415 otherwise).
//! - [`metrics`]: `/metrics` in the Prometheus text format (sessions, loops, external
//!   controllers, devices), and the request counter.
//! - [`auth`]: the one check every request passes through: origin, token, the route's
//!   rule, session ownership, rate; and the WebSocket first-message login.
//! - [`tls`]: HTTPS: the certificate, key and client CA read into a rustls configuration.
//! - [`listen`]: the accept loop: a connection cap, a header-read (and idle) deadline,
//!   back-off on `EMFILE`, the TLS handshake.
//! - [`state`]: [`AppState`], what every handler sees.
//! - [`prefix`]: shortened ids in paths, rewritten to the full id before routing.
//! - [`routes`]: [`routes::Api`], the route table the handlers' modules add to.
//! - [`ws`]: the WebSocket stream of a session (`/api/v1/sessions/{id}/stream`).
//! - [`foxglove`]: the Foxglove WebSocket protocol at `/foxglove`.
//! - [`tokens`]: token management (`/api/v1/tokens`) and `/api/v1/whoami`.
//! - [`imports`]: runs recorded elsewhere, uploaded as CSV (`/api/v1/runs/import`).
//! - [`devices`]: the rigs' handlers (`/api/v1/devices`) and the session e-stop.
//! - [`sites`]: every node of the zenoh network (`/api/v1/sites`) and a remote session's
//!   read-only stream.
//! - [`studies`]: design studies (`/api/v1/studies`): create, list, get, cancel, results,
//!   and their progress WebSocket.
//! - [`openapi`]: the OpenAPI 3.1 document, assembled from the route table and the JSON
//!   Schemas the protocol types derive.
//! - this module: the route table, the router and the REST handlers; the test hooks
//!   (`/api/v1/test/…`), routed only under `--test-hooks`.

pub mod auth;
pub mod devices;
pub mod foxglove;
pub mod identify;
pub mod imports;
pub mod listen;
pub mod metrics;
pub mod openapi;
pub mod prefix;
pub mod problem;
pub mod routes;
pub mod sites;
pub mod state;
pub mod studies;
pub mod tls;
pub mod tokens;
pub mod web;
pub mod ws;

use axum::extract::{DefaultBodyLimit, Query, State};
use axum::http::{header, Method, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, patch, post, put};
use axum::{Extension, Json, Router};
use pendulab_lab::export::Format;
use pendulab_lab::session::Part;
use pendulab_protocol::session::{AnalysisRequest, CreateSession, SessionList, SimulateRequest};
use pendulab_protocol::{ControllerSpec, LoopSpec, Maneuver, PendulumParams, SensorSpec};
use serde::Deserialize;

use problem::{bad_query, ApiError, ApiJson, BodyLimit, MergePatch, PathParam};
use routes::Api;
pub use state::AppState;

fn routes() -> Api {
    let s = "/api/v1/sessions/{id}";
    Api::new()
        .add(Method::GET, "/healthz", get(healthz))
        .add(Method::GET, "/metrics", get(metrics))
        .add(Method::GET, "/api/v1/openapi.json", get(openapi))
        .add(Method::POST, "/api/v1/sessions", post(create_session))
        .add(Method::GET, "/api/v1/sessions", get(list_sessions))
        .add(Method::GET, s, get(get_session))
        .add(Method::DELETE, s, delete(delete_session))
        .add(Method::PATCH, s, patch(patch_session))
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
        .add(Method::GET, "/api/v1/presets", get(list_presets))
        .add(Method::GET, "/api/v1/presets/{name}", get(get_preset))
        .add(Method::POST, "/api/v1/analysis", post(analysis))
        .add(Method::POST, "/api/v1/runs/simulate", post(simulate_run))
        .add(Method::GET, "/api/v1/runs", get(list_runs))
        .add(Method::GET, "/api/v1/runs/{id}", get(get_run))
        .add(Method::GET, "/api/v1/runs/{id}/samples", get(run_samples))
        // telemetry: WebSocket streams.
        .add(Method::GET, "/api/v1/sessions/{id}/stream", get(ws::stream))
        // foxglove: the Foxglove WebSocket protocol.
        .add(Method::GET, "/foxglove", get(foxglove::serve))
        .with(devices::routes)
        .with(tokens::routes)
        .with(studies::routes)
        .with(identify::routes)
        .with(imports::routes)
        .with(sites::routes)
}

/// Every (method, path) the router serves.
pub fn served_routes() -> Vec<(String, String)> {
    routes().routes
}

/// test hooks: served only under `--test-hooks`, so neither the route table above nor
/// the OpenAPI document has them. `/api/v1/test/…` is outside every other rule of
/// [`auth::need`]: admin only.
fn test_hook_routes(api: Api) -> Api {
    api.add(
        Method::POST,
        "/api/v1/test/sessions/{id}/freeze",
        post(freeze),
    )
}

/// test hooks: `{"ms": N}` freezes the session's loop for N ms (1..=10000).
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct FreezeRequest {
    ms: u64,
}

impl pendulab_lab::body::BodyPrefix for FreezeRequest {
    const PREFIX: &'static str = "";
}

async fn freeze(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    ApiJson(req): ApiJson<FreezeRequest>,
) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.freeze(&id, req.ms)?).into_response())
}

/// The application: routes, auth hook, metrics, body limit, a problem for unknown routes
/// and for known paths asked with a method they do not take.
pub fn router(state: AppState, max_body_bytes: usize) -> Router {
    router_with(state, max_body_bytes, false)
}

/// [`router`], with the test hooks when `test_hooks`.
pub fn router_with(state: AppState, max_body_bytes: usize, test_hooks: bool) -> Router {
    let cors = cors(&state.auth.options().allowed_origins);
    let routes = if test_hooks {
        routes().with(test_hook_routes)
    } else {
        routes()
    };
    let resolve_ids = axum::middleware::from_fn_with_state(state.clone(), prefix::resolve);
    let page = web::router(state.sites.clone());
    let api = routes
        .into_router()
        .fallback(|| async { ApiError::not_found("route", "(no such route)") })
        // After every route: axum sets it on the routes registered so far. Its own 405
        // has an empty body; every refusal here is a problem document (`Allow` is kept).
        .method_not_allowed_fallback(not_allowed)
        .layer(axum::middleware::from_fn_with_state(state.clone(), guard))
        .layer(DefaultBodyLimit::max(max_body_bytes))
        .layer(Extension(BodyLimit(max_body_bytes)))
        .layer(axum::middleware::from_fn_with_state(
            state.metrics.clone(),
            metrics::layer,
        ))
        .with_state(state)
        // After the layers: the page loads before any token is given.
        .merge(page)
        .method_not_allowed_fallback(not_allowed);
    // Around the routed app, so routing sees the rewritten path (a layer on the router
    // itself runs after routing).
    let api = Router::new().fallback_service(api).layer(resolve_ids);
    // No CORS layer at all unless origins are allowed: it would answer every OPTIONS.
    match cors {
        Some(layer) => api.layer(layer),
        None => api,
    }
}

/// axum's own 405 has an empty body; every refusal here is a problem document (its
/// `Allow` header is kept).
async fn not_allowed(method: Method) -> ApiError {
    ApiError::MethodNotAllowed(format!(
        "this path does not take {method}; the Allow header lists what it takes"
    ))
}

/// CORS: off (no headers at all, so other sites' pages cannot read answers) unless
/// `--allowed-origins` names pages that may; those get the methods and the two headers
/// the API uses.
fn cors(origins: &[String]) -> Option<tower_http::cors::CorsLayer> {
    use tower_http::cors::{AllowOrigin, CorsLayer};
    let list: Vec<header::HeaderValue> = origins.iter().filter_map(|o| o.parse().ok()).collect();
    if list.is_empty() {
        return None;
    }
    let layer = CorsLayer::new()
        .allow_origin(AllowOrigin::list(list))
        .allow_methods([
            Method::GET,
            Method::POST,
            Method::PUT,
            Method::PATCH,
            Method::DELETE,
        ])
        .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE])
        .max_age(std::time::Duration::from_secs(600));
    Some(layer)
}

type ApiResult<T> = Result<T, ApiError>;

async fn guard(
    State(st): State<AppState>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    auth::guard(&st.auth, &st.lab, req, next).await
}

async fn healthz(State(st): State<AppState>) -> Json<pendulab_protocol::health::Health> {
    Json(pendulab_protocol::health::Health {
        status: "ok".into(),
        node: st.node.to_string(),
        rt: st.lab.rt_status().clone(),
    })
}

async fn metrics(State(st): State<AppState>) -> Response {
    use std::fmt::Write as _;
    use std::sync::atomic::Ordering::Relaxed;
    let mut text = metrics::render(&st.lab, &st.metrics, &st.node);
    let c = &st.conns;
    for (name, help, v) in [
        (
            "pendulab_connections_accepted_total",
            "Connections accepted.",
            c.accepted.load(Relaxed),
        ),
        (
            "pendulab_connections_refused_total",
            "Connections refused at the connection cap (503).",
            c.refused.load(Relaxed),
        ),
        (
            "pendulab_accept_errors_total",
            "Accept errors (e.g. out of file descriptors), each followed by a back-off.",
            c.accept_errors.load(Relaxed),
        ),
        (
            "pendulab_tls_handshakes_refused_total",
            "TLS handshakes that failed (untrusted or missing client certificate, not TLS) or timed out.",
            c.tls_refused.load(Relaxed),
        ),
    ] {
        let _ = write!(
            text,
            "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}\n"
        );
    }
    let name = "pendulab_streams_open";
    let _ = write!(
        text,
        "# HELP {name} WebSockets (stream and Foxglove) open now.\n# TYPE {name} gauge\n{name} {}\n",
        st.auth.open_streams()
    );
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
        .into_response()
}

async fn openapi(State(st): State<AppState>) -> Json<serde_json::Value> {
    Json((*st.openapi).clone())
}

async fn create_session(
    State(st): State<AppState>,
    Extension(caller): Extension<auth::Caller>,
    ApiJson(req): ApiJson<CreateSession>,
) -> ApiResult<(StatusCode, Json<pendulab_protocol::session::SessionInfo>)> {
    let who = tokens::principal(&caller)?;
    Ok((
        StatusCode::CREATED,
        Json(st.lab.sessions.create(req, &who)?),
    ))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PageQuery {
    limit: Option<u64>,
    offset: Option<u64>,
}

async fn list_sessions(
    State(st): State<AppState>,
    q: Result<Query<PageQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Json<SessionList>> {
    let Query(q) = q.map_err(bad_query)?;
    let limit = q.limit.unwrap_or(1000);
    if !(1..=1000).contains(&limit) {
        return Err(bad_query("limit must satisfy 1 <= limit <= 1000"));
    }
    let all = st.lab.sessions.list()?;
    let total = all.len();
    let offset = usize::try_from(q.offset.unwrap_or(0)).unwrap_or(usize::MAX);
    Ok(Json(SessionList {
        sessions: all.into_iter().skip(offset).take(limit as usize).collect(),
        total,
    }))
}

async fn get_session(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.get(&id)?).into_response())
}

async fn delete_session(
    State(st): State<AppState>,
    PathParam(id): PathParam,
) -> ApiResult<StatusCode> {
    st.lab.sessions.delete(&id).await?;
    Ok(StatusCode::NO_CONTENT)
}

async fn put_part(st: AppState, id: String, part: Part) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.put(&id, part).await?).into_response())
}

async fn patch_session(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    MergePatch(body): MergePatch,
) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.patch(&id, &body).await?).into_response())
}

async fn list_presets() -> Json<pendulab_protocol::presets::PresetList> {
    Json(pendulab_lab::lab::presets())
}

async fn get_preset(PathParam(name): PathParam) -> ApiResult<Response> {
    Ok(Json(pendulab_lab::lab::preset(&name)?).into_response())
}

async fn put_params(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    ApiJson(p): ApiJson<PendulumParams>,
) -> ApiResult<Response> {
    put_part(st, id, Part::Params(p)).await
}

async fn put_controller(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    ApiJson(c): ApiJson<ControllerSpec>,
) -> ApiResult<Response> {
    put_part(st, id, Part::Controller(c)).await
}

async fn put_maneuver(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    ApiJson(m): ApiJson<Maneuver>,
) -> ApiResult<Response> {
    put_part(st, id, Part::Maneuver(m)).await
}

async fn put_sensor(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    ApiJson(s): ApiJson<SensorSpec>,
) -> ApiResult<Response> {
    put_part(st, id, Part::Sensor(s)).await
}

async fn put_loop(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    ApiJson(l): ApiJson<LoopSpec>,
) -> ApiResult<Response> {
    put_part(st, id, Part::Loop(l)).await
}

async fn start(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    Extension(caller): Extension<auth::Caller>,
) -> ApiResult<Response> {
    let who = tokens::principal(&caller)?;
    Ok(Json(st.lab.sessions.start(&id, &who).await?).into_response())
}

async fn stop(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.stop(&id).await?).into_response())
}

async fn pause(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.pause_resume(&id, true)?).into_response())
}

async fn resume(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.pause_resume(&id, false)?).into_response())
}

async fn reset(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.reset(&id)?).into_response())
}

async fn frame(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.frame(&id)?).into_response())
}

async fn stats(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.sessions.stats(&id)?).into_response())
}

async fn session_analysis(
    State(st): State<AppState>,
    PathParam(id): PathParam,
) -> ApiResult<Response> {
    Ok(Json(st.lab.session_analysis(&id).await?).into_response())
}

async fn analysis(
    State(st): State<AppState>,
    ApiJson(req): ApiJson<AnalysisRequest>,
) -> ApiResult<Response> {
    Ok(Json(st.lab.analysis(req).await?).into_response())
}

async fn simulate_run(
    State(st): State<AppState>,
    ApiJson(req): ApiJson<SimulateRequest>,
) -> ApiResult<Response> {
    let body = st.lab.simulate(req).await?;
    Ok((StatusCode::CREATED, Json(body)).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RunsQuery {
    session: Option<String>,
    limit: Option<u64>,
    offset: Option<u64>,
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
    if offset > i64::MAX as u64 {
        return Err(bad_query(format!("offset must be <= {}", i64::MAX)));
    }
    Ok(Json(st.lab.runs(q.session, limit, offset).await?).into_response())
}

async fn get_run(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.run(&id).await?).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SamplesQuery {
    format: Option<String>,
}

async fn run_samples(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    q: Result<Query<SamplesQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(bad_query)?;
    let format = q.format.unwrap_or_else(|| "csv".into());
    if !matches!(format.as_str(), "csv" | "json" | "mcap") {
        return Err(bad_query("format must be one of: csv, json, mcap"));
    }
    let (fmt, media, ext) = match format.as_str() {
        "json" => (Format::Json, "application/json", "json"),
        "mcap" => (Format::Mcap, "application/x-mcap", "mcap"),
        _ => (Format::Csv, "text/csv; charset=utf-8", "csv"),
    };
    // Streamed: the lab reads, encodes and queues a page at a time, so a 5M-sample run
    // costs a page and a few chunks of memory, not the run.
    let (run, mut chunks) = st.lab.export(&id, fmt).await?;
    let body = futures_util::stream::poll_fn(move |cx| {
        chunks.poll_recv(cx).map(|c| {
            c.map(|r| {
                r.map(axum::body::Bytes::from)
                    .map_err(std::io::Error::other)
            })
        })
    });
    Ok((
        [
            (header::CONTENT_TYPE, media.to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"run-{}.{ext}\"", run.id),
            ),
        ],
        axum::body::Body::from_stream(body),
    )
        .into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_served_route_is_documented_and_back() {
        let doc = openapi::document();
        let served = served_routes();
        for (m, p) in &served {
            assert!(
                doc["paths"][p.as_str()][m.to_ascii_lowercase()].is_object(),
                "{m} {p} is served but not in the OpenAPI document"
            );
        }
        for o in openapi::operations() {
            assert!(
                served.iter().any(|(m, p)| m == o.method && p == o.path),
                "{} {} is documented but not served",
                o.method,
                o.path
            );
        }
    }
}
