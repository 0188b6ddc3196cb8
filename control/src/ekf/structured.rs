//! The filter's matrix products with their known zeros and ones skipped.
//!
//! H of eq. (19) selects θ1 and θ2, and Φk = I + Ts ∂f/∂x (eq. 37) has the kinematic rows
//! [1, Ts, 0, 0] and [0, 0, 1, Ts] (θ̇ = ω), so most of the dense 4×4 products of eqs.
//! (33)–(44) multiply by 0 or 1. Each function here sums the remaining terms in the order
//! nalgebra's dense product sums all of them (k ascending, one rounding per term); a term
//! 0·p adds an exact zero and 1·p is p, so the results equal the dense products' values:
//! the filter's figures do not move. The tests hold each against its dense product.

use crate::{Mat2, Mat4, Mat42};

/// The entries of a 4×4 matrix by (row, column), from nalgebra's column-major storage.
#[inline(always)]
fn entries(m: &Mat4) -> [[f64; 4]; 4] {
    let c = &m.data.0;
    std::array::from_fn(|i| [c[0][i], c[1][i], c[2][i], c[3][i]])
}

/// Φ P Φᵀ for Φ whose rows 0 and 2 are [1, Φ01, 0, 0] and [0, 0, 1, Φ23].
#[inline]
pub(super) fn phi_p_phi_t(phi: &Mat4, p: &Mat4) -> Mat4 {
    let (f, p) = (entries(phi), entries(p));
    let (t01, t23) = (f[0][1], f[2][3]);
    // A = Φ P.
    let mut a = [[0.0; 4]; 4];
    for j in 0..4 {
        a[0][j] = p[0][j] + t01 * p[1][j];
        a[1][j] = f[1][0] * p[0][j] + f[1][1] * p[1][j] + f[1][2] * p[2][j] + f[1][3] * p[3][j];
        a[2][j] = p[2][j] + t23 * p[3][j];
        a[3][j] = f[3][0] * p[0][j] + f[3][1] * p[1][j] + f[3][2] * p[2][j] + f[3][3] * p[3][j];
    }
    // A Φᵀ: (A Φᵀ)ij = Σk Aik Φjk.
    Mat4::from_fn(|i, j| {
        let r = &a[i];
        match j {
            0 => r[0] + r[1] * t01,
            2 => r[2] + r[3] * t23,
            _ => r[0] * f[j][0] + r[1] * f[j][1] + r[2] * f[j][2] + r[3] * f[j][3],
        }
    })
}

/// H P Hᵀ: the θ1, θ2 block of P.
#[inline]
pub(super) fn h_p_ht(p: &Mat4) -> Mat2 {
    Mat2::new(p[(0, 0)], p[(0, 2)], p[(2, 0)], p[(2, 2)])
}

/// P Hᵀ: P's columns 0 and 2.
#[inline]
pub(super) fn p_ht(p: &Mat4) -> Mat42 {
    let c = &p.data.0;
    Mat42::from_column_slice(&[
        c[0][0], c[0][1], c[0][2], c[0][3], c[2][0], c[2][1], c[2][2], c[2][3],
    ])
}

/// L H: L's columns at 0 and 2, zeros at 1 and 3.
#[inline]
pub(super) fn l_h(l: &Mat42) -> Mat4 {
    let c = &l.data.0;
    Mat4::from_column_slice(&[
        c[0][0], c[0][1], c[0][2], c[0][3], 0.0, 0.0, 0.0, 0.0, c[1][0], c[1][1], c[1][2], c[1][3],
        0.0, 0.0, 0.0, 0.0,
    ])
}

/// G P Gᵀ for G = I − L H, whose columns 1 and 3 are e₁ and e₃ (the Joseph form's first
/// term, eq. 44).
#[inline]
pub(super) fn joseph(g: &Mat4, p: &Mat4) -> Mat4 {
    let (g, p) = (entries(g), entries(p));
    // A = G P: Aij = Gi0 P0j + [i = 1] P1j + Gi2 P2j + [i = 3] P3j.
    let mut a = [[0.0; 4]; 4];
    for j in 0..4 {
        a[0][j] = g[0][0] * p[0][j] + g[0][2] * p[2][j];
        a[1][j] = g[1][0] * p[0][j] + p[1][j] + g[1][2] * p[2][j];
        a[2][j] = g[2][0] * p[0][j] + g[2][2] * p[2][j];
        a[3][j] = g[3][0] * p[0][j] + g[3][2] * p[2][j] + p[3][j];
    }
    // A Gᵀ: (A Gᵀ)ij = Ai0 Gj0 + [j = 1] Ai1 + Ai2 Gj2 + [j = 3] Ai3.
    Mat4::from_fn(|i, j| {
        let r = &a[i];
        match j {
            1 => r[0] * g[1][0] + r[1] + r[2] * g[1][2],
            3 => r[0] * g[3][0] + r[2] * g[3][2] + r[3],
            _ => r[0] * g[j][0] + r[2] * g[j][2],
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Rng;
    use crate::{h_matrix, Vec4};

    /// A symmetric positive definite P with entries over several decades, and a Φ of the
    /// filter's shape with dense dynamic rows.
    fn sample(rng: &mut Rng) -> (Mat4, Mat4, Mat42) {
        let mut r = Mat4::zeros();
        for v in r.iter_mut() {
            *v = rng.gaussian() * 10f64.powf(3.0 * rng.gaussian());
        }
        let p = r * r.transpose() + Mat4::identity() * 1e-9;
        let ts = 1e-3 * (1.0 + rng.gaussian().abs());
        let mut fx = Mat4::zeros();
        fx[(0, 1)] = 1.0;
        fx[(2, 3)] = 1.0;
        for j in 0..4 {
            fx[(1, j)] = 50.0 * rng.gaussian();
            fx[(3, j)] = 50.0 * rng.gaussian();
        }
        let phi = Mat4::identity() + fx * ts;
        let mut l = Mat42::zeros();
        for v in l.iter_mut() {
            *v = rng.gaussian();
        }
        (p, phi, l)
    }

    /// Equal as values: an exact zero may differ in sign from the dense sum's, nothing else.
    fn same<const R: usize, const C: usize>(
        a: &nalgebra::SMatrix<f64, R, C>,
        b: &nalgebra::SMatrix<f64, R, C>,
    ) -> bool {
        a.iter().zip(b.iter()).all(|(x, y)| x == y)
    }

    #[test]
    fn each_product_equals_the_dense_product_bit_for_bit() {
        let mut rng = Rng::new(7);
        let h = h_matrix();
        for _ in 0..20_000 {
            let (p, phi, l) = sample(&mut rng);
            assert!(same(&phi_p_phi_t(&phi, &p), &(phi * p * phi.transpose())));
            assert!(same(&h_p_ht(&p), &(h * p * h.transpose())));
            assert!(same(&p_ht(&p), &(p * h.transpose())));
            assert!(same(&l_h(&l), &(l * h)));
            let g = Mat4::identity() - l * h;
            assert!(same(&joseph(&g, &p), &(g * p * g.transpose())));
            let x = Vec4::new(
                rng.gaussian(),
                rng.gaussian(),
                rng.gaussian(),
                rng.gaussian(),
            );
            assert_eq!(h * x, crate::Vec2::new(x[0], x[2]));
        }
    }

    #[test]
    fn the_comparison_tells_a_sum_in_another_order() {
        // The equality above is not vacuous: summing the same terms k descending moves bits.
        let mut rng = Rng::new(11);
        let differs = (0..200).any(|_| {
            let (p, phi, _) = sample(&mut rng);
            let mut reversed = Mat4::zeros();
            for i in 0..4 {
                for j in 0..4 {
                    let a = |k: usize| (0..4).rev().map(|m| phi[(i, m)] * p[(m, k)]).sum::<f64>();
                    reversed[(i, j)] = (0..4).rev().map(|k| a(k) * phi[(j, k)]).sum();
                }
            }
            !same(&(phi * p * phi.transpose()), &reversed)
        });
        assert!(differs);
    }
}
