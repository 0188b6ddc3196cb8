//! The paper's two simulated configurations, and their wire form (`GET /api/v1/presets`).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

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

/// What each preset is, in one line (same order as [`NAMES`]).
const DESCRIPTIONS: [&str; 2] = [
    "The paper's Table 1: LQG with rho = 1, eta = 10, theta1 from pi/4 to 3pi/4 in 25 s (Fig. 5)",
    "The paper's Fig. 6: l1 = 0.2 m, m2 = 0.2 kg, rho = 10, eta = 1, the rest as Table 1",
];

/// A named configuration, as `GET /api/v1/presets/{name}` returns it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Preset {
    /// The name a request gives as `"preset"`.
    pub name: String,
    /// What it is, in one line.
    pub description: String,
    /// The whole configuration.
    pub config: RunConfig,
}

/// `GET /api/v1/presets`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PresetList {
    /// Every preset, in [`NAMES`] order.
    pub presets: Vec<Preset>,
}

/// Every preset with its description.
pub fn all() -> Vec<Preset> {
    NAMES.iter().filter_map(|n| preset(n)).collect()
}

/// A preset with its name and description.
pub fn preset(name: &str) -> Option<Preset> {
    let i = NAMES.iter().position(|n| *n == name)?;
    Some(Preset {
        name: NAMES[i].to_string(),
        description: DESCRIPTIONS[i].to_string(),
        config: by_name(name)?,
    })
}

/// A preset by name.
pub fn by_name(name: &str) -> Option<RunConfig> {
    match name {
        "table1" => Some(table1()),
        "figure6" => Some(figure6()),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Validate;

    #[test]
    fn every_name_is_a_valid_preset() {
        let all = all();
        assert_eq!(all.len(), NAMES.len());
        for p in &all {
            assert!(p.config.validate().is_ok(), "{}", p.name);
            assert_eq!(by_name(&p.name).as_ref(), Some(&p.config));
        }
        assert_eq!(all[1].config.params.l1, 0.2);
        assert!(preset("figure7").is_none());
    }
}
