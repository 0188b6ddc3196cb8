//! The nonlinear model of the rotary inverted pendulum (paper eqs. 1–12), and its general
//! form: centres of mass apart from the middle of the links, Coulomb friction and rotor
//! inertia.
//!
//! The model is written in the paper's general-inertia form, eqs. (1)–(5):
//! with M(θ) the mass matrix and N(x, u) the generalized forces, M α = −N, so
//! α = −M⁻¹N, which spelt out is eqs. (1) and (2) with D = −4 det M (eq. 5).
//!
//! Eqs. (3) and (11) as printed lack g in the term `m2 l1 cos θ1`; it is
//! `m2 l1 g cos θ1` — by dimensions (every other term of N1 is a torque), and because
//! only then is u0 = (m1/2 + m2) g l1 cos θ1 the torque that holds an equilibrium.
//!
//! # The general terms
//!
//! With the centres of mass at r1 from O and r2 from A (the paper: l1/2, l2/2), the
//! Lagrangian of the two links gives, in the absolute angles,
//!
//! ```text
//! M = [[I_O1 + m2 l1²,          m2 l1 r2 cos(θ2 − θ1)],
//!      [m2 l1 r2 cos(θ2 − θ1),  I_G2 + m2 r2²        ]]
//! N1 = −u + d1 ω1 − d2 (ω2 − ω1) + (m1 r1 + m2 l1) g cos θ1 − m2 l1 r2 ω2² sin(θ2 − θ1)
//! N2 =      d2 (ω2 − ω1) + m2 r2 g cos θ2 + m2 l1 r2 ω1² sin(θ2 − θ1)
//! ```
//!
//! which is eqs. (1)–(5) with l1/2 → r1 and l2/2 → r2.
//!
//! Coulomb friction, smoothed as RealAIGym's plant (`realaigym.md` §1, "Model"):
//! F = [cf1 atan(k q̇1), cf2 atan(k q̇2)] on the joint speeds q̇1 = ω1, q̇2 = ω2 − ω1.
//! A joint torque τ_rel on the relative coordinates does the work τ_relᵀ q̇ = τ_relᵀ T θ̇
//! with q̇ = T θ̇, T = [[1, 0], [−1, 1]], so its absolute generalized force is Tᵀ τ_rel =
//! [τ1 − τ2, τ2]: joint A's friction enters N1 with the opposite sign, as d2 does.
//!
//! Rotor inertia Ir behind a gear ratio gr, on both motors (RealAIGym, `realaigym.md` §1:
//! M_rel += Ir [[gr² + 1, −gr], [−gr, gr²]]: the rotor at O turns at gr q̇1, the rotor at A
//! rides on link 1 and turns at q̇1 − gr q̇2). The kinetic energy ½ q̇ᵀ ΔM_rel q̇ =
//! ½ θ̇ᵀ Tᵀ ΔM_rel T θ̇, so in the absolute angles
//!
//! ```text
//! ΔM = Tᵀ ΔM_rel T = Ir [[2gr² + 2gr + 1, −(gr² + gr)],
//!                        [−(gr² + gr),     gr²        ]]
//! ```
//!
//! (with a = gr² + 1, b = −gr, c = gr²: Tᵀ [[a, b], [b, c]] T = [[a − 2b + c, b − c],
//! [b − c, c]]). ΔM is constant, so it adds no Coriolis term and no ∂M/∂θ.
//!
//! # The default path
//!
//! Uniform rods without friction or rotors take the paper's arithmetic unchanged: the
//! coefficients are computed by the formulas this module had before the general terms
//! (`r = None`), the friction terms are skipped (no `atan`), and the rotor's ΔM is an exact
//! zero added. A test holds f, the Jacobians and an RK4 step equal to the old formula's
//! bits.

use pendulab_protocol::PendulumParams;

use crate::{Mat4, Vec4};

/// The pendulum's dynamics with its constants precomputed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Model {
    /// Parameters it was built from.
    pub params: PendulumParams,
    /// M11 = I_O1 + m2 l1² + Ir (2gr² + 2gr + 1) (kg·m²).
    m11: f64,
    /// M22 = I_G2 + m2 r2² + Ir gr² (kg·m²).
    m22: f64,
    /// h = m2 l1 r2: the coupling M12 = h cos(θ2 − θ1) + m12_rotor and the Coriolis factor.
    h: f64,
    /// The rotors' constant part of M12, −Ir (gr² + gr) (kg·m²); an exact zero without them.
    m12_rotor: f64,
    /// k1 = (m1 r1 + m2 l1) g: gravity torque on joint O at θ1 = 0 (eq. 3, with g).
    k1: f64,
    /// k2 = m2 r2 g: gravity torque of link 2 about A at θ2 = 0 (eq. 4).
    k2: f64,
    /// Whether either joint has Coulomb friction: without it no `atan` is evaluated.
    coulomb: bool,
}

impl Model {
    /// Builds the model; the parameters are assumed valid (see `Validate`).
    pub fn new(p: &PendulumParams) -> Self {
        // The rods' coefficients as eqs. (1)–(5) print them, unless a centre of mass is moved.
        let (m22_link, h, k2) = match p.r2 {
            None => (
                p.inertia_g2() + p.m2 * p.l2 * p.l2 / 4.0,
                0.5 * p.m2 * p.l1 * p.l2,
                0.5 * p.m2 * p.l2 * p.g,
            ),
            Some(r2) => (
                p.inertia_g2() + p.m2 * r2 * r2,
                p.m2 * p.l1 * r2,
                p.m2 * r2 * p.g,
            ),
        };
        let k1 = match p.r1 {
            None => (0.5 * p.m1 + p.m2) * p.g * p.l1,
            Some(r1) => (p.m1 * r1 + p.m2 * p.l1) * p.g,
        };
        // ΔM = Tᵀ ΔM_rel T (module doc); with Ir = 0 each entry is an exact ±0, and x + ±0 = x.
        let gr = p.gr;
        let rotor11 = p.ir * (2.0 * gr * gr + 2.0 * gr + 1.0);
        let rotor12 = -p.ir * (gr * gr + gr);
        let rotor22 = p.ir * gr * gr;
        Self {
            params: *p,
            m11: p.inertia_o1() + p.m2 * p.l1 * p.l1 + rotor11,
            m22: m22_link + rotor22,
            h,
            m12_rotor: rotor12,
            k1,
            k2,
            coulomb: p.cf1 != 0.0 || p.cf2 != 0.0,
        }
    }

    /// k1 = (m1 r1 + m2 l1) g (N·m): the gravity torque on joint O is k1 cos θ1, so the
    /// torque that holds an upright equilibrium is u0 = k1 cos θ1.
    #[inline]
    pub fn gravity_o(&self) -> f64 {
        self.k1
    }

    /// The mass matrix entries (M11, M12, M22) at θ2 − θ1 = δ, from cos δ (kg·m²).
    #[inline]
    pub fn mass_matrix(&self, cos_delta: f64) -> (f64, f64, f64) {
        (self.m11, self.h * cos_delta + self.m12_rotor, self.m22)
    }

    /// The Coulomb friction torques (cf1 atan(k ω1), cf2 atan(k (ω2 − ω1))) on the joint
    /// speeds (N·m), RealAIGym's F minus its viscous part.
    #[inline]
    fn coulomb_torques(&self, w1: f64, rel: f64) -> (f64, f64) {
        let p = &self.params;
        (p.cf1 * (p.cf_k * w1).atan(), p.cf2 * (p.cf_k * rel).atan())
    }

    /// N1 and N2 of eqs. (3) and (4) (N·m), g restored in N1, with the general terms of the
    /// module doc.
    #[inline]
    pub fn generalized_forces(&self, x: &Vec4, u: f64) -> (f64, f64) {
        let s = (x[2] - x[0]).sin();
        if self.coulomb {
            self.forces::<true>(x, u, s, x[0].cos(), x[2].cos())
        } else {
            self.forces::<false>(x, u, s, x[0].cos(), x[2].cos())
        }
    }

    /// The friction variant of [`Model::accelerations`], kept out of line so that the
    /// ideal variant alone is inlined into its callers (RK4, the EKF): both inline would
    /// double the code a control period runs through.
    #[inline(never)]
    fn accelerations_coulomb(&self, x: &Vec4, u: f64, u2: f64) -> (f64, f64) {
        self.accelerations_with::<true>(x, u, u2)
    }

    /// The friction variant of [`Model::jacobians_and_f`], out of line as
    /// `accelerations_coulomb`.
    #[inline(never)]
    fn jacobians_coulomb(&self, x: &Vec4, u: f64) -> (Mat4, Vec4, Vec4) {
        self.jacobians_with::<true>(x, u)
    }

    /// N1 and N2 from the state's trigonometry: s = sin(θ2 − θ1), c1 = cos θ1, c2 = cos θ2;
    /// `COULOMB`: with the friction terms.
    ///
    /// The friction is a compile-time branch: the callers choose the variant once, at
    /// their top, so each variant is straight-line code. A run-time branch in the middle
    /// of the arithmetic would split it into blocks that LLVM optimizes apart (the sin/cos
    /// pairs, vectorization), and the ideal model would pay for the friction it lacks.
    #[inline]
    fn forces<const COULOMB: bool>(
        &self,
        x: &Vec4,
        u: f64,
        s: f64,
        c1: f64,
        c2: f64,
    ) -> (f64, f64) {
        let (w1, w2) = (x[1], x[3]);
        let (d1, d2) = (self.params.d1, self.params.d2);
        let mut n1 = -u + d1 * w1 - d2 * (w2 - w1) + self.k1 * c1 - self.h * w2 * w2 * s;
        let mut n2 = d2 * (w2 - w1) + self.k2 * c2 + self.h * w1 * w1 * s;
        if COULOMB {
            // Tᵀ F: joint A's friction acts on both links (module doc).
            let (f1, f2) = self.coulomb_torques(w1, w2 - w1);
            n1 += f1 - f2;
            n2 += f2;
        }
        (n1, n2)
    }

    /// Angular accelerations (α1, α2) from eqs. (1), (2) and (5) (rad/s²).
    #[inline]
    pub fn accelerations(&self, x: &Vec4, u: f64) -> (f64, f64) {
        if self.coulomb {
            self.accelerations_coulomb(x, u, 0.0)
        } else {
            self.accelerations_with::<false>(x, u, 0.0)
        }
    }

    /// (α1, α2) with a torque `u2` at joint A too (0 for the pendulum as built).
    #[inline]
    fn accelerations_with<const COULOMB: bool>(&self, x: &Vec4, u: f64, u2: f64) -> (f64, f64) {
        let (s, c) = (x[2] - x[0]).sin_cos();
        let (n1, n2) = self.forces::<COULOMB>(x, u, s, x[0].cos(), x[2].cos());
        if u2 == 0.0 {
            self.solve(c, n1, n2)
        } else {
            self.solve(c, n1 + u2, n2 - u2)
        }
    }

    /// α = −M⁻¹ N for the generalized forces (n1, n2), at cos(θ2 − θ1) = c.
    #[inline]
    fn solve(&self, c: f64, n1: f64, n2: f64) -> (f64, f64) {
        let m12 = self.h * c + self.m12_rotor;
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

    /// f with a torque `u2` at joint A besides `u` at O (an external disturbance on the
    /// passive joint): by Tᵀ [u, u2] = [u − u2, u2] (module doc), N1 gains +u2 and N2 −u2.
    #[inline]
    pub fn f_with_joint_a(&self, x: &Vec4, u: f64, u2: f64) -> Vec4 {
        let (a1, a2) = if self.coulomb {
            self.accelerations_coulomb(x, u, u2)
        } else {
            self.accelerations_with::<false>(x, u, u2)
        };
        Vec4::new(x[1], a1, x[3], a2)
    }

    /// Analytic Jacobians (∂f/∂x, ∂f/∂u) at (x, u).
    ///
    /// From M α = −N: ∂α/∂xⱼ = −M⁻¹(∂M/∂xⱼ α + ∂N/∂xⱼ) and ∂α/∂u = −M⁻¹ ∂N/∂u = M⁻¹ e₁.
    /// Coulomb friction adds to each joint's damping its slope d/dq̇ cf atan(k q̇) =
    /// cf k / (1 + k² q̇²).
    pub fn jacobians(&self, x: &Vec4, u: f64) -> (Mat4, Vec4) {
        let (fx, fu, _) = self.jacobians_and_f(x, u);
        (fx, fu)
    }

    /// [`Model::jacobians`] and f(x, u) from one evaluation of the state's trigonometry.
    ///
    /// f equals [`Model::f`] bit for bit: the same forces and solve on the same sines and
    /// cosines (a `sin_cos` pair is the pair `sin`, `cos` returns). The EKF's prediction
    /// (eqs. 31, 37) needs both at x̂, and the trigonometry is most of their cost.
    #[inline]
    pub fn jacobians_and_f(&self, x: &Vec4, u: f64) -> (Mat4, Vec4, Vec4) {
        if self.coulomb {
            self.jacobians_coulomb(x, u)
        } else {
            self.jacobians_with::<false>(x, u)
        }
    }

    /// [`Model::jacobians_and_f`], the friction chosen at compile time (see `forces`).
    #[inline]
    fn jacobians_with<const COULOMB: bool>(&self, x: &Vec4, u: f64) -> (Mat4, Vec4, Vec4) {
        let (th1, w1, th2, w2) = (x[0], x[1], x[2], x[3]);
        let (s, c) = (th2 - th1).sin_cos();
        let (s1, c1) = th1.sin_cos();
        let (s2, c2) = th2.sin_cos();
        let (n1, n2) = self.forces::<COULOMB>(x, u, s, c1, c2);
        let (a1, a2) = self.solve(c, n1, n2);
        let (mut d1, mut d2) = (self.params.d1, self.params.d2);
        if COULOMB {
            let p = &self.params;
            let (k1w, k2w) = (p.cf_k * w1, p.cf_k * (w2 - w1));
            d1 += p.cf1 * p.cf_k / (1.0 + k1w * k1w);
            d2 += p.cf2 * p.cf_k / (1.0 + k2w * k2w);
        }
        let h = self.h;
        let m12 = h * c + self.m12_rotor;
        let det = self.m11 * self.m22 - m12 * m12;
        // M⁻¹ = adj(M)/det.
        let (i11, i12, i22) = (self.m22 / det, -m12 / det, self.m11 / det);

        // ∂M12/∂θ1 = h sin δ, ∂M12/∂θ2 = −h sin δ (δ = θ2 − θ1); M11, M22 and the rotors'
        // part of M12 are constant.
        // Rows: (∂N1/∂xⱼ, ∂N2/∂xⱼ) including the ∂M/∂xⱼ α term.
        let dm12 = [h * s, 0.0, -h * s, 0.0];
        let dn1 = [
            -self.k1 * s1 + h * w2 * w2 * c,
            d1 + d2,
            -h * w2 * w2 * c,
            -d2 - 2.0 * h * w2 * s,
        ];
        let dn2 = [
            -h * w1 * w1 * c,
            -d2 + 2.0 * h * w1 * s,
            -self.k2 * s2 + h * w1 * w1 * c,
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
        (fx, fu, Vec4::new(w1, a1, w2, a2))
    }

    /// f(x, u) in the printed uniform-rod form, eqs. (7)–(12), with g in N3.
    ///
    /// Kept as an independent transcription of the paper to check [`Model::f`] against; the
    /// paper's ideal pendulum only (it reads none of the general terms).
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

    /// Total mechanical energy (J): kinetic (links and rotors) plus potential, zero with
    /// both links horizontal.
    pub fn energy(&self, x: &Vec4) -> f64 {
        let p = &self.params;
        let (th1, w1, th2, w2) = (x[0], x[1], x[2], x[3]);
        let c = (th2 - th1).cos();
        let m12 = self.h * c + self.m12_rotor;
        let kinetic = 0.5 * self.m11 * w1 * w1 + m12 * w1 * w2 + 0.5 * self.m22 * w2 * w2;
        let (r1, r2) = (p.com1(), p.com2());
        let potential =
            p.m1 * p.g * r1 * th1.sin() + p.m2 * p.g * (p.l1 * th1.sin() + r2 * th2.sin());
        kinetic + potential
    }

    /// Power lost in the joints at x (W): viscous d1 ω1² + d2 (ω2 − ω1)² and Coulomb
    /// cf q̇ atan(k q̇) per joint; ≥ 0 unless a plant's damping or friction is negative.
    pub fn damping_power(&self, x: &Vec4) -> f64 {
        let rel = x[3] - x[1];
        let viscous = self.params.d1 * x[1] * x[1] + self.params.d2 * rel * rel;
        if self.coulomb {
            let (f1, f2) = self.coulomb_torques(x[1], rel);
            viscous + f1 * x[1] + f2 * rel
        } else {
            viscous
        }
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

/// The model as it was before the general terms, verbatim: the oracle the default path is
/// held to, bit for bit.
#[cfg(test)]
mod before_general_terms {
    use pendulab_protocol::PendulumParams;

    use crate::{Mat4, Vec4};

    pub struct Old {
        pub p: PendulumParams,
        m11: f64,
        m22: f64,
        h: f64,
        k1: f64,
        k2: f64,
    }

    impl Old {
        pub fn new(p: &PendulumParams) -> Self {
            let m11 = p.inertia_o1() + p.m2 * p.l1 * p.l1;
            let m22 = p.inertia_g2() + p.m2 * p.l2 * p.l2 / 4.0;
            Self {
                p: *p,
                m11,
                m22,
                h: 0.5 * p.m2 * p.l1 * p.l2,
                k1: (0.5 * p.m1 + p.m2) * p.g * p.l1,
                k2: 0.5 * p.m2 * p.l2 * p.g,
            }
        }

        pub fn generalized_forces(&self, x: &Vec4, u: f64) -> (f64, f64) {
            let (th1, w1, th2, w2) = (x[0], x[1], x[2], x[3]);
            let (d1, d2) = (self.p.d1, self.p.d2);
            let s = (th2 - th1).sin();
            let n1 = -u + d1 * w1 - d2 * (w2 - w1) + self.k1 * th1.cos() - self.h * w2 * w2 * s;
            let n2 = d2 * (w2 - w1) + self.k2 * th2.cos() + self.h * w1 * w1 * s;
            (n1, n2)
        }

        pub fn accelerations(&self, x: &Vec4, u: f64) -> (f64, f64) {
            let c = (x[2] - x[0]).cos();
            let (n1, n2) = self.generalized_forces(x, u);
            let m12 = self.h * c;
            let det = self.m11 * self.m22 - m12 * m12;
            let a1 = -(self.m22 * n1 - m12 * n2) / det;
            let a2 = -(-m12 * n1 + self.m11 * n2) / det;
            (a1, a2)
        }

        pub fn f(&self, x: &Vec4, u: f64) -> Vec4 {
            let (a1, a2) = self.accelerations(x, u);
            Vec4::new(x[1], a1, x[3], a2)
        }

        pub fn jacobians(&self, x: &Vec4, u: f64) -> (Mat4, Vec4) {
            let (th1, w1, th2, w2) = (x[0], x[1], x[2], x[3]);
            let (d1, d2) = (self.p.d1, self.p.d2);
            let (s, c) = (th2 - th1).sin_cos();
            let h = self.h;
            let m12 = h * c;
            let det = self.m11 * self.m22 - m12 * m12;
            let (i11, i12, i22) = (self.m22 / det, -m12 / det, self.m11 / det);
            let (a1, a2) = self.accelerations(x, u);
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

        pub fn rk4_step(&self, x: &Vec4, u: f64, h: f64) -> Vec4 {
            let k1 = self.f(x, u);
            let k2 = self.f(&(x + k1 * (0.5 * h)), u);
            let k3 = self.f(&(x + k2 * (0.5 * h)), u);
            let k4 = self.f(&(x + k3 * h), u);
            x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
        }

        pub fn energy(&self, x: &Vec4) -> f64 {
            let p = &self.p;
            let (th1, w1, th2, w2) = (x[0], x[1], x[2], x[3]);
            let c = (th2 - th1).cos();
            let kinetic =
                0.5 * self.m11 * w1 * w1 + self.h * c * w1 * w2 + 0.5 * self.m22 * w2 * w2;
            let potential = p.m1 * p.g * 0.5 * p.l1 * th1.sin()
                + p.m2 * p.g * (p.l1 * th1.sin() + 0.5 * p.l2 * th2.sin());
            kinetic + potential
        }

        pub fn damping_power(&self, x: &Vec4) -> f64 {
            let rel = x[3] - x[1];
            self.p.d1 * x[1] * x[1] + self.p.d2 * rel * rel
        }

        pub fn u0(&self, theta1: f64) -> f64 {
            let p = &self.p;
            (0.5 * p.m1 + p.m2) * p.g * p.l1 * theta1.cos()
        }
    }
}

#[cfg(test)]
mod general_tests {
    use super::before_general_terms::Old;
    use super::*;
    use crate::equilibrium::{u0, upright};
    use crate::integrate::rk4_step;
    use crate::noise::Rng;
    use pendulab_protocol::presets;

    /// Random states and torques, with the special values a formula may treat apart
    /// (zero speeds, equal angles, ±π) mixed in.
    fn states(n: usize, seed: u64) -> Vec<(Vec4, f64)> {
        let mut rng = Rng::new(seed);
        let special = [
            0.0,
            -0.0,
            std::f64::consts::PI,
            -std::f64::consts::FRAC_PI_2,
        ];
        (0..n)
            .map(|i| {
                let mut x = Vec4::new(
                    rng.uniform(-7.0, 7.0),
                    rng.uniform(-20.0, 20.0),
                    rng.uniform(-7.0, 7.0),
                    rng.uniform(-20.0, 20.0),
                );
                if i % 7 == 0 {
                    x[(i / 7) % 4] = special[i % 4];
                }
                if i % 11 == 0 {
                    x[2] = x[0];
                    x[3] = x[1];
                }
                (x, rng.uniform(-10.0, 10.0))
            })
            .collect()
    }

    /// RealAIGym's design_C.1/model_1.0 in pendulab's parameters (`realaigym.md` §5), with
    /// negative damping and friction of a perturbed plant, and a non-default k.
    fn general() -> PendulumParams {
        let (m2, r2, i2) = (0.62557, 0.25569, 0.050870);
        PendulumParams {
            m1: 0.52346,
            m2,
            l1: 0.2,
            l2: 0.3,
            d1: 0.001,
            d2: -0.05,
            g: 9.81,
            i_o1: Some(0.031887),
            i_g2: Some(i2 - m2 * r2 * r2),
            r1: Some(0.2),
            r2: Some(r2),
            cf1: 0.16,
            cf2: -0.12,
            cf_k: 40.0,
            ir: 6.29e-5,
            gr: 6.0,
        }
    }

    #[test]
    fn the_default_path_is_the_old_formula_bit_for_bit() {
        let explicit = PendulumParams {
            i_o1: Some(0.012),
            i_g2: Some(0.005),
            d1: 0.0,
            ..Default::default()
        };
        // The presets, and random rigs: on the presets a reordered sum may happen to round
        // the same way, on a spread of values it does not.
        let mut rng = Rng::new(41);
        let mut rigs = vec![
            presets::table1().params,
            presets::figure6().params,
            explicit,
        ];
        rigs.extend((0..20).map(|i| PendulumParams {
            m1: rng.uniform(0.05, 2.0),
            m2: rng.uniform(0.05, 2.0),
            l1: rng.uniform(0.05, 1.0),
            l2: rng.uniform(0.05, 1.0),
            d1: rng.uniform(0.0, 0.1),
            d2: rng.uniform(0.0, 0.1),
            g: if i % 2 == 0 {
                9.81
            } else {
                rng.uniform(1.0, 20.0)
            },
            i_o1: (i % 3 == 0).then(|| rng.uniform(1e-3, 0.1)),
            i_g2: (i % 4 == 0).then(|| rng.uniform(1e-4, 0.05)),
            ..Default::default()
        }));
        let mut checked = 0;
        for p in &rigs {
            let (new, old) = (Model::new(p), Old::new(p));
            assert!(!new.coulomb);
            for (x, u) in states(1000, 5) {
                let bits = |v: &Vec4| v.map(f64::to_bits);
                assert_eq!(bits(&new.f(&x, u)), bits(&old.f(&x, u)), "f at {x:?}");
                let (fx, fu) = new.jacobians(&x, u);
                let (ofx, ofu) = old.jacobians(&x, u);
                assert_eq!(
                    fx.map(f64::to_bits),
                    ofx.map(f64::to_bits),
                    "∂f/∂x at {x:?}"
                );
                assert_eq!(bits(&fu), bits(&ofu), "∂f/∂u at {x:?}");
                for h in [1e-3, 2e-3, 1.25e-4] {
                    let step = rk4_step(&new, &x, u, h);
                    assert_eq!(bits(&step), bits(&old.rk4_step(&x, u, h)), "RK4 at {x:?}");
                }
                assert_eq!(new.energy(&x).to_bits(), old.energy(&x).to_bits());
                assert_eq!(
                    new.damping_power(&x).to_bits(),
                    old.damping_power(&x).to_bits()
                );
                assert_eq!(u0(&new, x[0]).to_bits(), old.u0(x[0]).to_bits());
                checked += 1;
            }
        }
        assert_eq!(checked, 23_000);
    }

    #[test]
    fn jacobians_and_f_gives_f_bit_for_bit() {
        // The EKF takes f from here: its sin_cos pairs must be the sin and cos f calls.
        for p in [
            presets::table1().params,
            presets::figure6().params,
            general(),
        ] {
            let m = Model::new(&p);
            for (x, u) in states(20_000, 13) {
                let (fx, fu, f) = m.jacobians_and_f(&x, u);
                let (jx, ju) = m.jacobians(&x, u);
                assert_eq!(
                    f.map(f64::to_bits),
                    m.f(&x, u).map(f64::to_bits),
                    "at {x:?}"
                );
                assert_eq!(fx.map(f64::to_bits), jx.map(f64::to_bits));
                assert_eq!(fu.map(f64::to_bits), ju.map(f64::to_bits));
            }
        }
    }

    #[test]
    fn general_jacobians_match_central_differences() {
        let p = general();
        let stiff = PendulumParams { cf_k: 100.0, ..p };
        for m in [Model::new(&p), Model::new(&stiff)] {
            assert!(m.coulomb);
            // Speeds within a few 1/k of zero too, where the friction's slope is steepest.
            let mut near_zero = states(300, 17);
            for (x, _) in near_zero.iter_mut().step_by(3) {
                x[1] *= 1e-3;
                x[3] = x[1] + 2e-3 * x[3];
            }
            for (x, u) in near_zero {
                let (fx, fu) = m.jacobians(&x, u);
                for j in 0..4 {
                    // Central differences err by ~eps² f''' (k³ cf for the friction).
                    let eps = if j % 2 == 1 { 1e-7 } else { 1e-6 };
                    let (mut xp, mut xm) = (x, x);
                    xp[j] += eps;
                    xm[j] -= eps;
                    let col = (m.f(&xp, u) - m.f(&xm, u)) / (2.0 * eps);
                    for i in 0..4 {
                        let tol = 1e-5 * (1.0 + col[i].abs());
                        assert!(
                            (fx[(i, j)] - col[i]).abs() < tol,
                            "∂f{i}/∂x{j} at {x:?}: {} vs {}",
                            fx[(i, j)],
                            col[i]
                        );
                    }
                }
                let du = (m.f(&x, u + 1e-6) - m.f(&x, u - 1e-6)) / 2e-6;
                assert!((fu - du).norm() < 1e-7 * (1.0 + du.norm()));
            }
        }
    }

    #[test]
    fn general_energy_balance_holds_with_rotors_offsets_and_friction() {
        // dE/dt = u ω1 − P_loss: the rotors' kinetic energy and the moved centres of mass
        // enter E and M alike, and friction is the only loss besides the dampers.
        let m = Model::new(&general());
        let mut loss_seen = false;
        for (x, u) in states(500, 23) {
            let dx = m.f(&x, u);
            let eps = 1e-7;
            let de = (m.energy(&(x + dx * eps)) - m.energy(&(x - dx * eps))) / (2.0 * eps);
            let expected = u * x[1] - m.damping_power(&x);
            loss_seen |= m.damping_power(&x) < 0.0;
            assert!(
                (de - expected).abs() < 1e-5 * (1.0 + expected.abs()),
                "{de} vs {expected} at {x:?}"
            );
        }
        assert!(loss_seen, "a negative d2, cf2 feeds energy in somewhere");
    }

    #[test]
    fn general_upright_equilibria_hold_with_u0() {
        let p = general();
        let m = Model::new(&p);
        assert_eq!(m.gravity_o(), (p.m1 * 0.2 + p.m2 * p.l1) * p.g);
        for i in 0..=36 {
            let th1 = -std::f64::consts::PI + f64::from(i) * std::f64::consts::PI / 18.0;
            let dx = m.f(&upright(th1), u0(&m, th1));
            assert!(dx.norm() < 1e-12, "θ1={th1}: {dx:?}");
        }
        // Moving link 1's centre of mass changes the holding torque; the old one no longer holds.
        let rods = Model::new(&PendulumParams { r1: None, ..p });
        assert!(m.f(&upright(0.3), u0(&rods, 0.3)).norm() > 1e-2);
    }

    #[test]
    fn centres_of_mass_at_the_middle_are_the_default_rods() {
        // Not bit for bit (k1 sums in another order) but the same model.
        for p in [presets::table1().params, presets::figure6().params] {
            let mid = PendulumParams {
                r1: Some(0.5 * p.l1),
                r2: Some(0.5 * p.l2),
                ..p
            };
            let (a, b) = (Model::new(&p), Model::new(&mid));
            for (x, u) in states(500, 29) {
                let (fa, fb) = (a.f(&x, u), b.f(&x, u));
                assert!(
                    (fa - fb).norm() < 1e-12 * (1.0 + fa.norm()),
                    "{fa:?} {fb:?}"
                );
            }
        }
    }

    #[test]
    fn friction_and_rotors_change_the_motion_and_coulomb_is_off_at_zero() {
        let base = PendulumParams::default();
        let x = Vec4::new(0.4, 2.0, 1.0, -1.0);
        let f0 = Model::new(&base).f(&x, 0.1);
        for p in [
            PendulumParams { cf1: 0.1, ..base },
            PendulumParams { cf2: 0.1, ..base },
            PendulumParams {
                ir: 1e-4,
                gr: 6.0,
                ..base
            },
            PendulumParams {
                r2: Some(0.2),
                ..base
            },
        ] {
            let m = Model::new(&p);
            assert!((m.f(&x, 0.1) - f0).norm() > 1e-3, "{p:?}");
        }
        // A friction-free sharpness is never read; a zero friction is exactly no friction.
        let k_only = Model::new(&PendulumParams { cf_k: 7.0, ..base });
        assert!(!k_only.coulomb);
        assert_eq!(k_only.f(&x, 0.1), f0);
        // Coulomb friction at ω1 = 0 (relative speed too) exerts nothing: atan(0) = 0.
        let still = Vec4::new(0.4, 0.0, 1.0, 0.0);
        let cf = Model::new(&PendulumParams {
            cf1: 0.2,
            cf2: 0.1,
            ..base
        });
        assert_eq!(cf.f(&still, 0.1), Model::new(&base).f(&still, 0.1));
    }

    #[test]
    fn a_torque_at_joint_a_acts_on_the_relative_coordinate() {
        // A torque u2 at A acts on the links as Tᵀ[0, u2] = [−u2, u2] (module doc): the
        // accelerations change by Δα = −M⁻¹ΔN with ΔN = [+u2, −u2] (N carries −u at O).
        let m = Model::new(&general());
        for (x, u) in states(200, 31) {
            let zero = m.f_with_joint_a(&x, u, 0.0);
            assert_eq!(zero, m.f(&x, u));
            let a = m.f_with_joint_a(&x, u, 0.7) - m.f(&x, u);
            let (i11, i12, i22) = {
                let (m11, m12, m22) = m.mass_matrix((x[2] - x[0]).cos());
                let det = m11 * m22 - m12 * m12;
                (m22 / det, -m12 / det, m11 / det)
            };
            let da1 = -(i11 * 0.7 - i12 * 0.7);
            let da2 = -(i12 * 0.7 - i22 * 0.7);
            assert!((a[1] - da1).abs() < 1e-9 * (1.0 + da1.abs()));
            assert!((a[3] - da2).abs() < 1e-9 * (1.0 + da2.abs()));
        }
    }
}
