//! A run as a value with a handle: its one state machine, why it ended, and what its loop
//! shares with everyone else.
//!
//! ```text
//!            start                pause (flag)
//!   idle ───────────▶ running ◀──────────────▶ paused
//!                        │  resume (flag)        │
//!                        ▼                       ▼
//!           finished | stopped | faulted   (only the loop writes these)
//! ```
//!
//! The state is one `#[repr(u8)]` [`SessionState`] in an atomic. The API moves it between
//! running and paused with a compare-and-swap; the loop reads it every period and follows.
//! Stop and e-stop are a flag the loop reads every period too, so no other traffic can
//! refuse or delay them (a full command queue delays only a new reference). Only the loop
//! writes a terminal state, once, together with its [`EndReason`], and then announces it on
//! the run's `watch` channel: whoever waits for the end awaits [`RunHandle::ended`], and
//! nobody polls.

use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use pendulab_protocol::{Sample, SessionState};
use tokio::sync::watch;

use crate::residual::ResidualCell;
use crate::stats::LoopStats;

/// Why a run ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EndReason {
    /// The maneuver ran its whole duration.
    Finished,
    /// Someone asked it to stop.
    Stopped,
    /// An emergency stop (REST, WebSocket or zenoh): zero torque at once.
    EStop,
    /// The loop or the plant faulted; torque was set to zero.
    Fault(FaultKind),
    /// The server shut down while the run was in progress.
    Shutdown,
    /// The rig's lease ended (its time ran out, or an admin ended it) while the run drove it.
    LeaseExpired,
    /// The recorder fell so far behind that the samples waiting for it reached the store's
    /// ceiling: the run stops (torque zero) rather than grow memory or drop samples; every
    /// sample up to the stop is recorded.
    RecorderOverloaded,
}

/// What faulted a run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FaultKind {
    /// The loop's own checks: a non-finite number or the safety envelope.
    Loop(&'static str),
    /// The plant failed otherwise (a refused command).
    Plant(String),
    /// The device link went quiet or down: no frame at all for longer than the device's
    /// maximum measurement age.
    LinkLost(String),
    /// Frames still arrive but no fresh measurement does.
    StaleMeasurement(String),
    /// A burst of corrupted (CRC) frames.
    CorruptLink(String),
    /// The device reported a fault (its code's name, e.g. `watchdog`).
    DeviceFault(String),
}

impl From<pendulab_control::plant::PlantError> for FaultKind {
    fn from(e: pendulab_control::plant::PlantError) -> Self {
        use pendulab_control::plant::PlantError;
        match e {
            PlantError::Link(why) => FaultKind::LinkLost(why),
            PlantError::Stale(why) => FaultKind::StaleMeasurement(why),
            PlantError::Corrupt(why) => FaultKind::CorruptLink(why),
            PlantError::Refused(why) => FaultKind::DeviceFault(why),
        }
    }
}

impl EndReason {
    /// The state a run ends in for this reason.
    pub fn state(&self) -> SessionState {
        match self {
            EndReason::Finished => SessionState::Finished,
            EndReason::Stopped
            | EndReason::EStop
            | EndReason::Shutdown
            | EndReason::LeaseExpired
            | EndReason::RecorderOverloaded => SessionState::Stopped,
            EndReason::Fault(_) => SessionState::Faulted,
        }
    }

    /// The wire text of the reason (`None` for a run that finished).
    pub fn text(&self) -> Option<String> {
        match self {
            EndReason::Finished => None,
            EndReason::Stopped => Some("stopped by request".into()),
            EndReason::EStop => Some("e-stop".into()),
            EndReason::Shutdown => Some("server shutting down".into()),
            EndReason::LeaseExpired => Some("lease expired".into()),
            EndReason::RecorderOverloaded => Some("recorder overloaded".into()),
            EndReason::Fault(FaultKind::Loop(why)) => Some((*why).to_string()),
            EndReason::Fault(FaultKind::Plant(why)) => Some(format!("plant: {why}")),
            EndReason::Fault(FaultKind::LinkLost(why)) => Some(format!("device link lost: {why}")),
            EndReason::Fault(FaultKind::StaleMeasurement(why)) => {
                Some(format!("stale measurement: {why}"))
            }
            EndReason::Fault(FaultKind::CorruptLink(why)) => {
                Some(format!("corrupted device link: {why}"))
            }
            EndReason::Fault(FaultKind::DeviceFault(code)) => Some(format!("device fault: {code}")),
        }
    }
}

/// What a run's status watch carries: the state, and once it ended, why.
#[derive(Debug, Clone, PartialEq)]
pub struct RunStatus {
    /// The state.
    pub state: SessionState,
    /// Set together with a terminal state.
    pub reason: Option<EndReason>,
}

/// No stop asked for.
const STOP_NONE: u8 = 0;
/// Stop asked for.
const STOP_STOP: u8 = 1;
/// The rig's lease ended (wins over a plain stop).
const STOP_LEASE: u8 = 2;
/// Emergency stop asked for (wins over every other stop).
const STOP_ESTOP: u8 = 3;

/// What a run shares between its loop and everyone else.
pub struct RunShared {
    /// Run id.
    pub run_id: String,
    /// Current state, as `SessionState as u8`: the API moves running ⇄ paused with a
    /// compare-and-swap, the loop writes terminal states.
    state: AtomicU8,
    /// A stop the loop has to honour at its next period ([`STOP_NONE`], [`STOP_STOP`],
    /// [`STOP_ESTOP`]); never refused, never queued.
    stop: AtomicU8,
    /// Why the run ended, set once by the loop before the terminal state.
    reason: OnceLock<EndReason>,
    /// The latest sample; the loop writes it under `try_lock`, readers copy it out.
    latest: Mutex<Option<Sample>>,
    /// Timing statistics.
    pub stats: LoopStats,
    /// The live residual the loop leaves for `/metrics`.
    pub residual: ResidualCell,
    /// The status announcements; only the loop sends.
    status: watch::Sender<RunStatus>,
    /// test hooks: a freeze of the loop the server's `--test-hooks` asked for (ns; 0:
    /// none), taken by the loop at its next period ([`RunShared::request_freeze`]).
    freeze_ns: AtomicU64,
}

impl RunShared {
    /// A running run, paced at `target_period` of wall time.
    pub fn new(run_id: String, target_period: Duration) -> Self {
        Self {
            run_id,
            state: AtomicU8::new(SessionState::Running as u8),
            stop: AtomicU8::new(STOP_NONE),
            reason: OnceLock::new(),
            latest: Mutex::new(None),
            stats: LoopStats::new(target_period.as_nanos() as u64),
            residual: ResidualCell::default(),
            status: watch::Sender::new(RunStatus {
                state: SessionState::Running,
                reason: None,
            }),
            freeze_ns: AtomicU64::new(0),
        }
    }

    /// test hooks: asks the loop to do nothing at all (no measurement, no command) for
    /// `d`, from its next period on: a stalled control loop, as a rig sees it. Stop and
    /// e-stop still end the run meanwhile. Only the server's `--test-hooks` route calls it.
    pub fn request_freeze(&self, d: Duration) {
        let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX).max(1);
        self.freeze_ns.store(ns, Ordering::Release);
    }

    /// test hooks: the freeze asked for since the last call, if any.
    pub(crate) fn take_freeze(&self) -> Option<Duration> {
        match self.freeze_ns.swap(0, Ordering::AcqRel) {
            0 => None,
            ns => Some(Duration::from_nanos(ns)),
        }
    }

    /// The current state.
    pub fn state(&self) -> SessionState {
        SessionState::from_code(self.state.load(Ordering::Acquire))
    }

    /// Moves `from` → `to` if the run is still in `from`; returns the state found otherwise.
    pub fn transition(&self, from: SessionState, to: SessionState) -> Result<(), SessionState> {
        self.state
            .compare_exchange(from as u8, to as u8, Ordering::AcqRel, Ordering::Acquire)
            .map(|_| ())
            .map_err(SessionState::from_code)
    }

    /// Asks the loop to stop at its next period (an e-stop wins over a stop).
    pub fn request_stop(&self, estop: bool) {
        let want = if estop { STOP_ESTOP } else { STOP_STOP };
        self.stop.fetch_max(want, Ordering::AcqRel);
    }

    /// Asks the loop to stop at its next period because the rig's lease ended.
    pub fn request_lease_stop(&self) {
        self.stop.fetch_max(STOP_LEASE, Ordering::AcqRel);
    }

    /// The stop the loop has been asked for, if any.
    pub(crate) fn stop_requested(&self) -> Option<EndReason> {
        match self.stop.load(Ordering::Acquire) {
            STOP_NONE => None,
            STOP_STOP => Some(EndReason::Stopped),
            STOP_LEASE => Some(EndReason::LeaseExpired),
            _ => Some(EndReason::EStop),
        }
    }

    /// Ends the run: only the loop calls this, once.
    pub(crate) fn end(&self, reason: EndReason) {
        let state = reason.state();
        // The first end stands: a terminal state is final.
        if self.reason.set(reason.clone()).is_err() {
            return;
        }
        self.state.store(state as u8, Ordering::Release);
        self.status.send_replace(RunStatus {
            state,
            reason: Some(reason),
        });
    }

    /// Announces a state the loop has taken up (paused, running again).
    pub(crate) fn announce(&self, state: SessionState) {
        self.status.send_if_modified(|s| {
            let changed = s.state != state && !s.state.is_terminal();
            if changed {
                s.state = state;
            }
            changed
        });
    }

    /// Why the run ended, once it has.
    pub fn end_reason(&self) -> Option<EndReason> {
        self.reason.get().cloned()
    }

    /// The wire text of why the run ended, once it has.
    pub fn reason(&self) -> Option<String> {
        self.reason.get().and_then(EndReason::text)
    }

    /// A copy of the latest sample.
    pub fn latest(&self) -> Option<Sample> {
        self.latest.lock().map(|g| *g).unwrap_or(None)
    }

    /// Publishes the latest sample without waiting: a reader holding the lock costs this
    /// period's frame (counted as a drop), never the loop's time.
    pub(crate) fn publish(&self, sample: &Sample) {
        match self.latest.try_lock() {
            Ok(mut g) => *g = Some(*sample),
            Err(_) => {
                self.stats.drops.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// A receiver of the run's status announcements.
    pub fn status(&self) -> watch::Receiver<RunStatus> {
        self.status.subscribe()
    }
}

/// A command to a running loop that carries data, read at the top of its next period.
/// Stop, e-stop, pause and resume are not commands: they are flags and states in
/// [`RunShared`], so a full queue can never hold them up.
pub enum Command {
    /// A new final reference θ1 for the same controller.
    SetTarget {
        /// The new final θ1 (rad).
        theta1_final: f64,
        /// Told whether the controller took it.
        reply: tokio::sync::oneshot::Sender<Result<(), String>>,
    },
}

/// The API's end of a launched run: its commands in, its status out.
#[derive(Clone)]
pub struct RunHandle {
    /// What the run shares with its loop.
    pub shared: Arc<RunShared>,
    /// Data-carrying commands (bounded; see [`Command`]).
    pub commands: SyncSender<Command>,
}

impl RunHandle {
    /// The run's current state.
    pub fn state(&self) -> SessionState {
        self.shared.state()
    }

    /// Waits (at most `timeout`) until the loop has ended the run; returns its status.
    pub async fn ended(&self, timeout: Duration) -> Option<RunStatus> {
        let mut rx = self.shared.status();
        let waited = tokio::time::timeout(timeout, rx.wait_for(|s| s.state.is_terminal())).await;
        match waited {
            Ok(Ok(s)) => Some(s.clone()),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_state_machine() {
        let run = RunShared::new("r".into(), Duration::from_millis(1));
        assert_eq!(run.state(), SessionState::Running);
        run.transition(SessionState::Running, SessionState::Paused)
            .expect("running → paused");
        assert_eq!(
            run.transition(SessionState::Running, SessionState::Paused),
            Err(SessionState::Paused)
        );
        run.request_stop(false);
        run.request_stop(true);
        run.request_stop(false);
        assert_eq!(run.stop_requested(), Some(EndReason::EStop), "e-stop wins");
        run.request_lease_stop();
        assert_eq!(
            run.stop_requested(),
            Some(EndReason::EStop),
            "over a lease's end too"
        );
        run.end(EndReason::EStop);
        run.end(EndReason::Finished);
        assert_eq!(run.state(), SessionState::Stopped);
        assert_eq!(run.reason().as_deref(), Some("e-stop"));
        assert_eq!(
            run.transition(SessionState::Paused, SessionState::Running),
            Err(SessionState::Stopped),
            "a terminal state is final"
        );
    }

    #[tokio::test]
    async fn the_end_is_announced_not_polled() {
        let shared = Arc::new(RunShared::new("r".into(), Duration::from_millis(1)));
        let (commands, _rx) = std::sync::mpsc::sync_channel(1);
        let handle = RunHandle {
            shared: shared.clone(),
            commands,
        };
        assert!(handle.ended(Duration::from_millis(10)).await.is_none());
        let ender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            shared.end(EndReason::Fault(FaultKind::Loop(
                "theta2 left the safety envelope",
            )));
        });
        let status = handle.ended(Duration::from_secs(5)).await.expect("ended");
        assert_eq!(status.state, SessionState::Faulted);
        assert_eq!(
            status.reason.and_then(|r| r.text()).as_deref(),
            Some("theta2 left the safety envelope")
        );
        ender.join().expect("joined");
    }
}
