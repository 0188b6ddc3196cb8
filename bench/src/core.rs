//! `core`: the numerical core's throughput on one core, each beside a naive twin measured
//! in the same run, so the ratio holds on a loaded machine where the absolute rate does
//! not.
//!
//! | figure            | pendulab                         | naive twin (same run)                        |
//! |-------------------|----------------------------------|----------------------------------------------|
//! | `lqg_steps_per_s` | `LoopCore::step` on a `SimPlant` | EKF + LQR + RK4 on `DMatrix` (heap) matrices |
//! | `dare_per_s`      | `lqr()` (SDA doubling, `SMatrix`)| the same SDA on `DMatrix`                    |
//! | `linearize_zoh_per_s` | `linearize()` (Jacobians, `SMatrix` 5×5 `exp`) | Jacobians by central differences, `DMatrix` `exp` |

use std::f64::consts::FRAC_PI_4;
use std::hint::black_box;
use std::time::{Duration, Instant};

use nalgebra::{DMatrix, DVector};
use pendulab_control::closed_loop::LoopCore;
use pendulab_control::linear::linearize;
use pendulab_control::lqr::{lqr, q1_from_rho};
use pendulab_control::plant::SimPlant;
use pendulab_control::{h_matrix, Model, Vec4};
use pendulab_protocol::presets;

use crate::report::Runs;

/// Calls `f` in rounds for about `secs` and returns calls per second.
fn rate(secs: f64, mut f: impl FnMut() -> u64) -> f64 {
    let budget = Duration::from_secs_f64(secs);
    let start = Instant::now();
    let mut n = 0u64;
    while start.elapsed() < budget {
        n += f();
    }
    n as f64 / start.elapsed().as_secs_f64()
}

/// Closed-loop LQG periods per second: rounds of 5 000 steps on a fresh loop (the design
/// of a fresh loop is not timed).
fn lqg_steps(secs: f64) -> f64 {
    let cfg = presets::table1();
    let budget = Duration::from_secs_f64(secs);
    let (mut steps, mut busy) = (0u64, Duration::ZERO);
    while busy < budget {
        let Ok(mut core) = LoopCore::new(&cfg) else {
            return 0.0;
        };
        let mut plant = SimPlant::new(&cfg);
        let t = Instant::now();
        for _ in 0..5_000 {
            if black_box(core.step(&mut plant)).is_err() {
                break;
            }
            steps += 1;
        }
        busy += t.elapsed();
    }
    steps as f64 / busy.as_secs_f64()
}

fn dvec(v: &Vec4) -> DVector<f64> {
    DVector::from_column_slice(v.as_slice())
}

fn svec(v: &DVector<f64>) -> Vec4 {
    Vec4::new(v[0], v[1], v[2], v[3])
}

/// The naive twin of one LQG period on heap matrices: measure, EKF predict (Euler
/// transition from the Jacobians) and correct, u = u0 − K(x̂ − r), RK4 over Ts.
struct NaiveLoop {
    model: Model,
    x: DVector<f64>,
    x_hat: DVector<f64>,
    p: DMatrix<f64>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
    h: DMatrix<f64>,
    k: DMatrix<f64>,
    x_ref: DVector<f64>,
    u0: f64,
    ts: f64,
    k_step: u64,
}

impl NaiveLoop {
    fn new() -> Option<NaiveLoop> {
        let cfg = presets::table1();
        let model = Model::new(&cfg.params);
        let lin = linearize(&model, FRAC_PI_4, 1e-3).ok()?;
        let design = lqr(&lin.phi, &lin.gamma, &q1_from_rho(1.0), 10.0).ok()?;
        let h = h_matrix();
        let x0 = lin.x0 + Vec4::new(0.01, 0.0, -0.01, 0.0);
        Some(NaiveLoop {
            model,
            x: dvec(&x0),
            x_hat: dvec(&lin.x0),
            p: DMatrix::identity(4, 4) * 1e-4,
            q: DMatrix::identity(4, 4) * 1e-6,
            r: DMatrix::identity(2, 2) * 1e-6,
            h: DMatrix::from_row_slice(2, 4, h.transpose().as_slice()),
            k: DMatrix::from_row_slice(1, 4, design.k.as_slice()),
            x_ref: dvec(&lin.x0),
            u0: lin.u0,
            ts: 1e-3,
            k_step: 0,
        })
    }

    fn step(&mut self) -> f64 {
        let n = 4;
        // Measure: y = Hx plus a deterministic wobble in place of noise.
        let wobble = 1e-4 * ((self.k_step % 7) as f64 - 3.0);
        let y = &self.h * &self.x + DVector::from_element(2, wobble);
        // Control from the estimate.
        let e = &self.x_hat - &self.x_ref;
        let u = self.u0 - (&self.k * &e)[(0, 0)];
        // EKF predict.
        let (f, _g) = self.model.jacobians(&svec(&self.x_hat), u);
        let f_dyn = DMatrix::from_column_slice(4, 4, f.as_slice());
        let phi = DMatrix::identity(n, n) + f_dyn * self.ts;
        let xdot = self.model.f(&svec(&self.x_hat), u);
        self.x_hat += dvec(&xdot) * self.ts;
        self.p = &phi * &self.p * phi.transpose() + &self.q;
        // Correct.
        let s = &self.h * &self.p * self.h.transpose() + &self.r;
        let Some(s_inv) = s.try_inverse() else {
            return u;
        };
        let gain = &self.p * self.h.transpose() * s_inv;
        let innovation = y - &self.h * &self.x_hat;
        self.x_hat += &gain * innovation;
        self.p = (DMatrix::identity(n, n) - &gain * &self.h) * &self.p;
        // Plant: RK4 over Ts, on heap vectors.
        let fx = |x: &DVector<f64>| dvec(&self.model.f(&svec(x), u));
        let k1 = fx(&self.x);
        let k2 = fx(&(&self.x + &k1 * (self.ts / 2.0)));
        let k3 = fx(&(&self.x + &k2 * (self.ts / 2.0)));
        let k4 = fx(&(&self.x + &k3 * self.ts));
        self.x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (self.ts / 6.0);
        self.k_step += 1;
        u
    }
}

/// The SDA doubling of `lqr()` on heap matrices (same iteration, same stop rule).
fn dare_naive(a: &DMatrix<f64>, g: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let i4 = DMatrix::<f64>::identity(4, 4);
    let (mut a, mut g, mut h) = (a.clone(), g.clone(), q.clone());
    for _ in 0..64 {
        let w = &i4 + &g * &h;
        let lu = w.lu();
        let w_inv_a = lu.solve(&a)?;
        let w_inv_g = lu.solve(&g)?;
        let a_next = &a * &w_inv_a;
        let g_next = &g + &a * &w_inv_g * a.transpose();
        let h_next = &h + a.transpose() * &h * &w_inv_a;
        let h_next = (&h_next + h_next.transpose()) * 0.5;
        let g_next = (&g_next + g_next.transpose()) * 0.5;
        let change = (&h_next - &h).norm();
        let size = h_next.norm();
        a = a_next;
        g = g_next;
        h = h_next;
        if change <= 1e-15 * size.max(f64::MIN_POSITIVE)
            || (change <= 1e-13 * size && a.norm() < 1e-12)
        {
            return Some(h);
        }
    }
    None
}

/// Jacobians by central differences and the zero-order hold by a 5×5 `DMatrix` exp.
fn linearize_naive(model: &Model, theta1: f64, ts: f64) -> (DMatrix<f64>, DVector<f64>) {
    let x0 = pendulab_control::equilibrium::upright(theta1);
    let u0 = pendulab_control::equilibrium::u0(model, theta1);
    let mut m = DMatrix::<f64>::zeros(5, 5);
    let eps = 1e-6;
    for j in 0..4 {
        let mut dx = Vec4::zeros();
        dx[j] = eps;
        let col = (model.f(&(x0 + dx), u0) - model.f(&(x0 - dx), u0)) / (2.0 * eps);
        for (i, c) in col.iter().enumerate() {
            m[(i, j)] = c * ts;
        }
    }
    let gcol = (model.f(&x0, u0 + eps) - model.f(&x0, u0 - eps)) / (2.0 * eps);
    for (i, c) in gcol.iter().enumerate() {
        m[(i, 4)] = c * ts;
    }
    let e = m.exp();
    (
        e.view((0, 0), (4, 4)).into_owned(),
        e.view((0, 4), (4, 1)).column(0).into_owned(),
    )
}

/// One run of every core figure, `secs` per measurement, into `runs`.
pub fn run_once(secs: f64, runs: &mut Runs) {
    let fast = lqg_steps(secs);
    let naive = NaiveLoop::new()
        .map(|mut l| {
            rate(secs, || {
                for _ in 0..1_000 {
                    black_box(l.step());
                }
                1_000
            })
        })
        .unwrap_or(0.0);
    runs.push("lqg_steps_per_s", "1/s", fast);
    runs.push("lqg_naive_steps_per_s", "1/s", naive);
    runs.push("lqg_ratio", "×", fast / naive.max(1e-9));

    let model = Model::new(&presets::table1().params);
    let Ok(lin) = linearize(&model, FRAC_PI_4, 1e-3) else {
        return;
    };
    let q1 = q1_from_rho(1.0);
    let fast = rate(secs, || {
        black_box(lqr(black_box(&lin.phi), &lin.gamma, &q1, 10.0).is_ok());
        1
    });
    let a = DMatrix::from_column_slice(4, 4, lin.phi.as_slice());
    let gv = lin.gamma * lin.gamma.transpose() / 10.0;
    let g = DMatrix::from_column_slice(4, 4, gv.as_slice());
    let q = DMatrix::from_column_slice(4, 4, q1.as_slice());
    let naive = rate(secs, || {
        black_box(dare_naive(black_box(&a), &g, &q).is_some());
        1
    });
    runs.push("dare_per_s", "1/s", fast);
    runs.push("dare_naive_per_s", "1/s", naive);
    runs.push("dare_ratio", "×", fast / naive.max(1e-9));

    let fast = rate(secs, || {
        black_box(linearize(&model, black_box(FRAC_PI_4), 1e-3).is_ok());
        1
    });
    let naive = rate(secs, || {
        black_box(linearize_naive(&model, black_box(FRAC_PI_4), 1e-3));
        1
    });
    runs.push("linearize_zoh_per_s", "1/s", fast);
    runs.push("linearize_zoh_naive_per_s", "1/s", naive);
    runs.push("linearize_zoh_ratio", "×", fast / naive.max(1e-9));
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// The twins compute the same mathematics: the naive DARE is the SDA's solution and
    /// the naive ZOH matches `linearize` (to the finite differences' accuracy).
    #[test]
    fn the_naive_twins_agree() {
        let model = Model::new(&presets::table1().params);
        let lin = linearize(&model, FRAC_PI_4, 1e-3).unwrap();
        let q1 = q1_from_rho(1.0);
        let design = lqr(&lin.phi, &lin.gamma, &q1, 10.0).unwrap();
        let a = DMatrix::from_column_slice(4, 4, lin.phi.as_slice());
        let gv = lin.gamma * lin.gamma.transpose() / 10.0;
        let g = DMatrix::from_column_slice(4, 4, gv.as_slice());
        let q = DMatrix::from_column_slice(4, 4, q1.as_slice());
        let s = dare_naive(&a, &g, &q).unwrap();
        let s_ref = DMatrix::from_column_slice(4, 4, design.s.as_slice());
        assert!((&s - &s_ref).norm() <= 1e-9 * s_ref.norm());
        let (phi, gamma) = linearize_naive(&model, FRAC_PI_4, 1e-3);
        let phi_ref = DMatrix::from_column_slice(4, 4, lin.phi.as_slice());
        assert!((phi - phi_ref).norm() < 1e-6);
        assert!((gamma - dvec(&lin.gamma)).norm() < 1e-6);
        let mut l = NaiveLoop::new().unwrap();
        for _ in 0..1000 {
            assert!(l.step().is_finite());
        }
    }
}
