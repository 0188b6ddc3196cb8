//! The paper's two simulated configurations.

use crate::{ControllerSpec, LqgSpec, PendulumParams, RunConfig};

/// Names of the presets, for help texts and errors.
pub const NAMES: [&str; 2] = ["table1", "figure6"];

/// Table 1 with ρ = 1, η = 10 (Fig. 5): LQG, θ1 from π/4 to 3π/4 in 25 s.
pub fn table1() -> RunConfig {
    RunConfig::default()
}

/// Fig. 6: l1 = 0.2 m, m2 = 0.2 kg, ρ = 10, η = 1, the rest as Table 1.
pub fn figure6() -> RunConfig {
    RunConfig {
        params: PendulumParams {
            l1: 0.2,
            m2: 0.2,
            ..PendulumParams::default()
        },
        controller: ControllerSpec::Lqg(LqgSpec {
            rho: 10.0,
            eta: 1.0,
            ..LqgSpec::default()
        }),
        ..RunConfig::default()
    }
}

/// A preset by name.
pub fn by_name(name: &str) -> Option<RunConfig> {
    match name {
        "table1" => Some(table1()),
        "figure6" => Some(figure6()),
        _ => None,
    }
}
