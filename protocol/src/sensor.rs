//! The simulated angle sensors.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::controller::PAPER_SENSOR_ERROR;
use crate::validate::{join, Bound, Validate, ValidationErrors};

/// Gaussian noise on the two measured angles y = Hx + v (eq. 33), seeded for repeatability.
///
/// The paper (eq. 44) calls π/1620 a *variance*; injecting noise of that variance
/// (σ ≈ 2.5°) makes its LQG loop diverge, while its published runs match a *standard
/// deviation* of π/1620 rad (1/9°, an encoder's resolution). So the simulated sensors
/// default to σ = π/1620 rad and the filter keeps R = (π/1620)·I as printed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    /// Standard deviation of the noise on θ1 and θ2 (rad).
    #[serde(default = "default_std")]
    pub noise_std_rad: [f64; 2],
    /// Seed of the noise generators (these sensors', the speeds', the motor's, each on a
    /// stream of its own): the same seed gives the same run, bit for bit.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Standard deviation of Gaussian noise on the speeds of the full state a true-state
    /// controller reads (rad/s), 0 <= σ <= 100; default 0. As RealAIGym's velocity noise
    /// it is drawn on the joint speeds q̇1 = ω1 and q̇2 = ω2 − ω1 (so ω2 gets both draws);
    /// the angles stay exact. The EKF's angles have their own noise, above.
    #[serde(default, skip_serializing_if = "is_zero")]
    #[schemars(range(min = 0.0, max = 100.0))]
    pub velocity_noise_std_rad_s: f64,
    /// Measurement delay in periods, 0..=1000; default 0. At step k the loop sees the
    /// measurement of step k − n (the first one before that): the angles the EKF corrects
    /// with and the state a true-state controller reads. The recorded state stays the
    /// current one.
    #[serde(default, skip_serializing_if = "is_zero_u32")]
    #[schemars(range(max = 1000))]
    pub delay_steps: u32,
}

impl Default for SensorSpec {
    fn default() -> Self {
        Self {
            noise_std_rad: default_std(),
            seed: default_seed(),
            velocity_noise_std_rad_s: 0.0,
            delay_steps: 0,
        }
    }
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn is_zero_u32(v: &u32) -> bool {
    *v == 0
}

fn default_std() -> [f64; 2] {
    [PAPER_SENSOR_ERROR; 2]
}
fn default_seed() -> u64 {
    1
}

impl Validate for SensorSpec {
    fn validate_into(&self, prefix: &str, e: &mut ValidationErrors) {
        for i in 0..2 {
            e.range(
                &join(prefix, &format!("noise_std_rad[{i}]")),
                self.noise_std_rad[i],
                Bound::Incl(0.0),
                Bound::Incl(1.0),
            );
        }
        e.range(
            &join(prefix, "velocity_noise_std_rad_s"),
            self.velocity_noise_std_rad_s,
            Bound::Incl(0.0),
            Bound::Incl(100.0),
        );
        if self.delay_steps > 1000 {
            e.push(
                join(prefix, "delay_steps"),
                "must satisfy 0 <= value <= 1000",
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speed_noise_and_delay_default_off_and_are_validated() {
        let s = SensorSpec::default();
        assert_eq!((s.velocity_noise_std_rad_s, s.delay_steps), (0.0, 0));
        let text = serde_json::to_string(&s).unwrap();
        assert!(
            !text.contains("velocity") && !text.contains("delay"),
            "{text}"
        );
        let bad = SensorSpec {
            velocity_noise_std_rad_s: -0.1,
            delay_steps: 1001,
            ..s
        };
        let mut e = ValidationErrors::new();
        bad.validate_into("sensor", &mut e);
        let got: Vec<_> = e
            .errors
            .iter()
            .map(|e| (e.field.as_str(), e.message.as_str()))
            .collect();
        assert_eq!(
            got,
            [
                (
                    "sensor.velocity_noise_std_rad_s",
                    "must satisfy 0 <= value <= 100"
                ),
                ("sensor.delay_steps", "must satisfy 0 <= value <= 1000"),
            ]
        );
    }
}
