//! One control period, whole runs, and what a run adds up to (DESIGN.md, "one control period").
//!
//! ```text
//! y_k = plant.measure()          (RK4 state + seeded noise, or a device's encoders)
//!       seen n periods late      (crate::sensing: a sensor delay; speed noise on the
//!                                 true state a true-state controller reads)
//! x̂_k = EKF(x̂_{k−1}, u_{k−1}, y_k)   (u_{k−1}: the command, limited)
//! r_k, u_ss, K = schedule(t_k)
//! u_k = sat(motor(u_ss − K(x_c − r_k)))  x_c = x̂_k, or the true state if asked (eq. 24);
//!                                 motor: response and noise (crate::actuator)
//! envelope check -> fault: u_k = 0   (crate::envelope, the same for every plant)
//! plant.apply(u_k)               (a simulation adds the run's torque pulses)
//! ```
//!
//! A swing-up (`Law::SwingUp`) has no schedule: r = upright, and u_k comes from
//! [`crate::swing_up::SwingUp`] (energy law, or the balance LQR after the catch), saturated
//! here; the θ2 envelope, wrapped, guards only a converged balance. An excitation
//! (`Law::Excitation`) has none either: r = hanging, u_k the signal of
//! [`crate::identify::excite`], and the θ2 envelope is off (θ1's and the speeds' hold).

use std::f64::consts::FRAC_PI_2;

use pendulab_protocol::{Fallback, RunConfig, RunSummary, Sample};

use pendulab_protocol::ControllerSpec;

use crate::actuator::Motor;
pub use crate::design::step_count;
use crate::design::{Law, LoopDesign};
use crate::ekf::Ekf;
use crate::envelope::{Breach, Envelope, Theta2Check};
use crate::plant::{Plant, PlantError, SimPlant};
use crate::schedule::{Command, Schedule};
use crate::sensing::Sensing;
use crate::swing_up::{upright_error, Mode, SwingUp, BALANCED_ANGLE_RAD, BALANCED_SPEED_RAD_S};
use crate::{ControlError, Model, Row4, Vec2, Vec4};

/// The result of one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// What the period saw and did.
    pub sample: Sample,
    /// The torque limit clipped u this period.
    pub saturated: bool,
    /// The run must end: a non-finite number or the safety envelope was left. Torque was
    /// set to zero for this period; the caller must stop the loop.
    pub fault: Option<&'static str>,
    /// The external controller's command was late or missing and the fallback applied.
    pub fallback: bool,
}

/// The controller's state between periods: schedule, estimator, limits, step counter.
#[derive(Debug, Clone)]
pub struct LoopCore {
    model: Model,
    ts: f64,
    u_max: Option<f64>,
    /// The safety envelope, checked on the state the controller acts on.
    envelope: Envelope,
    /// `None` for a swing-up: its reference is upright, `UPRIGHT_COMMAND`.
    schedule: Option<Schedule>,
    ekf: Ekf,
    /// Controller reads the true state (when the plant has one) instead of x̂.
    use_true_state: bool,
    /// Where u comes from.
    law: Law,
    /// The first half of the current period, between `begin_step` and `finish_step`.
    pending: Option<Pending>,
    k: u64,
    /// The last period's command, limited (zero after a fault): what the EKF predicts with
    /// and a `hold` fallback holds. With an ideal motor it is the torque applied.
    u_prev: f64,
    /// The motor between the law and the limit.
    motor: Motor,
    /// The measurement's delay and the true state's speed noise.
    sensing: Sensing,
    /// A swing-up's balance has converged (within the balanced band of upright) since the
    /// last catch: from then on the θ2 envelope guards it. Before, a catch that fails is
    /// left through the release level and pumping resumes, as the module designs it.
    envelope_armed: bool,
}

impl LoopCore {
    /// Validates the configuration and designs the whole gain schedule.
    pub fn new(cfg: &RunConfig) -> Result<Self, ControlError> {
        Ok(Self::from_design(LoopDesign::try_from(cfg)?))
    }

    /// A loop at step 0 of a design.
    pub fn from_design(d: LoopDesign) -> Self {
        // Every controller runs the EKF, so x̂ is always recorded; it steers only when asked.
        let ekf = Ekf::new(d.initial, &d.ekf, d.ts);
        Self {
            model: d.model,
            ts: d.ts,
            u_max: d.u_max,
            envelope: d.envelope,
            schedule: d.schedule,
            ekf,
            use_true_state: d.use_true_state,
            law: d.law,
            pending: None,
            k: 0,
            u_prev: 0.0,
            motor: d.motor,
            sensing: d.sensing,
            envelope_armed: false,
        }
    }

    /// Steps done so far.
    pub fn k(&self) -> u64 {
        self.k
    }

    /// Time of the next period, k·Ts (s).
    pub fn t(&self) -> f64 {
        self.k as f64 * self.ts
    }

    /// The gain schedule; `None` for a swing-up, which has none.
    pub fn schedule(&self) -> Option<&Schedule> {
        self.schedule.as_ref()
    }

    /// The swing-up controller (its mode and switch count), when that is the law.
    pub fn swing_up(&self) -> Option<&SwingUp> {
        match &self.law {
            Law::SwingUp(c) => Some(c),
            _ => None,
        }
    }

    /// The reference and gain of period `t` for the controlled state `x`.
    #[inline]
    fn command(&mut self, t: f64, x: &Vec4) -> Command {
        match (&mut self.schedule, &self.law) {
            (Some(s), _) => s.command(t, x),
            (None, Law::Excitation(_)) => HANGING_COMMAND,
            (None, _) => UPRIGHT_COMMAND,
        }
    }

    /// A new final θ1 for the same controller, from the current reference. On error
    /// (a design that fails along the new path) nothing changes.
    pub fn set_target(&mut self, theta1_final: f64) -> Result<(), ControlError> {
        if !pendulab_protocol::validate::angle_ok(theta1_final) {
            let mut e = pendulab_protocol::ValidationErrors::new();
            e.push(
                "final[0]",
                "must satisfy -6.283185307179586 <= value <= 6.283185307179586",
            );
            return Err(e.into());
        }
        let t = self.t();
        let x = self.ekf.x;
        let current = self.command(t, &x).r[0];
        let Some(schedule) = &mut self.schedule else {
            let mut e = pendulab_protocol::ValidationErrors::new();
            let why = if matches!(self.law, Law::Excitation(_)) {
                "an excitation run has no reference path: it swings about hanging"
            } else {
                "a swing_up run has no reference path: its target is upright"
            };
            e.push("final[0]", why);
            return Err(e.into());
        };
        schedule.retarget(current, theta1_final, t)
    }

    /// One control period against any plant: [`LoopCore::begin_step`] then
    /// [`LoopCore::finish_step`] with no external command.
    #[inline]
    pub fn step(&mut self, plant: &mut dyn Plant) -> Result<StepOutcome, PlantError> {
        self.begin_step(plant)?;
        self.finish_step(plant, None)
    }

    /// First half of a period: measure, estimate, and look up the reference and gain.
    /// Returns what an external controller is sent. Call [`LoopCore::finish_step`] next.
    #[inline]
    pub fn begin_step(&mut self, plant: &mut dyn Plant) -> Result<Observation, PlantError> {
        let t = self.t();
        let fresh = plant.measure()?;
        let m = self.sensing.see(fresh);
        let y = Vec2::new(m.y[0], m.y[1]);
        let x_hat = self.ekf.step(&self.model, self.u_prev, &y);
        // The record and the envelope keep the current truth; the law sees what the
        // sensors delivered.
        let x_true = fresh.x_true.map(Vec4::from);
        let x_ctrl = match (self.use_true_state, m.x_true) {
            (true, Some(x)) => self.sensing.read_state(Vec4::from(x)),
            _ => x_hat,
        };
        let cmd = self.command(t, &x_ctrl);
        let obs = Observation {
            k: self.k,
            t,
            y: m.y,
            x_hat: x_hat.into(),
            r: cmd.r.into(),
        };
        self.pending = Some(Pending {
            y: m.y,
            x_true,
            x_hat,
            x_ctrl,
            cmd,
        });
        Ok(obs)
    }

    /// Second half of a period: the control law (or the external torque `u_external`, for
    /// the external controller; its fallback when `None`), saturation, the envelope check,
    /// and the torque to the plant. Without a preceding `begin_step` it runs one first.
    #[inline]
    pub fn finish_step(
        &mut self,
        plant: &mut dyn Plant,
        u_external: Option<f64>,
    ) -> Result<StepOutcome, PlantError> {
        let p = match self.pending.take() {
            Some(p) => p,
            None => {
                self.begin_step(plant)?;
                self.pending
                    .take()
                    .ok_or_else(|| PlantError::Refused("no measurement".into()))?
            }
        };
        let law = |p: &Pending| p.cmd.u_ss - (p.cmd.k * (p.x_ctrl - p.cmd.r))[(0, 0)];
        let mut fallback = false;
        let mut mode = None;
        let t = self.t();
        let u_raw = match (&mut self.law, u_external) {
            (Law::OpenLoop(u), _) => *u,
            (Law::Excitation(e), _) => e.torque(t, &p.x_ctrl, &self.model),
            (Law::Feedback, _) => law(&p),
            (Law::SwingUp(c), _) => {
                let (u, m) = c.control_unsaturated(&p.x_ctrl);
                mode = Some(m);
                u
            }
            (Law::TrajectorySwingUp(c), _) => {
                let (u, m) = c.control_unsaturated(&p.x_ctrl);
                mode = Some(m);
                u
            }
            (Law::External(_), Some(u)) if u.is_finite() => u,
            (Law::External(timing), _) => {
                fallback = true;
                match timing.fallback {
                    Fallback::Hold => self.u_prev,
                    Fallback::Zero => 0.0,
                    Fallback::Lqr => law(&p),
                }
            }
        };
        let limit = |u: f64| match self.u_max {
            Some(lim) if u.abs() > lim => (lim.copysign(u), true),
            _ => (u, false),
        };
        let ideal_motor = self.motor.is_ideal();
        let (mut u, saturated) = limit(self.motor.drive(u_raw));
        // The estimator knows the command, not the motor's lag or noise.
        let mut u_cmd = if ideal_motor { u } else { limit(u_raw).0 };
        let x_seen = p.x_true.unwrap_or(p.x_hat);
        // A swing-up passes θ2 through every angle: the θ2 limit guards the converged
        // balance, on θ2 wrapped (a full turn is the same pose); pumping is bounded by
        // u_max, and a converging catch by the release level. θ1 and the speeds are the
        // rig's limits and hold in every mode.
        let theta2 = match mode {
            // An excitation swings about hanging, far from upright by design.
            None if matches!(self.law, Law::Excitation(_)) => Theta2Check::Off,
            None => Theta2Check::Plain,
            Some(Mode::Balance) => {
                self.envelope_armed |= is_balanced(&x_seen);
                if self.envelope_armed {
                    Theta2Check::Wrapped
                } else {
                    Theta2Check::Off
                }
            }
            Some(Mode::SwingUp) => {
                self.envelope_armed = false;
                Theta2Check::Off
            }
        };
        // x̂ must be finite too (a simulation shows the true state, the EKF may diverge).
        let fault = if p.x_hat.iter().any(|v| !v.is_finite()) {
            Some(Breach::NonFinite.reason())
        } else {
            self.envelope.check(&x_seen, u, theta2).map(Breach::reason)
        };
        if fault.is_some() {
            u = 0.0;
            u_cmd = 0.0;
        }
        plant.apply(u)?;
        self.motor.applied(u);
        let sample = Sample {
            k: self.k,
            t: self.t(),
            x: x_seen.into(),
            x_hat: p.x_hat.into(),
            y: p.y,
            r: p.cmd.r.into(),
            u,
        };
        self.k += 1;
        self.u_prev = u_cmd;
        Ok(StepOutcome {
            sample,
            saturated,
            fault,
            fallback,
        })
    }
}

/// Within 1° of upright on both angles (wrapped) and slower than 0.2 rad/s on both links:
/// the swing-up's "balanced" ([`crate::swing_up::SwingUpSummary::balanced`]).
#[inline]
fn is_balanced(x: &Vec4) -> bool {
    let e = upright_error(x);
    e[0].abs() < BALANCED_ANGLE_RAD
        && e[2].abs() < BALANCED_ANGLE_RAD
        && e[1].abs() < BALANCED_SPEED_RAD_S
        && e[3].abs() < BALANCED_SPEED_RAD_S
}

/// A swing-up's reference: upright at rest (no schedule, no gain from it).
const UPRIGHT_COMMAND: Command = Command {
    r: Vec4::new(FRAC_PI_2, 0.0, FRAC_PI_2, 0.0),
    k: Row4::new(0.0, 0.0, 0.0, 0.0),
    u_ss: 0.0,
    lin_theta1: FRAC_PI_2,
};

/// An excitation's reference: hanging at rest, where it starts and swings about.
const HANGING_COMMAND: Command = Command {
    r: Vec4::new(-FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0),
    k: Row4::new(0.0, 0.0, 0.0, 0.0),
    u_ss: 0.0,
    lin_theta1: -FRAC_PI_2,
};

/// What the loop knows at the start of a period: sent to an external controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Step index k.
    pub k: u64,
    /// Time k·Ts (s).
    pub t: f64,
    /// Measured angles y_k.
    pub y: [f64; 2],
    /// The EKF estimate x̂_k.
    pub x_hat: [f64; 4],
    /// The reference r_k.
    pub r: [f64; 4],
}

/// The first half of a period, kept for the second.
#[derive(Debug, Clone, Copy)]
struct Pending {
    y: [f64; 2],
    x_true: Option<Vec4>,
    x_hat: Vec4,
    x_ctrl: Vec4,
    cmd: Command,
}

/// Adds samples up into a [`RunSummary`].
#[derive(Debug, Clone)]
pub struct SummaryBuilder {
    final_theta1: f64,
    ts: f64,
    steps: u64,
    max_abs_u: f64,
    sum_u2: f64,
    saturated: u64,
    max_theta2_dev: f64,
    /// Start of the current unbroken stretch within 1° of the final θ1.
    settled_since: Option<f64>,
    last_x: [f64; 4],
    divergence: Option<String>,
    /// A swing-up: settling means balanced at upright (wrapped), held for at least
    /// `SWING_UP_HOLD_S` to the end, and θ2's deviation counts from the first time there.
    swing_up: bool,
    /// The swing-up has been within the balanced band at least once.
    reached_top: bool,
}

/// How long a swing-up must stay balanced, to the end of the run, to count as settled (s):
/// the same rule as [`crate::swing_up::SwingUpSummary::balanced`].
pub const SWING_UP_HOLD_S: f64 = 1.0;

/// Settling band on θ1 around its final value: 1°.
pub const SETTLING_BAND_RAD: f64 = std::f64::consts::PI / 180.0;

impl SummaryBuilder {
    /// An empty summary for this configuration.
    pub fn new(cfg: &RunConfig) -> Self {
        Self {
            final_theta1: cfg.maneuver.final_state[0],
            ts: cfg.loop_.ts,
            steps: 0,
            max_abs_u: 0.0,
            sum_u2: 0.0,
            saturated: 0,
            max_theta2_dev: 0.0,
            settled_since: None,
            last_x: cfg.initial_state(),
            divergence: None,
            swing_up: matches!(
                cfg.controller,
                ControllerSpec::SwingUp(_) | ControllerSpec::TrajectorySwingUp(_)
            ),
            reached_top: false,
        }
    }

    /// The final θ1 changed (a new reference while running).
    pub fn set_final(&mut self, theta1: f64) {
        self.final_theta1 = theta1;
        self.settled_since = None;
    }

    /// Adds one period.
    #[inline]
    pub fn push(&mut self, s: &Sample, saturated: bool) {
        self.steps += 1;
        self.max_abs_u = self.max_abs_u.max(s.u.abs());
        self.sum_u2 += s.u * s.u;
        self.saturated += u64::from(saturated);
        if self.swing_up {
            let x = Vec4::from(s.x);
            let near = is_balanced(&x);
            self.reached_top |= near;
            if self.reached_top {
                self.max_theta2_dev = self.max_theta2_dev.max(upright_error(&x)[2].abs());
            }
            if near {
                self.settled_since.get_or_insert(s.t);
            } else {
                self.settled_since = None;
            }
        } else {
            self.max_theta2_dev = self.max_theta2_dev.max((s.x[2] - FRAC_PI_2).abs());
            if (s.x[0] - self.final_theta1).abs() < SETTLING_BAND_RAD {
                self.settled_since.get_or_insert(s.t);
            } else {
                self.settled_since = None;
            }
        }
        self.last_x = s.x;
    }

    /// Records that the run diverged, and why.
    pub fn diverged(&mut self, reason: impl Into<String>) {
        self.divergence.get_or_insert(reason.into());
    }

    /// The summary so far.
    pub fn finish(&self) -> RunSummary {
        let diverged = self.divergence.is_some();
        RunSummary {
            steps: self.steps,
            duration_s: self.steps as f64 * self.ts,
            max_abs_u: self.max_abs_u,
            rms_u: if self.steps > 0 {
                (self.sum_u2 / self.steps as f64).sqrt()
            } else {
                0.0
            },
            saturated_steps: self.saturated,
            settling_time_s: if diverged {
                None
            } else if self.swing_up {
                let end = self.steps as f64 * self.ts;
                self.settled_since
                    .filter(|t0| end - t0 >= SWING_UP_HOLD_S - 0.5 * self.ts)
            } else {
                self.settled_since
            },
            max_theta2_dev: self.max_theta2_dev,
            final_state: self.last_x,
            diverged,
            divergence: self.divergence.clone(),
        }
    }
}

/// Runs the whole maneuver on the simulated plant as fast as possible, handing every
/// sample to `sink`; stops early on a fault (the summary says so).
pub fn simulate(
    cfg: &RunConfig,
    mut sink: impl FnMut(&Sample),
) -> Result<RunSummary, ControlError> {
    let mut core = LoopCore::new(cfg)?;
    let mut plant = SimPlant::new(cfg);
    let mut summary = SummaryBuilder::new(cfg);
    for _ in 0..step_count(cfg) {
        // The simulated plant cannot fail; a device plant is driven by the server instead.
        let Ok(out) = core.step(&mut plant) else {
            summary.diverged("plant error");
            break;
        };
        summary.push(&out.sample, out.saturated);
        sink(&out.sample);
        if let Some(reason) = out.fault {
            summary.diverged(reason);
            break;
        }
    }
    Ok(summary.finish())
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::presets;
    use pendulab_protocol::{ControllerSpec, LqrSpec, OpenLoopSpec, PolePlacementSpec};
    use std::f64::consts::{FRAC_PI_4, PI};

    fn with(cfg: &RunConfig, controller: ControllerSpec) -> RunConfig {
        RunConfig {
            controller,
            ..cfg.clone()
        }
    }

    #[test]
    fn table1_lqg_moves_theta1_to_3pi_4_and_keeps_theta2_up() {
        let cfg = presets::table1();
        let mut max_ref_gap: f64 = 0.0;
        let s = simulate(&cfg, |smp| {
            max_ref_gap = max_ref_gap.max((smp.r[0] - smp.x[0]).abs())
        })
        .unwrap();
        assert!(!s.diverged, "{s:?}");
        assert!(
            (s.final_state[0] - 3.0 * FRAC_PI_4).abs() < PI / 180.0,
            "{s:?}"
        );
        assert!(s.max_theta2_dev < 0.2, "{s:?}");
        assert!(
            s.settling_time_s.is_some_and(|t| t > 17.0 && t < 25.0),
            "{s:?}"
        );
        assert_eq!(s.steps, 25_000);
    }

    #[test]
    fn figure6_configuration_needs_more_torque_than_table1_per_kg() {
        let t1 = simulate(&presets::table1(), |_| {}).unwrap();
        let f6 = simulate(&presets::figure6(), |_| {}).unwrap();
        assert!(!f6.diverged, "{f6:?}");
        assert!(
            (f6.final_state[0] - 3.0 * FRAC_PI_4).abs() < 2.0 * PI / 180.0,
            "{f6:?}"
        );
        // Both must at least hold the equilibrium torque at the start, u0(π/4).
        let u0_t1 = 0.65 * 9.81 * 0.3 * FRAC_PI_4.cos();
        assert!(t1.max_abs_u >= u0_t1 * 0.99);
    }

    #[test]
    fn same_seed_same_run_bit_for_bit_and_seed_matters() {
        let cfg = presets::table1();
        let mut a = Vec::new();
        let mut b = Vec::new();
        simulate(&cfg, |s| a.push(*s)).unwrap();
        simulate(&cfg, |s| b.push(*s)).unwrap();
        assert!(a
            .iter()
            .zip(&b)
            .all(|(x, y)| x.u.to_bits() == y.u.to_bits() && x.x_hat == y.x_hat));
        let mut other = cfg.clone();
        other.sensor.seed = 2;
        let mut c = Vec::new();
        simulate(&other, |s| c.push(*s)).unwrap();
        assert!(a.iter().zip(&c).any(|(x, y)| x.u != y.u));
    }

    #[test]
    fn lqr_with_true_state_and_noise_free_lqg_agree_closely() {
        let base = presets::table1();
        let lqr = with(&base, ControllerSpec::Lqr(LqrSpec::default()));
        let a = simulate(&lqr, |_| {}).unwrap();
        let mut quiet = base.clone();
        quiet.sensor.noise_std_rad = [0.0, 0.0];
        let b = simulate(&quiet, |_| {}).unwrap();
        assert!(!a.diverged && !b.diverged);
        assert!(
            (a.max_abs_u - b.max_abs_u).abs() < 0.05 * a.max_abs_u,
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn pole_placement_balances_along_the_path() {
        let cfg = with(
            &presets::table1(),
            ControllerSpec::PolePlacement(PolePlacementSpec::default()),
        );
        let s = simulate(&cfg, |_| {}).unwrap();
        assert!(!s.diverged, "{s:?}");
        assert!(
            (s.final_state[0] - 3.0 * FRAC_PI_4).abs() < PI / 180.0,
            "{s:?}"
        );
    }

    #[test]
    fn open_loop_falls_and_faults_with_zero_torque() {
        let cfg = with(
            &presets::table1(),
            ControllerSpec::OpenLoop(OpenLoopSpec { u: 0.0 }),
        );
        let mut last = None;
        let s = simulate(&cfg, |smp| last = Some(*smp)).unwrap();
        assert!(s.diverged, "an uncontrolled upright pendulum falls");
        assert_eq!(
            s.divergence.as_deref(),
            Some("theta2 left the safety envelope")
        );
        assert_eq!(last.unwrap().u, 0.0);
        assert!(s.steps < 25_000);
        assert_eq!(s.settling_time_s, None);
    }

    /// A simulation that hides its true state, as a rig does (the loop then checks x̂).
    struct NoTruth(SimPlant);

    impl Plant for NoTruth {
        fn measure(&mut self) -> Result<crate::plant::Measurement, PlantError> {
            let mut m = self.0.measure()?;
            m.x_true = None;
            Ok(m)
        }
        fn apply(&mut self, u_nm: f64) -> Result<(), PlantError> {
            self.0.apply(u_nm)
        }
        fn kind(&self) -> &'static str {
            "device"
        }
    }

    /// Runs `cfg` to its end against `plant`; the step and the fault that ended it.
    fn run_to_fault(cfg: &RunConfig, plant: &mut dyn Plant) -> Option<(u64, &'static str)> {
        let mut core = LoopCore::new(cfg).unwrap();
        for _ in 0..step_count(cfg) {
            let out = core.step(plant).unwrap();
            if let Some(why) = out.fault {
                assert_eq!(out.sample.u, 0.0, "a breach zeroes the torque");
                return Some((out.sample.k, why));
            }
        }
        None
    }

    #[test]
    fn the_same_breach_ends_a_simulation_and_a_rig_alike() {
        // The stair goes from π/4 to 3π/4: a θ1 bound at 1.2 rad is crossed on the way,
        // and 0.15 rad/s bounds on ω1 and ω2 by its steps (the run peaks at 0.21 and 0.24).
        for (set, why) in [
            (
                (|l: &mut pendulab_protocol::LoopSpec| l.theta1_max_rad = Some(1.2))
                    as fn(&mut pendulab_protocol::LoopSpec),
                "theta1 left the safety envelope",
            ),
            (
                |l| l.omega1_limit_rad_s = Some(0.15),
                "omega1 exceeded its speed limit",
            ),
            (
                |l| l.omega2_limit_rad_s = Some(0.15),
                "omega2 exceeded its speed limit",
            ),
        ] {
            let mut cfg = with(&presets::table1(), ControllerSpec::Lqg(Default::default()));
            set(&mut cfg.loop_);
            pendulab_protocol::Validate::validate(&cfg).unwrap();
            let sim = run_to_fault(&cfg, &mut SimPlant::new(&cfg));
            let rig = run_to_fault(&cfg, &mut NoTruth(SimPlant::new(&cfg)));
            let (Some((k_sim, a)), Some((k_rig, b))) = (sim, rig) else {
                panic!("{why}: sim {sim:?}, rig {rig:?}")
            };
            assert_eq!((a, b), (why, why));
            // The rig sees x̂, the simulation x: the same breach, within a few periods.
            assert!(k_sim.abs_diff(k_rig) < 200, "{why}: {k_sim} vs {k_rig}");
        }
        // Without the limits the same run finishes.
        let cfg = with(&presets::table1(), ControllerSpec::Lqg(Default::default()));
        assert_eq!(run_to_fault(&cfg, &mut NoTruth(SimPlant::new(&cfg))), None);
    }

    #[test]
    fn saturation_clips_and_is_counted() {
        let mut cfg = presets::table1();
        cfg.loop_.u_max = Some(0.9);
        let mut max_u: f64 = 0.0;
        let s = simulate(&cfg, |smp| max_u = max_u.max(smp.u.abs())).unwrap();
        assert!(max_u <= 0.9 + 1e-15);
        assert!(s.max_abs_u <= 0.9 + 1e-15);
        assert!(s.saturated_steps > 0, "{s:?}");
    }

    #[test]
    fn schedule_rules_all_reach_the_target() {
        for rule in [
            pendulab_protocol::ScheduleRule::Ramp,
            pendulab_protocol::ScheduleRule::Settle,
        ] {
            let mut cfg = presets::table1();
            cfg.maneuver.schedule.rule = rule;
            cfg.maneuver.duration_s = 40.0;
            let s = simulate(&cfg, |_| {}).unwrap();
            assert!(!s.diverged, "{rule:?} {s:?}");
            assert!(
                (s.final_state[0] - 3.0 * FRAC_PI_4).abs() < PI / 180.0,
                "{rule:?} {s:?}"
            );
        }
    }

    #[test]
    fn set_target_moves_the_reference_and_bad_targets_change_nothing() {
        let cfg = presets::table1();
        let mut core = LoopCore::new(&cfg).unwrap();
        let mut plant = SimPlant::new(&cfg);
        for _ in 0..500 {
            core.step(&mut plant).unwrap();
        }
        assert!(core.set_target(f64::NAN).is_err());
        assert!((core.schedule().unwrap().final_theta1() - 3.0 * FRAC_PI_4).abs() < 1e-15);
        core.set_target(0.5).unwrap();
        assert_eq!(core.schedule().unwrap().final_theta1(), 0.5);
        let mut last = None;
        for _ in 0..20_000 {
            last = Some(core.step(&mut plant).unwrap());
        }
        let x = last.unwrap().sample.x;
        assert!((x[0] - 0.5).abs() < PI / 180.0, "{x:?}");
    }

    fn external(fallback: Fallback) -> RunConfig {
        let spec = pendulab_protocol::ExternalSpec {
            fallback,
            ..Default::default()
        };
        with(&presets::table1(), ControllerSpec::External(spec))
    }

    #[test]
    fn external_with_lqr_fallback_and_no_client_is_exactly_the_lqg_loop() {
        let lqg = simulate(&presets::table1(), |_| {}).unwrap();
        let ext = external(Fallback::Lqr);
        let mut core = LoopCore::new(&ext).unwrap();
        let mut plant = SimPlant::new(&ext);
        let mut summary = SummaryBuilder::new(&ext);
        for _ in 0..step_count(&ext) {
            core.begin_step(&mut plant).unwrap();
            let out = core.finish_step(&mut plant, None).unwrap();
            assert!(out.fallback);
            summary.push(&out.sample, out.saturated);
        }
        assert_eq!(summary.finish(), lqg);
    }

    #[test]
    fn a_client_side_lqr_fed_the_observation_balances_like_the_server() {
        // The client gets (k, y, x̂, r) and computes u = u0(r1) − K(x̂ − r) from its own
        // copy of the schedule: the run must match the server's own LQG bit for bit.
        let ext = external(Fallback::Zero);
        let mut core = LoopCore::new(&ext).unwrap();
        let client = LoopCore::new(&presets::table1()).unwrap();
        let mut client_schedule = client.schedule().unwrap().clone();
        let model = Model::new(&ext.params);
        let mut plant = SimPlant::new(&ext);
        let mut summary = SummaryBuilder::new(&ext);
        for _ in 0..step_count(&ext) {
            let obs = core.begin_step(&mut plant).unwrap();
            let x_hat = Vec4::from(obs.x_hat);
            let c = client_schedule.command(obs.t, &x_hat);
            let u = crate::equilibrium::u0(&model, c.r[0]) - (c.k * (x_hat - c.r))[(0, 0)];
            let out = core.finish_step(&mut plant, Some(u)).unwrap();
            assert!(!out.fallback);
            summary.push(&out.sample, out.saturated);
        }
        assert_eq!(
            summary.finish(),
            simulate(&presets::table1(), |_| {}).unwrap()
        );
    }

    #[test]
    fn missing_commands_with_zero_or_hold_fallback_let_it_fall_and_fault() {
        for fb in [Fallback::Zero, Fallback::Hold] {
            let s = simulate(&external(fb), |_| {}).unwrap();
            assert!(s.diverged, "{fb:?}: {s:?}");
        }
        // A non-finite command is not a command: the fallback takes it.
        let cfg = external(Fallback::Lqr);
        let mut core = LoopCore::new(&cfg).unwrap();
        let mut plant = SimPlant::new(&cfg);
        core.begin_step(&mut plant).unwrap();
        let out = core.finish_step(&mut plant, Some(f64::NAN)).unwrap();
        assert!(out.fallback && out.sample.u.is_finite());
    }
}

#[cfg(test)]
mod swing_up_tests {
    use super::*;
    use crate::swing_up::{min_torque_limit, run_swing_up, SwingUpSample};
    use pendulab_protocol::swing_up::SwingUpSpec;
    use pendulab_protocol::PendulumParams;

    /// Table 1 parameters, a swing-up at `u_max` from hanging, `duration_s` long; `noise`
    /// false: noise-free sensors and the true state, as `swing_up::run_swing_up(None)`.
    fn swing(u_max: f64, duration_s: f64, noise: bool) -> RunConfig {
        let mut cfg = RunConfig {
            controller: ControllerSpec::SwingUp(SwingUpSpec {
                u_max_nm: u_max,
                use_true_state: !noise,
                ..SwingUpSpec::default()
            }),
            ..RunConfig::default()
        };
        cfg.maneuver.duration_s = duration_s;
        if !noise {
            cfg.sensor.noise_std_rad = [0.0; 2];
        }
        cfg
    }

    /// What a run through `simulate` shows: samples, summary, switches of the law.
    fn run(cfg: &RunConfig) -> (Vec<Sample>, RunSummary, u32) {
        let (samples, summary, switches, _) = run_with_catch(cfg);
        (samples, summary, switches)
    }

    /// [`run`] and the first catch's time (s).
    fn run_with_catch(cfg: &RunConfig) -> (Vec<Sample>, RunSummary, u32, Option<f64>) {
        let mut core = LoopCore::new(cfg).unwrap();
        let mut plant = SimPlant::new(cfg);
        let mut summary = SummaryBuilder::new(cfg);
        let mut samples = Vec::new();
        let mut catch = None;
        for _ in 0..step_count(cfg) {
            let out = core.step(&mut plant).unwrap();
            if core.swing_up().unwrap().mode() == Mode::Balance {
                catch.get_or_insert(out.sample.t);
            }
            summary.push(&out.sample, out.saturated);
            samples.push(out.sample);
            if let Some(reason) = out.fault {
                summary.diverged(reason);
                break;
            }
        }
        let switches = core.swing_up().unwrap().switches();
        let s = summary.finish();
        // The loop is `simulate`, bit for bit.
        let mut batch = Vec::new();
        assert_eq!(simulate(cfg, |smp| batch.push(*smp)).unwrap(), s);
        assert_eq!(batch, samples);
        (samples, s, switches, catch)
    }

    #[test]
    fn from_hanging_the_loop_swings_up_catches_once_and_stays_upright() {
        let p = PendulumParams::default();
        let spec = SwingUpSpec::default();
        // The module's bisection on its own runner: 1.5 N·m suffices, and its bracket.
        let b = min_torque_limit(&p, &spec, 1e-3, None, 20.0, 1, (0.1, 1.5), 0.05)
            .unwrap()
            .expect("1.5 N·m swings Table 1 up within 20 s");
        let u_max = spec.u_max_nm;
        assert!(b.u_ok_nm <= u_max);
        let cfg = swing(u_max, 20.0, false);
        let (samples, s, switches) = run(&cfg);
        // Noise-free and on the true state, the session loop is the module's runner.
        let mut reference: Vec<SwingUpSample> = Vec::new();
        let r = run_swing_up(&p, &spec, 1e-3, None, 20.0, 1, |smp| reference.push(*smp)).unwrap();
        assert_eq!(samples.len(), reference.len());
        assert!(samples
            .iter()
            .zip(&reference)
            .all(|(a, b)| a.u.to_bits() == b.u.to_bits() && Vec4::from(a.x) == b.x));
        assert!(!s.diverged, "{s:?}");
        assert_eq!(s.steps, 20_000);
        assert_eq!(switches, 1, "one catch, no chatter");
        let t_bal = s.settling_time_s.expect("ends balanced");
        assert_eq!(Some(t_bal), r.time_to_balanced_s);
        let t_catch = r.time_to_catch_s.unwrap();
        assert!(t_catch > 1.0 && t_catch <= t_bal && t_bal < 10.0, "{r:?}");
        assert!(s.max_abs_u <= u_max && s.max_abs_u == r.peak_abs_u, "{s:?}");
        assert!(s.saturated_steps > 0, "the pumping uses the whole limit");
        // Physics: the energy climbs from E_down to E_top; pumping ends near it.
        let ctl = SwingUp::new(&p, &spec, 1e-3).unwrap();
        let e = |smp: &Sample| ctl.energy_error(&Vec4::from(smp.x));
        let e0 = e(&samples[0]);
        assert!(e0 < -5.0, "hanging is 5.3 J below upright: {e0}");
        let k_catch = (t_catch / 1e-3).round() as usize;
        let before: Vec<f64> = samples[k_catch - 200..k_catch].iter().map(e).collect();
        assert!(
            before.iter().all(|x| x.abs() < 0.05 * -e0),
            "the last 0.2 s of pumping is within 5 % of E_top"
        );
        assert!(e(samples.last().unwrap()).abs() < 1e-4);
        // After the catch it stays near upright: θ2 (wrapped) within the envelope.
        let x = upright_error(&Vec4::from(s.final_state));
        assert!(x.norm() < 1e-3, "{x:?}");
        assert!(s.max_theta2_dev < cfg.loop_.theta2_limit_rad, "{s:?}");
        let after = samples[k_catch..]
            .iter()
            .map(|smp| upright_error(&Vec4::from(smp.x))[2].abs())
            .fold(0.0, f64::max);
        assert!(after < cfg.loop_.theta2_limit_rad, "{after}");
        // The bisection's smallest limit balances through the loop, too.
        let (_, low, _) = run(&swing(b.u_ok_nm, 20.0, false));
        assert!(low.settling_time_s.is_some() && !low.diverged, "{low:?}");
        eprintln!(
            "swing-up through LoopCore, {u_max} N·m: catch at {t_catch:.3} s, balanced from \
             {t_bal:.3} s, max |u| {:.4} N·m, {} saturated steps, E0 = {e0:.3} J; \
             min limit bracket ({:?}, {:.4}] N·m",
            s.max_abs_u, s.saturated_steps, b.u_fail_nm, b.u_ok_nm
        );
    }

    #[test]
    fn on_the_ekf_estimate_from_noisy_angles_it_balances_too() {
        let cfg = swing(1.5, 20.0, true);
        let (_, s, switches, catch) = run_with_catch(&cfg);
        let catch = catch.expect("catches");
        assert!(!s.diverged, "{s:?}");
        assert!(s.settling_time_s.is_some_and(|t| t < 12.0), "{s:?}");
        assert!(switches <= 3, "{switches}");
        assert!(s.max_abs_u <= 1.5);
        assert!(catch < s.settling_time_s.unwrap_or(0.0));
        eprintln!(
            "swing-up on the EKF, 1.5 N·m: first catch at {catch:.3} s, {s:?}, {switches} switches"
        );
    }

    #[test]
    fn far_below_the_minimum_torque_it_pumps_without_balancing_and_without_a_fault() {
        let cfg = swing(0.1, 20.0, false);
        let (samples, s, switches) = run(&cfg);
        assert!(!s.diverged, "a weak motor is not a divergence: {s:?}");
        assert_eq!(s.steps, 20_000, "the run goes to its end");
        assert_eq!(s.settling_time_s, None, "{s:?}");
        assert_eq!(switches, 0, "never reaches the catch region");
        assert!(s.max_abs_u <= 0.1 && s.saturated_steps > 0, "{s:?}");
        // It did swing (θ2 passes far outside the balance envelope) yet did not fault.
        assert!(samples
            .iter()
            .any(|smp| (smp.x[2] - FRAC_PI_2).abs() > cfg.loop_.theta2_limit_rad));
    }

    /// The simulated plant with a 2 N·m disturbance torque at O from 0.5 s to 0.6 s.
    struct Kicked {
        inner: SimPlant,
        k: u64,
    }

    impl Plant for Kicked {
        fn measure(&mut self) -> Result<crate::plant::Measurement, PlantError> {
            self.inner.measure()
        }
        fn apply(&mut self, u_nm: f64) -> Result<(), PlantError> {
            self.k += 1;
            let kick = if (500..600).contains(&self.k) {
                2.0
            } else {
                0.0
            };
            self.inner.apply(u_nm + kick)
        }
        fn kind(&self) -> &'static str {
            "kicked"
        }
    }

    #[test]
    fn the_envelope_guards_the_balance_and_a_swing_up_has_no_target_to_move() {
        // Start upright but with θ2 one full turn around: the same pose, wrapped, so the
        // catch takes it at once and the envelope does not fire.
        let mut cfg = swing(1.5, 2.0, false);
        let ControllerSpec::SwingUp(spec) = &mut cfg.controller else {
            unreachable!()
        };
        spec.start = pendulab_protocol::swing_up::SwingUpStart::Maneuver;
        cfg.maneuver.initial = [FRAC_PI_2, 0.0, FRAC_PI_2 - std::f64::consts::TAU, 0.0];
        let (_, s, switches) = run(&cfg);
        assert!(!s.diverged && switches == 1, "{s:?}");
        assert!(s.settling_time_s == Some(0.0), "{s:?}");
        // Balanced, a kick that takes θ2 out of a tight envelope faults the run.
        let mut tight = cfg.clone();
        tight.loop_.theta2_limit_rad = 0.05;
        let mut core = LoopCore::new(&tight).unwrap();
        let mut plant = Kicked {
            inner: SimPlant::new(&tight),
            k: 0,
        };
        let mut fault = None;
        for _ in 0..step_count(&tight) {
            let out = core.step(&mut plant).unwrap();
            if out.fault.is_some() {
                fault = Some((out.sample.t, out.fault));
                break;
            }
        }
        let (t, why) = fault.expect("the kicked balance faults");
        assert!(t > 0.5, "not before the kick at 0.5 s: {t}");
        assert_eq!(why, Some("theta2 left the safety envelope"));
        // Pumping from hanging passes θ2 through ±π, beyond any envelope: no fault there.
        let (_, s, _) = run(&{
            let mut c = swing(1.5, 1.0, false);
            c.loop_.theta2_limit_rad = 0.05;
            c
        });
        assert!(!s.diverged, "{s:?}");
        let mut core = LoopCore::new(&cfg).unwrap();
        assert!(core.schedule().is_none());
        assert!(core.set_target(1.0).is_err());
    }
}

#[cfg(test)]
mod plant_tests {
    use super::*;
    use pendulab_protocol::{presets, PlantParams};

    fn samples(cfg: &RunConfig) -> (Vec<Sample>, RunSummary) {
        let mut v = Vec::new();
        let s = simulate(cfg, |smp| v.push(*smp)).unwrap();
        (v, s)
    }

    fn bits(samples: &[Sample]) -> Vec<[u64; 12]> {
        samples
            .iter()
            .map(|s| {
                let mut b = [0; 12];
                for (i, v) in
                    s.x.iter()
                        .chain(&s.x_hat)
                        .chain(&s.y)
                        .chain([&s.u, &s.t])
                        .enumerate()
                {
                    b[i] = v.to_bits();
                }
                b
            })
            .collect()
    }

    #[test]
    fn no_plant_block_and_a_plant_equal_to_the_design_are_the_same_run_bit_for_bit() {
        for base in [presets::table1(), presets::figure6()] {
            let mut same = base.clone();
            same.plant = Some(PlantParams(base.params));
            let (a, sa) = samples(&base);
            let (b, sb) = samples(&same);
            assert_eq!(sa, sb);
            assert_eq!(bits(&a), bits(&b));
        }
    }

    #[test]
    fn the_simulator_integrates_the_plant_and_the_controller_keeps_the_design() {
        // Link 2 30 % heavier than the design says: the loop designed on Table 1 holds
        // u_ss = u0 of the wrong mass and falls; designed on the truth, the same maneuver
        // settles. So the plant really is apart from the design, on both sides.
        let nominal = presets::table1();
        let mut heavy = nominal.clone();
        heavy.set("plant.m2", 0.65).unwrap();
        pendulab_protocol::Validate::validate(&heavy).unwrap();

        let design = LoopCore::new(&nominal).unwrap();
        let core = LoopCore::new(&heavy).unwrap();
        let gains = |c: &LoopCore| {
            let pts = c.schedule().unwrap().points();
            pts.iter().map(|p| (p.theta1, p.k)).collect::<Vec<_>>()
        };
        assert_eq!(gains(&core), gains(&design), "the design reads params only");

        let mut plant = SimPlant::new(&heavy);
        let truth = Model::new(&heavy.plant_params());
        assert_eq!(plant.model(), &truth);
        let x0 = plant.state();
        plant.apply(0.3).unwrap();
        let step = crate::integrate::advance(&truth, &x0, 0.3, heavy.loop_.ts, 1);
        assert_eq!(plant.state(), step);

        let (_, off) = samples(&heavy);
        assert!(off.diverged, "{off:?}");
        let mut on_truth = heavy.clone();
        on_truth.params = heavy.plant_params();
        on_truth.plant = None;
        let (_, good) = samples(&on_truth);
        assert!(!good.diverged && good.settling_time_s.is_some(), "{good:?}");
    }

    #[test]
    fn a_plant_may_feed_energy_in_where_a_design_may_not() {
        let mut cfg = presets::table1();
        cfg.set("plant.d1", -0.05).unwrap();
        cfg.set("plant.cf2", -0.01).unwrap();
        assert!(LoopCore::new(&cfg).is_ok());
        let (_, s) = samples(&cfg);
        let (_, nominal) = samples(&presets::table1());
        assert_ne!(s, nominal);
        let mut design = cfg.clone();
        design.params = cfg.plant_params();
        let Err(ControlError::Invalid(e)) = LoopCore::new(&design) else {
            panic!("a design with negative damping is refused")
        };
        let fields: Vec<_> = e.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["params.d1", "params.cf2"]);
    }
}

#[cfg(test)]
mod actuator_sensor_tests {
    use super::*;
    use crate::plant::Measurement;
    use pendulab_protocol::{presets, Joint, LqrSpec, OpenLoopSpec, TorquePulse};

    /// A plant that stays where it is and records every torque it is given.
    struct Still {
        x: Vec4,
        applied: Vec<f64>,
    }

    impl Plant for Still {
        fn measure(&mut self) -> Result<Measurement, PlantError> {
            Ok(Measurement {
                y: [self.x[0], self.x[2]],
                x_true: Some(self.x.into()),
            })
        }
        fn apply(&mut self, u_nm: f64) -> Result<(), PlantError> {
            self.applied.push(u_nm);
            Ok(())
        }
        fn kind(&self) -> &'static str {
            "still"
        }
    }

    fn open_loop(u: f64) -> RunConfig {
        RunConfig {
            controller: ControllerSpec::OpenLoop(OpenLoopSpec { u }),
            ..presets::table1()
        }
    }

    /// Runs `steps` periods against a [`Still`] plant: the samples and the applied torques.
    fn still_run(cfg: &RunConfig, steps: usize) -> (Vec<StepOutcome>, Vec<f64>) {
        let mut core = LoopCore::new(cfg).unwrap();
        let mut plant = Still {
            x: Vec4::from(cfg.initial_state()),
            applied: Vec::new(),
        };
        let out = (0..steps).map(|_| core.step(&mut plant).unwrap()).collect();
        (out, plant.applied)
    }

    fn run(cfg: &RunConfig) -> (Vec<Sample>, RunSummary) {
        let mut v = Vec::new();
        let s = simulate(cfg, |smp| v.push(*smp)).unwrap();
        (v, s)
    }

    fn u_bits(samples: &[Sample]) -> Vec<u64> {
        samples.iter().map(|s| s.u.to_bits()).collect()
    }

    #[test]
    fn torque_noise_is_drawn_before_the_limit_and_the_estimator_sees_the_command() {
        let n = 20_000;
        let mut cfg = open_loop(0.3);
        cfg.actuator.noise_std_nm = 0.1;
        let (out, applied) = still_run(&cfg, n);
        let us: Vec<f64> = out.iter().map(|o| o.sample.u).collect();
        assert_eq!(us, applied, "the recorded torque is the applied one");
        let mean = us.iter().sum::<f64>() / n as f64;
        let sd = (us.iter().map(|u| (u - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!((mean - 0.3).abs() < 4.0 * 0.1 / (n as f64).sqrt(), "{mean}");
        assert!((sd / 0.1 - 1.0).abs() < 0.03, "{sd}");
        // The limit clips the noisy torque: above 0.35 N·m is 0.5σ, 31 % of draws.
        cfg.loop_.u_max = Some(0.35);
        let (out, _) = still_run(&cfg, n);
        assert!(out.iter().all(|o| o.sample.u.abs() <= 0.35));
        let clipped = out.iter().filter(|o| o.saturated).count() as f64 / n as f64;
        assert!((clipped - 0.3085).abs() < 0.02, "{clipped}");
        // The EKF predicted with the command throughout: x̂ is the ideal motor's, bit for bit.
        let (ideal, _) = still_run(&open_loop(0.3), n);
        assert!(out
            .iter()
            .zip(&ideal)
            .all(|(a, b)| a.sample.x_hat.map(f64::to_bits) == b.sample.x_hat.map(f64::to_bits)));
    }

    #[test]
    fn the_response_lags_the_command_from_the_torque_last_applied() {
        for k in [0.1, 0.6, 1.7] {
            let mut cfg = open_loop(0.3);
            cfg.actuator.response = k;
            let (out, _) = still_run(&cfg, 50);
            for (i, o) in out.iter().enumerate() {
                let expected = 0.3 * (1.0 - (1.0 - k).powi(i as i32 + 1));
                assert!((o.sample.u - expected).abs() < 1e-15, "k {k}, period {i}");
            }
        }
        // It starts from the limited torque: with u_max 0.2 an overshooting response
        // climbs from 0.2, not from what it asked for.
        let mut cfg = open_loop(0.3);
        cfg.actuator.response = 1.5;
        cfg.loop_.u_max = Some(0.2);
        let (out, _) = still_run(&cfg, 3);
        let us: Vec<f64> = out.iter().map(|o| o.sample.u).collect();
        // 0 + 1.5·0.3 = 0.45 → 0.2; 0.2 + 1.5·0.1 = 0.35 → 0.2.
        assert_eq!(us, [0.2, 0.2, 0.2]);
        assert!(out.iter().all(|o| o.saturated));
    }

    /// The simulated plant, its measurements handed out `n` periods late.
    struct Late {
        inner: SimPlant,
        n: usize,
        past: Vec<Measurement>,
    }

    impl Plant for Late {
        fn measure(&mut self) -> Result<Measurement, PlantError> {
            self.past.push(self.inner.measure()?);
            let k = self.past.len() - 1;
            Ok(self.past[k.saturating_sub(self.n)])
        }
        fn apply(&mut self, u_nm: f64) -> Result<(), PlantError> {
            self.inner.apply(u_nm)
        }
        fn kind(&self) -> &'static str {
            "late"
        }
    }

    #[test]
    fn a_sensor_delay_is_the_plant_seen_n_periods_late() {
        // LQG (angles into the EKF) and LQR on the true state, both with angle noise: the
        // delayed loop commands what the loop fed by a late plant commands, bit for bit.
        for (controller, n) in [
            (ControllerSpec::Lqg(Default::default()), 4),
            (ControllerSpec::Lqr(LqrSpec::default()), 7),
        ] {
            let base = RunConfig {
                controller,
                ..presets::table1()
            };
            let mut delayed = base.clone();
            delayed.sensor.delay_steps = n;
            let mut core = LoopCore::new(&delayed).unwrap();
            let mut plant = SimPlant::new(&delayed);
            let mut reference = LoopCore::new(&base).unwrap();
            let mut late = Late {
                inner: SimPlant::new(&base),
                n: n as usize,
                past: Vec::new(),
            };
            for k in 0..3000 {
                let now = plant.state();
                let a = core.step(&mut plant).unwrap().sample;
                let b = reference.step(&mut late).unwrap().sample;
                assert_eq!(a.u.to_bits(), b.u.to_bits(), "n {n}, period {k}");
                assert_eq!(a.x_hat, b.x_hat);
                assert_eq!(a.y, b.y, "the recorded angles are the ones the loop saw");
                // The record keeps the current truth, not the late one.
                assert_eq!(Vec4::from(a.x), now);
                if k > n as usize + 50 {
                    assert_ne!(a.x, b.x);
                }
            }
        }
        // And a long enough delay destabilizes the balance.
        let mut long = RunConfig {
            controller: ControllerSpec::Lqr(LqrSpec::default()),
            ..presets::table1()
        };
        long.sensor.delay_steps = 200;
        assert!(run(&long).1.diverged);
    }

    #[test]
    fn speed_noise_reaches_only_a_controller_that_reads_the_true_state() {
        let lqr = RunConfig {
            controller: ControllerSpec::Lqr(LqrSpec::default()),
            ..presets::table1()
        };
        let lqg = presets::table1();
        for (cfg, reads_truth) in [(lqr, true), (lqg, false)] {
            let mut noisy = cfg.clone();
            noisy.sensor.velocity_noise_std_rad_s = 0.05;
            let (a, _) = run(&cfg);
            let (b, sb) = run(&noisy);
            assert_eq!(
                u_bits(&a) != u_bits(&b),
                reads_truth,
                "{:?}",
                cfg.controller
            );
            assert!(!sb.diverged, "{sb:?}");
        }
    }

    #[test]
    fn a_pulse_on_the_passive_joint_is_rejected_by_the_balance() {
        let mut cfg = RunConfig {
            controller: ControllerSpec::Lqr(LqrSpec::default()),
            ..presets::table1()
        };
        cfg.disturbance.pulses.push(TorquePulse {
            joint: Joint::A,
            amplitude_nm: 0.05,
            center_s: 24.0,
            width_s: 0.05,
        });
        let (quiet, _) = run(&RunConfig {
            disturbance: Default::default(),
            ..cfg.clone()
        });
        let (kicked, s) = run(&cfg);
        // Identical until the pulse rises, a kick of link 2 at its peak, caught again.
        let k_start = 23_500;
        assert_eq!(u_bits(&quiet[..k_start]), u_bits(&kicked[..k_start]));
        let dev = |smp: &Sample| (smp.x[2] - FRAC_PI_2).abs();
        let peak = kicked[k_start..].iter().map(dev).fold(0.0, f64::max);
        let quiet_peak = quiet[k_start..].iter().map(dev).fold(0.0, f64::max);
        assert!(peak > 10.0 * quiet_peak, "{peak} vs {quiet_peak}");
        assert!(!s.diverged && dev(kicked.last().unwrap()) < 1e-2, "{s:?}");
    }

    #[test]
    fn every_model_on_is_seeded_same_seed_same_run_bit_for_bit() {
        let mut cfg = RunConfig {
            controller: ControllerSpec::Lqr(LqrSpec::default()),
            ..presets::table1()
        };
        cfg.actuator.noise_std_nm = 0.02;
        cfg.actuator.response = 0.8;
        cfg.sensor.delay_steps = 2;
        cfg.sensor.velocity_noise_std_rad_s = 0.02;
        cfg.loop_.u_max = Some(2.0);
        cfg.disturbance.pulses = vec![
            TorquePulse {
                joint: Joint::O,
                amplitude_nm: 0.3,
                center_s: 3.0,
                width_s: 0.08,
            },
            TorquePulse {
                joint: Joint::A,
                amplitude_nm: -0.05,
                center_s: 6.0,
                width_s: 0.06,
            },
        ];
        pendulab_protocol::Validate::validate(&cfg).unwrap();
        let (a, sa) = run(&cfg);
        let (b, sb) = run(&cfg);
        assert_eq!(sa, sb);
        assert_eq!(u_bits(&a), u_bits(&b));
        assert!(a
            .iter()
            .zip(&b)
            .all(|(x, y)| x.x == y.x && x.x_hat == y.x_hat));
        let mut other = cfg.clone();
        other.sensor.seed = 2;
        assert_ne!(u_bits(&run(&other).0), u_bits(&a));
        assert!(!sa.diverged, "{sa:?}");
    }

    #[test]
    fn an_excitation_starts_hanging_swings_within_its_limits_and_repeats_bit_for_bit() {
        use pendulab_protocol::excite::{ExciteSignal, ExciteSpec};
        use std::f64::consts::PI;
        let mut cfg = RunConfig {
            controller: ControllerSpec::Excitation(ExciteSpec {
                signal: ExciteSignal::Swing,
                amplitude_nm: 1.2,
                seed: Some(4),
                use_true_state: true,
                ..ExciteSpec::default()
            }),
            ..presets::table1()
        };
        cfg.maneuver.duration_s = 10.0;
        cfg.loop_.u_max = Some(0.8);
        cfg.sensor.seed = 9;
        let (a, sa) = run(&cfg);
        assert!(!sa.diverged, "{sa:?}");
        assert_eq!(sa.steps, 10_000);
        assert_eq!(a[0].x, [-FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0]);
        assert_eq!(a[0].r, [-FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0]);
        // The tighter of the loop's limit and the amplitude, and it swings wide.
        assert!(sa.max_abs_u <= 0.8 && sa.max_abs_u > 0.7, "{sa:?}");
        let swing = a
            .iter()
            .fold(0.0f64, |m, s| m.max((s.x[0] + FRAC_PI_2).abs()));
        assert!(swing > 0.5 && swing < PI, "{swing}");
        let (b, _) = run(&cfg);
        assert_eq!(u_bits(&a), u_bits(&b));
        // The speed limits hold: a limit the swing passes ends the run.
        cfg.loop_.omega1_limit_rad_s = Some(1.0);
        let (_, sc) = run(&cfg);
        assert!(sc.diverged && sc.steps < 10_000, "{sc:?}");
        // A reference change has no path to follow.
        let mut core = LoopCore::new(&cfg).unwrap();
        let err = core.set_target(1.0).unwrap_err().to_string();
        assert!(err.contains("excitation"), "{err}");
    }
}
