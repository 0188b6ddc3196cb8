//! The zenoh network for the dashboard: `GET /api/v1/sites` (every node, its rigs and
//! sessions, where its own dashboard is) and `GET /api/v1/sites/{node}/sessions/{id}/stream`
//! (a remote session's live telemetry, read-only, over a WebSocket).
//!
//! The stream forwards what the owning node puts on `…/telemetry` and `…/events` (the
//! stream's message schema, every sample at the node's zenoh batch rate). It is read-only:
//! commands belong to the owning node's own API, with a token of that node. A reader that
//! does not keep up loses messages, counted in `dropped` notices; the socket closes (1000)
//! when the session's liveliness token goes.

use std::time::{Duration, Instant};

use axum::extract::rejection::QueryRejection;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Query, State};
use axum::http::{Method, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Extension, Json};
use pendulab_lab::LabError;
use pendulab_protocol::sites::{Site, SiteList};
use pendulab_protocol::telemetry::{DroppedMsg, ReplyMsg, TelemetryMsg};
use pendulab_protocol::SCHEMA_VERSION;
use serde::Deserialize;

use super::auth::{self, Caller};
use super::problem::ApiError;
use super::routes::Api;
use super::state::AppState;
use super::ws::{self, PING_EVERY, PONG_TIMEOUT, SEND_TIMEOUT};
use crate::zenoh_link::sites::{RemoteFeed, WatchError};

/// Messages a remote stream holds for a slow reader before it drops the newest.
const DEFAULT_QUEUE: usize = 256;
/// The largest queue a client may ask for.
const MAX_QUEUE: usize = 4096;

/// The routes of this module.
pub fn routes(api: Api) -> Api {
    api.add(Method::GET, "/api/v1/sites", get(list)).add(
        Method::GET,
        "/api/v1/sites/{node}/sessions/{id}/stream",
        get(stream),
    )
}

async fn list(State(st): State<AppState>) -> Result<Json<SiteList>, ApiError> {
    let Some(sites) = &st.sites else {
        // Off zenoh the network is this node alone.
        let here = Site {
            node: st.node.to_string(),
            this_node: true,
            url: None,
            version: Some(env!("CARGO_PKG_VERSION").to_string()),
            sessions: st.lab.sessions.list()?,
            devices: st.lab.devices.list()?,
            error: None,
        };
        return Ok(Json(SiteList {
            sites: vec![here],
            zenoh: false,
        }));
    };
    sites
        .list()
        .await
        .map(Json)
        .map_err(|e| ApiError::Lab(LabError::Unavailable(e.to_string())))
}

/// The stream's query string.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemoteQuery {
    /// Messages held for a slow reader (1..=4096, default 256).
    pub queue: Option<usize>,
}

async fn stream(
    State(st): State<AppState>,
    path: Result<Path<(String, String)>, axum::extract::rejection::PathRejection>,
    Extension(caller): Extension<Caller>,
    q: Result<Query<RemoteQuery>, QueryRejection>,
    upgrade: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    let (node, id) = match path {
        Ok(Path(p)) => p,
        Err(e) => return bad_query(format!("path: {e}"), None),
    };
    let queue = match q {
        Ok(Query(q)) => q.queue.unwrap_or(DEFAULT_QUEUE),
        Err(e) => return bad_query(e.to_string(), None),
    };
    if !(1..=MAX_QUEUE).contains(&queue) {
        return bad_query(
            format!("queue must be within 1..={MAX_QUEUE}"),
            Some("queue"),
        );
    }
    let Some(sites) = st.sites.clone() else {
        return ApiError::not_found(
            "session",
            format!("{node}/{id} (this node is not on zenoh)"),
        )
        .into_response();
    };
    let upgrade = match upgrade {
        Ok(u) => u,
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
    // Subscribed before the upgrade: an unknown session is a plain 404.
    let feed = match sites.watch(&node, &id, queue).await {
        Ok(f) => f,
        Err(WatchError::NotFound { .. }) => {
            return ApiError::not_found("session", format!("{node}/{id}")).into_response()
        }
        Err(WatchError::Zenoh(e)) => {
            return ApiError::Lab(LabError::Unavailable(e.to_string())).into_response()
        }
    };
    upgrade
        .write_buffer_size(0)
        .read_buffer_size(ws::READ_BUFFER)
        .max_write_buffer_size(ws::MAX_WRITE_BUFFER)
        .max_message_size(ws::MAX_READ_MESSAGE)
        .on_upgrade(move |mut socket| async move {
            let Some((who, _place)) = ws::login(&st, &mut socket, known, None).await else {
                return;
            };
            tracing::debug!(%node, session = %id, who = %who.name, "remote stream connected");
            let why = forward(&st, &who, &mut socket, feed).await;
            tracing::debug!(%node, session = %id, why, "remote stream ended");
        })
}

fn bad_query(detail: String, field: Option<&str>) -> Response {
    ApiError::BadBody {
        status: StatusCode::BAD_REQUEST,
        detail,
        field: field.map(str::to_string),
    }
    .into_response()
}

async fn send(socket: &mut WebSocket, msg: Message) -> Result<(), &'static str> {
    match tokio::time::timeout(SEND_TIMEOUT, socket.send(msg)).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(_)) => Err("send failed"),
        Err(_) => Err("send timed out"),
    }
}

async fn send_json<T: serde::Serialize>(
    socket: &mut WebSocket,
    msg: &T,
) -> Result<(), &'static str> {
    let text = serde_json::to_string(msg).map_err(|_| "serialize")?;
    send(socket, Message::text(text)).await
}

/// Forwards the feed until the session goes, the client leaves or stops answering.
async fn forward(
    st: &AppState,
    who: &pendulab_lab::access::Principal,
    socket: &mut WebSocket,
    mut feed: RemoteFeed,
) -> &'static str {
    let mut ping = tokio::time::interval(PING_EVERY);
    ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    ping.tick().await;
    let mut heard = Instant::now();
    let mut last_seq = 0u64;
    let gone = auth::token_gone(&st.lab, who);
    tokio::pin!(gone);
    loop {
        tokio::select! {
            () = &mut gone => {
                auth::close_policy(socket, "unauthorized: the token was revoked or expired").await;
                return "token revoked";
            }
            m = feed.next() => {
                let Some(json) = m else {
                    let frame = CloseFrame { code: 1000, reason: "the session is gone".into() };
                    let _ = tokio::time::timeout(Duration::from_secs(1), socket.send(Message::Close(Some(frame)))).await;
                    return "session gone";
                };
                let lost = feed.take_dropped();
                if lost > 0 {
                    let notice = TelemetryMsg::Dropped(DroppedMsg { v: SCHEMA_VERSION, seq: last_seq, count: lost });
                    if let Err(why) = send_json(socket, &notice).await {
                        return why;
                    }
                }
                let Ok(text) = String::from_utf8(json) else { continue };
                last_seq = seq_of(&text).unwrap_or(last_seq);
                if let Err(why) = send(socket, Message::text(text)).await {
                    return why;
                }
            }
            incoming = socket.recv() => {
                heard = Instant::now();
                match incoming {
                    None | Some(Err(_)) | Some(Ok(Message::Close(_))) => return "client left",
                    Some(Ok(m @ (Message::Text(_) | Message::Binary(_)))) => {
                        if ws::refuse_oversized(socket, &m).await {
                            return "oversized message";
                        }
                        let refusal = ReplyMsg::Error {
                            v: SCHEMA_VERSION,
                            message: "this stream is read-only: send commands to the owning node's own API".into(),
                        };
                        if let Err(why) = send_json(socket, &refusal).await {
                            return why;
                        }
                    }
                    Some(Ok(Message::Ping(_) | Message::Pong(_))) => {}
                }
            }
            _ = ping.tick() => {
                if heard.elapsed() > PONG_TIMEOUT {
                    return "no pong in time";
                }
                if let Err(why) = send(socket, Message::Ping(Default::default())).await {
                    return why;
                }
            }
        }
    }
}

/// The `seq` of a forwarded message, for the drop notices that follow it.
fn seq_of(text: &str) -> Option<u64> {
    #[derive(Deserialize)]
    struct Seq {
        seq: u64,
    }
    serde_json::from_str::<Seq>(text).ok().map(|s| s.seq)
}
