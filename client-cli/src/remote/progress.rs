//! Following a real-time run: the session's WebSocket stream drives an `indicatif` bar on
//! stderr (simulated time of the maneuver's duration, live θ1 and u, messages dropped for
//! this client) until the run's `run_ended` event. The bar is hidden when stderr is not a
//! terminal, so scripts and logs get only the summary.
//!
//! The stream says when the run ends; nothing here polls while it is open. Only if the
//! stream closes early (a proxy, a restart) does the follower fall back to reading the
//! session's state over REST, as a last resort.

use std::io::IsTerminal as _;
use std::time::Duration;

use anyhow::anyhow;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use pendulab_protocol::telemetry::{EventKind, ReplyMsg, StreamMsg, TelemetryMsg};
use pendulab_protocol::SessionState;
use serde_json::Value;
use tungstenite::{Message, WebSocket};

use super::client::{seg, Remote};
use super::tls::Conn;
use crate::CliError;

/// A silent stream for this long: the follower asks the session's state (a paused run
/// sends nothing; neither does a stalled network).
const SILENCE: Duration = Duration::from_secs(5);
/// Stream messages per second: a bar needs no more.
const BATCH_HZ: u32 = 10;
/// Samples per second of simulated time the bar asks for (the rest are decimated away).
const SAMPLES_PER_S: f64 = 20.0;
/// Fallback polling period once the stream is gone.
const POLL: Duration = Duration::from_millis(250);

/// How a followed run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Ended {
    /// Finished, stopped or faulted.
    pub state: SessionState,
    /// Why it stopped or faulted.
    pub reason: Option<String>,
    /// Stream messages the server dropped for this client (it read too slowly).
    pub dropped: u64,
}

/// The bar, or a hidden one off a terminal.
pub(crate) fn bar(len: u64, template: &str) -> ProgressBar {
    let target = if std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr_with_hz(10)
    } else {
        ProgressDrawTarget::hidden()
    };
    let bar = ProgressBar::with_draw_target(Some(len), target);
    // The templates are constants: a bad one is a programming error caught by the tests.
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// A spinner for a batch run: the server answers when it has computed the whole run.
pub fn spinner(message: &str) -> ProgressBar {
    let b = bar(1, SPINNER_TEMPLATE);
    b.set_message(message.to_string());
    b.enable_steady_tick(Duration::from_millis(100));
    b
}

const SPINNER_TEMPLATE: &str = "{spinner} {msg} {elapsed}";
const BAR_TEMPLATE: &str = "{spinner} [{bar:32}] {prefix} {msg}";

/// The stream of session `id`, subscribed (the server's `subscribed` reply read), ready
/// before the run starts so no event is missed; `ts` (s) sets the decimation.
pub fn subscribe(remote: &Remote, id: &str, ts: f64) -> Result<WebSocket<Conn>, CliError> {
    let decimation = ((1.0 / ts) / SAMPLES_PER_S).clamp(1.0, 1e6) as u32;
    let mut ws = remote.websocket(
        &format!(
            "/api/v1/sessions/{}/stream?batch_hz={BATCH_HZ}&decimation={decimation}&fields=k,t,x,u",
            seg(id)
        ),
        SILENCE,
    )?;
    loop {
        match ws.read() {
            Ok(Message::Text(t)) => match serde_json::from_str::<StreamMsg>(t.as_str()) {
                Ok(StreamMsg::Reply(ReplyMsg::Subscribed { .. })) => return Ok(ws),
                Ok(StreamMsg::Reply(ReplyMsg::Error { message, .. })) => {
                    return Err(anyhow!("the stream refused the subscription: {message}").into())
                }
                _ => {}
            },
            Ok(_) => {}
            Err(e) => return Err(anyhow!("the session's stream: {e}").into()),
        }
    }
}

/// Follows run `run_id` of session `id` on `ws` to its end, drawing the bar for a maneuver
/// of `duration_s` simulated seconds.
pub fn follow(
    remote: &Remote,
    mut ws: WebSocket<Conn>,
    id: &str,
    run_id: &str,
    duration_s: f64,
) -> Result<Ended, CliError> {
    let total_ms = (duration_s * 1000.0).max(1.0) as u64;
    let bar = bar(total_ms, BAR_TEMPLATE);
    bar.set_prefix(format!("{:>7.2} / {duration_s:.2} s", 0.0));
    let mut dropped = 0;
    let outcome = loop {
        let text = match ws.read() {
            Ok(Message::Text(t)) => t,
            Ok(Message::Close(_)) | Err(tungstenite::Error::ConnectionClosed) => {
                break poll_until_ended(remote, id, dropped);
            }
            Ok(_) => continue,
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                // Quiet: paused, or the end was lost. The session knows which.
                match ended_from_session(remote, id, dropped)? {
                    Some(end) => break Ok(end),
                    None => continue,
                }
            }
            Err(e) => break Err(anyhow!("the session's stream: {e}").into()),
        };
        let Ok(StreamMsg::Telemetry(msg)) = serde_json::from_str::<StreamMsg>(text.as_str()) else {
            continue;
        };
        match msg {
            TelemetryMsg::Frames(f) if f.run == run_id => {
                let Some(s) = f.samples.last() else {
                    continue;
                };
                let t = s.t.unwrap_or(f.t0);
                let theta1 = s.x.map_or(f64::NAN, |x| x[0]);
                bar.set_position(((t * 1000.0) as u64).min(total_ms));
                bar.set_prefix(format!("{t:>7.2} / {duration_s:.2} s"));
                bar.set_message(format!(
                    "θ1 {theta1:+.4} rad  u {:+.4} N·m  dropped {dropped}",
                    s.u.unwrap_or(f64::NAN)
                ));
            }
            TelemetryMsg::Frames(_) => {}
            TelemetryMsg::Dropped(d) => dropped += d.count,
            TelemetryMsg::Event(e) => match e.event {
                EventKind::RunEnded if e.run.as_deref() == Some(run_id) => {
                    break Ok(Ended {
                        state: e.state,
                        reason: e.reason,
                        dropped,
                    })
                }
                EventKind::SessionClosed => {
                    break Err(anyhow!("session {id} was deleted before its run ended").into())
                }
                EventKind::StateChanged => bar.set_message(e.state.as_str()),
                _ => {}
            },
        }
    };
    let _ = ws.close(None);
    match &outcome {
        Ok(end) if end.state == SessionState::Finished => {
            // The last frame shown may precede the last step by a batch.
            bar.set_position(total_ms);
            bar.set_prefix(format!("{duration_s:>7.2} / {duration_s:.2} s"));
            bar.finish();
        }
        _ => bar.abandon(),
    }
    outcome
}

/// The end as the session reports it, when its run has ended.
fn ended_from_session(remote: &Remote, id: &str, dropped: u64) -> Result<Option<Ended>, CliError> {
    let info = remote.get(&format!("/api/v1/sessions/{}", seg(id)))?.value;
    let state = info
        .get("state")
        .and_then(Value::as_str)
        .and_then(SessionState::parse)
        .ok_or_else(|| anyhow!("session {id}: no state in {info}"))?;
    if !state.is_terminal() {
        return Ok(None);
    }
    Ok(Some(Ended {
        state,
        reason: info.get("reason").and_then(Value::as_str).map(String::from),
        dropped,
    }))
}

/// The stream is gone before the end: ask the session until its run has ended.
fn poll_until_ended(remote: &Remote, id: &str, dropped: u64) -> Result<Ended, CliError> {
    loop {
        if let Some(end) = ended_from_session(remote, id, dropped)? {
            return Ok(end);
        }
        std::thread::sleep(POLL);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_templates_parse() {
        for t in [SPINNER_TEMPLATE, BAR_TEMPLATE] {
            assert!(ProgressStyle::with_template(t).is_ok(), "{t}");
        }
    }
}
