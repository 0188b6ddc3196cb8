//! The real-time loop: a few shard threads, each pacing a set of sessions against
//! absolute deadlines.
//!
//! One spinning OS thread per session cannot hold 100 sessions at 1 kHz on two cores: the
//! spinners starve each other. So each of `rt_threads` (default: one per core) shard
//! threads owns a set of [`Job`]s. A shard sleeps until `spin_margin` before the earliest
//! deadline of its jobs, spins to it, then steps every job that is due, in deadline order.
//! Deadlines sit on a grid `epoch + n·period` of the shard, so sessions with the same
//! period share their wake-ups. New jobs go to the least loaded shard.
//!
//! A job never blocks: commands arrive through its bounded channel and are read at the
//! top of each of its ticks; the latest frame is published under `try_lock`; samples go
//! to the recorder in batches through a bounded queue, and when that queue is full the
//! batch waits in the job's own backlog (a run's samples are never dropped).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pendulab_control::closed_loop::{LoopCore, StepOutcome, SummaryBuilder};
use pendulab_control::plant::{Plant, PlantError};
use pendulab_protocol::{RunConfig, Sample, SessionState};

use crate::run::{Command, EndReason, FaultKind, RunShared};
use crate::store::{now_ms, StoreMsg, StoreSender};

/// Samples per recorder batch (100 ms at 1 kHz).
const BATCH: usize = 100;
/// Pending timing measurements a loop keeps while the histograms are busy.
const PENDING_MAX: usize = 1_024;
/// Capacity of a job's command channel.
pub const COMMAND_QUEUE: usize = 16;
/// Periods a loop may fall behind and still catch up (beyond: the periods are given up).
const MAX_BEHIND: u128 = 100;
/// How often a paused or ending job is looked at.
const POLL: Duration = Duration::from_millis(1);

/// One real-time session's loop, driven by a shard.
pub struct Job {
    shared: Arc<RunShared>,
    commands: Receiver<Command>,
    core: LoopCore,
    plant: Box<dyn Plant>,
    summary: Option<SummaryBuilder>,
    /// Steps the maneuver lasts; the run finishes after this many.
    total_steps: u64,
    /// Wall-clock period Ts / real_time_factor.
    period: Duration,
    /// The deadline of the next step (absolute).
    next_deadline: Instant,
    /// When the last step started (for the period histogram); reset by pauses.
    last_start: Option<Instant>,
    /// Running wall time before the current stretch (pauses excluded).
    wall_before: Duration,
    /// Start of the current running stretch.
    running_since: Option<Instant>,
    batch: Vec<Sample>,
    /// Messages waiting for room in the recorder's queue.
    backlog: VecDeque<StoreMsg>,
    store: StoreSender,
    pending: Vec<(u64, u64)>,
    /// When a paused or ending job is next looked at (commands, backlog).
    poll_at: Instant,
    paused: bool,
    ended: bool,
    /// telemetry: the run's tap into its session's hub (see [`Job::with_telemetry`]).
    tele: Option<crate::telemetry::Tap>,
    /// external: the run's end of its external-controller channel.
    external: Option<crate::external::LoopSide>,
    /// external: a period between its halves: (k, its start deadline, when to finish it).
    waiting: Option<(u64, Instant, Instant)>,
}

impl Job {
    /// A job for a run whose `RunStart` is already queued to the store.
    pub fn new(
        shared: Arc<RunShared>,
        commands: Receiver<Command>,
        cfg: &RunConfig,
        core: LoopCore,
        plant: Box<dyn Plant>,
        real_time_factor: f64,
        store: StoreSender,
    ) -> Self {
        let total_steps = total_steps(cfg);
        let period = wall_period(cfg, real_time_factor);
        let now = Instant::now();
        Self {
            shared,
            commands,
            core,
            plant,
            summary: Some(SummaryBuilder::new(cfg)),
            total_steps,
            period,
            next_deadline: now,
            last_start: None,
            wall_before: Duration::ZERO,
            running_since: None,
            batch: Vec::with_capacity(BATCH),
            backlog: VecDeque::new(),
            store,
            pending: Vec::with_capacity(PENDING_MAX),
            poll_at: now,
            paused: false,
            ended: false,
            tele: None,
            external: None,
            waiting: None,
        }
    }

    /// telemetry: streams this run's samples and state changes through `tap`.
    pub fn with_telemetry(mut self, tap: crate::telemetry::Tap) -> Self {
        self.tele = Some(tap);
        self
    }

    /// external: splits each period at `side.deadline` for the client's torque.
    pub fn with_external(mut self, side: crate::external::LoopSide) -> Self {
        self.external = Some(side);
        self
    }

    /// When the shard should look at this job next.
    fn wake_at(&self) -> Instant {
        if self.ended || self.paused {
            self.poll_at
        } else if let Some((_, _, finish_at)) = self.waiting {
            finish_at
        } else {
            self.next_deadline
        }
    }

    fn done(&self) -> bool {
        self.ended && self.backlog.is_empty()
    }

    /// Puts the first deadline on the shard's grid.
    fn align(&mut self, epoch: Instant, now: Instant) {
        let p = self.period.as_nanos().max(1);
        let since = now.saturating_duration_since(epoch).as_nanos();
        let n = since / p + 1;
        self.next_deadline = epoch + Duration::from_nanos((n * p) as u64);
        self.running_since = Some(now);
    }

    fn tick(&mut self, epoch: Instant) {
        if !self.ended {
            if let Some(reason) = self.shared.stop_requested() {
                self.end(reason);
            }
        }
        if self.waiting.is_some() && !self.ended {
            self.finish_external();
            self.flush(false);
            self.poll_at = Instant::now() + POLL;
            return;
        }
        if !self.ended {
            self.follow_state(epoch);
            while let Ok(cmd) = self.commands.try_recv() {
                self.command(cmd);
            }
        }
        if !self.ended && !self.paused {
            self.step();
        }
        self.flush(false);
        self.poll_at = Instant::now() + POLL;
    }

    /// Takes up a pause or resume the API wrote into the run's state.
    fn follow_state(&mut self, epoch: Instant) {
        match (self.shared.state(), self.paused) {
            (SessionState::Paused, false) => {
                self.paused = true;
                if let Some(since) = self.running_since.take() {
                    self.wall_before += since.elapsed();
                }
                self.last_start = None;
                self.shared.announce(SessionState::Paused);
                if let Some(t) = self.tele.as_mut() {
                    t.state(SessionState::Paused, &self.shared.stats); // telemetry
                }
            }
            (SessionState::Running, true) => {
                self.paused = false;
                self.align(epoch, Instant::now());
                self.shared.announce(SessionState::Running);
                if let Some(t) = self.tele.as_mut() {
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
                    if let Some(s) = self.summary.as_mut() {
                        s.set_final(theta1_final);
                    }
                }
                // The requester may have timed out; the change stands either way.
                let _ = reply.send(r);
            }
        }
    }

    fn step(&mut self) {
        let start = Instant::now();
        let deadline = self.next_deadline;
        let lateness = start.saturating_duration_since(deadline).as_nanos() as u64;
        let period = self
            .last_start
            .map(|l| start.duration_since(l).as_nanos() as u64)
            .unwrap_or(0);
        self.last_start = Some(start);
        self.pending.push((period, lateness));

        // external: the first half now, the second at `deadline + ext.deadline` (see
        // `finish_external`); the shard steps other jobs in between.
        let outcome = match self.external.as_ref() {
            Some(ext) => match self.core.begin_step(&mut *self.plant) {
                Ok(obs) => {
                    ext.publish(&obs);
                    self.waiting = Some((obs.k, deadline, deadline + ext.deadline));
                    return;
                }
                Err(e) => Err(e),
            },
            None => self.core.step(&mut *self.plant),
        };
        self.after_step(outcome, deadline);
    }

    /// external: the second half of a split period, at its deadline inside the period,
    /// with the client's torque for that k if it came in time (else the fallback).
    fn finish_external(&mut self) {
        let Some((k, deadline, _)) = self.waiting.take() else {
            return;
        };
        let u = self.external.as_ref().and_then(|e| e.take(k));
        let outcome = self.core.finish_step(&mut *self.plant, u);
        if let (Some(ext), Ok(out)) = (self.external.as_ref(), outcome.as_ref()) {
            ext.record(out.fallback);
        }
        self.after_step(outcome, deadline);
    }

    /// What follows the control law: the sample's consumers, the end checks, the timing
    /// of the period that started at `deadline`.
    fn after_step(&mut self, outcome: Result<StepOutcome, PlantError>, deadline: Instant) {
        let shared = Arc::clone(&self.shared);
        let stats = &shared.stats;
        stats.steps.fetch_add(1, Ordering::Relaxed);
        match outcome {
            Ok(out) => {
                self.shared.publish(&out.sample);
                if let Some(s) = self.summary.as_mut() {
                    s.push(&out.sample, out.saturated);
                }
                self.batch.push(out.sample);
                if let Some(t) = self.tele.as_mut() {
                    t.push(&out.sample, Instant::now(), stats); // telemetry
                }
                if let Some(fault) = out.fault {
                    self.end(EndReason::Fault(FaultKind::Loop(fault)));
                } else if self.core.k() >= self.total_steps {
                    self.end(EndReason::Finished);
                }
            }
            Err(e) => self.end(EndReason::Fault(FaultKind::Plant(e.to_string()))),
        }

        if !self.pending.is_empty()
            && !stats.try_merge(&mut self.pending)
            && self.pending.len() >= PENDING_MAX
        {
            self.pending.clear();
        }
        let wall = self.wall_before + self.running_since.map(|s| s.elapsed()).unwrap_or_default();
        stats
            .wall_ns
            .store(wall.as_nanos() as u64, Ordering::Relaxed);

        // A step must end within its own period, or it is a miss. A loop that fell behind
        // (the thread was preempted) catches up with back-to-back steps, so simulated time
        // keeps pace with the wall clock; more than MAX_BEHIND periods behind, it gives the
        // lost periods up instead (counted as misses) and resynchronizes.
        let end = Instant::now();
        self.next_deadline = deadline + self.period;
        if end > self.next_deadline {
            stats.misses.fetch_add(1, Ordering::Relaxed);
            let behind =
                end.duration_since(self.next_deadline).as_nanos() / self.period.as_nanos().max(1);
            if behind > MAX_BEHIND {
                stats.misses.fetch_add(behind as u64, Ordering::Relaxed);
                self.next_deadline += self.period * behind as u32;
            }
        }
    }

    fn end(&mut self, reason: EndReason) {
        if self.ended {
            return;
        }
        if let Err(e) = self.plant.apply(0.0) {
            tracing::warn!(run = %self.shared.run_id, error = %e, "zero torque at the end failed");
        }
        if let Some(since) = self.running_since.take() {
            self.wall_before += since.elapsed();
        }
        let state = reason.state();
        let text = reason.text();
        let summary = self.summary.take().map(|mut b| {
            if let (SessionState::Faulted, Some(r)) = (state, text.as_ref()) {
                b.diverged(r.clone());
            }
            b.finish()
        });
        self.queue_batch();
        if let Some(summary) = summary {
            self.backlog.push_back(StoreMsg::RunEnd {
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
        if let Some(mut t) = self.tele.take() {
            t.flush(&self.shared.stats);
        }
    }

    fn queue_batch(&mut self) {
        if !self.batch.is_empty() {
            let samples = std::mem::replace(&mut self.batch, Vec::with_capacity(BATCH));
            self.backlog.push_back(StoreMsg::Samples {
                run_id: self.shared.run_id.clone(),
                samples,
            });
        }
    }

    /// Hands batches to the recorder; `blocking` only at shutdown.
    fn flush(&mut self, blocking: bool) {
        if self.batch.len() >= BATCH {
            self.queue_batch();
        }
        while let Some(msg) = self.backlog.pop_front() {
            if blocking {
                if self.store.send_blocking(msg).is_err() {
                    tracing::error!(run = %self.shared.run_id, "run store closed; samples lost");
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
                    tracing::error!(run = %self.shared.run_id, error = %e, "run store closed; samples lost");
                    self.backlog.clear();
                }
            }
        }
        self.shared
            .stats
            .backlog
            .store(self.backlog.len() as u64, Ordering::Relaxed);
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
    /// Starts `threads` shard threads, with SCHED_FIFO at `rt_priority` unless it is 0.
    pub fn new(
        threads: usize,
        spin_margin: Duration,
        rt_priority: u8,
    ) -> Result<Scheduler, RtError> {
        let mut shards = Vec::new();
        for i in 0..threads.max(1) {
            let (tx, rx) = mpsc::channel();
            let load = Arc::new(AtomicUsize::new(0));
            let l = load.clone();
            let thread = std::thread::Builder::new()
                .name(format!("pendulab-rt-{i}"))
                .spawn(move || {
                    if rt_priority > 0 {
                        match set_realtime(rt_priority) {
                            Ok(()) => tracing::debug!(shard = i, rt_priority, "SCHED_FIFO"),
                            Err(e) => tracing::warn!(shard = i, error = %e, "cannot use SCHED_FIFO; normal scheduling"),
                        }
                    }
                    shard_loop(rx, l, spin_margin)
                })?;
            shards.push(Shard {
                tx,
                load,
                thread: Mutex::new(Some(thread)),
            });
        }
        Ok(Scheduler { shards })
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

/// Puts the calling thread under SCHED_FIFO at `priority` (1..=99). A shard spins at most
/// `spin_margin` per period, so it never holds a core; the kernel's RT throttling is the
/// backstop.
#[cfg(unix)]
fn set_realtime(priority: u8) -> Result<(), String> {
    use thread_priority::{
        set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy,
        ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    };
    let value = ThreadPriorityValue::try_from(priority)?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| format!("{e:?}"))
}

#[cfg(not(unix))]
fn set_realtime(_priority: u8) -> Result<(), String> {
    Err("real-time priority is only supported on unix".into())
}

/// Sleeps until `margin` before `deadline`, then spins to it.
fn sleep_until(deadline: Instant, margin: Duration) {
    let now = Instant::now();
    if deadline > now + margin {
        std::thread::sleep(deadline - now - margin);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

fn shard_loop(inbox: Receiver<ShardMsg>, load: Arc<AtomicUsize>, spin_margin: Duration) {
    let epoch = Instant::now();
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
                    job.align(epoch, Instant::now());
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
                job.end(EndReason::Shutdown);
                job.flush(true);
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
        sleep_until(next, spin_margin);
        jobs.sort_by_key(|j| j.wake_at());
        let now = Instant::now();
        for job in jobs.iter_mut() {
            if job.wake_at() <= now {
                job.tick(epoch);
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
