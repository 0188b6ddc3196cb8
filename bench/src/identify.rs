//! `core`'s identification figure: the least-squares fit of a 20 s run at 1 kHz (the
//! whole `identify` call: differentiation, a delay scan over 0–10 ms, the weighted fit
//! with its excitation rule), beside the RK4 simulation of the same run timed in the same
//! process. Goal: `identify_20s_ms` < 1000 on one core.

use std::f64::consts::PI;
use std::hint::black_box;
use std::time::Instant;

use pendulab_control::identify::excite::{Excitation, Shape};
use pendulab_control::identify::{identify, Trajectory};
use pendulab_control::integrate::rk4_step;
use pendulab_control::noise::Rng;
use pendulab_control::{Model, Vec4};
use pendulab_protocol::identify::IdentifyOptions;
use pendulab_protocol::PendulumParams;

use crate::report::Runs;

/// A 20 s swing excitation of a plant with friction and rotors, 1 kHz, noisy angles.
fn record() -> [Vec<f64>; 4] {
    let p = PendulumParams {
        cf1: 0.1,
        cf2: 0.08,
        ir: 5e-5,
        gr: 6.0,
        ..PendulumParams::default()
    };
    let m = Model::new(&p);
    let e = Excitation::new(
        Shape::Swing {
            level: 0.9,
            k_e: 2.0,
        },
        2.0,
        0.2,
        6.0,
        20.0,
        &m,
    );
    let mut rng = Rng::new(1);
    let mut x = Vec4::new(-PI / 2.0, 0.0, -PI / 2.0, 0.0);
    let mut out: [Vec<f64>; 4] = Default::default();
    for k in 0..20_000 {
        let t = k as f64 * 1e-3;
        let u = e.torque(t, &x, &m);
        out[0].push(t);
        out[1].push(x[0] + 4.4e-4 * rng.gaussian());
        out[2].push(x[2] + 4.4e-4 * rng.gaussian());
        out[3].push(u);
        x = rk4_step(&m, &x, u, 1e-3);
    }
    out
}

/// One run: milliseconds per fit and per simulation of the run, and their ratio.
pub fn run_once(runs: &mut Runs) {
    let [t, th1, th2, u] = record();
    let traj = Trajectory {
        t: &t,
        theta1: &th1,
        theta2: &th2,
        u1: &u,
        u2: None,
    };
    let prior = PendulumParams {
        gr: 6.0,
        ..PendulumParams::default()
    };
    let start = Instant::now();
    let fit = identify(&traj, &prior, &IdentifyOptions::default(), &mut |_| true);
    let fit_ms = start.elapsed().as_secs_f64() * 1e3;
    black_box(&fit);
    let start = Instant::now();
    black_box(record());
    let sim_ms = start.elapsed().as_secs_f64() * 1e3;
    runs.push("identify_20s_ms", "ms", fit_ms);
    runs.push("simulate_20s_ms", "ms", sim_ms);
    runs.push("identify_over_simulate", "×", fit_ms / sim_ms.max(1e-9));
    runs.push(
        "identify_ok",
        "bool",
        if fit.is_ok() && fit_ms < 1000.0 {
            1.0
        } else {
            0.0
        },
    );
}
