//! The regressor Y(θ, ω, α) of the model's inverse dynamics, τ = Y·p, in the base
//! parameters p.
//!
//! From `model.rs` (absolute angles, M α + N′ = Q with N′ = N + u e₁ and the generalized
//! force Q = Tᵀ τ = [τ1 − τ2, τ2] of the joint torques τ = [u at O, u2 at A]), the joint
//! torques are τ = T⁻ᵀ Q: τ1 = Q1 + Q2 and τ2 = Q2, i.e. the sum of the model's two rows
//! and its second row (δ = θ2 − θ1, s = sin δ, cδ = cos δ, c1 = cos θ1, c2 = cos θ2,
//! q̇2 = ω2 − ω1):
//!
//! ```text
//! τ1 = (M11 + M12) α1 + (M12 + M22) α2 + d1 ω1 + k1 c1 + k2 c2 + h (ω1² − ω2²) s
//!      + cf1 atan(k ω1)                                                       (R1)
//! τ2 = M12 α1 + M22 α2 + d2 q̇2 + k2 c2 + h ω1² s + cf2 atan(k q̇2)              (R2)
//! ```
//!
//! with M11 = I_O1 + m2 l1² + Ir (2gr² + 2gr + 1), M22 = I_G2 + m2 r2² + Ir gr²,
//! M12 = m2 l1 r2 cδ − Ir (gr² + gr), h = m2 l1 r2, k1 = (m1 r1 + m2 l1) g, k2 = m2 r2 g.
//! With the lengths l1, the gravity g, the gear ratio gr and the friction sharpness k
//! known (measured, not fitted), R1 and R2 are linear in
//!
//! ```text
//! p = [M11, M22, β = m2 r2, γ = m1 r1 + m2 l1, Ir, d1, d2, cf1, cf2]
//! ```
//!
//! (M11 and M22 whole, rotors included, so that Ir enters only through M12's constant
//! part −Ir (gr² + gr)). No smaller set describes the motion: m1, m2, r1, r2, I_O1 and
//! I_G2 enter only through M11, M22, β and γ, which is why two of them are held at a prior
//! when mapping back (`map.rs`).

use pendulab_protocol::PendulumParams;

/// How many base parameters.
pub const N: usize = 9;

/// Column indices of the base parameters.
pub const M11: usize = 0;
/// M22 (kg·m²).
pub const M22: usize = 1;
/// β = m2 r2 (kg·m).
pub const BETA: usize = 2;
/// γ = m1 r1 + m2 l1 (kg·m).
pub const GAMMA: usize = 3;
/// Rotor inertia Ir (kg·m²).
pub const IR: usize = 4;
/// Viscous damping at O (N·m·s).
pub const D1: usize = 5;
/// Viscous damping at A (N·m·s).
pub const D2: usize = 6;
/// Coulomb friction at O (N·m).
pub const CF1: usize = 7;
/// Coulomb friction at A (N·m).
pub const CF2: usize = 8;

/// What each base parameter is, with its unit.
pub const MEANINGS: [&str; N] = [
    "M11 = I_O1 + m2 l1² + Ir (2gr² + 2gr + 1) (kg·m²)",
    "M22 = I_G2 + m2 r2² + Ir gr² (kg·m²)",
    "m2 r2 (kg·m)",
    "m1 r1 + m2 l1 (kg·m)",
    "rotor inertia Ir (kg·m²)",
    "viscous damping d1 at O (N·m·s)",
    "viscous damping d2 at A (N·m·s)",
    "Coulomb friction cf1 at O (N·m)",
    "Coulomb friction cf2 at A (N·m)",
];

/// The known constants the regressor is built with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Known {
    /// Length of link 1 (m).
    pub l1: f64,
    /// Gravity (m/s²).
    pub g: f64,
    /// gr² + gr: the rotors' factor in M12.
    pub rotor12: f64,
    /// The friction's sharpness k (s/rad).
    pub cf_k: f64,
}

impl Known {
    /// The constants of a parameter set.
    pub fn of(p: &PendulumParams) -> Self {
        Self {
            l1: p.l1,
            g: p.g,
            rotor12: p.gr * p.gr + p.gr,
            cf_k: p.cf_k,
        }
    }
}

/// The base parameters of a parameter set (the column order above).
pub fn base_of(p: &PendulumParams) -> [f64; N] {
    let gr = p.gr;
    let beta = p.m2 * p.com2();
    [
        p.inertia_o1() + p.m2 * p.l1 * p.l1 + p.ir * (2.0 * gr * gr + 2.0 * gr + 1.0),
        p.inertia_g2() + p.m2 * p.com2() * p.com2() + p.ir * gr * gr,
        beta,
        p.m1 * p.com1() + p.m2 * p.l1,
        p.ir,
        p.d1,
        p.d2,
        p.cf1,
        p.cf2,
    ]
}

/// The rows of R1 (torque at O) and R2 (torque at A) at one instant: x = [θ1, ω1, θ2, ω2]
/// and the accelerations (α1, α2).
#[inline]
pub fn rows(k: &Known, x: [f64; 4], a1: f64, a2: f64) -> ([f64; N], [f64; N]) {
    let [th1, w1, th2, w2] = x;
    let (s, cd) = (th2 - th1).sin_cos();
    let (c1, c2) = (th1.cos(), th2.cos());
    let rel = w2 - w1;
    let mut r1 = [0.0; N];
    let mut r2 = [0.0; N];
    // R1: M11 α1 + M22 α2 + M12 (α1 + α2) + …
    r1[M11] = a1;
    r1[M22] = a2;
    r1[BETA] = k.l1 * cd * (a1 + a2) + k.g * c2 + k.l1 * (w1 * w1 - w2 * w2) * s;
    r1[GAMMA] = k.g * c1;
    r1[IR] = -k.rotor12 * (a1 + a2);
    r1[D1] = w1;
    r1[CF1] = (k.cf_k * w1).atan();
    // R2: M12 α1 + M22 α2 + …
    r2[M22] = a2;
    r2[BETA] = k.l1 * cd * a1 + k.g * c2 + k.l1 * w1 * w1 * s;
    r2[IR] = -k.rotor12 * a1;
    r2[D2] = rel;
    r2[CF2] = (k.cf_k * rel).atan();
    (r1, r2)
}

/// Y·p for one row.
#[inline]
pub fn dot(row: &[f64; N], p: &[f64; N]) -> f64 {
    row.iter().zip(p).map(|(a, b)| a * b).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Rng;
    use crate::{Model, Vec4};
    use pendulab_protocol::presets;

    fn rigs() -> Vec<PendulumParams> {
        let (m2, r2, i2) = (0.62557, 0.25569, 0.050870);
        vec![
            presets::table1().params,
            presets::figure6().params,
            PendulumParams {
                m1: 0.52346,
                m2,
                l1: 0.2,
                l2: 0.3,
                d1: 0.001,
                d2: 0.003,
                i_o1: Some(0.031887),
                i_g2: Some(i2 - m2 * r2 * r2),
                r1: Some(0.2),
                r2: Some(r2),
                cf1: 0.16,
                cf2: 0.12,
                cf_k: 40.0,
                ir: 6.29e-5,
                gr: 6.0,
                ..Default::default()
            },
        ]
    }

    #[test]
    fn the_regressor_times_the_base_parameters_is_the_models_inverse_dynamics() {
        // Forward dynamics with both joint torques, then Y·p must give those torques back.
        let mut rng = Rng::new(7);
        let mut checked = 0;
        for p in rigs() {
            let m = Model::new(&p);
            let (k, base) = (Known::of(&p), base_of(&p));
            for _ in 0..2000 {
                let x = Vec4::new(
                    rng.uniform(-7.0, 7.0),
                    rng.uniform(-15.0, 15.0),
                    rng.uniform(-7.0, 7.0),
                    rng.uniform(-15.0, 15.0),
                );
                let (u, u2) = (rng.uniform(-5.0, 5.0), rng.uniform(-1.0, 1.0));
                let f = m.f_with_joint_a(&x, u, u2);
                let (y1, y2) = rows(&k, [x[0], x[1], x[2], x[3]], f[1], f[3]);
                let (t1, t2) = (dot(&y1, &base), dot(&y2, &base));
                let scale = 1.0 + f[1].abs().max(f[3].abs()) * base[M11];
                assert!((t1 - u).abs() < 1e-12 * scale, "τ1 {t1} vs {u} at {x:?}");
                assert!((t2 - u2).abs() < 1e-12 * scale, "τ2 {t2} vs {u2} at {x:?}");
                checked += 1;
            }
        }
        assert_eq!(checked, 6000);
    }

    #[test]
    fn a_wrong_parameter_breaks_the_identity() {
        // The check above is not vacuous: each base parameter moves the torque somewhere.
        let p = rigs()[2];
        let (m, k, base) = (Model::new(&p), Known::of(&p), base_of(&p));
        let x = Vec4::new(-1.2, 2.0, -0.4, -3.0);
        let f = m.f_with_joint_a(&x, 0.3, 0.1);
        let (y1, y2) = rows(&k, [x[0], x[1], x[2], x[3]], f[1], f[3]);
        for j in 0..N {
            let mut b = base;
            b[j] *= 1.1;
            let moved = (dot(&y1, &b) - 0.3).abs() + (dot(&y2, &b) - 0.1).abs();
            assert!(moved > 1e-6, "parameter {j} moves nothing");
        }
    }
}
