//! Which controller closes the loop, and its tuning (paper §3).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::excite::ExciteSpec;
use crate::swing_up::SwingUpSpec;
use crate::trajectory_swing_up::TrajectorySwingUpSpec;
use crate::validate::{join, Bound, Validate, ValidationErrors};
use crate::{Mat2, Mat4};

/// Sensor error used by the paper for both encoders (eq. 44): π/1620 rad.
pub const PAPER_SENSOR_ERROR: f64 = std::f64::consts::PI / 1620.0;

/// The controller of a session or run, tagged by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ControllerSpec {
    /// Gain-scheduled discrete LQR fed the true state (eqs. 26–30).
    Lqr(LqrSpec),
    /// LQG: the same LQR fed the EKF's estimate from noisy angles (eqs. 31–40).
    Lqg(LqgSpec),
    /// Classical state feedback with gains from Ackermann's formula, scheduled like LQR.
    PolePlacement(PolePlacementSpec),
    /// A constant torque, no feedback.
    OpenLoop(OpenLoopSpec),
    /// The operator's own controller, in the loop over the network: each period the server
    /// publishes y_k (and x̂_k) and waits up to `deadline_us` for u_k.
    External(ExternalSpec),
    /// Energy-based swing-up from hanging, then the LQR catch at upright with hysteresis
    /// (the paper's future work, §6); no gain schedule, no reference path.
    SwingUp(SwingUpSpec),
    /// A swing-up trajectory optimised on the design model (iLQR, smooth torque), tracked
    /// by time-varying LQR, then the LQR catch at upright; no gain schedule.
    TrajectorySwingUp(TrajectorySwingUpSpec),
    /// An excitation for identification from hanging: a multisine, a chirp or a wide
    /// swing, within the torque limit and the envelope; no feedback to a reference.
    Excitation(ExciteSpec),
}

impl Default for ControllerSpec {
    /// LQG with the paper's Table 1 tuning.
    fn default() -> Self {
        ControllerSpec::Lqg(LqgSpec::default())
    }
}

impl ControllerSpec {
    /// The tag, as on the wire.
    pub fn kind(&self) -> &'static str {
        match self {
            ControllerSpec::Lqr(_) => "lqr",
            ControllerSpec::Lqg(_) => "lqg",
            ControllerSpec::PolePlacement(_) => "pole_placement",
            ControllerSpec::OpenLoop(_) => "open_loop",
            ControllerSpec::External(_) => "external",
            ControllerSpec::SwingUp(_) => "swing_up",
            ControllerSpec::TrajectorySwingUp(_) => "trajectory_swing_up",
            ControllerSpec::Excitation(_) => "excitation",
        }
    }

    /// Whether the controller reads the true state (true) or the EKF estimate (false).
    pub fn uses_true_state(&self) -> bool {
        match self {
            ControllerSpec::Lqr(_) | ControllerSpec::OpenLoop(_) => true,
            ControllerSpec::Lqg(s) => s.use_true_state,
            ControllerSpec::PolePlacement(s) => s.use_true_state,
            // The fallback law reads the EKF estimate, like a rig without a true state.
            ControllerSpec::External(_) => false,
            ControllerSpec::SwingUp(s) => s.use_true_state,
            ControllerSpec::TrajectorySwingUp(s) => s.use_true_state,
            ControllerSpec::Excitation(s) => s.use_true_state,
        }
    }

    /// The EKF tuning when this controller runs an estimator (LQG, or placement with one).
    pub fn ekf(&self) -> Option<EkfSpec> {
        match self {
            ControllerSpec::Lqg(s) => Some(EkfSpec::resolve(s.p0, s.q, s.r)),
            ControllerSpec::PolePlacement(s) if !s.use_true_state => {
                Some(EkfSpec::resolve(s.p0, s.q, s.r))
            }
            ControllerSpec::External(s) => Some(EkfSpec::resolve(s.p0, s.q, s.r)),
            // R defaults to the default sensor's variance here; `RunConfig::ekf` takes the
            // configured sensor's.
            ControllerSpec::SwingUp(s) if !s.use_true_state => Some(EkfSpec {
                p0: s.p0.unwrap_or(SwingUpSpec::EKF_P0),
                q: s.q.unwrap_or(SwingUpSpec::EKF_Q),
                r: s.ekf_r([PAPER_SENSOR_ERROR; 2]),
            }),
            // The swing-up filter: the same motion from hanging.
            ControllerSpec::TrajectorySwingUp(s) if !s.use_true_state => Some(EkfSpec {
                p0: SwingUpSpec::EKF_P0,
                q: SwingUpSpec::EKF_Q,
                r: SwingUpSpec::default().ekf_r([PAPER_SENSOR_ERROR; 2]),
            }),
            // The swing-up's filter too: motion around hanging, swinging wide.
            ControllerSpec::Excitation(s) if !s.use_true_state => Some(EkfSpec {
                p0: SwingUpSpec::EKF_P0,
                q: SwingUpSpec::EKF_Q,
                r: SwingUpSpec::default().ekf_r([PAPER_SENSOR_ERROR; 2]),
            }),
            _ => None,
        }
    }
}

/// LQR weights: Q1 = ρHᵀH (eq. 30) unless `q1` is given, Q2 = η (eq. 42).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LqrSpec {
    /// State weight ρ of Q1 = ρHᵀH (eq. 30).
    #[serde(default = "default_rho")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub rho: f64,
    /// Input weight Q2 = η (eq. 42).
    #[serde(default = "default_eta")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub eta: f64,
    /// An explicit state weight, replacing ρHᵀH (symmetric, positive semi-definite).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q1: Option<Mat4>,
}

impl Default for LqrSpec {
    fn default() -> Self {
        Self {
            rho: default_rho(),
            eta: default_eta(),
            q1: None,
        }
    }
}

/// LQG: LQR weights plus the EKF's covariances (eqs. 35, 36, 43, 44).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LqgSpec {
    /// State weight ρ of Q1 = ρHᵀH (eq. 30).
    #[serde(default = "default_rho")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub rho: f64,
    /// Input weight Q2 = η (eq. 42).
    #[serde(default = "default_eta")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub eta: f64,
    /// An explicit state weight, replacing ρHᵀH.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q1: Option<Mat4>,
    /// Initial estimate covariance P0; default diag(1, 0.1, 1, 0.1) (eq. 43).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p0: Option<Mat4>,
    /// Process noise covariance Q per step; default diag(1, 0.1, 1, 0.1) (eq. 43).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q: Option<Mat4>,
    /// Measurement noise covariance R; default (π/1620)·I (eq. 44).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r: Option<Mat2>,
    /// Feed the controller the true state while the EKF still runs (the paper's Fig. 7 option).
    #[serde(default)]
    pub use_true_state: bool,
}

impl Default for LqgSpec {
    fn default() -> Self {
        Self {
            rho: default_rho(),
            eta: default_eta(),
            q1: None,
            p0: None,
            q: None,
            r: None,
            use_true_state: false,
        }
    }
}

/// The plane in which desired poles are given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PolePlane {
    /// Continuous-time poles s (1/s), mapped to z = e^{s Ts}.
    #[default]
    S,
    /// Discrete-time poles z, used as given.
    Z,
}

/// One desired closed-loop pole, `re + i·im`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Pole {
    /// Real part.
    pub re: f64,
    /// Imaginary part (complex poles come in conjugate pairs).
    #[serde(default)]
    pub im: f64,
}

/// Pole placement (Ackermann), re-designed at every gain-schedule point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PolePlacementSpec {
    /// Four desired poles; complex ones in conjugate pairs.
    #[serde(default = "default_poles")]
    pub poles: Vec<Pole>,
    /// Whether `poles` are s-plane or z-plane values.
    #[serde(default)]
    pub plane: PolePlane,
    /// Feed the true state (default) or the EKF estimate.
    #[serde(default = "default_true")]
    pub use_true_state: bool,
    /// EKF initial covariance when `use_true_state` is false (default eq. 43).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p0: Option<Mat4>,
    /// EKF process noise when `use_true_state` is false (default eq. 43).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q: Option<Mat4>,
    /// EKF measurement noise when `use_true_state` is false (default eq. 44).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r: Option<Mat2>,
}

impl Default for PolePlacementSpec {
    fn default() -> Self {
        Self {
            poles: default_poles(),
            plane: PolePlane::S,
            use_true_state: true,
            p0: None,
            q: None,
            r: None,
        }
    }
}

/// A constant torque, for identification and for watching the pendulum fall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OpenLoopSpec {
    /// Torque at joint O (N·m).
    #[serde(default)]
    #[schemars(range(min = -1.0e4, max = 1.0e4))]
    pub u: f64,
}

/// What the loop does in a period whose external command is late or missing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Fallback {
    /// Keep the last applied torque.
    Hold,
    /// Apply zero torque.
    Zero,
    /// Apply the server's own scheduled LQR law (with `rho`, `eta`) on the EKF estimate.
    #[default]
    Lqr,
}

/// A controller that runs in a client: the server waits for its torque each period.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExternalSpec {
    /// How long after the start of a period the server waits for u_k (µs); must leave room
    /// inside the period (< Ts).
    #[serde(default = "default_deadline_us")]
    #[schemars(range(min = 1, max = 50_000))]
    pub deadline_us: u32,
    /// What a late or missing command is replaced with.
    #[serde(default)]
    pub fallback: Fallback,
    /// LQR state weight of the fallback law (eq. 30).
    #[serde(default = "default_rho")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub rho: f64,
    /// LQR input weight of the fallback law (eq. 42).
    #[serde(default = "default_eta")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e9))]
    pub eta: f64,
    /// Publish the EKF estimate x̂_k with each measurement, not only y_k.
    #[serde(default = "default_true")]
    pub send_estimate: bool,
    /// EKF initial covariance (default eq. 43).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p0: Option<Mat4>,
    /// EKF process noise (default eq. 43).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q: Option<Mat4>,
    /// EKF measurement noise (default eq. 44).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r: Option<Mat2>,
}

impl Default for ExternalSpec {
    fn default() -> Self {
        Self {
            deadline_us: default_deadline_us(),
            fallback: Fallback::Lqr,
            rho: default_rho(),
            eta: default_eta(),
            send_estimate: true,
            p0: None,
            q: None,
            r: None,
        }
    }
}

fn default_deadline_us() -> u32 {
    700
}

/// The EKF's tuning with defaults resolved.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EkfSpec {
    /// Initial estimate covariance.
    pub p0: Mat4,
    /// Process noise covariance per step.
    pub q: Mat4,
    /// Measurement noise covariance.
    pub r: Mat2,
}

impl Default for EkfSpec {
    fn default() -> Self {
        Self::resolve(None, None, None)
    }
}

impl EkfSpec {
    /// The paper's eq. (43): P0 = Q = diag(1, 0.1, 1, 0.1).
    pub const PAPER_P0_Q: Mat4 = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.1, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 0.1],
    ];
    /// The paper's eq. (44): R = (π/1620)·I.
    pub const PAPER_R: Mat2 = [[PAPER_SENSOR_ERROR, 0.0], [0.0, PAPER_SENSOR_ERROR]];

    /// Fills what is not given from eqs. (43)–(44).
    pub fn resolve(p0: Option<Mat4>, q: Option<Mat4>, r: Option<Mat2>) -> Self {
        Self {
            p0: p0.unwrap_or(Self::PAPER_P0_Q),
            q: q.unwrap_or(Self::PAPER_P0_Q),
            r: r.unwrap_or(Self::PAPER_R),
        }
    }
}

fn default_rho() -> f64 {
    1.0
}
fn default_eta() -> f64 {
    10.0
}
fn default_true() -> bool {
    true
}

/// Default s-plane poles: close to the Table 1 LQR design's own closed loop, so the two
/// controllers behave alike out of the box.
pub fn default_poles() -> Vec<Pole> {
    vec![
        Pole { re: -2.0, im: 1.5 },
        Pole { re: -2.0, im: -1.5 },
        Pole { re: -12.0, im: 0.0 },
        Pole { re: -14.0, im: 0.0 },
    ]
}

fn weights(prefix: &str, rho: f64, eta: f64, q1: &Option<Mat4>, e: &mut ValidationErrors) {
    e.range(
        &join(prefix, "rho"),
        rho,
        Bound::Excl(0.0),
        Bound::Incl(1.0e9),
    );
    e.range(
        &join(prefix, "eta"),
        eta,
        Bound::Excl(0.0),
        Bound::Incl(1.0e9),
    );
    if let Some(q1) = q1 {
        e.covariance(&join(prefix, "q1"), q1, false);
    }
}

fn covariances(
    prefix: &str,
    p0: &Option<Mat4>,
    q: &Option<Mat4>,
    r: &Option<Mat2>,
    e: &mut ValidationErrors,
) {
    if let Some(p0) = p0 {
        e.covariance(&join(prefix, "p0"), p0, false);
    }
    if let Some(q) = q {
        e.covariance(&join(prefix, "q"), q, false);
    }
    if let Some(r) = r {
        e.covariance(&join(prefix, "r"), r, true);
    }
}

impl Validate for ControllerSpec {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        match self {
            ControllerSpec::Lqr(s) => weights(prefix, s.rho, s.eta, &s.q1, e),
            ControllerSpec::Lqg(s) => {
                weights(prefix, s.rho, s.eta, &s.q1, e);
                covariances(prefix, &s.p0, &s.q, &s.r, e);
            }
            ControllerSpec::PolePlacement(s) => {
                let field = join(prefix, "poles");
                if s.poles.len() != 4 {
                    e.push(&field, "must hold exactly 4 poles (one per state)");
                }
                for (i, p) in s.poles.iter().enumerate() {
                    let f = format!("{field}[{i}]");
                    if !p.re.is_finite() || !p.im.is_finite() {
                        e.push(&f, "must be finite");
                        continue;
                    }
                    match s.plane {
                        PolePlane::S if p.re >= 0.0 => {
                            e.push(&f, "s-plane pole must have re < 0 (stable)")
                        }
                        PolePlane::S if p.re < -1.0e4 || p.im.abs() > 1.0e4 => {
                            e.push(&f, "s-plane pole must lie within |re|, |im| <= 1e4 1/s")
                        }
                        PolePlane::Z if p.re.hypot(p.im) >= 1.0 => {
                            e.push(&f, "z-plane pole must lie inside the unit circle")
                        }
                        _ => {}
                    }
                }
                // Complex poles need their conjugates, or the gain would be complex.
                if s.poles.len() == 4
                    && s.poles.iter().all(|p| p.re.is_finite() && p.im.is_finite())
                {
                    let mut unmatched = false;
                    for p in &s.poles {
                        if p.im != 0.0 {
                            let count = |re: f64, im: f64| {
                                s.poles.iter().filter(|q| q.re == re && q.im == im).count()
                            };
                            if count(p.re, p.im) != count(p.re, -p.im) {
                                unmatched = true;
                            }
                        }
                    }
                    if unmatched {
                        e.push(&field, "complex poles must come in conjugate pairs");
                    }
                }
                if !s.use_true_state {
                    covariances(prefix, &s.p0, &s.q, &s.r, e);
                }
            }
            ControllerSpec::External(s) => {
                // The bound against Ts is checked by RunConfig, which knows the period.
                if s.deadline_us == 0 || s.deadline_us > 50_000 {
                    e.push(
                        join(prefix, "deadline_us"),
                        "must satisfy 1 <= value <= 50000",
                    );
                }
                weights(prefix, s.rho, s.eta, &None, e);
                covariances(prefix, &s.p0, &s.q, &s.r, e);
            }
            ControllerSpec::OpenLoop(s) => e.range(
                &join(prefix, "u"),
                s.u,
                Bound::Incl(-1.0e4),
                Bound::Incl(1.0e4),
            ),
            ControllerSpec::SwingUp(s) => s.validate_into(prefix, e),
            ControllerSpec::TrajectorySwingUp(s) => s.validate_into(prefix, e),
            ControllerSpec::Excitation(s) => s.validate_into(prefix, e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Validate;

    #[test]
    fn tagged_json_round_trip_and_defaults() {
        let c: ControllerSpec = serde_json::from_str(r#"{"kind":"lqr","rho":10,"eta":1}"#).unwrap();
        assert_eq!(
            c,
            ControllerSpec::Lqr(LqrSpec {
                rho: 10.0,
                eta: 1.0,
                q1: None
            })
        );
        let c: ControllerSpec = serde_json::from_str(r#"{"kind":"lqg"}"#).unwrap();
        assert_eq!(c.ekf(), Some(EkfSpec::default()));
        assert!(!c.uses_true_state());
        let s = serde_json::to_string(&c).unwrap();
        assert!(s.starts_with(r#"{"kind":"lqg""#), "{s}");
        let back: ControllerSpec = serde_json::from_str(&s).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn unknown_fields_and_kinds_rejected() {
        let e = serde_json::from_str::<ControllerSpec>(r#"{"kind":"lqr","rh":1}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `rh`"), "{e}");
        let e = serde_json::from_str::<ControllerSpec>(r#"{"kind":"pid"}"#).unwrap_err();
        assert!(e.to_string().contains("unknown variant `pid`"), "{e}");
    }

    #[test]
    fn placement_rules() {
        let mut s = PolePlacementSpec::default();
        assert!(ControllerSpec::PolePlacement(s.clone()).validate().is_ok());
        s.poles[1].im = 2.0;
        let err = ControllerSpec::PolePlacement(s.clone())
            .validate()
            .unwrap_err();
        assert_eq!(
            err.errors[0].message,
            "complex poles must come in conjugate pairs"
        );
        s.poles = default_poles();
        s.poles[2].re = 0.5;
        let err = ControllerSpec::PolePlacement(s.clone())
            .validate()
            .unwrap_err();
        assert_eq!(err.errors[0].field, "poles[2]");
        s.poles.pop();
        let err = ControllerSpec::PolePlacement(s).validate().unwrap_err();
        assert_eq!(
            err.errors[0].message,
            "must hold exactly 4 poles (one per state)"
        );
    }

    #[test]
    fn swing_up_is_tagged_validated_with_field_names_and_runs_an_ekf() {
        let c: ControllerSpec =
            serde_json::from_str(r#"{"kind":"swing_up","u_max_nm":2.0}"#).unwrap();
        let ControllerSpec::SwingUp(s) = &c else {
            panic!("{c:?}")
        };
        assert_eq!(s.u_max_nm, 2.0);
        assert_eq!(c.kind(), "swing_up");
        assert!(!c.uses_true_state());
        assert_eq!(c.ekf().unwrap().q, SwingUpSpec::EKF_Q);
        let back: ControllerSpec =
            serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        let bad: ControllerSpec =
            serde_json::from_str(r#"{"kind":"swing_up","catch_level":100,"release_level":50}"#)
                .unwrap();
        let mut e = ValidationErrors::new();
        bad.validate_into("controller", &mut e);
        assert_eq!(e.errors[0].field, "controller.release_level");
        let e =
            serde_json::from_str::<ControllerSpec>(r#"{"kind":"swing_up","umax":1}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `umax`"), "{e}");
    }

    #[test]
    fn weights_and_covariances_checked() {
        let c = ControllerSpec::Lqg(LqgSpec {
            rho: 0.0,
            r: Some([[0.0, 0.0], [0.0, 1.0]]),
            ..Default::default()
        });
        let mut e = ValidationErrors::new();
        c.validate_into("controller", &mut e);
        let fields: Vec<_> = e.errors.iter().map(|x| x.field.as_str()).collect();
        assert_eq!(fields, ["controller.rho", "controller.r"]);
    }
}
