//! The extended Kalman filter of the LQG design (paper eqs. 31–44, Fig. 4).
//!
//! Prediction with the Euler-discretized model (eq. 31), x⁻ = x̂ + Ts f(x̂, u), and its
//! Jacobian Φk = I + Ts ∂f/∂x at (x̂_{k−1}, u_{k−1}) (eq. 37); W = V = I (eqs. 38, 40) and
//! H of eq. (19) (eq. 39). The covariance update uses the Joseph form, which keeps P
//! symmetric and positive definite in floating point.

use pendulab_protocol::EkfSpec;

mod structured;

use crate::lqr::{dare_sda, RiccatiError};
use crate::{h_matrix, mat2_from_rows, mat4_from_rows, Mat2, Mat4, Mat42, Model, Vec2, Vec4};

/// The filter's state: the estimate, its covariance and the noise model.
#[derive(Debug, Clone)]
pub struct Ekf {
    /// Current estimate x̂_k.
    pub x: Vec4,
    /// Current estimate covariance P_k.
    pub p: Mat4,
    /// Process noise covariance Q (eq. 35).
    q: Mat4,
    /// Measurement noise covariance R (eq. 36).
    r: Mat2,
    /// Sampling period (s).
    ts: f64,
    /// Whether a prediction precedes the next correction (false before the first sample).
    started: bool,
}

impl Ekf {
    /// A filter starting at `x0` with the tuning of `spec`.
    pub fn new(x0: Vec4, spec: &EkfSpec, ts: f64) -> Self {
        Self {
            x: x0,
            p: mat4_from_rows(&spec.p0),
            q: mat4_from_rows(&spec.q),
            r: mat2_from_rows(&spec.r),
            ts,
            started: false,
        }
    }

    /// Prediction (eqs. 31, 37): x⁻ = x̂ + Ts f(x̂, u), P⁻ = Φk P Φkᵀ + Q.
    #[inline]
    pub fn predict(&mut self, model: &Model, u_prev: f64) {
        let (fx, _, f) = model.jacobians_and_f(&self.x, u_prev);
        let phi = Mat4::identity() + fx * self.ts;
        self.x += f * self.ts;
        self.p = structured::phi_p_phi_t(&phi, &self.p) + self.q;
    }

    /// Correction with the measured angles y (eqs. 33, 39): gain, innovation, Joseph update.
    #[inline]
    pub fn correct(&mut self, y: &Vec2) {
        // H selects θ1 and θ2 (eq. 19), so HPHᵀ, PHᵀ, Hx and LH are entries of P, x and L.
        let s = structured::h_p_ht(&self.p) + self.r;
        // S is 2×2 and positive definite (R is); invert it in closed form.
        let det = s[(0, 0)] * s[(1, 1)] - s[(0, 1)] * s[(1, 0)];
        let s_inv = Mat2::new(s[(1, 1)], -s[(0, 1)], -s[(1, 0)], s[(0, 0)]) / det;
        let l: Mat42 = structured::p_ht(&self.p) * s_inv;
        let innovation = y - Vec2::new(self.x[0], self.x[2]);
        self.x += l * innovation;
        let i_lh = Mat4::identity() - structured::l_h(&l);
        let p = structured::joseph(&i_lh, &self.p) + l * self.r * l.transpose();
        self.p = (p + p.transpose()) * 0.5;
    }

    /// One filter period: predict from (x̂_{k−1}, u_{k−1}) unless this is the first sample,
    /// then correct with y_k. Returns x̂_k.
    #[inline]
    pub fn step(&mut self, model: &Model, u_prev: f64, y: &Vec2) -> Vec4 {
        if self.started {
            self.predict(model, u_prev);
        }
        self.started = true;
        self.correct(y);
        self.x
    }
}

/// The steady-state correction gain L = P⁻Hᵀ(HP⁻Hᵀ + R)⁻¹ for the Euler model Φe.
///
/// P⁻ solves the filter's Riccati equation P⁻ = Φe(P⁻ − P⁻Hᵀ(HP⁻Hᵀ + R)⁻¹HP⁻)Φeᵀ + Q,
/// the dual of the control DARE with (Φeᵀ, Hᵀ).
pub fn steady_state_gain(phi_e: &Mat4, q: &Mat4, r: &Mat2) -> Result<(Mat42, Mat4), RiccatiError> {
    let h = h_matrix();
    let r_inv = r
        .try_inverse()
        .ok_or(RiccatiError::Breakdown("R singular"))?;
    let g = h.transpose() * r_inv * h;
    let (p_prior, _) = dare_sda(&phi_e.transpose(), &g, q)?;
    let s = h * p_prior * h.transpose() + r;
    let s_inv = s
        .try_inverse()
        .ok_or(RiccatiError::Breakdown("HPHᵀ + R singular"))?;
    Ok((p_prior * h.transpose() * s_inv, p_prior))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::equilibrium::{u0, upright};
    use crate::linear::linearize;
    use crate::noise::Rng;
    use pendulab_protocol::PendulumParams;
    use std::f64::consts::FRAC_PI_4;

    #[test]
    fn recursion_converges_to_the_steady_state_gain_on_the_linear_model() {
        // At an equilibrium the EKF's Φk is constant, so its P must converge to the DARE's.
        let m = Model::new(&PendulumParams::default());
        let lin = linearize(&m, FRAC_PI_4, 1e-3).unwrap();
        let spec = EkfSpec::default();
        let phi_e = Mat4::identity() + lin.f * 1e-3;
        let (l_ss, p_prior) =
            steady_state_gain(&phi_e, &mat4_from_rows(&spec.q), &mat2_from_rows(&spec.r)).unwrap();
        let mut ekf = Ekf::new(lin.x0, &spec, 1e-3);
        let y = Vec2::new(lin.x0[0], lin.x0[2]);
        // The paper's Q makes the speed covariance converge slowly (~40 s of samples).
        for _ in 0..60_000 {
            ekf.step(&m, lin.u0, &y);
        }
        // After a correction P = (I − LH)P⁻; compare the a-priori covariance via one predict.
        ekf.predict(&m, lin.u0);
        assert!(
            (ekf.p - p_prior).norm() < 1e-8 * p_prior.norm(),
            "{:e}",
            (ekf.p - p_prior).norm()
        );
        let h = h_matrix();
        let s = h * ekf.p * h.transpose() + mat2_from_rows(&spec.r);
        let l = ekf.p * h.transpose() * s.try_inverse().unwrap();
        assert!((l - l_ss).norm() < 1e-8);
    }

    #[test]
    fn estimates_the_unmeasured_speeds_of_a_swinging_pendulum() {
        // A free, hanging double pendulum swings; the EKF sees only noisy angles.
        let params = PendulumParams::default();
        let m = Model::new(&params);
        let ts = 1e-3;
        let sigma = std::f64::consts::PI / 1620.0;
        let spec = EkfSpec {
            q: [
                [1e-8, 0.0, 0.0, 0.0],
                [0.0, 1e-4, 0.0, 0.0],
                [0.0, 0.0, 1e-8, 0.0],
                [0.0, 0.0, 0.0, 1e-4],
            ],
            r: [[sigma * sigma, 0.0], [0.0, sigma * sigma]],
            ..EkfSpec::default()
        };
        let mut x = Vec4::new(-1.2, 0.0, -1.9, 0.0);
        let mut ekf = Ekf::new(x + Vec4::new(0.01, 0.5, -0.01, -0.5), &spec, ts);
        let mut rng = Rng::new(5);
        let (mut err2, mut n) = (0.0, 0);
        for k in 0..5000 {
            let y = Vec2::new(x[0] + sigma * rng.gaussian(), x[2] + sigma * rng.gaussian());
            let est = ekf.step(&m, 0.0, &y);
            if k >= 2000 {
                err2 += (est[1] - x[1]).powi(2) + (est[3] - x[3]).powi(2);
                n += 2;
            }
            x = crate::integrate::advance(&m, &x, 0.0, ts, 1);
        }
        let rms = (err2 / n as f64).sqrt();
        assert!(rms < 0.05, "speed RMS error {rms} rad/s");
        // And P stays symmetric positive definite.
        assert!(ekf.p.symmetric_eigenvalues().min() > 0.0);
    }

    #[test]
    fn on_the_general_model_it_tracks_a_plant_with_friction_rotors_and_moved_centres() {
        // The same swing as above on a rig with Coulomb friction, rotor inertia and its
        // centres of mass off the middle: the filter designed on that model tracks the
        // speeds; the same filter on the ideal rods does not.
        let truth = PendulumParams {
            r1: Some(0.2),
            r2: Some(0.1),
            cf1: 0.05,
            cf2: 0.03,
            ir: 5e-5,
            gr: 6.0,
            ..PendulumParams::default()
        };
        let ideal = PendulumParams {
            r1: None,
            r2: None,
            cf1: 0.0,
            cf2: 0.0,
            ir: 0.0,
            ..truth
        };
        let plant = Model::new(&truth);
        let ts = 1e-3;
        let sigma = std::f64::consts::PI / 1620.0;
        let spec = EkfSpec {
            q: [
                [1e-8, 0.0, 0.0, 0.0],
                [0.0, 1e-4, 0.0, 0.0],
                [0.0, 0.0, 1e-8, 0.0],
                [0.0, 0.0, 0.0, 1e-4],
            ],
            r: [[sigma * sigma, 0.0], [0.0, sigma * sigma]],
            ..EkfSpec::default()
        };
        let rms = |design: &Model| {
            let mut x = Vec4::new(-1.2, 0.0, -1.9, 0.0);
            let mut ekf = Ekf::new(x, &spec, ts);
            let mut rng = Rng::new(5);
            let (mut err2, mut n) = (0.0, 0);
            for k in 0..5000 {
                let y = Vec2::new(x[0] + sigma * rng.gaussian(), x[2] + sigma * rng.gaussian());
                let est = ekf.step(design, 0.0, &y);
                if k >= 2000 {
                    err2 += (est[1] - x[1]).powi(2) + (est[3] - x[3]).powi(2);
                    n += 2;
                }
                x = crate::integrate::advance(&plant, &x, 0.0, ts, 1);
            }
            (err2 / f64::from(n)).sqrt()
        };
        let (general, rods) = (rms(&plant), rms(&Model::new(&ideal)));
        eprintln!("speed RMS error: general {general:.2e}, ideal rods {rods:.2e} rad/s");
        assert!(general < 0.05, "speed RMS error {general} rad/s");
        assert!(
            rods > 3.0 * general,
            "ideal rods {rods} vs general {general}"
        );
    }

    #[test]
    fn paper_tuning_tracks_the_equilibrium() {
        let m = Model::new(&PendulumParams::default());
        let x0 = upright(1.0);
        let mut ekf = Ekf::new(
            x0 + Vec4::new(0.02, 0.0, -0.02, 0.0),
            &EkfSpec::default(),
            1e-3,
        );
        for _ in 0..500 {
            ekf.step(&m, u0(&m, 1.0), &Vec2::new(x0[0], x0[2]));
        }
        assert!((ekf.x - x0).norm() < 1e-5, "{:?}", ekf.x - x0);
    }
}
