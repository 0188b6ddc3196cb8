//! Fixed-step fourth-order Runge–Kutta (paper §2, Press et al.).

use crate::{Model, Vec4};

/// One classical RK4 step of length `h` of ẋ = f(x).
#[inline]
fn rk4_by(f: impl Fn(&Vec4) -> Vec4, x: &Vec4, h: f64) -> Vec4 {
    let k1 = f(x);
    let k2 = f(&(x + k1 * (0.5 * h)));
    let k3 = f(&(x + k2 * (0.5 * h)));
    let k4 = f(&(x + k3 * h));
    x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

/// One classical RK4 step of length `h` with the torque `u` held constant.
#[inline]
pub fn rk4_step(model: &Model, x: &Vec4, u: f64, h: f64) -> Vec4 {
    rk4_by(|x| model.f(x, u), x, h)
}

/// Advances over one control period `ts` in `substeps` equal RK4 steps (zero-order-held u).
#[inline]
pub fn advance(model: &Model, x: &Vec4, u: f64, ts: f64, substeps: u32) -> Vec4 {
    let n = substeps.max(1);
    let h = ts / f64::from(n);
    let mut x = *x;
    for _ in 0..n {
        x = rk4_step(model, &x, u, h);
    }
    x
}

/// [`advance`] with a torque `u2` at joint A besides `u` at O, both held
/// ([`Model::f_with_joint_a`]): a disturbance on the passive joint.
#[inline]
pub fn advance_with_joint_a(
    model: &Model,
    x: &Vec4,
    u: f64,
    u2: f64,
    ts: f64,
    substeps: u32,
) -> Vec4 {
    let n = substeps.max(1);
    let h = ts / f64::from(n);
    let mut x = *x;
    for _ in 0..n {
        x = rk4_by(|x| model.f_with_joint_a(x, u, u2), &x, h);
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::PendulumParams;

    fn swing(h: f64, t_end: f64) -> Vec4 {
        let m = Model::new(&PendulumParams {
            d1: 0.0,
            d2: 0.0,
            ..Default::default()
        });
        let mut x = Vec4::new(-1.0, 0.0, -0.5, 0.0);
        let n = (t_end / h).round() as usize;
        for _ in 0..n {
            x = rk4_step(&m, &x, 0.0, h);
        }
        x
    }

    #[test]
    fn error_shrinks_as_h_to_the_fourth() {
        // Compare against a fine reference; halving h must cut the error ~16×.
        let reference = swing(1.25e-5, 1.0);
        let e1 = (swing(4e-3, 1.0) - reference).norm();
        let e2 = (swing(2e-3, 1.0) - reference).norm();
        let ratio = e1 / e2;
        assert!(
            (12.0..20.0).contains(&ratio),
            "ratio {ratio} (e1 {e1}, e2 {e2})"
        );
    }

    #[test]
    fn undamped_energy_drift_is_tiny_and_damped_energy_decreases() {
        let m = Model::new(&PendulumParams {
            d1: 0.0,
            d2: 0.0,
            ..Default::default()
        });
        let mut x = Vec4::new(0.3, 0.0, 2.0, 0.0);
        let e0 = m.energy(&x);
        for _ in 0..10_000 {
            x = advance(&m, &x, 0.0, 1e-3, 1);
        }
        assert!(
            (m.energy(&x) - e0).abs() < 1e-6 * e0.abs().max(1.0),
            "drift {}",
            m.energy(&x) - e0
        );

        let damped = Model::new(&PendulumParams::default());
        let mut x = Vec4::new(0.3, 0.0, 2.0, 0.0);
        let mut e_prev = damped.energy(&x);
        for _ in 0..200 {
            x = advance(&damped, &x, 0.0, 1e-2, 10);
            let e = damped.energy(&x);
            assert!(e <= e_prev + 1e-9, "energy rose: {e_prev} -> {e}");
            e_prev = e;
        }
    }

    #[test]
    fn substeps_converge_to_the_same_trajectory() {
        let m = Model::new(&PendulumParams::default());
        let x0 = Vec4::new(0.7, 0.5, 1.4, -0.2);
        let a = advance(&m, &x0, 0.3, 1e-3, 1);
        let b = advance(&m, &x0, 0.3, 1e-3, 8);
        // RK4's local error at h = 1 ms is ~1e-11 here; 8 sub-steps shrink it by 8⁴.
        assert!((a - b).norm() < 1e-9, "{:e}", (a - b).norm());
    }
}
