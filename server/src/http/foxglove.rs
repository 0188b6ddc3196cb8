//! `GET /foxglove`: the [Foxglove WebSocket protocol] (`foxglove.websocket.v1`), so the
//! Foxglove app plots any session live with no plugin ("Open connection" → "Foxglove
//! WebSocket" → `ws://HOST:PORT/foxglove`).
//!
//! The client must offer the `foxglove.websocket.v1` subprotocol (the server echoes it);
//! one that does not gets a 400 before any upgrade. On connect the server sends, as JSON
//! text:
//!
//! - `{"op":"serverInfo","name":"pendulab <node>","capabilities":[],
//!   "supportedEncodings":["json"],"metadata":{"node":…,"schema_version":"1"},
//!   "sessionId":"<uuid of this server process>"}`
//! - `{"op":"advertise","channels":[{"id":1,"topic":"/pendulab/<session>/state",
//!   "encoding":"json","schemaName":"pendulab.State","schema":"<JSON Schema>",
//!   "schemaEncoding":"jsonschema"},…]}`: one channel per session (sent even when there
//!   are none); later sessions are advertised as they are created, and deleted ones get
//!   `{"op":"unadvertise","channelIds":[…]}`. Channel ids are per connection, never reused
//!   within it.
//!
//! The client sends `{"op":"subscribe","subscriptions":[{"id":…,"channelId":…}]}` and
//! `{"op":"unsubscribe","subscriptionIds":[…]}`. Each subscription is a subscription to
//! the session's telemetry hub (all fields, decimation and batch rate from the query
//! string), and every sample goes out as a binary Message Data frame:
//!
//! ```text
//! 0x01 | subscription id (u32 LE) | log time (u64 LE, ns since the Unix epoch, when the
//!      |                          |  server's loop produced the sample) | JSON payload
//! ```
//!
//! with the payload a flat sample ([`pendulab_protocol::columns`]) (`{"k":…,"t":…,"theta1":…,…,"u":…}`; a
//! non-finite number is `null`). Anything the server cannot carry out, an unknown `op`, an
//! op of a capability it does not offer or a binary client message gets
//! `{"op":"status","level":2,"message":…}` (`level` 1 for harmless ones, e.g. unsubscribing
//! an unknown id) and the socket stays open. Run events become `level` 0 statuses, and a
//! subscription that lost messages because the client read too slowly gets a `level` 1
//! status naming how many.
//!
//! Bounds: like [`super::ws`], the socket's write buffer is bounded, every send has
//! [`SEND_TIMEOUT`], each subscription's hub queue drops its oldest batches while the
//! client lags (at most [`FORWARD_QUEUE`] batches wait between the hub and the socket), the
//! server pings every [`PING_EVERY`] and drops a client silent for [`PONG_TIMEOUT`].
//!
//! [Foxglove WebSocket protocol]: https://github.com/foxglove/ws-protocol/blob/main/docs/spec.md

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::OnceLock;
use std::time::Instant;

use axum::extract::rejection::QueryRejection;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Extension;
use pendulab_lab::access::Principal;
use pendulab_protocol::columns;
use pendulab_protocol::telemetry::{EventKind, EventMsg, FrameSample, TelemetryMsg};
use pendulab_protocol::{Sample, SCHEMA_VERSION};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use tokio::sync::mpsc;

use super::auth::{Caller, StreamPlace};

use super::problem::ApiError;
use super::state::AppState;
use super::ws::{
    refuse_oversized, MAX_READ_MESSAGE, MAX_WRITE_BUFFER, PING_EVERY, PONG_TIMEOUT, READ_BUFFER,
    SEND_TIMEOUT,
};
use pendulab_lab::telemetry::{unix_ns, Fields, SubscribeOpts};

/// The WebSocket subprotocol a client must offer.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// The channels' `schemaName`.
pub const SCHEMA_NAME: &str = "pendulab.State";
/// Binary opcode of a Message Data frame (server to client).
pub const OP_MESSAGE_DATA: u8 = 0x01;
/// Bytes before the payload in a Message Data frame: opcode, subscription id, timestamp.
pub const MESSAGE_DATA_HEADER: usize = 1 + 4 + 8;
/// Status levels.
pub const INFO: u8 = 0;
/// A harmless problem.
pub const WARNING: u8 = 1;
/// A request the server did not carry out.
pub const ERROR: u8 = 2;
/// Hub messages (batches of samples) that may wait between a connection's subscriptions
/// and its socket; beyond, each subscription's own hub queue drops its oldest.
pub const FORWARD_QUEUE: usize = 8;

/// The channel topic of a session.
pub fn topic(session: &str) -> String {
    format!("/pendulab/{session}/state")
}

/// The query string of `/foxglove` (applies to every subscription of the connection).
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FoxgloveQuery {
    /// Hub batches per second (default 50); every sample is still its own message.
    pub batch_hz: Option<f64>,
    /// Every Nth sample (default 1).
    pub decimation: Option<u32>,
    /// Hub batches kept per subscription before the oldest is dropped (default 64).
    pub queue: Option<usize>,
}

/// Query parameters, for the OpenAPI document.
pub const OPENAPI_QUERY: &[(&str, &str, &str)] = &[
    (
        "batch_hz",
        r#"{"type":"number","minimum":0.1,"maximum":1000}"#,
        "how often the server hands a subscription its samples, 0.1..=1000 per second (default 50); every sample is still its own Message Data frame",
    ),
    (
        "decimation",
        r#"{"type":"integer","minimum":1,"maximum":4294967295}"#,
        "send the samples whose k is a multiple of N (default 1: every sample)",
    ),
    (
        "queue",
        r#"{"type":"integer","minimum":1,"maximum":4096}"#,
        "batches kept per subscription before the oldest is dropped, 1..=4096 (default 64)",
    ),
];

/// The operation's description, for the OpenAPI document.
pub const OPENAPI_DESCRIPTION: &str = "The Foxglove WebSocket protocol \
(https://github.com/foxglove/ws-protocol, subprotocol `foxglove.websocket.v1`, which the \
client must offer and the server echoes; without it: 400), so the Foxglove app plots any \
session live. The server sends JSON text: `serverInfo` (`name` \"pendulab <node>\", \
`capabilities` [], `supportedEncodings` [\"json\"], `metadata`, `sessionId`), then \
`advertise` with one channel per session (`topic` `/pendulab/<session>/state`, `encoding` \
`json`, `schemaName` `pendulab.State`, `schemaEncoding` `jsonschema`, `schema` a JSON Schema \
of the flat sample: k, t, theta1, omega1, theta2, omega2, theta1_hat, omega1_hat, theta2_hat, \
omega2_hat, y1, y2, r_theta1, r_omega1, r_theta2, r_omega2, u), `advertise`/`unadvertise` as \
sessions are created and deleted, and `status` (level 0 info: run events; 1 warning: \
dropped messages, harmless mistakes; 2 error: a request not carried out). The client sends \
`subscribe` {`subscriptions`: [{`id`, `channelId`}]} and `unsubscribe` {`subscriptionIds`}; \
every sample of a subscribed session then arrives as a binary Message Data frame: opcode \
0x01, subscription id (u32 LE), log time (u64 LE, Unix ns when the loop produced the \
sample), JSON payload. Unknown ops, ops of capabilities the server does not offer and \
binary client messages get an error status; the socket stays open. A client that lags \
loses its oldest samples (and is told by a warning status); the server pings every 5 s and \
drops a client silent for 20 s or whose send blocks for 10 s.";

/// A hub sample as a whole [`Sample`] for the flat payload (missing fields are NaN, sent as
/// null; a missing k is 0).
pub fn sample_of(s: &FrameSample) -> Sample {
    let nan4 = [f64::NAN; 4];
    Sample {
        k: s.k.unwrap_or(0),
        t: s.t.unwrap_or(f64::NAN),
        x: s.x.unwrap_or(nan4),
        x_hat: s.x_hat.unwrap_or(nan4),
        y: s.y.unwrap_or([f64::NAN; 2]),
        r: s.r.unwrap_or(nan4),
        u: s.u.unwrap_or(f64::NAN),
    }
}

/// The members a payload carries the live residual in, in [θ1, ω1, θ2, ω2] order.
pub const RESIDUAL_MEMBERS: [(&str, &str); 4] = [
    ("residual_theta1", "rad"),
    ("residual_omega1", "rad/s"),
    ("residual_theta2", "rad"),
    ("residual_omega2", "rad/s"),
];

/// The channels' JSON Schema, as the string `advertise` carries: the flat sample of
/// [`pendulab_protocol::columns`], every column one plottable field, and the live
/// residual's members (absent at a run's first sample, so not required).
pub fn schema() -> &'static str {
    static SCHEMA: OnceLock<String> = OnceLock::new();
    SCHEMA.get_or_init(|| {
        let mut schema = columns::flat_json_schema(
            SCHEMA_NAME,
            "One sample of a pendulab session's control loop",
        );
        if let Some(props) = schema["properties"].as_object_mut() {
            for (name, unit) in RESIDUAL_MEMBERS {
                props.insert(
                    name.into(),
                    serde_json::json!({
                        "type": ["number", "null"],
                        "description": format!(
                            "the design model's one-step-ahead prediction error of {} ({unit})",
                            &name["residual_".len()..]
                        ),
                    }),
                );
            }
        }
        schema.to_string()
    })
}

/// A Message Data frame: opcode, subscription id, log time, the flat JSON payload (with
/// the residual's members when the sample has one).
pub fn message_data(
    subscription: u32,
    log_time_ns: u64,
    sample: &Sample,
    residual: Option<[f64; 4]>,
) -> Vec<u8> {
    let mut b = Vec::with_capacity(MESSAGE_DATA_HEADER + 500);
    b.push(OP_MESSAGE_DATA);
    b.extend_from_slice(&subscription.to_le_bytes());
    b.extend_from_slice(&log_time_ns.to_le_bytes());
    columns::flat_json_into(&mut b, sample);
    if let Some(e) = residual {
        // The flat object ends in '}': its members go before it.
        b.pop();
        for ((name, _), v) in RESIDUAL_MEMBERS.iter().zip(e) {
            b.extend_from_slice(b",\"");
            b.extend_from_slice(name.as_bytes());
            b.extend_from_slice(b"\":");
            // A number into a Vec cannot fail; a non-finite one is written as null.
            let _ = serde_json::to_writer(&mut b, &v);
        }
        b.push(b'}');
    }
    b
}

/// This server process's `sessionId` (a client reconnecting to the same process sees the
/// same one).
fn server_session_id() -> &'static str {
    static ID: OnceLock<String> = OnceLock::new();
    ID.get_or_init(|| uuid::Uuid::new_v4().to_string())
}

/// An advertised channel.
#[derive(Debug, Serialize)]
#[serde(rename_all = "camelCase")]
struct Channel {
    id: u32,
    topic: String,
    encoding: &'static str,
    schema_name: &'static str,
    schema: &'static str,
    schema_encoding: &'static str,
}

/// What the server sends as JSON text.
#[derive(Debug, Serialize)]
#[serde(tag = "op", rename_all = "camelCase")]
enum ServerMsg {
    ServerInfo {
        name: String,
        capabilities: [&'static str; 0],
        #[serde(rename = "supportedEncodings")]
        supported_encodings: [&'static str; 1],
        metadata: BTreeMap<&'static str, String>,
        #[serde(rename = "sessionId")]
        session_id: &'static str,
    },
    Status {
        level: u8,
        message: String,
    },
    Advertise {
        channels: Vec<Channel>,
    },
    Unadvertise {
        #[serde(rename = "channelIds")]
        channel_ids: Vec<u32>,
    },
}

#[derive(Debug, Deserialize)]
struct SubscribeMsg {
    subscriptions: Vec<SubscriptionReq>,
}

#[derive(Debug, Deserialize)]
struct SubscriptionReq {
    id: u32,
    #[serde(rename = "channelId")]
    channel_id: u32,
}

#[derive(Debug, Deserialize)]
struct UnsubscribeMsg {
    #[serde(rename = "subscriptionIds")]
    subscription_ids: Vec<u32>,
}

fn bad_request(detail: impl std::fmt::Display) -> Response {
    ApiError::BadBody {
        status: StatusCode::BAD_REQUEST,
        detail: detail.to_string(),
        field: None,
    }
    .into_response()
}

/// The route's handler.
pub async fn serve(
    State(st): State<AppState>,
    Extension(caller): Extension<Caller>,
    q: Result<Query<FoxgloveQuery>, QueryRejection>,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Response {
    let q = match q {
        Ok(Query(q)) => q,
        Err(e) => return bad_request(e),
    };
    let d = SubscribeOpts::default();
    let opts = SubscribeOpts {
        batch_hz: q.batch_hz.unwrap_or(d.batch_hz),
        decimation: q.decimation.unwrap_or(d.decimation),
        fields: Fields::all().with(Fields::NS).with(Fields::RESIDUAL),
        queue: q.queue.unwrap_or(d.queue),
    };
    if let Err(e) = opts.check() {
        return bad_request(e);
    }
    let mut ws = match ws {
        Ok(ws) => ws,
        Err(e) => {
            return ApiError::UpgradeRequired(format!(
                "a WebSocket upgrade (subprotocol {SUBPROTOCOL}) is required: {e}"
            ))
            .into_response()
        }
    };
    if !ws.requested_protocols().any(|p| p == SUBPROTOCOL) {
        return bad_request(format!(
            "the Foxglove WebSocket protocol needs the subprotocol '{SUBPROTOCOL}' \
             (Sec-WebSocket-Protocol); this client did not offer it"
        ));
    }
    // Foxglove clients cannot send a login message first: a token header (or
    // --public-read) is how they get in.
    let Some(who) = caller.0 else {
        return ApiError::Denied {
            status: StatusCode::UNAUTHORIZED,
            detail: "the Foxglove endpoint needs 'Authorization: Bearer <token>' on the upgrade \
                     (or a server started with --public-read)"
                .into(),
        }
        .into_response();
    };
    let place = match st.auth.open_stream(&who, None) {
        Ok(p) => p,
        Err(e) => return ApiError::from(e).into_response(),
    };
    ws.set_selected_protocol(HeaderValue::from_static(SUBPROTOCOL));
    ws.write_buffer_size(0)
        .read_buffer_size(READ_BUFFER)
        .max_write_buffer_size(MAX_WRITE_BUFFER)
        .max_message_size(MAX_READ_MESSAGE)
        .on_upgrade(move |socket| async move {
            tracing::debug!("foxglove client connected");
            let (tx, rx) = mpsc::channel(FORWARD_QUEUE);
            let mut conn = Conn {
                st,
                who,
                _place: place,
                socket,
                opts,
                channels: BTreeMap::new(),
                sessions_of: HashMap::new(),
                next_channel: 1,
                subs: HashMap::new(),
                by_client_id: HashMap::new(),
                next_key: 0,
                tx,
                rx,
            };
            match conn.serve().await {
                Ok(()) => tracing::debug!("foxglove client left"),
                Err(why) => tracing::debug!(why, "foxglove client dropped"),
            }
        })
}

/// One subscription of a connection.
struct Sub {
    /// The id the client chose.
    client_id: u32,
    channel: u32,
    /// Moves the hub's messages into the connection's queue.
    task: tokio::task::JoinHandle<()>,
}

struct Conn {
    st: AppState,
    /// Who is on the socket (closed when their token stops working).
    who: Principal,
    /// Held while the socket is open: one of the token's stream places.
    _place: StreamPlace,
    socket: WebSocket,
    opts: SubscribeOpts,
    /// Advertised sessions and their channel ids.
    channels: BTreeMap<String, u32>,
    /// Channel id → session.
    sessions_of: HashMap<u32, String>,
    next_channel: u32,
    /// Live subscriptions by internal key (a client may reuse its ids; keys never repeat,
    /// so a message still queued for an old subscription is never misattributed).
    subs: HashMap<u64, Sub>,
    by_client_id: HashMap<u32, u64>,
    next_key: u64,
    tx: mpsc::Sender<(u64, TelemetryMsg)>,
    rx: mpsc::Receiver<(u64, TelemetryMsg)>,
}

impl Drop for Conn {
    fn drop(&mut self) {
        for s in self.subs.values() {
            s.task.abort();
        }
    }
}

type ConnResult = Result<(), &'static str>;

impl Conn {
    async fn send(&mut self, msg: Message) -> ConnResult {
        match tokio::time::timeout(SEND_TIMEOUT, self.socket.send(msg)).await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err("send failed"),
            Err(_) => Err("send timed out"),
        }
    }

    async fn send_json(&mut self, msg: &ServerMsg) -> ConnResult {
        let text = serde_json::to_string(msg).map_err(|_| "serialize")?;
        self.send(Message::text(text)).await
    }

    async fn status(&mut self, level: u8, message: String) -> ConnResult {
        self.send_json(&ServerMsg::Status { level, message }).await
    }

    async fn serve(&mut self) -> ConnResult {
        // Follow creations and deletions from before the first listing on, so none is missed.
        let mut changes = self.st.lab.sessions.changes();
        changes.borrow_and_update();
        let mut metadata = BTreeMap::new();
        metadata.insert("node", self.st.node.to_string());
        metadata.insert("schema_version", SCHEMA_VERSION.to_string());
        self.send_json(&ServerMsg::ServerInfo {
            name: format!("pendulab {}", self.st.node),
            capabilities: [],
            supported_encodings: ["json"],
            metadata,
            session_id: server_session_id(),
        })
        .await?;
        self.sync_sessions(true).await?;

        let mut ping = tokio::time::interval(PING_EVERY);
        ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        ping.tick().await;
        let mut heard = Instant::now();
        let mut follow = true;
        let (lab, who) = (self.st.lab.clone(), self.who.clone());
        let gone = super::auth::token_gone(&lab, &who);
        tokio::pin!(gone);
        loop {
            tokio::select! {
                () = &mut gone => {
                    super::auth::close_policy(&mut self.socket, "unauthorized: the token was revoked or expired").await;
                    return Err("token revoked");
                }
                changed = changes.changed(), if follow => match changed {
                    Ok(()) => self.sync_sessions(false).await?,
                    // The sessions are gone (the server is stopping).
                    Err(_) => follow = false,
                },
                Some((key, msg)) = self.rx.recv() => self.forward(key, msg).await?,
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
                            self.status(
                                ERROR,
                                "binary client messages (client publishing, service calls) \
                                 need capabilities this server does not offer"
                                    .into(),
                            )
                            .await?
                        }
                        Some(Ok(Message::Ping(_) | Message::Pong(_))) => {}
                    }
                }
                _ = ping.tick() => {
                    if heard.elapsed() > PONG_TIMEOUT {
                        return Err("no pong in time");
                    }
                    self.send(Message::Ping(Default::default())).await.map_err(|_| "ping failed")?;
                }
            }
        }
    }

    /// Advertises new sessions and unadvertises deleted ones (`first`: always sends an
    /// advertise, as the protocol asks of a new connection).
    async fn sync_sessions(&mut self, first: bool) -> ConnResult {
        let ids: BTreeSet<String> = self.st.lab.sessions.ids().into_iter().collect();
        let gone: Vec<String> = self
            .channels
            .keys()
            .filter(|s| !ids.contains(*s))
            .cloned()
            .collect();
        let mut removed = Vec::new();
        for session in gone {
            if let Some(ch) = self.channels.remove(&session) {
                self.sessions_of.remove(&ch);
                let keys: Vec<u64> = self
                    .subs
                    .iter()
                    .filter(|(_, s)| s.channel == ch)
                    .map(|(k, _)| *k)
                    .collect();
                for k in keys {
                    self.drop_sub(k);
                }
                removed.push(ch);
            }
        }
        if !removed.is_empty() {
            self.send_json(&ServerMsg::Unadvertise {
                channel_ids: removed,
            })
            .await?;
        }
        let mut added = Vec::new();
        for session in ids {
            if self.channels.contains_key(&session) {
                continue;
            }
            let id = self.next_channel;
            self.next_channel = self.next_channel.wrapping_add(1);
            self.channels.insert(session.clone(), id);
            self.sessions_of.insert(id, session.clone());
            added.push(Channel {
                id,
                topic: topic(&session),
                encoding: "json",
                schema_name: SCHEMA_NAME,
                schema: schema(),
                schema_encoding: "jsonschema",
            });
        }
        if first || !added.is_empty() {
            self.send_json(&ServerMsg::Advertise { channels: added })
                .await?;
        }
        Ok(())
    }

    fn drop_sub(&mut self, key: u64) {
        if let Some(s) = self.subs.remove(&key) {
            s.task.abort();
            if self.by_client_id.get(&s.client_id) == Some(&key) {
                self.by_client_id.remove(&s.client_id);
            }
        }
    }

    /// Sends a hub message of subscription `key` on (stale keys are ignored).
    async fn forward(&mut self, key: u64, msg: TelemetryMsg) -> ConnResult {
        let Some(sub) = self.subs.get(&key) else {
            return Ok(());
        };
        let (client_id, channel) = (sub.client_id, sub.channel);
        match msg {
            TelemetryMsg::Frames(f) => {
                let frames: Vec<Message> = f
                    .samples
                    .iter()
                    .map(|s| {
                        let ns = match s.ns {
                            Some(ns) if ns > 0 => ns,
                            _ => unix_ns(Instant::now()),
                        };
                        let data = message_data(client_id, ns, &sample_of(s), s.residual);
                        Message::Binary(data.into())
                    })
                    .collect();
                // One deadline for the whole batch.
                let sent = tokio::time::timeout(SEND_TIMEOUT, async {
                    for m in frames {
                        self.socket.send(m).await?;
                    }
                    Ok::<(), axum::Error>(())
                })
                .await;
                match sent {
                    Ok(Ok(())) => Ok(()),
                    Ok(Err(_)) => Err("send failed"),
                    Err(_) => Err("send timed out"),
                }
            }
            TelemetryMsg::Dropped(d) => {
                let topic = self.sessions_of.get(&channel).map(|s| topic(s));
                self.status(
                    WARNING,
                    format!(
                        "subscription {client_id} ({}): {} batches of samples dropped \
                         (the client reads too slowly)",
                        topic.as_deref().unwrap_or("?"),
                        d.count
                    ),
                )
                .await
            }
            TelemetryMsg::Event(e) => self.status(INFO, event_text(&e)).await,
        }
    }

    async fn command(&mut self, text: &str) -> ConnResult {
        match parse_op(text) {
            Ok(ClientOp::Subscribe(subs)) => {
                for (id, channel) in subs {
                    if let Err((level, e)) = self.subscribe(id, channel) {
                        self.status(level, e).await?;
                    }
                }
                Ok(())
            }
            Ok(ClientOp::Unsubscribe(ids)) => {
                for id in ids {
                    match self.by_client_id.get(&id).copied() {
                        Some(key) => self.drop_sub(key),
                        None => {
                            self.status(WARNING, format!("no subscription {id} to end"))
                                .await?
                        }
                    }
                }
                Ok(())
            }
            Err(message) => self.status(ERROR, message).await,
        }
    }

    /// Starts subscription `id` (the client's) on `channel`; the error has its level.
    fn subscribe(&mut self, id: u32, channel: u32) -> Result<(), (u8, String)> {
        if self.by_client_id.contains_key(&id) {
            return Err((ERROR, format!("subscription id {id} is already in use")));
        }
        let Some(session) = self.sessions_of.get(&channel).cloned() else {
            return Err((ERROR, format!("no channel {channel}")));
        };
        if let Some(s) = self.subs.values().find(|s| s.channel == channel) {
            return Err((
                WARNING,
                format!(
                    "channel {channel} is already subscribed (subscription {}); ignored",
                    s.client_id
                ),
            ));
        }
        let Some(hub) = self.st.lab.sessions.hub(&session) else {
            return Err((ERROR, format!("session {session} is gone")));
        };
        let mut sub = hub.subscribe(self.opts);
        let key = self.next_key;
        self.next_key += 1;
        let tx = self.tx.clone();
        // While the connection's queue is full this waits, and the hub queue drops its
        // oldest batches (counted and reported as a `dropped` message).
        let task = tokio::spawn(async move {
            while let Some(m) = sub.recv().await {
                if tx.send((key, m)).await.is_err() {
                    break;
                }
            }
        });
        self.subs.insert(
            key,
            Sub {
                client_id: id,
                channel,
                task,
            },
        );
        self.by_client_id.insert(id, key);
        Ok(())
    }
}

/// A client's JSON text message, parsed: what a connection carries out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum ClientOp {
    /// `subscribe`: (the client's subscription id, channel id) pairs, in order.
    Subscribe(Vec<(u32, u32)>),
    /// `unsubscribe`: the client's subscription ids, in order.
    Unsubscribe(Vec<u32>),
}

/// Parses one JSON text message of a Foxglove client, or says why not (the text of an
/// error status): not JSON, no string `op`, an op this server does not offer, or a
/// malformed `subscribe`/`unsubscribe`, naming the member (`subscriptions[0].channelId`).
pub(crate) fn parse_op(text: &str) -> Result<ClientOp, String> {
    let v: Value =
        serde_json::from_str(text).map_err(|e| format!("malformed JSON message: {e}"))?;
    let Some(op) = v.get("op").and_then(Value::as_str).map(str::to_string) else {
        return Err("a JSON message needs a string field 'op'".into());
    };
    fn members<T: serde::de::DeserializeOwned>(v: Value, op: &str) -> Result<T, String> {
        serde_path_to_error::deserialize(v).map_err(|e| match e.path().to_string() {
            // At the top the message names the member itself (`missing field …`).
            at if at == "." => format!("malformed {op}: {}", e.into_inner()),
            at => format!("malformed {op}: {at}: {}", e.into_inner()),
        })
    }
    match op.as_str() {
        "subscribe" => members::<SubscribeMsg>(v, &op).map(|m| {
            ClientOp::Subscribe(
                m.subscriptions
                    .into_iter()
                    .map(|r| (r.id, r.channel_id))
                    .collect(),
            )
        }),
        "unsubscribe" => {
            members::<UnsubscribeMsg>(v, &op).map(|m| ClientOp::Unsubscribe(m.subscription_ids))
        }
        other => {
            let capability = match other {
                "advertise" | "unadvertise" => Some("clientPublish"),
                "getParameters" | "setParameters" => Some("parameters"),
                "subscribeParameterUpdates" | "unsubscribeParameterUpdates" => {
                    Some("parametersSubscribe")
                }
                "subscribeConnectionGraph" | "unsubscribeConnectionGraph" => {
                    Some("connectionGraph")
                }
                "fetchAsset" => Some("assets"),
                _ => None,
            };
            Err(match capability {
                Some(c) => format!(
                    "op '{other}' needs the '{c}' capability, which this server does not offer"
                ),
                // The client's own text, cut and escaped: a status may end up in its log.
                None => format!(
                    "unknown op '{}'",
                    pendulab_protocol::access::log_safe(other)
                ),
            })
        }
    }
}

fn event_text(e: &EventMsg) -> String {
    let what = match e.event {
        EventKind::RunStarted => "run_started",
        EventKind::StateChanged => "state_changed",
        EventKind::RunEnded => "run_ended",
        EventKind::SessionClosed => "session_closed",
    };
    let mut s = format!("session {}: {what}, state {}", e.session, e.state.as_str());
    if let Some(run) = &e.run {
        s.push_str(&format!(", run {run}"));
    }
    if let Some(reason) = &e.reason {
        s.push_str(&format!(", reason: {reason}"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use serde_json::json;

    /// A value of any JSON type, often one an id field could almost take.
    fn id_value() -> impl Strategy<Value = Value> {
        prop_oneof![
            4 => any::<u32>().prop_map(Value::from),
            1 => any::<i64>().prop_map(Value::from),
            1 => Just(json!(u64::MAX)),
            1 => Just(json!(4_294_967_296u64)),
            1 => Just(json!(-1)),
            1 => Just(json!(1.5)),
            1 => Just(json!(1e300)),
            1 => Just(json!("1")),
            1 => Just(Value::Null),
            1 => Just(json!([1])),
        ]
    }

    /// Client messages: mostly the two ops this server takes, with members right and wrong,
    /// and ops it does not offer or does not know.
    fn message() -> impl Strategy<Value = String> {
        let op = prop_oneof![
            4 => Just(json!("subscribe")),
            3 => Just(json!("unsubscribe")),
            1 => Just(json!("advertise")),
            1 => Just(json!("fetchAsset")),
            1 => ".{0,300}".prop_map(Value::from),
            1 => Just(json!(1)),
            1 => Just(Value::Null),
        ];
        let sub = prop_oneof![
            3 => (any::<u32>(), any::<u32>()).prop_map(|(id, ch)| json!({"id": id, "channelId": ch})),
            1 => prop::collection::btree_map(
                prop_oneof![Just("id".to_string()), Just("channelId".to_string()), ".{0,6}"],
                id_value(),
                0..4,
            )
            .prop_map(|m| Value::Object(m.into_iter().collect())),
        ];
        let id = prop_oneof![3 => any::<u32>().prop_map(Value::from), 1 => id_value()];
        let list = prop_oneof![
            4 => prop::collection::vec(sub, 0..6).prop_map(Value::Array),
            3 => prop::collection::vec(id, 0..6).prop_map(Value::Array),
            1 => id_value(),
        ];
        let member = prop_oneof![
            Just("subscriptions".to_string()),
            Just("subscriptionIds".to_string()),
            ".{0,8}",
        ];
        let doc = (
            prop::option::weighted(0.9, op),
            prop::collection::btree_map(member, list, 0..3),
        )
            .prop_map(|(op, mut m)| {
                let mut o: serde_json::Map<String, Value> =
                    std::mem::take(&mut m).into_iter().collect();
                if let Some(op) = op {
                    o.insert("op".into(), op);
                }
                Value::Object(o).to_string()
            });
        let subscribe = prop::collection::vec((any::<u32>(), any::<u32>()), 0..6).prop_map(|p| {
            let subs: Vec<Value> = p
                .iter()
                .map(|(i, c)| json!({"id": i, "channelId": c}))
                .collect();
            json!({"op": "subscribe", "subscriptions": subs}).to_string()
        });
        let unsubscribe = prop::collection::vec(any::<u32>(), 0..6)
            .prop_map(|ids| json!({"op": "unsubscribe", "subscriptionIds": ids}).to_string());
        prop_oneof![
            6 => doc,
            2 => subscribe,
            1 => unsubscribe,
            1 => ".{0,64}",
            1 => prop::collection::vec(any::<u8>(), 0..64)
                .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
            // A message cut anywhere.
            1 => (Just(r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":2}]}"#), 0usize..60)
                .prop_map(|(t, n)| t[..n].to_string()),
        ]
    }

    /// The (id, channelId) pairs a document holds, if every entry has u32s for both.
    fn pairs_of(doc: &Value) -> Option<Vec<(u32, u32)>> {
        let u32_of = |v: &Value| v.as_u64().and_then(|n| u32::try_from(n).ok());
        doc.get("subscriptions")?
            .as_array()?
            .iter()
            .map(|s| Some((u32_of(s.get("id")?)?, u32_of(s.get("channelId")?)?)))
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 1024,
            failure_persistence: None,
            rng_algorithm: proptest::test_runner::RngAlgorithm::ChaCha,
            ..ProptestConfig::default()
        })]

        /// Any text: an op exactly when the document is one, else a status that says what
        /// is wrong (syntax, the `op`, the member by name), bounded where it echoes the op.
        #[test]
        fn client_ops_parse_or_say_why(text in message()) {
            let doc: Option<Value> = serde_json::from_str(&text).ok();
            let op = doc.as_ref().and_then(|d| d.get("op")).and_then(Value::as_str);
            match parse_op(&text) {
                Ok(ClientOp::Subscribe(p)) => {
                    prop_assert_eq!(op, Some("subscribe"));
                    prop_assert_eq!(Some(p), doc.as_ref().and_then(pairs_of));
                }
                Ok(ClientOp::Unsubscribe(ids)) => {
                    prop_assert_eq!(op, Some("unsubscribe"));
                    let want: Option<Vec<u32>> = doc
                        .as_ref()
                        .and_then(|d| d.get("subscriptionIds"))
                        .and_then(Value::as_array)
                        .and_then(|a| a.iter().map(|v| v.as_u64().and_then(|n| u32::try_from(n).ok())).collect());
                    prop_assert_eq!(Some(ids), want);
                }
                Err(m) => match (&doc, op) {
                    (None, _) => prop_assert!(m.starts_with("malformed JSON message: "), "{}", m),
                    (Some(_), None) => prop_assert_eq!(m, "a JSON message needs a string field 'op'"),
                    (Some(d), Some(o @ ("subscribe" | "unsubscribe"))) => {
                        prop_assert!(m.starts_with(&format!("malformed {o}: ")), "{}", m);
                        // The member, by its path or in serde's own words.
                        prop_assert!(
                            m.contains("subscriptions") || m.contains("subscriptionIds") || m.contains('`'),
                            "{} → {}", d, m
                        );
                        if o == "subscribe" {
                            prop_assert!(pairs_of(d).is_none(), "{} refused: {}", d, m);
                        }
                    }
                    (Some(_), Some(o)) => {
                        prop_assert!(m.contains("capability") || m.starts_with("unknown op '"), "{}", m);
                        let limit = pendulab_protocol::access::MAX_LOGGED_TEXT * 6 + 64;
                        prop_assert!(m.len() <= limit, "{} bytes for op of {}", m.len(), o.len());
                    }
                },
            }
        }
    }

    #[test]
    fn client_ops_name_the_member_that_is_wrong() {
        assert_eq!(
            parse_op(
                r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":2},{"id":3,"channelId":4}]}"#
            ),
            Ok(ClientOp::Subscribe(vec![(1, 2), (3, 4)]))
        );
        assert_eq!(
            parse_op(r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":"x"}]}"#),
            Err("malformed subscribe: subscriptions[0].channelId: invalid type: string \"x\", expected u32".into())
        );
        assert_eq!(
            parse_op(r#"{"op":"subscribe"}"#),
            Err("malformed subscribe: missing field `subscriptions`".into())
        );
        assert_eq!(
            parse_op(r#"{"op":"unsubscribe","subscriptionIds":[-1]}"#),
            Err("malformed unsubscribe: subscriptionIds[0]: invalid value: integer `-1`, expected u32".into())
        );
        let long = format!(r#"{{"op":"{}\n"}}"#, "x".repeat(10_000));
        let m = parse_op(&long).expect_err("unknown");
        assert!(m.len() < 300 && !m.contains('\n'), "{m}");
    }

    #[test]
    fn schema_describes_the_payload_exactly() {
        let schema: Value = serde_json::from_str(schema()).unwrap();
        assert_eq!(schema["title"], SCHEMA_NAME);
        let props = schema["properties"].as_object().unwrap();
        let payload = sample_of(&FrameSample {
            k: Some(3),
            t: Some(0.003),
            x: Some([1.0, 2.0, 3.0, 4.0]),
            x_hat: Some([5.0, 6.0, 7.0, 8.0]),
            y: Some([9.0, 10.0]),
            r: Some([11.0, 12.0, 13.0, 14.0]),
            u: Some(0.5),
            ns: Some(1),
            residual: None,
        });
        let b = message_data(1, 0, &payload, Some([0.1, 0.2, 0.3, 0.4]));
        let v: Value = serde_json::from_slice(&b[MESSAGE_DATA_HEADER..]).unwrap();
        let v = v.as_object().unwrap();
        let mut a: Vec<&String> = v.keys().collect();
        let mut b: Vec<&String> = props.keys().collect();
        a.sort();
        b.sort();
        assert_eq!(a, b, "payload fields = schema properties");
        assert_eq!(v["theta2"], 3.0);
        assert_eq!(v["r_theta1"], 11.0);
        assert_eq!(v["y2"], 10.0);
        assert_eq!(v["k"], 3);
        assert_eq!(v["residual_theta2"], 0.3);
        assert_eq!(schema["required"].as_array().unwrap().len(), 17);
        // Without a residual the payload is the flat sample alone.
        let b = message_data(1, 0, &payload, None);
        let v: Value = serde_json::from_slice(&b[MESSAGE_DATA_HEADER..]).unwrap();
        assert_eq!(v.as_object().unwrap().len(), 17);
    }

    #[test]
    fn message_data_layout() {
        let p = sample_of(&FrameSample {
            k: Some(42),
            ..FrameSample::default()
        });
        let b = message_data(7, 0x0102_0304_0506_0708, &p, None);
        assert_eq!(b[0], OP_MESSAGE_DATA);
        assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
        assert_eq!(
            u64::from_le_bytes(b[5..13].try_into().unwrap()),
            0x0102_0304_0506_0708
        );
        let v: Value = serde_json::from_slice(&b[MESSAGE_DATA_HEADER..]).unwrap();
        assert_eq!(v["k"], 42);
        assert!(v["u"].is_null(), "NaN travels as null: {v}");
    }

    #[test]
    fn server_messages_use_the_protocol_field_names() {
        let mut metadata = BTreeMap::new();
        metadata.insert("node", "lab-1".to_string());
        let info = serde_json::to_value(ServerMsg::ServerInfo {
            name: "pendulab lab-1".into(),
            capabilities: [],
            supported_encodings: ["json"],
            metadata,
            session_id: "x",
        })
        .unwrap();
        assert_eq!(
            info,
            serde_json::json!({"op": "serverInfo", "name": "pendulab lab-1", "capabilities": [],
                "supportedEncodings": ["json"], "metadata": {"node": "lab-1"}, "sessionId": "x"})
        );
        let adv = serde_json::to_value(ServerMsg::Advertise {
            channels: vec![Channel {
                id: 1,
                topic: topic("s"),
                encoding: "json",
                schema_name: SCHEMA_NAME,
                schema: "{}",
                schema_encoding: "jsonschema",
            }],
        })
        .unwrap();
        assert_eq!(
            adv,
            serde_json::json!({"op": "advertise", "channels": [{"id": 1, "topic": "/pendulab/s/state",
                "encoding": "json", "schemaName": "pendulab.State", "schema": "{}",
                "schemaEncoding": "jsonschema"}]})
        );
        let un = serde_json::to_value(ServerMsg::Unadvertise {
            channel_ids: vec![1, 2],
        })
        .unwrap();
        assert_eq!(
            un,
            serde_json::json!({"op": "unadvertise", "channelIds": [1, 2]})
        );
        let st = serde_json::to_value(ServerMsg::Status {
            level: WARNING,
            message: "m".into(),
        })
        .unwrap();
        assert_eq!(
            st,
            serde_json::json!({"op": "status", "level": 1, "message": "m"})
        );
    }
}
