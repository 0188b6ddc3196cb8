//! Which plant a session drives. Sessions hold a `Box<dyn Plant>` and never know which.

use pendulab_control::plant::{Plant, SimPlant};
use pendulab_protocol::RunConfig;

/// The plant kinds a session may ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantKind {
    /// The nonlinear model integrated by RK4, with seeded sensor noise.
    Simulated,
}

impl PlantKind {
    /// Every kind's wire name.
    pub const NAMES: [&'static str; 1] = ["simulated"];

    /// Parses the wire name.
    pub fn parse(s: &str) -> Option<PlantKind> {
        match s {
            "simulated" => Some(PlantKind::Simulated),
            _ => None,
        }
    }

    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            PlantKind::Simulated => "simulated",
        }
    }

    /// Whether a late loop may replay lost periods: a simulated plant's time is k·Ts, so it
    /// may; a rig's time is the world's, so a missed period is gone.
    pub fn catches_up(self) -> bool {
        match self {
            PlantKind::Simulated => true,
        }
    }

    /// A fresh plant at the configuration's initial state.
    pub fn build(self, cfg: &RunConfig) -> Box<dyn Plant> {
        match self {
            PlantKind::Simulated => Box::new(SimPlant::new(cfg)),
        }
    }
}
