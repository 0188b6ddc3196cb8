//! The external controller on the wire: what the server sends it each period
//! ([`ObservationMsg`]), what it answers ([`TorqueCmd`]), and how well it keeps up
//! ([`ExternalStats`]).
//!
//! Each period k of a session whose controller is `external`, the server publishes an
//! observation (WebSocket: to every stream client that asked for `observations`; zenoh:
//! on `pendulab/<node>/sessions/<id>/observation`) and waits up to `deadline_us` after the
//! period's start for the torque tagged with the same k (WebSocket message
//! `{"type":"torque","k":…,"u":…}`, zenoh put `{"k":…,"u":…}` on `…/cmd/torque`). A
//! command that misses the deadline leaves the period to the fallback; one for any other
//! k is stale and ignored.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::timing::Percentiles;
use crate::State;

/// `{"type":"observation"}`: what the loop knows at the start of period k.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ObservationMsg {
    /// Schema version.
    pub v: u32,
    /// Session id.
    pub session: String,
    /// Step index k; the torque answering this observation carries the same k.
    pub k: u64,
    /// Simulated time k·Ts (s).
    pub t: f64,
    /// Measured angles y_k = [θ1, θ2] (rad).
    pub y: [f64; 2],
    /// The server's EKF estimate x̂_k (absent unless the spec's `send_estimate`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_hat: Option<State>,
    /// The reference r_k of the gain schedule.
    pub r: State,
    /// When the loop published it (ns since the Unix epoch, server clock).
    pub server_ns: u64,
}

/// Messages the external-controller channel carries from the server (tagged by `type`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ExternalMsg {
    /// One period's observation.
    Observation(ObservationMsg),
}

/// The external controller's torque for one step (zenoh `cmd/torque` payload; on the
/// WebSocket the same fields with `"type":"torque"`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TorqueCmd {
    /// The step the torque is for (the observation's k).
    pub k: u64,
    /// Torque (N·m); a non-finite value is refused.
    pub u: f64,
}

/// `GET …/stats` → `external`: how the external controller kept up with the loop.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExternalStats {
    /// Observations the loop published.
    #[serde(default)]
    pub observations: u64,
    /// Observations a subscriber lost (its queue was full).
    #[serde(default)]
    pub observation_drops: u64,
    /// Torques applied: they arrived for the current k before the deadline.
    #[serde(default)]
    pub commands: u64,
    /// Periods whose command was late or missing: the fallback was applied.
    #[serde(default)]
    pub fallbacks: u64,
    /// Commands for the current k that arrived after its deadline (ignored).
    #[serde(default)]
    pub late_commands: u64,
    /// Commands for any other k (ignored).
    #[serde(default)]
    pub stale_commands: u64,
    /// Second and later commands for a k already answered (ignored).
    #[serde(default)]
    pub duplicate_commands: u64,
    /// Round trip, observation published → torque received by the server (µs), over
    /// every command for the current period (in time or late).
    #[serde(default)]
    pub rtt_us: Percentiles,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observation_wire_form() {
        let m = ExternalMsg::Observation(ObservationMsg {
            v: 1,
            session: "s".into(),
            k: 3,
            t: 0.003,
            y: [0.1, 1.5],
            x_hat: None,
            r: [0.0; 4],
            server_ns: 9,
        });
        let s = serde_json::to_string(&m).unwrap();
        assert!(s.starts_with(r#"{"type":"observation","v":1,"session":"s","k":3,"#));
        assert!(!s.contains("x_hat"));
        assert_eq!(serde_json::from_str::<ExternalMsg>(&s).unwrap(), m);
        let c: TorqueCmd = serde_json::from_str(r#"{"k":4,"u":-0.5}"#).unwrap();
        assert_eq!(c, TorqueCmd { k: 4, u: -0.5 });
        assert!(serde_json::from_str::<TorqueCmd>(r#"{"k":4,"u":1,"x":0}"#).is_err());
    }
}
