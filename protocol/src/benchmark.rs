//! A field benchmark as a study: which RealAIGym pendubot board to run with which
//! controller (a study's `benchmark`), and the board's table (its summary's `benchmark`).
//! Run by `pendulab_control::benchmark::runner`; the boards are described in
//! docs/benchmarks.md.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::controller::ControllerSpec;
use crate::validate::{join, Validate, ValidationErrors};

/// Each board's name and how many runs it has (realaigym.md §1, §4).
pub const BOARDS: [(&str, u64); 4] = [
    ("sim-v1", 1),
    ("sim-v2", 1),
    ("robust-v1", 672),
    ("robust-v2", 722),
];

/// Runs of the board `name`, if it is one.
pub fn board_runs(name: &str) -> Option<u64> {
    BOARDS.iter().find(|(n, _)| *n == name).map(|(_, r)| *r)
}

/// A board to run: each of its runs is one point of the study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BenchmarkRequest {
    /// `sim-v1`, `sim-v2`, `robust-v1` or `robust-v2`.
    pub board: String,
    /// The controller, designed on the board's nominal model: `trajectory_swing_up` or
    /// `swing_up`; default the trajectory swing-up with the board's own settings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller: Option<ControllerSpec>,
    /// Base seed of the robustness runs' noise and pulses; default 0.
    #[serde(default)]
    pub seed: u64,
}

impl Validate for BenchmarkRequest {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        if board_runs(&self.board).is_none() {
            let names: Vec<&str> = BOARDS.iter().map(|(n, _)| *n).collect();
            e.push(
                join(prefix, "board"),
                format!(
                    "unknown board `{}`: must be one of {}",
                    self.board,
                    names.join(", ")
                ),
            );
        }
        if let Some(c) = &self.controller {
            let f = join(prefix, "controller");
            match c {
                ControllerSpec::SwingUp(_) | ControllerSpec::TrajectorySwingUp(_) => {
                    c.validate_into(&f, e)
                }
                _ => e.push(
                    join(&f, "kind"),
                    "must be trajectory_swing_up or swing_up (a board starts hanging)",
                ),
            }
        }
    }
}

/// One robustness family's line of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FamilyRow {
    /// The leaderboard's column name (`Model`, `Velocity Noise`, …).
    pub family: String,
    /// Successful runs, or for the noise families levels with more than half successes.
    pub passed: u64,
    /// Runs, or levels.
    pub out_of: u64,
    /// passed / out_of.
    pub fraction: f64,
}

/// A simulation board's metrics, in the leaderboard's units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BoardMetrics {
    /// Swing-up time (s).
    pub swingup_time_s: f64,
    /// Whether it swung up and stayed.
    pub success: bool,
    /// max |u| (N·m).
    pub max_tau_nm: f64,
    /// Σ |Δq u| (J).
    pub energy_j: f64,
    /// Σ |u| Δt (N·m·s).
    pub integrated_tau_nm_s: f64,
    /// Σ u² Δt.
    pub torque_cost: f64,
    /// std(Δu) (N·m).
    pub tau_smoothness_nm: f64,
    /// Σ |q̇|² Δt.
    pub velocity_cost: f64,
}

/// A board's table: the RealAI score and metrics, or the families and their mean.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BenchmarkTable {
    /// The board.
    pub board: String,
    /// The RealAI score (simulation boards) or the robustness score R.
    pub score: f64,
    /// A simulation board's metrics.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metrics: Option<BoardMetrics>,
    /// A robustness board's families, in the leaderboard's order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub families: Vec<FamilyRow>,
}
