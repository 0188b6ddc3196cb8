//! Live telemetry on the wire: what a session's stream sends (frames, events, drop
//! notices, replies) and what a client may send back (subscribe, commands).
//!
//! The same documents travel over the WebSocket (`/api/v1/sessions/{id}/stream`) and
//! zenoh. Every message carries `v` ([`crate::SCHEMA_VERSION`]) and the stream's `seq`,
//! which counts the messages of one subscription; a gap in `seq` is always announced by a
//! [`DroppedMsg`] naming how many messages were lost.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::{SessionState, State};

/// Which fields of a sample a subscriber wants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Fields(u16);

impl Fields {
    /// Step index k.
    pub const K: Fields = Fields(1);
    /// Simulated time t.
    pub const T: Fields = Fields(1 << 1);
    /// True state x.
    pub const X: Fields = Fields(1 << 2);
    /// Estimate x̂.
    pub const X_HAT: Fields = Fields(1 << 3);
    /// Measured angles y.
    pub const Y: Fields = Fields(1 << 4);
    /// Reference r.
    pub const R: Fields = Fields(1 << 5);
    /// Torque u.
    pub const U: Fields = Fields(1 << 6);
    /// When the server produced the sample (Unix ns); off unless asked for.
    pub const NS: Fields = Fields(1 << 7);
    /// The design model's one-step-ahead prediction error (docs/telemetry.md); off unless
    /// asked for.
    pub const RESIDUAL: Fields = Fields(1 << 8);
    /// The names, in wire order.
    pub const NAMES: [(&'static str, Fields); 9] = [
        ("k", Fields::K),
        ("t", Fields::T),
        ("x", Fields::X),
        ("x_hat", Fields::X_HAT),
        ("y", Fields::Y),
        ("r", Fields::R),
        ("u", Fields::U),
        ("ns", Fields::NS),
        ("residual", Fields::RESIDUAL),
    ];

    /// Every sample field (k, t, x, x_hat, y, r, u), without the timestamp.
    pub const fn all() -> Fields {
        Fields(0x7f)
    }

    /// No field.
    pub const fn none() -> Fields {
        Fields(0)
    }

    /// Whether every field of `other` is in `self`.
    pub const fn contains(self, other: Fields) -> bool {
        self.0 & other.0 == other.0
    }

    /// The union.
    pub const fn with(self, other: Fields) -> Fields {
        Fields(self.0 | other.0)
    }

    /// Parses a comma-separated list such as `x,u,r` (`all` for every sample field).
    pub fn parse(list: &str) -> Result<Fields, String> {
        let mut f = Fields::none();
        for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            if name == "all" {
                f = f.with(Fields::all());
                continue;
            }
            let Some((_, bit)) = Fields::NAMES.iter().find(|(n, _)| *n == name) else {
                return Err(format!(
                    "unknown field '{name}' (known: k, t, x, x_hat, y, r, u, ns, residual, all)"
                ));
            };
            f = f.with(*bit);
        }
        if f == Fields::none() {
            return Err("at least one field is needed".into());
        }
        Ok(f)
    }

    /// The comma-separated names.
    pub fn names(self) -> String {
        Fields::NAMES
            .iter()
            .filter(|(_, b)| self.contains(*b))
            .map(|(n, _)| *n)
            .collect::<Vec<_>>()
            .join(",")
    }
}

impl Default for Fields {
    fn default() -> Self {
        Fields::all()
    }
}

impl JsonSchema for Fields {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Fields".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "string",
            "description": "Comma-separated sample fields: k, t, x, x_hat, y, r, u, ns, residual, or all (k through u)",
            "examples": ["k,t,x,x_hat,y,r,u"],
        })
    }
}

impl Serialize for Fields {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.names())
    }
}

impl<'de> Deserialize<'de> for Fields {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Fields::parse(&s).map_err(serde::de::Error::custom)
    }
}

/// One sample in a frames message: only the fields the subscriber asked for are present.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FrameSample {
    /// Step index k.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k: Option<u64>,
    /// Simulated time t = k·Ts (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
    /// True (or best reported) state x_k.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x: Option<State>,
    /// EKF estimate x̂_k.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_hat: Option<State>,
    /// Measured angles y_k.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y: Option<[f64; 2]>,
    /// Reference r_k.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r: Option<State>,
    /// Torque u_k (N·m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u: Option<f64>,
    /// When the server's loop produced this sample (ns since the Unix epoch).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ns: Option<u64>,
    /// The design model's one-step-ahead prediction error e_k = m_k − Φ(x_{k−1}, u_{k−1})
    /// in [θ1, ω1, θ2, ω2] (rad, rad/s); absent at a run's first sample.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual: Option<State>,
}

/// `{"type":"frames"}`: a batch of consecutive (decimated) samples of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FramesMsg {
    /// Schema version.
    pub v: u32,
    /// Message number of this subscription (0, 1, 2, …).
    pub seq: u64,
    /// Session id.
    pub session: String,
    /// Run id.
    pub run: String,
    /// Simulated time of the first sample (s).
    pub t0: f64,
    /// Step index of the first sample.
    pub k0: u64,
    /// When the loop produced the last sample of the batch (ns since the Unix epoch).
    pub ns: u64,
    /// The samples, oldest first.
    pub samples: Vec<FrameSample>,
}

/// What happened, in an [`EventMsg`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A run started (its id in `run`).
    RunStarted,
    /// The run was paused or resumed (`state` says which).
    StateChanged,
    /// The run ended: finished, stopped (`reason` says by whom: a request, an e-stop, a
    /// shutdown) or faulted (`reason` says why).
    RunEnded,
    /// The session was deleted or the server is shutting down; the stream ends.
    SessionClosed,
}

/// `{"type":"event"}`: a state change of the session or its run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EventMsg {
    /// Schema version.
    pub v: u32,
    /// Message number of this subscription.
    pub seq: u64,
    /// Session id.
    pub session: String,
    /// What happened.
    pub event: EventKind,
    /// The run concerned, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run: Option<String>,
    /// The state after the event.
    pub state: SessionState,
    /// Why (faults, stops).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Steps the run had executed when the event was sent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<u64>,
    /// When the server emitted it (ns since the Unix epoch).
    pub ns: u64,
}

/// `{"type":"dropped"}`: this many messages were lost before this one (the subscriber's
/// queue was full; the oldest went).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DroppedMsg {
    /// Schema version.
    pub v: u32,
    /// Message number of this subscription.
    pub seq: u64,
    /// Messages dropped since the last notice.
    pub count: u64,
}

/// Everything a session's telemetry stream carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum TelemetryMsg {
    /// A batch of samples.
    Frames(FramesMsg),
    /// A state change.
    Event(EventMsg),
    /// Lost messages.
    Dropped(DroppedMsg),
}

impl TelemetryMsg {
    /// The message's `seq`.
    pub fn seq(&self) -> u64 {
        match self {
            TelemetryMsg::Frames(m) => m.seq,
            TelemetryMsg::Event(m) => m.seq,
            TelemetryMsg::Dropped(m) => m.seq,
        }
    }
}

/// Subscription options as a client sends them (query string or a `subscribe` message).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SubscribeRequest {
    /// Messages per second (1..=1000; default 50).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batch_hz: Option<f64>,
    /// Send every Nth sample (>= 1; default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decimation: Option<u32>,
    /// Fields of each sample, e.g. `x,u,r` (default: k,t,x,x_hat,y,r,u).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fields: Option<Fields>,
    /// Messages the server keeps for this client before dropping the oldest (1..=4096;
    /// default 64).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub queue: Option<usize>,
}

/// What a client may send on a session's stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMsg {
    /// Set or change the subscription (before or while streaming).
    Subscribe(SubscribeRequest),
    /// A new final reference θ1 (rad) for the running controller.
    SetReference {
        /// The new final θ1 (rad).
        theta1: f64,
    },
    /// Emergency stop: zero torque now; the run ends as stopped ("e-stop").
    Estop {},
    /// The external controller's torque for step k.
    Torque {
        /// The step the torque is for.
        k: u64,
        /// Torque (N·m).
        u: f64,
    },
}

impl ClientMsg {
    /// The command's name, as on the wire.
    pub fn name(&self) -> &'static str {
        match self {
            ClientMsg::Subscribe(_) => "subscribe",
            ClientMsg::SetReference { .. } => "set_reference",
            ClientMsg::Estop {} => "estop",
            ClientMsg::Torque { .. } => "torque",
        }
    }
}

/// The server's answers to a client's messages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ReplyMsg {
    /// The subscription now in force.
    Subscribed {
        /// Schema version.
        v: u32,
        /// Session id.
        session: String,
        /// Messages per second.
        batch_hz: f64,
        /// Every Nth sample.
        decimation: u32,
        /// Fields of each sample.
        fields: Fields,
        /// Queue length (messages).
        queue: usize,
    },
    /// A command was carried out.
    Ack {
        /// Schema version.
        v: u32,
        /// The command's name.
        command: String,
    },
    /// A message could not be understood or carried out; the stream continues.
    Error {
        /// Schema version.
        v: u32,
        /// What went wrong.
        message: String,
    },
}

/// Any message a stream client can receive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum StreamMsg {
    /// Telemetry.
    Telemetry(TelemetryMsg),
    /// An answer to the client.
    Reply(ReplyMsg),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_parse_and_print() {
        let f = Fields::parse("x, u,r").unwrap();
        assert!(f.contains(Fields::X) && f.contains(Fields::U) && f.contains(Fields::R));
        assert!(!f.contains(Fields::K));
        assert_eq!(f.names(), "x,r,u");
        assert!(Fields::parse("x,q")
            .unwrap_err()
            .contains("unknown field 'q'"));
        assert!(Fields::parse("").is_err());
        assert_eq!(Fields::parse("all").unwrap(), Fields::all());
    }

    #[test]
    fn messages_round_trip_with_their_type_tags() {
        let m = TelemetryMsg::Dropped(DroppedMsg {
            v: 1,
            seq: 7,
            count: 3,
        });
        let s = serde_json::to_string(&m).unwrap();
        assert_eq!(s, r#"{"type":"dropped","v":1,"seq":7,"count":3}"#);
        let back: StreamMsg = serde_json::from_str(&s).unwrap();
        assert_eq!(back, StreamMsg::Telemetry(m));
        let c: ClientMsg =
            serde_json::from_str(r#"{"type":"set_reference","theta1":2.0}"#).unwrap();
        assert_eq!(c, ClientMsg::SetReference { theta1: 2.0 });
        let c: ClientMsg = serde_json::from_str(r#"{"type":"estop"}"#).unwrap();
        assert_eq!(c, ClientMsg::Estop {});
        let c: ClientMsg =
            serde_json::from_str(r#"{"type":"subscribe","fields":"x,u","decimation":10}"#).unwrap();
        assert!(matches!(
            c,
            ClientMsg::Subscribe(SubscribeRequest {
                decimation: Some(10),
                ..
            })
        ));
        assert!(serde_json::from_str::<ClientMsg>(r#"{"type":"estop","x":1}"#).is_err());
        let e: StreamMsg =
            serde_json::from_str(r#"{"type":"error","v":1,"message":"no"}"#).unwrap();
        assert!(matches!(e, StreamMsg::Reply(ReplyMsg::Error { .. })));
    }
}
