//! The real-time loop: a few shard threads, each pacing a set of sessions against
//! absolute deadlines. The 1 kHz path reads top to bottom in this file: [`shard_loop`]
//! wakes, [`Job::tick`] follows the run's flags and commands, [`Job::step`] runs one
//! control period, and [`Sinks::sample`] hands the sample to everyone who wants it.
//!
//! One spinning OS thread per session cannot hold 100 sessions at 1 kHz on two cores: the
//! spinners starve each other. So each of `rt_threads` (default: one per two cores, at least one) shard
//! threads owns a set of [`Job`]s. A shard sleeps until `spin_margin` before the earliest
//! deadline of its jobs, spins to it, then steps every job that is due, in deadline order.
//! Deadlines sit on a grid `epoch + n·period` of the shard ([`crate::pacer`]), so sessions
//! with the same period share their wake-ups. New jobs go to the least loaded shard. Time
//! is read only through the scheduler's [`Clock`].
//!
//! A job never blocks and never allocates or serializes per period: stop, e-stop, pause
//! and resume are flags in [`RunShared`] read every period; data-carrying commands arrive
//! through a bounded channel; the latest frame is published under `try_lock`; telemetry
//! gets samples by value in a fixed array; external observations leave as a fixed struct
//! that the async side encodes; samples go to the recorder in batches through a bounded
//! queue, and when that queue is full the batch waits in the job's own backlog (a run's
//! samples are never dropped).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pendulab_control::closed_loop::{LoopCore, StepOutcome, SummaryBuilder};
use pendulab_control::plant::{Plant, PlantError};
use pendulab_protocol::{RunConfig, Sample, SessionState};

use crate::clock::Clock;
use crate::pacer::Pacer;
use crate::rt::{RtOptions, ShardGrant};
use crate::run::{Command, EndReason, FaultKind, RunShared};
use crate::store::{now_ms, StoreMsg, StoreSender};

/// Samples per recorder batch (100 ms at 1 kHz).
const BATCH: usize = 100;
/// Pending timing measurements a loop keeps while the histograms are busy.
const PENDING_MAX: usize = 1_024;
/// Capacity of a job's command channel.
pub const COMMAND_QUEUE: usize = 16;
/// Periods a simulated loop may fall behind and still catch up (beyond: given up).
const MAX_BEHIND: u64 = 100;
/// How often a paused or ending job is looked at.
const POLL: Duration = Duration::from_millis(1);

/// Everything a job is made of.
pub struct JobParts {
    /// What the run shares with the API.
    pub shared: Arc<RunShared>,
    /// The run's data-carrying commands.
    pub commands: Receiver<Command>,
    /// The designed controller.
    pub core: LoopCore,
    /// What it drives.
    pub plant: Box<dyn Plant>,
    /// Wall-clock pacing: 1.0 is real time.
    pub real_time_factor: f64,
    /// Where its samples are recorded.
    pub store: StoreSender,
    /// Whether a late loop may replay the periods it lost (simulated plants: their time is
    /// k·Ts) or must give them up (hardware: a missed period is gone).
    pub catch_up: bool,
}

/// Where every sample of a run goes, in this order: the latest frame, the summary, the
/// recorder, the telemetry tap. A new consumer of samples is a new field here and a line in
/// [`Sinks::sample`]; the loop itself does not change.
struct Sinks {
    /// The run's summary, until the run ends.
    summary: Option<SummaryBuilder>,
    /// The current recorder batch.
    batch: Vec<Sample>,
    /// Messages waiting for room in the recorder's queue.
    backlog: VecDeque<StoreMsg>,
    store: StoreSender,
    /// telemetry: the run's tap into its session's hub (see [`Job::with_telemetry`]).
    tele: Option<crate::telemetry::Tap>,
    /// The design model's one-step-ahead prediction error, streamed beside each sample.
    residual: crate::residual::ResidualSink,
}

impl Sinks {
    /// One period's sample, produced at `ns` (Unix ns of the loop's clock).
    fn sample(&mut self, shared: &RunShared, out: &StepOutcome, ns: u64) {
        shared.publish(&out.sample);
        if let Some(s) = self.summary.as_mut() {
            s.push(&out.sample, out.saturated);
        }
        self.batch.push(out.sample);
        let residual = self.residual.sample(&out.sample, &shared.residual);
        if let Some(t) = self.tele.as_mut() {
            t.push(&out.sample, residual, ns, &shared.stats); // telemetry
        }
    }

    fn queue_batch(&mut self, run_id: &str) {
        if !self.batch.is_empty() {
            let samples = std::mem::replace(&mut self.batch, Vec::with_capacity(BATCH));
            self.backlog.push_back(self.store.samples(run_id, samples));
        }
    }

    /// Hands batches to the recorder; `blocking` only at shutdown.
    fn flush(&mut self, shared: &RunShared, blocking: bool) {
        if self.batch.len() >= BATCH {
            self.queue_batch(&shared.run_id);
        }
        while let Some(msg) = self.backlog.pop_front() {
            if blocking {
                if self.store.send_blocking(msg).is_err() {
                    tracing::error!(run = %shared.run_id, "run store closed; samples lost");
                    self.backlog.clear();
                }
                continue;
            }
            match self.store.try_send(msg) {
                Ok(()) => {}
                Err((_, Some(msg))) => {
                    self.backlog.push_front(msg);
                    break;
                }
                Err((e, None)) => {
                    tracing::error!(run = %shared.run_id, error = %e, "run store closed; samples lost");
                    self.backlog.clear();
                }
            }
        }
        shared
            .stats
            .backlog
            .store(self.backlog.len() as u64, Ordering::Relaxed);
    }
}

/// Running wall time, pauses excluded.
#[derive(Default)]
struct WallTime {
    /// Before the current stretch.
    before: Duration,
    /// Start of the current running stretch.
    since: Option<Instant>,
}

impl WallTime {
    fn stop(&mut self, now: Instant) {
        if let Some(since) = self.since.take() {
            self.before += now.saturating_duration_since(since);
        }
    }

    fn total(&self, now: Instant) -> Duration {
        self.before
            + self
                .since
                .map(|s| now.saturating_duration_since(s))
                .unwrap_or_default()
    }
}

/// One real-time session's loop, driven by a shard.
pub struct Job {
    shared: Arc<RunShared>,
    commands: Receiver<Command>,
    core: LoopCore,
    plant: Box<dyn Plant>,
    /// Steps the maneuver lasts; the run finishes after this many.
    total_steps: u64,
    pacer: Pacer,
    wall: WallTime,
    sinks: Sinks,
    /// Timing measurements not yet merged into the histograms.
    pending: Vec<(u64, u64)>,
    /// When a paused or ending job is next looked at (flags, backlog).
    poll_at: Instant,
    paused: bool,
    ended: bool,
    /// external: the run's end of its external-controller channel.
    external: Option<crate::external::LoopSide>,
    /// external: a period between its halves: (k, its start deadline, when to finish it).
    waiting: Option<(u64, Instant, Instant)>,
    /// test hooks: the loop does nothing until then ([`RunShared::request_freeze`]).
    frozen_until: Option<Instant>,
}

impl Job {
    /// A job for a run whose `RunStart` is already queued to the store; `now` of the
    /// scheduler's clock (the shard puts it on its grid when it takes it).
    pub fn new(parts: JobParts, cfg: &RunConfig, now: Instant) -> Self {
        let period = wall_period(cfg, parts.real_time_factor);
        let max_behind = if parts.catch_up { MAX_BEHIND } else { 0 };
        // A simulation records its true state; a rig, its estimate.
        let truth = parts.plant.kind() == "simulated";
        Self {
            shared: parts.shared,
            commands: parts.commands,
            core: parts.core,
            plant: parts.plant,
            total_steps: total_steps(cfg),
            pacer: Pacer::new(period, max_behind, now),
            wall: WallTime::default(),
            sinks: Sinks {
                summary: Some(SummaryBuilder::new(cfg)),
                batch: Vec::with_capacity(BATCH),
                backlog: VecDeque::new(),
                store: parts.store,
                tele: None,
                residual: crate::residual::ResidualSink::new(cfg, truth),
            },
            pending: Vec::with_capacity(PENDING_MAX),
            poll_at: now,
            paused: false,
            ended: false,
            external: None,
            waiting: None,
            frozen_until: None,
        }
    }

    /// telemetry: streams this run's samples and state changes through `tap`.
    pub fn with_telemetry(mut self, tap: crate::telemetry::Tap) -> Self {
        self.sinks.tele = Some(tap);
        self
    }

    /// external: splits each period at `side.deadline` for the client's torque.
    pub fn with_external(mut self, side: crate::external::LoopSide) -> Self {
        self.external = Some(side);
        self
    }

    /// When the shard should look at this job next.
    fn wake_at(&self) -> Instant {
        if let Some(until) = self.frozen_until.filter(|_| !self.ended) {
            until.min(self.poll_at)
        } else if self.ended || self.paused {
            self.poll_at
        } else if let Some((_, _, finish_at)) = self.waiting {
            finish_at
        } else {
            self.pacer.deadline()
        }
    }

    fn done(&self) -> bool {
        self.ended && self.sinks.backlog.is_empty()
    }

    /// Puts the next deadline on the shard's grid and starts the running stretch.
    fn start(&mut self, epoch: Instant, now: Instant) {
        self.pacer.align(epoch, now);
        self.wall.since = Some(now);
    }

    fn tick(&mut self, epoch: Instant, clock: &dyn Clock) {
        if !self.ended {
            if let Some(reason) = self.shared.stop_requested() {
                self.end(reason, clock);
            }
        }
        if self.frozen(clock) {
            self.poll_at = clock.now() + POLL;
            return;
        }
        if self.waiting.is_some() && !self.ended {
            self.finish_external(clock);
        } else {
            if !self.ended {
                self.follow_state(epoch, clock);
                while let Ok(cmd) = self.commands.try_recv() {
                    self.command(cmd);
                }
            }
            if !self.ended && !self.paused {
                self.step(clock);
            }
        }
        self.sinks.flush(&self.shared, false);
        if !self.ended && self.sinks.store.backlog().overloaded() {
            // Stop rather than let what the recorder owes grow without bound; every
            // sample so far is still written.
            self.end(EndReason::RecorderOverloaded, clock);
        }
        self.poll_at = clock.now() + POLL;
    }

    /// test hooks: whether the loop is frozen now (it then neither measures nor commands:
    /// a rig's watchdog sees a stalled loop). The missed periods count as misses after.
    fn frozen(&mut self, clock: &dyn Clock) -> bool {
        if self.ended {
            self.frozen_until = None;
            return false;
        }
        let now = clock.now();
        if let Some(d) = self.shared.take_freeze() {
            tracing::warn!(run = %self.shared.run_id, ms = d.as_millis() as u64, "test hook: the loop freezes");
            self.frozen_until = Some(now + d);
        }
        match self.frozen_until {
            Some(until) if now < until => true,
            Some(_) => {
                self.frozen_until = None;
                false
            }
            None => false,
        }
    }

    /// Takes up a pause or resume the API wrote into the run's state.
    fn follow_state(&mut self, epoch: Instant, clock: &dyn Clock) {
        match (self.shared.state(), self.paused) {
            (SessionState::Paused, false) => {
                self.paused = true;
                self.wall.stop(clock.now());
                self.pacer.pause();
                self.shared.announce(SessionState::Paused);
                if let Some(t) = self.sinks.tele.as_mut() {
                    t.state(SessionState::Paused, &self.shared.stats); // telemetry
                }
            }
            (SessionState::Running, true) => {
                self.paused = false;
                self.start(epoch, clock.now());
                self.shared.announce(SessionState::Running);
                if let Some(t) = self.sinks.tele.as_mut() {
                    t.state(SessionState::Running, &self.shared.stats); // telemetry
                }
            }
            _ => {}
        }
    }

    fn command(&mut self, cmd: Command) {
        match cmd {
            Command::SetTarget {
                theta1_final,
                reply,
            } => {
                let r = self
                    .core
                    .set_target(theta1_final)
                    .map_err(|e| e.to_string());
                if r.is_ok() {
                    if let Some(s) = self.sinks.summary.as_mut() {
                        s.set_final(theta1_final);
                    }
                }
                // The requester may have timed out; the change stands either way.
                let _ = reply.send(r);
            }
        }
    }

    /// One control period: measure, estimate, control, apply (in [`LoopCore`]).
    fn step(&mut self, clock: &dyn Clock) {
        let deadline = self.pacer.deadline();
        let start = clock.now();
        let timing = self.pacer.begin(start);
        self.pending.push(timing);

        // external: the first half now, the second at `deadline + ext.deadline` (see
        // `finish_external`); the shard steps other jobs in between.
        let outcome = match self.external.as_ref() {
            Some(ext) => match self.core.begin_step(&mut *self.plant) {
                Ok(obs) => {
                    ext.publish(&obs, clock.unix_ns(start));
                    self.waiting = Some((obs.k, deadline, deadline + ext.deadline));
                    return;
                }
                Err(e) => Err(e),
            },
            None => self.core.step(&mut *self.plant),
        };
        self.after_step(outcome, deadline, clock);
    }

    /// external: the second half of a split period, at its deadline inside the period,
    /// with the client's torque for that k if it came in time (else the fallback).
    fn finish_external(&mut self, clock: &dyn Clock) {
        let Some((k, deadline, _)) = self.waiting.take() else {
            return;
        };
        let u = self.external.as_ref().and_then(|e| e.take(k));
        let outcome = self.core.finish_step(&mut *self.plant, u);
        if let (Some(ext), Ok(out)) = (self.external.as_ref(), outcome.as_ref()) {
            ext.record(out.fallback);
        }
        self.after_step(outcome, deadline, clock);
    }

    /// What follows the control law: the sample's sinks, the end checks, the timing of the
    /// period that started at `deadline`.
    fn after_step(
        &mut self,
        outcome: Result<StepOutcome, PlantError>,
        deadline: Instant,
        clock: &dyn Clock,
    ) {
        let shared = Arc::clone(&self.shared);
        let stats = &shared.stats;
        stats.steps.fetch_add(1, Ordering::Relaxed);
        match outcome {
            Ok(out) => {
                self.sinks.sample(&shared, &out, clock.unix_ns(clock.now()));
                if let Some(fault) = out.fault {
                    self.end(EndReason::Fault(FaultKind::Loop(fault)), clock);
                } else if self.core.k() >= self.total_steps {
                    self.end(EndReason::Finished, clock);
                }
            }
            Err(e) => self.end(EndReason::Fault(FaultKind::from(e)), clock),
        }

        if !self.pending.is_empty()
            && !stats.try_merge(&mut self.pending)
            && self.pending.len() >= PENDING_MAX
        {
            self.pending.clear();
        }
        let end = clock.now();
        stats
            .wall_ns
            .store(self.wall.total(end).as_nanos() as u64, Ordering::Relaxed);
        let t = self.pacer.end(deadline, end);
        if t.missed {
            stats.misses.fetch_add(1, Ordering::Relaxed);
        }
        if t.skipped > 0 {
            stats.skipped.fetch_add(t.skipped, Ordering::Relaxed);
        }
    }

    /// Ends the run: zero torque first, then the summary and the last samples to the
    /// recorder, then the announcement.
    fn end(&mut self, reason: EndReason, clock: &dyn Clock) {
        if self.ended {
            return;
        }
        if let Err(e) = self.plant.apply(0.0) {
            tracing::warn!(run = %self.shared.run_id, error = %e, "zero torque at the end failed");
        }
        // A rig disarms (Disable) after the zero torque; a simulation has nothing to do.
        if let Err(e) = self.plant.disarm() {
            tracing::warn!(run = %self.shared.run_id, error = %e, "disarming the plant failed");
        }
        self.wall.stop(clock.now());
        let state = reason.state();
        let text = reason.text();
        let summary = self.sinks.summary.take().map(|mut b| {
            if let (SessionState::Faulted, Some(r)) = (state, text.as_ref()) {
                b.diverged(r.clone());
            }
            b.finish()
        });
        self.sinks.queue_batch(&self.shared.run_id);
        if let Some(summary) = summary {
            self.sinks.backlog.push_back(StoreMsg::RunEnd {
                id: self.shared.run_id.clone(),
                state,
                reason: text.clone(),
                ended_ms: now_ms(),
                summary: Box::new(summary),
                ack: None,
            });
        }
        match state {
            SessionState::Faulted => tracing::warn!(
                run = %self.shared.run_id, reason = text.as_deref().unwrap_or(""), "run faulted; torque set to zero"
            ),
            _ => tracing::info!(run = %self.shared.run_id, state = state.as_str(), "run ended"),
        }
        self.ended = true;
        self.waiting = None;
        if let Some(ext) = &self.external {
            ext.close();
        }
        self.shared.end(reason);
        // telemetry: the last frames, then closing the tap tells the hub the run ended.
        if let Some(mut t) = self.sinks.tele.take() {
            t.flush(&self.shared.stats);
        }
    }
}

/// Steps a configuration's maneuver lasts.
pub fn total_steps(cfg: &RunConfig) -> u64 {
    pendulab_control::closed_loop::step_count(cfg).max(1)
}

/// The wall-clock period of a configuration at a pacing factor.
pub fn wall_period(cfg: &RunConfig, real_time_factor: f64) -> Duration {
    Duration::from_secs_f64((cfg.loop_.ts / real_time_factor).max(1e-6))
}

enum ShardMsg {
    Add(Box<Job>),
    Shutdown,
}

struct Shard {
    tx: Sender<ShardMsg>,
    load: Arc<AtomicUsize>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

/// The real-time shards.
pub struct Scheduler {
    shards: Vec<Shard>,
    clock: Arc<dyn Clock>,
    /// What each shard got at start (SCHED_FIFO, pinning).
    granted: Vec<ShardGrant>,
}

/// Why the scheduler failed.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    /// A shard thread could not be started.
    #[error("cannot start a real-time thread: {0}")]
    Spawn(#[from] std::io::Error),
    /// The scheduler is shut down.
    #[error("the real-time scheduler is shut down")]
    Closed,
}

impl Scheduler {
    /// Starts `threads` shard threads on the machine's monotonic clock, with SCHED_FIFO at
    /// `rt_priority` unless it is 0.
    pub fn new(
        threads: usize,
        spin_margin: Duration,
        rt_priority: u8,
    ) -> Result<Scheduler, RtError> {
        let rt = RtOptions {
            priority: rt_priority,
            ..RtOptions::default()
        };
        Self::start(
            threads,
            spin_margin,
            &rt,
            Arc::new(crate::clock::MonotonicClock),
        )
    }

    /// Starts `threads` shard threads that read time from `clock`.
    pub fn with_clock(
        threads: usize,
        spin_margin: Duration,
        rt_priority: u8,
        clock: Arc<dyn Clock>,
    ) -> Result<Scheduler, RtError> {
        let rt = RtOptions {
            priority: rt_priority,
            ..RtOptions::default()
        };
        Self::start(threads, spin_margin, &rt, clock)
    }

    /// Starts `threads` shard threads that read time from `clock`, each asking for what
    /// `rt` says (pinning, SCHED_FIFO) before it takes a job. Waits for every shard's answer
    /// so [`Scheduler::granted`] tells what they got; the caller logs it once
    /// ([`crate::rt::summarize`]).
    pub fn start(
        threads: usize,
        spin_margin: Duration,
        rt: &RtOptions,
        clock: Arc<dyn Clock>,
    ) -> Result<Scheduler, RtError> {
        let mut shards = Vec::new();
        let (granted_tx, granted_rx) = mpsc::channel();
        for i in 0..threads.max(1) {
            let (tx, rx) = mpsc::channel();
            let load = Arc::new(AtomicUsize::new(0));
            let l = load.clone();
            let c = clock.clone();
            let opts = rt.clone();
            let granted_tx = granted_tx.clone();
            let thread = std::thread::Builder::new()
                .name(format!("pendulab-rt-{i}"))
                .spawn(move || {
                    let grant = crate::rt::apply_to_shard(&opts);
                    // The constructor waits for this; it is gone only if it gave up.
                    let _ = granted_tx.send(grant);
                    shard_loop(rx, l, spin_margin, &*c)
                })?;
            shards.push(Shard {
                tx,
                load,
                thread: Mutex::new(Some(thread)),
            });
        }
        drop(granted_tx);
        let granted = (0..shards.len())
            .map_while(|_| granted_rx.recv_timeout(Duration::from_secs(5)).ok())
            .collect();
        Ok(Scheduler {
            shards,
            clock,
            granted,
        })
    }

    /// What each shard thread got from the OS at its start.
    pub fn granted(&self) -> &[ShardGrant] {
        &self.granted
    }

    /// The clock the shards read.
    pub fn clock(&self) -> &dyn Clock {
        &*self.clock
    }

    /// Hands a job to the least loaded shard.
    pub fn spawn(&self, job: Job) -> Result<(), RtError> {
        let shard = self
            .shards
            .iter()
            .min_by_key(|s| s.load.load(Ordering::Relaxed))
            .ok_or(RtError::Closed)?;
        shard.load.fetch_add(1, Ordering::Relaxed);
        shard
            .tx
            .send(ShardMsg::Add(Box::new(job)))
            .map_err(|_| RtError::Closed)
    }

    /// Jobs per shard.
    pub fn loads(&self) -> Vec<usize> {
        self.shards
            .iter()
            .map(|s| s.load.load(Ordering::Relaxed))
            .collect()
    }

    /// Stops every job (zero torque, run finalized as stopped), flushes their samples to
    /// the recorder and joins the shard threads.
    pub fn shutdown(&self) {
        for s in &self.shards {
            // A shard that already exited has nothing left to stop.
            let _ = s.tx.send(ShardMsg::Shutdown);
        }
        for s in &self.shards {
            let handle = s.thread.lock().ok().and_then(|mut g| g.take());
            if let Some(h) = handle {
                if h.join().is_err() {
                    tracing::error!("a real-time shard panicked");
                }
            }
        }
    }
}

/// One shard: takes new jobs, sleeps to the earliest wake-up, steps every due job, drops
/// the jobs that are done; at shutdown ends every run with zero torque and flushes it.
fn shard_loop(
    inbox: Receiver<ShardMsg>,
    load: Arc<AtomicUsize>,
    spin_margin: Duration,
    clock: &dyn Clock,
) {
    let epoch = clock.now();
    let mut jobs: Vec<Box<Job>> = Vec::new();
    let mut shutting_down = false;
    loop {
        loop {
            let msg = if jobs.is_empty() && !shutting_down {
                match inbox.recv_timeout(Duration::from_millis(100)) {
                    Ok(m) => Ok(m),
                    Err(mpsc::RecvTimeoutError::Timeout) => Err(TryRecvError::Empty),
                    Err(mpsc::RecvTimeoutError::Disconnected) => Err(TryRecvError::Disconnected),
                }
            } else {
                inbox.try_recv()
            };
            match msg {
                Ok(ShardMsg::Add(mut job)) => {
                    job.start(epoch, clock.now());
                    jobs.push(job);
                }
                Ok(ShardMsg::Shutdown) | Err(TryRecvError::Disconnected) => {
                    shutting_down = true;
                    break;
                }
                Err(TryRecvError::Empty) => break,
            }
        }
        if shutting_down {
            for job in jobs.iter_mut() {
                job.end(EndReason::Shutdown, clock);
                job.sinks.flush(&job.shared, true);
            }
            load.store(0, Ordering::Relaxed);
            return;
        }
        if jobs.is_empty() {
            continue;
        }
        let Some(next) = jobs.iter().map(|j| j.wake_at()).min() else {
            continue;
        };
        clock.sleep_until(next, spin_margin);
        jobs.sort_by_key(|j| j.wake_at());
        let now = clock.now();
        for job in jobs.iter_mut() {
            if job.wake_at() <= now {
                job.tick(epoch, clock);
            }
        }
        let before = jobs.len();
        jobs.retain(|j| !j.done());
        if jobs.len() != before {
            load.fetch_sub(before - jobs.len(), Ordering::Relaxed);
        }
    }
}

/// A job's command channel.
pub fn command_channel() -> (SyncSender<Command>, Receiver<Command>) {
    mpsc::sync_channel(COMMAND_QUEUE)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::clock::ManualClock;
    use crate::run::RunHandle;
    use crate::store::{RunKind, Store};
    use pendulab_control::plant::SimPlant;

    /// The whole real-time path (shard, job, sinks, recorder) under a manual clock: the run
    /// keeps k·Ts exactly, misses nothing, records every sample, and is the batch run.
    #[tokio::test(flavor = "multi_thread")]
    async fn a_run_under_a_manual_clock_is_exact() {
        let mut cfg = pendulab_protocol::presets::table1();
        cfg.maneuver.duration_s = 0.5;
        let samples = run_under_manual_clock(&cfg, "manual-clock-run").await;
        assert_eq!(samples.len(), 500);
    }

    /// A swing-up from hanging through the real-time path is the batch run bit for bit,
    /// through its pumping, its catch and its balance, and ends balanced.
    #[tokio::test(flavor = "multi_thread")]
    async fn a_swing_up_under_a_manual_clock_is_the_batch_swing_up() {
        let mut cfg = pendulab_protocol::presets::table1();
        cfg.controller = pendulab_protocol::ControllerSpec::SwingUp(Default::default());
        cfg.maneuver.duration_s = 8.0;
        let samples = run_under_manual_clock(&cfg, "manual-clock-swing-up").await;
        assert_eq!(samples.len(), 8000);
        let first = samples[0].x;
        assert_eq!(first, pendulab_protocol::swing_up::SwingUpSpec::HANGING);
        let last = pendulab_control::Vec4::from(samples[7999].x);
        let e = pendulab_control::swing_up::upright_error(&last);
        assert!(
            e[0].abs() < 0.0175 && e[2].abs() < 0.0175,
            "ends upright: {e:?}"
        );
        let summary = pendulab_control::closed_loop::simulate(&cfg, |_| {}).unwrap();
        assert!(
            summary.settling_time_s.is_some() && !summary.diverged,
            "{summary:?}"
        );
    }

    /// A recorder that owes its ceiling stops a running run at its next period, with the
    /// reason named, and every sample the run made is still recorded.
    #[tokio::test(flavor = "multi_thread")]
    async fn a_recorder_at_its_ceiling_stops_the_run_and_keeps_its_samples() {
        let dir = std::env::temp_dir().join(format!("pendulab-shard-owed-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store =
            Store::open_with(&dir, 64, crate::store::Backlog::with_ceiling(1 << 20)).unwrap();
        let clock = Arc::new(ManualClock::new());
        let scheduler =
            Scheduler::with_clock(1, Duration::from_micros(150), 0, clock.clone()).unwrap();
        let mut cfg = pendulab_protocol::presets::table1();
        cfg.maneuver.duration_s = 5.0;
        store
            .send_blocking(StoreMsg::RunStart {
                id: "owed".into(),
                session_id: None,
                kind: RunKind::RealTime,
                plant: "simulated".into(),
                started_ms: now_ms(),
                config: Box::new(cfg.clone()),
            })
            .unwrap();
        let shared = Arc::new(RunShared::new("owed".into(), wall_period(&cfg, 1.0)));
        let (commands, rx) = command_channel();
        let parts = JobParts {
            shared: shared.clone(),
            commands: rx,
            core: LoopCore::new(&cfg).unwrap(),
            plant: Box::new(SimPlant::new(&cfg)),
            real_time_factor: 1.0,
            store: store.handle().unwrap(),
            catch_up: true,
        };
        // As if other runs' samples were waiting: the store owes its whole ceiling.
        let max = store.backlog().max as usize;
        store.backlog().add(max);
        assert!(
            store.backlog().admits().is_err(),
            "no new run is admitted either"
        );
        scheduler
            .spawn(Job::new(parts, &cfg, scheduler.clock().now()))
            .unwrap();
        let handle = RunHandle { shared, commands };
        let status = handle
            .ended(Duration::from_secs(30))
            .await
            .expect("the run ends");
        assert_eq!(status.state, SessionState::Stopped);
        assert_eq!(status.reason, Some(EndReason::RecorderOverloaded));
        let steps = handle.shared.stats.snapshot().steps;
        assert!(steps < 5_000, "stopped early: {steps}");
        store.backlog().sub(max);
        scheduler.shutdown();
        store.close();
        drop(store);
        let reader = Store::open(&dir, 4).unwrap();
        let run = reader.reader().unwrap().run("owed").unwrap().unwrap();
        assert_eq!(run.reason.as_deref(), Some("recorder overloaded"));
        assert_eq!(run.samples, steps, "every sample made is recorded");
        reader.close();
        drop(reader);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Runs `cfg` through the shard under a manual clock, checks the run keeps k·Ts exactly,
    /// misses nothing and records the batch run's samples bit for bit; returns them.
    async fn run_under_manual_clock(cfg: &RunConfig, run_id: &str) -> Vec<Sample> {
        let dir =
            std::env::temp_dir().join(format!("pendulab-shard-{}-{run_id}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir, 64).unwrap();
        let clock = Arc::new(ManualClock::new());
        let scheduler =
            Scheduler::with_clock(1, Duration::from_micros(150), 0, clock.clone()).unwrap();
        let cfg = cfg.clone();
        let steps = pendulab_control::closed_loop::step_count(&cfg);
        let run_id = run_id.to_string();
        store
            .send_blocking(StoreMsg::RunStart {
                id: run_id.clone(),
                session_id: None,
                kind: RunKind::RealTime,
                plant: "simulated".into(),
                started_ms: now_ms(),
                config: Box::new(cfg.clone()),
            })
            .unwrap();
        let shared = Arc::new(RunShared::new(run_id.clone(), wall_period(&cfg, 1.0)));
        let (commands, rx) = command_channel();
        let parts = JobParts {
            shared: shared.clone(),
            commands: rx,
            core: LoopCore::new(&cfg).unwrap(),
            plant: Box::new(SimPlant::new(&cfg)),
            real_time_factor: 1.0,
            store: store.handle().unwrap(),
            catch_up: true,
        };
        let started = clock.elapsed();
        scheduler
            .spawn(Job::new(parts, &cfg, scheduler.clock().now()))
            .unwrap();
        let handle = RunHandle { shared, commands };
        let status = handle
            .ended(Duration::from_secs(30))
            .await
            .expect("the run ends");
        assert_eq!(status.state, SessionState::Finished);
        let stats = handle.shared.stats.snapshot();
        assert_eq!(stats.steps, steps);
        assert_eq!(stats.deadline_misses, 0, "a manual clock has no stalls");
        assert_eq!(stats.skipped_periods, 0);
        let simulated = clock.elapsed() - started;
        let expected = Duration::from_secs_f64(steps as f64 * cfg.loop_.ts);
        assert!(
            simulated + Duration::from_millis(1) >= expected
                && simulated <= expected + Duration::from_millis(2),
            "the loop waited exactly its {steps} periods of clock time: {simulated:?}"
        );
        scheduler.shutdown();
        store.close(); // the writer commits everything queued
        drop(store); // and the data directory's lock goes with it
        let reader = Store::open(&dir, 4).unwrap();
        let samples = reader.reader().unwrap().samples(&run_id).unwrap();
        let mut batch = Vec::new();
        pendulab_control::closed_loop::simulate(&cfg, |s| batch.push(*s)).unwrap();
        assert_eq!(samples.len(), batch.len());
        let bits = |s: &Sample| {
            let f = [
                s.t, s.u, s.x[0], s.x[1], s.x[2], s.x[3], s.x_hat[0], s.x_hat[1],
            ];
            f.map(f64::to_bits)
        };
        assert!(
            samples
                .iter()
                .zip(&batch)
                .all(|(a, b)| a == b && bits(a) == bits(b)),
            "the real-time run is the batch run, sample for sample"
        );
        reader.close();
        drop(reader);
        let _ = std::fs::remove_dir_all(&dir);
        samples
    }
}
