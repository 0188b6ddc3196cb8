//! The external controller's channel: observations out of the loop, torques into it.
//!
//! Each session has one [`ExternalPort`] for its whole life: stream clients subscribe to
//! its observations there (WebSocket, zenoh), and transports hand torques to it. Each run
//! of an `external` controller gets a fresh [`ExternalLink`] (inbox, counters, latency
//! histogram), shared by the port and the run's [`LoopSide`], which the real-time job
//! owns.
//!
//! The loop never waits and never locks here:
//! - The inbox is a handful of atomics. The loop opens period k (`slot = 2k`); a writer
//!   (serialized with the other writers by a mutex the loop never touches) stores u and
//!   moves the slot `2k → 2k+1` with a compare-and-swap; at the deadline the loop swaps
//!   the slot closed and takes u only if it reads `2k+1`. A command after the swap fails
//!   its compare-and-swap (late); one for another k never matches (stale).
//! - The loop never serializes: it offers each observation as a fixed, `Copy`
//!   [`ObservationFrame`] straight to every subscriber's own bounded tokio queue
//!   (`try_send`; full → that subscriber loses it, counted), under `try_lock` of the
//!   subscriber list (busy → counted as a drop). The subscriber's own task (a WebSocket, a
//!   zenoh publisher) encodes it: no task sits in between, and no heap work on the shard.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pendulab_control::closed_loop::Observation;
use pendulab_control::design::ExternalTiming;
use pendulab_protocol::external::{ExternalMsg, ExternalStats, ObservationMsg};
use pendulab_protocol::SCHEMA_VERSION;
use tokio::sync::mpsc;

use crate::stats::Histogram;

/// Default queue of one observation subscriber.
pub const SUBSCRIBER_QUEUE: usize = 16;
/// The slot value "no period open".
const CLOSED: u64 = u64::MAX;

/// Why a torque was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExternalError {
    /// No such session.
    #[error("session {0} not found")]
    NotFound(String),
    /// The session has no run of an `external` controller in progress.
    #[error("session {0} is not running an external controller")]
    NotExternal(String),
    /// The torque is NaN or infinite.
    #[error("torque must be a finite number")]
    NonFinite,
}

/// What became of an accepted torque message (every case but `Applied` is ignored by the loop).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TorqueOutcome {
    /// In time for the current period: the loop will apply it.
    Accepted,
    /// For the current period, after its deadline: the fallback already took it.
    Late,
    /// For another step than the current one (`current`, if a period is published).
    Stale {
        /// The step currently published.
        current: Option<u64>,
    },
    /// The current period already has a torque.
    Duplicate,
}

impl std::fmt::Display for TorqueOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TorqueOutcome::Accepted => write!(f, "torque accepted"),
            TorqueOutcome::Late => write!(f, "torque late: past the deadline, fallback applied"),
            TorqueOutcome::Stale { current: Some(k) } => {
                write!(f, "torque stale: the current step is {k}")
            }
            TorqueOutcome::Stale { current: None } => write!(f, "torque stale: no step open"),
            TorqueOutcome::Duplicate => write!(f, "torque ignored: the step already has one"),
        }
    }
}

/// One period's observation as the loop hands it over: a fixed struct, no heap, encoded by
/// whoever sends it on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObservationFrame {
    /// What the loop knows at the start of the period.
    pub obs: Observation,
    /// When the loop published it (ns since the Unix epoch, the loop's clock).
    pub server_ns: u64,
    /// Whether the run's spec asks for the EKF estimate to be sent.
    pub send_estimate: bool,
}

impl ObservationFrame {
    /// The wire message for session `session`.
    pub fn message(&self, session: &str) -> ExternalMsg {
        ExternalMsg::Observation(ObservationMsg {
            v: SCHEMA_VERSION,
            session: session.to_string(),
            k: self.obs.k,
            t: self.obs.t,
            y: self.obs.y,
            x_hat: self.send_estimate.then_some(self.obs.x_hat),
            r: self.obs.r,
            server_ns: self.server_ns,
        })
    }

    /// The wire message as JSON text (`{"type":"observation","v":1,…}`).
    pub fn to_json(&self, session: &str) -> String {
        // Plain numbers and strings always serialize.
        serde_json::to_string(&self.message(session)).unwrap_or_default()
    }
}

/// One run's inbox, counters and latency histogram.
pub struct ExternalLink {
    /// `2k` while period k waits for its torque, `2k+1` once it has one, [`CLOSED`] else.
    slot: AtomicU64,
    /// The torque of the answered period (f64 bits); written before the slot moves.
    u_bits: AtomicU64,
    /// The last published k ([`CLOSED`] while it is being rewritten, or before the first).
    published_k: AtomicU64,
    /// When it was published (Unix ns of the loop's clock).
    published_ns: AtomicU64,
    /// Serializes writers (WebSocket, zenoh) among themselves; the loop never takes it.
    writers: Mutex<()>,
    observations: AtomicU64,
    observation_drops: AtomicU64,
    commands: AtomicU64,
    fallbacks: AtomicU64,
    late: AtomicU64,
    stale: AtomicU64,
    duplicates: AtomicU64,
    /// Observation published → torque received; written by writers only.
    rtt: Mutex<Histogram>,
}

impl ExternalLink {
    fn new() -> Self {
        Self {
            slot: AtomicU64::new(CLOSED),
            u_bits: AtomicU64::new(0),
            published_k: AtomicU64::new(CLOSED),
            published_ns: AtomicU64::new(0),
            writers: Mutex::new(()),
            observations: AtomicU64::new(0),
            observation_drops: AtomicU64::new(0),
            commands: AtomicU64::new(0),
            fallbacks: AtomicU64::new(0),
            late: AtomicU64::new(0),
            stale: AtomicU64::new(0),
            duplicates: AtomicU64::new(0),
            rtt: Mutex::new(Histogram::default()),
        }
    }

    /// Now, in the Unix ns the loop stamps observations with (one epoch source:
    /// [`crate::clock::unix_ns`]).
    fn now_ns(&self) -> u64 {
        crate::clock::unix_ns(Instant::now())
    }

    /// A torque for step k from any transport; never waits for the loop.
    pub fn torque(&self, k: u64, u: f64) -> Result<TorqueOutcome, ExternalError> {
        if !u.is_finite() {
            return Err(ExternalError::NonFinite);
        }
        let received_ns = self.now_ns();
        // A poisoned writer lock only means another writer panicked; the atomics are fine.
        let _w = self.writers.lock().unwrap_or_else(|e| e.into_inner());
        let p1 = self.published_k.load(Ordering::SeqCst);
        let published_ns = self.published_ns.load(Ordering::SeqCst);
        let p2 = self.published_k.load(Ordering::SeqCst);
        if p1 != k || p2 != k {
            self.stale.fetch_add(1, Ordering::Relaxed);
            return Ok(TorqueOutcome::Stale {
                current: (p2 != CLOSED).then_some(p2),
            });
        }
        if let Ok(mut h) = self.rtt.lock() {
            h.record(received_ns.saturating_sub(published_ns));
        }
        let open = 2 * k;
        match self.slot.load(Ordering::SeqCst) {
            s if s == open + 1 => {
                self.duplicates.fetch_add(1, Ordering::Relaxed);
                return Ok(TorqueOutcome::Duplicate);
            }
            s if s != open => {
                self.late.fetch_add(1, Ordering::Relaxed);
                return Ok(TorqueOutcome::Late);
            }
            _ => {}
        }
        self.u_bits.store(u.to_bits(), Ordering::SeqCst);
        match self
            .slot
            .compare_exchange(open, open + 1, Ordering::SeqCst, Ordering::SeqCst)
        {
            Ok(_) => Ok(TorqueOutcome::Accepted),
            Err(_) => {
                self.late.fetch_add(1, Ordering::Relaxed);
                Ok(TorqueOutcome::Late)
            }
        }
    }

    /// The counters and latency percentiles.
    pub fn snapshot(&self) -> ExternalStats {
        let rtt_us = self.rtt.lock().map(|h| h.percentiles()).unwrap_or_default();
        let n = |a: &AtomicU64| a.load(Ordering::Relaxed);
        ExternalStats {
            observations: n(&self.observations),
            observation_drops: n(&self.observation_drops),
            commands: n(&self.commands),
            fallbacks: n(&self.fallbacks),
            late_commands: n(&self.late),
            stale_commands: n(&self.stale),
            duplicate_commands: n(&self.duplicates),
            rtt_us,
        }
    }
}

/// The loop's end of a run's link, owned by the real-time job.
pub struct LoopSide {
    link: Arc<ExternalLink>,
    subscribers: Arc<Mutex<Vec<mpsc::Sender<ObservationFrame>>>>,
    /// How long after the period's start the loop waits for the torque (wall clock).
    pub deadline: Duration,
    send_estimate: bool,
}

impl LoopSide {
    /// Opens period `obs.k` for its torque and publishes the observation, stamped `ns`
    /// (Unix ns of the loop's clock); never waits, never allocates.
    pub fn publish(&self, obs: &Observation, ns: u64) {
        let l = &self.link;
        l.published_k.store(CLOSED, Ordering::SeqCst);
        l.published_ns.store(ns, Ordering::SeqCst);
        l.published_k.store(obs.k, Ordering::SeqCst);
        l.slot.store(2 * obs.k, Ordering::SeqCst);
        l.observations.fetch_add(1, Ordering::Relaxed);
        let frame = ObservationFrame {
            obs: *obs,
            server_ns: ns,
            send_estimate: self.send_estimate,
        };
        let Ok(mut subs) = self.subscribers.try_lock() else {
            l.observation_drops.fetch_add(1, Ordering::Relaxed);
            return;
        };
        subs.retain(|tx| match tx.try_send(frame) {
            Ok(()) => true,
            Err(mpsc::error::TrySendError::Full(_)) => {
                l.observation_drops.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(mpsc::error::TrySendError::Closed(_)) => false,
        });
    }

    /// Closes period k and takes its torque, if one arrived in time.
    pub fn take(&self, k: u64) -> Option<f64> {
        let s = self.link.slot.swap(CLOSED, Ordering::SeqCst);
        (s == 2 * k + 1).then(|| f64::from_bits(self.link.u_bits.load(Ordering::SeqCst)))
    }

    /// Counts how the period ended: the external torque, or the fallback.
    pub fn record(&self, fallback: bool) {
        let c = if fallback {
            &self.link.fallbacks
        } else {
            &self.link.commands
        };
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// The run ended: no period is open any more.
    pub fn close(&self) {
        self.link.slot.store(CLOSED, Ordering::SeqCst);
        self.link.published_k.store(CLOSED, Ordering::SeqCst);
    }
}

/// A session's external-controller channel, for its whole life.
pub struct ExternalPort {
    session: Arc<str>,
    /// The current or last external run (none for other controllers).
    current: Mutex<Option<Arc<ExternalLink>>>,
    /// Observation subscribers; closed ones are removed at the next observation.
    subscribers: Arc<Mutex<Vec<mpsc::Sender<ObservationFrame>>>>,
    /// Whether the session's owner lets zenoh puts command it (read on every zenoh torque,
    /// so it is an atomic rather than a look into the session table).
    zenoh_commands: std::sync::atomic::AtomicBool,
}

impl ExternalPort {
    /// A port with no run and no subscriber.
    pub fn new(session: &str) -> Self {
        Self {
            session: session.into(),
            current: Mutex::new(None),
            subscribers: Arc::new(Mutex::new(Vec::new())),
            zenoh_commands: std::sync::atomic::AtomicBool::new(false),
        }
    }

    /// Lets zenoh puts command the session, or not (its `commands.zenoh`).
    pub fn set_zenoh_commands(&self, on: bool) {
        self.zenoh_commands
            .store(on, std::sync::atomic::Ordering::Relaxed);
    }

    /// Whether zenoh puts may command the session.
    pub fn zenoh_commands(&self) -> bool {
        self.zenoh_commands
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    /// A new run of `spec` (the old run's link is dropped): the loop's end of it, with
    /// the deadline scaled by the run's pacing factor.
    pub fn begin_run(&self, spec: &ExternalTiming, real_time_factor: f64) -> LoopSide {
        let link = Arc::new(ExternalLink::new());
        if let Ok(mut c) = self.current.lock() {
            *c = Some(link.clone());
        }
        LoopSide {
            link,
            subscribers: self.subscribers.clone(),
            deadline: Duration::from_secs_f64(
                f64::from(spec.deadline_us) * 1e-6 / real_time_factor,
            ),
            send_estimate: spec.send_estimate,
        }
    }

    /// Forgets the last run (a reset, a run of another controller).
    pub fn end_run(&self) {
        if let Ok(mut c) = self.current.lock() {
            *c = None;
        }
    }

    /// The session is deleted: the run is forgotten and every subscriber's stream ends
    /// (a run still publishing finds the list empty).
    pub fn close(&self) {
        self.end_run();
        if let Ok(mut s) = self.subscribers.lock() {
            s.clear();
        }
    }

    /// A torque for step k.
    pub fn torque(&self, k: u64, u: f64) -> Result<TorqueOutcome, ExternalError> {
        let link = self.current.lock().ok().and_then(|c| c.clone());
        let Some(link) = link else {
            return Err(ExternalError::NotExternal(self.session.to_string()));
        };
        if link.published_k.load(Ordering::SeqCst) == CLOSED
            && link.observations.load(Ordering::Relaxed) > 0
        {
            // Published before and closed now: the run has ended.
            return Err(ExternalError::NotExternal(self.session.to_string()));
        }
        link.torque(k, u)
    }

    /// Every observation of this session's external runs from now on, as frames the
    /// subscriber encodes ([`ObservationFrame::to_json`]), in a queue of `queue`; a full
    /// queue loses the newest (counted in the run's `observation_drops`). The stream ends
    /// when the session is deleted.
    pub fn subscribe(&self, queue: usize) -> mpsc::Receiver<ObservationFrame> {
        let (tx, rx) = mpsc::channel(queue.clamp(1, 4096));
        if let Ok(mut s) = self.subscribers.lock() {
            s.push(tx);
        }
        rx
    }

    /// The current or last external run's stats.
    pub fn stats(&self) -> Option<ExternalStats> {
        let c = self.current.lock().ok()?;
        c.as_ref().map(|l| l.snapshot())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn obs(k: u64) -> Observation {
        Observation {
            k,
            t: k as f64 * 1e-3,
            y: [0.0; 2],
            x_hat: [0.0; 4],
            r: [0.0; 4],
        }
    }

    #[tokio::test]
    async fn inbox_takes_only_the_current_step_in_time() {
        // (tokio only for the receiver's recv; nothing here spawns a task)
        let port = ExternalPort::new("s");
        assert_eq!(
            port.torque(0, 1.0),
            Err(ExternalError::NotExternal("s".into()))
        );
        let side = port.begin_run(
            &ExternalTiming {
                deadline_us: 700,
                fallback: pendulab_protocol::Fallback::Lqr,
                send_estimate: true,
            },
            1.0,
        );
        let mut rx = port.subscribe(4);
        side.publish(&obs(0), 1);
        assert_eq!(port.torque(0, f64::NAN), Err(ExternalError::NonFinite));
        assert_eq!(
            port.torque(1, 1.0),
            Ok(TorqueOutcome::Stale { current: Some(0) })
        );
        assert_eq!(port.torque(0, 0.25), Ok(TorqueOutcome::Accepted));
        assert_eq!(port.torque(0, 0.5), Ok(TorqueOutcome::Duplicate));
        assert_eq!(side.take(0), Some(0.25));
        side.record(false);
        side.publish(&obs(1), 2);
        assert_eq!(side.take(1), None);
        side.record(true);
        assert_eq!(port.torque(1, 1.0), Ok(TorqueOutcome::Late));
        let frame = tokio::time::timeout(Duration::from_secs(5), rx.recv())
            .await
            .unwrap()
            .unwrap();
        let text = frame.to_json("s");
        assert!(text.starts_with(r#"{"type":"observation","v":1,"session":"s","k":0,"#));
        let s = port.stats().unwrap();
        assert_eq!(
            (s.commands, s.fallbacks, s.late_commands, s.stale_commands),
            (1, 1, 1, 1)
        );
        assert_eq!((s.duplicate_commands, s.observations), (1, 2));
        side.close();
        assert_eq!(
            port.torque(1, 1.0),
            Err(ExternalError::NotExternal("s".into()))
        );
    }
}
