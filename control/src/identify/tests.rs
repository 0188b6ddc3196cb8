//! Identification of simulated plants the fit is not told.

use std::f64::consts::PI;

use pendulab_protocol::identify::IdentifyOptions;
use pendulab_protocol::PendulumParams;

use super::excite::{Excitation, Shape};
use super::regressor::{base_of, CF1, CF2, IR, N};
use super::*;
use crate::integrate::rk4_step;
use crate::noise::Rng;
use crate::{Model, Vec4};

/// A recorded run: time, measured angles (noise σ, `delay` periods late) and the torque.
pub(super) struct Record {
    pub t: Vec<f64>,
    pub th1: Vec<f64>,
    pub th2: Vec<f64>,
    pub u: Vec<f64>,
}

impl Record {
    pub fn traj(&self) -> Trajectory<'_> {
        Trajectory {
            t: &self.t,
            theta1: &self.th1,
            theta2: &self.th2,
            u1: &self.u,
            u2: None,
        }
    }
}

/// Excites `plant` from hanging for `seconds` at 1 kHz; the excitation is designed on
/// `design` (what the host knows).
pub(super) fn record(
    plant: &PendulumParams,
    design: &PendulumParams,
    seconds: f64,
    sigma: f64,
    delay: usize,
    seed: u64,
) -> Record {
    let (truth, known) = (Model::new(plant), Model::new(design));
    let ts = 1e-3;
    let n = (seconds / ts).round() as usize;
    let swing = Excitation::new(
        Shape::Swing {
            level: 0.9,
            k_e: 2.0,
        },
        2.0,
        0.2,
        6.0,
        seconds,
        &known,
    );
    let mut rng = Rng::new(seed);
    let mut x = Vec4::new(-PI / 2.0, 0.0, -PI / 2.0, 0.0);
    let mut past = vec![x; delay + 1];
    let mut r = Record {
        t: Vec::with_capacity(n),
        th1: Vec::with_capacity(n),
        th2: Vec::with_capacity(n),
        u: Vec::with_capacity(n),
    };
    for k in 0..n {
        let t = k as f64 * ts;
        past.rotate_right(1);
        past[0] = x;
        let seen = past[delay];
        let u = swing.torque(t, &x, &known);
        r.t.push(t);
        r.th1.push(seen[0] + sigma * rng.gaussian());
        r.th2.push(seen[2] + sigma * rng.gaussian());
        r.u.push(u);
        x = rk4_step(&truth, &x, u, ts);
    }
    r
}

/// Table 1 with every base parameter moved, friction and rotors: the hidden rig.
pub(super) fn hidden(seed: u64) -> (PendulumParams, PendulumParams) {
    let design = PendulumParams {
        gr: 6.0,
        ir: 5e-5,
        d1: 0.005,
        d2: 0.002,
        ..PendulumParams::default()
    };
    let mut rng = Rng::new(seed);
    let mut off = || 1.0 + rng.uniform(-0.2, 0.2);
    let p = design;
    let plant = PendulumParams {
        m1: p.m1 * off(),
        m2: p.m2 * off(),
        r1: Some(p.com1() * off()),
        r2: Some(p.com2() * off()),
        i_o1: Some(p.inertia_o1() * off()),
        i_g2: Some(p.inertia_g2() * off()),
        d1: p.d1 * off(),
        d2: p.d2 * off(),
        ir: p.ir * off(),
        cf1: rng.uniform(0.05, 0.2),
        cf2: rng.uniform(0.05, 0.2),
        ..p
    };
    (plant, design)
}

fn never_cancel(_: f64) -> bool {
    true
}

/// Relative errors of the estimates against the plant's base parameters.
fn errors(id: &Identification, plant: &PendulumParams) -> [f64; N] {
    let truth = base_of(plant);
    std::array::from_fn(|j| (id.base[j].value - truth[j]).abs() / truth[j].abs())
}

#[test]
fn a_noiseless_run_gives_back_every_base_parameter() {
    let (plant, design) = hidden(1);
    let r = record(&plant, &design, 20.0, 0.0, 0, 1);
    let id = identify(
        &r.traj(),
        &design,
        &IdentifyOptions::default(),
        &mut never_cancel,
    )
    .unwrap();
    let err = errors(&id, &plant);
    for (j, b) in id.base.iter().enumerate() {
        assert!(b.identified, "{}: {:?}", b.name, b.reason);
        // The rigid body to the smoothing's residual bias, the small terms looser.
        let tol = match j {
            0..=3 => 2e-3,
            IR | CF1 | CF2 => 1e-2,
            _ => 0.1,
        };
        assert!(err[j] < tol, "{}: {} ({:e})", b.name, b.value, err[j]);
    }
    assert_eq!(id.delay_s, 0.0);
    assert!(id.rms_residual_nm[0] < 2e-3 * id.rms_torque_nm[0]);
    // The block's model is the identified one.
    let back = base_of(&id.params);
    for (b, est) in back.iter().zip(&id.base) {
        assert!((b - est.value).abs() < 1e-12 * (1.0 + b.abs()));
    }
    assert!(id.held_at_prior.iter().any(|h| h == "m1"));
    assert!(id.series.len() <= 2000 && id.series.len() > 1000);
}

#[test]
fn a_hidden_rig_with_noise_and_delay_is_recovered() {
    // A 12-bit encoder's quantization noise, 2π/4096/√12 = 4.4e-4 rad, one period late.
    for seed in [2, 3, 4] {
        let (plant, design) = hidden(seed);
        let r = record(&plant, &design, 20.0, 4.4e-4, 1, seed);
        let id = identify(
            &r.traj(),
            &design,
            &IdentifyOptions::default(),
            &mut never_cancel,
        )
        .unwrap();
        assert!((id.delay_s - 1e-3).abs() < 1e-9, "delay {}", id.delay_s);
        let err = errors(&id, &plant);
        for (j, b) in id.base.iter().enumerate() {
            // Well excited: a standard error within half the tolerance.
            let tol = if j == CF1 || j == CF2 { 0.1 } else { 0.02 };
            let well = b.std_err.is_some_and(|se| se < 0.5 * tol * b.value.abs());
            if j <= 3 || j == CF1 || j == CF2 {
                assert!(
                    well,
                    "seed {seed}: {} {:?} {:?}",
                    b.name, b.std_err, b.reason
                );
            }
            if well {
                assert!(
                    err[j] < tol,
                    "seed {seed}: {} {} ({:e})",
                    b.name,
                    b.value,
                    err[j]
                );
            }
            if !b.identified {
                assert_eq!(b.value, b.prior);
                assert!(b.reason.is_some() && id.held_at_prior.contains(&b.name));
            }
        }
    }
}

#[test]
fn a_run_too_short_is_refused_with_the_time_it_has() {
    let (plant, design) = hidden(1);
    let r = record(&plant, &design, 1.05, 0.0, 0, 1);
    match identify(
        &r.traj(),
        &design,
        &IdentifyOptions::default(),
        &mut never_cancel,
    ) {
        Err(IdentifyError::TooShort {
            usable_s, need_s, ..
        }) => {
            assert!(usable_s < need_s && usable_s > 0.9, "{usable_s}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_pendulum_at_rest_identifies_nothing_and_says_why() {
    let design = PendulumParams::default();
    let n = 5000;
    let t: Vec<f64> = (0..n).map(|k| k as f64 * 1e-3).collect();
    let hang = vec![-PI / 2.0; n];
    let zero = vec![0.0; n];
    let traj = Trajectory {
        t: &t,
        theta1: &hang,
        theta2: &hang,
        u1: &zero,
        u2: None,
    };
    match identify(
        &traj,
        &design,
        &IdentifyOptions::default(),
        &mut never_cancel,
    ) {
        Err(IdentifyError::NotExcited(list)) => {
            let names: Vec<&str> = list.iter().map(|(n, _)| n.as_str()).collect();
            for rigid in ["M11", "M22", "m2r2", "m1r1_m2l1"] {
                assert!(names.contains(&rigid), "{names:?}");
            }
            assert!(list.iter().all(|(_, why)| !why.is_empty()));
            let text = IdentifyError::NotExcited(list).to_string();
            assert!(text.contains("M11 ("), "{text}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_small_swing_leaves_joint_a_unidentified_rather_than_guessed() {
    // A gentle multisine moves link 1 but joint A sticks under its friction: M22 and m2r2
    // then cannot be told from M11 and γ, and the fit is refused naming them.
    let (plant, design) = hidden(1);
    let (truth, known) = (Model::new(&plant), Model::new(&design));
    let e = Excitation::new(Shape::Multisine, 0.3, 0.2, 3.0, 10.0, &known);
    let mut x = Vec4::new(-PI / 2.0, 0.0, -PI / 2.0, 0.0);
    let mut rng = Rng::new(8);
    let mut r = Record {
        t: vec![],
        th1: vec![],
        th2: vec![],
        u: vec![],
    };
    for k in 0..10_000 {
        let t = k as f64 * 1e-3;
        let u = e.torque(t, &x, &known);
        r.t.push(t);
        r.th1.push(x[0] + 4.4e-4 * rng.gaussian());
        r.th2.push(x[2] + 4.4e-4 * rng.gaussian());
        r.u.push(u);
        x = rk4_step(&truth, &x, u, 1e-3);
    }
    match identify(
        &r.traj(),
        &design,
        &IdentifyOptions::default(),
        &mut never_cancel,
    ) {
        Err(IdentifyError::NotExcited(list)) => {
            let m22 = list.iter().find(|(n, _)| n == "M22").expect("M22 named");
            assert!(!m22.1.is_empty());
        }
        Ok(id) => panic!("{:?}", id.base),
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn malformed_input_and_cancel_are_errors() {
    let (plant, design) = hidden(1);
    let r = record(&plant, &design, 3.0, 0.0, 0, 1);
    let mut bad = r.t.clone();
    bad[10] = bad[9];
    let traj = Trajectory {
        t: &bad,
        ..r.traj()
    };
    let e = identify(
        &traj,
        &design,
        &IdentifyOptions::default(),
        &mut never_cancel,
    )
    .unwrap_err();
    assert!(e.to_string().contains("row 10"), "{e}");
    let mut nan = r.u.clone();
    nan[5] = f64::NAN;
    let traj = Trajectory {
        u1: &nan,
        ..r.traj()
    };
    let e = identify(
        &traj,
        &design,
        &IdentifyOptions::default(),
        &mut never_cancel,
    )
    .unwrap_err();
    assert!(e.to_string().contains("u1 is not finite at row 5"), "{e}");
    let opts = IdentifyOptions {
        half_window_s: 2.0,
        ..Default::default()
    };
    let e = identify(&r.traj(), &design, &opts, &mut never_cancel).unwrap_err();
    assert!(e.to_string().contains("half_window_s"), "{e}");
    let mut seen = Vec::new();
    let e = identify(&r.traj(), &design, &IdentifyOptions::default(), &mut |f| {
        seen.push(f);
        f < 0.5
    })
    .unwrap_err();
    assert_eq!(e, IdentifyError::Cancelled);
    assert!(seen.windows(2).all(|w| w[1] > w[0]) && *seen.last().unwrap() >= 0.5);
}

#[test]
fn the_recorded_torque_at_a_is_used() {
    // Joint A driven too (as RealAIGym's elbow compensating friction): the rows of R2
    // then carry a torque, and the fit still recovers the plant.
    let (plant, design) = hidden(5);
    let (truth, known) = (Model::new(&plant), Model::new(&design));
    let e = Excitation::new(
        Shape::Swing {
            level: 0.9,
            k_e: 2.0,
        },
        2.0,
        0.2,
        6.0,
        20.0,
        &known,
    );
    let e2 = Excitation::new(Shape::Multisine, 0.3, 0.5, 5.0, 20.0, &known);
    let mut x = Vec4::new(-PI / 2.0, 0.0, -PI / 2.0, 0.0);
    let (mut t, mut th1, mut th2, mut u1, mut u2) = (vec![], vec![], vec![], vec![], vec![]);
    for k in 0..20_000 {
        let s = k as f64 * 1e-3;
        let (a, b) = (e.torque(s, &x, &known), e2.torque(s + 3.0, &x, &known));
        t.push(s);
        th1.push(x[0]);
        th2.push(x[2]);
        u1.push(a);
        u2.push(b);
        x = crate::integrate::advance_with_joint_a(&truth, &x, a, b, 1e-3, 1);
    }
    let traj = Trajectory {
        t: &t,
        theta1: &th1,
        theta2: &th2,
        u1: &u1,
        u2: Some(&u2),
    };
    let id = identify(
        &traj,
        &design,
        &IdentifyOptions::default(),
        &mut never_cancel,
    )
    .unwrap();
    assert!(id.joint2_torque_recorded && id.rms_torque_nm[1] > 0.05);
    let err = errors(&id, &plant);
    for (e, b) in err.iter().zip(&id.base).take(4) {
        assert!(*e < 2e-3, "{} {e:e}", b.name);
    }
    // Without it the same run fits worse: the torque at A is not zero.
    let passive = Trajectory { u2: None, ..traj };
    let wrong = identify(
        &passive,
        &design,
        &IdentifyOptions::default(),
        &mut never_cancel,
    );
    if let Ok(w) = wrong {
        assert!(w.rms_residual_nm[1] > 10.0 * id.rms_residual_nm[1]);
    }
}
