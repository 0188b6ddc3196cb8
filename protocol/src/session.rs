//! The server's session and run documents: what `/api/v1/sessions` and `/api/v1/runs`
//! take and return, and the RFC 9457 problem body of every error.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::actuator::{ActuatorSpec, DisturbanceSpec};
pub use crate::timing::Percentiles;
use crate::validate::FieldError;
use crate::{
    Analysis, ControllerSpec, LoopSpec, Maneuver, PendulumParams, PlantParams, RunConfig,
    RunSummary, SensorSpec, State,
};

/// Where a session is in its life: idle → running ⇄ paused → finished | stopped | faulted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum SessionState {
    /// Configured, not running; the configuration may change.
    Idle = 0,
    /// The control loop runs.
    Running,
    /// The loop is held: no steps, no torque commands (the simulated plant is frozen).
    Paused,
    /// The maneuver ran its whole duration.
    Finished,
    /// Someone (or the server's shutdown) stopped it; torque was set to zero.
    Stopped,
    /// Divergence, a non-finite number or the safety envelope ended it; torque was set to zero.
    Faulted,
}

impl SessionState {
    /// Every state, in lifecycle order (for metrics and docs).
    pub const ALL: [SessionState; 6] = [
        SessionState::Idle,
        SessionState::Running,
        SessionState::Paused,
        SessionState::Finished,
        SessionState::Stopped,
        SessionState::Faulted,
    ];

    /// The state of a code `state as u8`; an unknown code reads as faulted (the safe side).
    pub fn from_code(code: u8) -> SessionState {
        SessionState::ALL
            .get(code as usize)
            .copied()
            .unwrap_or(SessionState::Faulted)
    }

    /// The name, as on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            SessionState::Idle => "idle",
            SessionState::Running => "running",
            SessionState::Paused => "paused",
            SessionState::Finished => "finished",
            SessionState::Stopped => "stopped",
            SessionState::Faulted => "faulted",
        }
    }

    /// Parses the wire name.
    pub fn parse(s: &str) -> Option<SessionState> {
        SessionState::ALL.into_iter().find(|st| st.as_str() == s)
    }

    /// Whether the run of this state has ended (finished, stopped or faulted).
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            SessionState::Finished | SessionState::Stopped | SessionState::Faulted
        )
    }
}

/// `POST /api/v1/sessions`: every part optional. On the wire the body is merged (RFC 7396)
/// over the `preset` (default `table1`), so a part may be partial too (`{"params":{"m2":0.1}}`);
/// a controller of another `kind` replaces the preset's controller.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSession {
    /// The configuration the body is merged over: `table1` (the default) or `figure6`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// Which plant the session drives: `"simulated"` (the default) or
    /// `{"kind":"device","device":ID}` (a registered rig).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant: Option<crate::rig::PlantSpec>,
    /// The pendulum.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub params: Option<PendulumParams>,
    /// The controller.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<ControllerSpec>,
    /// The maneuver.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub maneuver: Option<Maneuver>,
    /// The simulated sensors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor: Option<SensorSpec>,
    /// Loop timing and safety.
    #[serde(rename = "loop", default, skip_serializing_if = "Option::is_none")]
    pub loop_: Option<LoopSpec>,
    /// The motor's response and torque noise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actuator: Option<ActuatorSpec>,
    /// Torque pulses on the simulated plant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<DisturbanceSpec>,
    /// Wall-clock pacing, 0.01..=100: 1.0 runs in real time, 2.0 twice as fast.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.01, max = 100.0))]
    pub real_time_factor: Option<f64>,
    /// Which transports may command the session besides HTTP and the WebSocket.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub commands: Option<SessionCommands>,
}

/// Which transports may send a session commands (e-stop, torque, reference) besides its
/// owner's HTTP requests and WebSocket: zenoh puts carry no token, so they are off until
/// the owner turns them on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionCommands {
    /// Accept `pendulab/<node>/sessions/<id>/cmd/*` puts over zenoh (default false).
    #[serde(default)]
    pub zenoh: bool,
}

/// What `PATCH /api/v1/sessions/{id}` (RFC 7396 merge patch) changes: a session's whole
/// configuration and pacing. The patch names only what changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    /// The pendulum.
    pub params: PendulumParams,
    /// The controller (a patch with another `kind` replaces it).
    pub controller: ControllerSpec,
    /// The maneuver; while running only its final θ1 may change.
    pub maneuver: Maneuver,
    /// The simulated sensors.
    pub sensor: SensorSpec,
    /// Loop timing and safety.
    #[serde(rename = "loop")]
    pub loop_: LoopSpec,
    /// The truth a simulated plant integrates, when it is not `params`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant: Option<PlantParams>,
    /// The motor's response and torque noise.
    #[serde(default, skip_serializing_if = "ActuatorSpec::is_ideal")]
    pub actuator: ActuatorSpec,
    /// Torque pulses on a simulated plant.
    #[serde(default, skip_serializing_if = "DisturbanceSpec::is_empty")]
    pub disturbance: DisturbanceSpec,
    /// Wall-clock pacing, 0.01..=100.
    #[schemars(range(min = 0.01, max = 100.0))]
    pub real_time_factor: f64,
    /// Which transports besides HTTP may command the session (may change at any time).
    #[serde(default)]
    pub commands: SessionCommands,
}

impl SessionConfig {
    /// The run configuration part.
    pub fn run_config(&self) -> RunConfig {
        RunConfig {
            params: self.params,
            controller: self.controller.clone(),
            maneuver: self.maneuver.clone(),
            sensor: self.sensor.clone(),
            loop_: self.loop_.clone(),
            plant: self.plant,
            actuator: self.actuator.clone(),
            disturbance: self.disturbance.clone(),
        }
    }

    /// A configuration, its pacing and its command transports.
    pub fn new(config: RunConfig, real_time_factor: f64, commands: SessionCommands) -> Self {
        SessionConfig {
            params: config.params,
            controller: config.controller,
            maneuver: config.maneuver,
            sensor: config.sensor,
            loop_: config.loop_,
            plant: config.plant,
            actuator: config.actuator,
            disturbance: config.disturbance,
            real_time_factor,
            commands,
        }
    }
}

/// A session as the API shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionInfo {
    /// Schema version.
    pub v: u32,
    /// Session id.
    pub id: String,
    /// Current state.
    pub state: SessionState,
    /// Why the last run ended, when it stopped or faulted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The plant kind (`simulated`, `device`).
    pub plant: String,
    /// Wall-clock pacing factor.
    pub real_time_factor: f64,
    /// The configuration the next (or current) run uses.
    pub config: RunConfig,
    /// The current or last run, if any since the last reset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_id: Option<String>,
    /// Creation time (ms since the Unix epoch).
    pub created_at_ms: i64,
    /// Who owns it: the name of the token that created it (`anonymous` without auth).
    #[serde(default = "anonymous")]
    pub owner: String,
    /// Which transports besides HTTP may command it.
    #[serde(default)]
    pub commands: SessionCommands,
}

fn anonymous() -> String {
    ANONYMOUS.to_string()
}

/// The owner of sessions made without auth (`--no-auth`, or before auth existed).
pub const ANONYMOUS: &str = "anonymous";

/// `GET /api/v1/sessions`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionList {
    /// The sessions of this page, oldest first.
    pub sessions: Vec<SessionInfo>,
    /// How many sessions there are in all.
    #[serde(default)]
    pub total: usize,
}

/// `GET .../state`: the latest frame of the loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionFrame {
    /// Schema version.
    pub v: u32,
    /// Session state when the frame was read.
    pub state: SessionState,
    /// Step index of the frame (absent before the first step).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k: Option<u64>,
    /// Simulated time of the frame (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<f64>,
    /// True (or best reported) state.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x: Option<State>,
    /// Estimate the controller used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_hat: Option<State>,
    /// Measured angles.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y: Option<[f64; 2]>,
    /// Reference.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r: Option<State>,
    /// Applied torque (N·m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u: Option<f64>,
}

/// `GET .../stats`: how well the loop keeps time.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionStats {
    /// Schema version.
    pub v: u32,
    /// Control periods executed.
    pub steps: u64,
    /// Wall time the loop has been running, pauses excluded (s).
    pub wall_s: f64,
    /// Target wall-clock period Ts / real_time_factor (µs).
    pub target_period_us: f64,
    /// Time between consecutive step starts (µs).
    pub period_us: Percentiles,
    /// How late each step started after its deadline (µs).
    pub lateness_us: Percentiles,
    /// Steps that ended after their period was over, or periods skipped entirely.
    pub deadline_misses: u64,
    /// Periods given up after the loop fell too far behind to catch up (not steps; a
    /// rig gives up every period it misses).
    #[serde(default)]
    pub skipped_periods: u64,
    /// Frames dropped for telemetry consumers (full queue, busy latest-frame slot).
    pub queue_drops: u64,
    /// Sample batches waiting for the recorder (never dropped).
    pub recorder_backlog: u64,
    /// The external controller's counters and round-trip latency (external runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub external: Option<crate::external::ExternalStats>,
}

/// `POST /api/v1/runs/simulate`: run a session's configuration, or a given one, as fast as possible.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SimulateRequest {
    /// Run this session's current configuration (the run is listed under the session).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session: Option<String>,
    /// Or a preset (`table1`, `figure6`) that `config` is merged over (RFC 7396).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// Or run this configuration, merged over the preset (default Table 1): a part may be
    /// partial.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<RunConfig>,
}

/// The result of a batch run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SimulateResponse {
    /// Schema version.
    pub v: u32,
    /// Id of the recorded run.
    pub run_id: String,
    /// How it went.
    pub summary: RunSummary,
}

/// A recorded run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RunInfo {
    /// Schema version.
    pub v: u32,
    /// Run id.
    pub id: String,
    /// The session it ran in, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session_id: Option<String>,
    /// `batch` (as fast as possible) or `real_time`.
    pub kind: String,
    /// The plant kind.
    pub plant: String,
    /// `running`, `paused`, `finished`, `stopped` or `faulted`.
    pub state: SessionState,
    /// Why it stopped or faulted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Start (ms since the Unix epoch).
    pub started_at_ms: i64,
    /// End (ms since the Unix epoch), once ended.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ended_at_ms: Option<i64>,
    /// Samples recorded.
    pub samples: u64,
    /// The full configuration it ran with.
    pub config: RunConfig,
    /// Its summary, once ended.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub summary: Option<RunSummary>,
}

/// `GET /api/v1/runs`: one page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RunList {
    /// The runs on this page, newest first.
    pub runs: Vec<RunInfo>,
    /// Runs matching the filter, all pages.
    pub total: u64,
    /// Page size asked for.
    pub limit: u64,
    /// Runs skipped before this page.
    pub offset: u64,
}

/// `POST /api/v1/analysis`: the linear analysis of a configuration at one equilibrium.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct AnalysisRequest {
    /// The configuration (missing parts are Table 1).
    #[serde(default)]
    pub config: RunConfig,
    /// The equilibrium's θ1 (rad); default: the maneuver's initial θ1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta1: Option<f64>,
}

/// Re-exported so API clients need one import for the analysis document.
pub type AnalysisResponse = Analysis;

/// An RFC 9457 problem document (`application/problem+json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Problem {
    /// A URI naming the kind of problem.
    #[serde(rename = "type")]
    pub type_: String,
    /// Short summary of the kind.
    pub title: String,
    /// HTTP status code.
    pub status: u16,
    /// What went wrong this time.
    pub detail: String,
    /// For validation problems: each broken rule, naming its field.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<FieldError>,
    /// For state conflicts: the session's current state.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<SessionState>,
    /// For an ambiguous shortened id: the ids it starts.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub candidates: Vec<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_round_trips_through_its_code() {
        for (i, st) in SessionState::ALL.iter().enumerate() {
            assert_eq!(*st as u8 as usize, i, "ALL is in declaration order");
            assert_eq!(SessionState::from_code(*st as u8), *st);
        }
        assert_eq!(SessionState::from_code(200), SessionState::Faulted);
    }
}
