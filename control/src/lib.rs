//! pendulab's mathematics: the rotary inverted pendulum of Gonçalves & Borges and its
//! controllers. Pure, synchronous and deterministic: no clocks, no I/O, seeded noise,
//! nalgebra static matrices, no allocation inside a control period.
//!
//! # Layout
//! - [`model`]: the nonlinear dynamics f(x, u) (eqs. 1–12) and its analytic Jacobians, with
//!   the general terms (centres of mass, Coulomb friction, rotor inertia).
//! - [`inertia`]: a rig of materials and sections resolved to masses, I_O1 and I_G2.
//! - [`equilibrium`]: upright equilibria and their torque u0(θ1).
//! - [`identify`]: system identification: the base-parameter regressor, Savitzky–Golay
//!   differentiation, least squares with standard errors, excitation signals.
//! - [`integrate`]: fixed-step RK4 with the torque held over the period.
//! - [`linear`]: linearization (eqs. 13–19), zero-order hold (eq. 20), controllability and
//!   observability.
//! - [`lqr`]: the discrete algebraic Riccati equation and the LQR gain (eqs. 26–30).
//! - [`place`]: pole placement by Ackermann's formula.
//! - [`ekf`]: the extended Kalman filter (eqs. 31–44).
//! - [`schedule`]: gain scheduling along the path of equilibria (eqs. 22–25).
//! - [`study`]: design studies: expansion into runs, per-point motor metrics, torque
//!   bisection and the summary.
//! - [`swing_up`]: swing-up from hanging by energy regulation (passivity, after
//!   Fantoni–Lozano–Spong and Åström–Furuta), an LQR catch on a cost-to-go level set.
//! - [`trajopt`]: the trajectory swing-up: iLQR on the design model with smooth torque,
//!   TVLQR tracking along the plan, the LQR catch at the top.
//! - [`noise`]: a seeded Gaussian generator (xoshiro256++ and Box–Muller).
//! - [`plant`]: the [`plant::Plant`] trait and the simulated plant (the run's truth, and the
//!   torque pulses the world adds on either joint).
//! - [`actuator`]: the motor between the law and the torque limit (response, noise).
//! - [`sensing`]: what the loop sees of a measurement (delay, speed noise).
//! - [`design`]: [`design::LoopDesign`], a run configuration resolved once (the only place
//!   the controller spec is turned into a loop).
//! - [`envelope`]: the one safety envelope (θ1 range, θ2, speed limits) every plant kind
//!   is checked by, and the wire text of each breach.
//! - [`closed_loop`]: one control period, whole runs and their summary.
//! - [`residual`]: the design model's one-step-ahead prediction error, and its RMS over a
//!   window: how far the plant departs from the model, live.
//! - [`analysis`]: the linear analysis at an equilibrium, as a wire document.
//! - [`benchmark`]: RealAIGym's pendubot leaderboards: trajectory, metrics, RealAI scores,
//!   robustness runs, the four boards, their CSV.
//!
//! State x = [θ1, ω1, θ2, ω2] (absolute angles from the horizontal, rad and rad/s),
//! input u = torque at joint O (N·m), output y = [θ1, θ2] (eq. 18).

pub mod actuator;
pub mod analysis;
pub mod benchmark;
pub mod closed_loop;
pub mod design;
pub mod ekf;
pub mod envelope;
pub mod equilibrium;
pub mod identify;
pub mod inertia;
pub mod integrate;
pub mod linear;
pub mod lqr;
pub mod model;
pub mod noise;
pub mod place;
pub mod plant;
pub mod residual;
pub mod schedule;
pub mod sensing;
pub mod study;
pub mod swing_up;
pub mod trajopt;

mod error;
#[cfg(test)]
mod realaigym_check;

pub use error::ControlError;
pub use model::Model;

/// State vector [θ1, ω1, θ2, ω2].
pub type Vec4 = nalgebra::SVector<f64, 4>;
/// Measurement vector [θ1, θ2].
pub type Vec2 = nalgebra::SVector<f64, 2>;
/// 4×4 matrix (F, Φ, P, Q, S).
pub type Mat4 = nalgebra::SMatrix<f64, 4, 4>;
/// 2×2 matrix (R of the EKF, innovation covariance).
pub type Mat2 = nalgebra::SMatrix<f64, 2, 2>;
/// 2×4 matrix (H).
pub type Mat24 = nalgebra::SMatrix<f64, 2, 4>;
/// 4×2 matrix (Kalman gain L).
pub type Mat42 = nalgebra::SMatrix<f64, 4, 2>;
/// 1×4 row (the state-feedback gain K).
pub type Row4 = nalgebra::SMatrix<f64, 1, 4>;

/// The measurement matrix H of eq. (19): both angles, no speeds.
pub fn h_matrix() -> Mat24 {
    Mat24::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
}

/// Converts a wire matrix (rows) to nalgebra.
pub fn mat4_from_rows(m: &pendulab_protocol::Mat4) -> Mat4 {
    Mat4::from_fn(|i, j| m[i][j])
}

/// Converts a wire 2×2 matrix (rows) to nalgebra.
pub fn mat2_from_rows(m: &pendulab_protocol::Mat2) -> Mat2 {
    Mat2::from_fn(|i, j| m[i][j])
}
