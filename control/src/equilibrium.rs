//! Upright equilibria: θ2 = π/2, ω = 0, any θ1, held by u0(θ1).

use std::f64::consts::FRAC_PI_2;

use crate::{Model, Vec4};

/// The equilibrium state [θ1, 0, π/2, 0].
pub fn upright(theta1: f64) -> Vec4 {
    Vec4::new(theta1, 0.0, FRAC_PI_2, 0.0)
}

/// The torque that holds [θ1, 0, π/2, 0]: u0 = (m1/2 + m2) g l1 cos θ1, from N1 = 0
/// (eq. 3 with g restored); N2 = 0 holds by θ2 = π/2. In the general model the gravity
/// factor is (m1 r1 + m2 l1) g ([`Model::gravity_o`]); at rest neither friction nor the
/// rotors exert a torque, so the equilibria are the same.
pub fn u0(model: &Model, theta1: f64) -> f64 {
    model.gravity_o() * theta1.cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::PendulumParams;

    #[test]
    fn f_vanishes_at_every_upright_equilibrium() {
        let params = [
            PendulumParams::default(),
            PendulumParams {
                l1: 0.2,
                m2: 0.2,
                ..Default::default()
            },
            PendulumParams {
                i_o1: Some(0.02),
                i_g2: Some(0.001),
                d1: 0.3,
                ..Default::default()
            },
        ];
        for p in params {
            let m = Model::new(&p);
            for i in 0..100 {
                let th1 = -3.0 + 0.06 * i as f64;
                assert!(m.f(&upright(th1), u0(&m, th1)).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn table1_values() {
        let m = Model::new(&PendulumParams::default());
        // (0.15 + 0.5)·9.81·0.3·cos(π/4)
        let expected = 0.65 * 9.81 * 0.3 * std::f64::consts::FRAC_1_SQRT_2;
        assert!((u0(&m, std::f64::consts::FRAC_PI_4) - expected).abs() < 1e-14);
        assert!(u0(&m, FRAC_PI_2).abs() < 1e-15);
    }
}
