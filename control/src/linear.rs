//! Linearization at an equilibrium and its zero-order-hold discretization (eqs. 13–21).

use nalgebra::{SMatrix, SVector};

use crate::equilibrium::{u0, upright};
use crate::{h_matrix, ControlError, Mat4, Model, Vec4};

/// The continuous and discrete linear models at one equilibrium (x0, u0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearModel {
    /// Equilibrium θ1 (rad).
    pub theta1: f64,
    /// Equilibrium state x0 = [θ1, 0, π/2, 0].
    pub x0: Vec4,
    /// Equilibrium torque u0 (N·m).
    pub u0: f64,
    /// F = ∂f/∂x at (x0, u0) (eq. 16).
    pub f: Mat4,
    /// G = ∂f/∂u at (x0, u0) (eq. 16).
    pub g: Vec4,
    /// Sampling period (s).
    pub ts: f64,
    /// Φ = e^{F Ts} (eq. 20).
    pub phi: Mat4,
    /// Γ = ∫₀^Ts e^{Fτ} dτ G (eq. 20).
    pub gamma: Vec4,
}

/// Linearizes the model at the upright equilibrium θ1 and discretizes it with period `ts`.
pub fn linearize(model: &Model, theta1: f64, ts: f64) -> Result<LinearModel, ControlError> {
    let x0 = upright(theta1);
    let u = u0(model, theta1);
    let (f, g) = model.jacobians(&x0, u);
    let (phi, gamma) = zoh(&f, &g, ts);
    if !phi.iter().chain(gamma.iter()).all(|v| v.is_finite()) {
        return Err(ControlError::Discretization { theta1 });
    }
    Ok(LinearModel {
        theta1,
        x0,
        u0: u,
        f,
        g,
        ts,
        phi,
        gamma,
    })
}

/// Zero-order hold: exp([[F, G], [0, 0]]·Ts) = [[Φ, Γ], [0, 1]] (Van Loan's block form).
pub fn zoh(f: &Mat4, g: &Vec4, ts: f64) -> (Mat4, Vec4) {
    let mut m = SMatrix::<f64, 5, 5>::zeros();
    m.fixed_view_mut::<4, 4>(0, 0).copy_from(&(f * ts));
    m.fixed_view_mut::<4, 1>(0, 4).copy_from(&(g * ts));
    let e = m.exp();
    (
        e.fixed_view::<4, 4>(0, 0).into_owned(),
        e.fixed_view::<4, 1>(0, 4).into_owned(),
    )
}

/// Controllability matrix [Γ ΦΓ Φ²Γ Φ³Γ].
pub fn controllability(phi: &Mat4, gamma: &Vec4) -> Mat4 {
    let mut c = Mat4::zeros();
    let mut col = *gamma;
    for j in 0..4 {
        c.set_column(j, &col);
        col = phi * col;
    }
    c
}

/// Observability matrix [H; HΦ; HΦ²; HΦ³] for H of eq. (19).
pub fn observability(phi: &Mat4) -> SMatrix<f64, 8, 4> {
    let h = h_matrix();
    let mut o = SMatrix::<f64, 8, 4>::zeros();
    let mut hp = h;
    for i in 0..4 {
        o.fixed_view_mut::<2, 4>(2 * i, 0).copy_from(&hp);
        hp *= phi;
    }
    o
}

/// Numerical rank and condition number σmax/σmin from the singular values of an
/// R-row matrix: the rank counts σ above max(R, 4)·ε·σmax (the LAPACK convention).
pub fn rank_and_condition_from_sv(sv: &[f64], rows: usize) -> (usize, f64) {
    let smax = sv.iter().copied().fold(0.0, f64::max);
    let smin = sv.iter().copied().fold(f64::INFINITY, f64::min);
    let tol = (rows.max(sv.len()) as f64) * f64::EPSILON * smax;
    let rank = sv.iter().filter(|&&s| s > tol).count();
    let cond = if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    };
    (rank, cond)
}

/// Rank and condition number of the controllability matrix.
pub fn controllability_rank(c: &Mat4) -> (usize, f64) {
    let sv: SVector<f64, 4> = c.svd(false, false).singular_values;
    rank_and_condition_from_sv(sv.as_slice(), 4)
}

/// Rank and condition number of the observability matrix.
pub fn observability_rank(o: &SMatrix<f64, 8, 4>) -> (usize, f64) {
    let sv: SVector<f64, 4> = o.svd(false, false).singular_values;
    rank_and_condition_from_sv(sv.as_slice(), 8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::PendulumParams;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

    #[test]
    fn zoh_matches_a_fine_euler_integral_and_the_series() {
        let m = Model::new(&PendulumParams::default());
        let lin = linearize(&m, FRAC_PI_4, 1e-3).unwrap();
        // Φ ≈ I + F Ts + F² Ts²/2 + F³Ts³/6; Γ ≈ (I Ts + F Ts²/2 + F² Ts³/6) G
        let (f, ts) = (lin.f, lin.ts);
        // Φ = Σ (F Ts)ⁿ/n!, Γ = Σ Fⁿ Tsⁿ⁺¹/(n+1)! G: 20 terms are exact to rounding here.
        let (mut term, mut phi_series, mut int_series) =
            (Mat4::identity(), Mat4::identity(), Mat4::identity() * ts);
        for n in 1..20 {
            term = term * f * ts / n as f64;
            phi_series += term;
            int_series += term * ts / (n + 1) as f64;
        }
        let gam_series = int_series * lin.g;
        assert!(
            (lin.phi - phi_series).norm() < 1e-13,
            "{:e}",
            (lin.phi - phi_series).norm()
        );
        assert!(
            (lin.gamma - gam_series).norm() < 1e-15,
            "{:e}",
            (lin.gamma - gam_series).norm()
        );

        // Independent check: the discrete step equals integrating the linear ODE exactly.
        let mut x = Vec4::new(0.01, -0.02, 0.015, 0.0);
        let x_start = x;
        let du = 0.1;
        let n = 10_000;
        let h = ts / n as f64;
        for _ in 0..n {
            let k1 = f * x + lin.g * du;
            let k2 = f * (x + k1 * (h / 2.0)) + lin.g * du;
            let k3 = f * (x + k2 * (h / 2.0)) + lin.g * du;
            let k4 = f * (x + k3 * h) + lin.g * du;
            x += (k1 + 2.0 * k2 + 2.0 * k3 + k4) * (h / 6.0);
        }
        let discrete = lin.phi * x_start + lin.gamma * du;
        assert!((x - discrete).norm() < 1e-13, "{:e}", (x - discrete).norm());
    }

    #[test]
    fn linear_model_predicts_the_nonlinear_step_to_second_order() {
        let m = Model::new(&PendulumParams::default());
        let lin = linearize(&m, FRAC_PI_4, 1e-3).unwrap();
        let residual = |scale: f64| {
            let dx = Vec4::new(1.0, -0.5, 0.7, 0.3) * scale;
            let du = 0.4 * scale;
            let nonlinear =
                crate::integrate::advance(&m, &(lin.x0 + dx), lin.u0 + du, 1e-3, 4) - lin.x0;
            let linear = lin.phi * dx + lin.gamma * du;
            ((nonlinear - linear).norm(), (nonlinear - dx).norm())
        };
        let (r2, step2) = residual(1e-2);
        let (r3, _) = residual(1e-3);
        // The residual is O(|δ|²): shrinking δ by 10 shrinks it ~100×, and it is a small
        // part of what the step itself changes.
        let ratio = r2 / r3;
        assert!((80.0..120.0).contains(&ratio), "ratio {ratio}");
        assert!(r2 < 5e-2 * step2, "{r2:e} vs step {step2:e}");
    }

    /// RealAIGym's design_C.1/model_1.0 (`realaigym.md` §1) with its friction and rotors.
    fn realaigym_c1() -> PendulumParams {
        let (m2, r2) = (0.62557, 0.25569);
        PendulumParams {
            m1: 0.52346,
            m2,
            l1: 0.2,
            l2: 0.3,
            d1: 0.001,
            d2: 0.001,
            i_o1: Some(0.031887),
            i_g2: Some(0.050870 - m2 * r2 * r2),
            r1: Some(0.2),
            r2: Some(r2),
            cf1: 0.16,
            cf2: 0.12,
            ir: 6.29e-5,
            gr: 6.0,
            ..PendulumParams::default()
        }
    }

    #[test]
    fn zoh_of_the_general_model_is_the_flow_jacobian_of_the_plant() {
        // (Φ, Γ) of eq. (20) is ∂x_{k+1}/∂(x_k, u_k) of the nonlinear plant at the
        // equilibrium: check it by central differences of a finely sub-stepped RK4 period.
        let m = Model::new(&realaigym_c1());
        let ts = 2e-3;
        for theta1 in [FRAC_PI_2, FRAC_PI_4] {
            let lin = linearize(&m, theta1, ts).unwrap();
            let flow = |x: &Vec4, u: f64| crate::integrate::advance(&m, x, u, ts, 64);
            let mut phi_fd = Mat4::zeros();
            for j in 0..4 {
                let eps = if j % 2 == 1 { 1e-7 } else { 1e-6 };
                let mut e = Vec4::zeros();
                e[j] = eps;
                let col = (flow(&(lin.x0 + e), lin.u0) - flow(&(lin.x0 - e), lin.u0)) / (2.0 * eps);
                phi_fd.set_column(j, &col);
            }
            let du = 1e-5;
            let gamma_fd = (flow(&lin.x0, lin.u0 + du) - flow(&lin.x0, lin.u0 - du)) / (2.0 * du);
            let e_phi = (lin.phi - phi_fd).amax();
            let e_gamma = (lin.gamma - gamma_fd).amax();
            eprintln!("θ1 {theta1}: Φ {e_phi:.1e}, Γ {e_gamma:.1e} off the flow Jacobian");
            assert!(e_phi < 1e-6, "θ1 {theta1}: Φ off by {e_phi:e}");
            assert!(
                e_gamma < 1e-5 * lin.gamma.amax(),
                "θ1 {theta1}: Γ off by {e_gamma:e}"
            );
            // The friction's slope cf·k at rest is in Φ: a model without it is far off.
            let ideal = Model::new(&PendulumParams {
                cf1: 0.0,
                cf2: 0.0,
                ir: 0.0,
                ..realaigym_c1()
            });
            let lin_ideal = linearize(&ideal, theta1, ts).unwrap();
            assert!((lin_ideal.phi - phi_fd).amax() > 1e3 * e_phi.max(1e-9));
        }
    }

    #[test]
    fn upright_pendulum_is_unstable_controllable_and_observable() {
        let m = Model::new(&PendulumParams::default());
        let lin = linearize(&m, FRAC_PI_4, 1e-3).unwrap();
        let eig = lin.f.complex_eigenvalues();
        assert!(
            eig.iter().any(|l| l.re > 1.0),
            "an upright pendulum has an unstable pole: {eig:?}"
        );
        let (rank_c, cond_c) = controllability_rank(&controllability(&lin.phi, &lin.gamma));
        let (rank_o, _) = observability_rank(&observability(&lin.phi));
        assert_eq!((rank_c, rank_o), (4, 4));
        assert!(cond_c.is_finite() && cond_c > 1.0);
        // At the paper's Ts the controllability matrix is nearly singular (columns ~ Γ).
        assert!(cond_c > 1e6, "cond {cond_c:e}");
    }

    #[test]
    fn rank_detects_an_uncontrollable_pair() {
        // Γ along one eigenvector of a diagonal Φ reaches only that mode.
        let phi = Mat4::from_diagonal(&Vec4::new(0.5, 0.6, 0.7, 0.8));
        let gamma = Vec4::new(1.0, 0.0, 0.0, 0.0);
        assert_eq!(controllability_rank(&controllability(&phi, &gamma)).0, 1);
    }
}
