//! The trajectory swing-up's settings: an optimised swing-up trajectory on the design
//! model, time-varying LQR tracking along it, and the LQR catch at the top. Implemented by
//! `pendulab_control::trajopt`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{join, Bound, Validate, ValidationErrors};

/// Weights of the trajectory optimisation (iLQR on the design model, from hanging at rest
/// to upright at rest), of the tracking TVLQR along it and of the LQR at the top.
///
/// The optimisation minimises, over the horizon's periods k (Ts each),
///
/// ```text
/// Σ_k Ts (torque_weight u_k² + velocity_weight |q̇_k|² + goal_weight |x_k − x*|²)
///   + smoothness_weight Σ_k (u_k − u_{k−1})² + final_weight |x_N − x*|²
/// ```
///
/// with q̇ = (ω1, ω2 − ω1) the joint speeds and x* upright at rest, under |u| ≤ `u_max_nm`
/// less a margin the tracking feedback keeps. The plan depends only on the design model,
/// Ts and these settings, and is computed once per configuration.
///
/// In a session or batch run (`{"controller": {"kind": "trajectory_swing_up", ...}}`) the
/// run starts hanging at rest; the θ2 envelope, wrapped, guards the balance after the
/// hand-off, as for `swing_up`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TrajectorySwingUpSpec {
    /// Length of the planned swing-up (s), 0.5 <= value <= 20; after it the LQR at the
    /// top holds the pendulum.
    #[serde(default = "default_horizon")]
    #[schemars(range(min = 0.5, max = 20.0))]
    pub horizon_s: f64,
    /// Weight of u² (per N²·m²·s), 0 <= value <= 1e6.
    #[serde(default = "default_torque_weight")]
    #[schemars(range(min = 0.0, max = 1.0e6))]
    pub torque_weight: f64,
    /// Weight of (u_k − u_{k−1})² (per N²·m²): what keeps the torque smooth, 0 <= value <= 1e9.
    #[serde(default = "default_smoothness_weight")]
    #[schemars(range(min = 0.0, max = 1.0e9))]
    pub smoothness_weight: f64,
    /// Weight of the joint speeds' |q̇|² (per rad²/s), 0 <= value <= 1e6.
    #[serde(default = "default_velocity_weight")]
    #[schemars(range(min = 0.0, max = 1.0e6))]
    pub velocity_weight: f64,
    /// Weight of |x − x*|² along the way (per s): how hard the plan hurries to the top,
    /// 0 <= value <= 1e6.
    #[serde(default = "default_goal_weight")]
    #[schemars(range(min = 0.0, max = 1.0e6))]
    pub goal_weight: f64,
    /// Weight of |x_N − x*|² at the end of the horizon, 0 < value <= 1e9.
    #[serde(default = "default_final_weight")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub final_weight: f64,
    /// Most iLQR iterations, 1..=2000.
    #[serde(default = "default_iterations")]
    #[schemars(range(min = 1, max = 2000))]
    pub iterations: u32,
    /// Diagonal of the tracking and catch LQRs' state weight Q on (θ1, ω1, θ2, ω2),
    /// each 0 <= value <= 1e9, not all zero.
    #[serde(default = "default_tracking_q")]
    pub tracking_q: [f64; 4],
    /// The tracking and catch LQRs' input weight R, 0 < value <= 1e9.
    #[serde(default = "default_tracking_r")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub tracking_r: f64,
    /// Motor torque limit |u| ≤ u_max (N·m), 0 < value <= 1e4; the effective limit is the
    /// smaller of this and `loop.u_max`.
    #[serde(default = "default_u_max")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e4))]
    pub u_max_nm: f64,
    /// Share of the torque limit the plan may use, 0.1 <= value <= 1; the rest is left to
    /// the tracking feedback.
    #[serde(default = "default_plan_share")]
    #[schemars(range(min = 0.1, max = 1.0))]
    pub plan_share: f64,
    /// Steer on the plant's true state (simulation only) instead of the EKF estimate.
    #[serde(default)]
    pub use_true_state: bool,
}

impl Default for TrajectorySwingUpSpec {
    fn default() -> Self {
        Self {
            horizon_s: default_horizon(),
            torque_weight: default_torque_weight(),
            smoothness_weight: default_smoothness_weight(),
            velocity_weight: default_velocity_weight(),
            goal_weight: default_goal_weight(),
            final_weight: default_final_weight(),
            iterations: default_iterations(),
            tracking_q: default_tracking_q(),
            tracking_r: default_tracking_r(),
            u_max_nm: default_u_max(),
            plan_share: default_plan_share(),
            use_true_state: false,
        }
    }
}

fn default_horizon() -> f64 {
    3.0
}
fn default_torque_weight() -> f64 {
    1.0
}
fn default_smoothness_weight() -> f64 {
    1.0e4
}
fn default_velocity_weight() -> f64 {
    0.1
}
fn default_goal_weight() -> f64 {
    1.0
}
fn default_final_weight() -> f64 {
    1.0e4
}
fn default_iterations() -> u32 {
    500
}
fn default_tracking_q() -> [f64; 4] {
    [10.0, 1.0, 10.0, 1.0]
}
fn default_tracking_r() -> f64 {
    1.0
}
fn default_u_max() -> f64 {
    6.0
}
fn default_plan_share() -> f64 {
    0.8
}

impl Validate for TrajectorySwingUpSpec {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        e.range(
            &f("horizon_s"),
            self.horizon_s,
            Bound::Incl(0.5),
            Bound::Incl(20.0),
        );
        for (name, v, hi) in [
            ("torque_weight", self.torque_weight, 1.0e6),
            ("smoothness_weight", self.smoothness_weight, 1.0e9),
            ("velocity_weight", self.velocity_weight, 1.0e6),
            ("goal_weight", self.goal_weight, 1.0e6),
        ] {
            e.range(&f(name), v, Bound::Incl(0.0), Bound::Incl(hi));
        }
        e.range(
            &f("final_weight"),
            self.final_weight,
            Bound::Excl(0.0),
            Bound::Incl(1.0e9),
        );
        if self.iterations == 0 || self.iterations > 2000 {
            e.push(f("iterations"), "must satisfy 1 <= value <= 2000");
        }
        for (i, q) in self.tracking_q.iter().enumerate() {
            e.range(
                &f(&format!("tracking_q[{i}]")),
                *q,
                Bound::Incl(0.0),
                Bound::Incl(1.0e9),
            );
        }
        if self.tracking_q.iter().all(|q| *q == 0.0) {
            e.push(f("tracking_q"), "must not be all zero");
        }
        e.range(
            &f("tracking_r"),
            self.tracking_r,
            Bound::Excl(0.0),
            Bound::Incl(1.0e9),
        );
        e.range(
            &f("u_max_nm"),
            self.u_max_nm,
            Bound::Excl(0.0),
            Bound::Incl(1.0e4),
        );
        e.range(
            &f("plan_share"),
            self.plan_share,
            Bound::Incl(0.1),
            Bound::Incl(1.0),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_fill_in_and_bounds_name_the_field() {
        let s: TrajectorySwingUpSpec = serde_json::from_str(r#"{"horizon_s":2.5}"#).unwrap();
        assert_eq!(s.horizon_s, 2.5);
        assert_eq!(s.tracking_r, TrajectorySwingUpSpec::default().tracking_r);
        assert!(s.validate().is_ok());
        assert!(serde_json::from_str::<TrajectorySwingUpSpec>(r#"{"horizon":2}"#).is_err());
        let bad = TrajectorySwingUpSpec {
            horizon_s: 0.1,
            tracking_q: [0.0; 4],
            iterations: 0,
            ..TrajectorySwingUpSpec::default()
        };
        let err = bad.validate().unwrap_err().to_string();
        for field in ["horizon_s", "tracking_q", "iterations"] {
            assert!(err.contains(field), "{err}");
        }
    }
}
