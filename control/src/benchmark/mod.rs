//! RealAIGym's pendubot benchmarks (DFKI's `double_pendulum` leaderboards), written from
//! their published protocol (realaigym.md; file names there are paths in their
//! repositories, DP = `double_pendulum`, LB = `real_ai_gym_leaderboard`).
//!
//! Pure like the rest of the crate: this module defines what to run and scores what comes
//! back; a runner simulates. Section and formula numbers in the docs are realaigym.md's.
//!
//! # Layout
//! - [`trajectory`]: rows in RealAIGym's relative coordinates, pendulab's absolute state to
//!   and from them, the end-effector height.
//! - [`metrics`]: the leaderboard metrics (§2) and the height rule.
//! - [`score`]: the RealAI scores v1, v2, v3 and their weight tables (§3), hardware rows.
//! - [`model_file`]: the model parameter files in RealAIGym's terms (§1).
//! - [`perturbation`]: the seeded Gaussian torque pulses of robustness_v2 (§4).
//! - [`robust`]: the robustness success rule, families, runs and scores (§4).
//! - [`board`]: `sim-v1`, `sim-v2`, `robust-v1`, `robust-v2`, each resolved once.
//! - [`csv`]: their trajectory CSV, written and read.
//! - [`as_study`]: a board run as a study: its points and its table.
//! - [`runner`]: a board's runs through pendulab's control loop, and the board's table.
//!
//! # A runner's loop
//! ```
//! use pendulab_control::benchmark::board::{Board, BoardName};
//! use pendulab_control::benchmark::robust::RunOutcome;
//!
//! let board = Board::new("robust-v2".parse::<BoardName>()?);
//! let outcomes: Vec<RunOutcome> = board
//!     .runs()
//!     .into_iter()
//!     .map(|spec| {
//!         // Simulate `board.plant_for(&spec)` under `spec.condition`, seeded by
//!         // `spec.seed`, record the true states, then:
//!         let states = [board.x0];
//!         let success = board.run_success(&states)?;
//!         Ok(RunOutcome { spec, success })
//!     })
//!     .collect::<Result<_, pendulab_control::benchmark::BenchmarkError>>()?;
//! let score = board.score_runs(&outcomes)?;
//! assert_eq!(score.overall, 0.0);
//! # Ok::<(), pendulab_control::benchmark::BenchmarkError>(())
//! ```

pub mod as_study;
pub mod board;
pub mod csv;
pub mod metrics;
pub mod model_file;
pub mod perturbation;
pub mod robust;
pub mod runner;
pub mod score;
pub mod trajectory;

mod error;

pub use error::BenchmarkError;
