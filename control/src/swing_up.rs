//! Swing-up from hanging and the LQR catch at the top (the paper's future work, §6).
//!
//! Pumping: energy regulation through the pendubot's passivity. With E the model's total
//! energy (kinetic + potential of eqs. 1–5, [`Model::energy`]), the torque at O does
//! work only through ω1: Ė = u ω1 − P_d, P_d = d1 ω1² + d2 (ω2 − ω1)² (`model.rs` tests
//! this identity). So, with Ẽ = E − E_top and θ̃1 = θ1 − π/2 wrapped to [−π, π),
//!
//! ```text
//! u = sat_umax(−k_e Ẽ ω1 − k_p θ̃1 − k_v ω1)
//! Ė = −k_e Ẽ ω1² − (k_p θ̃1 + k_v ω1) ω1 − P_d
//! ```
//!
//! drives E to the upright energy (the energy-shaping term of Fantoni, Lozano & Spong,
//! "Energy based control of the Pendubot", IEEE TAC 45(4), 2000, and of Åström & Furuta,
//! "Swinging up a pendulum by energy control", Automatica 36, 2000). On the surface
//! E = E_top the double pendulum moves chaotically and passes near the upright state;
//! the catch takes it from there. A weak spring k_p biases link 1 toward upright.
//!
//! What did not work with Table 1 (tried, kept out): Fantoni–Lozano–Spong's full law
//! (V = ½k_eẼ² + ½k_dω1² + ½k_pθ̃1²) lifts link 1 but, with the joint dampers, leaves
//! link 2 hanging at rest under it (an equilibrium of the closed loop that d2 makes
//! attracting) or, saturated, overshoots E by 2–5 J; a collocated PFL of link 1 with an
//! Åström–Furuta pump on link 2 stalled at ~0.4 J below the top.
//!
//! Catch: the discrete LQR at θ1 = π/2 (eqs. 27–30), designed through the schedule's own
//! [`GainDesign`], with Q1 = ρHᵀH + w·diag(0, 1, 0, 1). The loop balances once
//! (x − x*)ᵀ S (x − x*) < c_in, angles wrapped, and swings up again only above
//! c_out > c_in. With w = 0 (the paper's Q1) S is nearly singular and its level sets reach
//! far from upright (a state 1.3 rad and 8 rad/s away costs < 1000): w = 1 fixes that.
//!
//! Catch levels, checked in simulation (Table 1, 1.5 N·m): every sampled state on the
//! level set 1000 returns under the saturated LQR; on the default c_in = 5000 about 70 %
//! do. The larger c_in is deliberate: the swing-up enters from energy-matched states
//! (which the LQR catches far more often than arbitrary ones), a failed catch leaves
//! through c_out = 15000 and pumping resumes, and the catch rate rises from 8 to 20 of 20
//! seeds within 30 s (c_in = 1000 → 5000). Release above c_out only: a catch that is
//! converging never chatters back.
//!
//! From hanging at rest Ẽ < 0 but ω1 = 0, so the energy term alone is silent: the spring
//! term (θ̃1 = −π there) gives the first push, so no perturbation is needed when k_p > 0.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use pendulab_protocol::swing_up::SwingUpSpec;
use pendulab_protocol::{
    EkfSpec, LoopSpec, Maneuver, PendulumParams, RunConfig, SensorSpec, Validate, ValidationErrors,
};

use crate::ekf::Ekf;
use crate::equilibrium::{u0, upright};
use crate::linear::linearize;
use crate::plant::{Plant, SimPlant};
use crate::schedule::GainDesign;
use crate::{ControlError, Mat4, Model, Row4, Vec2, Vec4};

/// Which law produced u this period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Energy pumping: u = −k_e Ẽ ω1 − k_p θ̃1 − k_v ω1, saturated.
    SwingUp,
    /// The LQR at the upright equilibrium.
    Balance,
}

/// Wraps an angle to [−π, π).
#[inline]
pub fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(TAU) - PI
}

/// The state's offset from upright, x − x*, with both angles wrapped to [−π, π).
#[inline]
pub fn upright_error(x: &Vec4) -> Vec4 {
    Vec4::new(wrap(x[0] - FRAC_PI_2), x[1], wrap(x[2] - FRAC_PI_2), x[3])
}

/// The swing-up controller: energy law, balance LQR and the switch between them.
#[derive(Debug, Clone)]
pub struct SwingUp {
    model: Model,
    spec: SwingUpSpec,
    /// Energy upright at rest, E(x*) (J).
    e_top: f64,
    /// LQR gain at θ1 = π/2 (eq. 29).
    k_gain: Row4,
    /// DARE solution S at θ1 = π/2 (eq. 27): the catch region's metric.
    s: Mat4,
    /// Torque that holds x* (N·m), u0(π/2) ≈ 0.
    u_top: f64,
    mode: Mode,
    /// Mode changes so far.
    switches: u32,
}

impl SwingUp {
    /// Validates the spec and designs the balance LQR at θ1 = π/2 with period `ts` (s).
    pub fn new(params: &PendulumParams, spec: &SwingUpSpec, ts: f64) -> Result<Self, ControlError> {
        let mut errs = ValidationErrors::new();
        params.validate_into("params", &mut errs);
        spec.validate_into("swing_up", &mut errs);
        if !(1.0e-5..=0.05).contains(&ts) {
            errs.push("ts", "must satisfy 0.00001 <= value <= 0.05");
        }
        errs.into_result()?;
        let model = Model::new(params);
        let e_top = model.energy(&upright(FRAC_PI_2));
        let lin = linearize(&model, FRAC_PI_2, ts)?;
        // Q1 = ρHᵀH (eq. 30) plus a weight on the speeds, so S is a real neighbourhood metric.
        let (k_gain, lqr) = GainDesign::swing_up_balance(spec).design(&lin)?;
        let Some(lqr) = lqr else {
            return Err(ControlError::Riccati {
                theta1: FRAC_PI_2,
                reason: "an LQR design returned no Riccati solution".into(),
            });
        };
        Ok(Self {
            model,
            spec: spec.clone(),
            e_top,
            k_gain,
            s: lqr.s,
            u_top: u0(&model, FRAC_PI_2),
            mode: Mode::SwingUp,
            switches: 0,
        })
    }

    /// The LQR cost-to-go (x − x*)ᵀ S (x − x*), angles wrapped: the catch metric.
    #[inline]
    pub fn cost_to_go(&self, x: &Vec4) -> f64 {
        let dx = upright_error(x);
        (dx.transpose() * self.s * dx)[(0, 0)]
    }

    /// The energy error Ẽ = E(x) − E_top (J).
    #[inline]
    pub fn energy_error(&self, x: &Vec4) -> f64 {
        self.model.energy(x) - self.e_top
    }

    /// The energy upright at rest (J).
    pub fn e_top(&self) -> f64 {
        self.e_top
    }

    /// The balance LQR's gain and Riccati solution at θ1 = π/2.
    pub fn lqr(&self) -> (Row4, Mat4) {
        (self.k_gain, self.s)
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Mode changes so far (swing-up → balance and back each count one).
    pub fn switches(&self) -> u32 {
        self.switches
    }

    /// The energy law's torque before saturation (N·m).
    #[inline]
    pub fn pumping_torque(&self, x: &Vec4) -> f64 {
        let s = &self.spec;
        -s.k_e * self.energy_error(x) * x[1] - s.k_p * wrap(x[0] - FRAC_PI_2) - s.k_v * x[1]
    }

    /// One period: picks the mode from the catch levels and returns the saturated torque
    /// (N·m, |u| ≤ u_max) and the mode it came from. No allocation.
    #[inline]
    pub fn control(&mut self, x_hat: &Vec4) -> (f64, Mode) {
        let (u, mode) = self.control_unsaturated(x_hat);
        let lim = self.spec.u_max_nm;
        let u = if u.is_finite() {
            u.clamp(-lim, lim)
        } else {
            0.0
        };
        (u, mode)
    }

    /// [`SwingUp::control`] before saturation, for a loop that clips and counts it
    /// itself: the mode switch, then the balance LQR's or the energy law's torque
    /// (N·m, possibly non-finite on a non-finite state). No allocation.
    #[inline]
    pub fn control_unsaturated(&mut self, x_hat: &Vec4) -> (f64, Mode) {
        let v = self.cost_to_go(x_hat);
        let next = match self.mode {
            Mode::SwingUp if v < self.spec.catch_level => Mode::Balance,
            Mode::Balance if v > self.spec.release_level => Mode::SwingUp,
            m => m,
        };
        if next != self.mode {
            self.switches += 1;
            self.mode = next;
        }
        let u = match self.mode {
            // eq. (24) at r = x*: u = u_ss − K(x − x*).
            Mode::Balance => self.u_top - (self.k_gain * upright_error(x_hat))[(0, 0)],
            Mode::SwingUp => self.pumping_torque(x_hat),
        };
        (u, self.mode)
    }
}

/// The hanging rest state [−π/2, 0, −π/2, 0].
pub fn hanging() -> Vec4 {
    Vec4::from(SwingUpSpec::HANGING)
}

/// How close to upright counts as balanced: 1° on both angles.
pub const BALANCED_ANGLE_RAD: f64 = PI / 180.0;
/// How slow counts as balanced: |ω1|, |ω2| below this (rad/s). Balancing on the EKF's
/// estimate from σ = π/1620 rad encoders leaves ~0.01–0.1 rad/s of speed jitter.
pub const BALANCED_SPEED_RAD_S: f64 = 0.2;

/// One period of a swing-up run, for sinks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwingUpSample {
    /// Time (s).
    pub t: f64,
    /// True state.
    pub x: Vec4,
    /// What the controller saw (the true state, or the EKF estimate).
    pub x_hat: Vec4,
    /// Applied torque (N·m).
    pub u: f64,
    /// The law that produced it.
    pub mode: Mode,
    /// True energy error E − E_top (J).
    pub energy_error: f64,
}

/// What a swing-up run adds up to.
#[derive(Debug, Clone, PartialEq)]
pub struct SwingUpSummary {
    /// Simulated time (s).
    pub duration_s: f64,
    /// First time the loop switched to balance (s).
    pub time_to_catch_s: Option<f64>,
    /// Start of the final unbroken stretch within 1° and 0.2 rad/s of upright (true
    /// state), if it lasts to the end and at least 1 s (s).
    pub time_to_balanced_s: Option<f64>,
    /// Largest |u| applied (N·m).
    pub peak_abs_u: f64,
    /// Mode changes.
    pub switches: u32,
    /// The true state at the end.
    pub final_state: Vec4,
    /// A non-finite state or estimate ended the run early.
    pub diverged: bool,
}

impl SwingUpSummary {
    /// The run ended balanced.
    pub fn balanced(&self) -> bool {
        self.time_to_balanced_s.is_some()
    }
}

/// Runs the swing-up from hanging at rest on the nonlinear model (RK4, [`SimPlant`]) for
/// `duration_s`, period `ts`. With `noise_std_rad` the controller sees the EKF's estimate
/// from angles with that Gaussian noise (seeded by `seed`); without, the true state.
pub fn simulate_swing_up(
    params: &PendulumParams,
    spec: &SwingUpSpec,
    ts: f64,
    noise_std_rad: Option<f64>,
    duration_s: f64,
    seed: u64,
) -> Result<SwingUpSummary, ControlError> {
    run_swing_up(params, spec, ts, noise_std_rad, duration_s, seed, |_| {})
}

/// [`simulate_swing_up`] that hands every period to `sink`.
pub fn run_swing_up(
    params: &PendulumParams,
    spec: &SwingUpSpec,
    ts: f64,
    noise_std_rad: Option<f64>,
    duration_s: f64,
    seed: u64,
    mut sink: impl FnMut(&SwingUpSample),
) -> Result<SwingUpSummary, ControlError> {
    let mut ctrl = SwingUp::new(params, spec, ts)?;
    let x0 = hanging();
    let cfg = RunConfig {
        params: *params,
        maneuver: Maneuver {
            initial: x0.into(),
            duration_s,
            ..Maneuver::default()
        },
        sensor: SensorSpec {
            noise_std_rad: [noise_std_rad.unwrap_or(0.0); 2],
            seed,
            ..SensorSpec::default()
        },
        loop_: LoopSpec {
            ts,
            ..LoopSpec::default()
        },
        ..RunConfig::default()
    };
    let mut plant = SimPlant::new(&cfg);
    let sigma = noise_std_rad.unwrap_or(0.0);
    let ekf_spec = EkfSpec {
        p0: spec.p0.unwrap_or(SwingUpSpec::EKF_P0),
        q: spec.q.unwrap_or(SwingUpSpec::EKF_Q),
        r: spec.r.unwrap_or({
            let v = (sigma * sigma).max(1e-12);
            [[v, 0.0], [0.0, v]]
        }),
    };
    let mut ekf = Ekf::new(x0, &ekf_spec, ts);
    let model = Model::new(params);
    let steps = (duration_s / ts).round() as u64;
    let (mut peak, mut u_prev) = (0.0_f64, 0.0);
    let (mut catch, mut balanced_since) = (None, None::<f64>);
    let mut diverged = false;
    for k in 0..steps {
        let t = k as f64 * ts;
        // The simulated plant never fails.
        let Ok(m) = plant.measure() else {
            diverged = true;
            break;
        };
        let x = plant.state();
        let y = Vec2::new(m.y[0], m.y[1]);
        let x_est = ekf.step(&model, u_prev, &y);
        let x_hat = if noise_std_rad.is_some() { x_est } else { x };
        if !x.iter().chain(x_hat.iter()).all(|v| v.is_finite()) {
            diverged = true;
            break;
        }
        let (u, mode) = ctrl.control(&x_hat);
        if mode == Mode::Balance && catch.is_none() {
            catch = Some(t);
        }
        let e = upright_error(&x);
        let near = e[0].abs() < BALANCED_ANGLE_RAD
            && e[2].abs() < BALANCED_ANGLE_RAD
            && e[1].abs() < BALANCED_SPEED_RAD_S
            && e[3].abs() < BALANCED_SPEED_RAD_S;
        if near {
            balanced_since.get_or_insert(t);
        } else {
            balanced_since = None;
        }
        peak = peak.max(u.abs());
        sink(&SwingUpSample {
            t,
            x,
            x_hat,
            u,
            mode,
            energy_error: ctrl.energy_error(&x),
        });
        if plant.apply(u).is_err() {
            diverged = true;
            break;
        }
        u_prev = u;
    }
    let end = steps as f64 * ts;
    Ok(SwingUpSummary {
        duration_s: end,
        time_to_catch_s: catch,
        time_to_balanced_s: balanced_since.filter(|t0| !diverged && end - t0 >= 1.0),
        peak_abs_u: peak,
        switches: ctrl.switches(),
        final_state: plant.state(),
        diverged,
    })
}

/// The result of a bisection on the torque limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueBisection {
    /// The smallest limit found that still ends balanced (N·m).
    pub u_ok_nm: f64,
    /// The largest limit found that does not, within `u_ok_nm − tol` (N·m); `None` when
    /// the lower end of the bracket already succeeds.
    pub u_fail_nm: Option<f64>,
    /// Runs simulated.
    pub runs: u32,
}

/// Bisects the torque limit `u_max_nm` in [lo, hi] (N·m) down to `tol`, keeping the rest
/// of `spec`: success is "ends balanced" in [`simulate_swing_up`] with these arguments.
/// `None` when `hi` itself fails. The swing-up's success is not monotone in u_max (the
/// catch waits for a chaotic pass near the top), so this is the boundary of the bracket's
/// success region reached by bisection, not a global minimum: callers scan first.
#[allow(clippy::too_many_arguments)]
pub fn min_torque_limit(
    params: &PendulumParams,
    spec: &SwingUpSpec,
    ts: f64,
    noise_std_rad: Option<f64>,
    duration_s: f64,
    seed: u64,
    (lo, hi): (f64, f64),
    tol: f64,
) -> Result<Option<TorqueBisection>, ControlError> {
    let mut runs = 0;
    let mut ok = |u: f64| -> Result<bool, ControlError> {
        runs += 1;
        let s = SwingUpSpec {
            u_max_nm: u,
            ..spec.clone()
        };
        Ok(simulate_swing_up(params, &s, ts, noise_std_rad, duration_s, seed)?.balanced())
    };
    if !ok(hi)? {
        return Ok(None);
    }
    if ok(lo)? {
        return Ok(Some(TorqueBisection {
            u_ok_nm: lo,
            u_fail_nm: None,
            runs,
        }));
    }
    let (mut fail, mut good) = (lo, hi);
    while good - fail > tol {
        let mid = 0.5 * (fail + good);
        if ok(mid)? {
            good = mid;
        } else {
            fail = mid;
        }
    }
    Ok(Some(TorqueBisection {
        u_ok_nm: good,
        u_fail_nm: Some(fail),
        runs,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's encoder noise, as a standard deviation (see `SensorSpec`).
    const SIGMA: f64 = PI / 1620.0;
    /// The torque limit the tests state (N·m).
    const U_MAX: f64 = 1.5;

    fn spec() -> SwingUpSpec {
        SwingUpSpec {
            u_max_nm: U_MAX,
            ..SwingUpSpec::default()
        }
    }

    #[test]
    fn from_hanging_at_rest_it_swings_up_and_balances_within_the_torque_limit() {
        let p = PendulumParams::default();
        let mut max_u: f64 = 0.0;
        let s = run_swing_up(&p, &spec(), 1e-3, None, 20.0, 1, |smp| {
            max_u = max_u.max(smp.u.abs())
        })
        .unwrap();
        assert!(!s.diverged, "{s:?}");
        let t_bal = s.time_to_balanced_s.expect("ends balanced");
        assert!(t_bal < 10.0, "{s:?}");
        let t_catch = s.time_to_catch_s.unwrap();
        assert!(t_catch <= t_bal && t_catch > 1.0, "{s:?}");
        assert_eq!(s.switches, 1, "one catch, no chatter: {s:?}");
        assert!(max_u <= U_MAX && s.peak_abs_u == max_u, "{max_u} {s:?}");
        assert_eq!(
            s.peak_abs_u, U_MAX,
            "the pumping phase uses the whole limit"
        );
        let e = upright_error(&s.final_state);
        assert!(e.norm() < 1e-3, "{e:?}");
        eprintln!("true state, {U_MAX} N·m: {s:?}");
    }

    #[test]
    fn with_noisy_angles_through_the_ekf_it_balances_too() {
        let p = PendulumParams::default();
        let mut max_u: f64 = 0.0;
        let mut max_est_err: f64 = 0.0;
        let s = run_swing_up(&p, &spec(), 1e-3, Some(SIGMA), 20.0, 1, |smp| {
            max_u = max_u.max(smp.u.abs());
            if smp.mode == Mode::Balance {
                let d = upright_error(&smp.x_hat) - upright_error(&smp.x);
                max_est_err = max_est_err.max(d[0].abs().max(d[2].abs()));
            }
        })
        .unwrap();
        let t_bal = s.time_to_balanced_s.expect("ends balanced");
        assert!(t_bal < 10.0, "{s:?}");
        assert!(s.switches <= 2, "{s:?}");
        assert!(max_u <= U_MAX);
        eprintln!("EKF on σ = π/1620 angles, {U_MAX} N·m: {s:?}");
        // While balancing, the estimate's angles stay within a few σ of the truth.
        assert!(max_est_err < 10.0 * SIGMA, "{max_est_err}");
    }

    #[test]
    fn pumping_brings_the_energy_to_the_upright_energy() {
        let p = PendulumParams::default();
        let ctl = SwingUp::new(&p, &spec(), 1e-3).unwrap();
        let e0 = ctl.energy_error(&hanging());
        // E_top − E_down = 2 [m1 g l1/2 + m2 g (l1 + l2/2)] for Table 1.
        let expected = 2.0 * 9.81 * (0.3 * 0.15 + 0.5 * (0.3 + 0.15));
        assert!((-e0 - expected).abs() < 1e-12, "{e0}");
        let mut trace = Vec::new();
        let s = run_swing_up(&p, &spec(), 1e-3, None, 20.0, 1, |smp| {
            if smp.mode == Mode::SwingUp {
                trace.push((smp.t, smp.energy_error));
            }
        })
        .unwrap();
        let t_catch = s.time_to_catch_s.unwrap();
        // After 2 s of pumping the energy stays near E_top until the catch: its mean gap
        // is under 2 % of the initial 5.3 J and three samples in four are within 0.1 J.
        let late: Vec<f64> = trace
            .iter()
            .filter(|(t, _)| *t > 2.0)
            .map(|(_, e)| e.abs())
            .collect();
        assert!(!late.is_empty() && t_catch > 2.0);
        let mean_late = late.iter().sum::<f64>() / late.len() as f64;
        assert!(mean_late < 0.02 * -e0, "mean |Ẽ| {mean_late} J after 2 s");
        let near = late.iter().filter(|e| **e < 0.1).count();
        assert!(near * 4 >= late.len() * 3, "{near} of {}", late.len());
        // And the first half second is far from it: pumping, not a lucky start.
        assert!(trace.iter().take(500).all(|(_, e)| *e < -3.0));
    }

    #[test]
    fn catch_region_is_a_wrapped_cost_to_go_level_set_with_hysteresis() {
        let p = PendulumParams::default();
        let mut c = SwingUp::new(&p, &spec(), 1e-3).unwrap();
        let top = upright(FRAC_PI_2);
        assert!(c.cost_to_go(&top).abs() < 1e-12);
        let turned = top + Vec4::new(TAU, 0.0, -2.0 * TAU, 0.0);
        let dx = Vec4::new(0.01, 0.05, -0.01, 0.02);
        assert!((c.cost_to_go(&(turned + dx)) - c.cost_to_go(&(top + dx))).abs() < 1e-9);
        let (_, s) = c.lqr();
        assert!(
            s.symmetric_eigenvalues().min() > 1.0,
            "S is positive definite"
        );
        // Scale a direction to given cost levels: between c_in and c_out the mode holds.
        let dir = Vec4::new(0.02, 0.1, -0.01, 0.1);
        let unit = c.cost_to_go(&(top + dir));
        let at = |level: f64| top + dir * (level / unit).sqrt();
        let spec = spec();
        let mid = 0.5 * (spec.catch_level + spec.release_level);
        assert_eq!(c.control(&at(mid)).1, Mode::SwingUp);
        assert_eq!(c.control(&at(0.9 * spec.catch_level)).1, Mode::Balance);
        assert_eq!(c.control(&at(mid)).1, Mode::Balance, "hysteresis holds it");
        assert_eq!(c.control(&at(1.1 * spec.release_level)).1, Mode::SwingUp);
        assert_eq!(c.switches(), 2);
        // Balance at x* asks for the equilibrium torque u0(π/2) = 0.
        c.control(&top);
        assert!(c.control(&top).0.abs() < 1e-12);
    }

    /// Of `n` states on the level set xᵀSx = c, spread uniformly in S's metric
    /// (x = L⁻ᵀz·√c/|z|, S = LLᵀ), how many the saturated LQR brings back within 8 s.
    fn converging_on_level_set(c: f64, n: usize) -> usize {
        let p = PendulumParams::default();
        let m = Model::new(&p);
        let (k, s) = SwingUp::new(&p, &spec(), 1e-3).unwrap().lqr();
        let linv_t = s.cholesky().unwrap().l().try_inverse().unwrap().transpose();
        let mut rng = crate::noise::Rng::new(3);
        (0..n)
            .filter(|_| {
                let z = Vec4::from_fn(|_, _| rng.gaussian());
                let mut x = upright(FRAC_PI_2) + linv_t * z * (c.sqrt() / z.norm());
                for _ in 0..8000 {
                    let u = (-(k * upright_error(&x))[(0, 0)]).clamp(-U_MAX, U_MAX);
                    x = crate::integrate::advance(&m, &x, u, 1e-3, 1);
                }
                upright_error(&x).norm() < 1e-2
            })
            .count()
    }

    #[test]
    fn catch_levels_against_the_saturated_lqr_region_of_attraction() {
        // Level 1000 lies inside the region of attraction at 1.5 N·m (every sampled
        // boundary state returns). The default c_in = 5000 reaches past it on purpose:
        // the swing-up enters from energy-matched states, which it catches far more often
        // than these arbitrary ones, and a failed catch leaves through c_out and pumps
        // again (swing_up_statistics: 20/20 balanced within 60 s at 1–3 N·m).
        assert_eq!(converging_on_level_set(1000.0, 60), 60);
        let at_c_in = converging_on_level_set(spec().catch_level, 60);
        assert!((20..60).contains(&at_c_in), "{at_c_in}/60 at c_in");
        eprintln!("saturated LQR at 1.5 N·m: {at_c_in}/60 states on the c_in level set return");
    }

    #[test]
    fn bisection_brackets_the_smallest_torque_limit() {
        let p = PendulumParams::default();
        let tol = 0.01;
        let b = min_torque_limit(&p, &spec(), 1e-3, None, 60.0, 1, (0.1, U_MAX), tol)
            .unwrap()
            .expect("1.5 N·m succeeds");
        let fail = b.u_fail_nm.expect("0.1 N·m cannot swing it up in 60 s");
        assert!(b.u_ok_nm - fail <= tol);
        let run = |u: f64| {
            let s = SwingUpSpec {
                u_max_nm: u,
                ..spec()
            };
            simulate_swing_up(&p, &s, 1e-3, None, 60.0, 1).unwrap()
        };
        assert!(run(b.u_ok_nm).balanced());
        assert!(!run(fail).balanced());
        eprintln!(
            "min torque limit bracket: ({fail:.4}, {:.4}] N·m, {} runs",
            b.u_ok_nm, b.runs
        );
    }

    #[test]
    fn invalid_specs_name_the_field() {
        let p = PendulumParams::default();
        let bad = SwingUpSpec {
            release_level: 10.0,
            ..spec()
        };
        let Err(ControlError::Invalid(e)) = SwingUp::new(&p, &bad, 1e-3) else {
            panic!("refused")
        };
        assert_eq!(e.errors[0].field, "swing_up.release_level");
        assert!(
            wrap(PI) == -PI && wrap(-PI) == -PI && (wrap(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-15
        );
    }

    #[test]
    #[ignore = "statistics for the report: cargo test --release -- --ignored swing_up_statistics"]
    fn swing_up_statistics() {
        let p = PendulumParams::default();
        for u_max in [0.3, 0.5, 1.0, 1.5, 2.0, 3.0] {
            for noise in [None, Some(SIGMA)] {
                let (mut ok, mut times, mut peak_sw) = (0, Vec::new(), 0);
                let n = 20;
                for seed in 1..=n {
                    let spec = SwingUpSpec {
                        u_max_nm: u_max,
                        ..SwingUpSpec::default()
                    };
                    // Without noise the runs are made to differ by the seed scaling d2 by
                    // (1 + seed·10⁻³): the chaotic pumping phase then takes other paths.
                    let mut params = p;
                    if noise.is_none() {
                        params.d2 = 0.01 * (1.0 + 1e-3 * seed as f64);
                    }
                    let s = simulate_swing_up(&params, &spec, 1e-3, noise, 60.0, seed).unwrap();
                    if let Some(t) = s.time_to_balanced_s {
                        ok += 1;
                        times.push(t);
                    }
                    peak_sw = peak_sw.max(s.switches);
                }
                times.sort_by(f64::total_cmp);
                let median = times.get(times.len() / 2).copied().unwrap_or(f64::NAN);
                eprintln!(
                    "u_max {u_max} noise {}: balanced {ok}/{n} within 60 s, median {median:.1} s, max switches {peak_sw}",
                    noise.is_some()
                );
            }
        }
    }
}
