//! Excitation signals for identification: torques at O that move the pendulum through
//! enough of its dynamics for every base parameter to show.
//!
//! - A multisine around hanging: u(t) = A Σ_k a sin(2π f_k t + φ_k) over harmonics f_k of
//!   1/T_p between `f_lo` and `f_hi`, Schroeder's phases φ_k = −π k (k − 1)/K (Schroeder
//!   1970, a low crest factor), or uniform random phases from a seed, scaled so that its
//!   peak over a period is A. It spreads the
//!   torque's power over the band of both links' modes: inertias and damping separate by
//!   frequency.
//! - A linear chirp A sin(2π (f_lo t + (f_hi − f_lo) t²/(2T))) over the run's length T.
//! - A wide swing: energy pumping toward a target energy that rises and falls (a triangle
//!   between hanging and `level` of the way to upright, twice over the run),
//!   u = sat_A(k_e (E* − E) ω1) (dE/dt = u ω1 minus the losses), plus a quarter-amplitude
//!   multisine. The speeds then sweep from zero to large and back, so viscous friction
//!   (∝ speed) and Coulomb friction (∝ its sign) separate from each other and from inertia.
//!
//! The loop's torque limit and envelope apply on top, as for every controller
//! (`controller.kind = "excitation"`, [`ExciteSpec`]).

use std::f64::consts::PI;

use pendulab_protocol::excite::{ExciteSignal, ExciteSpec};

use crate::noise::Rng;
use crate::{Model, Vec4};

/// Which excitation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Schroeder-phased multisine.
    Multisine,
    /// Linear chirp over the run.
    Chirp,
    /// Energy swing with a multisine on top.
    Swing {
        /// Peak target energy as a fraction of the way from hanging to upright, in (0, 1).
        level: f64,
        /// Energy gain k_e (N·m·s/J, per rad/s).
        k_e: f64,
    },
}

/// An excitation signal, ready to evaluate.
#[derive(Debug, Clone, PartialEq)]
pub struct Excitation {
    shape: Shape,
    amplitude: f64,
    f_lo: f64,
    f_hi: f64,
    duration: f64,
    /// (frequency Hz, phase rad, amplitude N·m) of the multisine's harmonics.
    tones: Vec<(f64, f64, f64)>,
    /// Energies at hanging at rest and upright at rest (J).
    e_hang: f64,
    e_up: f64,
}

/// The multisine's period (s): its harmonics are multiples of 1/PERIOD.
const PERIOD: f64 = 10.0;

impl Excitation {
    /// An excitation of peak torque `amplitude` (N·m) over [f_lo, f_hi] (Hz) for a run of
    /// `duration` (s), Schroeder-phased; `model` gives a swing its energies.
    pub fn new(
        shape: Shape,
        amplitude: f64,
        f_lo: f64,
        f_hi: f64,
        duration: f64,
        model: &Model,
    ) -> Self {
        Self::with_phases(shape, amplitude, f_lo, f_hi, duration, None, model)
    }

    /// A controller's excitation: `spec` for a run of `duration` (s) on the design `model`.
    pub fn from_spec(spec: &ExciteSpec, duration: f64, model: &Model) -> Self {
        let shape = match spec.signal {
            ExciteSignal::Multisine => Shape::Multisine,
            ExciteSignal::Chirp => Shape::Chirp,
            ExciteSignal::Swing => Shape::Swing {
                level: spec.level,
                k_e: spec.k_e,
            },
        };
        Self::with_phases(
            shape,
            spec.amplitude_nm,
            spec.f_lo_hz,
            spec.f_hi_hz,
            duration,
            spec.seed,
            model,
        )
    }

    /// [`Excitation::new`] with the multisine's phases uniform in [0, 2π) from `seed`
    /// (`None`: Schroeder's).
    pub fn with_phases(
        shape: Shape,
        amplitude: f64,
        f_lo: f64,
        f_hi: f64,
        duration: f64,
        seed: Option<u64>,
        model: &Model,
    ) -> Self {
        let k_lo = (f_lo * PERIOD).ceil().max(1.0) as u32;
        let k_hi = ((f_hi * PERIOD).floor() as u32).max(k_lo);
        let count = f64::from(k_hi - k_lo + 1);
        let mut rng = seed.map(Rng::new);
        let mut tones: Vec<(f64, f64, f64)> = (k_lo..=k_hi)
            .map(|k| {
                let i = f64::from(k - k_lo + 1);
                let phase = match &mut rng {
                    Some(r) => r.uniform(0.0, 2.0 * PI),
                    None => -PI * i * (i - 1.0) / count,
                };
                (f64::from(k) / PERIOD, phase, 1.0)
            })
            .collect();
        // The peak over one period, on a grid fine for the top harmonic.
        let samples = (PERIOD * f_hi * 40.0).ceil() as u32;
        let peak = (0..samples)
            .map(|i| sum_tones(&tones, f64::from(i) * PERIOD / f64::from(samples)).abs())
            .fold(0.0f64, f64::max)
            .max(f64::MIN_POSITIVE);
        for t in &mut tones {
            t.2 = amplitude / peak;
        }
        let down = Vec4::new(-PI / 2.0, 0.0, -PI / 2.0, 0.0);
        let up = Vec4::new(PI / 2.0, 0.0, PI / 2.0, 0.0);
        Self {
            shape,
            amplitude,
            f_lo,
            f_hi,
            duration,
            tones,
            e_hang: model.energy(&down),
            e_up: model.energy(&up),
        }
    }

    /// The torque at time t (s) in state x (N·m), within ±amplitude.
    pub fn torque(&self, t: f64, x: &Vec4, model: &Model) -> f64 {
        let a = self.amplitude;
        let u = match self.shape {
            Shape::Multisine => sum_tones(&self.tones, t),
            Shape::Chirp => {
                let rate = (self.f_hi - self.f_lo) / self.duration.max(f64::MIN_POSITIVE);
                a * (2.0 * PI * (self.f_lo * t + 0.5 * rate * t * t)).sin()
            }
            Shape::Swing { level, k_e } => {
                // A triangle 0 → level → 0, twice over the run.
                let phase = (2.0 * t / self.duration.max(f64::MIN_POSITIVE)).fract();
                let tri = 1.0 - (2.0 * phase - 1.0).abs();
                let target = self.e_hang + level * tri * (self.e_up - self.e_hang);
                let pump = (k_e * (target - model.energy(x)) * x[1]).clamp(-0.75 * a, 0.75 * a);
                pump + 0.25 * sum_tones(&self.tones, t)
            }
        };
        u.clamp(-a, a)
    }
}

fn sum_tones(tones: &[(f64, f64, f64)], t: f64) -> f64 {
    tones
        .iter()
        .map(|(f, ph, a)| a * (2.0 * PI * f * t + ph).sin())
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrate::rk4_step;
    use pendulab_protocol::PendulumParams;

    fn run(shape: Shape, a: f64) -> (f64, f64, f64) {
        let m = Model::new(&PendulumParams::default());
        let e = Excitation::new(shape, a, 0.2, 4.0, 20.0, &m);
        let mut x = Vec4::new(-PI / 2.0, 0.0, -PI / 2.0, 0.0);
        let (mut umax, mut swing, mut wmax) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..20_000 {
            let u = e.torque(f64::from(k) * 1e-3, &x, &m);
            umax = umax.max(u.abs());
            x = rk4_step(&m, &x, u, 1e-3);
            swing = swing.max((x[0] + PI / 2.0).abs());
            wmax = wmax.max(x[1].abs());
        }
        (umax, swing, wmax)
    }

    #[test]
    fn each_shape_stays_within_its_amplitude_and_moves_the_pendulum() {
        for shape in [Shape::Multisine, Shape::Chirp] {
            let (umax, swing, _) = run(shape, 0.3);
            assert!(umax <= 0.3 + 1e-12 && umax > 0.25, "{shape:?} {umax}");
            assert!(swing > 0.05, "{shape:?} swings {swing}");
        }
        let (umax, swing, wmax) = run(
            Shape::Swing {
                level: 0.6,
                k_e: 2.0,
            },
            0.5,
        );
        assert!(umax <= 0.5 + 1e-12);
        // The swing goes wide (beyond a quarter turn) but stays below upright.
        assert!(swing > 1.0 && swing < PI, "{swing}");
        assert!(wmax > 3.0, "{wmax}");
    }

    #[test]
    fn a_seed_names_one_signal_and_another_seed_another_of_the_same_peak() {
        let m = Model::new(&PendulumParams::default());
        let spec = |seed| ExciteSpec {
            seed,
            amplitude_nm: 0.4,
            ..ExciteSpec::default()
        };
        let x = Vec4::new(-PI / 2.0, 0.0, -PI / 2.0, 0.0);
        let series = |e: &Excitation| -> Vec<f64> {
            (0..10_000)
                .map(|k| e.torque(f64::from(k) * 1e-3, &x, &m))
                .collect()
        };
        let a = series(&Excitation::from_spec(&spec(Some(7)), 20.0, &m));
        let b = series(&Excitation::from_spec(&spec(Some(7)), 20.0, &m));
        let c = series(&Excitation::from_spec(&spec(Some(8)), 20.0, &m));
        let schroeder = series(&Excitation::from_spec(&spec(None), 20.0, &m));
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, schroeder);
        for s in [&a, &c, &schroeder] {
            let peak = s.iter().fold(0.0f64, |m, u| m.max(u.abs()));
            // Scaled to its own peak over a period (sampled on a grid finer than 1 ms).
            assert!(peak <= 0.4 + 1e-12 && peak > 0.38, "{peak}");
        }
    }
}
