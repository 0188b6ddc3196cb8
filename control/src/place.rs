//! Pole placement by Ackermann's formula — the paper's "classical state-space control".
//!
//! Ackermann's K = e₄ᵀ C⁻¹ α(Φ) is exact in exact arithmetic, but at Ts = 1 ms the
//! controllability matrix C = [Γ ΦΓ Φ²Γ Φ³Γ] has a condition number near 1e11: its columns
//! are all ≈ Γ. So the formula is applied to the delta-operator form of the same system,
//! A_δ = (Φ − I)/Ts, B_δ = Γ/Ts, whose controllability matrix is as well conditioned as
//! the continuous one. Since Φ − ΓK = I + Ts(A_δ − B_δK), placing the eigenvalues of
//! A_δ − B_δK at (zᵢ − 1)/Ts puts those of Φ − ΓK exactly at zᵢ.

use nalgebra::Complex;

use crate::{Mat4, Row4, Vec4};

/// Why a placement failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlaceError {
    /// The controllability matrix is singular to working precision.
    #[error("system not controllable (controllability matrix singular)")]
    Uncontrollable,
    /// The requested poles do not form a real polynomial (unpaired complex poles).
    #[error("complex poles must come in conjugate pairs")]
    Unpaired,
    /// Non-finite gain.
    #[error("non-finite gain")]
    NonFinite,
}

/// Maps s-plane poles to the z-plane: z = e^{s Ts}.
pub fn s_to_z(s: Complex<f64>, ts: f64) -> Complex<f64> {
    (s * ts).exp()
}

/// Maps z-plane poles to the s-plane: s = ln(z)/Ts (principal branch).
pub fn z_to_s(z: Complex<f64>, ts: f64) -> Complex<f64> {
    z.ln() / ts
}

/// Coefficients [c0, c1, c2, c3] of the monic λ⁴ + c3λ³ + c2λ² + c1λ + c0 with these roots.
fn monic_coefficients(roots: &[Complex<f64>; 4]) -> Result<[f64; 4], PlaceError> {
    let mut c = [
        Complex::new(1.0, 0.0),
        Complex::new(0.0, 0.0),
        Complex::new(0.0, 0.0),
        Complex::new(0.0, 0.0),
        Complex::new(0.0, 0.0),
    ];
    // c[i] multiplies λ^i; multiply by (λ − r) one root at a time.
    for (n, r) in roots.iter().enumerate() {
        for i in (0..=n + 1).rev() {
            let lower = if i > 0 {
                c[i - 1]
            } else {
                Complex::new(0.0, 0.0)
            };
            c[i] = lower - r * c[i];
        }
    }
    // After the loop c[4] is 1 and c[0..4] the coefficients (imaginary parts ~0 when paired).
    let scale = c.iter().map(|z| z.norm()).fold(1.0, f64::max);
    if c.iter().any(|z| z.im.abs() > 1e-9 * scale) {
        return Err(PlaceError::Unpaired);
    }
    Ok([c[0].re, c[1].re, c[2].re, c[3].re])
}

/// The gain K with eig(Φ − ΓK) = `z_poles`, by Ackermann in delta form (see module docs).
pub fn place(
    phi: &Mat4,
    gamma: &Vec4,
    z_poles: &[Complex<f64>; 4],
    ts: f64,
) -> Result<Row4, PlaceError> {
    let i4 = Mat4::identity();
    let a = (phi - i4) / ts;
    let b = gamma / ts;
    let q = z_poles.map(|z| (z - 1.0) / ts);
    let c = monic_coefficients(&q)?;
    let a2 = a * a;
    let a3 = a2 * a;
    let alpha = a3 * a + a3 * c[3] + a2 * c[2] + a * c[1] + i4 * c[0];
    let ctrb = crate::linear::controllability(&a, &b);
    // e₄ᵀ C⁻¹ = wᵀ with Cᵀw = e₄.
    let w = ctrb
        .transpose()
        .lu()
        .solve(&Vec4::new(0.0, 0.0, 0.0, 1.0))
        .ok_or(PlaceError::Uncontrollable)?;
    let k: Row4 = w.transpose() * alpha;
    if !k.iter().all(|v| v.is_finite()) {
        return Err(PlaceError::NonFinite);
    }
    Ok(k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::linearize;
    use crate::lqr::{eigenvalues, lqr, q1_from_rho};
    use crate::Model;
    use pendulab_protocol::PendulumParams;
    use std::f64::consts::FRAC_PI_4;

    #[test]
    fn placing_the_lqr_poles_gives_back_the_lqr_gain() {
        for (params, rho, eta) in [
            (PendulumParams::default(), 1.0, 10.0),
            (
                PendulumParams {
                    l1: 0.2,
                    m2: 0.2,
                    ..Default::default()
                },
                10.0,
                1.0,
            ),
        ] {
            let m = Model::new(&params);
            let lin = linearize(&m, FRAC_PI_4, 1e-3).unwrap();
            let d = lqr(&lin.phi, &lin.gamma, &q1_from_rho(rho), eta).unwrap();
            let poles = eigenvalues(&(lin.phi - lin.gamma * d.k));
            let k = place(&lin.phi, &lin.gamma, &poles, 1e-3).unwrap();
            let rel = (k - d.k).norm() / d.k.norm();
            assert!(rel < 1e-6, "K_place {k} vs K_lqr {} (rel {rel:e})", d.k);
        }
    }

    #[test]
    fn placed_poles_are_where_asked() {
        let m = Model::new(&PendulumParams::default());
        let lin = linearize(&m, 1.0, 1e-3).unwrap();
        let s = [
            Complex::new(-2.0, 1.5),
            Complex::new(-2.0, -1.5),
            Complex::new(-12.0, 0.0),
            Complex::new(-14.0, 0.0),
        ];
        let z = s.map(|p| s_to_z(p, 1e-3));
        let k = place(&lin.phi, &lin.gamma, &z, 1e-3).unwrap();
        let mut got = eigenvalues(&(lin.phi - lin.gamma * k)).map(|p| z_to_s(p, 1e-3));
        got.sort_by(|a, b| (a.re, a.im).partial_cmp(&(b.re, b.im)).unwrap());
        let mut want = s;
        want.sort_by(|a, b| (a.re, a.im).partial_cmp(&(b.re, b.im)).unwrap());
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).norm() < 1e-6, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn unpaired_complex_poles_are_refused() {
        let m = Model::new(&PendulumParams::default());
        let lin = linearize(&m, 1.0, 1e-3).unwrap();
        let z = [
            Complex::new(0.9, 0.1),
            Complex::new(0.9, 0.2),
            Complex::new(0.8, 0.0),
            Complex::new(0.7, 0.0),
        ];
        assert_eq!(
            place(&lin.phi, &lin.gamma, &z, 1e-3),
            Err(PlaceError::Unpaired)
        );
    }
}
