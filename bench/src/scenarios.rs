//! The scenarios that drive a real server: `sessions`, `latency`, `fanout`, `api`, `soak`.
//! Each starts a fresh `pendulab-server` per run, measures, stops it, and adds its figures
//! (median, min, max over the runs) and detail to the [`Report`].

use std::path::PathBuf;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

use crate::client::{ApiReport, ChildClient, ClientReport};
use crate::host;
use crate::pace::{empty_loop, Baseline};
use crate::report::{Figure, Report, Runs};
use crate::server::Server;

/// Extra percentage points of misses a loaded server may show over the empty loop.
pub const MISS_GOAL_PP: f64 = 0.05;

/// The server's default `--max-sessions`.
const DEFAULT_MAX_SESSIONS: usize = 256;

/// What every scenario needs.
#[derive(Debug, Clone)]
pub struct Ctx {
    /// The `pendulab-server` binary.
    pub server_bin: PathBuf,
    /// Flags passed to every server (e.g. `--rt-threads 1`).
    pub server_args: Vec<String>,
    /// Runs per figure.
    pub runs: usize,
    /// Measurement window of one run (s).
    pub seconds: f64,
    /// The empty loop's spin margin (the server's default is 150 µs).
    pub spin_margin: Duration,
}

impl Ctx {
    fn server(&self, report: &mut Report) -> anyhow::Result<Server> {
        self.server_for(0, report)
    }

    /// A server that admits `sessions` sessions (its default cap is 256), unless
    /// `--server-arg` sets the cap itself.
    fn server_for(&self, sessions: usize, report: &mut Report) -> anyhow::Result<Server> {
        let mut args = self.server_args.clone();
        if sessions > DEFAULT_MAX_SESSIONS && !args.iter().any(|a| a.starts_with("--max-sessions"))
        {
            args.push(format!("--max-sessions={sessions}"));
        }
        let s = Server::start(&self.server_bin, &args)?;
        report.machine.server_rt = s.rt.clone();
        Ok(s)
    }

    fn baseline(&self, server: &Server, report: &mut Report) -> Baseline {
        let steal = host::Steal::start();
        let mut b = empty_loop(
            self.seconds,
            server.fifo_priority(),
            self.spin_margin,
            &server.shard_cpus(),
        );
        b.steal_ms = steal.total_ms();
        report.machine.fifo_granted = Some(report.machine.fifo_granted.unwrap_or(false) | b.fifo);
        b
    }
}

/// One session's counters at one moment.
#[derive(Debug, Clone, Copy, Default)]
struct Snap {
    steps: u64,
    misses: u64,
}

fn snap(v: &Value) -> Snap {
    Snap {
        steps: v["steps"].as_u64().unwrap_or(0),
        misses: v["deadline_misses"].as_u64().unwrap_or(0),
    }
}

/// Misses and steps of `ids` over a window of `seconds`, with the server's CPU time over
/// it, and the sessions' last stats documents.
struct Window {
    steps: u64,
    misses: u64,
    last: Vec<Value>,
    /// The server's CPU (by thread) and the host's steal over the window.
    cpu: CpuSpent,
}

fn window(server: &Server, ids: &[String], seconds: f64) -> anyhow::Result<Window> {
    let before: Vec<Snap> = ids
        .iter()
        .map(|id| server.stats(id).map(|v| snap(&v)))
        .collect::<anyhow::Result<_>>()?;
    let watch = CpuWatch::start(server, &[]);
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let cpu = watch.stop(server, &[]);
    let last: Vec<Value> = ids
        .iter()
        .map(|id| server.stats(id))
        .collect::<anyhow::Result<_>>()?;
    let (mut steps, mut misses) = (0, 0);
    for (b, a) in before.iter().zip(&last) {
        let a = snap(a);
        steps += a.steps.saturating_sub(b.steps);
        misses += a.misses.saturating_sub(b.misses);
    }
    Ok(Window {
        steps,
        misses,
        last,
        cpu,
    })
}

/// Each thread's CPU between two [`Server::cpu_by_thread`] readings, in % of one core,
/// summed by name. A thread is compared with itself (by id): one that ended between the
/// readings drops out (its last slice uncounted) instead of taking its whole past CPU
/// time off its pool's figure, as a sum by name did (a blocking-pool thread that exits).
fn thread_pct(before: &ThreadCpu, after: &ThreadCpu, elapsed_s: f64) -> Value {
    let mut by_name = std::collections::BTreeMap::<String, f64>::new();
    for (tid, (name, c)) in after {
        let was = before.get(tid).map_or(0.0, |(_, c)| *c);
        *by_name.entry(name.clone()).or_insert(0.0) += c - was;
    }
    let by_thread: serde_json::Map<String, Value> = by_name
        .into_iter()
        .map(|(name, s)| {
            let pct = 100.0 * s / elapsed_s;
            (name, json!((pct * 10.0).round() / 10.0))
        })
        .collect();
    Value::Object(by_thread)
}

/// [`Server::cpu_by_thread`]: each thread's name and CPU seconds, by thread id.
type ThreadCpu = std::collections::BTreeMap<u32, (String, f64)>;

/// Where the machine's CPU went over one stretch of a run: the server (by thread), the
/// client processes, the whole guest, and what the host stole.
struct CpuWatch {
    t0: Instant,
    server0: f64,
    threads0: ThreadCpu,
    clients0: Vec<f64>,
    host: host::Steal,
}

/// [`CpuWatch`]'s reading, in % of one core (ms for the steal).
struct CpuSpent {
    elapsed_s: f64,
    server_pct: f64,
    by_thread: Value,
    clients_pct: Vec<f64>,
    guest_busy_pct: f64,
    steal_ms: f64,
}

impl CpuWatch {
    fn start(server: &Server, clients: &[&ChildClient]) -> CpuWatch {
        CpuWatch {
            t0: Instant::now(),
            server0: server.cpu_s(),
            threads0: server.cpu_by_thread(),
            clients0: clients.iter().map(|c| c.cpu_s()).collect(),
            host: host::Steal::start(),
        }
    }

    fn stop(&self, server: &Server, clients: &[&ChildClient]) -> CpuSpent {
        let elapsed = self.t0.elapsed().as_secs_f64().max(1e-9);
        let pct = |s: f64| 100.0 * s / elapsed;
        CpuSpent {
            elapsed_s: elapsed,
            server_pct: pct(server.cpu_s() - self.server0),
            by_thread: thread_pct(&self.threads0, &server.cpu_by_thread(), elapsed),
            clients_pct: clients
                .iter()
                .zip(&self.clients0)
                .map(|(c, c0)| pct(c.cpu_s() - c0))
                .collect(),
            guest_busy_pct: self.host.busy_ms() / (10.0 * elapsed),
            steal_ms: self.host.total_ms(),
        }
    }
}

fn pct(misses: u64, steps: u64) -> f64 {
    100.0 * misses as f64 / steps.max(1) as f64
}

/// The worst session's period percentile `q` (`p50`, `p99`, `max`) over `stats`.
fn worst(stats: &[Value], q: &str) -> f64 {
    stats
        .iter()
        .filter_map(|s| s["period_us"][q].as_f64())
        .fold(0.0, f64::max)
}

/// Creates and starts `n` sessions lasting `duration_s`; returns their ids.
fn start_sessions(server: &Server, n: usize, duration_s: f64) -> anyhow::Result<Vec<String>> {
    let ids: Vec<String> = (0..n)
        .map(|i| server.create_session(duration_s, i as u64 + 1))
        .collect::<anyhow::Result<_>>()?;
    for id in &ids {
        server.start_session(id)?;
    }
    Ok(ids)
}

/// One `sessions N` run: the empty loop on the idle server, then N sessions.
fn sessions_run(
    ctx: &Ctx,
    n: usize,
    runs: &mut Runs,
    report: &mut Report,
) -> anyhow::Result<Value> {
    let server = ctx.server_for(n, report)?;
    let idle0 = server.cpu_s();
    let t0 = Instant::now();
    let base = ctx.baseline(&server, report);
    let idle_cpu_pct = 100.0 * (server.cpu_s() - idle0) / t0.elapsed().as_secs_f64();
    let duration = ctx.seconds + 15.0 + 0.05 * n as f64;
    let ids = start_sessions(&server, n, duration)?;
    // Warm-up: every session has started and the recorder has its first batches.
    std::thread::sleep(Duration::from_secs(1));
    let w = window(&server, &ids, ctx.seconds)?;
    for id in &ids {
        server.stop_session(id);
    }
    let cpu_pct = w.cpu.server_pct;
    let miss = pct(w.misses, w.steps);
    runs.push("miss_pct", "%", miss);
    runs.push("baseline_miss_pct", "%", base.miss_pct());
    runs.push("excess_pp", "pp", miss - base.miss_pct());
    runs.push("host_steal_ms", "ms", w.cpu.steal_ms);
    runs.push("baseline_host_steal_ms", "ms", base.steal_ms);
    runs.push("period_p50_us", "µs", worst(&w.last, "p50"));
    runs.push("period_p99_us", "µs", worst(&w.last, "p99"));
    runs.push("period_max_us", "µs", worst(&w.last, "max"));
    runs.push("baseline_period_p99_us", "µs", base.period_us.p99);
    runs.push("baseline_period_max_us", "µs", base.period_us.max);
    runs.push("steps_per_s", "1/s", w.steps as f64 / w.cpu.elapsed_s);
    runs.push("server_cpu_pct", "%", cpu_pct);
    runs.push(
        "cpu_per_session_pct",
        "%",
        (cpu_pct - idle_cpu_pct).max(0.0) / n.max(1) as f64,
    );
    let backlog = w
        .last
        .iter()
        .filter_map(|s| s["recorder_backlog"].as_u64())
        .max()
        .unwrap_or(0);
    let log = server.log();
    server.stop();
    Ok(json!({
        "n": n,
        "steps": w.steps,
        "misses": w.misses,
        "baseline": base,
        "idle_cpu_pct": idle_cpu_pct,
        "cpu_by_thread_pct": w.cpu.by_thread,
        "max_recorder_backlog": backlog,
        "server_warnings": log.lines().filter(|l| l.contains("WARN") || l.contains("ERROR")).take(5).collect::<Vec<_>>(),
    }))
}

/// `sessions N`: N concurrent 1 kHz sessions (recording) beside the empty loop.
pub fn sessions(ctx: &Ctx, n: usize, report: &mut Report) -> anyhow::Result<bool> {
    let mut runs = Runs::default();
    let mut detail = Vec::new();
    for _ in 0..ctx.runs {
        detail.push(sessions_run(ctx, n, &mut runs, report)?);
    }
    let scenario = format!("sessions N={n}");
    let ok = runs.median_of("excess_pp") <= MISS_GOAL_PP;
    for f in runs.figures(&scenario) {
        let f = if f.metric == "excess_pp" {
            f.goal(format!("misses ≤ baseline + {MISS_GOAL_PP} pp"), ok)
        } else {
            f
        };
        report.figures.push(f);
    }
    report.detail.insert(scenario, Value::Array(detail));
    Ok(ok)
}

/// `sessions --search`: the largest N whose misses stay within the goal: doubling from
/// `from` until a point fails (or `max`), then bisecting to `step` sessions. A point whose
/// runs fall on both sides of the goal is measured again, judged on all its runs.
pub fn search(
    ctx: &Ctx,
    from: usize,
    max: usize,
    step: usize,
    report: &mut Report,
) -> anyhow::Result<usize> {
    let mut tried = Vec::new();
    let mut probe = |n: usize, report: &mut Report| -> anyhow::Result<bool> {
        let mut runs = Vec::new();
        let mut sets = 0;
        // One host stall is the goal's size, so a point whose runs straddle the goal is
        // measured once more and judged on the median of both sets (either way: a lucky
        // pass is re-measured as much as an unlucky failure).
        while sets < 2 {
            let mut sub = Report::new();
            sub.machine = report.machine.clone();
            sessions(ctx, n, &mut sub)?;
            report.machine = sub.machine;
            runs.extend(
                sub.figures
                    .iter()
                    .filter(|f| f.metric == "excess_pp")
                    .flat_map(|f| f.runs.iter().copied()),
            );
            sets += 1;
            if !straddles(&runs, MISS_GOAL_PP) {
                break;
            }
        }
        let excess = crate::report::median(&runs);
        let ok = excess <= MISS_GOAL_PP;
        eprintln!(
            "search: N={n} excess {excess:+.3} pp over {} runs → {}",
            runs.len(),
            if ok { "ok" } else { "over" }
        );
        tried.push(json!({"n": n, "excess_pp": excess, "runs": runs, "ok": ok}));
        Ok(ok)
    };
    let (mut good, mut bad) = (0usize, None::<usize>);
    let mut n = from.max(1);
    while n <= max {
        if probe(n, report)? {
            good = n;
            n *= 2;
        } else {
            bad = Some(n);
            break;
        }
    }
    if let Some(mut hi) = bad {
        let mut lo = good;
        while hi - lo > step.max(1) {
            let mid = (lo + hi) / 2;
            if probe(mid, report)? {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        good = lo;
    }
    report.figures.push(
        Figure::new(
            "sessions --search",
            "largest_n",
            "sessions",
            vec![good as f64],
        )
        .goal(
            format!("misses ≤ baseline + {MISS_GOAL_PP} pp; ≥ 100"),
            good >= 100,
        ),
    );
    report
        .detail
        .insert("sessions --search".into(), Value::Array(tried));
    Ok(good)
}

/// Whether some of `runs` are within `goal` and some over it.
fn straddles(runs: &[f64], goal: f64) -> bool {
    runs.iter().any(|&r| r <= goal) && runs.iter().any(|&r| r > goal)
}

fn ws_url(server: &Server, id: &str, query: &str) -> String {
    format!(
        "{}/api/v1/sessions/{id}/stream?{query}",
        server.base.replacen("http://", "ws://", 1)
    )
}

fn ws_child(
    server: &Server,
    urls: &[String],
    per_url: usize,
    seconds: f64,
) -> anyhow::Result<ChildClient> {
    let mut args = vec![
        "ws".to_string(),
        "--token".into(),
        server.token.clone(),
        "--clients".into(),
        per_url.to_string(),
        "--seconds".into(),
        seconds.to_string(),
    ];
    for u in urls {
        args.push("--url".into());
        args.push(u.clone());
    }
    ChildClient::spawn(&args)
}

fn zenoh_child(server: &Server, id: &str, n: usize, seconds: f64) -> anyhow::Result<ChildClient> {
    ChildClient::spawn(&[
        "zenoh".into(),
        "--endpoint".into(),
        server.zenoh.clone(),
        "--node".into(),
        server.node.clone(),
        "--session".into(),
        id.into(),
        "--clients".into(),
        n.to_string(),
        "--seconds".into(),
        seconds.to_string(),
    ])
}

/// Waits for session `id`'s run to end (bounded) and returns its final stats.
fn wait_ended(server: &Server, id: &str, timeout: Duration) -> anyhow::Result<Value> {
    let deadline = Instant::now() + timeout;
    loop {
        let s = server.get(&format!("/api/v1/sessions/{id}"))?;
        let state = s["state"].as_str().unwrap_or("");
        if !matches!(state, "running" | "paused" | "idle") || Instant::now() > deadline {
            return server.stats(id);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `latency`: step → WebSocket client and step → zenoh subscriber, each in its own
/// process, over one 1 kHz session with one client each (WebSocket at 1000 batches/s).
pub fn latency(ctx: &Ctx, report: &mut Report) -> anyhow::Result<()> {
    let mut runs = Runs::default();
    let mut detail = Vec::new();
    for _ in 0..ctx.runs {
        let server = ctx.server(report)?;
        let id = server.create_session(ctx.seconds, 1)?;
        let url = ws_url(
            &server,
            &id,
            "batch_hz=1000&decimation=1&fields=k,ns&queue=1024",
        );
        let limit = ctx.seconds + 30.0;
        let ws = ws_child(&server, &[url], 1, limit)?;
        let z = zenoh_child(&server, &id, 1, limit)?;
        // The zenoh subscription reaches the server a moment after it is declared.
        std::thread::sleep(Duration::from_millis(500));
        server.start_session(&id)?;
        let stats = wait_ended(&server, &id, Duration::from_secs_f64(limit))?;
        let ws: ClientReport = ws.finish()?;
        let z: ClientReport = z.finish()?;
        for (name, r) in [("ws", &ws), ("zenoh", &z)] {
            runs.push(&format!("{name}_p50_us"), "µs", r.latency_us.p50);
            runs.push(&format!("{name}_p99_us"), "µs", r.latency_us.p99);
            runs.push(&format!("{name}_max_us"), "µs", r.latency_us.max);
            let complete = r.clients.iter().all(|c| c.complete()) && !r.clients.is_empty();
            runs.push(
                &format!("{name}_complete"),
                "bool",
                f64::from(u8::from(complete)),
            );
        }
        detail.push(json!({"ws": ws, "zenoh": z, "steps": stats["steps"], "misses": stats["deadline_misses"]}));
        server.stop();
    }
    for f in runs.figures("latency") {
        let f = if f.metric.ends_with("_p99_us") {
            let ok = f.median < 2_000.0;
            f.goal("p99 < 2 ms", ok)
        } else {
            f
        };
        report.figures.push(f);
    }
    report.detail.insert("latency".into(), Value::Array(detail));
    Ok(())
}

/// `fanout N`: one session with no clients, then one with N WebSocket clients (one
/// process) and N zenoh subscribers (another), on the same server.
pub fn fanout(ctx: &Ctx, n: usize, report: &mut Report) -> anyhow::Result<()> {
    let mut runs = Runs::default();
    let mut detail = Vec::new();
    for _ in 0..ctx.runs {
        let server = ctx.server(report)?;
        let base = ctx.baseline(&server, report);
        let quiet_id = server.create_session(ctx.seconds, 1)?;
        let watch = CpuWatch::start(&server, &[]);
        server.start_session(&quiet_id)?;
        let quiet = wait_ended(
            &server,
            &quiet_id,
            Duration::from_secs_f64(ctx.seconds + 30.0),
        )?;
        let quiet_cpu = watch.stop(&server, &[]);
        let id = server.create_session(ctx.seconds, 2)?;
        let limit = ctx.seconds + 60.0;
        let url = ws_url(
            &server,
            &id,
            "batch_hz=50&decimation=1&fields=k,ns,x,u&queue=256",
        );
        let ws = ws_child(&server, &[url], n, limit)?;
        let z = zenoh_child(&server, &id, n, limit)?;
        std::thread::sleep(Duration::from_millis(1_000));
        let watch = CpuWatch::start(&server, &[&ws, &z]);
        server.start_session(&id)?;
        let loaded = wait_ended(&server, &id, Duration::from_secs_f64(limit))?;
        let loaded_cpu = watch.stop(&server, &[&ws, &z]);
        let ws: ClientReport = ws.finish()?;
        let z: ClientReport = z.finish()?;
        let steps = loaded["steps"].as_u64().unwrap_or(0);
        let q = snap(&quiet);
        let l = snap(&loaded);
        runs.push("quiet_miss_pct", "%", pct(q.misses, q.steps));
        runs.push("loaded_miss_pct", "%", pct(l.misses, l.steps));
        runs.push("baseline_miss_pct", "%", base.miss_pct());
        runs.push("miss_ratio", "×", l.misses as f64 / q.misses.max(1) as f64);
        runs.push("quiet_host_steal_ms", "ms", quiet_cpu.steal_ms);
        runs.push("loaded_host_steal_ms", "ms", loaded_cpu.steal_ms);
        runs.push("quiet_server_cpu_pct", "%", quiet_cpu.server_pct);
        runs.push("loaded_server_cpu_pct", "%", loaded_cpu.server_pct);
        runs.push("loaded_ws_clients_cpu_pct", "%", loaded_cpu.clients_pct[0]);
        runs.push(
            "loaded_zenoh_clients_cpu_pct",
            "%",
            loaded_cpu.clients_pct[1],
        );
        runs.push("quiet_guest_busy_pct", "%", quiet_cpu.guest_busy_pct);
        runs.push("loaded_guest_busy_pct", "%", loaded_cpu.guest_busy_pct);
        // The ratio is noise below a few tens of misses: the difference says the same
        // in percentage points.
        runs.push(
            "excess_pp",
            "pp",
            pct(l.misses, l.steps) - pct(q.misses, q.steps),
        );
        for (name, r) in [("ws", &ws), ("zenoh", &z)] {
            let complete = r
                .clients
                .iter()
                .filter(|c| c.complete() && c.samples == steps)
                .count();
            runs.push(
                &format!("{name}_clients_complete"),
                "clients",
                complete as f64,
            );
            runs.push(&format!("{name}_p99_us"), "µs", r.latency_us.p99);
        }
        detail.push(json!({
            "steps": steps,
            "quiet": {"steps": q.steps, "misses": q.misses},
            "loaded": {"steps": l.steps, "misses": l.misses},
            "ws_errors": ws.errors, "zenoh_errors": z.errors,
            "ws_dropped": ws.clients.iter().map(|c| c.dropped).sum::<u64>(),
            "zenoh_gaps": z.clients.iter().map(|c| c.gaps).sum::<u64>(),
            "shard_cpus": server.shard_cpus(),
            "client_cpus": crate::client::client_cpus(),
            "quiet_cpu_by_thread_pct": quiet_cpu.by_thread,
            "loaded_cpu_by_thread_pct": loaded_cpu.by_thread,
        }));
        server.stop();
    }
    let scenario = format!("fanout N={n}");
    for f in runs.figures(&scenario) {
        let f = match f.metric.as_str() {
            "miss_ratio" => {
                let ok = f.median <= 1.2;
                f.goal("≤ 1.2× the no-client run", ok)
            }
            m if m.ends_with("_clients_complete") => {
                let ok = f.min >= n as f64;
                f.goal(format!("all {n} got every sample"), ok)
            }
            _ => f,
        };
        report.figures.push(f);
    }
    report.detail.insert(scenario, Value::Array(detail));
    Ok(())
}

fn api_child(
    server: &Server,
    what: &str,
    threads: usize,
    rate: f64,
    seconds: f64,
    max: u64,
) -> anyhow::Result<ChildClient> {
    ChildClient::spawn(&[
        "api".into(),
        "--base".into(),
        server.base.clone(),
        "--token".into(),
        server.token.clone(),
        "--what".into(),
        what.into(),
        "--threads".into(),
        threads.to_string(),
        "--rate".into(),
        rate.to_string(),
        "--seconds".into(),
        seconds.to_string(),
        "--max".into(),
        max.to_string(),
    ])
}

/// Quiet and burst windows of the `api` scenario, alternated: the host's stalls come in
/// clumps of seconds, so one quiet window then one burst window compares two moments,
/// not two loads.
pub const API_SLICES: usize = 5;

/// `api`: REST throughput and latency from another process, and what a burst of
/// `burst_rate` requests per second does to 20 running sessions: [`API_SLICES`] quiet
/// windows alternated with as many burst windows (`seconds` of each in all), the burst's
/// misses against the quiet windows' in the same run.
pub fn api(ctx: &Ctx, burst_rate: f64, report: &mut Report) -> anyhow::Result<()> {
    let mut runs = Runs::default();
    let mut detail = Vec::new();
    let slice = ctx.seconds / API_SLICES as f64;
    for _ in 0..ctx.runs {
        let server = ctx.server(report)?;
        let base = ctx.baseline(&server, report);
        let ids = start_sessions(&server, 20, 2.0 * ctx.seconds + 20.0 + API_SLICES as f64)?;
        std::thread::sleep(Duration::from_secs(1));
        let (mut quiet, mut loaded) = ((0u64, 0u64), (0u64, 0u64));
        let (mut quiet_steal, mut burst_steal) = (0.0, 0.0);
        let mut bursts = Vec::new();
        let mut quiet_cpu = Value::Null;
        let mut burst_cpu = Value::Null;
        for _ in 0..API_SLICES {
            let q = window(&server, &ids, slice)?;
            quiet = (quiet.0 + q.steps, quiet.1 + q.misses);
            quiet_steal += q.cpu.steal_ms;
            quiet_cpu = q.cpu.by_thread;
            // The child runs a little longer than the window on both sides, so the window
            // sees only burst.
            let lead = 0.1;
            let max = (burst_rate * (slice + 2.0 * lead)) as u64;
            let child = api_child(
                &server,
                "GET:/api/v1/sessions",
                8,
                burst_rate,
                slice + 2.0 * lead,
                max,
            )?;
            std::thread::sleep(Duration::from_secs_f64(lead));
            let l = window(&server, &ids, slice)?;
            loaded = (loaded.0 + l.steps, loaded.1 + l.misses);
            burst_steal += l.cpu.steal_ms;
            burst_cpu = l.cpu.by_thread;
            bursts.push(child.finish::<ApiReport>()?);
        }
        let burst = ApiReport {
            requests: bursts.iter().map(|b| b.requests).sum(),
            errors: bursts.iter().map(|b| b.errors).sum(),
            seconds: bursts.iter().map(|b| b.seconds).sum(),
            latency_us: crate::pace::Pct {
                p50: crate::report::median(
                    &bursts.iter().map(|b| b.latency_us.p50).collect::<Vec<_>>(),
                ),
                p99: bursts.iter().map(|b| b.latency_us.p99).fold(0.0, f64::max),
                max: bursts.iter().map(|b| b.latency_us.max).fold(0.0, f64::max),
                n: bursts.iter().map(|b| b.latency_us.n).sum(),
            },
        };
        for id in &ids {
            server.stop_session(id);
        }
        // Throughput with the sessions stopped: reads as fast as answers come, then
        // creations (each followed by its DELETE, untimed).
        let reads: ApiReport =
            api_child(&server, "GET:/api/v1/sessions", 4, 0.0, 3.0, 200_000)?.finish()?;
        let creates: ApiReport = api_child(&server, "create", 2, 0.0, 3.0, 5_000)?.finish()?;
        let bq = pct(quiet.1, quiet.0);
        let bl = pct(loaded.1, loaded.0);
        runs.push("baseline_miss_pct", "%", base.miss_pct());
        runs.push("quiet_miss_pct", "%", bq);
        runs.push("burst_miss_pct", "%", bl);
        runs.push("burst_excess_pp", "pp", bl - bq);
        runs.push("burst_over_empty_loop_pp", "pp", bl - base.miss_pct());
        runs.push("quiet_host_steal_ms", "ms", quiet_steal);
        runs.push("burst_host_steal_ms", "ms", burst_steal);
        runs.push(
            "burst_req_per_s",
            "1/s",
            burst.requests as f64 / burst.seconds.max(1e-9),
        );
        runs.push("burst_p99_us", "µs", burst.latency_us.p99);
        runs.push(
            "reads_per_s",
            "1/s",
            reads.requests as f64 / reads.seconds.max(1e-9),
        );
        runs.push("read_p50_us", "µs", reads.latency_us.p50);
        runs.push("read_p99_us", "µs", reads.latency_us.p99);
        runs.push(
            "creates_per_s",
            "1/s",
            creates.requests as f64 / creates.seconds.max(1e-9),
        );
        runs.push("create_p50_us", "µs", creates.latency_us.p50);
        runs.push("create_p99_us", "µs", creates.latency_us.p99);
        detail.push(json!({
            "burst": burst, "reads": reads, "creates": creates,
            "quiet": {"steps": quiet.0, "misses": quiet.1},
            "loaded": {"steps": loaded.0, "misses": loaded.1},
            "slices": API_SLICES,
            "quiet_cpu_by_thread_pct": quiet_cpu,
            "burst_cpu_by_thread_pct": burst_cpu,
        }));
        server.stop();
    }
    for f in runs.figures("api") {
        let f = if f.metric == "burst_excess_pp" {
            let ok = f.median <= MISS_GOAL_PP;
            f.goal(format!("misses ≤ quiet windows + {MISS_GOAL_PP} pp"), ok)
        } else {
            f
        };
        report.figures.push(f);
    }
    report.detail.insert("api".into(), Value::Array(detail));
    Ok(())
}

/// `soak`: 20 sessions, each with a WebSocket client and a zenoh subscriber in other
/// processes, for `minutes`; the server's RSS every `every_s` seconds.
pub fn soak(ctx: &Ctx, minutes: f64, every_s: f64, report: &mut Report) -> anyhow::Result<()> {
    let server = ctx.server(report)?;
    let total = minutes * 60.0;
    let ids: Vec<String> = (0..20)
        .map(|i| server.create_session(total + 30.0, i + 1))
        .collect::<anyhow::Result<_>>()?;
    let urls: Vec<String> = ids
        .iter()
        .map(|id| ws_url(&server, id, "batch_hz=50&decimation=1&fields=all&queue=256"))
        .collect();
    let ws = ws_child(&server, &urls, 1, total + 90.0)?;
    let z = zenoh_child(&server, &ids[0], 1, total + 90.0)?;
    for id in &ids {
        server.start_session(id)?;
    }
    let t0 = Instant::now();
    let mut curve = Vec::new();
    while t0.elapsed().as_secs_f64() < total {
        std::thread::sleep(Duration::from_secs_f64(every_s.min(total)));
        let rss = server.rss_kib() as f64 / 1024.0;
        curve.push(json!({"t_s": t0.elapsed().as_secs_f64().round(), "rss_mib": (rss * 10.0).round() / 10.0}));
        eprintln!(
            "soak: t={:.0} s RSS {rss:.1} MiB",
            t0.elapsed().as_secs_f64()
        );
    }
    let stats: Vec<Value> = ids
        .iter()
        .map(|id| server.stats(id))
        .collect::<anyhow::Result<_>>()?;
    for id in &ids {
        server.stop_session(id);
    }
    let ws: ClientReport = ws.finish()?;
    let z: ClientReport = z.finish()?;
    let rss: Vec<f64> = curve.iter().filter_map(|p| p["rss_mib"].as_f64()).collect();
    // The first sample is the warmed-up level; flat means every later one within ±10 %.
    let first = rss.first().copied().unwrap_or(0.0);
    let drift = rss
        .iter()
        .map(|r| 100.0 * (r - first) / first.max(1e-9))
        .fold(0.0, |a: f64, d| if d.abs() > a.abs() { d } else { a });
    let (steps, misses) = stats
        .iter()
        .map(snap)
        .fold((0, 0), |(s, m), x| (s + x.steps, m + x.misses));
    let scenario = format!("soak {minutes} min");
    report
        .figures
        .push(Figure::new(&scenario, "rss_first_mib", "MiB", vec![first]));
    report.figures.push(Figure::new(
        &scenario,
        "rss_last_mib",
        "MiB",
        vec![rss.last().copied().unwrap_or(0.0)],
    ));
    report.figures.push(
        Figure::new(&scenario, "rss_drift_pct", "%", vec![drift])
            .goal("within ±10 %", drift.abs() <= 10.0),
    );
    report.figures.push(Figure::new(
        &scenario,
        "miss_pct",
        "%",
        vec![pct(misses, steps)],
    ));
    report.figures.push(Figure::new(
        &scenario,
        "ws_dropped",
        "msgs",
        vec![ws.clients.iter().map(|c| c.dropped).sum::<u64>() as f64],
    ));
    report.detail.insert(
        scenario,
        json!({"rss_curve": curve, "ws_errors": ws.errors, "zenoh_errors": z.errors, "zenoh_samples": z.clients.first().map(|c| c.samples)}),
    );
    server.stop();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pool_s_cpu_counts_each_thread_against_itself() {
        let t = |v: &[(u32, &str, f64)]| -> ThreadCpu {
            v.iter()
                .map(|&(id, n, c)| (id, (n.to_string(), c)))
                .collect()
        };
        // Thread 3 (a blocking-pool thread with 5 s behind it) ended; thread 4 started.
        let before = t(&[
            (1, "pendulab-rt", 10.0),
            (2, "pendulab-http", 1.0),
            (3, "pendulab-http", 5.0),
        ]);
        let after = t(&[
            (1, "pendulab-rt", 10.5),
            (2, "pendulab-http", 1.2),
            (4, "pendulab-http", 0.1),
        ]);
        let pct = thread_pct(&before, &after, 2.0);
        assert_eq!(pct["pendulab-rt"], json!(25.0));
        assert_eq!(pct["pendulab-http"], json!(15.0));
    }
}
