//! The swing-up as an optimal control problem, solved by iLQR (Li & Todorov, "Iterative
//! linear quadratic regulator design for nonlinear biological movement systems", ICINCO
//! 2004), with the regularisation and line search of Tassa, Erez & Todorov ("Synthesis and
//! stabilization of complex behaviors through online trajectory optimization", IROS 2012,
//! §II: eqs. 5–11 there; cited below as T-(n)).
//!
//! Smooth torque: the torque is part of the state, z = [x; u_{k−1}], and the decision is its
//! increment v_k = u_k − u_{k−1}, so the cost can weigh (Δu)² directly:
//!
//! ```text
//! z_{k+1} = [RK4(x_k, u_{k−1} + v_k); u_{k−1} + v_k]
//! A_z = [[A, B], [0, 1]],  B_z = [B; 1]          (A, B: `discrete::step_with_jacobians`)
//! ℓ_k = Ts (w_u u_k² + w_q |q̇_k|² + w_g |x_k − x*|²) + w_Δ v_k² + w_lim (|u_k| − u_lim)₊²
//! ℓ_N = w_f |x_N − x*|²
//! ```
//!
//! with q̇ = (ω1, ω2 − ω1), so |q̇|² = xᵀ W x with W on (ω1, ω2) = [[2, −1], [−1, 1]].
//!
//! Each iteration: a backward pass for the affine law v = v̄ + α k + K (z − z̄), then a
//! forward pass that accepts a step only if it lowers the total cost, so the accepted costs
//! decrease monotonically.

use nalgebra::{SMatrix, SVector};

use super::discrete::step_with_jacobians;
use crate::{Mat4, Model, Vec4};

type Vec5 = SVector<f64, 5>;
type Mat5 = SMatrix<f64, 5, 5>;
type Row5 = SMatrix<f64, 1, 5>;

/// Penalty weight on torque beyond the plan's limit (per N²·m²): large enough that the
/// optimum stays within it to a small fraction of a N·m.
const LIMIT_WEIGHT: f64 = 1.0e5;

/// The problem's weights (`TrajectorySwingUpSpec`'s, per unit as documented there).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weights {
    /// w_u on u² (per s).
    pub torque: f64,
    /// w_Δ on (u_k − u_{k−1})².
    pub smoothness: f64,
    /// w_q on |q̇|² (per s).
    pub velocity: f64,
    /// w_g on |x − x*|² (per s).
    pub goal: f64,
    /// w_f on |x_N − x*|².
    pub final_: f64,
}

/// One swing-up problem: from `x0` at rest to `goal` in `steps` periods of `h`.
#[derive(Debug, Clone, Copy)]
pub struct Problem<'a> {
    /// The design model.
    pub model: &'a Model,
    /// Period (s).
    pub h: f64,
    /// Periods N.
    pub steps: usize,
    /// Start state.
    pub x0: Vec4,
    /// Goal x*.
    pub goal: Vec4,
    /// |u| the plan may use (N·m).
    pub u_limit: f64,
    /// The cost's weights.
    pub weights: Weights,
}

/// A solved (or best-found) plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// x_0 … x_N.
    pub x: Vec<Vec4>,
    /// u_0 … u_{N−1} (N·m).
    pub u: Vec<f64>,
    /// The total cost after each accepted iteration, the initial guess's first.
    pub costs: Vec<f64>,
    /// Whether the relative improvement fell below the tolerance before the iteration cap.
    pub converged: bool,
}

/// Relative cost improvement below which the iteration stops.
const TOLERANCE: f64 = 1e-7;

impl Problem<'_> {
    fn limit_penalty(&self, u: f64) -> (f64, f64, f64) {
        let over = u.abs() - self.u_limit;
        if over > 0.0 {
            let s = u.signum();
            (
                LIMIT_WEIGHT * over * over,
                2.0 * LIMIT_WEIGHT * over * s,
                2.0 * LIMIT_WEIGHT,
            )
        } else {
            (0.0, 0.0, 0.0)
        }
    }

    fn velocity_form() -> Mat4 {
        let mut w = Mat4::zeros();
        w[(1, 1)] = 2.0;
        w[(1, 3)] = -1.0;
        w[(3, 1)] = -1.0;
        w[(3, 3)] = 1.0;
        w
    }

    /// ℓ_k at (x, u_{k−1}, v).
    fn stage_cost(&self, x: &Vec4, u_prev: f64, v: f64) -> f64 {
        let w = &self.weights;
        let u = u_prev + v;
        let e = x - self.goal;
        let qd = (x[1] * x[1] + (x[3] - x[1]).powi(2)) * w.velocity;
        self.h * (w.torque * u * u + qd + w.goal * e.norm_squared())
            + w.smoothness * v * v
            + self.limit_penalty(u).0
    }

    fn final_cost(&self, x: &Vec4) -> f64 {
        self.weights.final_ * (x - self.goal).norm_squared()
    }

    /// Rolls `u` out from x0: the states and the total cost.
    fn rollout(&self, u: &[f64]) -> (Vec<Vec4>, f64) {
        let mut x = Vec::with_capacity(u.len() + 1);
        x.push(self.x0);
        let mut cost = 0.0;
        let mut u_prev = 0.0;
        for &uk in u {
            let xk = x[x.len() - 1];
            cost += self.stage_cost(&xk, u_prev, uk - u_prev);
            x.push(super::discrete::step(self.model, &xk, uk, self.h));
            u_prev = uk;
        }
        cost += self.final_cost(&x[x.len() - 1]);
        (x, cost)
    }

    /// Solves from the zero-torque guess with at most `max_iterations` iterations.
    pub fn solve(&self, max_iterations: u32) -> Solution {
        self.solve_from(vec![0.0; self.steps], max_iterations)
    }

    /// Solves from the torque guess `u` (one per period).
    pub fn solve_from(&self, mut u: Vec<f64>, max_iterations: u32) -> Solution {
        let n = u.len();
        let (mut x, mut cost) = self.rollout(&u);
        let mut costs = vec![cost];
        let mut mu = 1e-6;
        let mut converged = false;
        let vel = Self::velocity_form();
        let w = self.weights;
        let mut big_k = vec![Row5::zeros(); n];
        let mut small_k = vec![0.0; n];
        let mut jac: Vec<(Mat4, Vec4)> = vec![(Mat4::zeros(), Vec4::zeros()); n];
        let mut iteration = 0;
        'outer: while iteration < max_iterations {
            iteration += 1;
            for k in 0..n {
                let (_, a, b) = step_with_jacobians(self.model, &x[k], u[k], self.h);
                jac[k] = (a, b);
            }
            // Backward pass (T-(5)…T-(11)); restarted with a larger μ if Q_vv ≤ 0.
            let (dv1, dv2) = loop {
                let e_n = x[n] - self.goal;
                let mut v_z = Vec5::zeros();
                v_z.fixed_rows_mut::<4>(0)
                    .copy_from(&(e_n * (2.0 * w.final_)));
                let mut v_zz = Mat5::zeros();
                v_zz.fixed_view_mut::<4, 4>(0, 0)
                    .copy_from(&(Mat4::identity() * (2.0 * w.final_)));
                let (mut dv1, mut dv2) = (0.0, 0.0);
                let mut ok = true;
                for k in (0..n).rev() {
                    let u_prev = if k == 0 { 0.0 } else { u[k - 1] };
                    let v = u[k] - u_prev;
                    let (a, b) = jac[k];
                    let mut az = Mat5::zeros();
                    az.fixed_view_mut::<4, 4>(0, 0).copy_from(&a);
                    az.fixed_view_mut::<4, 1>(0, 4).copy_from(&b);
                    az[(4, 4)] = 1.0;
                    let mut bz = Vec5::zeros();
                    bz.fixed_rows_mut::<4>(0).copy_from(&b);
                    bz[4] = 1.0;
                    // ℓ's derivatives.
                    let xk = x[k];
                    let e = xk - self.goal;
                    let (_, lim1, lim2) = self.limit_penalty(u[k]);
                    let cu1 = 2.0 * self.h * w.torque * u[k] + lim1;
                    let cu2 = 2.0 * self.h * w.torque + lim2;
                    let mut l_z = Vec5::zeros();
                    l_z.fixed_rows_mut::<4>(0)
                        .copy_from(&((vel * xk * w.velocity + e * w.goal) * (2.0 * self.h)));
                    l_z[4] = cu1;
                    let mut l_zz = Mat5::zeros();
                    l_zz.fixed_view_mut::<4, 4>(0, 0).copy_from(
                        &((vel * w.velocity + Mat4::identity() * w.goal) * (2.0 * self.h)),
                    );
                    l_zz[(4, 4)] = cu2;
                    let l_v = cu1 + 2.0 * w.smoothness * v;
                    let l_vv = cu2 + 2.0 * w.smoothness;
                    let mut l_vz = Row5::zeros();
                    l_vz[4] = cu2;
                    // T-(5): the Q function's expansion, μ on V_zz' (T-(10)).
                    let v_zz_reg = v_zz + Mat5::identity() * mu;
                    let q_z = l_z + az.transpose() * v_z;
                    let q_v = l_v + bz.dot(&v_z);
                    let q_zz = l_zz + az.transpose() * v_zz * az;
                    let q_vv = l_vv + (bz.transpose() * v_zz_reg * bz)[(0, 0)];
                    let q_vz = l_vz + bz.transpose() * v_zz_reg * az;
                    if q_vv.is_nan() || q_vv <= 0.0 || q_vv.is_infinite() {
                        ok = false;
                        break;
                    }
                    // T-(6): k = −Q_vv⁻¹ Q_v, K = −Q_vv⁻¹ Q_vz.
                    let kk = -q_v / q_vv;
                    let kg = -q_vz / q_vv;
                    small_k[k] = kk;
                    big_k[k] = kg;
                    // T-(11): the value function's expansion under the new law.
                    dv1 += kk * q_v;
                    dv2 += 0.5 * kk * kk * q_vv;
                    v_z = q_z
                        + kg.transpose() * (q_vv * kk)
                        + kg.transpose() * q_v
                        + q_vz.transpose() * kk;
                    v_zz = q_zz
                        + kg.transpose() * kg * q_vv
                        + kg.transpose() * q_vz
                        + q_vz.transpose() * kg;
                    v_zz = (v_zz + v_zz.transpose()) * 0.5;
                }
                if ok {
                    break (dv1, dv2);
                }
                mu = (mu * 10.0).max(1e-6);
                if mu > 1e10 {
                    break 'outer;
                }
            };
            // Forward pass with a backtracking line search on α.
            let mut alpha = 1.0;
            let mut accepted = false;
            while alpha > 1e-4 {
                let mut xn = Vec::with_capacity(n + 1);
                xn.push(self.x0);
                let mut un = Vec::with_capacity(n);
                let mut c = 0.0;
                let mut u_prev_new = 0.0;
                for k in 0..n {
                    let u_prev_old = if k == 0 { 0.0 } else { u[k - 1] };
                    let mut dz = Vec5::zeros();
                    dz.fixed_rows_mut::<4>(0).copy_from(&(xn[k] - x[k]));
                    dz[4] = u_prev_new - u_prev_old;
                    let v_old = u[k] - u_prev_old;
                    let v_new = v_old + alpha * small_k[k] + (big_k[k] * dz)[(0, 0)];
                    let uk = u_prev_new + v_new;
                    c += self.stage_cost(&xn[k], u_prev_new, v_new);
                    let next = super::discrete::step(self.model, &xn[k], uk, self.h);
                    xn.push(next);
                    un.push(uk);
                    u_prev_new = uk;
                }
                c += self.final_cost(&xn[n]);
                let expected = -(alpha * dv1 + alpha * alpha * dv2);
                if c.is_finite() && c < cost && (cost - c) >= 1e-4 * expected.max(0.0) {
                    let improvement = (cost - c) / cost.max(f64::MIN_POSITIVE);
                    x = xn;
                    u = un;
                    cost = c;
                    costs.push(cost);
                    accepted = true;
                    if improvement < TOLERANCE {
                        converged = true;
                    }
                    break;
                }
                alpha *= 0.5;
            }
            if accepted {
                mu = (mu / 10.0).max(1e-9);
                if converged {
                    break;
                }
            } else {
                mu *= 10.0;
                if mu > 1e10 {
                    // No descent direction left at any regularisation: a local minimum.
                    converged = true;
                    break;
                }
            }
        }
        Solution {
            x,
            u,
            costs,
            converged,
        }
    }

    /// The total cost of a torque sequence from x0 (the objective the solver lowers).
    pub fn cost_of(&self, u: &[f64]) -> f64 {
        self.rollout(u).1
    }
}
