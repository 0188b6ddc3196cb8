//! `pendulab-zenoh-bench`: step → zenoh subscriber latency, and fan-out of one 1 kHz
//! session to many zenoh subscribers, against the real server binary on loopback.
//!
//! ```text
//! cargo build --release -p pendulab-server
//! target/release/pendulab-zenoh-bench [--subscribers 100] [--seconds 5] [--batch-hz 1000]
//! ```
//!
//! Starts `pendulab-server` (next to this binary) with zenoh on a free loopback port, then
//! runs three real-time sessions one after another: with no zenoh subscriber (the
//! baseline for deadline misses), with one (latency), and with `--subscribers` separate
//! zenoh sessions each subscribed to the telemetry (fan-out). Latency is the subscriber's
//! wall clock at arrival minus the `ns` stamp of the batch (when the loop produced its last
//! sample), so it includes batching, serialization, zenoh and the loopback link.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{anyhow, bail, Context as _};
use pendulab_protocol::keys;
use serde_json::{json, Value};
use zenoh::Wait as _;

const NODE: &str = "bench";

struct Args {
    subscribers: usize,
    seconds: f64,
    batch_hz: f64,
    /// Passed to the server's `--rt-priority` (SCHED_FIFO for the loop; needs CAP_SYS_NICE).
    rt_priority: u8,
}

fn args() -> anyhow::Result<Args> {
    let mut a = Args {
        subscribers: 100,
        seconds: 5.0,
        batch_hz: 1000.0,
        rt_priority: 0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let v = it.next().ok_or_else(|| anyhow!("{flag} needs a value"))?;
        match flag.as_str() {
            "--subscribers" => a.subscribers = v.parse()?,
            "--seconds" => a.seconds = v.parse()?,
            "--batch-hz" => a.batch_hz = v.parse()?,
            "--rt-priority" => a.rt_priority = v.parse()?,
            _ => bail!(
                "unknown flag {flag} (--subscribers N, --seconds S, --batch-hz HZ, --rt-priority N)"
            ),
        }
    }
    Ok(a)
}

/// The server process; killed on drop.
struct ServerProc {
    child: Child,
    http: String,
}

impl Drop for ServerProc {
    fn drop(&mut self) {
        // Best effort at the end of a benchmark.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_server(zenoh: &str, data: &std::path::Path, a: &Args) -> anyhow::Result<ServerProc> {
    let exe = std::env::current_exe()?;
    let bin = exe
        .parent()
        .ok_or_else(|| anyhow!("no parent dir"))?
        .join("pendulab-server");
    let mut child = Command::new(&bin)
        .args([
            "--listen",
            "127.0.0.1:0",
            "--node",
            NODE,
            "--zenoh-listen",
            zenoh,
        ])
        .arg("--zenoh-batch-hz")
        .arg(a.batch_hz.to_string())
        .arg("--rt-priority")
        .arg(a.rt_priority.to_string())
        .arg("--data-dir")
        .arg(data)
        .env("PENDULAB_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))?;
    let stdout = child.stdout.take().ok_or_else(|| anyhow!("no stdout"))?;
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line)?;
    let http = line
        .trim()
        .strip_prefix("listening on http://")
        .ok_or_else(|| anyhow!("unexpected first line {line:?}"))?
        .to_string();
    Ok(ServerProc { child, http })
}

/// A minimal HTTP/1.1 exchange (`Connection: close`), enough for the JSON API.
fn http(addr: &str, method: &str, path: &str, body: Option<&Value>) -> anyhow::Result<Value> {
    let mut s = TcpStream::connect(addr)?;
    s.set_read_timeout(Some(Duration::from_secs(30)))?;
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )?;
    let mut resp = String::new();
    s.read_to_string(&mut resp)?;
    let (head, body) = resp
        .split_once("\r\n\r\n")
        .ok_or_else(|| anyhow!("bad response"))?;
    if !head.starts_with("HTTP/1.1 2") {
        bail!("{method} {path}: {head}: {body}");
    }
    Ok(serde_json::from_str(body).unwrap_or(Value::Null))
}

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn zconfig(connect: &str) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", json!("peer")),
        ("listen/endpoints", json!([])),
        ("connect/endpoints", json!([connect])),
        ("scouting/multicast/enabled", json!(false)),
        ("scouting/gossip/enabled", json!(false)),
    ] {
        c.insert_json5(k, &v.to_string())
            .map_err(|e| anyhow!("{k}: {e}"))?;
    }
    Ok(c)
}

/// The parts of a telemetry message the benchmark reads (the samples are skipped, not
/// built), so 100 subscribers cost the benchmark little CPU.
#[derive(serde::Deserialize)]
struct Head {
    #[serde(rename = "type")]
    kind: String,
    ns: Option<u64>,
    samples: Option<Vec<serde::de::IgnoredAny>>,
}

/// What the subscribers saw.
#[derive(Default)]
struct Seen {
    latencies_us: Vec<f64>,
    samples: u64,
    dropped_notices: u64,
}

struct Phase {
    name: String,
    steps: u64,
    misses: u64,
    period_p99_us: f64,
    seen: Seen,
}

fn run_phase(
    srv: &ServerProc,
    zenoh_ep: &str,
    subscribers: usize,
    seconds: f64,
) -> anyhow::Result<Phase> {
    let info = http(
        &srv.http,
        "POST",
        "/api/v1/sessions",
        Some(&json!({"maneuver": {"duration_s": seconds}})),
    )?;
    let id = info["id"]
        .as_str()
        .ok_or_else(|| anyhow!("no id: {info}"))?
        .to_string();
    let seen = Arc::new(Mutex::new(Seen::default()));
    let mut sessions = Vec::new();
    let mut subs = Vec::new();
    for _ in 0..subscribers {
        let z = zenoh::open(zconfig(zenoh_ep)?)
            .wait()
            .map_err(|e| anyhow!("open: {e}"))?;
        let seen = seen.clone();
        let sub = z
            .declare_subscriber(keys::telemetry(NODE, &id))
            .callback(move |sample| {
                let now = unix_ns();
                let Ok(m) = serde_json::from_slice::<Head>(&sample.payload().to_bytes()) else {
                    return;
                };
                let Ok(mut s) = seen.lock() else { return };
                match m.kind.as_str() {
                    "frames" => {
                        let ns = m.ns.unwrap_or(now);
                        s.latencies_us.push(now.saturating_sub(ns) as f64 / 1e3);
                        s.samples += m.samples.map_or(0, |a| a.len() as u64);
                    }
                    "dropped" => s.dropped_notices += 1,
                    _ => {}
                }
            })
            .wait()
            .map_err(|e| anyhow!("subscribe: {e}"))?;
        subs.push(sub);
        sessions.push(z);
    }
    // Let the subscriptions reach the server before the run starts.
    std::thread::sleep(Duration::from_millis(if subscribers > 0 {
        1500
    } else {
        100
    }));
    http(
        &srv.http,
        "POST",
        &format!("/api/v1/sessions/{id}/start"),
        Some(&json!({})),
    )?;
    let deadline = Instant::now() + Duration::from_secs_f64(seconds + 30.0);
    loop {
        let s = http(&srv.http, "GET", &format!("/api/v1/sessions/{id}"), None)?;
        if s["state"] != "running" {
            break;
        }
        if Instant::now() > deadline {
            bail!("the run did not end");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(500));
    let stats = http(
        &srv.http,
        "GET",
        &format!("/api/v1/sessions/{id}/stats"),
        None,
    )?;
    drop(subs);
    for z in sessions {
        z.close().wait().map_err(|e| anyhow!("close: {e}"))?;
    }
    http(&srv.http, "DELETE", &format!("/api/v1/sessions/{id}"), None).ok();
    let seen = std::mem::take(&mut *seen.lock().map_err(|_| anyhow!("poisoned"))?);
    Ok(Phase {
        name: format!("{subscribers} zenoh subscribers"),
        steps: stats["steps"].as_u64().unwrap_or(0),
        misses: stats["deadline_misses"].as_u64().unwrap_or(0),
        period_p99_us: stats["period_us"]["p99"].as_f64().unwrap_or(f64::NAN),
        seen,
    })
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn main() -> anyhow::Result<()> {
    let a = args()?;
    let zenoh_ep = format!("tcp/127.0.0.1:{}", free_port()?);
    let data = std::env::temp_dir().join(format!("pendulab-zbench-{}", std::process::id()));
    std::fs::create_dir_all(&data)?;
    let srv = start_server(&zenoh_ep, &data, &a)?;
    println!(
        "pendulab-zenoh-bench: {} s real-time runs at 1 kHz, zenoh batches at {} Hz, \
         rt priority {}, loopback {zenoh_ep}",
        a.seconds, a.batch_hz, a.rt_priority
    );
    let mut phases = Vec::new();
    for n in [0, 1, a.subscribers] {
        phases.push(run_phase(&srv, &zenoh_ep, n, a.seconds)?);
    }
    println!(
        "{:<24} {:>7} {:>7} {:>12} {:>10} {:>10} {:>10} {:>10} {:>8}",
        "phase",
        "steps",
        "misses",
        "period p99",
        "lat p50",
        "lat p99",
        "lat max",
        "samples",
        "dropped"
    );
    for p in &phases {
        let mut l = p.seen.latencies_us.clone();
        l.sort_by(f64::total_cmp);
        println!(
            "{:<24} {:>7} {:>7} {:>9.1} µs {:>7.0} µs {:>7.0} µs {:>7.0} µs {:>10} {:>8}",
            p.name,
            p.steps,
            p.misses,
            p.period_p99_us,
            percentile(&l, 50.0),
            percentile(&l, 99.0),
            l.last().copied().unwrap_or(f64::NAN),
            p.seen.samples,
            p.seen.dropped_notices
        );
    }
    drop(srv);
    // Best effort: a leftover scratch dir in the temp dir is harmless.
    let _ = std::fs::remove_dir_all(&data);
    Ok(())
}
