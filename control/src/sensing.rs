//! What the loop sees of a plant's measurement: a delay of whole periods, and Gaussian
//! noise on the speeds of the full state a true-state controller reads (`realaigym.md` §4;
//! RealAIGym's `Simulator.get_measurement`, delay then noise).

use std::collections::VecDeque;

use pendulab_protocol::SensorSpec;

use crate::noise::Rng;
use crate::plant::Measurement;
use crate::Vec4;

/// The measurement path's state between periods.
#[derive(Debug, Clone)]
pub struct Sensing {
    /// Periods of delay n.
    delay_steps: usize,
    /// The last n + 1 measurements, oldest first; allocated once (capacity n + 1), so a
    /// period never allocates.
    history: VecDeque<Measurement>,
    /// σ of the speed noise (rad/s); 0 draws nothing.
    velocity_noise_std: f64,
    /// The speed noise's stream of the run's seed ([`VELOCITY_STREAM`]).
    rng: Rng,
}

/// The speed noise's stream of the run's seed (the angle sensors have stream 0).
pub const VELOCITY_STREAM: u32 = 1;

impl Sensing {
    /// The configured delay and speed noise, seeded by the sensor's seed.
    pub fn new(spec: &SensorSpec) -> Self {
        let n = spec.delay_steps as usize;
        Self {
            delay_steps: n,
            history: VecDeque::with_capacity(if n == 0 { 0 } else { n + 1 }),
            velocity_noise_std: spec.velocity_noise_std_rad_s,
            rng: Rng::stream(spec.seed, VELOCITY_STREAM),
        }
    }

    /// The measurement the loop sees at step k, given the plant's `fresh` one: the one of
    /// step k − n, or the first while fewer than n have passed.
    #[inline]
    pub fn see(&mut self, fresh: Measurement) -> Measurement {
        if self.delay_steps == 0 {
            return fresh;
        }
        if self.history.len() > self.delay_steps {
            self.history.pop_front();
        }
        self.history.push_back(fresh);
        self.history.front().copied().unwrap_or(fresh)
    }

    /// The state a true-state controller reads from a measured true state `x`: noise of σ
    /// on the joint speeds q̇1 = ω1 and q̇2 = ω2 − ω1 (RealAIGym's coordinates, so ω2 carries
    /// both draws), the angles exact.
    #[inline]
    pub fn read_state(&mut self, x: Vec4) -> Vec4 {
        if self.velocity_noise_std == 0.0 {
            return x;
        }
        let n1 = self.velocity_noise_std * self.rng.gaussian();
        let n2 = self.velocity_noise_std * self.rng.gaussian();
        Vec4::new(x[0], x[1] + n1, x[2], x[3] + n1 + n2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(k: u32) -> Measurement {
        let v = f64::from(k);
        Measurement {
            y: [v, -v],
            x_true: Some([v, 0.0, -v, 0.0]),
        }
    }

    #[test]
    fn a_delay_of_n_shows_step_k_minus_n_and_the_first_before_that() {
        for n in [0, 1, 3, 20] {
            let mut s = Sensing::new(&SensorSpec {
                delay_steps: n,
                ..SensorSpec::default()
            });
            let capacity = s.history.capacity();
            for k in 0..60 {
                let seen = s.see(m(k));
                assert_eq!(seen, m(k.saturating_sub(n)), "n {n}, k {k}");
            }
            assert_eq!(s.history.capacity(), capacity, "no period allocates");
        }
    }

    #[test]
    fn speed_noise_is_on_the_joint_speeds_and_leaves_the_angles() {
        let sigma = 0.2;
        let mut s = Sensing::new(&SensorSpec {
            velocity_noise_std_rad_s: sigma,
            ..SensorSpec::default()
        });
        let x = Vec4::new(0.3, 1.0, 1.2, -0.5);
        let n = 50_000;
        let (mut q1, mut q2, mut cross) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let seen = s.read_state(x);
            assert_eq!((seen[0], seen[2]), (x[0], x[2]));
            let e1 = seen[1] - x[1];
            let e2 = (seen[3] - seen[1]) - (x[3] - x[1]);
            q1 += e1 * e1;
            q2 += e2 * e2;
            cross += e1 * e2;
        }
        let nf = f64::from(n);
        assert!(((q1 / nf).sqrt() / sigma - 1.0).abs() < 0.02);
        assert!(((q2 / nf).sqrt() / sigma - 1.0).abs() < 0.02);
        assert!((cross / nf).abs() < 4.0 * sigma * sigma / nf.sqrt());
        // Off: the state itself, no draw.
        let mut off = Sensing::new(&SensorSpec::default());
        assert_eq!(off.read_state(x), x);
    }
}
