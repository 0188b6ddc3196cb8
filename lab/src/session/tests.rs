//! The session table's state machine, on a clock the test moves by hand: a run takes a
//! period only when the test advances time, so every count below is exact whatever the
//! machine is doing.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize};
use std::sync::{Condvar, Mutex as StdMutex};
use std::time::Instant;

use pendulab_protocol::access::Role;
use pendulab_protocol::session::CreateSession;
use pendulab_protocol::SessionState;

use super::*;
use crate::clock::Clock;
use crate::device::link::LinkOptions;
use crate::telemetry::StreamBudget;

/// A clock whose sleeps wait for the test: `sleep_until` returns only once the test has
/// moved time to the deadline (or let the clock run free, for teardown and for commands
/// that wait on the loop's answer).
struct HeldClock {
    origin: Instant,
    ns: StdMutex<u64>,
    moved: Condvar,
    free: AtomicBool,
    /// Shard threads blocked in a sleep: a shard sleeps only while it holds a job.
    sleepers: AtomicUsize,
    /// The deadline the last blocked sleep waits for (ns since `origin`).
    waiting_for: AtomicU64,
}

impl HeldClock {
    fn new() -> Arc<Self> {
        Arc::new(Self {
            origin: Instant::now(),
            ns: StdMutex::new(0),
            moved: Condvar::new(),
            free: AtomicBool::new(false),
            sleepers: AtomicUsize::new(0),
            waiting_for: AtomicU64::new(0),
        })
    }

    fn ns(&self) -> u64 {
        *self.ns.lock().unwrap()
    }

    fn advance(&self, d: Duration) {
        *self.ns.lock().unwrap() += d.as_nanos() as u64;
        self.moved.notify_all();
    }

    /// From now on sleeps jump straight to their deadline.
    fn run_free(&self) {
        self.free.store(true, Ordering::SeqCst);
        self.moved.notify_all();
    }
}

impl Clock for HeldClock {
    fn now(&self) -> Instant {
        self.origin + Duration::from_nanos(*self.ns.lock().unwrap())
    }

    fn sleep_until(&self, deadline: Instant, _spin_margin: Duration) {
        let target = deadline.saturating_duration_since(self.origin).as_nanos() as u64;
        let mut ns = self.ns.lock().unwrap();
        if *ns < target {
            self.waiting_for.store(target, Ordering::SeqCst);
            self.sleepers.fetch_add(1, Ordering::SeqCst);
        }
        let blocked = *ns < target;
        while *ns < target {
            if self.free.load(Ordering::SeqCst) {
                *ns = target;
                break;
            }
            ns = self
                .moved
                .wait_timeout(ns, Duration::from_millis(5))
                .unwrap()
                .0;
        }
        if blocked {
            self.sleepers.fetch_sub(1, Ordering::SeqCst);
        }
    }
}

/// One table over its own store and one shard on a held clock.
struct Bench {
    sessions: Sessions,
    store: Arc<Store>,
    scheduler: Arc<Scheduler>,
    clock: Arc<HeldClock>,
    dir: PathBuf,
}

impl Bench {
    fn new(name: &str) -> Self {
        Self::with_limits(name, 8, 2)
    }

    fn with_limits(name: &str, max_sessions: usize, per_owner: usize) -> Self {
        let dir =
            std::env::temp_dir().join(format!("pendulab-session-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Self::open(dir, max_sessions, per_owner)
    }

    fn open(dir: PathBuf, max_sessions: usize, per_owner: usize) -> Self {
        let store = Arc::new(Store::open(&dir, 256).unwrap());
        let clock = HeldClock::new();
        let scheduler = Arc::new(
            Scheduler::with_clock(1, Duration::from_micros(150), 0, clock.clone()).unwrap(),
        );
        let devices = Arc::new(Devices::new(LinkOptions::default()));
        let sessions = Sessions::new(
            store.clone(),
            scheduler.clone(),
            devices,
            max_sessions,
            per_owner,
            10_000_000,
            StreamBudget::new(1 << 20, 16 << 20),
        );
        Self {
            sessions,
            store,
            scheduler,
            clock,
            dir,
        }
    }

    /// Closes the shard and the store, keeping the data directory.
    fn close(self) -> PathBuf {
        self.clock.run_free();
        self.scheduler.shutdown();
        self.store.close();
        self.dir.clone()
    }

    /// Starts session `id` and waits until its shard has taken the run: a run's periods
    /// are counted from the clock's time when the shard takes it.
    async fn start(&self, id: &str, who: &Principal) -> SessionInfo {
        let info = self.sessions.start(id, who).await.unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        while self.clock.sleepers.load(Ordering::SeqCst) == 0 {
            assert!(Instant::now() < deadline, "the shard takes the run");
            std::thread::sleep(Duration::from_millis(1));
        }
        info
    }

    /// Moves the clock on `ms` milliseconds, one at a time, each time waiting (in real
    /// time, bounded) until the shard has done all that time holds and sleeps again, or
    /// the run of `id` has ended.
    fn run_for(&self, id: &str, ms: u64) {
        for _ in 0..ms {
            self.clock.advance(Duration::from_millis(1));
            let deadline = Instant::now() + Duration::from_secs(20);
            loop {
                let now = self.clock.ns();
                let asleep = self.clock.sleepers.load(Ordering::SeqCst) > 0
                    && self.clock.waiting_for.load(Ordering::SeqCst) > now;
                if asleep || self.sessions.get(id).unwrap().state.is_terminal() {
                    break;
                }
                assert!(
                    Instant::now() < deadline,
                    "the shard keeps up with its clock"
                );
                std::thread::sleep(Duration::from_micros(200));
            }
        }
    }

    fn steps(&self, id: &str) -> u64 {
        self.sessions.stats(id).unwrap().steps
    }
}

fn operator(name: &str) -> Principal {
    Principal {
        token_id: None,
        name: name.into(),
        role: Role::Operator,
    }
}

fn long_table1() -> CreateSession {
    let mut m = pendulab_protocol::presets::table1().maneuver;
    m.duration_s = 60.0;
    CreateSession {
        maneuver: Some(m),
        ..CreateSession::default()
    }
}

fn conflict_state(e: LabError) -> SessionState {
    match e {
        LabError::Conflict { state, .. } => state,
        other => panic!("expected a conflict, got {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_run_takes_a_period_only_when_its_clock_moves_and_pauses_exactly() {
    let b = Bench::new("pace");
    let who = Principal::anonymous();
    let id = b.sessions.create(long_table1(), &who).unwrap().id;
    assert_eq!(b.sessions.get(&id).unwrap().state, SessionState::Idle);
    assert_eq!(b.steps(&id), 0);

    let info = b.start(&id, &who).await;
    assert_eq!(info.state, SessionState::Running);
    let run_id = info.run_id.expect("a started session names its run");
    b.run_for(&id, 20);
    assert_eq!(
        b.steps(&id),
        20,
        "one period a millisecond, none ahead of the clock"
    );

    let info = b.sessions.pause_resume(&id, true).unwrap();
    assert_eq!(info.state, SessionState::Paused);
    b.run_for(&id, 50);
    assert_eq!(b.steps(&id), 20, "a paused loop takes no period");
    assert_eq!(
        conflict_state(b.sessions.pause_resume(&id, true).unwrap_err()),
        SessionState::Paused,
        "pausing a paused session is refused"
    );

    assert_eq!(
        b.sessions.pause_resume(&id, false).unwrap().state,
        SessionState::Running
    );
    // The loop takes up the resume at its next look, then one period a millisecond.
    b.run_for(&id, 3);
    let resumed = b.steps(&id);
    assert!((21..=23).contains(&resumed), "{resumed}");
    b.run_for(&id, 10);
    assert_eq!(b.steps(&id), resumed + 10);
    let k = b.sessions.frame(&id).unwrap().k;
    assert_eq!(
        k,
        Some(resumed + 9),
        "the latest frame is the last period's"
    );

    b.clock.run_free();
    let info = b.sessions.stop(&id).await.unwrap();
    assert_eq!(info.state, SessionState::Stopped);
    let steps = b.steps(&id);
    assert!(steps < 60_000, "stopped before its end: {steps}");
    let dir = b.close();

    let store = Store::open(&dir, 4).unwrap();
    let run = store.reader().unwrap().run(&run_id).unwrap().unwrap();
    assert_eq!(run.samples, steps, "every period taken is recorded");
    store.close();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread")]
async fn while_running_only_the_final_reference_may_change_and_a_refusal_changes_nothing() {
    let b = Bench::new("running-changes");
    let who = Principal::anonymous();
    let id = b.sessions.create(long_table1(), &who).unwrap().id;
    let before = b.sessions.config(&id).unwrap();
    b.start(&id, &who).await;
    assert_eq!(
        conflict_state(b.sessions.start(&id, &who).await.unwrap_err()),
        SessionState::Running,
        "a running session does not start twice"
    );

    let mut params = before.params;
    params.m2 *= 1.1;
    let e = b.sessions.put(&id, Part::Params(params)).await.unwrap_err();
    assert_eq!(conflict_state(e), SessionState::Running);
    let e = b
        .sessions
        .patch(&id, br#"{"params":{"m2":0.2}}"#)
        .await
        .unwrap_err();
    assert_eq!(conflict_state(e), SessionState::Running);
    let e = b
        .sessions
        .patch(&id, br#"{"real_time_factor":2.0}"#)
        .await
        .unwrap_err();
    match e {
        LabError::Conflict { detail, .. } => {
            assert!(detail.contains("real_time_factor"), "{detail}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(b.sessions.config(&id).unwrap(), before, "nothing changed");
    assert_eq!(b.sessions.get(&id).unwrap().real_time_factor, 1.0);

    // A new final θ1 reaches the loop, which answers at its next period.
    let patch = b.sessions.patch(
        &id,
        br#"{"maneuver":{"final":[0.2,0,1.5707963267948966,0]}}"#,
    );
    let mover = {
        let clock = b.clock.clone();
        tokio::spawn(async move {
            for _ in 0..2_000 {
                clock.advance(Duration::from_millis(1));
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        })
    };
    let info = patch.await.unwrap();
    mover.abort();
    assert_eq!(info.config.maneuver.final_state[0], 0.2);
    assert_eq!(b.sessions.config(&id).unwrap().maneuver.final_state[0], 0.2);

    // An invalid change is refused with its field, and changes nothing either.
    let e = b
        .sessions
        .patch(
            &id,
            br#"{"maneuver":{"final":[1e9,0,1.5707963267948966,0]}}"#,
        )
        .await
        .unwrap_err();
    match e {
        LabError::Invalid(v) => assert!(
            v.errors
                .iter()
                .any(|f| f.field.starts_with("maneuver.final")),
            "{v:?}"
        ),
        other => panic!("expected a validation error, got {other:?}"),
    }
    assert_eq!(b.sessions.config(&id).unwrap().maneuver.final_state[0], 0.2);

    b.clock.run_free();
    b.sessions.stop(&id).await.unwrap();
    let dir = b.close();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread")]
async fn reset_returns_an_ended_session_to_idle_and_an_idle_one_takes_changes() {
    let b = Bench::new("reset");
    let who = Principal::anonymous();
    let id = b.sessions.create(long_table1(), &who).unwrap().id;
    b.start(&id, &who).await;
    assert_eq!(
        conflict_state(b.sessions.reset(&id).unwrap_err()),
        SessionState::Running,
        "a running session is not reset"
    );
    b.clock.run_free();
    b.sessions.stop(&id).await.unwrap();
    let e = b.sessions.stop(&id).await.unwrap_err();
    assert_eq!(conflict_state(e), SessionState::Stopped);

    // Ended: the configuration may change again, and reset clears the run.
    let mut params = b.sessions.config(&id).unwrap().params;
    params.m2 = 0.25;
    let info = b.sessions.put(&id, Part::Params(params)).await.unwrap();
    assert_eq!(info.config.params.m2, 0.25);
    let info = b.sessions.reset(&id).unwrap();
    assert_eq!(info.state, SessionState::Idle);
    assert_eq!(info.run_id, None);
    assert_eq!(b.steps(&id), 0);
    let dir = b.close();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_finished_run_ends_by_itself_with_exactly_its_periods() {
    let b = Bench::new("finish");
    let who = Principal::anonymous();
    let mut m = pendulab_protocol::presets::table1().maneuver;
    m.duration_s = 0.05;
    let req = CreateSession {
        maneuver: Some(m),
        ..CreateSession::default()
    };
    let id = b.sessions.create(req, &who).unwrap().id;
    b.start(&id, &who).await;
    b.run_for(&id, 49);
    assert_eq!(b.sessions.get(&id).unwrap().state, SessionState::Running);
    b.run_for(&id, 1);
    let deadline = Instant::now() + Duration::from_secs(20);
    while b.sessions.get(&id).unwrap().state != SessionState::Finished {
        assert!(
            Instant::now() < deadline,
            "the run finishes at its last period"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(b.steps(&id), 50);
    assert_eq!(b.sessions.totals().steps, 50);
    let dir = b.close();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread")]
async fn deleting_a_running_session_stops_it_and_keeps_its_run() {
    let b = Bench::new("delete");
    let who = Principal::anonymous();
    let id = b.sessions.create(long_table1(), &who).unwrap().id;
    let run_id = b.start(&id, &who).await.run_id.unwrap();
    b.run_for(&id, 5);
    assert_eq!(b.steps(&id), 5);
    b.clock.run_free();
    b.sessions.delete(&id).await.unwrap();
    assert!(matches!(
        b.sessions.get(&id),
        Err(LabError::NotFound {
            what: "session",
            ..
        })
    ));
    assert!(b.sessions.ids().is_empty());
    assert!(
        b.sessions.totals().steps >= 5,
        "a deleted run's periods still count"
    );
    let dir = b.close();
    let store = Store::open(&dir, 4).unwrap();
    let reader = store.reader().unwrap();
    let run = reader.run(&run_id).unwrap().expect("the run is kept");
    assert!(run.samples >= 5, "{run:?}");
    assert!(reader.sessions().unwrap().is_empty(), "the session is gone");
    store.close();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread")]
async fn creation_limits_hold_and_a_refused_creation_leaves_nothing() {
    let b = Bench::with_limits("limits", 3, 2);
    let alice = operator("alice");
    let a1 = b.sessions.create(long_table1(), &alice).unwrap();
    b.sessions.create(long_table1(), &alice).unwrap();
    match b.sessions.create(long_table1(), &alice).unwrap_err() {
        LabError::Limit(why) => assert!(why.contains("at most 2 per owner"), "{why}"),
        other => panic!("{other:?}"),
    }
    // Admins are not held to the per-owner limit, only to the table's.
    b.sessions
        .create(long_table1(), &Principal::anonymous())
        .unwrap();
    match b
        .sessions
        .create(long_table1(), &operator("bob"))
        .unwrap_err()
    {
        LabError::Limit(why) => assert!(why.contains("at most 3 sessions"), "{why}"),
        other => panic!("{other:?}"),
    }
    assert_eq!(b.sessions.list().unwrap().len(), 3);

    // An observer may not create; an invalid body names its field; neither adds a session.
    let observer = Principal {
        role: Role::Observer,
        ..operator("carol")
    };
    assert!(b.sessions.create(long_table1(), &observer).is_err());
    b.sessions.delete(&a1.id).await.unwrap();
    let mut bad = long_table1();
    bad.real_time_factor = Some(1000.0);
    match b.sessions.create(bad, &alice).unwrap_err() {
        LabError::Invalid(v) => assert!(
            v.errors.iter().any(|f| f.field == "real_time_factor"),
            "{v:?}"
        ),
        other => panic!("{other:?}"),
    }
    assert_eq!(b.sessions.list().unwrap().len(), 2);
    let dir = b.close();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread")]
async fn sessions_come_back_idle_with_their_configuration_after_a_restart() {
    let b = Bench::new("restore");
    let who = operator("alice");
    let id = b.sessions.create(long_table1(), &who).unwrap().id;
    b.sessions
        .patch(&id, br#"{"params":{"m2":0.21},"real_time_factor":0.5}"#)
        .await
        .unwrap();
    b.start(&id, &Principal::anonymous()).await;
    b.run_for(&id, 6);
    assert_eq!(b.steps(&id), 3, "half real time: a period every 2 ms");
    let config = b.sessions.config(&id).unwrap();
    let dir = b.close();

    let b = Bench::open(dir, 8, 2);
    let info = b.sessions.get(&id).unwrap();
    assert_eq!(info.state, SessionState::Idle, "a restored session is idle");
    assert_eq!(info.config, config);
    assert_eq!(info.config.params.m2, 0.21);
    assert_eq!(info.real_time_factor, 0.5);
    assert_eq!(info.owner, "alice");
    let dir = b.close();
    let _ = std::fs::remove_dir_all(&dir);
}
