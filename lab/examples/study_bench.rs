//! `study_bench`: design-study throughput, and what a study costs a real-time session.
//!
//! Part 1, throughput: a study of N points (Table 1 LQG, full `--seconds` maneuvers, seeds
//! 1..N) through the lab's own [`Studies`] service (pool, chunks, SQLite), with 1 worker and
//! with one per core, alternating, `--rounds` times; medians of points/s.
//!
//! Part 2, deadlines: one 1 kHz Table 1 LQG session on the lab's real scheduler and shards
//! (a 1 h maneuver, samples recorded) runs throughout; per round, three phases of the same
//! length: the session alone, the session beside the same study on a low-priority pool
//! (SCHED_BATCH, nice 19: the service's default), and beside it on a normal-priority pool.
//! Misses are counted per phase from the session's own counters (the shard's miss rule).
//! Same run, alternating phases, medians: a ratio against the same-run baseline, not a
//! figure of this host's noise alone.
//!
//! `cargo run --release -p pendulab-lab --example study_bench -- [--points N]
//! [--seconds S] [--rounds R] [--rt-priority P]`

use std::sync::atomic::Ordering::Relaxed;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use pendulab_control::closed_loop::LoopCore;
use pendulab_control::plant::SimPlant;
use pendulab_lab::access::Principal;
use pendulab_lab::run::RunShared;
use pendulab_lab::shard::{self as rt, Job, JobParts, Scheduler};
use pendulab_lab::store::{now_ms, RunKind, Store, StoreMsg};
use pendulab_lab::studies::{Studies, StudyOptions};
use pendulab_protocol::study::{StudyRequest, StudyState};
use pendulab_protocol::RunConfig;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn request(points: u32, seconds: f64) -> StudyRequest {
    let mut base = pendulab_protocol::presets::table1();
    base.maneuver.duration_s = seconds;
    StudyRequest {
        base: Some(base),
        seeds_per_point: points,
        ..StudyRequest::default()
    }
}

/// Runs one study to its end on a fresh service; returns its wall time (s).
fn one_study(store: &Store, opts: &StudyOptions, req: &StudyRequest) -> anyhow::Result<f64> {
    let studies = Studies::open(store.path(), opts)?;
    let t0 = Instant::now();
    let id = studies.create(req.clone(), &Principal::anonymous())?.id;
    let end = studies.wait(&id)?;
    let wall = t0.elapsed().as_secs_f64();
    anyhow::ensure!(
        end.progress.state == StudyState::Done,
        "study ended {:?}",
        end.progress.state
    );
    studies.shutdown();
    Ok(wall)
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter("warn")
        .init();
    let (mut points, mut seconds, mut rounds, mut rt_priority) = (1000u32, 10.0f64, 3usize, 0u8);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--points" => points = val()?.parse()?,
            "--seconds" => seconds = val()?.parse()?,
            "--rounds" => rounds = val()?.parse()?,
            "--rt-priority" => rt_priority = val()?.parse()?,
            other => anyhow::bail!("unknown argument {other}"),
        }
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let dir = std::env::temp_dir().join(format!("pendulab-study-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let store = Store::open(&dir, 16_384)?;
    let req = request(points, seconds);
    println!(
        "# {points} points of {seconds} s Table 1 LQG maneuvers; {cores} cores; {rounds} rounds"
    );

    // Part 1: throughput, 1 worker vs one per core, alternating.
    let (mut one, mut all) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        for (threads, out) in [(1usize, &mut one), (cores, &mut all)] {
            let opts = StudyOptions {
                threads,
                low_priority: true,
                ..StudyOptions::default()
            };
            let wall = one_study(&store, &opts, &req)?;
            out.push(f64::from(points) / wall);
            println!(
                "throughput  threads {threads}  {wall:7.3} s  {:8.1} points/s",
                f64::from(points) / wall
            );
        }
    }
    let (m1, mn) = (median(&mut one), median(&mut all));
    println!(
        "throughput median: 1 thread {m1:.1} points/s; {cores} threads {mn:.1} points/s ({:.2}x, {:.1} points/s per core); {points} points in {:.2} s",
        mn / m1,
        mn / cores as f64,
        f64::from(points) / mn
    );

    // Part 2: a 1 kHz session beside studies.
    let scheduler = Scheduler::new(cores, Duration::from_micros(150), rt_priority)?;
    let mut cfg = RunConfig::default();
    cfg.maneuver.duration_s = 3600.0;
    let run_id = format!("study-bench-{}", now_ms());
    store.send_blocking(StoreMsg::RunStart {
        id: run_id.clone(),
        session_id: None,
        kind: RunKind::RealTime,
        plant: "simulated".into(),
        started_ms: now_ms(),
        config: Box::new(cfg.clone()),
    })?;
    let shared = Arc::new(RunShared::new(run_id, rt::wall_period(&cfg, 1.0)));
    let (_tx, rx) = rt::command_channel();
    let parts = JobParts {
        shared: shared.clone(),
        commands: rx,
        core: LoopCore::new(&cfg)?,
        plant: Box::new(SimPlant::new(&cfg)),
        real_time_factor: 1.0,
        store: store.handle()?,
        catch_up: true,
    };
    scheduler.spawn(Job::new(parts, &cfg, scheduler.clock().now()))?;
    std::thread::sleep(Duration::from_secs(1));
    let counters = || {
        (
            shared.stats.steps.load(Relaxed),
            shared.stats.misses.load(Relaxed),
        )
    };
    println!("# one 1 kHz session on {cores} shard(s) (SCHED_FIFO priority {rt_priority}, 0 = off); misses per phase");
    let mut rates: [Vec<f64>; 3] = Default::default();
    let names = ["alone", "study low prio", "study normal prio"];
    for _ in 0..rounds {
        // The study phases set the length; the alone phase takes the last study's.
        let mut phase_s = 5.0;
        for i in [1, 2, 0] {
            let name = names[i];
            let (s0, m0) = counters();
            let t0 = Instant::now();
            match i {
                0 => std::thread::sleep(Duration::from_secs_f64(phase_s)),
                _ => {
                    let opts = StudyOptions {
                        threads: cores,
                        low_priority: i == 1,
                        ..StudyOptions::default()
                    };
                    phase_s = one_study(&store, &opts, &req)?;
                }
            }
            let (s1, m1) = counters();
            let (steps, misses) = (s1 - s0, m1 - m0);
            let pct = 100.0 * misses as f64 / steps.max(1) as f64;
            rates[i].push(pct);
            println!(
                "{name:18}  {:6.2} s  steps {steps:7}  misses {misses:5}  {pct:6.3} %",
                t0.elapsed().as_secs_f64()
            );
        }
    }
    let med: Vec<f64> = rates.iter_mut().map(|r| median(r)).collect();
    println!(
        "misses median: alone {:.3} %, beside a study at low priority {:.3} %, at normal priority {:.3} %",
        med[0], med[1], med[2]
    );
    shared.request_stop(false);
    scheduler.shutdown();
    store.close();
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
