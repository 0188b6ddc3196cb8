//! The per-point quantities a design study is plotted and summarized by, and how the
//! points of one cell become one number: the vocabulary the study command, its plots and
//! the command line share.

use pendulab_control::study::needed_torque;
use pendulab_protocol::study::PointResult;

/// A per-point quantity to plot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// The torque a point needs: its bisected min u_max, else the max |u| of a success;
    /// none for a failure.
    Torque,
    /// Largest |u| applied (any point that ran).
    MaxAbsU,
    /// RMS of u.
    RmsU,
    /// Largest controllability condition number along the path.
    Cond,
    /// 1 for a success, 0 otherwise (as a mean: the success fraction).
    Success,
    /// 1 for a run that faulted (left the envelope, or could not be designed), else 0 (as a
    /// mean: the divergence fraction).
    Diverged,
    /// θ1 settling time.
    Settling,
    /// ∫|u ω1| dt, the work the motor moves either way.
    AbsWork,
}

/// How the points of one cell (or one x of one line) become one number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Agg {
    /// The mean over the points that have the metric.
    Mean,
    /// The largest.
    Max,
    /// The smallest.
    Min,
}

/// The metric's value at one point (`None`: infeasible or not measured).
pub fn metric_of(m: Metric, r: &PointResult) -> Option<f64> {
    match m {
        Metric::Success => {
            return Some(
                r.metrics
                    .as_ref()
                    .map_or(0.0, |x| f64::from(u8::from(x.success))),
            )
        }
        // A point that could not be designed counts as diverged: it never balanced.
        Metric::Diverged => {
            return Some(
                r.metrics
                    .as_ref()
                    .map_or(1.0, |x| f64::from(u8::from(x.diverged))),
            )
        }
        _ => {}
    }
    let x = r.metrics.as_ref()?;
    match m {
        Metric::Torque => needed_torque(x),
        Metric::MaxAbsU => Some(x.max_abs_u_nm),
        Metric::RmsU => Some(x.rms_u_nm),
        Metric::Cond => Some(x.max_controllability_cond).filter(|c| c.is_finite()),
        Metric::Settling => x.settling_time_s,
        Metric::AbsWork => Some(x.motor_abs_work_j),
        Metric::Success | Metric::Diverged => None,
    }
}
