//! `pendulab-telemetry-bench`: step → WebSocket client latency, and fan-out cost.
//!
//! Starts the real server in this process (a scratch data dir, zenoh off), then
//! 1. latency: one 1 kHz session, one client at batch_hz = 1000, decimation 1, asking for
//!    the server's per-sample production stamp (`ns`); at receipt each sample's latency
//!    is now − ns (same clock, same process): p50 / p99 / max over the run;
//! 2. fan-out: the same 1 kHz session run with 0 clients, then with N clients (default
//!    100, batch_hz 50, every field): deadline misses of each, and their ratio.
//!
//! Run it in release: `cargo run --release -p pendulab-server --bin
//! pendulab-telemetry-bench -- [--seconds S] [--clients N]`.

use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use pendulab_lab::telemetry::unix_ns;
use pendulab_protocol::telemetry::{StreamMsg, TelemetryMsg};
use serde_json::{json, Value};
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};

/// The next text message; `None` when the stream ends.
async fn next_text<S>(ws: &mut S) -> Option<String>
where
    S: futures_util::Stream<
            Item = Result<
                tokio_tungstenite::tungstenite::Message,
                tokio_tungstenite::tungstenite::Error,
            >,
        > + Unpin,
{
    use futures_util::StreamExt as _;
    use tokio_tungstenite::tungstenite::Message;
    loop {
        match ws.next().await? {
            Ok(Message::Text(t)) => return Some(t.as_str().to_string()),
            Ok(Message::Close(_)) | Err(_) => return None,
            Ok(_) => {}
        }
    }
}

async fn http(base: &str, method: &str, path: &str, body: &Value) -> anyhow::Result<Value> {
    let mut s = tokio::net::TcpStream::connect(base).await?;
    let body = body.to_string();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {base}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await?;
    let mut resp = Vec::new();
    tokio::time::timeout(Duration::from_secs(30), s.read_to_end(&mut resp)).await??;
    let text = String::from_utf8_lossy(&resp);
    let Some((_, b)) = text.split_once("\r\n\r\n") else {
        bail!("no HTTP body: {text}");
    };
    Ok(serde_json::from_str(b.trim()).unwrap_or(Value::Null))
}

async fn session(base: &str, seconds: f64) -> anyhow::Result<String> {
    let v = http(
        base,
        "POST",
        "/api/v1/sessions",
        &json!({"maneuver": {"duration_s": seconds}}),
    )
    .await?;
    v["id"].as_str().map(str::to_string).context("session id")
}

async fn run_to_end(base: &str, id: &str, seconds: f64) -> anyhow::Result<Value> {
    http(
        base,
        "POST",
        &format!("/api/v1/sessions/{id}/start"),
        &json!({}),
    )
    .await?;
    let deadline = Instant::now() + Duration::from_secs_f64(seconds + 30.0);
    loop {
        let s = http(base, "GET", &format!("/api/v1/sessions/{id}"), &Value::Null).await?;
        if matches!(
            s["state"].as_str(),
            Some("finished" | "stopped" | "faulted")
        ) {
            return http(
                base,
                "GET",
                &format!("/api/v1/sessions/{id}/stats"),
                &Value::Null,
            )
            .await;
        }
        if Instant::now() > deadline {
            bail!("the run did not end");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn pct(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> anyhow::Result<()> {
    let mut seconds = 5.0_f64;
    let mut clients = 100usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seconds" => seconds = args.next().context("--seconds S")?.parse()?,
            "--clients" => clients = args.next().context("--clients N")?.parse()?,
            other => bail!("unknown argument {other}"),
        }
    }
    let dir = std::env::temp_dir().join(format!("pendulab-telemetry-bench-{}", std::process::id()));
    let mut config = pendulab_server::Config {
        data_dir: dir.clone(),
        ..pendulab_server::Config::default()
    };
    config.zenoh.enabled = false;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let base = listener.local_addr()?.to_string();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(pendulab_server::run(listener, config, async {
        let _ = stop_rx.await;
    }));
    tokio::time::sleep(Duration::from_millis(300)).await;

    // 1. Latency at the fastest batch rate.
    let id = session(&base, seconds).await?;
    let url = format!(
        "ws://{base}/api/v1/sessions/{id}/stream?batch_hz=1000&decimation=1&fields=k,ns&queue=4096"
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(url.as_str()).await?;
    let reader = tokio::spawn(async move {
        let mut lat_us = Vec::new();
        let mut dropped = 0u64;
        while let Ok(Some(text)) =
            tokio::time::timeout(Duration::from_secs(30), next_text(&mut ws)).await
        {
            let now = unix_ns(Instant::now());
            match serde_json::from_str::<StreamMsg>(&text) {
                Ok(StreamMsg::Telemetry(TelemetryMsg::Frames(f))) => {
                    for s in f.samples {
                        if let Some(ns) = s.ns {
                            lat_us.push(now.saturating_sub(ns) as f64 / 1e3);
                        }
                    }
                }
                Ok(StreamMsg::Telemetry(TelemetryMsg::Dropped(d))) => dropped += d.count,
                Ok(StreamMsg::Telemetry(TelemetryMsg::Event(e)))
                    if e.event == pendulab_protocol::telemetry::EventKind::RunEnded =>
                {
                    break
                }
                _ => {}
            }
        }
        (lat_us, dropped)
    });
    let stats = run_to_end(&base, &id, seconds).await?;
    let (mut lat, dropped) = tokio::time::timeout(Duration::from_secs(30), reader).await??;
    println!(
        "latency step → WebSocket client (batch_hz 1000, decimation 1, loopback): samples {}, p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs, dropped {dropped}, deadline misses {}",
        lat.len(),
        pct(&mut lat, 0.5),
        pct(&mut lat, 0.99),
        pct(&mut lat, 1.0),
        stats["deadline_misses"]
    );

    // 2. Fan-out: 0 clients, then N.
    let id0 = session(&base, seconds).await?;
    let s0 = run_to_end(&base, &id0, seconds).await?;
    let id1 = session(&base, seconds).await?;
    let mut readers = Vec::new();
    for _ in 0..clients {
        let url = format!("ws://{base}/api/v1/sessions/{id1}/stream?batch_hz=50");
        let (mut ws, _) = tokio_tungstenite::connect_async(url.as_str()).await?;
        readers.push(tokio::spawn(async move {
            let (mut frames, mut dropped) = (0u64, 0u64);
            while let Ok(Some(text)) =
                tokio::time::timeout(Duration::from_secs(30), next_text(&mut ws)).await
            {
                match serde_json::from_str::<StreamMsg>(&text) {
                    Ok(StreamMsg::Telemetry(TelemetryMsg::Frames(f))) => {
                        frames += f.samples.len() as u64
                    }
                    Ok(StreamMsg::Telemetry(TelemetryMsg::Dropped(d))) => dropped += d.count,
                    Ok(StreamMsg::Telemetry(TelemetryMsg::Event(e)))
                        if e.event == pendulab_protocol::telemetry::EventKind::RunEnded =>
                    {
                        break
                    }
                    _ => {}
                }
            }
            (frames, dropped)
        }));
    }
    let s1 = run_to_end(&base, &id1, seconds).await?;
    let (mut frames, mut dropped) = (0u64, 0u64);
    for r in readers {
        let (f, d) = tokio::time::timeout(Duration::from_secs(30), r).await??;
        frames += f;
        dropped += d;
    }
    let (m0, m1) = (
        s0["deadline_misses"].as_u64().unwrap_or(0),
        s1["deadline_misses"].as_u64().unwrap_or(0),
    );
    println!(
        "fan-out 1 kHz session: 0 clients: steps {} misses {m0} (period p99 {} µs); {clients} clients: steps {} misses {m1} (period p99 {} µs), ratio {:.2}; samples received {frames} (of {} expected), messages dropped {dropped}",
        s0["steps"], s0["period_us"]["p99"], s1["steps"], s1["period_us"]["p99"],
        (m1 as f64 + 1.0) / (m0 as f64 + 1.0),
        s1["steps"].as_u64().unwrap_or(0) * clients as u64,
    );
    let _ = stop_tx.send(());
    tokio::time::timeout(Duration::from_secs(30), server).await???;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
