//! `GET /api/v1/sessions/{id}/stream`: a session's live telemetry over a WebSocket, and
//! the operator's commands on the same socket.
//!
//! On connect the server replies `{"type":"subscribed",…}` with the options in force
//! (from the query string: `batch_hz`, `decimation`, `fields=x,u,r`, `queue`), then
//! streams [`TelemetryMsg`]s as JSON text. The client may send, as JSON text:
//! `{"type":"subscribe",…}` (new options; `seq` restarts), `{"type":"set_reference",
//! "theta1":…}`, `{"type":"estop"}` and `{"type":"torque","k":…,"u":…}`. Anything it
//! cannot carry out gets `{"type":"error","message":…}`; the socket stays open.
//!
//! Sockets of one session that ask for the same `batch_hz`, `decimation` and `fields`
//! send the same frames: the hub builds each message once and its JSON is made once for
//! all of them ([`pendulab_lab::telemetry::Outgoing`]), each socket's own `seq` written in.
//!
//! A stalled client cannot hold memory or the server: the socket's write buffer is bounded
//! ([`MAX_WRITE_BUFFER`]), each send has [`SEND_TIMEOUT`], and while a send waits the
//! client's hub queue drops its oldest frames. The server pings every [`PING_EVERY`]; a
//! client silent for [`PONG_TIMEOUT`] is dropped.

use std::time::{Duration, Instant};

use axum::extract::rejection::QueryRejection;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Extension;
use pendulab_protocol::telemetry::{ClientMsg, Fields, ReplyMsg, SubscribeRequest};
use pendulab_protocol::SCHEMA_VERSION;
use serde::{Deserialize, Serialize};

use super::auth::{self, Caller, StreamPlace};
use super::problem::{ApiError, PathParam};
use super::state::AppState;
use pendulab_lab::access::Principal;
use pendulab_lab::external::ObservationFrame;
use pendulab_lab::telemetry::{SessionHub, SubscribeOpts, Subscriber};

/// Bytes a socket may buffer for a client that does not read (beyond: the client is
/// dropped). A send waits for the socket, so this holds one message at most: the largest
/// frames message ([`pendulab_lab::telemetry::MAX_SAMPLES_PER_MSG`] samples with every
/// field) is about 0.4 MB of JSON. The kernel's socket buffer comes on top (see
/// [`SOCKET_SEND_BUFFER`]).
pub const MAX_WRITE_BUFFER: usize = 1024 * 1024;
/// Longest a single send may wait for the client before it is dropped.
pub const SEND_TIMEOUT: Duration = Duration::from_secs(10);
/// How often the server pings.
pub const PING_EVERY: Duration = Duration::from_secs(5);
/// A client that has not answered (pong, or any message) for this long is dropped.
pub const PONG_TIMEOUT: Duration = Duration::from_secs(20);
/// Kernel send buffer the server asks for on each accepted connection (Linux doubles
/// it): without it, autotuning lets several MB of stale telemetry queue in the kernel
/// for a slow client before drop-oldest can act.
pub const SOCKET_SEND_BUFFER: usize = 64 * 1024;
/// The socket's read buffer. tungstenite zero-fills the free part of this buffer before
/// every read attempt, and a socket that mostly sends is polled for reading each time it
/// wakes to send: at the default 128 KiB, 100 sockets at 50 messages/s spent about a
/// quarter of the server's HTTP threads in `memset` (perf, `fanout 100`). Clients send
/// small commands; a larger message still arrives whole, in more reads.
pub const READ_BUFFER: usize = 4 * 1024;
/// Largest message a client may send.
pub const MAX_CLIENT_MESSAGE: usize = 64 * 1024;
/// Largest message the socket reads at all: above [`MAX_CLIENT_MESSAGE`] and up to this, the
/// client is told why with close code 1009 before the socket closes; beyond it the read
/// itself fails (memory stays bounded either way).
pub const MAX_READ_MESSAGE: usize = 1024 * 1024;

/// Closes the socket if its client sent a data message over [`MAX_CLIENT_MESSAGE`]: close
/// code 1009 ("message too big") with the limit in the reason, as RFC 6455 asks. Returns
/// whether it did (the connection is over then).
pub async fn refuse_oversized(socket: &mut WebSocket, msg: &Message) -> bool {
    let len = match msg {
        Message::Text(t) => t.len(),
        Message::Binary(b) => b.len(),
        _ => 0,
    };
    if len <= MAX_CLIENT_MESSAGE {
        return false;
    }
    let frame = axum::extract::ws::CloseFrame {
        code: 1009,
        reason: format!("message of {len} bytes; at most {MAX_CLIENT_MESSAGE}").into(),
    };
    // The client may already be gone; the socket closes either way.
    let _ = tokio::time::timeout(SEND_TIMEOUT, socket.send(Message::Close(Some(frame)))).await;
    true
}

/// The query string of the stream route.
#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StreamQuery {
    /// Messages per second.
    pub batch_hz: Option<f64>,
    /// Every Nth sample.
    pub decimation: Option<u32>,
    /// Comma-separated fields.
    pub fields: Option<String>,
    /// Queue length (messages).
    pub queue: Option<usize>,
    /// external: also send each period's `{"type":"observation"}` as soon as the loop
    /// publishes it (for an external controller; not batched).
    pub observations: Option<bool>,
}

/// Options from a request, checked.
pub fn opts_from(req: &SubscribeRequest) -> Result<SubscribeOpts, String> {
    let d = SubscribeOpts::default();
    let o = SubscribeOpts {
        batch_hz: req.batch_hz.unwrap_or(d.batch_hz),
        decimation: req.decimation.unwrap_or(d.decimation),
        fields: req.fields.unwrap_or(d.fields),
        queue: req.queue.unwrap_or(d.queue),
    };
    o.check()?;
    Ok(o)
}

fn bad_request(detail: impl std::fmt::Display) -> ApiError {
    ApiError::BadBody {
        status: StatusCode::BAD_REQUEST,
        detail: detail.to_string(),
        field: None,
    }
}

/// Sets the kernel options of an accepted connection: no Nagle delay (telemetry is
/// latency-bound) and a bounded send buffer ([`SOCKET_SEND_BUFFER`]).
pub fn tune_socket(tcp: &mut tokio::net::TcpStream) {
    if let Err(e) = tcp.set_nodelay(true) {
        tracing::debug!(error = %e, "TCP_NODELAY");
    }
    if let Err(e) = socket2::SockRef::from(&*tcp).set_send_buffer_size(SOCKET_SEND_BUFFER) {
        tracing::debug!(error = %e, "SO_SNDBUF");
    }
}

/// The route's handler.
pub async fn stream(
    State(st): State<AppState>,
    PathParam(id): PathParam,
    Extension(caller): Extension<Caller>,
    q: Result<Query<StreamQuery>, QueryRejection>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    let Some(hub) = st.lab.sessions.hub(&id) else {
        return ApiError::not_found("session", id).into_response();
    };
    let q = match q {
        Ok(Query(q)) => q,
        Err(e) => return bad_request(e).into_response(),
    };
    let fields = match q.fields.as_deref().map(Fields::parse).transpose() {
        Ok(f) => f,
        Err(e) => return bad_request(format!("fields: {e}")).into_response(),
    };
    let req = SubscribeRequest {
        batch_hz: q.batch_hz,
        decimation: q.decimation,
        fields,
        queue: q.queue,
    };
    let opts = match opts_from(&req) {
        Ok(o) => o,
        Err(e) => return bad_request(e).into_response(),
    };
    let ws = match ws {
        Ok(ws) => ws,
        Err(e) => {
            return ApiError::UpgradeRequired(format!("a WebSocket upgrade is required: {e}"))
                .into_response()
        }
    };
    // A caller known now takes a stream place before the upgrade (429 when over).
    let known = match caller.0 {
        Some(who) => match st.auth.open_stream(&who, Some(&id)) {
            Ok(place) => Some((who, place)),
            Err(e) => return ApiError::from(e).into_response(),
        },
        None => None,
    };
    // external: subscribed before the upgrade, so no observation after it is missed.
    let obs = match q.observations {
        Some(true) => match st
            .lab
            .sessions
            .observations(&id, pendulab_lab::external::SUBSCRIBER_QUEUE)
        {
            Ok(rx) => Some(rx),
            Err(e) => return ApiError::from(e).into_response(),
        },
        _ => None,
    };
    ws.write_buffer_size(0)
        .read_buffer_size(READ_BUFFER)
        .max_write_buffer_size(MAX_WRITE_BUFFER)
        .max_message_size(MAX_READ_MESSAGE)
        .on_upgrade(move |mut socket| async move {
            let Some((who, place)) = login(&st, &mut socket, known, Some(&id)).await else {
                return;
            };
            let sub = hub.subscribe(opts);
            tracing::debug!(session = %id, who = %who.name, "stream client connected");
            let mut conn = Conn {
                st,
                hub,
                id,
                who,
                _place: place,
                socket,
                sub,
                obs,
            };
            if let Err(why) = conn.serve().await {
                tracing::debug!(session = %conn.id, why, "stream client dropped");
            }
        })
}

/// The caller of a socket and their stream place: known from the upgrade, or from the
/// socket's first message (closed with 1008 when that fails or the place is refused).
pub async fn login(
    st: &AppState,
    socket: &mut WebSocket,
    known: Option<(Principal, StreamPlace)>,
    session: Option<&str>,
) -> Option<(Principal, StreamPlace)> {
    if let Some(k) = known {
        return Some(k);
    }
    let who = auth::authenticate_first(&st.lab, socket).await?;
    match st.auth.open_stream(&who, session) {
        Ok(place) => Some((who, place)),
        Err(e) => {
            auth::close_policy(socket, &e.to_string()).await;
            None
        }
    }
}

struct Conn {
    st: AppState,
    hub: std::sync::Arc<SessionHub>,
    id: String,
    /// Who is on the socket (every command is checked against them).
    who: Principal,
    /// Held while the socket is open: one of the token's stream places.
    _place: StreamPlace,
    socket: WebSocket,
    sub: Subscriber,
    /// external: the session's observations, when the client asked for them.
    obs: Option<tokio::sync::mpsc::Receiver<ObservationFrame>>,
}

/// external: the next observation, or never when none were asked for (or they ended).
async fn next_observation(
    obs: &mut Option<tokio::sync::mpsc::Receiver<ObservationFrame>>,
) -> Option<ObservationFrame> {
    match obs.as_mut() {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

impl Conn {
    async fn send_json<T: Serialize>(&mut self, msg: &T) -> Result<(), &'static str> {
        let text = serde_json::to_string(msg).map_err(|_| "serialize")?;
        self.send_text(text).await
    }

    async fn send_text(&mut self, text: String) -> Result<(), &'static str> {
        match tokio::time::timeout(SEND_TIMEOUT, self.socket.send(Message::text(text))).await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err("send failed"),
            Err(_) => Err("send timed out"),
        }
    }

    async fn reply_subscribed(&mut self) -> Result<(), &'static str> {
        let o = self.sub.opts();
        let msg = ReplyMsg::Subscribed {
            v: SCHEMA_VERSION,
            session: self.id.clone(),
            batch_hz: o.batch_hz,
            decimation: o.decimation,
            fields: o.fields,
            queue: o.queue,
        };
        self.send_json(&msg).await
    }

    async fn error(&mut self, message: String) -> Result<(), &'static str> {
        self.send_json(&ReplyMsg::Error {
            v: SCHEMA_VERSION,
            message,
        })
        .await
    }

    async fn serve(&mut self) -> Result<(), &'static str> {
        self.reply_subscribed().await?;
        let mut ping = tokio::time::interval(PING_EVERY);
        ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        ping.tick().await;
        let mut heard = Instant::now();
        let (lab, who) = (self.st.lab.clone(), self.who.clone());
        let gone = auth::token_gone(&lab, &who);
        tokio::pin!(gone);
        loop {
            tokio::select! {
                () = &mut gone => {
                    auth::close_policy(&mut self.socket, "unauthorized: the token was revoked or expired").await;
                    return Err("token revoked");
                }
                msg = self.sub.recv_outgoing() => match msg {
                    // Encoded once for every socket with the same options.
                    Some(m) => self.send_text(m.to_json().map_err(|_| "serialize")?).await?,
                    None => {
                        // The hub closed (session deleted, server stopping).
                        let _ = tokio::time::timeout(Duration::from_secs(1), self.socket.send(Message::Close(None))).await;
                        return Ok(());
                    }
                },
                Some(frame) = next_observation(&mut self.obs) => {
                    // Encoded here, off the loop's thread.
                    let msg = Message::text(frame.to_json(&self.id));
                    match tokio::time::timeout(SEND_TIMEOUT, self.socket.send(msg)).await {
                        Ok(Ok(())) => {}
                        Ok(Err(_)) => return Err("send failed"),
                        Err(_) => return Err("send timed out"),
                    }
                }
                incoming = self.socket.recv() => {
                    heard = Instant::now();
                    if let Some(Ok(m)) = &incoming {
                        if refuse_oversized(&mut self.socket, m).await {
                            return Ok(());
                        }
                    }
                    match incoming {
                        None | Some(Err(_)) | Some(Ok(Message::Close(_))) => return Ok(()),
                        Some(Ok(Message::Text(t))) => self.command(t.as_str()).await?,
                        Some(Ok(Message::Binary(_))) => {
                            self.error("binary messages are not understood; send JSON text".into()).await?
                        }
                        Some(Ok(Message::Ping(_) | Message::Pong(_))) => {}
                    }
                }
                _ = ping.tick() => {
                    if heard.elapsed() > PONG_TIMEOUT {
                        return Err("no pong in time");
                    }
                    match tokio::time::timeout(SEND_TIMEOUT, self.socket.send(Message::Ping(Default::default()))).await {
                        Ok(Ok(())) => {}
                        Ok(Err(_)) => return Err("ping failed"),
                        Err(_) => return Err("ping timed out"),
                    }
                }
            }
        }
    }

    async fn command(&mut self, text: &str) -> Result<(), &'static str> {
        // A reader let in by --public-read may log in later to drive.
        if let Some(token) = auth::auth_message(text) {
            return match self.st.lab.tokens.verify(&token) {
                Ok(who) => {
                    self.who = who;
                    self.send_json(&ReplyMsg::Ack {
                        v: SCHEMA_VERSION,
                        command: "auth".into(),
                    })
                    .await
                }
                Err(e) => self.error(e.to_string()).await,
            };
        }
        let cmd: ClientMsg = match serde_json::from_str(text) {
            Ok(c) => c,
            Err(e) => return self.error(format!("malformed command: {e}")).await,
        };
        if let Err(e) =
            auth::authorize_command(&self.st.auth, &self.st.lab, &self.who, &self.id, cmd.name())
        {
            return self.error(e.to_string()).await;
        }
        let name = cmd.name();
        let sessions = self.st.lab.sessions.clone();
        let done = match cmd {
            ClientMsg::Subscribe(req) => match opts_from(&req) {
                Ok(o) => {
                    self.sub = self.hub.subscribe(o);
                    return self.reply_subscribed().await;
                }
                Err(e) => Err(e),
            },
            ClientMsg::SetReference { theta1 } => {
                if !pendulab_protocol::validate::angle_ok(theta1) {
                    Err("theta1 must be finite and within ±2π rad".into())
                } else {
                    sessions
                        .set_reference(&self.id, theta1)
                        .await
                        .map(|_| ())
                        .map_err(|e| problem_text(&ApiError::from(e)))
                }
            }
            ClientMsg::Estop {} => sessions
                .estop(&self.id)
                .await
                .map(|_| ())
                .map_err(|e| problem_text(&ApiError::from(e))),
            // external: one torque a period, so no ack (late/stale ones are counted in the
            // stats); only a refusal (not external, not finite) is answered.
            ClientMsg::Torque { k, u } => match sessions.external_torque(&self.id, k, u) {
                Ok(_) => return Ok(()),
                Err(e) => Err(problem_text(&ApiError::from(e))),
            },
        };
        match done {
            Ok(()) => {
                self.send_json(&ReplyMsg::Ack {
                    v: SCHEMA_VERSION,
                    command: name.to_string(),
                })
                .await
            }
            Err(message) => self.error(message).await,
        }
    }
}

fn problem_text(e: &ApiError) -> String {
    e.to_string()
}
