//! The trajectory swing-up: a swing-up from hanging optimised on the design model, tracked
//! by time-varying LQR, then held by the LQR at the top.
//!
//! # Layout
//! - [`discrete`]: the RK4 step the plan lives on and its exact Jacobians.
//! - [`ilqr`]: the swing-up as an optimal control problem with smooth torque, and iLQR.
//! - [`tvlqr`]: the finite-horizon Riccati recursion along the plan, and the top's LQR.
//! - [`plan`]: a plan (trajectory, gains), its cache, and the law that follows it.

pub mod discrete;
pub mod ilqr;
pub mod plan;
pub mod tvlqr;

pub use plan::{Plan, TrajectorySwingUp};
