//! Commands that arrive over zenoh on `…/sessions/<id>/cmd/{reference,estop,torque}`.
//!
//! Payloads are JSON, parsed and validated like the REST bodies (unknown fields and
//! non-finite numbers refused; a new reference goes through the same check as
//! `PUT …/maneuver`). A command whose sample key is not the session's exact key (a put on
//! a wildcard such as `pendulab/*/sessions/*/cmd/estop`) is ignored: one put must never
//! reach every rig of a lab.

use std::time::{Duration, Instant};

use pendulab_protocol::access::log_safe;
use pendulab_protocol::external::TorqueCmd;
use pendulab_protocol::keys::Cmd;
use pendulab_protocol::ValidationErrors;
use serde::Deserialize;

use pendulab_lab::body::{decode as parse_body, BodyPrefix};
use pendulab_lab::external::ExternalPort;
use pendulab_lab::session::{Part, PutOutcome, Sessions};
use pendulab_lab::LabError;

/// `cmd/reference`: a new final θ1 for the running controller.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceCmd {
    /// The new final link-1 angle (rad), as `maneuver.final_state[0]`.
    pub theta1: f64,
}

/// `cmd/estop`: an empty payload, `{}` or `{"reason": "…"}`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstopCmd {
    /// Why, for the log.
    #[serde(default)]
    pub reason: Option<String>,
}

impl BodyPrefix for ReferenceCmd {
    const PREFIX: &'static str = "";
}
impl BodyPrefix for EstopCmd {
    const PREFIX: &'static str = "";
}

/// A command sample, handed from zenoh's callback to the session's task.
pub(super) struct Incoming {
    /// Which command key it was declared on.
    pub cmd: Cmd,
    /// The key expression the sample was put on.
    pub key: String,
    /// The payload bytes.
    pub payload: Vec<u8>,
}

/// Parses, validates and applies one command to session `id`; returns what it did.
pub(super) async fn apply(
    sessions: &Sessions,
    id: &str,
    cmd: Cmd,
    payload: &[u8],
) -> Result<String, LabError> {
    // zenoh puts carry no token: only sessions whose owner opted in take them.
    if !sessions.zenoh_commands(id)? {
        return Err(zenoh_off());
    }
    match cmd {
        Cmd::Reference => {
            let r: ReferenceCmd = parse_body(payload)?;
            let mut e = ValidationErrors::new();
            e.finite("theta1", &[r.theta1]);
            e.into_result()?;
            let mut maneuver = sessions.config(id)?.maneuver;
            maneuver.final_state[0] = r.theta1;
            match sessions.put(id, Part::Maneuver(maneuver))? {
                PutOutcome::Done(_) => Ok(format!("reference θ1 = {} set (not running)", r.theta1)),
                PutOutcome::Target { commands, config } => {
                    sessions.set_target(id, commands, *config).await?;
                    Ok(format!("reference θ1 = {} applied to the loop", r.theta1))
                }
            }
        }
        Cmd::Estop => {
            let e: EstopCmd = if payload.iter().all(u8::is_ascii_whitespace) {
                EstopCmd::default()
            } else {
                parse_body(payload)?
            };
            sessions.estop(id).await?;
            // The reason is the sender's text: cut and escaped before it reaches the log.
            Ok(format!(
                "e-stop ({})",
                log_safe(e.reason.as_deref().unwrap_or("no reason given"))
            ))
        }
        Cmd::Torque => {
            let t: TorqueCmd = parse_body(payload)?;
            let mut e = ValidationErrors::new();
            e.finite("u", &[t.u]);
            e.into_result()?;
            external_torque(sessions, id, t)
        }
    }
}

/// Hands an external controller's torque to the loop (never waits for it); says what
/// became of it (accepted, late, stale, duplicate). Refused (409) unless the session runs
/// an external controller.
fn external_torque(sessions: &Sessions, id: &str, t: TorqueCmd) -> Result<String, LabError> {
    sessions
        .external_torque(id, t.k, t.u)
        .map(|outcome| outcome.to_string())
}

/// `cmd/torque` straight into a session's external inbox (from zenoh's callback): parsed
/// like the REST bodies; never waits for the loop. Says what became of it, or why it was
/// refused (not parseable, not finite, no external run in progress).
pub(super) fn torque(port: &ExternalPort, payload: &[u8]) -> Result<String, String> {
    if !port.zenoh_commands() {
        return Err(zenoh_off().to_string());
    }
    let t: TorqueCmd = parse_body(payload).map_err(|e| e.to_string())?;
    port.torque(t.k, t.u)
        .map(|outcome| outcome.to_string())
        .map_err(|e| e.to_string())
}

/// The refusal of a zenoh command to a session whose owner did not turn them on.
fn zenoh_off() -> LabError {
    LabError::Forbidden(
        "zenoh commands are off for this session; its owner turns them on with \
         PATCH {\"commands\":{\"zenoh\":true}}"
            .into(),
    )
}

/// A warning that is logged at most once per interval, with a count of those suppressed.
pub(super) struct RateLimited {
    interval: Duration,
    last: Option<Instant>,
    suppressed: u64,
}

impl RateLimited {
    /// At most one warning per `interval`.
    pub fn new(interval: Duration) -> Self {
        Self {
            interval,
            last: None,
            suppressed: 0,
        }
    }

    /// `Some(suppressed since the last one)` when a warning may be logged now.
    pub fn allow(&mut self) -> Option<u64> {
        let now = Instant::now();
        match self.last {
            Some(l) if now.duration_since(l) < self.interval => {
                self.suppressed += 1;
                None
            }
            _ => {
                self.last = Some(now);
                Some(std::mem::take(&mut self.suppressed))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn payloads_are_strict() {
        assert!(parse_body::<ReferenceCmd>(br#"{"theta1": 0.5}"#).is_ok());
        assert!(parse_body::<ReferenceCmd>(br#"{"theta1": 0.5, "x": 1}"#).is_err());
        assert!(parse_body::<ReferenceCmd>(br#"{"theta1": "a"}"#).is_err());
        assert!(parse_body::<TorqueCmd>(br#"{"k": 3, "u": -0.1}"#).is_ok());
        assert!(parse_body::<TorqueCmd>(br#"{"k": -3, "u": 0.1}"#).is_err());
        assert!(parse_body::<EstopCmd>(br#"{}"#).is_ok());
        assert!(parse_body::<EstopCmd>(br#"{"why": 1}"#).is_err());
    }

    #[test]
    fn rate_limit() {
        let mut r = RateLimited::new(Duration::from_secs(60));
        assert_eq!(r.allow(), Some(0));
        assert_eq!(r.allow(), None);
        assert_eq!(r.allow(), None);
        r.last = Some(Instant::now() - Duration::from_secs(61));
        assert_eq!(r.allow(), Some(2));
    }
}
