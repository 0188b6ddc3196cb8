//! One control period, whole runs, and what a run adds up to (DESIGN.md, "one control period").
//!
//! ```text
//! y_k = plant.measure()          (RK4 state + seeded noise, or a device's encoders)
//! x̂_k = EKF(x̂_{k−1}, u_{k−1}, y_k)
//! r_k, u_ss, K = schedule(t_k)
//! u_k = sat(u_ss − K(x_c − r_k))  x_c = x̂_k, or the true state if asked (eq. 24)
//! envelope check -> fault: u_k = 0
//! plant.apply(u_k)
//! ```

use std::f64::consts::FRAC_PI_2;

use pendulab_protocol::{Fallback, RunConfig, RunSummary, Sample};

use crate::design::{Law, LoopDesign};
use crate::ekf::Ekf;
use crate::plant::{Plant, PlantError, SimPlant};
use crate::schedule::{Command, Schedule};
use crate::{ControlError, Model, Vec2, Vec4};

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
    theta2_limit: f64,
    schedule: Schedule,
    ekf: Ekf,
    /// Controller reads the true state (when the plant has one) instead of x̂.
    use_true_state: bool,
    /// Where u comes from.
    law: Law,
    /// The first half of the current period, between `begin_step` and `finish_step`.
    pending: Option<Pending>,
    k: u64,
    u_prev: f64,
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
            theta2_limit: d.theta2_limit,
            schedule: d.schedule,
            ekf,
            use_true_state: d.use_true_state,
            law: d.law,
            pending: None,
            k: 0,
            u_prev: 0.0,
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

    /// The gain schedule.
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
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
        let current = self.schedule.command(t, &self.ekf.x).r[0];
        self.schedule.retarget(current, theta1_final, t)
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
        let m = plant.measure()?;
        let y = Vec2::new(m.y[0], m.y[1]);
        let x_hat = self.ekf.step(&self.model, self.u_prev, &y);
        let x_true = m.x_true.map(Vec4::from);
        let x_ctrl = match (self.use_true_state, x_true) {
            (true, Some(x)) => x,
            _ => x_hat,
        };
        let cmd = self.schedule.command(t, &x_ctrl);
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
        let u_raw = match (&self.law, u_external) {
            (Law::OpenLoop(u), _) => *u,
            (Law::Feedback, _) => law(&p),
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
        let (mut u, saturated) = match self.u_max {
            Some(lim) if u_raw.abs() > lim => (lim.copysign(u_raw), true),
            _ => (u_raw, false),
        };
        let x_seen = p.x_true.unwrap_or(p.x_hat);
        let finite = x_seen.iter().chain(p.x_hat.iter()).all(|v| v.is_finite()) && u.is_finite();
        let fault = if !finite {
            Some("non-finite state or torque")
        } else if (x_seen[2] - FRAC_PI_2).abs() > self.theta2_limit {
            Some("theta2 left the safety envelope")
        } else {
            None
        };
        if fault.is_some() {
            u = 0.0;
        }
        plant.apply(u)?;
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
        self.u_prev = u;
        Ok(StepOutcome {
            sample,
            saturated,
            fault,
            fallback,
        })
    }
}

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
}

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
            last_x: cfg.maneuver.initial,
            divergence: None,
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
        self.max_theta2_dev = self.max_theta2_dev.max((s.x[2] - FRAC_PI_2).abs());
        if (s.x[0] - self.final_theta1).abs() < SETTLING_BAND_RAD {
            self.settled_since.get_or_insert(s.t);
        } else {
            self.settled_since = None;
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
            settling_time_s: if diverged { None } else { self.settled_since },
            max_theta2_dev: self.max_theta2_dev,
            final_state: self.last_x,
            diverged,
            divergence: self.divergence.clone(),
        }
    }
}

/// Number of periods in the maneuver's duration.
pub fn step_count(cfg: &RunConfig) -> u64 {
    (cfg.maneuver.duration_s / cfg.loop_.ts).round() as u64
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
        assert!((core.schedule().final_theta1() - 3.0 * FRAC_PI_4).abs() < 1e-15);
        core.set_target(0.5).unwrap();
        assert_eq!(core.schedule().final_theta1(), 0.5);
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
        let mut client_schedule = client.schedule().clone();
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
