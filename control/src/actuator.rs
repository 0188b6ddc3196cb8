//! The motor between the control law and the plant: a first-order response to the command
//! and Gaussian torque noise, before the loop's torque limit (`realaigym.md` §4; RealAIGym's
//! `Simulator.get_real_applied_u`, in the same order).

use pendulab_protocol::ActuatorSpec;

use crate::noise::Rng;

/// A motor's state between periods.
#[derive(Debug, Clone)]
pub struct Motor {
    /// k of u = u_prev + k (u_cmd − u_prev); 1 is an ideal motor.
    response: f64,
    /// σ of the torque noise (N·m); 0 draws nothing.
    noise_std_nm: f64,
    /// The noise stream: stream 2 of the run's sensor seed ([`Rng::stream`]).
    rng: Rng,
    /// The torque applied the period before (after the limit), where the response starts.
    applied_prev: f64,
}

/// The motor noise's stream of the run's seed (the angle sensors have stream 0, the speed
/// noise stream 1).
pub const MOTOR_STREAM: u32 = 2;

impl Motor {
    /// A motor at rest (no torque applied yet), its noise seeded by `seed`.
    pub fn new(spec: &ActuatorSpec, seed: u64) -> Self {
        Self {
            response: spec.response,
            noise_std_nm: spec.noise_std_nm,
            rng: Rng::stream(seed, MOTOR_STREAM),
            applied_prev: 0.0,
        }
    }

    /// No response and no noise: the command is the torque, bit for bit.
    #[inline]
    pub fn is_ideal(&self) -> bool {
        self.response == 1.0 && self.noise_std_nm == 0.0
    }

    /// The torque the motor produces for the command `u_cmd`, before the torque limit
    /// (N·m): u_prev + k (u_cmd − u_prev), plus σ·N(0, 1).
    #[inline]
    pub fn drive(&mut self, u_cmd: f64) -> f64 {
        let mut u = u_cmd;
        if self.response != 1.0 {
            u = self.applied_prev + self.response * (u_cmd - self.applied_prev);
        }
        if self.noise_std_nm != 0.0 {
            u += self.noise_std_nm * self.rng.gaussian();
        }
        u
    }

    /// Records the torque that was applied (limited, or zero on a fault): the next
    /// period's response starts from it.
    #[inline]
    pub fn applied(&mut self, u: f64) {
        self.applied_prev = u;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_response_is_a_first_order_lag_toward_the_command() {
        // u_k = 1 − (1 − k)^{k+1} for a unit step from rest.
        for k in [0.1, 0.5, 1.0, 1.5, 2.0] {
            let mut m = Motor::new(
                &ActuatorSpec {
                    response: k,
                    noise_std_nm: 0.0,
                },
                1,
            );
            for step in 0..30 {
                let u = m.drive(1.0);
                let expected = 1.0 - (1.0 - k).powi(step + 1);
                assert!((u - expected).abs() < 1e-14, "k {k}, step {step}: {u}");
                m.applied(u);
            }
        }
        // k = 2 overshoots to 2 and back to 0, period after period.
        let mut m = Motor::new(
            &ActuatorSpec {
                response: 2.0,
                noise_std_nm: 0.0,
            },
            1,
        );
        let us: Vec<f64> = (0..4)
            .map(|_| {
                let u = m.drive(1.0);
                m.applied(u);
                u
            })
            .collect();
        assert_eq!(us, [2.0, 0.0, 2.0, 0.0]);
    }

    #[test]
    fn the_noise_has_the_configured_sigma_and_its_seed() {
        let spec = ActuatorSpec {
            response: 1.0,
            noise_std_nm: 0.3,
        };
        let mut a = Motor::new(&spec, 4);
        let mut b = Motor::new(&spec, 4);
        let mut c = Motor::new(&spec, 5);
        let n = 50_000;
        let (mut sum, mut sum2, mut differs) = (0.0, 0.0, false);
        for _ in 0..n {
            let u = a.drive(0.7);
            assert_eq!(
                u.to_bits(),
                b.drive(0.7).to_bits(),
                "same seed, same torque"
            );
            differs |= u != c.drive(0.7);
            let e = u - 0.7;
            sum += e;
            sum2 += e * e;
        }
        let nf = f64::from(n);
        assert!(differs);
        assert!((sum / nf).abs() < 4.0 * 0.3 / nf.sqrt());
        assert!(((sum2 / nf).sqrt() / 0.3 - 1.0).abs() < 0.02);
        // The stream is the seed's own, not the angle sensors' (stream 0).
        let mut sensors = Rng::new(4);
        let mut m = Motor::new(&spec, 4);
        assert_ne!(m.drive(0.0), 0.3 * sensors.gaussian());
    }
}
