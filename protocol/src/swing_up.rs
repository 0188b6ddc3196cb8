//! The swing-up controller's tuning: energy pumping from hanging, then the LQR catch
//! (the paper's future work, §6). Implemented by `pendulab_control::swing_up`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{join, Bound, Validate, ValidationErrors};
use crate::{Mat2, Mat4, State};

/// Gains of the energy law, the balance LQR, the catch region and the torque limit.
///
/// Swing-up: energy regulation through the pendubot's passivity, Ė = u ω1 − P_d
/// (Fantoni, Lozano & Spong, IEEE TAC 45(4), 2000; Åström & Furuta, Automatica 36, 2000):
/// u = sat(−k_e (E − E_top) ω1 − k_p (θ1 − π/2) − k_v ω1). Balance: the discrete LQR at
/// θ1 = π/2 (eqs. 27–30, weights ρ, η and a speed weight). The catch region is the level
/// set (x − x*)ᵀS(x − x*) < `catch_level` of the Riccati solution S; the loop swings up
/// again only when the cost leaves `release_level` (> `catch_level`), so it cannot chatter.
///
/// In a session or batch run (`{"controller": {"kind": "swing_up", ...}}`) the safety
/// envelope `loop.theta2_limit_rad` (θ2 wrapped) guards the balance once the catch has
/// brought the state within 1° and 0.2 rad/s of upright; while pumping, and while a catch
/// converges, the envelope is the torque limit, finite numbers and the release level. The
/// effective torque limit is the smaller of `u_max_nm` and `loop.u_max`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SwingUpSpec {
    /// k_e: energy gain (N·m per J per rad/s): u = −k_e Ẽ ω1 pumps energy in while E is
    /// below the upright energy and takes it out above.
    #[serde(default = "default_k_e")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub k_e: f64,
    /// k_p: a weak spring pulling link 1 toward upright (N·m/rad); 0 is pure energy control.
    #[serde(default = "default_k_p")]
    #[schemars(range(min = 0.0, max = 1.0e9))]
    pub k_p: f64,
    /// k_v: damping on ω1 (N·m·s/rad); 0 by default (it fights the pumping).
    #[serde(default = "default_k_v")]
    #[schemars(range(min = 0.0, max = 1.0e9))]
    pub k_v: f64,
    /// ρ of the balance LQR's Q1 = ρHᵀH (eq. 30).
    #[serde(default = "default_rho")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub rho: f64,
    /// η = Q2 of the balance LQR (eq. 42).
    #[serde(default = "default_eta")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub eta: f64,
    /// Weight on ω1² and ω2² added to the balance LQR's Q1 = ρHᵀH. The paper's Q1 alone
    /// (weight 0) leaves S nearly singular (eigenvalues ~9·10⁴ … 0.1 for Table 1), so its
    /// level sets reach states far from upright; weight 1 makes the catch ellipsoid a true
    /// neighbourhood of x*.
    #[serde(default = "default_speed_weight")]
    #[schemars(range(min = 0.0, max = 1.0e9))]
    pub speed_weight: f64,
    /// Enter balance when (x − x*)ᵀS(x − x*) < this (S of eq. 27 at θ1 = π/2). The
    /// default 5000 is tuned for Table 1 (see `pendulab_control::swing_up`); S scales with
    /// the pendulum, so other rigs should check it.
    #[serde(default = "default_catch")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e12))]
    pub catch_level: f64,
    /// Leave balance (swing up again) when the cost exceeds this; must be > `catch_level`.
    #[serde(default = "default_release")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e12))]
    pub release_level: f64,
    /// Motor torque limit |u| ≤ u_max (N·m), applied in both modes.
    #[serde(default = "default_u_max")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e4))]
    pub u_max_nm: f64,
    /// EKF initial covariance for a run on noisy angles; default [`SwingUpSpec::EKF_P0`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p0: Option<Mat4>,
    /// EKF process noise; default [`SwingUpSpec::EKF_Q`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q: Option<Mat4>,
    /// EKF measurement noise; default the sensors' own variance, diag(σ1², σ2²) from
    /// `sensor.noise_std_rad` (at least 10⁻¹²).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r: Option<Mat2>,
    /// Where the run starts: hanging at rest (default) or the maneuver's `initial` state.
    #[serde(default)]
    pub start: SwingUpStart,
    /// Steer on the plant's true state (simulation only) instead of the EKF estimate.
    #[serde(default)]
    pub use_true_state: bool,
}

/// The initial state of a swing-up run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SwingUpStart {
    /// Hanging at rest, [−π/2, 0, −π/2, 0]: the maneuver's `initial` is ignored.
    #[default]
    Hanging,
    /// The maneuver's `initial` state, as given.
    Maneuver,
}

impl SwingUpSpec {
    /// The hanging rest state [−π/2, 0, −π/2, 0].
    pub const HANGING: State = [
        -std::f64::consts::FRAC_PI_2,
        0.0,
        -std::f64::consts::FRAC_PI_2,
        0.0,
    ];

    /// The EKF's measurement covariance: `r` when given, else the sensors' own variance
    /// diag(σ1², σ2²), floored at 10⁻¹² so a noise-free sensor keeps the filter defined.
    pub fn ekf_r(&self, noise_std_rad: [f64; 2]) -> Mat2 {
        self.r.unwrap_or_else(|| {
            let v = |s: f64| (s * s).max(1e-12);
            [[v(noise_std_rad[0]), 0.0], [0.0, v(noise_std_rad[1])]]
        })
    }

    /// Default EKF P0: confident in the start angles, not in the speeds.
    pub const EKF_P0: Mat4 = [
        [1e-4, 0.0, 0.0, 0.0],
        [0.0, 1e-2, 0.0, 0.0],
        [0.0, 0.0, 1e-4, 0.0],
        [0.0, 0.0, 0.0, 1e-2],
    ];
    /// Default EKF Q per 1 ms step: small, so speeds are filtered, not differenced. The
    /// paper's Q (eq. 43) passes σ/Ts ≈ 2 rad/s of encoder noise into ω, which the energy
    /// law (quadratic in ω) turns into torque noise.
    pub const EKF_Q: Mat4 = [
        [1e-8, 0.0, 0.0, 0.0],
        [0.0, 1e-4, 0.0, 0.0],
        [0.0, 0.0, 1e-8, 0.0],
        [0.0, 0.0, 0.0, 1e-4],
    ];
}

impl Default for SwingUpSpec {
    fn default() -> Self {
        Self {
            k_e: default_k_e(),
            k_p: default_k_p(),
            k_v: default_k_v(),
            rho: default_rho(),
            eta: default_eta(),
            speed_weight: default_speed_weight(),
            catch_level: default_catch(),
            release_level: default_release(),
            u_max_nm: default_u_max(),
            p0: None,
            q: None,
            r: None,
            start: SwingUpStart::Hanging,
            use_true_state: false,
        }
    }
}

fn default_k_e() -> f64 {
    3.0
}
fn default_k_p() -> f64 {
    0.1
}
fn default_k_v() -> f64 {
    0.0
}
fn default_rho() -> f64 {
    1.0
}
fn default_eta() -> f64 {
    10.0
}
fn default_speed_weight() -> f64 {
    1.0
}
fn default_catch() -> f64 {
    5000.0
}
fn default_release() -> f64 {
    15000.0
}
fn default_u_max() -> f64 {
    1.5
}

impl Validate for SwingUpSpec {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        for (name, v) in [("k_e", self.k_e), ("rho", self.rho), ("eta", self.eta)] {
            e.range(&f(name), v, Bound::Excl(0.0), Bound::Incl(1.0e9));
        }
        for (name, v) in [("k_p", self.k_p), ("k_v", self.k_v)] {
            e.range(&f(name), v, Bound::Incl(0.0), Bound::Incl(1.0e9));
        }
        e.range(
            &f("speed_weight"),
            self.speed_weight,
            Bound::Incl(0.0),
            Bound::Incl(1.0e9),
        );
        e.range(
            &f("catch_level"),
            self.catch_level,
            Bound::Excl(0.0),
            Bound::Incl(1.0e12),
        );
        e.range(
            &f("release_level"),
            self.release_level,
            Bound::Excl(0.0),
            Bound::Incl(1.0e12),
        );
        if self.catch_level.is_finite()
            && self.release_level.is_finite()
            && self.release_level <= self.catch_level
        {
            e.push(
                f("release_level"),
                "must be > catch_level (hysteresis, so the mode cannot chatter)",
            );
        }
        e.range(
            &f("u_max_nm"),
            self.u_max_nm,
            Bound::Excl(0.0),
            Bound::Incl(1.0e4),
        );
        if let Some(p0) = &self.p0 {
            e.covariance(&f("p0"), p0, false);
        }
        if let Some(q) = &self.q {
            e.covariance(&f("q"), q, false);
        }
        if let Some(r) = &self.r {
            e.covariance(&f("r"), r, true);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_fill_in_and_unknown_fields_are_rejected() {
        let s: SwingUpSpec = serde_json::from_str(r#"{"u_max_nm":2.5}"#).unwrap();
        assert_eq!(s.u_max_nm, 2.5);
        assert_eq!(s.k_e, SwingUpSpec::default().k_e);
        assert!(s.validate().is_ok());
        let e = serde_json::from_str::<SwingUpSpec>(r#"{"umax":2}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `umax`"), "{e}");
    }

    #[test]
    fn hysteresis_and_bounds_name_the_field() {
        let s = SwingUpSpec {
            catch_level: 10.0,
            release_level: 5.0,
            k_e: 0.0,
            ..Default::default()
        };
        let err = s.validate().unwrap_err();
        let fields: Vec<_> = err.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["k_e", "release_level"]);
    }
}
