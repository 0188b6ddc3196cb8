//! RealAIGym's pendubot benchmarks (DFKI's `double_pendulum` leaderboards), written from
//! their published protocol (realaigym.md; file names there are paths in their
//! repositories, DP = `double_pendulum`, LB = `real_ai_gym_leaderboard`).
//!
//! Pure like the rest of the crate: this module scores what a simulation or an experiment
//! recorded. Section and formula numbers in the docs are realaigym.md's.
//!
//! # Layout
//! - [`trajectory`]: rows in RealAIGym's relative coordinates, pendulab's absolute state to
//!   and from them, the end-effector height.
//! - [`metrics`]: the leaderboard metrics (§2) and the height rule.
//! - [`score`]: the RealAI scores v1, v2, v3 and their weight tables (§3), hardware rows.
//! - [`model_file`]: the model parameter files in RealAIGym's terms (§1).
//! - [`csv`]: their trajectory CSV, written and read.

pub mod csv;
pub mod metrics;
pub mod model_file;
pub mod score;
pub mod trajectory;

mod error;

pub use error::BenchmarkError;
