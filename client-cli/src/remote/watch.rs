//! `pendulab watch SESSION`: a compact live view of a session from its WebSocket stream.
//!
//! One line — seq, k, θ1, θ2, u, state, drops — rewritten in place on a terminal; with
//! `--once` or `--count N` (or when stdout is not a terminal) one line per frames message,
//! so scripts and tests can read it. Ends when the run ends or the session closes.
//!
//! `--transport zenoh` reads the same messages from `pendulab/<node>/sessions/<id>/telemetry`
//! and `…/events` instead, as a zenoh client of `--zenoh-connect`.

use std::io::{IsTerminal as _, Write};
use std::time::Duration;

use anyhow::Context as _;
use pendulab_protocol::telemetry::{EventKind, ReplyMsg, StreamMsg, TelemetryMsg};
use tungstenite::Message;

use crate::remote::args::ServerArgs;
use crate::remote::args::{Transport, WatchArgs};
use crate::remote::client::Remote;
use crate::CliError;

/// A silent server for this long is an error.
const READ_TIMEOUT: Duration = Duration::from_secs(30);

/// Runs the view until the run ends, the count is reached, or the stream closes.
pub fn run(a: &WatchArgs, server: &ServerArgs, out: &mut impl Write) -> Result<(), CliError> {
    if a.decimation == 0 {
        return Err(CliError::usage("--decimation must be >= 1"));
    }
    if !(a.batch_hz.is_finite() && (0.1..=1000.0).contains(&a.batch_hz)) {
        return Err(CliError::usage(
            "--batch-hz must satisfy 0.1 <= value <= 1000",
        ));
    }
    let remote = Remote::new(server)?;
    if a.transport == Transport::Zenoh {
        return run_zenoh(a, &remote, out);
    }
    let mut ws = remote.websocket(
        &format!(
            "/api/v1/sessions/{}/stream?decimation={}&batch_hz={}&fields=k,x,u",
            a.session, a.decimation, a.batch_hz
        ),
        READ_TIMEOUT,
    )?;
    let mut view = View::new(a);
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
            StreamMsg::Telemetry(t) => {
                if view.show(t, out)? {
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

/// The terminal view: one line per shown frames message, a line per event.
struct View {
    in_place: bool,
    limit: Option<u64>,
    state: String,
    dropped: u64,
    frames: u64,
}

impl View {
    fn new(a: &WatchArgs) -> View {
        let limit = if a.once { Some(1) } else { a.count };
        View {
            in_place: limit.is_none() && std::io::stdout().is_terminal(),
            limit,
            state: String::from("?"),
            dropped: 0,
            frames: 0,
        }
    }

    /// Shows one message; `true` once the view is done (count reached, run ended).
    fn show(&mut self, msg: TelemetryMsg, out: &mut impl Write) -> Result<bool, CliError> {
        match msg {
            TelemetryMsg::Frames(f) => {
                let Some(s) = f.samples.last() else {
                    return Ok(false);
                };
                self.frames += 1;
                let x = s.x.unwrap_or([f64::NAN; 4]);
                let line = format!(
                    "seq {:>7}  k {:>8}  θ1 {:>8.4}  θ2 {:>8.4}  u {:>8.4}  state {:<8}  dropped {}",
                    f.seq,
                    s.k.unwrap_or(f.k0),
                    x[0],
                    x[2],
                    s.u.unwrap_or(f64::NAN),
                    if self.state == "?" { "running" } else { &self.state },
                    self.dropped
                );
                if self.in_place {
                    write!(out, "\r{line}\x1b[K").context("stdout")?;
                } else {
                    writeln!(out, "{line}").context("stdout")?;
                }
                out.flush().context("stdout")?;
                Ok(self.limit.is_some_and(|n| self.frames >= n))
            }
            TelemetryMsg::Dropped(d) => {
                self.dropped += d.count;
                Ok(false)
            }
            TelemetryMsg::Event(e) => {
                self.state = e.state.as_str().to_string();
                let ended = matches!(e.event, EventKind::RunEnded | EventKind::SessionClosed);
                if self.in_place {
                    writeln!(out).context("stdout")?;
                }
                let reason = e.reason.map(|r| format!(" ({r})")).unwrap_or_default();
                writeln!(out, "event {:?}: {}{reason}", e.event, self.state).context("stdout")?;
                Ok(ended)
            }
        }
    }
}

/// `--transport zenoh`: the session's `…/telemetry` and `…/events` (the server's zenoh
/// batch rate, every sample field); a frames line at most every 1/`--batch-hz` s.
fn run_zenoh(a: &WatchArgs, remote: &Remote, out: &mut impl Write) -> Result<(), CliError> {
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::mpsc::{sync_channel, RecvTimeoutError};
    use std::sync::Arc;
    use std::time::Instant;

    use pendulab_protocol::keys;
    use zenoh::Wait as _;

    // Endpoints and file checked before the server is asked for its node name.
    crate::remote::zlink::config(&a.zenoh)?;
    let node = crate::remote::zlink::node(&a.zenoh, remote)?;
    let z = crate::remote::zlink::open(&a.zenoh)?;
    // The callbacks never block zenoh: a full queue loses the message (counted, shown
    // with the server's drops).
    let (tx, rx) = sync_channel::<String>(1024);
    let lost = Arc::new(AtomicU64::new(0));
    let mut subs = Vec::new();
    for key in [
        keys::telemetry(&node, &a.session),
        keys::events(&node, &a.session),
    ] {
        let (tx, lost) = (tx.clone(), lost.clone());
        let sub = z
            .declare_subscriber(&key)
            .callback(move |sample| {
                let text = sample.payload().try_to_string().map(|t| t.into_owned());
                if let Ok(text) = text {
                    if tx.try_send(text).is_err() {
                        lost.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh: subscribing to {key}: {e}"))?;
        subs.push(sub);
    }
    drop(tx);
    crate::remote::zlink::wait_ready(&z, &node, &a.session)?;
    let mut view = View::new(a);
    let every = Duration::from_secs_f64(1.0 / a.batch_hz);
    let mut last_line: Option<Instant> = None;
    let outcome = loop {
        let text = match rx.recv_timeout(READ_TIMEOUT) {
            Ok(t) => t,
            Err(RecvTimeoutError::Timeout) => {
                break Err(anyhow::anyhow!("nothing on zenoh for {READ_TIMEOUT:?}").into())
            }
            Err(RecvTimeoutError::Disconnected) => break Ok(()),
        };
        let msg: TelemetryMsg = match serde_json::from_str(&text) {
            Ok(m) => m,
            Err(e) => break Err(anyhow::anyhow!("not a telemetry message ({e}): {text}").into()),
        };
        view.dropped += lost.swap(0, Ordering::Relaxed);
        if matches!(msg, TelemetryMsg::Frames(_)) {
            if last_line.is_some_and(|t| t.elapsed() < every) {
                continue;
            }
            last_line = Some(Instant::now());
        }
        match view.show(msg, out) {
            Ok(false) => {}
            Ok(true) => break Ok(()),
            Err(e) => break Err(e),
        }
    };
    for s in subs {
        let _ = s.undeclare().wait();
    }
    let _ = z.close().wait();
    outcome
}
