//! pendulab's general model against RealAIGym's plant, transcribed from its relative
//! coordinates (`realaigym.md` §1, "Model", DP `src/python/double_pendulum/model/plant.py`)
//! and mapped onto pendulab's absolute angles by §5.

use std::f64::consts::FRAC_PI_2;

use pendulab_protocol::PendulumParams;

use crate::integrate::rk4_step;
use crate::noise::Rng;
use crate::{Model, Vec4};

/// One of RealAIGym's identified model files (`realaigym.md` §1, the table under "Model").
#[derive(Debug, Clone, Copy)]
struct ModelFile {
    name: &'static str,
    m: [f64; 2],
    l: [f64; 2],
    r: [f64; 2],
    /// I1, I2 about each link's own joint.
    i: [f64; 2],
    ir: f64,
    gr: f64,
    b: [f64; 2],
    cf: [f64; 2],
}

const G: f64 = 9.81;

const DESIGN_A0_MODEL_2_0: ModelFile = ModelFile {
    name: "design_A.0/model_2.0",
    m: [0.55938, 0.60435],
    l: [0.3, 0.2],
    r: [0.3, 0.18378],
    i: [0.053471, 0.023924],
    ir: 7.66e-5,
    gr: 6.0,
    b: [0.001, 0.001],
    cf: [0.093, 0.078],
};

const DESIGN_C1_MODEL_1_0: ModelFile = ModelFile {
    name: "design_C.1/model_1.0",
    m: [0.52346, 0.62557],
    l: [0.2, 0.3],
    r: [0.2, 0.25569],
    i: [0.031887, 0.050870],
    ir: 6.29e-5,
    gr: 6.0,
    b: [0.001, 0.001],
    cf: [0.16, 0.12],
};

impl ModelFile {
    /// q̈ = M⁻¹ (G + B τ − C q̇ − F), transcribed term by term; `x` = [q1, q2, q̇1, q̇2]
    /// (RealAIGym's order), τ on both joints (the pendubot's B = diag(1, 0) is τ2 = 0).
    fn qdd(&self, x: [f64; 4], tau: [f64; 2]) -> [f64; 2] {
        let [m1, m2] = self.m;
        let [l1, _] = self.l;
        let [r1, r2] = self.r;
        let [i1, i2] = self.i;
        let (ir, gr) = (self.ir, self.gr);
        let [q1, q2, qd1, qd2] = x;
        let (s2, c2) = q2.sin_cos();
        let m11 = i1 + i2 + m2 * l1 * l1 + 2.0 * m2 * l1 * r2 * c2 + (gr * gr + 1.0) * ir;
        let m12 = i2 + m2 * l1 * r2 * c2 - gr * ir;
        let m22 = i2 + gr * gr * ir;
        let cqd = [
            -2.0 * m2 * l1 * r2 * s2 * qd2 * qd1 - m2 * l1 * r2 * s2 * qd2 * qd2,
            m2 * l1 * r2 * s2 * qd1 * qd1,
        ];
        let grav = [
            -m1 * G * r1 * q1.sin() - m2 * G * (l1 * q1.sin() + r2 * (q1 + q2).sin()),
            -m2 * G * r2 * (q1 + q2).sin(),
        ];
        let fric = [
            self.b[0] * qd1 + self.cf[0] * (100.0 * qd1).atan(),
            self.b[1] * qd2 + self.cf[1] * (100.0 * qd2).atan(),
        ];
        let rhs = [
            grav[0] + tau[0] - cqd[0] - fric[0],
            grav[1] + tau[1] - cqd[1] - fric[1],
        ];
        let det = m11 * m22 - m12 * m12;
        [
            (m22 * rhs[0] - m12 * rhs[1]) / det,
            (-m12 * rhs[0] + m11 * rhs[1]) / det,
        ]
    }

    /// One `runge_integrator` step (DP `simulation/simulation.py`), torque held.
    fn rk4(&self, x: [f64; 4], tau: [f64; 2], dt: f64) -> [f64; 4] {
        let rhs = |x: [f64; 4]| {
            let a = self.qdd(x, tau);
            [x[2], x[3], a[0], a[1]]
        };
        let add = |x: [f64; 4], k: [f64; 4], h: f64| std::array::from_fn(|i| x[i] + h * k[i]);
        let k1 = rhs(x);
        let k2 = rhs(add(x, k1, 0.5 * dt));
        let k3 = rhs(add(x, k2, 0.5 * dt));
        let k4 = rhs(add(x, k3, dt));
        std::array::from_fn(|i| x[i] + dt * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]) / 6.0)
    }

    /// pendulab's parameters for this file (`realaigym.md` §5, r1 and r2 now direct).
    fn params(&self) -> PendulumParams {
        PendulumParams {
            m1: self.m[0],
            m2: self.m[1],
            l1: self.l[0],
            l2: self.l[1],
            d1: self.b[0],
            d2: self.b[1],
            g: G,
            i_o1: Some(self.i[0]),
            i_g2: Some(self.i[1] - self.m[1] * self.r[1] * self.r[1]),
            r1: Some(self.r[0]),
            r2: Some(self.r[1]),
            cf1: self.cf[0],
            cf2: self.cf[1],
            cf_k: 100.0,
            ir: self.ir,
            gr: self.gr,
        }
    }
}

/// θ1 = q1 − π/2, θ2 = q1 + q2 − π/2, ω1 = q̇1, ω2 = q̇1 + q̇2 (`realaigym.md` §5).
fn to_pendulab(x: [f64; 4]) -> Vec4 {
    Vec4::new(x[0] - FRAC_PI_2, x[2], x[0] + x[1] - FRAC_PI_2, x[2] + x[3])
}

/// Random relative states: q1 anywhere on a turn and a half, q2 on a turn, speeds the
/// swing-ups reach (≤ 15 rad/s), a quarter of them slow enough for the friction's atan to
/// be in its steep part; torques within the 6 N·m limit.
fn samples(seed: u64, n: usize) -> Vec<([f64; 4], [f64; 2])> {
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|i| {
            let v = if i % 4 == 0 { 0.05 } else { 15.0 };
            let x = [
                rng.uniform(-std::f64::consts::PI, 2.0 * std::f64::consts::PI),
                rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
                rng.uniform(-v, v),
                rng.uniform(-v, v),
            ];
            (x, [rng.uniform(-6.0, 6.0), rng.uniform(-2.0, 2.0)])
        })
        .collect()
}

#[test]
fn the_general_model_is_realaigyms_plant_in_absolute_angles() {
    for file in [DESIGN_A0_MODEL_2_0, DESIGN_C1_MODEL_1_0] {
        let p = file.params();
        pendulab_protocol::Validate::validate(&p).expect("the model file is a valid rig");
        let model = Model::new(&p);
        let (mut max_acc, mut max_acc_joint_a, mut max_step) = (0.0_f64, 0.0_f64, 0.0_f64);
        for (x, [u, u2]) in samples(7, 20_000) {
            // Accelerations: α1 = q̈1, α2 = q̈1 + q̈2.
            let q = file.qdd(x, [u, 0.0]);
            let f = model.f(&to_pendulab(x), u);
            let err = (f[1] - q[0]).abs().max((f[3] - (q[0] + q[1])).abs());
            max_acc = max_acc.max(err);
            // A torque on the passive joint too (RealAIGym's B = I, a disturbance at A).
            let q = file.qdd(x, [u, u2]);
            let f = model.f_with_joint_a(&to_pendulab(x), u, u2);
            let err = (f[1] - q[0]).abs().max((f[3] - (q[0] + q[1])).abs());
            max_acc_joint_a = max_acc_joint_a.max(err);
            // One RK4 step at the boards' dt, mapped: the same state to rounding.
            let theirs = to_pendulab(file.rk4(x, [u, 0.0], 0.002));
            let ours = rk4_step(&model, &to_pendulab(x), u, 0.002);
            max_step = max_step.max((theirs - ours).amax());
        }
        eprintln!(
            "{}: max |Δα| {max_acc:.2e} rad/s², with a torque at A {max_acc_joint_a:.2e}, \
             one RK4 step (dt 0.002) max |Δx| {max_step:.2e}",
            file.name
        );
        assert!(max_acc < 1e-12, "{}: {max_acc:e}", file.name);
        assert!(
            max_acc_joint_a < 1e-12,
            "{}: {max_acc_joint_a:e}",
            file.name
        );
        assert!(max_step < 1e-13, "{}: {max_step:e}", file.name);
    }
}

#[test]
fn each_general_term_is_needed_for_the_match() {
    // The comparison above is not blind: leave out any one term on pendulab's side and
    // the accelerations part far beyond rounding.
    let file = DESIGN_C1_MODEL_1_0;
    let full = file.params();
    for (what, p) in [
        ("rotor inertia", PendulumParams { ir: 0.0, ..full }),
        ("gear ratio", PendulumParams { gr: 1.0, ..full }),
        ("Coulomb friction at O", PendulumParams { cf1: 0.0, ..full }),
        ("Coulomb friction at A", PendulumParams { cf2: 0.0, ..full }),
        (
            "link 1's centre of mass",
            PendulumParams { r1: None, ..full },
        ),
        (
            "link 2's centre of mass",
            PendulumParams { r2: None, ..full },
        ),
    ] {
        let model = Model::new(&p);
        let worst = samples(9, 2000)
            .into_iter()
            .map(|(x, [u, _])| {
                let q = file.qdd(x, [u, 0.0]);
                let f = model.f(&to_pendulab(x), u);
                (f[1] - q[0]).abs().max((f[3] - (q[0] + q[1])).abs())
            })
            .fold(0.0, f64::max);
        assert!(
            worst > 1e-3,
            "without {what} the model still matches: {worst:e}"
        );
    }
}
