//! Time-varying LQR along a planned trajectory: the finite-horizon discrete Riccati
//! recursion on the linearisation of the RK4 step at each (x_k, u_k) — the paper's
//! eqs. (27)–(29) with time indices instead of the stationary limit:
//!
//! ```text
//! S_N = S_∞                                  (eq. 27 at the top: the catch's DARE)
//! R_k = Q2 + B_kᵀ S_{k+1} B_k                (eq. 28)
//! K_k = R_k⁻¹ B_kᵀ S_{k+1} A_k               (eq. 29)
//! S_k = Q1 + A_kᵀ S_{k+1} (A_k − B_k K_k)    (eq. 27, one step of the recursion)
//! u = u_k − K_k (x − x_k)                    (eq. 24 along the plan)
//! ```
//!
//! Starting the recursion from the catch LQR's S_∞ makes K_{N−1} → K_∞ as the plan
//! arrives at the top, so the hand-off to the stationary LQR is continuous.

use super::discrete::step_with_jacobians;
use crate::equilibrium::u0;
use crate::lqr::{lqr, LqrDesign};
use crate::{ControlError, Mat4, Model, Row4, Vec4};

/// The stationary LQR at the state `goal` (an upright equilibrium), on the RK4 step's
/// exact linearisation (eqs. 27–29).
pub fn top_lqr(
    model: &Model,
    goal: &Vec4,
    h: f64,
    q1: &Mat4,
    q2: f64,
) -> Result<LqrDesign, ControlError> {
    let (_, a, b) = step_with_jacobians(model, goal, u0(model, goal[0]), h);
    lqr(&a, &b, q1, q2).map_err(|e| ControlError::Riccati {
        theta1: goal[0],
        reason: e.to_string(),
    })
}

/// The gains K_0 … K_{N−1} along `x` (N + 1 states) and `u` (N torques), from S_N = `s_n`.
pub fn gains(
    model: &Model,
    x: &[Vec4],
    u: &[f64],
    h: f64,
    q1: &Mat4,
    q2: f64,
    s_n: &Mat4,
) -> Vec<Row4> {
    let n = u.len();
    let mut k_gains = vec![Row4::zeros(); n];
    let mut s = *s_n;
    for k in (0..n).rev() {
        let (_, a, b) = step_with_jacobians(model, &x[k], u[k], h);
        let sb = s * b;
        let r = q2 + b.dot(&sb);
        let kk: Row4 = sb.transpose() * a / r;
        s = q1 + a.transpose() * s * (a - b * kk);
        s = (s + s.transpose()) * 0.5;
        k_gains[k] = kk;
    }
    k_gains
}
