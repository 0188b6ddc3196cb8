//! pendulab's vocabulary: the plain data types every other crate speaks.
//!
//! # Layout
//! - [`validate`]: field errors that name the field and the rule broken.
//! - [`access`]: roles, API tokens, the caller's identity, log-safe client text.
//! - [`params`]: the pendulum's physical parameters (masses, lengths, damping, inertias,
//!   centres of mass, Coulomb friction, rotor inertia), as designed on and as integrated.
//! - [`geometry`]: a rig by materials and sections (links, joint and tip masses), resolved
//!   to parameters by `pendulab_control::inertia`.
//! - [`controller`]: which controller runs, with its tuning (LQR, LQG, pole placement, open loop).
//! - [`maneuver`]: where the pendulum goes: initial and final state, gain-schedule rule, duration.
//! - [`study`]: design-study requests (a base run, axes, seeds, bisection) and results.
//! - [`benchmark`]: a RealAIGym board run as a study, and the board's table.
//! - [`excite`]: the excitation controller's signal (multisine, chirp, wide swing) and
//!   its limits, for identification runs.
//! - [`swing_up`]: the swing-up controller's tuning (energy law gains, catch levels, u_max).
//! - [`trajectory_swing_up`]: the trajectory swing-up's weights (iLQR plan, TVLQR tracking).
//! - [`sensor`]: the simulated sensors (angle noise, speed noise, delay, seed).
//! - [`actuator`]: the motor's response and torque noise, and the torque pulses the world
//!   adds (on either joint) to a simulated plant.
//! - [`run`]: a whole experiment ([`run::RunConfig`]), its samples and its summary.
//! - [`columns`]: the one table of a sample's columns (name, unit, accessor) behind the
//!   CSV, Foxglove's flat payload and schema, and MCAP exports.
//! - [`session`]: the server's session, stats and run documents, and its problem body.
//! - [`health`]: `/healthz`: liveness and what the real-time loop was granted.
//! - [`identify`]: system identification's options and result (base parameters, standard
//!   errors, the parameter block to apply, the fit series).
//! - [`merge_patch`]: RFC 7396 JSON merge patch, the one way a partial document changes a whole.
//! - [`presets`]: the paper's Table 1 and Figure 6 configurations, and their wire form.
//! - [`rig`]: hardware rigs as a resource (`/api/v1/devices`) and a session's plant choice.
//! - [`telemetry`]: live stream messages (frames, events, drop notices) and client commands.
//! - [`trajectory`]: a trajectory recorded elsewhere as CSV (pendulab's export or
//!   RealAIGym's layout), read into pendulab's coordinates; errors name line and column.
//! - [`keys`]: the zenoh key expressions under `pendulab/<node>/…`.
//! - [`external`]: the external controller's observations, torque commands and stats.
//! - [`device`]: the device wire protocol (COBS frames, CRC-32, messages, a streaming
//!   decoder) between the lab and a rig or the emulator; `DEVICE.md` is its spec.
//!
//! Everything here except [`device`] (a binary codec) is serde data with
//! `deny_unknown_fields`: a misspelt field is an error, never silently ignored. The wire
//! types of the HTTP API derive `schemars::JsonSchema`, so the server's OpenAPI document is
//! generated from these types (the crate knows no HTTP). No async, no I/O.

pub mod access;
pub mod actuator;
pub mod analysis;
pub mod benchmark;
pub mod columns;
pub mod controller;
pub mod device;
pub mod excite;
pub mod external;
pub mod geometry;
pub mod health;
pub mod identify;
pub mod keys;
pub mod maneuver;
pub mod merge_patch;
pub mod params;
pub mod presets;
pub mod rig;
pub mod run;
pub mod sensor;
pub mod session;
pub mod sites;
pub mod study;
pub mod swing_up;
pub mod telemetry;
pub mod timing;
pub mod trajectory;
pub mod trajectory_swing_up;
pub mod validate;

pub use actuator::{ActuatorSpec, DisturbanceSpec, Joint, TorquePulse};
pub use analysis::Analysis;
pub use controller::{
    ControllerSpec, EkfSpec, ExternalSpec, Fallback, LqgSpec, LqrSpec, OpenLoopSpec, Pole,
    PolePlacementSpec, PolePlane,
};
pub use maneuver::{Maneuver, ScheduleRule, ScheduleSpec};
pub use params::{PendulumParams, PlantParams};
pub use run::{LoopSpec, RunConfig, RunSummary, Sample};
pub use sensor::SensorSpec;
pub use session::{Problem, SessionState};
pub use validate::{FieldError, Validate, ValidationErrors};

/// Schema version carried by every message type that leaves the process.
pub const SCHEMA_VERSION: u32 = 1;

/// A 4×4 matrix as an array of rows (the wire form of Q1, P0, Q).
pub type Mat4 = [[f64; 4]; 4];
/// A 2×2 matrix as an array of rows (the wire form of the measurement covariance R).
pub type Mat2 = [[f64; 2]; 2];
/// A state vector `[θ1 (rad), ω1 (rad/s), θ2 (rad), ω2 (rad/s)]`, absolute angles from the horizontal.
pub type State = [f64; 4];
