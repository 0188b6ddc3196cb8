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
use pendulab_protocol::{SessionState, ValidationErrors};
use serde::Deserialize;

use pendulab_lab::body::{decode as parse_body, BodyPrefix};
use pendulab_lab::external::ExternalPort;
use pendulab_lab::session::Sessions;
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
            let info = sessions.set_reference(id, r.theta1).await?;
            Ok(
                if info.state == SessionState::Running || info.state == SessionState::Paused {
                    format!("reference θ1 = {} applied to the loop", r.theta1)
                } else {
                    format!("reference θ1 = {} set (not running)", r.theta1)
                },
            )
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
    use pendulab_lab::access::Principal;
    use pendulab_lab::session::Part;
    use pendulab_protocol::session::{CreateSession, SessionCommands, SessionState};
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
    use serde_json::{json, Value};

    /// Payloads of every shape: the three commands' own, changed (a value retyped or made
    /// extreme, a member unknown, text that only looks like JSON), random JSON, random bytes.
    fn payload() -> impl Strategy<Value = Vec<u8>> {
        let number = prop_oneof![
                any::<f64>().prop_map(
                    |f| serde_json::Number::from_f64(f).map_or("0".into(), |n| n.to_string())
                ),
                (-7.0f64..7.0).prop_map(|f| f.to_string()),
                any::<i64>().prop_map(|n| n.to_string()),
                any::<u64>().prop_map(|n| n.to_string()),
                prop::sample::select(vec![
                    "NaN",
                    "Infinity",
                    "-Infinity",
                    "1e400",
                    "-1e400",
                    "1e-400",
                    "-0",
                    "01",
                    "1.",
                    "18446744073709551616",
                    "\"0.5\"",
                    "null",
                    "true",
                    "[0.5]",
                    "{}",
                    "\"\"",
                ])
                .prop_map(str::to_string),
            ];
        let reason = prop_oneof![
            ".{0,40}",
            Just("\n2026-01-01T00:00:00Z  INFO pendulab_server: FAKE LINE".to_string()),
            (1usize..20_000).prop_map(|n| "r".repeat(n)),
            "[\\x00-\\x1f\\x7f\\u{80}-\\u{9f}]{1,40}",
        ];
        let key = prop_oneof![
            4 => prop::sample::select(vec!["theta1", "k", "u", "reason"]).prop_map(str::to_string),
            1 => ".{0,6}",
        ];
        let member = prop_oneof![
            3 => (key, number.clone()).prop_map(|(k, v)| format!("{}:{v}", json!(k))),
            1 => reason.clone().prop_map(|r| format!("\"reason\":{}", json!(r))),
        ];
        let shaped = prop_oneof![
            number.clone().prop_map(|n| format!("{{\"theta1\":{n}}}")),
            (any::<u64>(), number.clone()).prop_map(|(k, u)| format!("{{\"k\":{k},\"u\":{u}}}")),
            reason
                .clone()
                .prop_map(|r| format!("{{\"reason\":{}}}", json!(r))),
        ];
        let object =
            prop::collection::vec(member, 0..4).prop_map(|m| format!("{{{}}}", m.join(",")));
        prop_oneof![
            4 => shaped.prop_map(String::into_bytes),
            4 => object.prop_map(String::into_bytes),
            1 => Just(b"   ".to_vec()),
            1 => prop::collection::vec(any::<u8>(), 0..64),
            1 => ".{0,64}".prop_map(String::into_bytes),
        ]
    }

    /// What a decoder's refusal must be: a syntax error (the payload is not JSON) or a
    /// structural one naming the field.
    fn refused_well(payload: &[u8], e: &LabError) -> Result<(), TestCaseError> {
        match e {
            LabError::BadBody {
                syntax: true,
                field: None,
                detail,
            } => {
                prop_assert!(!detail.is_empty());
                prop_assert!(
                    serde_json::from_slice::<Value>(payload).is_err(),
                    "a syntax error for JSON: {detail}"
                );
            }
            LabError::BadBody {
                syntax: false,
                field: Some(f),
                detail,
            } => prop_assert!(!f.is_empty() && !detail.is_empty(), "{detail}"),
            other => prop_assert!(false, "not a decoding error: {other:?}"),
        }
        Ok(())
    }

    fn runner(seed: u8, cases: u32) -> TestRunner {
        let config = Config {
            cases,
            failure_persistence: None,
            ..Config::default()
        };
        TestRunner::new_with_rng(
            config,
            TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
        )
    }

    #[test]
    fn any_payload_decodes_or_says_why() {
        runner(11, 2048)
            .run(&payload(), |p| {
                match parse_body::<ReferenceCmd>(&p) {
                    Ok(r) => prop_assert!(r.theta1.is_finite()),
                    Err(e) => refused_well(&p, &e)?,
                }
                match parse_body::<EstopCmd>(&p) {
                    Ok(_) => {}
                    Err(e) => refused_well(&p, &e)?,
                }
                match parse_body::<TorqueCmd>(&p) {
                    Ok(t) => prop_assert!(t.u.is_finite()),
                    Err(e) => refused_well(&p, &e)?,
                }
                Ok(())
            })
            .unwrap_or_else(|e| panic!("{e}"));
    }

    /// Every command key with any payload, against a real lab: the session (idle, or paused
    /// mid-run for an e-stop to act on) is unchanged by a refusal, and what an accepted
    /// command reports, which is logged, has no control characters and a bounded length.
    #[test]
    fn any_command_is_applied_or_refused_with_nothing_changed() {
        let dir = std::env::temp_dir().join(format!("pendulab-cmd-fuzz-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let lab = rt
            .block_on(async {
                pendulab_lab::Lab::open(&pendulab_lab::lab::LabConfig {
                    data_dir: dir.clone(),
                    recorder_queue_batches: 256,
                    shards: 1,
                    spin_margin: Duration::ZERO,
                    rt: Default::default(),
                    max_sessions: 8,
                    max_sessions_per_owner: 8,
                    max_run_steps: 30_000,
                    max_devices: 4,
                    ..pendulab_lab::lab::LabConfig::default()
                })
            })
            .unwrap();
        let sessions = lab.sessions.clone();
        let req = CreateSession {
            commands: Some(SessionCommands { zenoh: true }),
            ..CreateSession::default()
        };
        let who = Principal::anonymous();
        let idle = sessions.create(req.clone(), &who).unwrap().id;
        let paused = sessions.create(req, &who).unwrap().id;
        let pause = |id: &str| {
            rt.block_on(sessions.start(id, &who)).unwrap();
            sessions.pause_resume(id, true).unwrap();
        };
        pause(&paused);
        let config = sessions.config(&idle).unwrap();
        let cmd = prop_oneof![Just(Cmd::Reference), Just(Cmd::Estop), Just(Cmd::Torque)];
        runner(12, 384)
            .run(&(cmd, any::<bool>(), payload()), |(cmd, on_paused, p)| {
                let id = if on_paused { &paused } else { &idle };
                let before = sessions.get(id).unwrap();
                let port = sessions.external_port(id).unwrap();
                let (done, fast) =
                    rt.block_on(async { (apply(&sessions, id, cmd, &p).await, torque(&port, &p)) });
                prop_assert!(
                    fast.is_err(),
                    "no external run, yet a torque was taken: {:?}",
                    fast
                );
                match done {
                    Ok(what) => {
                        prop_assert!(!what.chars().any(char::is_control), "{}", what);
                        prop_assert!(
                            what.len() <= pendulab_protocol::access::MAX_LOGGED_TEXT * 6 + 100
                        );
                        // Back to the fixture: the reference's maneuver, or a new paused run.
                        let now = sessions.get(id).unwrap();
                        if now.state == SessionState::Stopped {
                            sessions.reset(id).unwrap();
                            pause(id);
                        } else if now.state == SessionState::Idle {
                            rt.block_on(sessions.put(id, Part::Maneuver(config.maneuver.clone())))
                                .unwrap();
                        } else {
                            prop_assert_eq!(now.state, SessionState::Paused);
                        }
                    }
                    Err(e) => {
                        prop_assert!(
                            !matches!(e, LabError::Internal(_) | LabError::Unavailable(_)),
                            "{:?}",
                            e
                        );
                        let after = sessions.get(id).unwrap();
                        prop_assert_eq!(&after, &before, "{:?} refused ({}) yet changed", cmd, e);
                    }
                }
                Ok(())
            })
            .unwrap_or_else(|e| panic!("{e}"));
        rt.block_on(lab.shutdown());
        let _ = std::fs::remove_dir_all(&dir);
    }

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
