//! System identification: the request options and the result of fitting the model's base
//! parameters to a recorded run (`pendulab_control::identify` computes it).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::params::PendulumParams;

/// The base parameters, in the order of the regressor's columns.
pub const BASE_NAMES: [&str; 9] = [
    "M11",
    "M22",
    "m2r2",
    "m1r1_m2l1",
    "ir",
    "d1",
    "d2",
    "cf1",
    "cf2",
];

/// How to identify (every field optional).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct IdentifyOptions {
    /// Half-width of the Savitzky–Golay window the angles are differentiated in (s),
    /// 0.005 <= half_window_s <= 0.5; default 0.04.
    pub half_window_s: f64,
    /// The measurements' delay behind the torque (s), 0 <= delay_s <= 0.1; `None`: the
    /// delay in [0, max_delay_s] with the smallest residual, on the sampling grid.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delay_s: Option<f64>,
    /// The longest delay the scan tries (s), 0 <= max_delay_s <= 0.1; default 0.01.
    pub max_delay_s: f64,
    /// A parameter counts as excited when its standard error is below this fraction of its
    /// scale (the prior's magnitude, or a floor), 0 < rel_std_limit <= 1; default 0.1.
    pub rel_std_limit: f64,
    /// A joint's rows enter the fit only while it moves at least this fast (rad/s),
    /// 0 <= min_speed_rad_s <= 10; default 0.1: near rest Coulomb friction sticks.
    pub min_speed_rad_s: f64,
    /// Points of the predicted-versus-measured series in the result, 2 <= n <= 100000;
    /// default 2000.
    pub series_points: usize,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        Self {
            half_window_s: 0.025,
            delay_s: None,
            max_delay_s: 0.01,
            rel_std_limit: 0.1,
            min_speed_rad_s: 0.1,
            series_points: 2000,
        }
    }
}

impl IdentifyOptions {
    /// Checks each field's range; the error names the field and the rule.
    pub fn validate(&self) -> Result<(), String> {
        let in_range = |v: f64, lo: f64, hi: f64| v.is_finite() && v >= lo && v <= hi;
        if !in_range(self.half_window_s, 0.005, 0.5) {
            return Err("half_window_s: must be within [0.005, 0.5] s".into());
        }
        if let Some(d) = self.delay_s {
            if !in_range(d, 0.0, 0.1) {
                return Err("delay_s: must be within [0, 0.1] s".into());
            }
        }
        if !in_range(self.max_delay_s, 0.0, 0.1) {
            return Err("max_delay_s: must be within [0, 0.1] s".into());
        }
        if !(self.rel_std_limit.is_finite()
            && self.rel_std_limit > 0.0
            && self.rel_std_limit <= 1.0)
        {
            return Err("rel_std_limit: must be within (0, 1]".into());
        }
        if !in_range(self.min_speed_rad_s, 0.0, 10.0) {
            return Err("min_speed_rad_s: must be within [0, 10] rad/s".into());
        }
        if !(2..=100_000).contains(&self.series_points) {
            return Err("series_points: must be within [2, 100000]".into());
        }
        Ok(())
    }
}

/// One base parameter's estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BaseEstimate {
    /// Its name (one of [`BASE_NAMES`]).
    pub name: String,
    /// What it is, with its unit.
    pub meaning: String,
    /// The value from the prior (the design model the fit started from).
    pub prior: f64,
    /// The estimate; the prior when not identified.
    pub value: f64,
    /// The standard error (corrected for the residuals' autocorrelation); `None` when not
    /// identified.
    pub std_err: Option<f64>,
    /// Whether the run determined it (it was fitted and passed the excitation rule).
    pub identified: bool,
    /// Why it was not identified, when it was not.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// Predicted versus measured torque at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FitPoint {
    /// Time (s).
    pub t: f64,
    /// Measured (filtered) torque at O (N·m).
    pub u1: f64,
    /// The identified model's torque at O from the filtered motion (N·m).
    pub u1_fit: f64,
    /// Measured (filtered) torque at A (N·m); 0 for the passive joint.
    pub u2: f64,
    /// The identified model's torque at A (N·m).
    pub u2_fit: f64,
}

/// The result of identifying a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Identification {
    /// The base parameters, in the order of [`BASE_NAMES`].
    pub base: Vec<BaseEstimate>,
    /// The parameter block to PATCH into a session's design model (`params`).
    pub params: PendulumParams,
    /// Physical parameters the base parameters cannot separate, held at the prior.
    pub held_at_prior: Vec<String>,
    /// Condition number of the column-scaled regressor of the identified parameters.
    pub condition_number: f64,
    /// RMS torque residual at O and at A (N·m).
    pub rms_residual_nm: [f64; 2],
    /// RMS of the measured torque at O and at A (N·m), to judge the residual by.
    pub rms_torque_nm: [f64; 2],
    /// The delay of the measurements behind the torque that was used (s).
    pub delay_s: f64,
    /// Whether the torque at A was recorded (otherwise the joint is taken as passive).
    pub joint2_torque_recorded: bool,
    /// Regressor rows fitted (one per joint and instant while the joint moved).
    pub rows: usize,
    /// Predicted versus measured torque, evenly thinned.
    pub series: Vec<FitPoint>,
}

/// Where an identification job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Fitting.
    Running,
    /// Finished with a result.
    Done,
    /// Refused by the fit (too short, not excited, not physical); `error` says why.
    Failed,
    /// Cancelled by a client or by the server's shutdown.
    Cancelled,
}

/// One parameter the fit could not identify, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Refusal {
    /// The base parameter (one of [`BASE_NAMES`]), or `run` for the run as a whole.
    pub field: String,
    /// Why.
    pub message: String,
}

/// `POST /api/v1/runs/{id}/identify` and `GET /api/v1/identify/{job}`: an identification
/// job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct IdentifyJob {
    /// Job id.
    pub id: String,
    /// The run it identifies.
    pub run_id: String,
    /// Where it is.
    pub state: JobState,
    /// Fraction done, 0–1.
    pub progress: f64,
    /// The options it runs with.
    pub options: IdentifyOptions,
    /// The result, once `done`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub result: Option<Identification>,
    /// Why it failed, once `failed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The parameters it could not identify, once `failed` for want of excitation.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub refused: Vec<Refusal>,
}
