//! `zsub`: a zenoh subscriber in its own process, for the end-to-end tests.
//!
//! ```text
//! zsub --connect ENDPOINT --key KEYEXPR [--wait-token KEYEXPR] [--ready-query KEYEXPR]
//!      [--idle-exit-ms MS] [--timeout-s S]
//! ```
//!
//! Opens a peer session (scouting off, no listener) connected to ENDPOINT, subscribes to
//! KEYEXPR, waits for the liveliness token `--wait-token` (history on) and for one reply
//! to `--ready-query` (both ride the same link after the subscription, so once they are
//! back the server has the subscription), prints `ready`, then prints every sample's
//! payload on its own line. Exits once no sample came for `--idle-exit-ms` after the
//! first (default 1500), or after `--timeout-s` in all (default 60).

use std::io::Write as _;
use std::time::{Duration, Instant};

use zenoh::Wait as _;

struct Args {
    connect: String,
    key: String,
    wait_token: Option<String>,
    ready_query: Option<String>,
    idle_exit: Duration,
    timeout: Duration,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        connect: String::new(),
        key: String::new(),
        wait_token: None,
        ready_query: None,
        idle_exit: Duration::from_millis(1500),
        timeout: Duration::from_secs(60),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--connect" => a.connect = value()?,
            "--key" => a.key = value()?,
            "--wait-token" => a.wait_token = Some(value()?),
            "--ready-query" => a.ready_query = Some(value()?),
            "--idle-exit-ms" => {
                a.idle_exit = Duration::from_millis(value()?.parse().map_err(|e| format!("{e}"))?)
            }
            "--timeout-s" => {
                a.timeout = Duration::from_secs(value()?.parse().map_err(|e| format!("{e}"))?)
            }
            other => return Err(format!("unknown argument {other}")),
        }
    }
    if a.connect.is_empty() || a.key.is_empty() {
        return Err("--connect and --key are required".into());
    }
    Ok(a)
}

fn config(connect: &str) -> Result<zenoh::Config, String> {
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", serde_json::json!("peer")),
        ("listen/endpoints", serde_json::json!([])),
        ("connect/endpoints", serde_json::json!([connect])),
        ("scouting/multicast/enabled", serde_json::json!(false)),
        ("scouting/gossip/enabled", serde_json::json!(false)),
    ] {
        c.insert_json5(k, &v.to_string())
            .map_err(|e| format!("{k}: {e}"))?;
    }
    Ok(c)
}

fn run(a: Args) -> Result<(), String> {
    let started = Instant::now();
    let session = zenoh::open(config(&a.connect)?)
        .wait()
        .map_err(|e| format!("open: {e}"))?;
    let sub = session
        .declare_subscriber(&a.key)
        .with(zenoh::handlers::FifoChannel::new(200_000))
        .wait()
        .map_err(|e| format!("subscribe: {e}"))?;
    if let Some(token) = &a.wait_token {
        let live = session
            .liveliness()
            .declare_subscriber(token)
            .history(true)
            .wait()
            .map_err(|e| format!("liveliness: {e}"))?;
        match live.recv_timeout(a.timeout) {
            Ok(Some(_)) => {}
            _ => return Err(format!("no liveliness token {token}")),
        }
    }
    if let Some(q) = &a.ready_query {
        let replies = session
            .get(q)
            .timeout(Duration::from_secs(10))
            .wait()
            .map_err(|e| format!("get: {e}"))?;
        match replies.recv_timeout(Duration::from_secs(10)) {
            Ok(Some(_)) => {}
            _ => return Err(format!("no reply to {q}")),
        }
    }
    let mut out = std::io::stdout().lock();
    writeln!(out, "ready").map_err(|e| e.to_string())?;
    out.flush().map_err(|e| e.to_string())?;
    let mut last: Option<Instant> = None;
    loop {
        if started.elapsed() > a.timeout {
            break;
        }
        if last.is_some_and(|l| l.elapsed() > a.idle_exit) {
            break;
        }
        match sub.recv_timeout(Duration::from_millis(50)) {
            Ok(Some(sample)) => {
                last = Some(Instant::now());
                let payload = sample.payload().to_bytes();
                out.write_all(&payload).map_err(|e| e.to_string())?;
                out.write_all(b"\n").map_err(|e| e.to_string())?;
            }
            Ok(None) => out.flush().map_err(|e| e.to_string())?,
            Err(e) => return Err(format!("subscriber closed: {e}")),
        }
    }
    out.flush().map_err(|e| e.to_string())?;
    session.close().wait().map_err(|e| format!("close: {e}"))
}

fn main() {
    let result = parse().and_then(run);
    if let Err(e) = result {
        eprintln!("zsub: {e}");
        std::process::exit(1);
    }
}
