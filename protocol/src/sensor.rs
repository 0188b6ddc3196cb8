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
    /// Seed of the noise generator: the same seed gives the same run, bit for bit.
    #[serde(default = "default_seed")]
    pub seed: u64,
}

impl Default for SensorSpec {
    fn default() -> Self {
        Self {
            noise_std_rad: default_std(),
            seed: default_seed(),
        }
    }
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
    }
}
