//! Discrete LQR from the algebraic Riccati equation (paper eqs. 26–30).
//!
//! The DARE is solved by the structure-preserving doubling algorithm (SDA; Chu, Fan &
//! Lin 2005): each iteration squares the horizon, so the slow modes of a 1 ms sampled
//! pendulum (|z| ≈ 0.999) converge in ~20 iterations, where the plain Riccati recursion
//! needs tens of thousands.

use nalgebra::Complex;

use crate::{h_matrix, Mat4, Row4, Vec4};

/// A solved LQR design at one linearization.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LqrDesign {
    /// The gain K = R⁻¹ΓᵀS∞Φ (eq. 29), R = Q2 + ΓᵀS∞Γ (eq. 28).
    pub k: Row4,
    /// The stabilizing solution S∞ of eq. (27).
    pub s: Mat4,
    /// ‖S − Φᵀ(S − SΓR⁻¹ΓᵀS)Φ − Q1‖ / ‖S‖ (Frobenius).
    pub residual: f64,
    /// Doubling iterations used.
    pub iterations: usize,
}

/// Why the Riccati equation has no usable solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RiccatiError {
    /// The doubling iteration did not settle.
    #[error("no convergence after {0} doubling iterations")]
    NoConvergence(usize),
    /// A matrix to invert was singular, or numbers overflowed.
    #[error("numerical breakdown ({0})")]
    Breakdown(&'static str),
    /// The solution does not stabilize the loop (the pair is not stabilizable/detectable).
    #[error("closed loop not stable (spectral radius {0:.9})")]
    NotStabilizing(f64),
}

const MAX_ITER: usize = 64;

/// Solves X = AᵀXA − AᵀXB(R + BᵀXB)⁻¹BᵀXA + Q, given G = BR⁻¹Bᵀ, by doubling.
///
/// Iterates A ← A(I + GH)⁻¹A, G ← G + A(I + GH)⁻¹GAᵀ, H ← H + Aᵀ H (I + GH)⁻¹A
/// from (A, G, Q); H converges to the stabilizing X.
pub fn dare_sda(a: &Mat4, g: &Mat4, q: &Mat4) -> Result<(Mat4, usize), RiccatiError> {
    let i4 = Mat4::identity();
    let (mut a, mut g, mut h) = (*a, *g, *q);
    for it in 1..=MAX_ITER {
        let w = i4 + g * h;
        let lu = w.lu();
        let w_inv_a = lu
            .solve(&a)
            .ok_or(RiccatiError::Breakdown("I + GH singular"))?;
        let w_inv_g = lu
            .solve(&g)
            .ok_or(RiccatiError::Breakdown("I + GH singular"))?;
        let a_next = a * w_inv_a;
        let g_next = g + a * w_inv_g * a.transpose();
        let h_next = h + a.transpose() * h * w_inv_a;
        let h_next = (h_next + h_next.transpose()) * 0.5;
        let g_next = (g_next + g_next.transpose()) * 0.5;
        if !h_next.iter().all(|v| v.is_finite()) {
            return Err(RiccatiError::Breakdown("overflow"));
        }
        let change = (h_next - h).norm();
        let size = h_next.norm();
        a = a_next;
        g = g_next;
        h = h_next;
        if change <= 1e-15 * size.max(f64::MIN_POSITIVE)
            || (change <= 1e-13 * size && a.norm() < 1e-12)
        {
            return Ok((h, it));
        }
    }
    Err(RiccatiError::NoConvergence(MAX_ITER))
}

/// Solves eqs. (27)–(29) for the pair (Φ, Γ) with weights Q1 (4×4) and Q2 (scalar).
pub fn lqr(phi: &Mat4, gamma: &Vec4, q1: &Mat4, q2: f64) -> Result<LqrDesign, RiccatiError> {
    let g = gamma * gamma.transpose() / q2;
    let (s, iterations) = dare_sda(phi, &g, q1)?;
    let r = q2 + (gamma.transpose() * s * gamma)[(0, 0)];
    if r <= 0.0 || !r.is_finite() {
        return Err(RiccatiError::Breakdown("Q2 + ΓᵀSΓ not positive"));
    }
    let k: Row4 = gamma.transpose() * s * phi / r;
    let residual = riccati_residual(phi, gamma, q1, q2, &s);
    let radius = spectral_radius(&(phi - gamma * k));
    if radius.is_nan() || radius >= 1.0 {
        return Err(RiccatiError::NotStabilizing(radius));
    }
    Ok(LqrDesign {
        k,
        s,
        residual,
        iterations,
    })
}

/// Q1 = ρHᵀH (eq. 30).
pub fn q1_from_rho(rho: f64) -> Mat4 {
    let h = h_matrix();
    h.transpose() * h * rho
}

/// Relative residual of eq. (27) at S.
pub fn riccati_residual(phi: &Mat4, gamma: &Vec4, q1: &Mat4, q2: f64, s: &Mat4) -> f64 {
    let r = q2 + (gamma.transpose() * s * gamma)[(0, 0)];
    let sg = s * gamma;
    let inner = s - sg * sg.transpose() / r;
    let rhs = phi.transpose() * inner * phi + q1;
    (s - rhs).norm() / s.norm().max(f64::MIN_POSITIVE)
}

/// Eigenvalues of a 4×4 real matrix.
pub fn eigenvalues(m: &Mat4) -> [Complex<f64>; 4] {
    let e = m.complex_eigenvalues();
    [e[0], e[1], e[2], e[3]]
}

/// Largest |λ| of a 4×4 real matrix.
pub fn spectral_radius(m: &Mat4) -> f64 {
    eigenvalues(m).iter().map(|z| z.norm()).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::linearize;
    use crate::Model;
    use pendulab_protocol::PendulumParams;
    use std::f64::consts::FRAC_PI_4;

    fn table1_design(theta1: f64, rho: f64, eta: f64) -> (crate::linear::LinearModel, LqrDesign) {
        let m = Model::new(&PendulumParams::default());
        let lin = linearize(&m, theta1, 1e-3).unwrap();
        let d = lqr(&lin.phi, &lin.gamma, &q1_from_rho(rho), eta).unwrap();
        (lin, d)
    }

    #[test]
    fn riccati_residual_is_tiny_and_loop_is_stable_along_the_path() {
        for i in 0..=18 {
            let th1 = FRAC_PI_4 + i as f64 * std::f64::consts::PI / 36.0;
            for (rho, eta) in [(1.0, 10.0), (10.0, 1.0), (100.0, 0.1)] {
                let (lin, d) = table1_design(th1, rho, eta);
                assert!(d.residual < 1e-9, "residual {:e} at θ1={th1}", d.residual);
                let radius = spectral_radius(&(lin.phi - lin.gamma * d.k));
                assert!(radius < 1.0, "radius {radius}");
                // S is the symmetric positive definite solution.
                assert!((d.s - d.s.transpose()).norm() < 1e-12 * d.s.norm());
                assert!(d.s.symmetric_eigenvalues().min() > 0.0);
            }
        }
    }

    #[test]
    fn gain_minimizes_the_cost_against_perturbed_gains() {
        // J(K) = x0ᵀ P_K x0 with P_K = Q1 + KᵀQ2K + (Φ−ΓK)ᵀ P_K (Φ−ΓK); LQR's K gives J = x0ᵀSx0
        // and any other stabilizing gain costs more.
        let (lin, d) = table1_design(FRAC_PI_4, 1.0, 10.0);
        let q1 = q1_from_rho(1.0);
        let cost = |k: &Row4| {
            let acl = lin.phi - lin.gamma * k;
            let qk = q1 + k.transpose() * k * 10.0;
            // Lyapunov equation by doubling: P = Σ (Aᵀ)^i Qk A^i.
            let (mut p, mut a) = (qk, acl);
            for _ in 0..40 {
                p += a.transpose() * p * a;
                a *= a;
            }
            let x0 = Vec4::new(0.05, 0.0, 0.02, 0.0);
            (x0.transpose() * p * x0)[(0, 0)]
        };
        let j_opt = cost(&d.k);
        let x0 = Vec4::new(0.05, 0.0, 0.02, 0.0);
        let j_s = (x0.transpose() * d.s * x0)[(0, 0)];
        assert!((j_opt - j_s).abs() < 1e-6 * j_s, "{j_opt} vs {j_s}");
        for j in 0..4 {
            for sign in [-1.0, 1.0] {
                let mut k = d.k;
                k[j] *= 1.0 + sign * 0.01;
                assert!(cost(&k) > j_opt, "perturbing K[{j}] lowered the cost");
            }
        }
    }

    #[test]
    fn matches_the_plain_riccati_recursion() {
        // Slow but obviously right: iterate eq. (27) from S = Q1 until it stops moving.
        let m = Model::new(&PendulumParams::default());
        let lin = linearize(&m, FRAC_PI_4, 1e-2).unwrap();
        let q1 = q1_from_rho(1.0);
        let d = lqr(&lin.phi, &lin.gamma, &q1, 10.0).unwrap();
        let mut s = q1;
        for _ in 0..200_000 {
            let r = 10.0 + (lin.gamma.transpose() * s * lin.gamma)[(0, 0)];
            let sg = s * lin.gamma;
            s = lin.phi.transpose() * (s - sg * sg.transpose() / r) * lin.phi + q1;
            // Rounding's antisymmetric part grows like Φᵀ·Φ on an unstable plant: keep it out.
            s = (s + s.transpose()) * 0.5;
        }
        assert!(
            (s - d.s).norm() < 1e-8 * d.s.norm(),
            "{:e}",
            (s - d.s).norm() / d.s.norm()
        );
    }

    #[test]
    fn unstabilizable_pair_is_an_error() {
        // An unstable mode (z = 1.5) that Γ cannot reach: no stabilizing gain exists.
        let phi = Mat4::from_diagonal(&Vec4::new(1.5, 0.5, 0.6, 0.7));
        let gamma = Vec4::new(0.0, 1.0, 1.0, 1.0);
        let q1 = Mat4::identity();
        assert!(lqr(&phi, &gamma, &q1, 1.0).is_err());
    }
}
