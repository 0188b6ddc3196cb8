//! The nonlinear model of the rotary inverted pendulum (paper eqs. 1–12).
//!
//! The model is written in the paper's general-inertia form, eqs. (1)–(5):
//! with M(θ) the mass matrix and N(x, u) the generalized forces, M α = −N, so
//! α = −M⁻¹N, which spelt out is eqs. (1) and (2) with D = −4 det M (eq. 5).
//!
//! Eqs. (3) and (11) as printed lack g in the term `m2 l1 cos θ1`; it is
//! `m2 l1 g cos θ1` — by dimensions (every other term of N1 is a torque), and because
//! only then is u0 = (m1/2 + m2) g l1 cos θ1 the torque that holds an equilibrium.

use pendulab_protocol::PendulumParams;

use crate::{Mat4, Vec4};

/// The pendulum's dynamics with its constants precomputed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Model {
    /// Parameters it was built from.
    pub params: PendulumParams,
    /// M11 = I_O1 + m2 l1² (kg·m²).
    m11: f64,
    /// M22 = I_G2 + m2 l2²/4 (kg·m²).
    m22: f64,
    /// h = m2 l1 l2 / 2: the coupling M12 = h cos(θ2 − θ1) and the Coriolis factor.
    h: f64,
    /// k1 = (m1/2 + m2) g l1: gravity torque on joint O at θ1 = 0 (eq. 3, with g).
    k1: f64,
    /// k2 = m2 l2 g / 2: gravity torque of link 2 about A at θ2 = 0 (eq. 4).
    k2: f64,
}

impl Model {
    /// Builds the model; the parameters are assumed valid (see `Validate`).
    pub fn new(p: &PendulumParams) -> Self {
        let m11 = p.inertia_o1() + p.m2 * p.l1 * p.l1;
        let m22 = p.inertia_g2() + p.m2 * p.l2 * p.l2 / 4.0;
        Self {
            params: *p,
            m11,
            m22,
            h: 0.5 * p.m2 * p.l1 * p.l2,
            k1: (0.5 * p.m1 + p.m2) * p.g * p.l1,
            k2: 0.5 * p.m2 * p.l2 * p.g,
        }
    }

    /// N1 and N2 of eqs. (3) and (4) (N·m), g restored in N1.
    #[inline]
    pub fn generalized_forces(&self, x: &Vec4, u: f64) -> (f64, f64) {
        let (th1, w1, th2, w2) = (x[0], x[1], x[2], x[3]);
        let (d1, d2) = (self.params.d1, self.params.d2);
        let s = (th2 - th1).sin();
        let n1 = -u + d1 * w1 - d2 * (w2 - w1) + self.k1 * th1.cos() - self.h * w2 * w2 * s;
        let n2 = d2 * (w2 - w1) + self.k2 * th2.cos() + self.h * w1 * w1 * s;
        (n1, n2)
    }

    /// Angular accelerations (α1, α2) from eqs. (1), (2) and (5) (rad/s²).
    #[inline]
    pub fn accelerations(&self, x: &Vec4, u: f64) -> (f64, f64) {
        let c = (x[2] - x[0]).cos();
        let (n1, n2) = self.generalized_forces(x, u);
        let m12 = self.h * c;
        // det M > 0 for positive masses and inertias; D of eq. (5) is −4 det M.
        let det = self.m11 * self.m22 - m12 * m12;
        let a1 = -(self.m22 * n1 - m12 * n2) / det;
        let a2 = -(-m12 * n1 + self.m11 * n2) / det;
        (a1, a2)
    }

    /// The state derivative f(x, u) of eq. (6): [ω1, α1, ω2, α2].
    #[inline]
    pub fn f(&self, x: &Vec4, u: f64) -> Vec4 {
        let (a1, a2) = self.accelerations(x, u);
        Vec4::new(x[1], a1, x[3], a2)
    }

    /// Analytic Jacobians (∂f/∂x, ∂f/∂u) at (x, u).
    ///
    /// From M α = −N: ∂α/∂xⱼ = −M⁻¹(∂M/∂xⱼ α + ∂N/∂xⱼ) and ∂α/∂u = −M⁻¹ ∂N/∂u = M⁻¹ e₁.
    pub fn jacobians(&self, x: &Vec4, u: f64) -> (Mat4, Vec4) {
        let (th1, w1, th2, w2) = (x[0], x[1], x[2], x[3]);
        let (d1, d2) = (self.params.d1, self.params.d2);
        let (s, c) = (th2 - th1).sin_cos();
        let h = self.h;
        let m12 = h * c;
        let det = self.m11 * self.m22 - m12 * m12;
        // M⁻¹ = adj(M)/det.
        let (i11, i12, i22) = (self.m22 / det, -m12 / det, self.m11 / det);
        let (a1, a2) = self.accelerations(x, u);

        // ∂M12/∂θ1 = h sin δ, ∂M12/∂θ2 = −h sin δ (δ = θ2 − θ1); M11, M22 are constant.
        // Rows: (∂N1/∂xⱼ, ∂N2/∂xⱼ) including the ∂M/∂xⱼ α term.
        let dm12 = [h * s, 0.0, -h * s, 0.0];
        let dn1 = [
            -self.k1 * th1.sin() + h * w2 * w2 * c,
            d1 + d2,
            -h * w2 * w2 * c,
            -d2 - 2.0 * h * w2 * s,
        ];
        let dn2 = [
            -h * w1 * w1 * c,
            -d2 + 2.0 * h * w1 * s,
            -self.k2 * th2.sin() + h * w1 * w1 * c,
            d2,
        ];
        let mut fx = Mat4::zeros();
        fx[(0, 1)] = 1.0;
        fx[(2, 3)] = 1.0;
        for j in 0..4 {
            let r1 = dm12[j] * a2 + dn1[j];
            let r2 = dm12[j] * a1 + dn2[j];
            fx[(1, j)] = -(i11 * r1 + i12 * r2);
            fx[(3, j)] = -(i12 * r1 + i22 * r2);
        }
        let fu = Vec4::new(0.0, i11, 0.0, i12);
        (fx, fu)
    }

    /// f(x, u) in the printed uniform-rod form, eqs. (7)–(12), with g in N3.
    ///
    /// Kept as an independent transcription of the paper to check [`Model::f`] against.
    pub fn f_uniform_rods_eq8_eq10(&self, x: &Vec4, u: f64) -> Vec4 {
        let PendulumParams {
            m1,
            m2,
            l1,
            l2,
            d1,
            d2,
            g,
            ..
        } = self.params;
        let (x1, x2, x3, x4) = (x[0], x[1], x[2], x[3]);
        let c = (x3 - x1).cos();
        let s = (x3 - x1).sin();
        let n3 =
            -u + d1 * x2 - d2 * (x4 - x2) + 0.5 * m1 * l1 * g * x1.cos() + m2 * l1 * g * x1.cos()
                - 0.5 * m2 * l1 * l2 * x4 * x4 * s;
        let n4 = d2 * (x4 - x2) + 0.5 * m2 * l2 * g * x3.cos() + 0.5 * m2 * l1 * l2 * x2 * x2 * s;
        let den = 12.0 * m2 + 4.0 * m1 - 9.0 * m2 * c * c;
        let dx2 = -12.0 * n3 / (l1 * l1 * den) + 18.0 * c * n4 / (l1 * l2 * den);
        let dx4 =
            18.0 * c * n3 / (l1 * l2 * den) - 12.0 * (3.0 * m2 + m1) * n4 / (m2 * l2 * l2 * den);
        Vec4::new(x2, dx2, x4, dx4)
    }

    /// Total mechanical energy (J): kinetic plus potential, zero with both links horizontal.
    pub fn energy(&self, x: &Vec4) -> f64 {
        let p = &self.params;
        let (th1, w1, th2, w2) = (x[0], x[1], x[2], x[3]);
        let c = (th2 - th1).cos();
        let kinetic = 0.5 * self.m11 * w1 * w1 + self.h * c * w1 * w2 + 0.5 * self.m22 * w2 * w2;
        let potential = p.m1 * p.g * 0.5 * p.l1 * th1.sin()
            + p.m2 * p.g * (p.l1 * th1.sin() + 0.5 * p.l2 * th2.sin());
        kinetic + potential
    }

    /// Power lost in the two dampers at x (W, ≥ 0).
    pub fn damping_power(&self, x: &Vec4) -> f64 {
        let rel = x[3] - x[1];
        self.params.d1 * x[1] * x[1] + self.params.d2 * rel * rel
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Rng;
    use std::f64::consts::FRAC_PI_2;

    fn random_states(n: usize, seed: u64) -> Vec<(Vec4, f64)> {
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|_| {
                let x = Vec4::new(
                    rng.uniform(-3.2, 3.2),
                    rng.uniform(-6.0, 6.0),
                    rng.uniform(-3.2, 3.2),
                    rng.uniform(-6.0, 6.0),
                );
                (x, rng.uniform(-2.0, 2.0))
            })
            .collect()
    }

    #[test]
    fn general_form_reduces_to_eqs_8_and_10_for_uniform_rods() {
        for p in [
            PendulumParams::default(),
            PendulumParams {
                l1: 0.2,
                m2: 0.2,
                ..Default::default()
            },
        ] {
            let m = Model::new(&p);
            for (x, u) in random_states(500, 7) {
                let a = m.f(&x, u);
                let b = m.f_uniform_rods_eq8_eq10(&x, u);
                let scale = 1.0 + b.norm();
                assert!((a - b).norm() < 1e-12 * scale, "x={x:?} a={a:?} b={b:?}");
            }
        }
    }

    #[test]
    fn upright_equilibrium_with_u0_has_zero_derivative() {
        let m = Model::new(&PendulumParams::default());
        let p = m.params;
        for i in 0..=36 {
            let th1 = -std::f64::consts::PI + i as f64 * std::f64::consts::PI / 18.0;
            let u0 = (0.5 * p.m1 + p.m2) * p.g * p.l1 * th1.cos();
            let dx = m.f(&Vec4::new(th1, 0.0, FRAC_PI_2, 0.0), u0);
            assert!(dx.norm() < 1e-12, "θ1={th1}: {dx:?}");
            // Without the g the paper dropped, the same torque would not hold it.
            let wrong_u0 = (0.5 * p.m1 * p.g + p.m2) * p.l1 * th1.cos();
            if th1.cos().abs() > 0.1 {
                assert!(m.f(&Vec4::new(th1, 0.0, FRAC_PI_2, 0.0), wrong_u0).norm() > 1.0);
            }
        }
    }

    #[test]
    fn jacobians_match_central_differences() {
        let p = PendulumParams {
            i_o1: Some(0.012),
            i_g2: Some(0.005),
            ..Default::default()
        };
        for m in [Model::new(&PendulumParams::default()), Model::new(&p)] {
            for (x, u) in random_states(200, 11) {
                let (fx, fu) = m.jacobians(&x, u);
                let eps = 1e-6;
                for j in 0..4 {
                    let mut xp = x;
                    let mut xm = x;
                    xp[j] += eps;
                    xm[j] -= eps;
                    let col = (m.f(&xp, u) - m.f(&xm, u)) / (2.0 * eps);
                    for i in 0..4 {
                        let tol = 1e-6 * (1.0 + col[i].abs());
                        assert!(
                            (fx[(i, j)] - col[i]).abs() < tol,
                            "∂f{i}/∂x{j}: {} vs {}",
                            fx[(i, j)],
                            col[i]
                        );
                    }
                }
                let du = (m.f(&x, u + eps) - m.f(&x, u - eps)) / (2.0 * eps);
                assert!((fu - du).norm() < 1e-7 * (1.0 + du.norm()));
            }
        }
    }

    #[test]
    fn free_undamped_motion_conserves_energy_and_damping_dissipates_exactly() {
        // dE/dt = u ω1 − d1 ω1² − d2 (ω2 − ω1)²: check pointwise with the Jacobian-free f.
        let m = Model::new(&PendulumParams::default());
        for (x, u) in random_states(300, 3) {
            let dx = m.f(&x, u);
            let eps = 1e-7;
            let de = (m.energy(&(x + dx * eps)) - m.energy(&(x - dx * eps))) / (2.0 * eps);
            let expected = u * x[1] - m.damping_power(&x);
            assert!(
                (de - expected).abs() < 1e-5 * (1.0 + expected.abs()),
                "{de} vs {expected}"
            );
        }
    }
}
