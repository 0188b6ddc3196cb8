//! A session's telemetry as zenoh payloads: the session hub's messages at decimation 1,
//! every sample field and the configured batch rate, serialized once to the WebSocket's
//! JSON schema ([`pendulab_protocol::telemetry::TelemetryMsg`]).
//!
//! Frames and `dropped` notices go to `…/telemetry` (a gap in the frames is announced in
//! the same stream), events to `…/events`; `seq` counts the messages of both keys. Frames
//! are made only while some subscriber matches `…/telemetry` (zenoh's matching status
//! drives the subscription's [`FramesSwitch`]): a session nobody watches on zenoh costs
//! no hand-over from the loop, no hub wake-up and no JSON.

use pendulab_protocol::telemetry::Fields;

use super::NodeCtx;
use pendulab_lab::telemetry::{FramesSwitch, SubscribeOpts, Subscriber};

/// Messages kept for zenoh before the hub drops the oldest frames (1 s at 1 kHz batches).
const QUEUE: usize = 1024;

/// One message ready to put.
pub(super) struct Out {
    /// `true` for `…/telemetry` (frames, drop notices), `false` for `…/events`.
    pub is_frames: bool,
    /// The JSON payload.
    pub json: Vec<u8>,
}

/// The session's telemetry subscription.
pub(super) struct Feed {
    /// `None` once the hub has closed (or when the session has none).
    sub: Option<Subscriber>,
}

impl Feed {
    /// Subscribes to session `id`'s hub.
    pub fn subscribe(ctx: &NodeCtx, id: &str) -> Feed {
        let opts = SubscribeOpts {
            batch_hz: ctx.batch_hz,
            decimation: 1,
            fields: Fields::all().with(Fields::RESIDUAL),
            queue: QUEUE,
        };
        let sub = ctx.sessions.hub(id).map(|hub| hub.subscribe(opts));
        if sub.is_none() {
            tracing::debug!(session = %id, "no telemetry hub (session going away)");
        }
        Feed { sub }
    }

    /// The switch that turns the frames on while someone on zenoh watches (`None`
    /// when the session has no hub).
    pub fn frames_switch(&self) -> Option<FramesSwitch> {
        self.sub.as_ref().map(|s| s.frames_switch())
    }

    /// The next message (`None` for one that could not be serialized, or a frames message
    /// that came after the switch went off: nobody on zenoh subscribes to it); pending
    /// forever once the hub has closed.
    pub async fn next(&mut self) -> Option<Out> {
        let Some(sub) = self.sub.as_mut() else {
            return std::future::pending().await;
        };
        let Some(msg) = sub.recv_outgoing().await else {
            self.sub = None;
            return None;
        };
        let is_frames = !msg.is_event();
        if is_frames && !sub.frames_on() {
            // The hub stops making frames for this feed once its switch is off; these
            // are the few made before it was (serializing them would be for nobody).
            return None;
        }
        match msg.to_json() {
            Ok(json) => Some(Out {
                is_frames,
                json: json.into_bytes(),
            }),
            Err(e) => {
                tracing::error!(error = %e, "cannot serialize a telemetry message");
                None
            }
        }
    }
}
