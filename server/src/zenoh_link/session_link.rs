//! One session on zenoh: its publishers, queryable, command subscribers and liveliness
//! token, owned by one task that lives as long as the session.
//!
//! Declared in this order, and the liveliness token last, so that a client that sees the
//! token `pendulab/<node>/sessions/<id>` knows the telemetry subscription is in place
//! (every frame of a run started after that reaches `…/telemetry`). zenoh's callbacks
//! only copy the sample into a bounded queue (`try_send`: a flood of commands or queries
//! is dropped, never blocks zenoh's receive thread); the task does the work, and a child
//! task it owns applies the commands.

use std::sync::Arc;
use std::time::Duration;

use pendulab_protocol::keys::{self, Cmd};
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::qos::Priority;
use zenoh::query::Query;
use zenoh::sample::{Sample, SampleKind};

use super::commands::{self, Incoming, RateLimited};
use super::{zerr, NodeCtx, ZenohError};
use pendulab_protocol::access::log_safe;

/// Queued state queries per session before new ones are dropped.
const QUERY_QUEUE: usize = 16;
/// Queued commands per session before new ones are dropped.
const COMMAND_QUEUE: usize = 64;
/// How long a stopping task may take to undeclare before it is aborted.
const STOP_TIMEOUT: Duration = Duration::from_secs(2);

/// The running task of one session.
pub(super) struct SessionLink {
    stop: oneshot::Sender<()>,
    task: JoinHandle<()>,
}

impl SessionLink {
    /// Starts the task of session `id`.
    pub fn spawn(ctx: Arc<NodeCtx>, id: String) -> SessionLink {
        let (stop, stopped) = oneshot::channel();
        let task = tokio::spawn(async move {
            if let Err(e) = serve(ctx, &id, stopped).await {
                tracing::error!(session = %id, error = %e, "session not on zenoh");
            }
        });
        SessionLink { stop, task }
    }

    /// Whether the task has ended on its own (an error at declaration).
    pub fn is_finished(&self) -> bool {
        self.task.is_finished()
    }

    /// Tells the task to undeclare everything and waits for it (bounded).
    pub async fn stop(self) {
        // The task may have ended already; then there is nothing to tell.
        let _ = self.stop.send(());
        let abort = self.task.abort_handle();
        if tokio::time::timeout(STOP_TIMEOUT, self.task).await.is_err() {
            tracing::warn!("a zenoh session task did not stop in time; aborted");
            abort.abort();
        }
    }
}

async fn serve(
    ctx: Arc<NodeCtx>,
    id: &str,
    mut stopped: oneshot::Receiver<()>,
) -> Result<(), ZenohError> {
    let z = &ctx.session;
    let node = &*ctx.node;
    let telemetry = z
        .declare_publisher(keys::telemetry(node, id))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Drop)
        .await
        .map_err(zerr("declaring the telemetry publisher"))?;
    // Subscribed with frames off: until a subscriber matches …/telemetry, the loop hands
    // this session's samples to nobody (events still come, for …/events).
    let mut feed = super::feed::Feed::subscribe(&ctx, id);
    let frames = feed.frames_switch();
    if let Some(f) = &frames {
        f.set(false);
    }
    // Whether any subscriber matches …/telemetry: the listener is declared before the
    // first read, so no change between the two is lost.
    let f = frames.clone();
    telemetry
        .matching_listener()
        .callback(move |status| {
            if let Some(f) = &f {
                f.set(status.matching());
            }
        })
        .background()
        .await
        .map_err(zerr("declaring the telemetry matching listener"))?;
    if let Ok(status) = telemetry.matching_status().await {
        if status.matching() {
            if let Some(f) = &frames {
                f.set(true);
            }
        }
    }
    let events = z
        .declare_publisher(keys::events(node, id))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Drop)
        .await
        .map_err(zerr("declaring the events publisher"))?;
    // external: each period's observation, put by its own task (never queued behind a
    // telemetry batch), at once (express: no batching), on the real-time priority lane.
    let observation = z
        .declare_publisher(keys::observation(node, id))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .await
        .map_err(zerr("declaring the observation publisher"))?;
    let (obs_stop, obs_stopped) = oneshot::channel();
    let observations = AbortOnDrop(tokio::spawn(observation_loop(
        observation,
        ctx.sessions
            .observations(id, pendulab_lab::external::SUBSCRIBER_QUEUE)
            .ok(),
        id.to_string(),
        obs_stopped,
    )));

    let (qtx, mut queries) = mpsc::channel::<Query>(QUERY_QUEUE);
    let state_key = keys::state(node, id);
    let state_queryable = z
        .declare_queryable(&state_key)
        .callback(move |q| {
            if qtx.try_send(q).is_err() {
                tracing::debug!("state query dropped: queue full");
            }
        })
        .await
        .map_err(zerr("declaring the state queryable"))?;

    let (cmd_tx, incoming) = mpsc::channel::<Incoming>(COMMAND_QUEUE);
    let mut cmd_subscribers = Vec::new();
    for cmd in Cmd::ALL {
        let sub = z.declare_subscriber(keys::cmd(node, id, cmd));
        let sub = if cmd == Cmd::Torque {
            // external: applied in zenoh's callback (the inbox is a few atomics and never
            // waits for the loop): no queue and no task wake-up on the round trip.
            let torque = TorqueSink::new(&ctx, id);
            sub.callback(move |sample| torque.handle(&sample)).await
        } else {
            let tx = cmd_tx.clone();
            sub.callback(move |sample| {
                if sample.kind() != SampleKind::Put {
                    return;
                }
                let msg = Incoming {
                    cmd,
                    key: sample.key_expr().as_str().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                };
                if tx.try_send(msg).is_err() {
                    tracing::debug!(cmd = cmd.as_str(), "command dropped: queue full");
                }
            })
            .await
        }
        .map_err(zerr("declaring a command subscriber"))?;
        cmd_subscribers.push(sub);
    }
    drop(cmd_tx);
    // Commands run in their own task: a reference change or an e-stop waits for the loop
    // (a few ms) without holding up the telemetry. It ends when the subscribers (the
    // only senders) are undeclared.
    let commands = AbortOnDrop(tokio::spawn(command_loop(
        ctx.clone(),
        id.to_string(),
        incoming,
    )));

    let token = z
        .liveliness()
        .declare_token(keys::session(node, id))
        .await
        .map_err(zerr("declaring the session's liveliness token"))?;
    tracing::debug!(session = %id, "session on zenoh");

    loop {
        tokio::select! {
            _ = &mut stopped => break,
            msg = feed.next() => {
                let Some(out) = msg else { continue };
                let publisher = if out.is_frames { &telemetry } else { &events };
                if let Err(e) = publisher.put(out.json).await {
                    tracing::debug!(session = %id, error = %e, "telemetry put failed");
                }
            }
            q = queries.recv() => {
                let Some(q) = q else { break };
                answer_state(&ctx, id, &state_key, q).await;
            }
        }
    }

    // Token first: a client that sees it go knows the rest is going.
    let undeclared = async {
        token.undeclare().await?;
        for s in cmd_subscribers {
            s.undeclare().await?;
        }
        state_queryable.undeclare().await?;
        telemetry.undeclare().await?;
        events.undeclare().await
    };
    undeclared
        .await
        .map_err(zerr("undeclaring the session's zenoh entities"))?;
    commands.join(STOP_TIMEOUT).await;
    // The observation task undeclares its publisher when told to stop.
    let _ = obs_stop.send(());
    observations.join(STOP_TIMEOUT).await;
    tracing::debug!(session = %id, "session off zenoh");
    Ok(())
}

async fn answer_state(ctx: &NodeCtx, id: &str, key: &str, q: Query) {
    let body = match ctx.sessions.frame(id) {
        Ok(frame) => serde_json::to_vec(&frame),
        Err(e) => {
            // The session is being deleted; its task is about to stop.
            tracing::debug!(session = %id, error = %e, "state query for a session going away");
            return;
        }
    };
    match body {
        Ok(body) => {
            if let Err(e) = q
                .reply(key, body)
                .encoding(Encoding::APPLICATION_JSON)
                .await
            {
                tracing::debug!(session = %id, error = %e, "state reply failed");
            }
        }
        Err(e) => tracing::error!(session = %id, error = %e, "cannot serialize the state"),
    }
}

/// external: puts each of the session's observations (JSON) until told to stop or the
/// session is deleted, then undeclares the publisher.
async fn observation_loop(
    publisher: Publisher<'static>,
    observations: Option<mpsc::Receiver<pendulab_lab::external::ObservationFrame>>,
    id: String,
    mut stopped: oneshot::Receiver<()>,
) {
    if let Some(mut rx) = observations {
        loop {
            tokio::select! {
                biased;
                frame = rx.recv() => {
                    let Some(frame) = frame else { break };
                    // Encoded here, off the loop's thread.
                    if let Err(e) = publisher.put(frame.to_json(&id)).await {
                        tracing::debug!(session = %id, error = %e, "observation put failed");
                    }
                }
                _ = &mut stopped => break,
            }
        }
    } else {
        let _ = stopped.await;
    }
    if let Err(e) = publisher.undeclare().await {
        tracing::debug!(session = %id, error = %e, "undeclaring the observation publisher");
    }
}

/// `cmd/torque`, handled in zenoh's callback: key check, parse, validate, and straight
/// into the session's external inbox (lock-free; never waits for the loop).
struct TorqueSink {
    exact: String,
    id: String,
    port: Option<Arc<pendulab_lab::external::ExternalPort>>,
    /// (wildcard keys, refused torques): warnings are rate-limited.
    warn: std::sync::Mutex<(RateLimited, RateLimited)>,
}

impl TorqueSink {
    fn new(ctx: &NodeCtx, id: &str) -> TorqueSink {
        TorqueSink {
            exact: keys::cmd(&ctx.node, id, Cmd::Torque),
            id: id.to_string(),
            // The port lives as long as the session (and so as this subscriber).
            port: ctx.sessions.external_port(id).ok(),
            warn: std::sync::Mutex::new((
                RateLimited::new(Duration::from_secs(5)),
                RateLimited::new(Duration::from_secs(1)),
            )),
        }
    }

    fn handle(&self, sample: &Sample) {
        if sample.kind() != SampleKind::Put {
            return;
        }
        let key = sample.key_expr().as_str();
        if key != self.exact {
            if let Some(n) = self.warn.lock().ok().and_then(|mut w| w.0.allow()) {
                tracing::warn!(session = %self.id, key = %log_safe(key), suppressed = n, "ignored a command on a wildcard key; put on {}", self.exact);
            }
            return;
        }
        let payload = sample.payload().to_bytes();
        let outcome = match &self.port {
            Some(port) => commands::torque(port, &payload),
            None => Err("the session is going away".to_string()),
        };
        match outcome {
            Ok(what) => tracing::trace!(session = %self.id, "zenoh torque: {what}"),
            Err(e) => {
                if let Some(n) = self.warn.lock().ok().and_then(|mut w| w.1.allow()) {
                    tracing::warn!(session = %self.id, cmd = "torque", error = %log_safe(&e), suppressed = n, "zenoh command refused");
                }
            }
        }
    }
}

/// Checks each command's key, applies it, logs the outcome (warnings rate-limited).
async fn command_loop(ctx: Arc<NodeCtx>, id: String, mut incoming: mpsc::Receiver<Incoming>) {
    let node = &*ctx.node;
    let mut wildcard_warn = RateLimited::new(Duration::from_secs(5));
    let mut refused_warn = RateLimited::new(Duration::from_secs(1));
    while let Some(c) = incoming.recv().await {
        let exact = keys::cmd(node, &id, c.cmd);
        if c.key != exact {
            if let Some(n) = wildcard_warn.allow() {
                tracing::warn!(session = %id, key = %log_safe(&c.key), suppressed = n, "ignored a command on a wildcard key; put on {exact}");
            }
            continue;
        }
        match commands::apply(&ctx.sessions, &id, c.cmd, &c.payload).await {
            Ok(what) => {
                tracing::info!(session = %id, cmd = c.cmd.as_str(), "zenoh command: {what}")
            }
            Err(e) => {
                if let Some(n) = refused_warn.allow() {
                    tracing::warn!(session = %id, cmd = c.cmd.as_str(), error = %log_safe(&e.to_string()), suppressed = n, "zenoh command refused");
                }
            }
        }
    }
}

/// A task aborted when its owner drops it (an early error return never leaves it behind).
struct AbortOnDrop(JoinHandle<()>);

impl AbortOnDrop {
    /// Waits up to `timeout` for the task to end; aborts it then.
    async fn join(mut self, timeout: Duration) {
        if tokio::time::timeout(timeout, &mut self.0).await.is_err() {
            tracing::warn!("a zenoh command task did not stop in time; aborted");
        }
    }
}

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}
