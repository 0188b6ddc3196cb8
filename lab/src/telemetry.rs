//! The telemetry fan-out: one [`SessionHub`] per session, created with it and outliving
//! its runs, that turns the loop's samples into per-subscriber streams.
//!
//! ```text
//! real-time job ──Tap::push──▶ bounded tokio mpsc (TapBatch by value, try_send)
//!                                   │ full: the batch is dropped, counted in queue_drops
//!                                   ▼
//!                 hub task (one per session, async) ── decimate, pick fields, batch
//!                                   │ once per set of options (FramesKey)
//!                                   ▼
//!              subscriber queue (bounded, drop-oldest, drop counter) ──▶ Subscriber::recv
//! ```
//!
//! Subscribers that ask for the same rate, decimation and fields get the same messages:
//! the hub builds each once and queues it to all of them behind an `Arc`, and its JSON is
//! made once, by the first subscriber that asks ([`Outgoing::to_json`]), with each
//! subscriber's own `seq` written into the text. A class of 100 browsers on one session
//! costs one encoding per message, not 100.
//!
//! The loop never waits: it copies each sample into a fixed array ([`TapBatch`], no heap
//! allocation) and hands the array over with `try_send` every few samples — as often as
//! the fastest subscriber needs, at most [`TAP_BATCH`] samples, and not at all while no
//! subscriber wants frames (each subscription has a [`FramesSwitch`]; zenoh's feed keeps
//! its frames off until someone on zenoh subscribes). A subscriber that does not
//! keep up loses its oldest frames messages (events are kept) and its next message is a
//! `dropped` notice with the count; the loop and the other subscribers never notice.
//!
//! Ownership: the session table creates a hub with each session and closes it
//! when the session is deleted or the server stops; closing ends the hub's task, and every
//! subscriber's `recv` then returns `None` after a final `session_closed` event.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use pendulab_protocol::telemetry::{DroppedMsg, EventKind, EventMsg, FrameSample, FramesMsg};
use pendulab_protocol::{Sample, SessionState, SCHEMA_VERSION};
use tokio::sync::{mpsc, watch, Notify};

pub use crate::clock::unix_ns;
pub use pendulab_protocol::telemetry::{Fields, TelemetryMsg};

use crate::run::RunShared;
use crate::stats::LoopStats;

/// Most samples the loop hands over at once.
pub const TAP_BATCH: usize = 16;
/// Hand-overs that may wait for the hub task (beyond: dropped and counted).
pub const TAP_QUEUE: usize = 256;
/// Fastest batch rate a subscriber may ask for (messages per second).
pub const MAX_BATCH_HZ: f64 = 1000.0;
/// Longest subscriber queue (messages).
pub const MAX_QUEUE: usize = 4096;
/// Most samples in one frames message, whatever the rate (about 1 s at 1 kHz): a message
/// is the unit a slow client's queue drops and a socket holds while it waits, so its size
/// bounds both.
pub const MAX_SAMPLES_PER_MSG: usize = 1_000;

/// The bytes stream subscribers may hold queued: each at most `per_sub`, and all of them
/// together at most `total`, so when many subscribe each gets an equal share
/// `min(per_sub, total / subscribers)`. A subscriber over its share loses its oldest
/// frames (counted, and announced by a `dropped` notice), never the newest message.
/// Bytes are the queued messages' memory, the same measure RSS sees.
#[derive(Debug)]
pub struct StreamBudget {
    per_sub: usize,
    total: usize,
    subs: AtomicUsize,
    queued: AtomicUsize,
    dropped: std::sync::atomic::AtomicU64,
}

impl StreamBudget {
    /// A budget of `per_sub` bytes a subscriber and `total` for all.
    pub fn new(per_sub: usize, total: usize) -> Arc<StreamBudget> {
        Arc::new(StreamBudget {
            per_sub: per_sub.max(1),
            total: total.max(1),
            subs: AtomicUsize::new(0),
            queued: AtomicUsize::new(0),
            dropped: Default::default(),
        })
    }

    /// One subscriber's share right now.
    pub fn share(&self) -> usize {
        let n = self.subs.load(Ordering::Relaxed).max(1);
        self.per_sub.min(self.total / n)
    }

    /// Bytes queued for all subscribers now.
    pub fn queued(&self) -> usize {
        self.queued.load(Ordering::Relaxed)
    }

    /// Subscribers now.
    pub fn subscribers(&self) -> usize {
        self.subs.load(Ordering::Relaxed)
    }

    /// Messages dropped for being over a share, since start.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The per-subscriber and total limits.
    pub fn limits(&self) -> (usize, usize) {
        (self.per_sub, self.total)
    }

    fn take(&self, n: usize) {
        self.queued.fetch_add(n, Ordering::Relaxed);
    }

    fn give(&self, n: usize) {
        let _ = self
            .queued
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |v| {
                Some(v.saturating_sub(n))
            });
    }
}

impl Default for StreamBudget {
    /// 1 MiB a subscriber, 64 MiB in all (the server's defaults).
    fn default() -> Self {
        StreamBudget {
            per_sub: 1 << 20,
            total: 64 << 20,
            subs: AtomicUsize::new(0),
            queued: AtomicUsize::new(0),
            dropped: Default::default(),
        }
    }
}

/// The memory a queued message holds (its heap parts included). A frames message shared
/// by several subscribers is counted in full for each: the budget bounds memory from
/// above, whoever else holds the message.
fn msg_cost(msg: &Queued) -> usize {
    let base = std::mem::size_of::<TelemetryMsg>();
    let frames = |m: &FramesMsg| {
        base + m.session.len()
            + m.run.len()
            + m.samples.capacity() * std::mem::size_of::<FrameSample>()
    };
    match msg {
        Queued::Frames(f) => frames(&f.msg),
        Queued::Msg(TelemetryMsg::Frames(m)) => frames(m),
        Queued::Msg(TelemetryMsg::Event(m)) => {
            base + m.session.len()
                + m.run.as_ref().map_or(0, |r| r.len())
                + m.reason.as_ref().map_or(0, |r| r.len())
        }
        Queued::Msg(TelemetryMsg::Dropped(_)) => base,
    }
}

/// What makes two subscribers' frames the same messages: they share one builder, and
/// each message is encoded once for all of them.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FramesKey {
    /// `batch_hz`'s bits (an exact match: rates that differ in the last digit still make
    /// the same messages, but such a match is not worth a tolerance).
    batch_hz: u64,
    decimation: u32,
    fields: Fields,
}

/// A frames message made once for every subscriber of one [`FramesKey`] (its `seq` is 0:
/// each subscriber's own is written in on the way out).
struct SharedFrames {
    msg: FramesMsg,
    /// The JSON with `seq` 0, and where that `0` is; `None` if it could not be made.
    json: OnceLock<Option<(String, usize)>>,
}

impl SharedFrames {
    fn new(msg: FramesMsg) -> Arc<SharedFrames> {
        Arc::new(SharedFrames {
            msg,
            json: OnceLock::new(),
        })
    }

    /// The JSON text and the offset of its `seq` digit, made on first use.
    fn encoded(&self) -> Option<&(String, usize)> {
        self.json
            .get_or_init(|| {
                // As `TelemetryMsg::Frames` serializes (internally tagged: the tag first,
                // then the struct's fields), without cloning the samples into one.
                let body = serde_json::to_string(&self.msg).ok()?;
                let text = format!("{{\"type\":\"frames\",{}", body.strip_prefix('{')?);
                // `v` comes before `seq` and is a number, so the first `"seq":0` is it.
                let at = text.find("\"seq\":0")? + "\"seq\":".len();
                Some((text, at))
            })
            .as_ref()
    }

    /// The message with `seq`.
    fn with_seq(&self, seq: u64) -> FramesMsg {
        FramesMsg {
            seq,
            ..self.msg.clone()
        }
    }
}

/// A queued message: a subscriber's own (events, drop notices) or frames shared with the
/// other subscribers of its [`FramesKey`].
enum Queued {
    Msg(TelemetryMsg),
    Frames(Arc<SharedFrames>),
}

impl Queued {
    fn is_frames(&self) -> bool {
        matches!(
            self,
            Queued::Frames(_) | Queued::Msg(TelemetryMsg::Frames(_))
        )
    }
}

/// A message as a subscriber receives it, numbered; [`Outgoing::to_json`] gives its wire
/// text without serializing it again for each subscriber that shares it.
pub struct Outgoing {
    seq: u64,
    item: Queued,
}

impl Outgoing {
    /// Its `seq`.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Whether it is an event (the rest are frames and drop notices).
    pub fn is_event(&self) -> bool {
        matches!(self.item, Queued::Msg(TelemetryMsg::Event(_)))
    }

    /// The message as JSON text, exactly as `serde_json` writes the [`TelemetryMsg`].
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        match &self.item {
            Queued::Msg(m) => serde_json::to_string(m),
            Queued::Frames(f) => match f.encoded() {
                Some((text, at)) => {
                    let mut out = String::with_capacity(text.len() + 20);
                    out.push_str(&text[..*at]);
                    // Writing to a String cannot fail.
                    let _ = write!(out, "{}", self.seq);
                    out.push_str(&text[*at + 1..]);
                    Ok(out)
                }
                None => serde_json::to_string(&TelemetryMsg::Frames(f.with_seq(self.seq))),
            },
        }
    }

    /// The message itself (a shared one is copied unless this subscriber holds the last
    /// reference).
    pub fn into_msg(self) -> TelemetryMsg {
        match self.item {
            Queued::Msg(m) => m,
            Queued::Frames(f) => TelemetryMsg::Frames(match Arc::try_unwrap(f) {
                Ok(f) => FramesMsg {
                    seq: self.seq,
                    ..f.msg
                },
                Err(f) => f.with_seq(self.seq),
            }),
        }
    }
}

/// What a subscriber wants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubscribeOpts {
    /// Messages per second (e.g. 50; at most [`MAX_BATCH_HZ`]). Counted in loop periods,
    /// so at 1 kHz and 50 Hz every message holds 20 periods' worth of samples.
    pub batch_hz: f64,
    /// Every Nth sample (k divisible by N), >= 1.
    pub decimation: u32,
    /// Which of k, t, x, x_hat, y, r, u (and ns) each sample carries.
    pub fields: Fields,
    /// Messages kept for this subscriber before the oldest is dropped (>= 1).
    pub queue: usize,
}

impl Default for SubscribeOpts {
    fn default() -> Self {
        Self {
            batch_hz: 50.0,
            decimation: 1,
            fields: Fields::all(),
            queue: 64,
        }
    }
}

impl SubscribeOpts {
    /// Checks the ranges; the message names the option and its rule.
    pub fn check(&self) -> Result<(), String> {
        if !(self.batch_hz.is_finite() && self.batch_hz >= 0.1 && self.batch_hz <= MAX_BATCH_HZ) {
            return Err(format!(
                "batch_hz must satisfy 0.1 <= value <= {MAX_BATCH_HZ}"
            ));
        }
        if self.decimation == 0 {
            return Err("decimation must be >= 1".into());
        }
        if self.queue == 0 || self.queue > MAX_QUEUE {
            return Err(format!("queue must satisfy 1 <= value <= {MAX_QUEUE}"));
        }
        if self.fields == Fields::none() {
            return Err("fields must name at least one field".into());
        }
        Ok(())
    }

    /// Loop periods per message at a wall-clock period.
    fn steps_per_msg(&self, wall_period: Duration) -> u64 {
        let rate_hz = 1.0 / wall_period.as_secs_f64().max(1e-9);
        ((rate_hz / self.batch_hz).round() as u64).max(1)
    }

    fn frames_key(&self) -> FramesKey {
        FramesKey {
            batch_hz: self.batch_hz.to_bits(),
            decimation: self.decimation,
            fields: self.fields,
        }
    }
}

/// Samples handed over at once, by value.
#[derive(Clone, Copy)]
pub struct TapBatch {
    len: usize,
    samples: [Sample; TAP_BATCH],
    /// When each sample was produced (Unix ns).
    ns: [u64; TAP_BATCH],
    /// Each sample's residual ([`crate::residual`]); NaN where it has none.
    residual: [[f64; 4]; TAP_BATCH],
}

const ZERO_SAMPLE: Sample = Sample {
    k: 0,
    t: 0.0,
    x: [0.0; 4],
    x_hat: [0.0; 4],
    y: [0.0; 2],
    r: [0.0; 4],
    u: 0.0,
};

impl TapBatch {
    const EMPTY: TapBatch = TapBatch {
        len: 0,
        samples: [ZERO_SAMPLE; TAP_BATCH],
        ns: [0; TAP_BATCH],
        residual: [[f64::NAN; 4]; TAP_BATCH],
    };

    fn iter(&self) -> impl Iterator<Item = (&Sample, u64, Option<[f64; 4]>)> {
        self.samples[..self.len]
            .iter()
            .zip(self.ns[..self.len].iter().copied())
            .zip(self.residual[..self.len].iter())
            .map(|((s, ns), e)| (s, ns, e.iter().all(|v| v.is_finite()).then_some(*e)))
    }
}

#[allow(clippy::large_enum_variant)] // by value on purpose: no allocation per hand-over
enum TapItem {
    Frames(TapBatch),
    /// Paused or running again.
    State(SessionState),
}

/// The loop's end of one run's telemetry. Never blocks, never allocates per sample.
pub struct Tap {
    tx: mpsc::Sender<TapItem>,
    batch: TapBatch,
    /// Samples per hand-over, set by the hub from its fastest subscriber that wants
    /// frames; 0 when none does.
    every: Arc<AtomicUsize>,
}

impl Tap {
    /// Adds one sample produced at `ns` (Unix ns of the loop's clock); hands the batch
    /// over when it is due.
    #[inline]
    pub fn push(
        &mut self,
        sample: &Sample,
        residual: Option<[f64; 4]>,
        ns: u64,
        stats: &LoopStats,
    ) {
        let every = self.every.load(Ordering::Relaxed);
        if every == 0 {
            // Nobody wants frames: no copy and no hand-over, so a session nobody watches
            // wakes no task (100 sessions at 1 kHz would be 100,000 wake-ups a second).
            self.batch.len = 0;
            return;
        }
        let i = self.batch.len;
        if i < TAP_BATCH {
            self.batch.samples[i] = *sample;
            self.batch.ns[i] = ns;
            self.batch.residual[i] = residual.unwrap_or([f64::NAN; 4]);
            self.batch.len = i + 1;
        }
        if self.batch.len >= every.min(TAP_BATCH) {
            self.flush(stats);
        }
    }

    /// Hands over what is batched (a full queue drops it, counted in `stats.drops`).
    pub fn flush(&mut self, stats: &LoopStats) {
        if self.batch.len == 0 {
            return;
        }
        let n = self.batch.len as u64;
        if let Err(mpsc::error::TrySendError::Full(_)) =
            self.tx.try_send(TapItem::Frames(self.batch))
        {
            stats.drops.fetch_add(n, Ordering::Relaxed);
        }
        // Closed: the hub is gone (session deleted); nobody to count for.
        self.batch.len = 0;
    }

    /// Tells the subscribers the run paused or resumed (after what is batched).
    pub fn state(&mut self, state: SessionState, stats: &LoopStats) {
        self.flush(stats);
        if let Err(mpsc::error::TrySendError::Full(_)) = self.tx.try_send(TapItem::State(state)) {
            stats.drops.fetch_add(1, Ordering::Relaxed);
        }
    }
}

struct Attach {
    run: Arc<RunShared>,
    wall_period: Duration,
    rx: mpsc::Receiver<TapItem>,
}

/// A subscriber's queue, shared by the hub task (pushes) and the [`Subscriber`] (pops).
struct SubQueue {
    msgs: VecDeque<Queued>,
    /// The memory `msgs` holds ([`msg_cost`]), also counted in the budget.
    bytes: usize,
    /// Dropped since the last notice.
    dropped: u64,
    /// Next message number.
    seq: u64,
    /// The hub closed: nothing more will come.
    closed: bool,
}

/// The hub task's batching state for one [`FramesKey`].
#[derive(Default)]
struct Builder {
    samples: Vec<FrameSample>,
    k0: u64,
    t0: f64,
    last_ns: u64,
    steps_per_msg: u64,
}

struct SubShared {
    opts: SubscribeOpts,
    budget: Arc<StreamBudget>,
    queue: Mutex<SubQueue>,
    notify: Notify,
    /// Messages dropped over the subscription's life.
    dropped_total: std::sync::atomic::AtomicU64,
    /// The [`Subscriber`] was dropped; the hub forgets it.
    gone: AtomicBool,
    /// It wants frames (events always come): see [`FramesSwitch`].
    frames: AtomicBool,
}

impl SubShared {
    /// Alive and wanting frames.
    fn wants_frames(&self) -> bool {
        !self.gone.load(Ordering::Relaxed) && self.frames.load(Ordering::Relaxed)
    }

    fn push(&self, msg: Queued) {
        let Ok(mut q) = self.queue.lock() else {
            return;
        };
        if q.closed {
            return;
        }
        let cost = msg_cost(&msg);
        q.msgs.push_back(msg);
        q.bytes += cost;
        self.budget.take(cost);
        // Over the length or the byte share: drop the oldest frames (events are kept
        // unless there is nothing else), never the message just queued.
        let share = self.budget.share();
        while q.msgs.len() > 1 && (q.msgs.len() > self.opts.queue || q.bytes > share) {
            let last = q.msgs.len() - 1;
            let i = q
                .msgs
                .iter()
                .take(last)
                .position(Queued::is_frames)
                .unwrap_or(0);
            if let Some(old) = q.msgs.remove(i) {
                let c = msg_cost(&old);
                q.bytes = q.bytes.saturating_sub(c);
                self.budget.give(c);
            }
            q.dropped += 1;
            self.dropped_total.fetch_add(1, Ordering::Relaxed);
            self.budget.dropped.fetch_add(1, Ordering::Relaxed);
        }
        drop(q);
        self.notify.notify_one();
    }

    fn pop(&self) -> Result<Outgoing, bool> {
        let Ok(mut q) = self.queue.lock() else {
            return Err(true);
        };
        let seq = q.seq;
        let mut item = if q.dropped > 0 {
            let count = std::mem::take(&mut q.dropped);
            Queued::Msg(TelemetryMsg::Dropped(DroppedMsg {
                v: SCHEMA_VERSION,
                seq,
                count,
            }))
        } else {
            match q.msgs.pop_front() {
                Some(m) => {
                    let c = msg_cost(&m);
                    q.bytes = q.bytes.saturating_sub(c);
                    self.budget.give(c);
                    m
                }
                None => return Err(q.closed),
            }
        };
        match &mut item {
            Queued::Msg(TelemetryMsg::Frames(m)) => m.seq = seq,
            Queued::Msg(TelemetryMsg::Event(m)) => m.seq = seq,
            Queued::Msg(TelemetryMsg::Dropped(m)) => m.seq = seq,
            // Written in when it is encoded or taken out.
            Queued::Frames(_) => {}
        }
        q.seq += 1;
        Ok(Outgoing { seq, item })
    }

    fn close(&self) {
        if let Ok(mut q) = self.queue.lock() {
            q.closed = true;
        }
        self.notify.notify_one();
    }
}

/// One subscription to a session's stream. Dropping it unsubscribes.
pub struct Subscriber {
    shared: Arc<SubShared>,
    tuning: std::sync::Weak<Tuning>,
}

impl Subscriber {
    /// The next message: a `dropped` notice first if messages were lost; `None` once the
    /// hub is closed and the queue is empty. Cancel-safe.
    pub async fn recv(&mut self) -> Option<TelemetryMsg> {
        self.recv_outgoing().await.map(Outgoing::into_msg)
    }

    /// As [`Subscriber::recv`], the message as it was queued: for a writer that wants its
    /// JSON ([`Outgoing::to_json`] encodes a shared message once for all its subscribers).
    pub async fn recv_outgoing(&mut self) -> Option<Outgoing> {
        loop {
            let notified = self.shared.notify.notified();
            match self.shared.pop() {
                Ok(m) => return Some(m),
                Err(true) => return None,
                Err(false) => notified.await,
            }
        }
    }

    /// The next message if one is waiting; `Err(true)` once the stream has ended,
    /// `Err(false)` if nothing is waiting yet.
    pub fn try_recv(&mut self) -> Result<TelemetryMsg, bool> {
        self.shared.pop().map(Outgoing::into_msg)
    }

    /// The options in force.
    pub fn opts(&self) -> SubscribeOpts {
        self.shared.opts
    }

    /// Whether this subscription's frames are on (see [`FramesSwitch`]).
    pub fn frames_on(&self) -> bool {
        self.shared.frames.load(Ordering::Relaxed)
    }

    /// The switch that turns this subscription's frames on or off.
    pub fn frames_switch(&self) -> FramesSwitch {
        FramesSwitch {
            shared: self.shared.clone(),
            tuning: self.tuning.clone(),
        }
    }

    /// Messages dropped for this subscriber so far.
    pub fn dropped_total(&self) -> u64 {
        self.shared.dropped_total.load(Ordering::Relaxed)
    }
}

impl Drop for Subscriber {
    fn drop(&mut self) {
        self.shared.gone.store(true, Ordering::Relaxed);
        self.shared.budget.subs.fetch_sub(1, Ordering::Relaxed);
        // What it had queued is nobody's now: free it at once, not when the hub next looks.
        if let Ok(mut q) = self.shared.queue.lock() {
            let freed = std::mem::take(&mut q.msgs);
            self.shared.budget.give(q.bytes);
            q.bytes = 0;
            q.closed = true;
            drop(q);
            drop(freed);
        }
    }
}

/// What sets the loop's hand-over size: the subscribers, shared with each
/// [`FramesSwitch`] so that turning frames on or off retunes the tap at once.
struct Tuning {
    subs: Mutex<Vec<Arc<SubShared>>>,
    /// Samples per hand-over for the current run's tap; 0: no subscriber wants frames.
    every: Arc<AtomicUsize>,
    /// The wall period of the current run (for the hand-over size).
    wall_period_ns: std::sync::atomic::AtomicU64,
}

impl Tuning {
    /// Sets the hand-over size from the fastest subscriber that wants frames.
    fn retune(&self, subs: &[Arc<SubShared>]) {
        let wall = Duration::from_nanos(self.wall_period_ns.load(Ordering::Relaxed));
        let every = subs
            .iter()
            .filter(|s| s.wants_frames())
            .map(|s| s.opts.steps_per_msg(wall).clamp(1, TAP_BATCH as u64))
            .min()
            .unwrap_or(0);
        self.every.store(every as usize, Ordering::Relaxed);
    }
}

/// Turns one subscriber's frames on or off (its events keep coming), from any thread.
/// A subscription with frames off costs the loop and the hub nothing per sample; when no
/// subscriber of a session wants frames, the loop hands nothing over.
#[derive(Clone)]
pub struct FramesSwitch {
    shared: Arc<SubShared>,
    tuning: std::sync::Weak<Tuning>,
}

impl FramesSwitch {
    /// Frames on (`true`) or off.
    pub fn set(&self, on: bool) {
        if self.shared.frames.swap(on, Ordering::Relaxed) == on {
            return;
        }
        if let Some(t) = self.tuning.upgrade() {
            if let Ok(subs) = t.subs.lock() {
                t.retune(&subs);
            }
        }
    }
}

/// A session's telemetry hub.
pub struct SessionHub {
    session: String,
    /// The server's stream-buffer budget, shared by every hub.
    budget: Arc<StreamBudget>,
    tuning: Arc<Tuning>,
    /// The current or last run.
    run: Mutex<Option<Arc<RunShared>>>,
    /// One builder per [`FramesKey`] some subscriber wants frames with; only the hub
    /// task touches it.
    builders: Mutex<Vec<(FramesKey, Builder)>>,
    attach_tx: mpsc::Sender<Attach>,
    close_tx: watch::Sender<bool>,
    task: Mutex<Option<tokio::task::JoinHandle<()>>>,
}

impl SessionHub {
    /// A hub for `session`, its task spawned on the current tokio runtime (without one the
    /// hub stays inert: taps drop their samples silently and subscribers see nothing).
    pub fn new(session: &str, budget: Arc<StreamBudget>) -> Arc<SessionHub> {
        let (attach_tx, attach_rx) = mpsc::channel(4);
        let (close_tx, close_rx) = watch::channel(false);
        let hub = Arc::new(SessionHub {
            session: session.to_string(),
            budget,
            tuning: Arc::new(Tuning {
                subs: Mutex::new(Vec::new()),
                every: Arc::new(AtomicUsize::new(0)),
                wall_period_ns: std::sync::atomic::AtomicU64::new(1_000_000),
            }),
            run: Mutex::new(None),
            builders: Mutex::new(Vec::new()),
            attach_tx,
            close_tx,
            task: Mutex::new(None),
        });
        match tokio::runtime::Handle::try_current() {
            Ok(rt) => {
                let task = rt.spawn(hub_task(Arc::downgrade(&hub), attach_rx, close_rx));
                if let Ok(mut t) = hub.task.lock() {
                    *t = Some(task);
                }
            }
            Err(_) => tracing::debug!(session, "no async runtime: telemetry hub inert"),
        }
        hub
    }

    /// The session id.
    pub fn session(&self) -> &str {
        &self.session
    }

    /// Subscribes with `opts` (clamped into range: see [`SubscribeOpts::check`] to refuse
    /// instead).
    pub fn subscribe(&self, opts: SubscribeOpts) -> Subscriber {
        let opts = SubscribeOpts {
            batch_hz: if opts.batch_hz.is_finite() {
                opts.batch_hz.clamp(0.1, MAX_BATCH_HZ)
            } else {
                SubscribeOpts::default().batch_hz
            },
            decimation: opts.decimation.max(1),
            fields: if opts.fields == Fields::none() {
                Fields::all()
            } else {
                opts.fields
            },
            queue: opts.queue.clamp(1, MAX_QUEUE),
        };
        let closed = *self.close_tx.borrow();
        self.budget.subs.fetch_add(1, Ordering::Relaxed);
        let shared = Arc::new(SubShared {
            opts,
            budget: self.budget.clone(),
            queue: Mutex::new(SubQueue {
                msgs: VecDeque::with_capacity(opts.queue.min(64)),
                bytes: 0,
                dropped: 0,
                seq: 0,
                closed,
            }),
            notify: Notify::new(),
            dropped_total: Default::default(),
            gone: AtomicBool::new(false),
            frames: AtomicBool::new(true),
        });
        if let Ok(mut subs) = self.tuning.subs.lock() {
            subs.push(shared.clone());
            self.tuning.retune(&subs);
        }
        Subscriber {
            shared,
            tuning: Arc::downgrade(&self.tuning),
        }
    }

    /// The latest sample of the current or last run.
    pub fn latest(&self) -> Option<pendulab_protocol::Sample> {
        self.run
            .lock()
            .ok()
            .and_then(|r| r.as_ref().and_then(|r| r.latest()))
    }

    /// Subscribers right now.
    pub fn subscriber_count(&self) -> usize {
        self.tuning
            .subs
            .lock()
            .map(|s| s.iter().filter(|x| !x.gone.load(Ordering::Relaxed)).count())
            .unwrap_or(0)
    }

    /// Connects a new run: returns the tap its job pushes into. Runs attach one after
    /// another; the hub finishes the previous run's stream first.
    pub fn attach(&self, run: Arc<RunShared>, wall_period: Duration) -> Tap {
        let (tx, rx) = mpsc::channel(TAP_QUEUE);
        self.tuning
            .wall_period_ns
            .store(wall_period.as_nanos().max(1) as u64, Ordering::Relaxed);
        if let Ok(mut r) = self.run.lock() {
            *r = Some(run.clone());
        }
        if let Ok(subs) = self.tuning.subs.lock() {
            self.tuning.retune(&subs);
        }
        let attach = Attach {
            run,
            wall_period,
            rx,
        };
        if self.attach_tx.try_send(attach).is_err() {
            tracing::warn!(session = %self.session, "telemetry hub busy or closed; this run is not streamed");
        }
        Tap {
            tx,
            batch: TapBatch::EMPTY,
            every: self.tuning.every.clone(),
        }
    }

    /// Asks the task to stop (a final `session_closed` event, then every subscriber ends).
    pub fn close(&self) {
        self.close_tx.send_replace(true);
    }

    /// Closes and waits (bounded) for the task to end.
    pub async fn shutdown(&self) {
        self.close();
        let task = self.task.lock().ok().and_then(|mut t| t.take());
        if let Some(task) = task {
            if tokio::time::timeout(Duration::from_secs(2), task)
                .await
                .is_err()
            {
                tracing::warn!(session = %self.session, "telemetry hub did not stop in time");
            }
        }
    }

    fn live_subs(&self) -> Vec<Arc<SubShared>> {
        let Ok(mut subs) = self.tuning.subs.lock() else {
            return Vec::new();
        };
        let before = subs.len();
        subs.retain(|s| !s.gone.load(Ordering::Relaxed));
        if subs.len() != before {
            self.tuning.retune(&subs);
        }
        subs.clone()
    }

    fn event(&self, kind: EventKind, run: Option<&RunShared>, state: SessionState) {
        let msg = EventMsg {
            v: SCHEMA_VERSION,
            seq: 0,
            session: self.session.clone(),
            event: kind,
            run: run.map(|r| r.run_id.clone()),
            state,
            reason: match kind {
                EventKind::RunEnded => run.and_then(|r| r.reason()),
                _ => None,
            },
            steps: run.map(|r| r.stats.steps.load(Ordering::Relaxed)),
            ns: unix_ns(Instant::now()),
        };
        let subs = self.live_subs();
        // The frames batched so far go before the event.
        if let (Some(run), Ok(mut builders)) = (run, self.builders.lock()) {
            keep_wanted(&mut builders, &subs);
            for (key, b) in builders.iter_mut() {
                if !b.samples.is_empty() {
                    let frames = SharedFrames::new(take_frames(b, &self.session, &run.run_id));
                    deliver(&subs, *key, &frames);
                }
            }
        }
        for s in &subs {
            s.push(Queued::Msg(TelemetryMsg::Event(msg.clone())));
        }
    }

    fn frames(&self, run: &RunShared, wall_period: Duration, batch: &TapBatch) {
        let subs = self.live_subs();
        let Ok(mut builders) = self.builders.lock() else {
            return;
        };
        keep_wanted(&mut builders, &subs);
        for s in subs.iter().filter(|s| s.wants_frames()) {
            let key = s.opts.frames_key();
            if !builders.iter().any(|(k, _)| *k == key) {
                let b = Builder {
                    steps_per_msg: s.opts.steps_per_msg(wall_period),
                    ..Builder::default()
                };
                builders.push((key, b));
            }
        }
        for (key, b) in builders.iter_mut() {
            let Some(member) = subs.iter().find(|s| s.opts.frames_key() == *key) else {
                continue;
            };
            b.add(&member.opts, wall_period, batch, |b| {
                let frames = SharedFrames::new(take_frames(b, &self.session, &run.run_id));
                deliver(&subs, *key, &frames);
            });
        }
    }
}

/// Forgets the builders no live subscriber wants frames from: a partial message would
/// otherwise join samples across the time nobody wanted them.
fn keep_wanted(builders: &mut Vec<(FramesKey, Builder)>, subs: &[Arc<SubShared>]) {
    builders.retain(|(key, _)| {
        subs.iter()
            .any(|s| s.wants_frames() && s.opts.frames_key() == *key)
    });
}

/// Queues `frames` to every subscriber of `key` that wants frames.
fn deliver(subs: &[Arc<SubShared>], key: FramesKey, frames: &Arc<SharedFrames>) {
    for s in subs {
        if s.wants_frames() && s.opts.frames_key() == key {
            s.push(Queued::Frames(frames.clone()));
        }
    }
}

impl Builder {
    /// Batches `batch` as `opts` asks, calling `emit` for each message that is complete.
    fn add(
        &mut self,
        opts: &SubscribeOpts,
        wall_period: Duration,
        batch: &TapBatch,
        mut emit: impl FnMut(&mut Builder),
    ) {
        self.steps_per_msg = opts.steps_per_msg(wall_period);
        let f = opts.fields;
        for (s, ns, residual) in batch.iter() {
            if s.k % u64::from(opts.decimation) == 0 {
                if self.samples.is_empty() {
                    self.k0 = s.k;
                    self.t0 = s.t;
                }
                self.last_ns = ns;
                self.samples.push(FrameSample {
                    k: f.contains(Fields::K).then_some(s.k),
                    t: f.contains(Fields::T).then_some(s.t),
                    x: f.contains(Fields::X).then_some(s.x),
                    x_hat: f.contains(Fields::X_HAT).then_some(s.x_hat),
                    y: f.contains(Fields::Y).then_some(s.y),
                    r: f.contains(Fields::R).then_some(s.r),
                    u: f.contains(Fields::U).then_some(s.u),
                    ns: f.contains(Fields::NS).then_some(ns),
                    residual: residual.filter(|_| f.contains(Fields::RESIDUAL)),
                });
            }
            let boundary = (s.k + 1) % self.steps_per_msg == 0;
            if !self.samples.is_empty() && (boundary || self.samples.len() >= MAX_SAMPLES_PER_MSG) {
                emit(self);
            }
        }
    }
}

fn take_frames(b: &mut Builder, session: &str, run: &str) -> FramesMsg {
    let cap = b.samples.capacity();
    FramesMsg {
        v: SCHEMA_VERSION,
        seq: 0,
        session: session.to_string(),
        run: run.to_string(),
        t0: b.t0,
        k0: b.k0,
        ns: b.last_ns,
        samples: std::mem::replace(&mut b.samples, Vec::with_capacity(cap)),
    }
}

struct Current {
    run: Arc<RunShared>,
    wall_period: Duration,
    rx: mpsc::Receiver<TapItem>,
}

/// The hub's task: drains the current run's tap, fans out, ends on close.
async fn hub_task(
    hub: std::sync::Weak<SessionHub>,
    mut attach_rx: mpsc::Receiver<Attach>,
    mut close_rx: watch::Receiver<bool>,
) {
    let mut current: Option<Current> = None;
    loop {
        if *close_rx.borrow() {
            break;
        }
        tokio::select! {
            biased;
            changed = close_rx.changed() => {
                if changed.is_err() {
                    break;
                }
            }
            item = async {
                match current.as_mut() {
                    Some(c) => c.rx.recv().await,
                    None => std::future::pending().await,
                }
            }, if current.is_some() => {
                let Some(hub) = hub.upgrade() else { break };
                let Some(c) = current.as_ref() else { continue };
                match item {
                    Some(TapItem::Frames(batch)) => hub.frames(&c.run, c.wall_period, &batch),
                    Some(TapItem::State(state)) => hub.event(EventKind::StateChanged, Some(&c.run), state),
                    None => {
                        // The job dropped its tap after setting the terminal state.
                        hub.event(EventKind::RunEnded, Some(&c.run), c.run.state());
                        current = None;
                    }
                }
            }
            attach = attach_rx.recv(), if current.is_none() => {
                let Some(a) = attach else { break };
                let Some(hub) = hub.upgrade() else { break };
                hub.event(EventKind::RunStarted, Some(&a.run), SessionState::Running);
                current = Some(Current { run: a.run, wall_period: a.wall_period, rx: a.rx });
            }
        }
    }
    if let Some(hub) = hub.upgrade() {
        let run = current.as_ref().map(|c| c.run.clone());
        let state = run
            .as_ref()
            .map(|r| r.state())
            .unwrap_or(SessionState::Idle);
        hub.event(EventKind::SessionClosed, run.as_deref(), state);
        if let Ok(subs) = hub.tuning.subs.lock() {
            for s in subs.iter() {
                s.close();
            }
        }
        tracing::debug!(session = %hub.session, "telemetry hub closed");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(k: u64) -> Sample {
        Sample {
            k,
            t: k as f64 * 1e-3,
            ..ZERO_SAMPLE
        }
    }

    async fn next(sub: &mut Subscriber) -> TelemetryMsg {
        tokio::time::timeout(Duration::from_secs(5), sub.recv())
            .await
            .expect("a message in time")
            .expect("stream open")
    }

    #[tokio::test]
    async fn frames_events_drops_and_close() {
        let hub = SessionHub::new("s1", Arc::new(StreamBudget::default()));
        let mut fast = hub.subscribe(SubscribeOpts {
            batch_hz: 100.0,
            decimation: 2,
            fields: Fields::parse("k,u").expect("fields"),
            queue: 1000,
        });
        let mut slow = hub.subscribe(SubscribeOpts {
            batch_hz: 1000.0,
            queue: 3,
            ..SubscribeOpts::default()
        });
        let run = Arc::new(RunShared::new("r1".into(), Duration::from_millis(1)));
        let mut tap = hub.attach(run.clone(), Duration::from_millis(1));
        assert_eq!(hub.tuning.every.load(Ordering::Relaxed), 1);
        let stats = LoopStats::new(1_000_000);
        for k in 0..100 {
            tap.push(&sample(k), None, unix_ns(Instant::now()), &stats);
        }
        tap.flush(&stats);
        run.transition(SessionState::Running, SessionState::Stopped)
            .expect("running");
        drop(tap);

        match next(&mut fast).await {
            TelemetryMsg::Event(e) => assert_eq!(e.event, EventKind::RunStarted),
            m => panic!("{m:?}"),
        }
        let mut ks = Vec::new();
        let mut seq = 1;
        loop {
            let m = next(&mut fast).await;
            assert_eq!(m.seq(), seq);
            seq += 1;
            match m {
                TelemetryMsg::Frames(f) => {
                    assert_eq!(f.samples.len(), 5, "10 periods per message, every 2nd");
                    assert!(f.samples.iter().all(|s| s.x.is_none() && s.u.is_some()));
                    ks.extend(f.samples.iter().map(|s| s.k.expect("k")));
                }
                TelemetryMsg::Event(e) => {
                    assert_eq!(e.event, EventKind::RunEnded);
                    assert_eq!(e.state, SessionState::Stopped);
                    break;
                }
                m => panic!("{m:?}"),
            }
        }
        assert_eq!(ks, (0..100).step_by(2).collect::<Vec<_>>());

        // The slow one kept its 3 newest (events survive), and is told what it lost.
        match next(&mut slow).await {
            TelemetryMsg::Dropped(d) => assert!(d.count >= 98, "{d:?}"),
            m => panic!("{m:?}"),
        }
        assert!(slow.dropped_total() >= 98);

        hub.shutdown().await;
        let mut last = None;
        while let Some(m) = tokio::time::timeout(Duration::from_secs(5), slow.recv())
            .await
            .expect("ends")
        {
            last = Some(m);
        }
        assert!(matches!(
            last,
            Some(TelemetryMsg::Event(EventMsg {
                event: EventKind::SessionClosed,
                ..
            }))
        ));
    }

    /// Runs `n` samples through a hub with the given subscribers and waits for the hub task
    /// to have fanned them out (the fast subscriber saw them all).
    async fn feed(hub: &SessionHub, n: u64, watcher: &mut Subscriber) {
        let run = Arc::new(RunShared::new("r1".into(), Duration::from_millis(1)));
        let mut tap = hub.attach(run.clone(), Duration::from_millis(1));
        let stats = LoopStats::new(1_000_000);
        let mut last_k = None;
        let mut drain = |w: &mut Subscriber| {
            while let Ok(m) = w.try_recv() {
                if let TelemetryMsg::Frames(f) = m {
                    last_k = f.samples.last().and_then(|s| s.k);
                }
            }
            last_k
        };
        for k in 0..n {
            tap.push(&sample(k), None, unix_ns(Instant::now()), &stats);
            if k % 32 == 0 {
                // Let the hub task keep up with the tap queue, and the watcher read.
                tokio::time::sleep(Duration::from_millis(1)).await;
                drain(watcher);
            }
        }
        tap.flush(&stats);
        let since = Instant::now();
        while drain(watcher) != Some(n - 1) {
            assert!(
                since.elapsed() < Duration::from_secs(10),
                "the hub never fanned out k = {}",
                n - 1
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert_eq!(
            watcher.dropped_total(),
            0,
            "the reading subscriber lost nothing"
        );
    }

    #[tokio::test]
    async fn a_subscriber_that_does_not_read_holds_at_most_its_byte_share() {
        let per_sub = 64 << 10;
        let budget = StreamBudget::new(per_sub, 1 << 30);
        let hub = SessionHub::new("s1", budget.clone());
        let mut watcher = hub.subscribe(SubscribeOpts {
            batch_hz: 1000.0,
            queue: MAX_QUEUE,
            ..SubscribeOpts::default()
        });
        // Asks for the longest queue: the byte share must bind before the length does.
        let stalled = hub.subscribe(SubscribeOpts {
            batch_hz: 100.0,
            queue: MAX_QUEUE,
            ..SubscribeOpts::default()
        });
        feed(&hub, 5_000, &mut watcher).await;
        let held = stalled.shared.queue.lock().expect("queue").bytes;
        assert!(held <= per_sub, "{held} bytes queued, share {per_sub}");
        assert!(held > per_sub / 4, "{held}: the share is used, not wasted");
        assert!(stalled.dropped_total() > 100, "{}", stalled.dropped_total());
        // What the two hold is what the budget counts; dropping the stalled one frees it.
        assert!(budget.queued() >= held);
        drop(stalled);
        assert!(budget.queued() < per_sub / 4, "{}", budget.queued());
        assert_eq!(budget.subscribers(), 1);
        hub.shutdown().await;
    }

    #[tokio::test]
    async fn frames_off_hands_nothing_over_and_events_still_come() {
        let hub = SessionHub::new("s1", Arc::new(StreamBudget::default()));
        assert_eq!(hub.tuning.every.load(Ordering::Relaxed), 0, "no subscriber");
        let mut sub = hub.subscribe(SubscribeOpts {
            batch_hz: 1000.0,
            queue: 4096,
            ..SubscribeOpts::default()
        });
        let switch = sub.frames_switch();
        switch.set(false);
        let run = Arc::new(RunShared::new("r1".into(), Duration::from_millis(1)));
        let mut tap = hub.attach(run.clone(), Duration::from_millis(1));
        assert_eq!(hub.tuning.every.load(Ordering::Relaxed), 0, "frames off");
        let stats = LoopStats::new(1_000_000);
        for k in 0..100 {
            tap.push(&sample(k), None, unix_ns(Instant::now()), &stats);
        }
        // Nothing was handed over: the tap's queue is as empty as it started.
        assert_eq!(tap.tx.capacity(), TAP_QUEUE);
        tap.state(SessionState::Paused, &stats);
        switch.set(true);
        assert_eq!(
            hub.tuning.every.load(Ordering::Relaxed),
            1,
            "frames on, 1 kHz"
        );
        for k in 100..200 {
            tap.push(&sample(k), None, unix_ns(Instant::now()), &stats);
        }
        tap.flush(&stats);
        run.transition(SessionState::Running, SessionState::Stopped)
            .expect("running");
        drop(tap);

        let mut events = Vec::new();
        let mut ks = Vec::new();
        loop {
            match next(&mut sub).await {
                TelemetryMsg::Frames(f) => ks.extend(f.samples.iter().map(|s| s.k.expect("k"))),
                TelemetryMsg::Event(e) => {
                    events.push(e.event);
                    if e.event == EventKind::RunEnded {
                        break;
                    }
                }
                m => panic!("{m:?}"),
            }
        }
        assert_eq!(
            events,
            [
                EventKind::RunStarted,
                EventKind::StateChanged,
                EventKind::RunEnded
            ]
        );
        assert_eq!(
            ks,
            (100..200).collect::<Vec<_>>(),
            "only the frames made while on"
        );
        assert_eq!(sub.dropped_total(), 0);
        drop(sub);
        hub.shutdown().await;
    }

    #[tokio::test]
    async fn many_subscribers_share_the_total() {
        let total = 256 << 10;
        let budget = StreamBudget::new(1 << 20, total);
        let hub = SessionHub::new("s1", budget.clone());
        let mut watcher = hub.subscribe(SubscribeOpts {
            batch_hz: 100.0,
            queue: MAX_QUEUE,
            ..SubscribeOpts::default()
        });
        let stalled: Vec<Subscriber> = (0..15)
            .map(|_| {
                hub.subscribe(SubscribeOpts {
                    batch_hz: 200.0,
                    queue: MAX_QUEUE,
                    ..SubscribeOpts::default()
                })
            })
            .collect();
        assert_eq!(budget.share(), total / 16);
        feed(&hub, 4_000, &mut watcher).await;
        // Every stalled one is at its share at most (a message over it may stand alone).
        let largest = size_of_frames(5);
        for s in &stalled {
            let held = s.shared.queue.lock().expect("queue").bytes;
            assert!(held <= total / 16 + largest, "{held}");
        }
        assert!(
            budget.queued() <= total + 16 * largest,
            "{}",
            budget.queued()
        );
        drop(stalled);
        assert_eq!(budget.subscribers(), 1);
        hub.shutdown().await;
    }

    async fn next_out(sub: &mut Subscriber) -> Outgoing {
        tokio::time::timeout(Duration::from_secs(5), sub.recv_outgoing())
            .await
            .expect("a message in time")
            .expect("stream open")
    }

    fn shared(o: &Outgoing) -> &Arc<SharedFrames> {
        match &o.item {
            Queued::Frames(f) => f,
            Queued::Msg(m) => panic!("not shared frames: {m:?}"),
        }
    }

    #[tokio::test]
    async fn subscribers_with_the_same_options_share_each_message_and_its_json() {
        let hub = SessionHub::new("s1", Arc::new(StreamBudget::default()));
        let opts = SubscribeOpts {
            batch_hz: 100.0,
            decimation: 1,
            fields: Fields::parse("k,ns,x,u").expect("fields"),
            queue: 1000,
        };
        let mut a = hub.subscribe(opts);
        let mut other = hub.subscribe(SubscribeOpts {
            decimation: 2,
            ..opts
        });
        let run = Arc::new(RunShared::new("r1".into(), Duration::from_millis(1)));
        let mut tap = hub.attach(run.clone(), Duration::from_millis(1));
        assert!(next_out(&mut a).await.is_event(), "run_started");
        assert!(next_out(&mut other).await.is_event());
        // Joins after run_started, so its seq runs one behind a's: same messages, other
        // numbers. Its queue length is its own business.
        let mut late = hub.subscribe(SubscribeOpts { queue: 50, ..opts });
        let stats = LoopStats::new(1_000_000);
        for k in 0..100 {
            let mut s = sample(k);
            s.x = [0.1 * k as f64, -1.0 / 3.0, 1e-300, f64::MAX];
            s.u = (k as f64).sin();
            tap.push(&s, None, unix_ns(Instant::now()), &stats);
        }
        tap.flush(&stats);
        let mut ks = Vec::new();
        for i in 0..10u64 {
            let (x, y, o) = (
                next_out(&mut a).await,
                next_out(&mut late).await,
                next_out(&mut other).await,
            );
            assert_eq!((x.seq(), y.seq()), (i + 1, i));
            assert!(Arc::ptr_eq(shared(&x), shared(&y)), "one message for both");
            assert!(
                !Arc::ptr_eq(shared(&x), shared(&o)),
                "other options, other message"
            );
            let xj = x.to_json().expect("json");
            assert!(shared(&y).json.get().is_some(), "encoded once, for both");
            let yj = y.to_json().expect("json");
            // Byte for byte what serde writes for each subscriber's own message.
            for (j, m) in [(xj, x.into_msg()), (yj, y.into_msg())] {
                assert_eq!(j, serde_json::to_string(&m).expect("serde"));
                let back: TelemetryMsg = serde_json::from_str(&j).expect("parses");
                assert_eq!(back, m);
            }
            match o.into_msg() {
                TelemetryMsg::Frames(f) => {
                    assert_eq!(f.samples.len(), 5);
                    ks.extend(f.samples.iter().map(|s| s.k.expect("k")));
                }
                m => panic!("{m:?}"),
            }
        }
        assert_eq!(ks, (0..100).step_by(2).collect::<Vec<_>>());
        // A seq of any width is written in whole.
        let big = Outgoing {
            seq: 12_345_678_901,
            item: Queued::Frames(SharedFrames::new(FramesMsg {
                v: SCHEMA_VERSION,
                seq: 0,
                session: "s\"0".into(),
                run: "seq:0".into(),
                t0: 0.0,
                k0: 0,
                ns: 0,
                samples: Vec::new(),
            })),
        };
        let j = big.to_json().expect("json");
        assert_eq!(j, serde_json::to_string(&big.into_msg()).expect("serde"));
        drop(tap);
        hub.shutdown().await;
    }

    /// The cost of one frames message of `n` samples.
    fn size_of_frames(n: usize) -> usize {
        std::mem::size_of::<TelemetryMsg>() + 64 + n * std::mem::size_of::<FrameSample>()
    }
}
