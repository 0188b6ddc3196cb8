//! Weighted least squares over a subset of the base parameters, with the scaled
//! regressor's condition number and the estimates' covariance.
//!
//! The unknowns are scaled, z_j = p_j / s_j (s_j a parameter's scale), and the columns
//! normalized by D = diag(G)^½ of the Gram matrix G = Σ w_i a_i a_iᵀ, so that the
//! correlation matrix C = D⁻¹ G D⁻¹ carries the regressor's conditioning apart from the
//! units: cond = (λ_max(C) / λ_min(C))^½, the condition number of the column-normalized
//! regressor W^½ A D⁻¹. The normal equations G z = Σ w_i a_i b_i are solved through C,
//! and Cov(z) = σ² G⁻¹ (e.g. Ljung, *System Identification*, 2nd ed., eq. 7.66).
//!
//! The regressor is built from differentiated noisy angles, so each row is y_i + Δy_i with
//! E[Δy_i Δy_iᵀ] = Σ_i known from the filter and the noise (`mod.rs`); least squares then
//! shrinks the inertias (errors in variables: E[G] = G_true + Σ w_i Σ_i). The solve uses
//! the bias-compensated Gram matrix G − Σ w_i Σ_i (bias-compensated least squares,
//! Söderström & Stoica, *System Identification*, 1989, §7.6 and complement C7.4).

use nalgebra::{DMatrix, DVector, SymmetricEigen};

use super::regressor::N;

/// Rows of the regressor with their targets and the joint each row is the torque of.
#[derive(Debug, Default, Clone)]
pub struct System {
    /// Y rows.
    pub rows: Vec<[f64; N]>,
    /// Measured torques.
    pub b: Vec<f64>,
    /// 0: the torque at O, 1: at A.
    pub joint: Vec<u8>,
    /// The instant each row belongs to (s).
    pub t: Vec<f64>,
    /// Σ_i over each joint's rows of E[Δy_i Δy_iᵀ], the regressor's noise.
    pub noise: [[[f64; N]; N]; 2],
}

/// Above this condition number the columns are taken as dependent.
pub const COND_LIMIT: f64 = 1e6;

/// Why a subset cannot be solved.
#[derive(Debug, Clone, PartialEq)]
pub enum Degenerate {
    /// This parameter's column is zero.
    Zero(usize),
    /// This parameter lies (almost) in the span of the others; the eigenvector's other
    /// large components name the partners.
    Collinear(usize, Vec<usize>),
}

/// A solution over the active parameters.
#[derive(Debug, Clone)]
pub struct Solution {
    /// All parameters: the estimates, the priors where inactive.
    pub p: [f64; N],
    /// (G⁻¹)_jj in the parameters' units (unit residual variance), 0 where inactive.
    pub inv_gram_diag: [f64; N],
    /// Condition number of the column-normalized regressor.
    pub cond: f64,
}

/// Solves for the `active` parameters, the rest fixed at `prior`, with row weights by joint.
pub fn solve(
    sys: &System,
    active: &[bool; N],
    prior: &[f64; N],
    scale: &[f64; N],
    weights: [f64; 2],
) -> Result<Solution, Degenerate> {
    let idx: Vec<usize> = (0..N).filter(|&j| active[j]).collect();
    let m = idx.len();
    let mut g = DMatrix::<f64>::zeros(m, m);
    let mut rhs = DVector::<f64>::zeros(m);
    let mut a = vec![0.0; m];
    for ((row, &b), &j) in sys.rows.iter().zip(&sys.b).zip(&sys.joint) {
        let w = weights[usize::from(j)];
        let mut target = b;
        for k in 0..N {
            if !active[k] {
                target -= row[k] * prior[k];
            }
        }
        for (ai, &k) in a.iter_mut().zip(&idx) {
            *ai = row[k] * scale[k];
        }
        for r in 0..m {
            let war = w * a[r];
            rhs[r] += war * target;
            for c in r..m {
                g[(r, c)] += war * a[c];
            }
        }
    }
    for r in 0..m {
        for c in 0..r {
            g[(r, c)] = g[(c, r)];
        }
    }
    for (noise, w) in sys.noise.iter().zip(weights) {
        for (r, &kr) in idx.iter().enumerate() {
            for (c, &kc) in idx.iter().enumerate() {
                g[(r, c)] -= w * noise[kr][kc] * scale[kr] * scale[kc];
            }
        }
    }
    let mut p = *prior;
    let mut inv_gram_diag = [0.0; N];
    if m == 0 {
        return Ok(Solution {
            p,
            inv_gram_diag,
            cond: 1.0,
        });
    }
    let d: Vec<f64> = (0..m).map(|r| g[(r, r)].max(0.0).sqrt()).collect();
    let g_max = d.iter().fold(0.0f64, |acc, v| acc.max(*v));
    for (r, &dr) in d.iter().enumerate() {
        // A column 1e-9 of the largest in norm is zero to the arithmetic's precision.
        if dr.is_nan() || dr <= 1e-9 * g_max {
            return Err(Degenerate::Zero(idx[r]));
        }
    }
    let c = DMatrix::from_fn(m, m, |r, k| g[(r, k)] / (d[r] * d[k]));
    let eig = SymmetricEigen::new(c.clone());
    let (mut lo, mut hi) = (0, 0);
    for r in 0..m {
        if eig.eigenvalues[r] < eig.eigenvalues[lo] {
            lo = r;
        }
        if eig.eigenvalues[r] > eig.eigenvalues[hi] {
            hi = r;
        }
    }
    let cond = (eig.eigenvalues[hi] / eig.eigenvalues[lo].max(f64::MIN_POSITIVE)).sqrt();
    if cond.is_nan() || cond >= COND_LIMIT {
        let v = eig.eigenvectors.column(lo);
        let worst = (0..m)
            .max_by(|&x, &y| v[x].abs().total_cmp(&v[y].abs()))
            .unwrap_or(0);
        let partners = (0..m)
            .filter(|&r| r != worst && v[r].abs() > 0.2)
            .map(|r| idx[r])
            .collect();
        return Err(Degenerate::Collinear(idx[worst], partners));
    }
    let c_inv = eig.eigenvectors.clone()
        * DMatrix::from_diagonal(&eig.eigenvalues.map(|l| 1.0 / l))
        * eig.eigenvectors.transpose();
    let rhs_n = DVector::from_fn(m, |r, _| rhs[r] / d[r]);
    let z_n = &c_inv * rhs_n;
    for (r, &k) in idx.iter().enumerate() {
        p[k] = z_n[r] / d[r] * scale[k];
        inv_gram_diag[k] = c_inv[(r, r)] / (d[r] * d[r]) * scale[k] * scale[k];
    }
    Ok(Solution {
        p,
        inv_gram_diag,
        cond,
    })
}

/// The integrated autocorrelation time 1 + 2 Σ_{k≥1} ρ_k of a residual sequence, the sum
/// stopped at the first negative ρ_k (Geyer's initial positive sequence, simplified): the
/// factor by which correlated residuals inflate the variance of a least-squares estimate
/// over what independent ones would give.
pub fn autocorrelation_time(e: &[f64]) -> f64 {
    let n = e.len();
    let var: f64 = e.iter().map(|v| v * v).sum();
    if n < 4 || var == 0.0 {
        return 1.0;
    }
    let mut tau = 1.0;
    for lag in 1..n / 4 {
        let rho: f64 = e[..n - lag]
            .iter()
            .zip(&e[lag..])
            .map(|(a, b)| a * b)
            .sum::<f64>()
            / var;
        if rho <= 0.0 {
            break;
        }
        tau += 2.0 * rho;
    }
    tau
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Rng;

    fn line_system(n: usize, noise: f64, seed: u64) -> System {
        let mut rng = Rng::new(seed);
        let mut s = System::default();
        for i in 0..n {
            let x = rng.uniform(-1.0, 1.0);
            let mut row = [0.0; N];
            row[0] = 1.0;
            row[1] = x;
            s.rows.push(row);
            s.b.push(2.0 + 3.0 * x + noise * rng.gaussian());
            s.joint.push((i % 2) as u8);
            s.t.push(i as f64);
        }
        s
    }

    #[test]
    fn a_line_is_fitted_with_its_textbook_variance() {
        let s = line_system(4000, 0.1, 1);
        let mut active = [false; N];
        active[0] = true;
        active[1] = true;
        let sol = solve(&s, &active, &[0.0; N], &[1.0; N], [1.0, 1.0]).unwrap();
        assert!((sol.p[0] - 2.0).abs() < 0.01 && (sol.p[1] - 3.0).abs() < 0.02);
        // Var(slope) = σ²/Σx² with Σx² ≈ n/3 for x uniform on [−1, 1].
        let var_slope = 0.01 * sol.inv_gram_diag[1];
        assert!((var_slope / (0.01 * 3.0 / 4000.0) - 1.0).abs() < 0.1);
        assert!(sol.cond >= 1.0 && sol.cond < 2.0);
        // An inactive parameter stays at its prior and moves the target.
        let mut prior = [0.0; N];
        prior[1] = 3.0;
        active[1] = false;
        let held = solve(&s, &active, &prior, &[1.0; N], [1.0, 1.0]).unwrap();
        assert_eq!(held.p[1], 3.0);
        assert!((held.p[0] - 2.0).abs() < 0.01);
    }

    #[test]
    fn zero_and_dependent_columns_are_named() {
        let mut s = line_system(100, 0.0, 2);
        let mut active = [false; N];
        active[..3].fill(true);
        assert_eq!(
            solve(&s, &active, &[0.0; N], &[1.0; N], [1.0, 1.0]).unwrap_err(),
            Degenerate::Zero(2)
        );
        for row in &mut s.rows {
            row[2] = 2.0 * row[1];
        }
        match solve(&s, &active, &[0.0; N], &[1.0; N], [1.0, 1.0]).unwrap_err() {
            Degenerate::Collinear(j, partners) => {
                assert!(j == 1 || j == 2);
                assert_eq!(partners, vec![3 - j]);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn white_noise_has_an_autocorrelation_time_near_one_and_a_smoothed_one_more() {
        let mut rng = Rng::new(4);
        let e: Vec<f64> = (0..20000).map(|_| rng.gaussian()).collect();
        assert!(autocorrelation_time(&e) < 1.2);
        // A moving average over 20 samples: τ = 20 for the ideal sum.
        let ma: Vec<f64> = e.windows(20).map(|w| w.iter().sum()).collect();
        let tau = autocorrelation_time(&ma);
        assert!((tau - 20.0).abs() < 4.0, "{tau}");
    }
}
