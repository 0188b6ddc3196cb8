//! The linear analysis at one equilibrium (what `pendulab analyze` and `/analysis` return).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Linearization, discretization, LQR design and observability at θ1 (paper eqs. 13–30, 37–44).
///
/// Matrices are arrays of rows. Capitalized names follow the paper's symbols.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Analysis {
    /// Schema version of this document.
    pub v: u32,
    /// The equilibrium's θ1 (rad); θ2 = π/2, ω = 0.
    pub theta1: f64,
    /// Equilibrium torque u0 = (m1/2 + m2) g l1 cos θ1 (N·m).
    pub u0: f64,
    /// Sampling period used for Φ, Γ (s).
    pub ts: f64,
    /// Continuous state matrix F = ∂f/∂x (eq. 16).
    #[serde(rename = "F")]
    pub f: Vec<Vec<f64>>,
    /// Continuous input matrix G = ∂f/∂u (eq. 16), as a column.
    #[serde(rename = "G")]
    pub g: Vec<Vec<f64>>,
    /// Zero-order-hold state matrix Φ = e^{F Ts} (eq. 20).
    #[serde(rename = "Phi")]
    pub phi: Vec<Vec<f64>>,
    /// Zero-order-hold input matrix Γ = ∫₀^Ts e^{Fτ} dτ G (eq. 20), as a column.
    #[serde(rename = "Gamma")]
    pub gamma: Vec<Vec<f64>>,
    /// Measurement matrix H (eq. 19).
    #[serde(rename = "H")]
    pub h: Vec<Vec<f64>>,
    /// Continuous open-loop poles, eigenvalues of F, as [re, im] (1/s).
    pub open_loop_poles_s: Vec<[f64; 2]>,
    /// The controller's gain K (eq. 29, or Ackermann for pole placement); empty for open loop.
    #[serde(rename = "K")]
    pub k: Vec<f64>,
    /// Eigenvalues of Φ − ΓK as [re, im] (z-plane).
    pub closed_loop_poles: Vec<[f64; 2]>,
    /// The same poles mapped to the s-plane, ln(z)/Ts, as [re, im] (1/s).
    pub closed_loop_poles_s: Vec<[f64; 2]>,
    /// Relative residual of the Riccati equation (27) at the solution, for LQR/LQG.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub riccati_residual: Option<f64>,
    /// Rank of [Γ ΦΓ Φ²Γ Φ³Γ].
    pub controllability_rank: usize,
    /// Condition number (σmax/σmin) of the controllability matrix.
    pub controllability_condition: f64,
    /// Rank of [H; HΦ; HΦ²; HΦ³].
    pub observability_rank: usize,
    /// Condition number of the observability matrix.
    pub observability_condition: f64,
    /// Steady-state EKF correction gain L = P⁻Hᵀ(HP⁻Hᵀ + R)⁻¹ with Φe = I + Ts·F (4×2).
    pub kalman_gain: Vec<Vec<f64>>,
    /// The controller kind the gain was designed for.
    pub controller: String,
}
