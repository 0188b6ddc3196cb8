//! Zero-phase smoothing and differentiation: Savitzky–Golay, in its local least-squares
//! form so that it also takes irregular sampling.
//!
//! Around each query time t_c the samples with |t − t_c| ≤ H are fitted by a cubic
//! y ≈ c0 + c1 τ + c2 τ² + c3 τ³ in τ = (t − t_c)/H (least squares, uniform weights); then
//! y(t_c) = c0, ẏ(t_c) = c1/H and ÿ(t_c) = 2 c2/H² (Savitzky & Golay 1964; on a uniform
//! grid these are exactly their convolution coefficients). The window is symmetric in
//! time, so a uniform grid's fit has no phase lag; a query whose window runs past either
//! end of the data, or holds fewer than three samples on a side, has no value.
//!
//! The second-derivative estimate is itself a smoothing of θ̈: with uniform samples the
//! weight of the cubic's 2c2/H² on sample τ is ∝ τ² − ⅓ (the cubic and quadratic fits
//! agree at the centre), and since d²/dτ² (1 − τ²)² = 12 (τ² − ⅓) and both (1 − τ²)²
//! and its derivative vanish at τ = ±1, integrating by parts twice gives, in the
//! continuous limit,
//!
//! ```text
//! θ̈̂(t_c) = ∫ K(τ) θ̈(t_c + Hτ) dτ,   K(τ) = (15/16) (1 − τ²)²  on [−1, 1]   (biweight)
//! ```
//!
//! So a torque smoothed by the same biweight kernel ([`biweight_held`]) matches the
//! inertial terms M θ̈̂ exactly, at every frequency the window passes (the cubic's own
//! value would not: it follows u more closely than θ̈̂ follows θ̈, by a relative
//! (ωH)²/14).

use nalgebra::{Matrix4, Vector4};

/// The fitted value and its first two derivatives at one query time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// y(t_c).
    pub v: f64,
    /// ẏ(t_c).
    pub d1: f64,
    /// ÿ(t_c).
    pub d2: f64,
    /// Var(ẏ)/σ² and Var(ÿ)/σ² for samples of independent noise of variance σ²: the
    /// (1, 1) and (2, 2) entries of (VᵀV)⁻¹, in the time units.
    pub gain: [f64; 2],
    /// The fit's residual sum of squares and its degrees of freedom (samples − 4).
    pub rss: f64,
    /// Degrees of freedom of `rss`.
    pub dof: f64,
}

/// The fewest samples on each side of a query for a cubic that can be trusted.
const MIN_SIDE: usize = 3;

/// Fits the samples (t, y) (t non-decreasing) around each query (non-decreasing) within
/// ±`half` (s); `None` where the window is not whole.
pub fn local_cubic(t: &[f64], y: &[f64], queries: &[f64], half: f64) -> Vec<Option<Fit>> {
    debug_assert_eq!(t.len(), y.len());
    let n = t.len();
    let mut out = Vec::with_capacity(queries.len());
    if n == 0 {
        out.resize(queries.len(), None);
        return out;
    }
    let (first, last) = (t[0], t[n - 1]);
    let (mut lo, mut hi) = (0usize, 0usize);
    for &tc in queries {
        if tc - half < first || tc + half > last {
            out.push(None);
            continue;
        }
        while lo < n && t[lo] < tc - half {
            lo += 1;
        }
        if hi < lo {
            hi = lo;
        }
        while hi < n && t[hi] <= tc + half {
            hi += 1;
        }
        out.push(fit_window(&t[lo..hi], &y[lo..hi], tc, half));
    }
    out
}

/// The cubic of the module doc over one window.
fn fit_window(t: &[f64], y: &[f64], tc: f64, half: f64) -> Option<Fit> {
    let inv = 1.0 / half;
    // Σ τ^k (k = 0…6) and Σ y τ^k (k = 0…3): the normal equations of the cubic.
    let mut s = [0.0f64; 7];
    let mut b = [0.0f64; 4];
    let mut yy = 0.0;
    let (mut left, mut right) = (0usize, 0usize);
    for (&ti, &yi) in t.iter().zip(y) {
        let tau = (ti - tc) * inv;
        if tau < 0.0 {
            left += 1;
        } else if tau > 0.0 {
            right += 1;
        }
        let t2 = tau * tau;
        let t3 = t2 * tau;
        s[0] += 1.0;
        s[1] += tau;
        s[2] += t2;
        s[3] += t3;
        s[4] += t2 * t2;
        s[5] += t2 * t3;
        s[6] += t3 * t3;
        yy += yi * yi;
        b[0] += yi;
        b[1] += yi * tau;
        b[2] += yi * t2;
        b[3] += yi * t3;
    }
    if left < MIN_SIDE || right < MIN_SIDE {
        return None;
    }
    let a = Matrix4::from_fn(|i, j| s[i + j]);
    let chol = a.cholesky()?;
    let bv = Vector4::from(b);
    let c = chol.solve(&bv);
    let a_inv = chol.inverse();
    Some(Fit {
        v: c[0],
        d1: c[1] * inv,
        d2: 2.0 * c[2] * inv * inv,
        gain: [a_inv[(1, 1)] * inv * inv, 4.0 * a_inv[(2, 2)] * inv.powi(4)],
        // Σ (y − Vc)² = yᵀy − cᵀVᵀy at the least-squares c.
        rss: (yy - c.dot(&bv)).max(0.0),
        dof: (t.len() - 4) as f64,
    })
}

/// ∫_{−1}^{τ} (15/16) (1 − s²)² ds, the biweight kernel's distribution function.
fn biweight_cdf(tau: f64) -> f64 {
    let t = tau.clamp(-1.0, 1.0);
    (15.0 / 16.0) * (t - 2.0 * t * t * t / 3.0 + t.powi(5) / 5.0 + 8.0 / 15.0)
}

/// The biweight-smoothed torque ∫ K((s − t_c)/H) u(s) ds/H at each query (non-decreasing),
/// for a torque u_k held over [start_k, start_{k+1}) (the last for as long as the one
/// before it): the kernel integrated exactly over each hold interval. `None` where the
/// window runs past the torque's record.
pub fn biweight_held(start: &[f64], u: &[f64], queries: &[f64], half: f64) -> Vec<Option<f64>> {
    let n = start.len();
    let mut out = Vec::with_capacity(queries.len());
    if n < 2 {
        out.resize(queries.len(), None);
        return out;
    }
    let end_of = |k: usize| {
        if k + 1 < n {
            start[k + 1]
        } else {
            2.0 * start[k] - start[k - 1]
        }
    };
    let (first, last) = (start[0], end_of(n - 1));
    let inv = 1.0 / half;
    let mut lo = 0usize;
    for &tc in queries {
        if tc - half < first || tc + half > last {
            out.push(None);
            continue;
        }
        while lo + 1 < n && end_of(lo) <= tc - half {
            lo += 1;
        }
        let mut acc = 0.0;
        let mut k = lo;
        // Each interval's end is the next one's start: one kernel evaluation per edge.
        let mut a = biweight_cdf((start[k] - tc) * inv);
        while k < n && start[k] < tc + half {
            let b = biweight_cdf((end_of(k) - tc) * inv);
            acc += u[k] * (b - a);
            a = b;
            k += 1;
        }
        out.push(Some(acc));
    }
    out
}

/// The biweight smoothing of sampled values v_k (each a row pair of the regressor) at each
/// query: sample k stands for the interval between the midpoints to its neighbours, and
/// gets the kernel's mass over it. `None` where the window runs past the samples or holds
/// a sample without a value.
pub fn biweight_samples<const M: usize>(
    t: &[f64],
    v: &[Option<[f64; M]>],
    queries: &[f64],
    half: f64,
) -> Vec<Option<[f64; M]>> {
    let n = t.len();
    let mut out = Vec::with_capacity(queries.len());
    if n < 2 {
        out.resize(queries.len(), None);
        return out;
    }
    let edge = |k: usize| 0.5 * (t[k] + t[k + 1]);
    let inv = 1.0 / half;
    let mut lo = 0usize;
    for &tc in queries {
        if tc - half < t[0] || tc + half > t[n - 1] {
            out.push(None);
            continue;
        }
        while lo + 1 < n && edge(lo) <= tc - half {
            lo += 1;
        }
        let mut acc = [0.0; M];
        let mut k = lo;
        let mut ok = true;
        loop {
            let a = if k == 0 { t[0] } else { edge(k - 1) };
            if k >= n || a >= tc + half {
                break;
            }
            let b = if k + 1 < n { edge(k) } else { t[n - 1] };
            let w = biweight_cdf((b - tc) * inv) - biweight_cdf((a - tc) * inv);
            match &v[k] {
                Some(vk) => {
                    for (x, y) in acc.iter_mut().zip(vk) {
                        *x += w * y;
                    }
                }
                None => {
                    ok = false;
                    break;
                }
            }
            k += 1;
        }
        out.push(ok.then_some(acc));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Rng;

    #[test]
    fn a_cubic_is_reproduced_with_its_derivatives_on_any_grid() {
        let f = |t: f64| 0.3 - 1.2 * t + 0.7 * t * t - 2.0 * t * t * t;
        let df = |t: f64| -1.2 + 1.4 * t - 6.0 * t * t;
        let ddf = |t: f64| 1.4 - 12.0 * t;
        let mut rng = Rng::new(3);
        let mut t = vec![0.0];
        while *t.last().unwrap() < 2.0 {
            let dt = rng.uniform(0.002, 0.03);
            t.push(t.last().unwrap() + dt);
        }
        let y: Vec<f64> = t.iter().map(|&s| f(s)).collect();
        let q: Vec<f64> = (0..=100).map(|i| f64::from(i) * 0.02).collect();
        let fits = local_cubic(&t, &y, &q, 0.15);
        let mut n = 0;
        for (tc, fit) in q.iter().zip(&fits) {
            if let Some(fit) = fit {
                assert!((fit.v - f(*tc)).abs() < 1e-9);
                assert!((fit.d1 - df(*tc)).abs() < 1e-7);
                assert!((fit.d2 - ddf(*tc)).abs() < 1e-5);
                n += 1;
            }
        }
        // The ends lack a whole window; the middle has every query.
        assert!(fits[0].is_none() && fits[100].is_none());
        assert!(n >= 80, "{n}");
    }

    #[test]
    fn a_sine_has_no_phase_lag_and_noise_is_averaged() {
        let (w, h) = (2.0 * std::f64::consts::PI * 1.5, 1e-3);
        let mut rng = Rng::new(9);
        let t: Vec<f64> = (0..4000).map(|i| f64::from(i) * h).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&s| (w * s).sin() + 0.002 * rng.gaussian())
            .collect();
        let fits = local_cubic(&t, &y, &t, 0.04);
        let mut worst = [0.0f64; 3];
        for (s, fit) in t.iter().zip(&fits).filter_map(|(s, f)| f.map(|f| (s, f))) {
            worst[0] = worst[0].max((fit.v - (w * s).sin()).abs());
            worst[1] = worst[1].max((fit.d1 - w * (w * s).cos()).abs() / w);
            worst[2] = worst[2].max((fit.d2 + w * w * (w * s).sin()).abs() / (w * w));
        }
        // Relative to each derivative's amplitude: a 40 ms cubic at 1.5 Hz is nearly exact.
        assert!(worst[0] < 3e-3, "{worst:?}");
        assert!(worst[1] < 2e-2, "{worst:?}");
        assert!(worst[2] < 0.15, "{worst:?}");
        // The residuals give the noise back, and the gains its spread in the derivatives.
        let (rss, dof) = fits
            .iter()
            .flatten()
            .fold((0.0, 0.0), |a, f| (a.0 + f.rss, a.1 + f.dof));
        assert!(((rss / dof).sqrt() / 0.002 - 1.0).abs() < 0.05);
        let mid: Vec<(f64, Fit)> = t
            .iter()
            .zip(&fits)
            .filter_map(|(s, f)| f.map(|f| (*s, f)))
            .collect();
        let var = mid
            .iter()
            .map(|(s, f)| (f.d1 - w * (w * s).cos()).powi(2))
            .sum::<f64>()
            / mid.len() as f64;
        let ratio = var / (0.002f64.powi(2) * mid[0].1.gain[0]);
        assert!(
            (ratio - 1.0).abs() < 0.25,
            "speed noise / predicted {ratio}"
        );
    }

    #[test]
    fn the_biweight_torque_matches_the_cubics_acceleration() {
        // θ̈ = u (a unit inertia): the cubic's θ̈̂ of θ and the biweight of the held u agree
        // far closer than either follows u itself at 6 Hz.
        let (h, w) = (1e-3, 2.0 * std::f64::consts::PI * 6.0);
        let n = 3000;
        let u: Vec<f64> = (0..n).map(|k| (w * (k as f64 + 0.5) * h).sin()).collect();
        let (mut th, mut om) = (vec![0.0; n], 0.0);
        for k in 1..n {
            // Exact ZOH integration of θ̈ = u_{k−1} over one period.
            th[k] = th[k - 1] + om * h + 0.5 * u[k - 1] * h * h;
            om += u[k - 1] * h;
        }
        let t: Vec<f64> = (0..n).map(|k| k as f64 * h).collect();
        let acc = local_cubic(&t, &th, &t, 0.04);
        let ku = biweight_held(&t, &u, &t, 0.04);
        let (mut worst_match, mut worst_raw) = (0.0f64, 0.0f64);
        for k in 100..n - 100 {
            let (a, b) = (acc[k].unwrap().d2, ku[k].unwrap());
            worst_match = worst_match.max((a - b).abs());
            worst_raw = worst_raw.max((a - (w * t[k]).sin()).abs());
        }
        assert!(worst_raw > 0.1, "{worst_raw}");
        assert!(worst_match < 5e-3, "{worst_match}");
    }
}
