//! Design studies over HTTP (`/api/v1/studies`): create (202 + `Location`), list, get
//! (progress, and the summary once ended), cancel, results as CSV or JSON (streamed), and a
//! WebSocket of progress events. Each handler only translates to
//! [`pendulab_lab::studies::Studies`] through the [`pendulab_lab::Lab`] facade; who may
//! cancel is the lab's rule ([`pendulab_lab::access::may`]: the owner or an admin).

use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{header, Method, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Extension, Json};
use pendulab_lab::studies::ResultFormat;
use pendulab_protocol::study::{StudyList, StudyRequest};
use serde::Deserialize;

use super::auth::Caller;
use super::problem::bad_query;
use super::problem::{ApiError, ApiJson, PathParam};
use super::routes::Api;
use super::state::AppState;
use super::tokens::principal;
use super::ws::{login, MAX_READ_MESSAGE, MAX_WRITE_BUFFER, READ_BUFFER, SEND_TIMEOUT};

type ApiResult<T> = Result<T, ApiError>;

/// Registers the study routes on `api`.
pub(super) fn routes(api: Api) -> Api {
    api.add(Method::POST, "/api/v1/studies", post(create))
        .add(Method::GET, "/api/v1/studies", get(list))
        .add(Method::GET, "/api/v1/studies/{id}", get(get_one))
        .add(Method::POST, "/api/v1/studies/{id}/cancel", post(cancel))
        .add(Method::GET, "/api/v1/studies/{id}/results", get(results))
        .add(Method::GET, "/api/v1/studies/{id}/events", get(events))
}

async fn create(
    State(st): State<AppState>,
    Extension(caller): Extension<Caller>,
    ApiJson(req): ApiJson<StudyRequest>,
) -> ApiResult<Response> {
    let who = principal(&caller)?;
    let info = st.lab.create_study(req, &who).await?;
    let location = format!("/api/v1/studies/{}", info.id);
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        Json(info),
    )
        .into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PageQuery {
    limit: Option<u64>,
    offset: Option<u64>,
}

async fn list(
    State(st): State<AppState>,
    q: Result<Query<PageQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Json<StudyList>> {
    let Query(q) = q.map_err(bad_query)?;
    let limit = q.limit.unwrap_or(50);
    if !(1..=1000).contains(&limit) {
        return Err(bad_query("limit must satisfy 1 <= limit <= 1000"));
    }
    let offset = q.offset.unwrap_or(0);
    if offset > i64::MAX as u64 {
        return Err(bad_query(format!("offset must be <= {}", i64::MAX)));
    }
    Ok(Json(st.lab.study_list(limit, offset).await?))
}

async fn get_one(State(st): State<AppState>, PathParam(id): PathParam) -> ApiResult<Response> {
    Ok(Json(st.lab.study(&id).await?).into_response())
}

async fn cancel(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    Extension(caller): Extension<Caller>,
) -> ApiResult<Response> {
    let who = principal(&caller)?;
    Ok(Json(st.lab.cancel_study(&id, &who).await?).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ResultsQuery {
    format: Option<String>,
}

async fn results(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    q: Result<Query<ResultsQuery>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<Response> {
    let Query(q) = q.map_err(bad_query)?;
    let (fmt, media, ext) = match q.format.as_deref().unwrap_or("csv") {
        "csv" => (ResultFormat::Csv, "text/csv; charset=utf-8", "csv"),
        "json" => (ResultFormat::Json, "application/json", "json"),
        _ => return Err(bad_query("format must be one of: csv, json")),
    };
    let mut chunks = st.lab.study_results(&id, fmt).await?;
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
                format!("attachment; filename=\"study-{id}.{ext}\""),
            ),
        ],
        axum::body::Body::from_stream(body),
    )
        .into_response())
}

/// The study's progress as a WebSocket: the current [`StudyProgress`] at once, then each
/// change (every stored chunk, every state change), then a normal close once it has ended.
/// A token in the upgrade's header, or `{"type":"auth","token":…}` first.
///
/// [`StudyProgress`]: pendulab_protocol::study::StudyProgress
async fn events(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    Extension(caller): Extension<Caller>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    // 404 for an unknown study, before the upgrade.
    let info = match st.lab.study(&id).await {
        Ok(i) => i,
        Err(e) => return ApiError::from(e).into_response(),
    };
    let ws = match ws {
        Ok(ws) => ws,
        Err(e) => {
            return ApiError::UpgradeRequired(format!("a WebSocket upgrade is required: {e}"))
                .into_response()
        }
    };
    let known = match caller.0 {
        Some(who) => match st.auth.open_stream(&who, None) {
            Ok(place) => Some((who, place)),
            Err(e) => return ApiError::from(e).into_response(),
        },
        None => None,
    };
    ws.read_buffer_size(READ_BUFFER)
        .max_write_buffer_size(MAX_WRITE_BUFFER)
        .max_message_size(MAX_READ_MESSAGE)
        .on_upgrade(move |mut socket| async move {
            let Some((_who, _place)) = login(&st, &mut socket, known, None).await else {
                return;
            };
            let watch = st.lab.studies.watch(&id);
            if let Err(why) = serve_events(&mut socket, watch, info.progress).await {
                tracing::debug!(study = %id, why, "study events client dropped");
            }
        })
}

async fn send(socket: &mut WebSocket, msg: Message) -> Result<(), &'static str> {
    match tokio::time::timeout(SEND_TIMEOUT, socket.send(msg)).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(_)) => Err("send failed"),
        Err(_) => Err("send timed out"),
    }
}

async fn serve_events(
    socket: &mut WebSocket,
    watch: Option<tokio::sync::watch::Receiver<pendulab_protocol::study::StudyProgress>>,
    last: pendulab_protocol::study::StudyProgress,
) -> Result<(), &'static str> {
    let text = |p: &pendulab_protocol::study::StudyProgress| {
        serde_json::to_string(p)
            .map(|s| Message::Text(s.into()))
            .map_err(|_| "encode")
    };
    match watch {
        // Ended already: its final progress, then close.
        None => send(socket, text(&last)?).await?,
        Some(mut rx) => loop {
            let p = rx.borrow_and_update().clone();
            send(socket, text(&p)?).await?;
            if p.state.is_final() {
                break;
            }
            tokio::select! {
                changed = rx.changed() => if changed.is_err() { break },
                incoming = socket.recv() => match incoming {
                    None | Some(Err(_)) | Some(Ok(Message::Close(_))) => return Ok(()),
                    // Nothing to say to a progress stream: pings are answered by axum.
                    Some(Ok(_)) => {}
                },
            }
        },
    }
    let frame = CloseFrame {
        code: 1000,
        reason: "study ended".into(),
    };
    send(socket, Message::Close(Some(frame))).await
}
