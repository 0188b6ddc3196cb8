//! `rt_bench`: how many concurrent 1 kHz simulated sessions this machine holds.
//!
//! Drives the lab's real scheduler, jobs, plants and recorder (a scratch SQLite store),
//! without HTTP. For each session count N it runs N Table 1 LQG sessions for a few
//! seconds and reports steps, missed deadlines, and period/lateness p50/p99/max over all
//! sessions. Before each point it runs a baseline in the same conditions: one thread that
//! only paces itself at 1 kHz (sleep to 150 µs before each deadline, then spin) with no
//! work, counted with the same miss rule, so the machine's own stalls are measured beside
//! the scheduler's. It needs only the lab (no HTTP, no zenoh), so it builds quickly. Run it
//! in release: `cargo run --release -p pendulab-lab --example rt_bench -- [--seconds S]
//! [--threads N] [--rt-priority P] 1 50 100 150`.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use pendulab_control::closed_loop::LoopCore;
use pendulab_control::plant::SimPlant;
use pendulab_lab::run::RunShared;
use pendulab_lab::shard::{self as rt, Job, JobParts, Scheduler};
use pendulab_lab::stats::Timing;
use pendulab_lab::store::{now_ms, RunKind, Store, StoreMsg};
use pendulab_protocol::RunConfig;

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter("warn")
        .init();
    let mut counts: Vec<usize> = Vec::new();
    let mut seconds = 5.0_f64;
    let mut threads = 0usize;
    let mut rt_priority = 0u8;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seconds" => seconds = args.next().context("--seconds N")?.parse()?,
            "--threads" => threads = args.next().context("--threads N")?.parse()?,
            "--rt-priority" => rt_priority = args.next().context("--rt-priority N")?.parse()?,
            n => counts.push(
                n.parse()
                    .with_context(|| format!("not a session count: {n}"))?,
            ),
        }
    }
    if counts.is_empty() {
        counts = vec![1, 50, 100];
    }
    let threads = if threads == 0 {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    } else {
        threads
    };
    let dir = std::env::temp_dir().join(format!("pendulab-rt-bench-{}", std::process::id()));
    let store = Store::open(&dir, 16_384)?;
    println!("# {threads} shard threads (SCHED_FIFO priority {rt_priority}, 0 = off), {seconds} s per point, Ts = 1 ms, Table 1 LQG, samples recorded to SQLite");
    println!("sessions  steps      misses  miss%    period_p50_us  period_p99_us  period_max_us  late_p50_us  late_p99_us");
    for n in counts {
        let (b_steps, b_misses) = baseline(seconds, rt_priority);
        println!(
            "baseline  {b_steps:9}  {b_misses:6}  {:6.3}   (an empty 1 kHz pacing loop, same run)",
            100.0 * b_misses as f64 / b_steps.max(1) as f64
        );
        let scheduler = Scheduler::new(threads, Duration::from_micros(150), rt_priority)?;
        let mut cfg = RunConfig::default();
        cfg.maneuver.duration_s = seconds + 5.0;
        let mut runs = Vec::new();
        for i in 0..n {
            let mut c = cfg.clone();
            c.sensor.seed = i as u64 + 1;
            let run_id = format!("bench-{n}-{i}-{}", now_ms());
            store.send_blocking(StoreMsg::RunStart {
                id: run_id.clone(),
                session_id: None,
                kind: RunKind::RealTime,
                plant: "simulated".into(),
                started_ms: now_ms(),
                config: Box::new(c.clone()),
            })?;
            let shared = Arc::new(RunShared::new(run_id, rt::wall_period(&c, 1.0)));
            let (tx, rx) = rt::command_channel();
            let core = LoopCore::new(&c)?;
            let parts = JobParts {
                shared: shared.clone(),
                commands: rx,
                core,
                plant: Box::new(SimPlant::new(&c)),
                real_time_factor: 1.0,
                store: store.handle()?,
                catch_up: true,
            };
            let job = Job::new(parts, &c, scheduler.clock().now());
            scheduler.spawn(job)?;
            runs.push((shared, tx));
        }
        let t0 = Instant::now();
        std::thread::sleep(Duration::from_secs_f64(seconds));
        let elapsed = t0.elapsed().as_secs_f64();
        let mut timing = Timing::default();
        let (mut steps, mut misses) = (0u64, 0u64);
        for (shared, _) in &runs {
            let t = shared.stats.timing();
            timing.period.merge(&t.period);
            timing.lateness.merge(&t.lateness);
            steps += shared
                .stats
                .steps
                .load(std::sync::atomic::Ordering::Relaxed);
            misses += shared
                .stats
                .misses
                .load(std::sync::atomic::Ordering::Relaxed);
        }
        for (shared, _) in &runs {
            shared.request_stop(false);
        }
        scheduler.shutdown();
        let p = timing.period.percentiles();
        let l = timing.lateness.percentiles();
        let expected = n as f64 * elapsed * 1000.0;
        println!(
            "{n:8}  {steps:9}  {misses:6}  {:6.3}  {:13.1}  {:13.1}  {:13.1}  {:11.1}  {:11.1}   (expected ~{expected:.0} steps)",
            100.0 * misses as f64 / steps.max(1) as f64,
            p.p50,
            p.p99,
            p.max,
            l.p50,
            l.p99,
        );
    }
    store.close();
    // Scratch data only.
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// Paces an empty loop at 1 kHz for `seconds` like a shard does (sleep until 150 µs before
/// the deadline, then spin) and counts the periods it overran by the shard's rule: a step
/// that ends after its own period is a miss, and a loop that fell behind catches up.
fn baseline(seconds: f64, rt_priority: u8) -> (u64, u64) {
    let handle = std::thread::spawn(move || {
        if rt_priority > 0 {
            use thread_priority::{
                set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy,
                ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
            };
            if let Ok(v) = ThreadPriorityValue::try_from(rt_priority) {
                // Without the capability the baseline runs at normal priority, like the shards.
                let _ = set_thread_priority_and_policy(
                    thread_native_id(),
                    ThreadPriority::Crossplatform(v),
                    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
                );
            }
        }
        let period = Duration::from_millis(1);
        let margin = Duration::from_micros(150);
        let start = Instant::now();
        let end = start + Duration::from_secs_f64(seconds);
        let mut deadline = start + period;
        let (mut steps, mut misses) = (0u64, 0u64);
        while deadline < end {
            let now = Instant::now();
            if deadline > now + margin {
                std::thread::sleep(deadline - now - margin);
            }
            while Instant::now() < deadline {
                std::hint::spin_loop();
            }
            steps += 1;
            deadline += period;
            if Instant::now() > deadline {
                misses += 1;
            }
        }
        (steps, misses)
    });
    handle.join().unwrap_or((0, 0))
}
