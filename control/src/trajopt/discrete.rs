//! The discrete dynamics the plan is optimised and tracked on: one RK4 step of the model
//! with the torque held (`crate::integrate::rk4_step`, what a simulated plant integrates),
//! and its exact Jacobians.
//!
//! With k1 = f(x, u), k2 = f(x + h/2 k1, u), k3 = f(x + h/2 k2, u), k4 = f(x + h k3, u)
//! and x⁺ = x + h/6 (k1 + 2k2 + 2k3 + k4), the chain rule gives, with (Fᵢ, Gᵢ) the
//! continuous Jacobians at stage i,
//!
//! ```text
//! dk1 = F1 dx + G1 du
//! dk2 = F2 (dx + h/2 dk1) + G2 du
//! dk3 = F3 (dx + h/2 dk2) + G3 du
//! dk4 = F4 (dx + h dk3) + G4 du
//! A = ∂x⁺/∂x = I + h/6 (Dk1 + 2Dk2 + 2Dk3 + Dk4),  B = ∂x⁺/∂u likewise.
//! ```

use crate::integrate::rk4_step;
use crate::{Mat4, Model, Vec4};

/// x_{k+1} = RK4(x_k, u_k) over `h` seconds.
#[inline]
pub fn step(model: &Model, x: &Vec4, u: f64, h: f64) -> Vec4 {
    rk4_step(model, x, u, h)
}

/// (x⁺, A, B): the step and its Jacobians at (x, u).
pub fn step_with_jacobians(model: &Model, x: &Vec4, u: f64, h: f64) -> (Vec4, Mat4, Vec4) {
    let stage = |x: &Vec4| {
        let (f, g) = model.jacobians(x, u);
        (model.f(x, u), f, g)
    };
    let (k1, f1, g1) = stage(x);
    let x2 = x + k1 * (0.5 * h);
    let (k2, f2, g2) = stage(&x2);
    let x3 = x + k2 * (0.5 * h);
    let (k3, f3, g3) = stage(&x3);
    let x4 = x + k3 * h;
    let (k4, f4, g4) = stage(&x4);
    let i4 = Mat4::identity();
    let dk1x = f1;
    let dk1u = g1;
    let dk2x = f2 * (i4 + dk1x * (0.5 * h));
    let dk2u = f2 * dk1u * (0.5 * h) + g2;
    let dk3x = f3 * (i4 + dk2x * (0.5 * h));
    let dk3u = f3 * dk2u * (0.5 * h) + g3;
    let dk4x = f4 * (i4 + dk3x * h);
    let dk4u = f4 * dk3u * h + g4;
    let a = i4 + (dk1x + dk2x * 2.0 + dk3x * 2.0 + dk4x) * (h / 6.0);
    let b = (dk1u + dk2u * 2.0 + dk3u * 2.0 + dk4u) * (h / 6.0);
    let next = x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    (next, a, b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::PendulumParams;

    #[test]
    fn jacobians_match_central_differences_and_the_step_is_the_plants() {
        let p = PendulumParams {
            cf1: 0.05,
            r2: Some(0.11),
            ..PendulumParams::default()
        };
        let model = Model::new(&p);
        let h = 0.002;
        let x = Vec4::new(0.3, -1.2, 2.1, 3.4);
        let u = 0.7;
        let (next, a, b) = step_with_jacobians(&model, &x, u, h);
        assert_eq!(next, rk4_step(&model, &x, u, h));
        let eps = 1e-6;
        for j in 0..4 {
            let mut dx = Vec4::zeros();
            dx[j] = eps;
            let col = (step(&model, &(x + dx), u, h) - step(&model, &(x - dx), u, h)) / (2.0 * eps);
            for i in 0..4 {
                assert!((col[i] - a[(i, j)]).abs() < 1e-7, "A[{i},{j}]");
            }
        }
        let col = (step(&model, &x, u + eps, h) - step(&model, &x, u - eps, h)) / (2.0 * eps);
        for i in 0..4 {
            assert!((col[i] - b[i]).abs() < 1e-9, "B[{i}]");
        }
    }
}
