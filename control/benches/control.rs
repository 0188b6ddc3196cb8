//! Micro-benchmarks of the mathematics: `cargo bench -p pendulab-control`.
//!
//! Goals: ≥ 1 M closed-loop LQG steps per second per core, a DARE solve well
//! under 50 µs, a whole RealAIGym robustness board (the trajectory optimisation and 722
//! runs of 10 s at 500 Hz) under 30 s on two threads (the median is what counts).

// A benchmark that cannot build its fixture should stop loudly.
#![allow(clippy::expect_used, missing_docs)]

use std::f64::consts::FRAC_PI_4;

use divan::{black_box, Bencher};
use pendulab_control::closed_loop::{simulate, LoopCore};
use pendulab_control::ekf::Ekf;
use pendulab_control::integrate::rk4_step;
use pendulab_control::linear::linearize;
use pendulab_control::lqr::{lqr, q1_from_rho};
use pendulab_control::plant::SimPlant;
use pendulab_control::{Model, Vec2, Vec4};
use pendulab_protocol::{presets, EkfSpec};

fn main() {
    divan::main();
}

/// One closed-loop LQG period: measure (noise), EKF, schedule, control law, RK4 plant.
#[divan::bench]
fn closed_loop_lqg_step(b: Bencher) {
    let cfg = presets::table1();
    let mut core = LoopCore::new(&cfg).expect("table1 designs");
    let mut plant = SimPlant::new(&cfg);
    b.bench_local(|| black_box(core.step(black_box(&mut plant)).expect("sim plant")));
}

/// The state derivative f(x, u) (eqs. 1–5) on a spread of states.
#[divan::bench]
fn model_f(b: Bencher) {
    let m = Model::new(&presets::table1().params);
    let xs = states();
    b.bench_local(|| {
        for x in &xs {
            black_box(m.f(black_box(x), black_box(0.4)));
        }
    });
}

/// The analytic Jacobians (∂f/∂x, ∂f/∂u) on the same states.
#[divan::bench]
fn model_jacobians(b: Bencher) {
    let m = Model::new(&presets::table1().params);
    let xs = states();
    b.bench_local(|| {
        for x in &xs {
            black_box(m.jacobians(black_box(x), black_box(0.4)));
        }
    });
}

/// One RK4 period of the plant (four evaluations of f).
#[divan::bench]
fn rk4_period(b: Bencher) {
    let m = Model::new(&presets::table1().params);
    let xs = states();
    b.bench_local(|| {
        for x in &xs {
            black_box(rk4_step(&m, black_box(x), black_box(0.4), 1e-3));
        }
    });
}

/// 64 states spread over the angles and speeds a run visits (the per-state time is the
/// bench's time / 64).
fn states() -> Vec<Vec4> {
    (0..64)
        .map(|i| {
            let a = f64::from(i) * 0.1;
            Vec4::new(
                a.sin() * 3.0,
                a.cos() * 4.0,
                (1.3 * a).cos() * 3.0,
                (0.7 * a).sin() * 5.0,
            )
        })
        .collect()
}

/// The EKF alone (predict + correct).
#[divan::bench]
fn ekf_step(b: Bencher) {
    let m = Model::new(&presets::table1().params);
    let lin = linearize(&m, FRAC_PI_4, 1e-3).expect("linearizes");
    let mut ekf = Ekf::new(lin.x0, &EkfSpec::default(), 1e-3);
    let y = Vec2::new(lin.x0[0], lin.x0[2]);
    b.bench_local(|| black_box(ekf.step(&m, black_box(lin.u0), black_box(&y))));
}

/// One discrete Riccati solve (eqs. 27–29) for the Table 1 model at θ1 = π/4.
#[divan::bench]
fn dare_solve(b: Bencher) {
    let m = Model::new(&presets::table1().params);
    let lin = linearize(&m, FRAC_PI_4, 1e-3).expect("linearizes");
    let q1 = q1_from_rho(1.0);
    b.bench(|| black_box(lqr(black_box(&lin.phi), black_box(&lin.gamma), &q1, 10.0)));
}

/// Linearization + zero-order hold at one point.
#[divan::bench]
fn linearize_zoh(b: Bencher) {
    let m = Model::new(&presets::table1().params);
    b.bench(|| black_box(linearize(&m, black_box(FRAC_PI_4), 1e-3)));
}

/// The whole Table 1 maneuver: 25 s, 25 000 LQG periods, schedule design included.
#[divan::bench(sample_count = 20)]
fn table1_maneuver(b: Bencher) {
    let cfg = presets::table1();
    b.bench(|| black_box(simulate(black_box(&cfg), |_| {})));
}

/// One design-study point: the Table 1 run with its metrics (work, controllability).
#[divan::bench(sample_count = 20)]
fn study_point_table1(b: Bencher) {
    let cfg = presets::table1();
    b.bench(|| black_box(pendulab_control::study::evaluate(black_box(&cfg), None)));
}

/// One study point with the torque-limit bisection (0.01–5 N·m to 1e-3 N·m, ~13 runs).
#[divan::bench(sample_count = 5)]
fn study_point_table1_bisect(b: Bencher) {
    let cfg = presets::table1();
    let bisect = pendulab_protocol::study::BisectSpec::default();
    b.bench(|| {
        black_box(pendulab_control::study::evaluate(
            black_box(&cfg),
            Some(&bisect),
        ))
    });
}

/// One swing-up control period (mode switch, energy law or LQR, saturation).
#[divan::bench]
fn swing_up_period(b: Bencher) {
    let p = presets::table1().params;
    let spec = pendulab_protocol::swing_up::SwingUpSpec::default();
    let mut c = pendulab_control::swing_up::SwingUp::new(&p, &spec, 1e-3).expect("designs");
    let x =
        pendulab_control::swing_up::hanging() + pendulab_control::Vec4::new(0.3, 1.0, 0.2, -2.0);
    b.bench_local(|| black_box(c.control(black_box(&x))));
}

/// robust-v2 as `pendulab benchmark realaigym` runs it on two cores: the iLQR plan (not
/// cached: optimised every iteration), then the 722 runs split over two threads, then
/// the table.
#[divan::bench(sample_count = 5)]
fn robust_v2_board_two_threads(b: Bencher) {
    use pendulab_control::benchmark::board::{Board, BoardName};
    use pendulab_control::benchmark::runner::{trajectory_swing_up_for, BoardRunner};
    use pendulab_control::trajopt::Plan;
    use pendulab_protocol::ControllerSpec;
    let board = Board::new(BoardName::RobustV2);
    let spec = trajectory_swing_up_for(board.name);
    b.bench_local(|| {
        let plan = Plan::design(&board.plant.to_pendulum(), &spec, board.dt_s).expect("plan");
        let runner = BoardRunner::new(board, &ControllerSpec::TrajectorySwingUp(spec.clone()))
            .expect("design");
        let runs = runner.runs();
        let (a, c) = runs.split_at(runs.len() / 2);
        let results: Vec<_> = std::thread::scope(|s| {
            let h = s.spawn(|| a.iter().map(|r| runner.run(r)).collect::<Vec<_>>());
            let mut second: Vec<_> = c.iter().map(|r| runner.run(r)).collect();
            let mut first = h.join().expect("worker");
            first.append(&mut second);
            first
        });
        black_box((
            plan.costs.len(),
            runner.table(&results).expect("table").score(),
        ))
    });
}
