//! A whole experiment: its configuration, its samples and its summary.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::actuator::{ActuatorSpec, DisturbanceSpec};
use crate::params::PlantParams;
use crate::swing_up::{SwingUpSpec, SwingUpStart};
use crate::validate::{join, Bound, Validate, ValidationErrors};
use crate::{ControllerSpec, EkfSpec, Maneuver, PendulumParams, SensorSpec, State};

/// Timing and safety of the control loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LoopSpec {
    /// Sampling period Ts (s), 1e-5 <= ts <= 0.05; the paper's 0.001 (Table 1).
    #[schemars(range(min = 1.0e-5, max = 0.05))]
    #[serde(default = "default_ts")]
    pub ts: f64,
    /// RK4 sub-steps of the plant per control period, 1..=100 (the torque is held between them).
    #[schemars(range(min = 1, max = 100))]
    #[serde(default = "default_substeps")]
    pub substeps: u32,
    /// Torque limit |u| ≤ u_max (N·m), 0 < u_max <= 1e4: the motor saturates, which is not a fault.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1.0e4))]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_max: Option<f64>,
    /// Safety envelope: |θ2 − π/2| beyond this (rad, 0 < value <= π) ends the run as diverged.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = std::f64::consts::PI))]
    #[serde(default = "default_theta2_limit")]
    pub theta2_limit_rad: f64,
    /// Safety envelope: θ1 below this (rad, −2π <= value <= 2π) ends the run, e.g. a rig's
    /// cable or end stop. None: no lower bound. Checked for every plant alike.
    #[schemars(range(min = -std::f64::consts::TAU, max = std::f64::consts::TAU))]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta1_min_rad: Option<f64>,
    /// Safety envelope: θ1 above this (rad, −2π <= value <= 2π, above `theta1_min_rad`)
    /// ends the run. None: no upper bound.
    #[schemars(range(min = -std::f64::consts::TAU, max = std::f64::consts::TAU))]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta1_max_rad: Option<f64>,
    /// Safety envelope: |ω1| beyond this (rad/s, 0 < value <= 1000) ends the run (the
    /// motor's rated speed). Checked on the state the loop records: a simulation's true
    /// state, a rig's EKF estimate (it has no other). None: no limit.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1000.0))]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub omega1_limit_rad_s: Option<f64>,
    /// Safety envelope: |ω2| beyond this (rad/s, 0 < value <= 1000) ends the run. None: no
    /// limit.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 1000.0))]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub omega2_limit_rad_s: Option<f64>,
}

impl Default for LoopSpec {
    fn default() -> Self {
        Self {
            ts: default_ts(),
            substeps: default_substeps(),
            u_max: None,
            theta2_limit_rad: default_theta2_limit(),
            theta1_min_rad: None,
            theta1_max_rad: None,
            omega1_limit_rad_s: None,
            omega2_limit_rad_s: None,
        }
    }
}

fn default_ts() -> f64 {
    0.001
}
fn default_substeps() -> u32 {
    1
}
fn default_theta2_limit() -> f64 {
    std::f64::consts::FRAC_PI_4
}

impl Validate for LoopSpec {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        e.range(&f("ts"), self.ts, Bound::Incl(1.0e-5), Bound::Incl(0.05));
        if self.substeps == 0 || self.substeps > 100 {
            e.push(f("substeps"), "must satisfy 1 <= value <= 100");
        }
        if let Some(u) = self.u_max {
            e.range(&f("u_max"), u, Bound::Excl(0.0), Bound::Incl(1.0e4));
        }
        e.range(
            &f("theta2_limit_rad"),
            self.theta2_limit_rad,
            Bound::Excl(0.0),
            Bound::Incl(std::f64::consts::PI),
        );
        let tau = std::f64::consts::TAU;
        for (name, v) in [
            ("theta1_min_rad", self.theta1_min_rad),
            ("theta1_max_rad", self.theta1_max_rad),
        ] {
            if let Some(v) = v {
                e.range(&f(name), v, Bound::Incl(-tau), Bound::Incl(tau));
            }
        }
        if let (Some(lo), Some(hi)) = (self.theta1_min_rad, self.theta1_max_rad) {
            if lo.is_finite() && hi.is_finite() && lo >= hi {
                e.push(
                    f("theta1_max_rad"),
                    "must be greater than loop.theta1_min_rad",
                );
            }
        }
        for (name, v) in [
            ("omega1_limit_rad_s", self.omega1_limit_rad_s),
            ("omega2_limit_rad_s", self.omega2_limit_rad_s),
        ] {
            if let Some(v) = v {
                e.range(&f(name), v, Bound::Excl(0.0), Bound::Incl(1000.0));
            }
        }
    }
}

/// Everything a run needs; missing parts take the Table 1 defaults.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The pendulum.
    #[serde(default)]
    pub params: PendulumParams,
    /// The controller and its tuning.
    #[serde(default)]
    pub controller: ControllerSpec,
    /// The path and its duration.
    #[serde(default)]
    pub maneuver: Maneuver,
    /// The simulated sensors.
    #[serde(default)]
    pub sensor: SensorSpec,
    /// Sampling period, sub-steps, torque limit, safety envelope.
    #[serde(rename = "loop", default)]
    pub loop_: LoopSpec,
    /// The truth a simulation integrates, when it is not `params` (the model the controller
    /// and the estimator are designed on): absent, the plant is `params` itself. A device
    /// plant is its own truth and never reads it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plant: Option<PlantParams>,
    /// The motor between the loop and the plant: response and torque noise (ideal by
    /// default).
    #[serde(default, skip_serializing_if = "ActuatorSpec::is_ideal")]
    pub actuator: ActuatorSpec,
    /// Torque pulses the world adds to a simulated plant, on either joint (none by default).
    #[serde(default, skip_serializing_if = "DisturbanceSpec::is_empty")]
    pub disturbance: DisturbanceSpec,
}

impl Validate for RunConfig {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        self.params.validate_into(&join(prefix, "params"), e);
        self.controller
            .validate_into(&join(prefix, "controller"), e);
        self.maneuver.validate_into(&join(prefix, "maneuver"), e);
        self.sensor.validate_into(&join(prefix, "sensor"), e);
        self.loop_.validate_into(&join(prefix, "loop"), e);
        if let Some(plant) = &self.plant {
            plant.validate_into(&join(prefix, "plant"), e);
        }
        self.actuator.validate_into(&join(prefix, "actuator"), e);
        self.disturbance
            .validate_into(&join(prefix, "disturbance"), e);
        if let ControllerSpec::External(s) = &self.controller {
            let period_us = self.loop_.ts * 1e6;
            if e.is_empty() && f64::from(s.deadline_us) >= period_us {
                e.push(
                    join(prefix, "controller.deadline_us"),
                    format!("must be < the period loop.ts = {period_us} µs"),
                );
            }
        }
        if let ControllerSpec::Excitation(s) = &self.controller {
            let top = crate::excite::ExciteSpec::max_frequency_hz(self.loop_.ts);
            if e.is_empty() && s.f_hi_hz > top {
                e.push(
                    join(prefix, "controller.f_hi_hz"),
                    format!("must be <= a quarter of the sampling rate 1/loop.ts, {top} Hz"),
                );
            }
        }
        if e.is_empty() && self.maneuver.duration_s / self.loop_.ts > 1.0e9 {
            e.push(
                join(prefix, "maneuver.duration_s"),
                "must be at most 1e9 periods of loop.ts",
            );
        }
    }
}

impl RunConfig {
    /// The plant's initial state: the maneuver's `initial`, except for a swing-up that
    /// starts hanging ([`crate::swing_up::SwingUpStart::Hanging`]).
    pub fn initial_state(&self) -> State {
        match &self.controller {
            ControllerSpec::SwingUp(s) if s.start == SwingUpStart::Hanging => SwingUpSpec::HANGING,
            ControllerSpec::TrajectorySwingUp(_) | ControllerSpec::Excitation(_) => {
                SwingUpSpec::HANGING
            }
            _ => self.maneuver.initial,
        }
    }

    /// The parameters a simulation integrates: the `plant` block, or `params`.
    pub fn plant_params(&self) -> PendulumParams {
        self.plant.map_or(self.params, |p| p.0)
    }

    /// The EKF's covariances with every default resolved; a swing-up's R defaults to the
    /// configured sensor's own variance.
    pub fn ekf(&self) -> EkfSpec {
        match &self.controller {
            ControllerSpec::SwingUp(s) => EkfSpec {
                p0: s.p0.unwrap_or(SwingUpSpec::EKF_P0),
                q: s.q.unwrap_or(SwingUpSpec::EKF_Q),
                r: s.ekf_r(self.sensor.noise_std_rad),
            },
            ControllerSpec::TrajectorySwingUp(_) => EkfSpec {
                p0: SwingUpSpec::EKF_P0,
                q: SwingUpSpec::EKF_Q,
                r: SwingUpSpec::default().ekf_r(self.sensor.noise_std_rad),
            },
            ControllerSpec::Excitation(_) => EkfSpec {
                p0: SwingUpSpec::EKF_P0,
                q: SwingUpSpec::EKF_Q,
                r: SwingUpSpec::default().ekf_r(self.sensor.noise_std_rad),
            },
            c => c.ekf().unwrap_or_default(),
        }
    }

    /// Sets a named scalar (the CLI's `--set NAME=VALUE`): a parameter, a weight or a loop
    /// setting. Unknown names are an error naming them; nothing is changed then.
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), String> {
        match name {
            "rho" | "eta" => {
                let (rho, eta) = match &mut self.controller {
                    ControllerSpec::Lqr(s) => (&mut s.rho, &mut s.eta),
                    ControllerSpec::Lqg(s) => (&mut s.rho, &mut s.eta),
                    ControllerSpec::External(s) => (&mut s.rho, &mut s.eta),
                    ControllerSpec::SwingUp(s) => (&mut s.rho, &mut s.eta),
                    _ => {
                        return Err(format!(
                            "'{name}' applies only to the lqr and lqg controllers (and to \
                             the external fallback's and the swing_up balance's LQR)"
                        ))
                    }
                };
                if name == "rho" {
                    *rho = value
                } else {
                    *eta = value
                }
            }
            "ts" => self.loop_.ts = value,
            "u_max" => {
                // A swing-up's limit is the tighter of its own and the loop's: set both.
                match &mut self.controller {
                    ControllerSpec::SwingUp(s) => s.u_max_nm = value,
                    ControllerSpec::TrajectorySwingUp(s) => s.u_max_nm = value,
                    _ => {}
                }
                self.loop_.u_max = Some(value)
            }
            "theta2_limit" => self.loop_.theta2_limit_rad = value,
            "theta1_min" => self.loop_.theta1_min_rad = Some(value),
            "theta1_max" => self.loop_.theta1_max_rad = Some(value),
            "omega1_limit" => self.loop_.omega1_limit_rad_s = Some(value),
            "omega2_limit" => self.loop_.omega2_limit_rad_s = Some(value),
            "duration" => self.maneuver.duration_s = value,
            "seed" => {
                if value < 0.0 || value.fract() != 0.0 || value > 2f64.powi(53) {
                    return Err("'seed' must be a non-negative integer".into());
                }
                self.sensor.seed = value as u64
            }
            "noise_std" => self.sensor.noise_std_rad = [value; 2],
            "velocity_noise_std" => self.sensor.velocity_noise_std_rad_s = value,
            "delay_steps" => {
                if value < 0.0 || value.fract() != 0.0 || value > f64::from(u32::MAX) {
                    return Err("'delay_steps' must be a non-negative integer".into());
                }
                self.sensor.delay_steps = value as u32
            }
            "torque_noise_std" => self.actuator.noise_std_nm = value,
            "torque_response" => self.actuator.response = value,
            _ => {
                let unknown = || {
                    format!(
                        "unknown name '{name}' (known: {}, rho, eta, ts, u_max, theta2_limit, \
                         theta1_min, theta1_max, omega1_limit, omega2_limit, duration, seed, \
                         noise_std, velocity_noise_std, delay_steps, torque_noise_std, \
                         torque_response, and plant.NAME for any parameter NAME)",
                        PendulumParams::NAMES.join(", ")
                    )
                };
                // The truth starts as a copy of the design, so one `plant.*` changes one thing.
                if let Some(param) = name.strip_prefix("plant.") {
                    let mut plant = self.plant_params();
                    plant.set(param, value).map_err(|_| unknown())?;
                    self.plant = Some(PlantParams(plant));
                    return Ok(());
                }
                return self.params.set(name, value).map_err(|_| unknown());
            }
        }
        Ok(())
    }
}

/// One control period, as recorded: the time it is valid for and what the loop saw and did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Sample {
    /// Step index k.
    pub k: u64,
    /// Time t = k·Ts (s).
    pub t: f64,
    /// True state x_k (for a hardware plant: the best state it reports).
    pub x: State,
    /// The EKF's estimate x̂_k (always computed; it steers unless the controller reads the
    /// true state).
    pub x_hat: State,
    /// Measured angles y_k = Hx_k + v_k (eq. 33), as the loop saw them: y_{k−n} under a
    /// sensor delay of n periods.
    pub y: [f64; 2],
    /// Reference r_k.
    pub r: State,
    /// Torque u_k applied at O over [t, t + Ts), after the motor's response and noise and
    /// the saturation (N·m); a disturbance pulse is not in it.
    pub u: f64,
}

/// How a run went, in the numbers a rig builder needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RunSummary {
    /// Steps simulated.
    pub steps: u64,
    /// Simulated time covered (s).
    pub duration_s: f64,
    /// Largest |u| applied (N·m): the motor must deliver this.
    pub max_abs_u: f64,
    /// RMS of u over the run (N·m): the motor's continuous rating.
    pub rms_u: f64,
    /// Steps at which the torque limit clipped u.
    pub saturated_steps: u64,
    /// Time after which θ1 stays within 1° of its final value; `None` if it never does.
    /// For `swing_up`: after which both angles stay within 1° of upright (wrapped) and
    /// both speeds below 0.2 rad/s, to the end of the run: the run ended balanced.
    pub settling_time_s: Option<f64>,
    /// Largest |θ2 − π/2| (rad); for `swing_up`, wrapped to [0, π] and counted from the
    /// first period both angles are within 1° of upright (the swing itself passes π).
    pub max_theta2_dev: f64,
    /// Plant state at the end.
    pub final_state: State,
    /// The run left the envelope or produced a non-finite number.
    pub diverged: bool,
    /// Why it diverged, when it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub divergence: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_document_is_table1() {
        let c: RunConfig = serde_json::from_str("{}").unwrap();
        assert_eq!(c, RunConfig::default());
        assert!(c.validate().is_ok());
        assert_eq!(c.loop_.ts, 0.001);
    }

    #[test]
    fn set_checks_names_and_changes_nothing_on_error() {
        let mut c = RunConfig::default();
        c.set("m2", 0.2).unwrap();
        c.set("rho", 10.0).unwrap();
        assert_eq!(c.params.m2, 0.2);
        let before = c.clone();
        let err = c.set("mass", 1.0).unwrap_err();
        assert!(err.contains("unknown name 'mass'"));
        assert_eq!(c, before);
        c.set("ts", 0.0).unwrap();
        let err = c.validate().unwrap_err();
        assert_eq!(err.errors[0].field, "loop.ts");
    }

    #[test]
    fn a_plant_block_is_the_truth_apart_from_the_design() {
        let c = RunConfig::default();
        assert_eq!(c.plant, None);
        assert_eq!(c.plant_params(), c.params);
        assert!(!serde_json::to_string(&c).unwrap().contains("plant"));
        // Negative damping and friction: refused as the design, accepted as the plant.
        let doc =
            r#"{"plant":{"m1":0.3,"m2":0.5,"l1":0.3,"l2":0.3,"d1":-0.1,"d2":0.01,"cf2":-0.2}}"#;
        let c: RunConfig = serde_json::from_str(doc).unwrap();
        assert!(c.validate().is_ok(), "{:?}", c.validate());
        assert_eq!(c.plant_params().d1, -0.1);
        assert_eq!(c.params, PendulumParams::default());
        let mut design = c.clone();
        design.params = c.plant_params();
        let err = design.validate().unwrap_err();
        let fields: Vec<_> = err.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["params.d1", "params.cf2"]);
        let mut bad = c.clone();
        bad.set("plant.m2", -1.0).unwrap();
        assert_eq!(bad.validate().unwrap_err().errors[0].field, "plant.m2");
        // A whole parameter object: a misspelt field is named.
        let e = serde_json::from_str::<RunConfig>(r#"{"plant":{"m1":1,"mass":2}}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `mass`"), "{e}");
    }

    #[test]
    fn plant_names_set_the_truth_from_a_copy_of_the_design() {
        let mut c = RunConfig::default();
        c.set("m2", 0.2).unwrap();
        c.set("plant.d1", -0.05).unwrap();
        c.set("plant.ir", 7.66e-5).unwrap();
        let plant = c.plant.unwrap().0;
        assert_eq!((plant.m2, plant.d1, plant.ir), (0.2, -0.05, 7.66e-5));
        assert_eq!(
            (c.params.d1, c.params.ir),
            (0.01, 0.0),
            "the design is untouched"
        );
        let before = c.clone();
        let err = c.set("plant.mass", 1.0).unwrap_err();
        assert!(
            err.contains("unknown name 'plant.mass'") && err.contains("cf_k"),
            "{err}"
        );
        assert_eq!(c, before);
    }

    #[test]
    fn external_deadline_must_fit_in_the_period() {
        let mut c: RunConfig =
            serde_json::from_str(r#"{"controller":{"kind":"external","deadline_us":900}}"#)
                .unwrap();
        assert!(c.validate().is_ok());
        c.loop_.ts = 0.0005;
        let err = c.validate().unwrap_err();
        assert_eq!(err.errors[0].field, "controller.deadline_us");
        assert_eq!(
            err.errors[0].message,
            "must be < the period loop.ts = 500 µs"
        );
        let bad = serde_json::from_str::<RunConfig>(
            r#"{"controller":{"kind":"external","fallback":"pid"}}"#,
        );
        assert!(bad
            .unwrap_err()
            .to_string()
            .contains("unknown variant `pid`"));
    }
}
