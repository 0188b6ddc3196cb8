//! `pendulab watch SESSION`: a compact live view of a session from its WebSocket stream.
//!
//! One line — seq, k, θ1, θ2, u, state, drops — rewritten in place on a terminal; with
//! `--once` or `--count N` (or when stdout is not a terminal) one line per frames message,
//! so scripts and tests can read it. Ends when the run ends or the session closes.

use std::io::{IsTerminal as _, Write};
use std::net::TcpStream;
use std::time::Duration;

use anyhow::Context as _;
use pendulab_protocol::telemetry::{EventKind, ReplyMsg, StreamMsg, TelemetryMsg};
use tungstenite::Message;

use crate::args::WatchArgs;
use crate::CliError;

/// A silent server for this long is an error.
const READ_TIMEOUT: Duration = Duration::from_secs(30);

/// `ws://host:port` from `http://host:port` (plain HTTP only: no TLS in this client).
fn ws_base(server: &str) -> Result<String, CliError> {
    let rest = server
        .strip_prefix("http://")
        .or_else(|| server.strip_prefix("ws://"))
        .ok_or_else(|| {
            CliError::usage(format!("--server must be http://HOST:PORT, not {server}"))
        })?;
    Ok(rest.trim_end_matches('/').to_string())
}

/// Runs the view until the run ends, the count is reached, or the stream closes.
pub fn run(a: &WatchArgs, out: &mut impl Write) -> Result<(), CliError> {
    if a.decimation == 0 {
        return Err(CliError::usage("--decimation must be >= 1"));
    }
    if !(a.batch_hz.is_finite() && (0.1..=1000.0).contains(&a.batch_hz)) {
        return Err(CliError::usage(
            "--batch-hz must satisfy 0.1 <= value <= 1000",
        ));
    }
    let host = ws_base(&a.server)?;
    let tcp = TcpStream::connect(&host).with_context(|| format!("connecting to {host}"))?;
    tcp.set_read_timeout(Some(READ_TIMEOUT)).context("socket")?;
    tcp.set_write_timeout(Some(READ_TIMEOUT))
        .context("socket")?;
    let url = format!(
        "ws://{host}/api/v1/sessions/{}/stream?decimation={}&batch_hz={}&fields=k,x,u",
        a.session, a.decimation, a.batch_hz
    );
    let (mut ws, _) = match tungstenite::client::client(url.as_str(), tcp) {
        Ok(x) => x,
        Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r))) => {
            let body = r
                .body()
                .as_ref()
                .map(|b| String::from_utf8_lossy(b).into_owned());
            return Err(anyhow::anyhow!(
                "the server refused the stream ({}): {}",
                r.status(),
                body.unwrap_or_default()
            )
            .into());
        }
        Err(e) => return Err(anyhow::anyhow!("WebSocket handshake: {e}").into()),
    };
    let limit = if a.once { Some(1) } else { a.count };
    let in_place = limit.is_none() && std::io::stdout().is_terminal();
    let mut state = String::from("?");
    let mut dropped = 0u64;
    let mut frames = 0u64;
    loop {
        let msg = match ws.read() {
            Ok(Message::Text(t)) => t,
            Ok(Message::Close(_)) | Err(tungstenite::Error::ConnectionClosed) => break,
            Ok(_) => continue,
            Err(e) => return Err(anyhow::anyhow!("reading the stream: {e}").into()),
        };
        let parsed: StreamMsg = serde_json::from_str(msg.as_str())
            .with_context(|| format!("not a stream message: {}", msg.as_str()))?;
        match parsed {
            StreamMsg::Telemetry(TelemetryMsg::Frames(f)) => {
                let Some(s) = f.samples.last() else { continue };
                frames += 1;
                let x = s.x.unwrap_or([f64::NAN; 4]);
                let line = format!(
                    "seq {:>7}  k {:>8}  θ1 {:>8.4}  θ2 {:>8.4}  u {:>8.4}  state {:<8}  dropped {}",
                    f.seq,
                    s.k.unwrap_or(f.k0),
                    x[0],
                    x[2],
                    s.u.unwrap_or(f64::NAN),
                    if state == "?" { "running" } else { &state },
                    dropped
                );
                if in_place {
                    write!(out, "\r{line}\x1b[K").context("stdout")?;
                } else {
                    writeln!(out, "{line}").context("stdout")?;
                }
                out.flush().context("stdout")?;
                if limit.is_some_and(|n| frames >= n) {
                    let _ = ws.close(None);
                    return Ok(());
                }
            }
            StreamMsg::Telemetry(TelemetryMsg::Dropped(d)) => dropped += d.count,
            StreamMsg::Telemetry(TelemetryMsg::Event(e)) => {
                state = e.state.as_str().to_string();
                let ended = matches!(e.event, EventKind::RunEnded | EventKind::SessionClosed);
                if in_place {
                    writeln!(out).context("stdout")?;
                }
                let reason = e.reason.map(|r| format!(" ({r})")).unwrap_or_default();
                writeln!(out, "event {:?}: {}{reason}", e.event, state).context("stdout")?;
                if ended {
                    break;
                }
            }
            StreamMsg::Reply(ReplyMsg::Error { message, .. }) => {
                eprintln!("pendulab: server: {message}")
            }
            StreamMsg::Reply(_) => {}
        }
    }
    let _ = ws.close(None);
    Ok(())
}
