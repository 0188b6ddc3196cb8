//! The motor between the loop and the plant, and the torques the world adds: a batch run's
//! robustness knobs (`realaigym.md` §4), each off by default.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{join, Bound, Validate, ValidationErrors};

/// How the motor turns a commanded torque into the torque it applies, period by period.
///
/// In order (RealAIGym's `Simulator.get_real_applied_u`): a first-order response to the
/// command, u = u_prev + k (u_cmd − u_prev) with u_prev the torque applied the period
/// before (0 at the start); then Gaussian noise; then the torque limit. The recorded `u`
/// is what was applied; the EKF predicts with the command (it does not know the motor's
/// noise or lag). The noise is seeded by the sensor's seed, on a stream of its own.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ActuatorSpec {
    /// The response k of u = u_prev + k (u_cmd − u_prev), 0 < k <= 2; 1 (the default) is
    /// an ideal motor, below 1 a lag, above 1 an overshoot.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 2.0))]
    pub response: f64,
    /// Standard deviation of the Gaussian torque noise (N·m), 0 <= σ <= 1000, added after
    /// the response and before the torque limit; default 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub noise_std_nm: f64,
}

impl Default for ActuatorSpec {
    fn default() -> Self {
        Self {
            response: 1.0,
            noise_std_nm: 0.0,
        }
    }
}

impl ActuatorSpec {
    /// An ideal motor: the command, limited, is the torque.
    pub fn is_ideal(&self) -> bool {
        *self == Self::default()
    }
}

impl Validate for ActuatorSpec {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        let f = |n: &str| join(prefix, n);
        e.range(
            &f("response"),
            self.response,
            Bound::Excl(0.0),
            Bound::Incl(2.0),
        );
        e.range(
            &f("noise_std_nm"),
            self.noise_std_nm,
            Bound::Incl(0.0),
            Bound::Incl(1000.0),
        );
    }
}

/// A joint of the pendulum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Joint {
    /// Joint O, the motor's (link 1 on the base).
    O,
    /// Joint A, the passive one (link 2 on link 1).
    A,
}

/// One Gaussian torque pulse A·exp(−(t − μ)²/(2s²)) on a joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TorquePulse {
    /// The joint it acts on; at A it is a torque between the links (link 2 gets +τ, link 1 −τ).
    pub joint: Joint,
    /// Peak torque A (N·m), −1e4 <= A <= 1e4.
    #[schemars(range(min = -1.0e4, max = 1.0e4))]
    pub amplitude_nm: f64,
    /// Time of the peak μ (s from the start of the run), 0 <= μ <= 86400.
    #[schemars(range(min = 0.0, max = 86_400.0))]
    pub center_s: f64,
    /// Width s (s), 0 < s <= 3600.
    #[schemars(extend("exclusiveMinimum" = 0.0))]
    #[schemars(range(max = 3600.0))]
    pub width_s: f64,
}

impl TorquePulse {
    /// The pulse's torque at time t (N·m).
    #[inline]
    pub fn torque_at(&self, t: f64) -> f64 {
        let z = (t - self.center_s) / self.width_s;
        self.amplitude_nm * (-0.5 * z * z).exp()
    }
}

/// Torques the world adds to a simulated pendulum (RealAIGym's perturbations): a schedule
/// of pulses on either joint, the passive one included, added after the torque limit and
/// held over each period at its value at t_k = k·Ts. Only a simulated plant applies them.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceSpec {
    /// The pulses, at most [`DisturbanceSpec::MAX_PULSES`]; default none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schemars(length(max = 64))]
    pub pulses: Vec<TorquePulse>,
}

impl DisturbanceSpec {
    /// The most pulses a run may schedule (each costs an `exp` per period).
    pub const MAX_PULSES: usize = 64;

    /// No pulses.
    pub fn is_empty(&self) -> bool {
        self.pulses.is_empty()
    }

    /// The disturbance torques (at O, at A) at time t (N·m).
    #[inline]
    pub fn torques_at(&self, t: f64) -> (f64, f64) {
        self.pulses
            .iter()
            .fold((0.0, 0.0), |(o, a), p| match p.joint {
                Joint::O => (o + p.torque_at(t), a),
                Joint::A => (o, a + p.torque_at(t)),
            })
    }
}

impl Validate for DisturbanceSpec {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        if self.pulses.len() > Self::MAX_PULSES {
            e.push(
                join(prefix, "pulses"),
                format!("must have at most {} entries", Self::MAX_PULSES),
            );
        }
        for (i, p) in self.pulses.iter().enumerate() {
            let f = |n: &str| join(prefix, &format!("pulses[{i}].{n}"));
            e.range(
                &f("amplitude_nm"),
                p.amplitude_nm,
                Bound::Incl(-1.0e4),
                Bound::Incl(1.0e4),
            );
            e.range(
                &f("center_s"),
                p.center_s,
                Bound::Incl(0.0),
                Bound::Incl(86_400.0),
            );
            e.range(
                &f("width_s"),
                p.width_s,
                Bound::Excl(0.0),
                Bound::Incl(3600.0),
            );
        }
    }
}

fn one() -> f64 {
    1.0
}

fn is_one(v: &f64) -> bool {
    *v == 1.0
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_off_and_absent_from_the_wire() {
        assert!(ActuatorSpec::default().is_ideal());
        assert_eq!(
            serde_json::to_string(&ActuatorSpec::default()).unwrap(),
            "{}"
        );
        assert_eq!(
            serde_json::from_str::<ActuatorSpec>("{}").unwrap(),
            ActuatorSpec::default()
        );
        assert!(DisturbanceSpec::default().is_empty());
        assert_eq!(
            serde_json::to_string(&DisturbanceSpec::default()).unwrap(),
            "{}"
        );
        let p: DisturbanceSpec = serde_json::from_str(
            r#"{"pulses":[{"joint":"a","amplitude_nm":-2.0,"center_s":1.5,"width_s":0.08}]}"#,
        )
        .unwrap();
        assert_eq!(p.pulses[0].joint, Joint::A);
        assert!(p.validate().is_ok());
    }

    #[test]
    fn a_pulse_is_a_gaussian_in_time_on_its_joint() {
        let d = DisturbanceSpec {
            pulses: vec![
                TorquePulse {
                    joint: Joint::O,
                    amplitude_nm: 2.0,
                    center_s: 1.0,
                    width_s: 0.1,
                },
                TorquePulse {
                    joint: Joint::A,
                    amplitude_nm: -3.0,
                    center_s: 2.0,
                    width_s: 0.05,
                },
            ],
        };
        // Each at its peak on its own joint; the other, 10 or 20 widths away, is nothing.
        let (o, a) = d.torques_at(1.0);
        assert!(o == 2.0 && a.abs() < 1e-80, "{o} {a}");
        let (o, a) = d.torques_at(2.0);
        assert!(o.abs() < 1e-20 && a == -3.0, "{o} {a}");
        // One width from the peak: e^{−1/2} of it, on either side.
        for t in [0.9, 1.1] {
            let (o, _) = d.torques_at(t);
            assert!((o - 2.0 * (-0.5_f64).exp()).abs() < 1e-14, "{t}: {o}");
        }
    }

    #[test]
    fn ranges_are_named() {
        let a = ActuatorSpec {
            response: 0.0,
            noise_std_nm: -1.0,
        };
        let mut e = ValidationErrors::new();
        a.validate_into("actuator", &mut e);
        let got: Vec<_> = e
            .errors
            .iter()
            .map(|e| (e.field.as_str(), e.message.as_str()))
            .collect();
        assert_eq!(
            got,
            [
                ("actuator.response", "must satisfy 0 < value <= 2"),
                ("actuator.noise_std_nm", "must satisfy 0 <= value <= 1000"),
            ]
        );
        let pulse = TorquePulse {
            joint: Joint::O,
            amplitude_nm: 1.0,
            center_s: -1.0,
            width_s: 0.0,
        };
        let d = DisturbanceSpec {
            pulses: vec![pulse; DisturbanceSpec::MAX_PULSES + 1],
        };
        let mut e = ValidationErrors::new();
        d.validate_into("disturbance", &mut e);
        assert_eq!(e.errors[0].field, "disturbance.pulses");
        assert_eq!(e.errors[1].field, "disturbance.pulses[0].center_s");
        assert_eq!(e.errors[2].field, "disturbance.pulses[0].width_s");
        assert_eq!(e.errors[2].message, "must satisfy 0 < value <= 3600");
        let bad = serde_json::from_str::<DisturbanceSpec>(
            r#"{"pulses":[{"joint":"b","amplitude_nm":1,"center_s":1,"width_s":1}]}"#,
        );
        assert!(bad.unwrap_err().to_string().contains("unknown variant `b`"));
    }
}
