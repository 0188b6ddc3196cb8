//! The one error type of the mathematics.

use pendulab_protocol::ValidationErrors;

/// What can go wrong when designing a controller or running a loop.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    /// The configuration breaks a rule (caught before any arithmetic).
    #[error("invalid configuration: {0}")]
    Invalid(#[from] ValidationErrors),
    /// The Riccati iteration did not converge, or its solution does not stabilize.
    #[error("Riccati equation at θ1 = {theta1:.6} rad: {reason}")]
    Riccati {
        /// Linearization point.
        theta1: f64,
        /// What failed.
        reason: String,
    },
    /// The linearized pair (Φ, Γ) is not controllable there (to working precision).
    #[error("uncontrollable at θ1 = {theta1:.6} rad (controllability rank {rank} < 4)")]
    Uncontrollable {
        /// Linearization point.
        theta1: f64,
        /// Numerical rank of the controllability matrix.
        rank: usize,
    },
    /// Pole placement failed (e.g. the result is not finite).
    #[error("pole placement at θ1 = {theta1:.6} rad: {reason}")]
    Placement {
        /// Linearization point.
        theta1: f64,
        /// What failed.
        reason: String,
    },
    /// The matrix exponential of the zero-order hold was not finite.
    #[error("discretization at θ1 = {theta1:.6} rad produced non-finite matrices")]
    Discretization {
        /// Linearization point.
        theta1: f64,
    },
}
