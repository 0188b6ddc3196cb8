//! The design model's one-step-ahead prediction error, period by period: how far the plant
//! departs from the model the loop was designed on, while it runs.
//!
//! With x_k the state the loop recorded at step k and u_k the torque it applied over
//! [kTs, (k+1)Ts), the model's discrete step predicts
//!
//! ```text
//! x̃_{k+1} = Φ(x_k, u_k)          (RK4 over Ts in the loop's sub-steps, u held: eq. 20's
//!                                  zero-order hold, on the nonlinear model of eqs. 1–12)
//! e_{k+1} = m_{k+1} − x̃_{k+1}
//! ```
//!
//! where m_{k+1} is what the next period saw: the true state when the plant reports it (a
//! simulation: e is exactly 0 when its truth is the design, the same integrator with the
//! same steps), and on a rig the measured angles with the estimator's speeds (the angle
//! components are then the measurement's prediction error, the speed components the
//! estimator's correction). [`RmsWindow`] keeps the RMS of each component over the last
//! [`RmsWindow::LEN`] periods. Nothing here allocates after construction.

use pendulab_protocol::{RunConfig, Sample};

use crate::integrate::advance;
use crate::{Model, Vec4};

/// The predictor: the design model, its period and sub-steps, and the previous step.
#[derive(Debug, Clone)]
pub struct OneStep {
    model: Model,
    ts: f64,
    substeps: u32,
    /// x_k and u_k of the previous period, once there was one.
    prev: Option<(Vec4, f64)>,
}

impl OneStep {
    /// The predictor of a run's design model (`params`, not its `plant`).
    pub fn of(cfg: &RunConfig) -> Self {
        Self {
            model: Model::new(&cfg.params),
            ts: cfg.loop_.ts,
            substeps: cfg.loop_.substeps,
            prev: None,
        }
    }

    /// Takes one period's sample; `truth`: whether its `x` is the plant's true state
    /// (else an estimate, and the measured angles `y` are what the plant said). Returns
    /// e_k, the error of the prediction made from the previous period (`None` at the
    /// first, or when the previous one was not finite).
    #[inline]
    pub fn observe(&mut self, s: &Sample, truth: bool) -> Option<[f64; 4]> {
        let x = Vec4::from(s.x);
        let seen = if truth {
            x
        } else {
            Vec4::new(s.y[0], s.x[1], s.y[1], s.x[3])
        };
        let e = self.prev.map(|(x_prev, u_prev)| {
            let predicted = advance(&self.model, &x_prev, u_prev, self.ts, self.substeps);
            let e = seen - predicted;
            [e[0], e[1], e[2], e[3]]
        });
        let finite = x.iter().all(|v| v.is_finite()) && s.u.is_finite();
        self.prev = finite.then_some((x, s.u));
        e.filter(|e| e.iter().all(|v| v.is_finite()))
    }
}

/// The RMS of each residual component over the last [`RmsWindow::LEN`] periods: a ring of
/// squares with their running sums, summed afresh at every wrap so rounding never builds
/// up over a long run.
#[derive(Debug, Clone)]
pub struct RmsWindow {
    squares: Box<[[f64; 4]]>,
    sums: [f64; 4],
    /// Next slot to write.
    at: usize,
    /// Slots holding a value (≤ LEN).
    len: usize,
}

impl Default for RmsWindow {
    fn default() -> Self {
        Self::new()
    }
}

impl RmsWindow {
    /// Periods in the window: 1 s at 1 kHz.
    pub const LEN: usize = 1000;

    /// An empty window.
    pub fn new() -> Self {
        Self {
            squares: vec![[0.0; 4]; Self::LEN].into_boxed_slice(),
            sums: [0.0; 4],
            at: 0,
            len: 0,
        }
    }

    /// Adds one residual, dropping the oldest once the window is full.
    #[inline]
    pub fn push(&mut self, e: &[f64; 4]) {
        let old = self.squares[self.at];
        for i in 0..4 {
            let sq = e[i] * e[i];
            self.squares[self.at][i] = sq;
            self.sums[i] += sq - if self.len == Self::LEN { old[i] } else { 0.0 };
        }
        self.len = (self.len + 1).min(Self::LEN);
        self.at += 1;
        if self.at == Self::LEN {
            self.at = 0;
            self.sums = [0.0; 4];
            for sq in self.squares.iter() {
                for (sum, v) in self.sums.iter_mut().zip(sq) {
                    *sum += v;
                }
            }
        }
    }

    /// The RMS of each component over the window (`None` while empty).
    pub fn rms(&self) -> Option<[f64; 4]> {
        if self.len == 0 {
            return None;
        }
        let n = self.len as f64;
        Some(self.sums.map(|s| (s.max(0.0) / n).sqrt()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::closed_loop::LoopCore;
    use crate::plant::{Plant, SimPlant};
    use pendulab_protocol::presets;

    /// The residuals of `steps` periods of `cfg`'s loop on its own simulated plant.
    fn residuals(cfg: &RunConfig, steps: usize, truth: bool) -> Vec<[f64; 4]> {
        let mut core = LoopCore::new(cfg).unwrap();
        let mut plant = SimPlant::new(cfg);
        let mut one = OneStep::of(cfg);
        (0..steps)
            .filter_map(|_| {
                let out = core.step(&mut plant as &mut dyn Plant).unwrap();
                one.observe(&out.sample, truth)
            })
            .collect()
    }

    #[test]
    fn a_plant_that_is_its_design_has_no_residual() {
        let mut cfg = presets::table1();
        cfg.sensor.noise_std_rad = [4.4e-4; 2];
        let e = residuals(&cfg, 2000, true);
        assert_eq!(
            e.len(),
            1999,
            "one fewer than the periods: the first has no prediction"
        );
        assert!(
            e.iter().flatten().all(|v| *v == 0.0),
            "the same step, bit for bit"
        );
    }

    #[test]
    fn a_plant_apart_from_its_design_shows_in_the_residual_by_its_torque_balance() {
        let mut cfg = presets::table1();
        let mut truth = cfg.params;
        truth.m2 *= 1.2;
        cfg.plant = Some(truth.into());
        let e = residuals(&cfg, 2000, true);
        let mut w = RmsWindow::new();
        for r in &e {
            w.push(r);
        }
        let rms = w.rms().unwrap();
        assert!(rms[1] > 1e-6 && rms[3] > 1e-6, "{rms:?}");
        // Over one period the error is mostly in the speeds: Δω ≈ Δα·Ts, Δθ ≈ Δα·Ts²/2.
        assert!(rms[0] < rms[1] * 1e-2 && rms[2] < rms[3] * 1e-2, "{rms:?}");
        // The speed error is the difference of the two models' accelerations held over
        // one period (eq. 20's hold on f): check it against f at a recorded state.
        let design = Model::new(&cfg.params);
        let plant = Model::new(&truth);
        let mut core = LoopCore::new(&cfg).unwrap();
        let mut sim = SimPlant::new(&cfg);
        let mut one = OneStep::of(&cfg);
        let mut last = None;
        for _ in 0..500 {
            let out = core.step(&mut sim as &mut dyn Plant).unwrap();
            if let (Some(e), Some((x, u))) = (one.observe(&out.sample, true), last) {
                let x: Vec4 = x;
                let want = (plant.f(&x, u) - design.f(&x, u))[3] * cfg.loop_.ts;
                let e: [f64; 4] = e;
                assert!(
                    (e[3] - want).abs() < 0.05 * want.abs() + 2e-5,
                    "{} vs {want}",
                    e[3]
                );
            }
            last = Some((Vec4::from(out.sample.x), out.sample.u));
        }
    }

    #[test]
    fn on_a_rig_the_angles_are_compared_with_what_was_measured() {
        let cfg = presets::table1();
        let mut one = OneStep::of(&cfg);
        let x0 = cfg.initial_state();
        let s = |k: u64, x: [f64; 4], y: [f64; 2]| Sample {
            k,
            t: k as f64 * cfg.loop_.ts,
            x,
            x_hat: x,
            y,
            r: x,
            u: 0.0,
        };
        assert_eq!(one.observe(&s(0, x0, [x0[0], x0[2]]), false), None);
        let model = Model::new(&cfg.params);
        let p = advance(
            &model,
            &Vec4::from(x0),
            0.0,
            cfg.loop_.ts,
            cfg.loop_.substeps,
        );
        let e = one
            .observe(
                &s(1, [9.0, p[1], 9.0, p[3] + 0.5], [p[0] + 0.01, p[2] - 0.02]),
                false,
            )
            .unwrap();
        assert!(
            (e[0] - 0.01).abs() < 1e-12 && (e[2] + 0.02).abs() < 1e-12,
            "{e:?}"
        );
        assert!(e[1].abs() < 1e-12 && (e[3] - 0.5).abs() < 1e-12, "{e:?}");
    }

    #[test]
    fn the_window_holds_the_last_periods_only() {
        let mut w = RmsWindow::new();
        assert_eq!(w.rms(), None);
        for _ in 0..RmsWindow::LEN {
            w.push(&[3.0, 0.0, 0.0, 0.0]);
        }
        assert!((w.rms().unwrap()[0] - 3.0).abs() < 1e-12);
        for k in 0..RmsWindow::LEN / 2 {
            w.push(&[1.0, k as f64, 0.0, 0.0]);
        }
        // Half 9s and half 1s: RMS √5.
        assert!((w.rms().unwrap()[0] - 5f64.sqrt()).abs() < 1e-12);
        for _ in 0..RmsWindow::LEN * 3 {
            w.push(&[2.0, 0.0, 0.0, 0.0]);
        }
        assert!((w.rms().unwrap()[0] - 2.0).abs() < 1e-12);
    }
}
