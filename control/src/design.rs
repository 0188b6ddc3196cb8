//! [`LoopDesign`]: a [`RunConfig`] resolved once into everything a control loop needs —
//! the model, the designed gain schedule, the estimator, the law and its limits, the
//! external controller's timing. The controller spec is interpreted here and nowhere else:
//! the loop ([`crate::closed_loop::LoopCore`]), the lab and the server read only this.

use pendulab_protocol::{ControllerSpec, EkfSpec, Fallback, RunConfig, Validate};

use crate::actuator::Motor;
use crate::envelope::Envelope;
use crate::identify::excite::Excitation;
use crate::model::Model;
use crate::schedule::{GainDesign, Schedule};
use crate::sensing::Sensing;
use crate::swing_up::SwingUp;
use crate::trajopt::{Plan, TrajectorySwingUp};
use crate::{ControlError, Vec4};

/// Where a period's torque comes from.
#[derive(Debug, Clone)]
pub enum Law {
    /// The scheduled state feedback u = u_ss − K(x − r) (eq. 24): LQR, LQG, pole placement.
    Feedback,
    /// A constant torque (N·m).
    OpenLoop(f64),
    /// An external client within each period, with a fallback when it is late.
    External(ExternalTiming),
    /// Energy pumping from hanging, then the balance LQR at upright, switched by the catch
    /// levels with hysteresis ([`crate::swing_up`]); its own state lives here.
    SwingUp(Box<SwingUp>),
    /// The optimised swing-up plan tracked by TVLQR, then the LQR at the top
    /// ([`crate::trajopt`]); the plan is shared, the time index is this run's.
    TrajectorySwingUp(Box<TrajectorySwingUp>),
    /// An identification excitation from hanging ([`crate::identify::excite`]): a torque
    /// of time (and, for the swing, of the state), no reference to track.
    Excitation(Box<Excitation>),
}

/// How an external controller is waited for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExternalTiming {
    /// How long after the start of a period its torque may arrive (µs of loop time).
    pub deadline_us: u32,
    /// What replaces a late or missing torque.
    pub fallback: Fallback,
    /// Whether observations carry the EKF estimate x̂_k.
    pub send_estimate: bool,
}

/// A run configuration, validated and designed: built once per run, before the loop starts.
#[derive(Debug, Clone)]
pub struct LoopDesign {
    /// The design model (eqs. 1–5) of the run's `params`: what the schedule, the EKF and
    /// the laws are built on. A simulation integrates its own truth, the run's `plant`
    /// when it has one ([`crate::plant::SimPlant::new`]).
    pub model: Model,
    /// The sampling period Ts (s).
    pub ts: f64,
    /// The torque limit |u| ≤ u_max (N·m), if any.
    pub u_max: Option<f64>,
    /// The safety envelope (θ1 range, |θ2 − π/2|, |ω1|, |ω2|), the same for every plant; a
    /// swing-up checks θ2, wrapped, only while balancing and once the balance has converged.
    pub envelope: Envelope,
    /// The gain schedule along the reference path, every grid gain designed (eqs. 22–30);
    /// `None` for a swing-up or an excitation, which have no path.
    pub schedule: Option<Schedule>,
    /// The EKF's covariances (eqs. 43–44 unless given); every controller runs it.
    pub ekf: EkfSpec,
    /// The initial state x_0 ([`RunConfig::initial_state`]).
    pub initial: Vec4,
    /// Whether the law reads the plant's true state (when it has one) instead of x̂.
    pub use_true_state: bool,
    /// Where the torque comes from.
    pub law: Law,
    /// Periods the maneuver lasts.
    pub steps: u64,
    /// The motor between the law and the torque limit (ideal unless configured).
    pub motor: Motor,
    /// What the loop sees of each measurement: delay, speed noise (none unless configured).
    pub sensing: Sensing,
}

impl LoopDesign {
    /// The external controller's timing, when the law is external.
    pub fn external(&self) -> Option<ExternalTiming> {
        match self.law {
            Law::External(t) => Some(t),
            _ => None,
        }
    }
}

impl TryFrom<&RunConfig> for LoopDesign {
    type Error = ControlError;

    /// Validates the configuration and designs the whole gain schedule.
    fn try_from(cfg: &RunConfig) -> Result<Self, Self::Error> {
        cfg.validate()?;
        let model = Model::new(&cfg.params);
        let ts = cfg.loop_.ts;
        let m = &cfg.maneuver;
        let mut u_max = cfg.loop_.u_max;
        let (law, schedule) = match &cfg.controller {
            ControllerSpec::SwingUp(s) => {
                // The motor limit is the tighter of the spec's and the loop's.
                u_max = Some(u_max.map_or(s.u_max_nm, |l| l.min(s.u_max_nm)));
                let ctl = SwingUp::new(&cfg.params, s, ts)?;
                (Law::SwingUp(Box::new(ctl)), None)
            }
            ControllerSpec::TrajectorySwingUp(s) => {
                u_max = Some(u_max.map_or(s.u_max_nm, |l| l.min(s.u_max_nm)));
                let plan = Plan::for_config(&cfg.params, s, ts)?;
                let recovery = TrajectorySwingUp::recovery_for(&cfg.params, s, ts)?;
                (
                    Law::TrajectorySwingUp(Box::new(TrajectorySwingUp::new(plan, recovery))),
                    None,
                )
            }
            ControllerSpec::Excitation(s) => {
                u_max = Some(u_max.map_or(s.amplitude_nm, |l| l.min(s.amplitude_nm)));
                let signal = Excitation::from_spec(s, m.duration_s, &model);
                (Law::Excitation(Box::new(signal)), None)
            }
            spec => {
                let gains = GainDesign::from_spec(spec, ts);
                let schedule = Schedule::new(
                    &model,
                    &gains,
                    &m.schedule,
                    ts,
                    m.initial[0],
                    m.final_state[0],
                    0.0,
                )?;
                let law = match spec {
                    ControllerSpec::OpenLoop(s) => Law::OpenLoop(s.u),
                    ControllerSpec::External(s) => Law::External(ExternalTiming {
                        deadline_us: s.deadline_us,
                        fallback: s.fallback,
                        send_estimate: s.send_estimate,
                    }),
                    ControllerSpec::Lqr(_)
                    | ControllerSpec::Lqg(_)
                    | ControllerSpec::PolePlacement(_)
                    | ControllerSpec::SwingUp(_)
                    | ControllerSpec::TrajectorySwingUp(_)
                    | ControllerSpec::Excitation(_) => Law::Feedback,
                };
                (law, Some(schedule))
            }
        };
        Ok(Self {
            model,
            ts,
            u_max,
            envelope: Envelope::from(&cfg.loop_),
            schedule,
            ekf: cfg.ekf(),
            initial: Vec4::from(cfg.initial_state()),
            use_true_state: cfg.controller.uses_true_state(),
            law,
            steps: step_count(cfg).max(1),
            motor: Motor::new(&cfg.actuator, cfg.sensor.seed),
            sensing: Sensing::new(&cfg.sensor),
        })
    }
}

/// Number of periods in the maneuver's duration.
pub fn step_count(cfg: &RunConfig) -> u64 {
    (cfg.maneuver.duration_s / cfg.loop_.ts).round() as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::swing_up::{SwingUpSpec, SwingUpStart};
    use pendulab_protocol::{presets, ExternalSpec};

    #[test]
    fn the_spec_is_resolved_once() {
        let d = LoopDesign::try_from(&presets::table1()).expect("table 1 designs");
        assert!(matches!(d.law, Law::Feedback));
        assert!(d.schedule.is_some());
        assert!(!d.use_true_state, "LQG steers on x̂");
        assert_eq!(d.steps, step_count(&presets::table1()));
        assert!(d.external().is_none());
        let mut ext = presets::table1();
        ext.controller = ControllerSpec::External(ExternalSpec {
            deadline_us: 650,
            fallback: Fallback::Zero,
            ..ExternalSpec::default()
        });
        let t = LoopDesign::try_from(&ext)
            .expect("designs")
            .external()
            .expect("external");
        assert_eq!((t.deadline_us, t.fallback), (650, Fallback::Zero));
        let mut swing = presets::table1();
        swing.loop_.u_max = Some(1.2);
        swing.controller = ControllerSpec::SwingUp(SwingUpSpec::default());
        let d = LoopDesign::try_from(&swing).expect("designs");
        assert!(matches!(d.law, Law::SwingUp(_)) && d.schedule.is_none());
        assert_eq!(d.initial, crate::swing_up::hanging());
        assert_eq!(
            d.u_max,
            Some(1.2),
            "the tighter limit of spec (1.5) and loop"
        );
        assert_eq!(d.ekf.q, SwingUpSpec::EKF_Q);
        let v = swing.sensor.noise_std_rad[0].powi(2);
        assert_eq!(
            d.ekf.r,
            [[v, 0.0], [0.0, v]],
            "R from the configured sensor"
        );
        swing.controller = ControllerSpec::SwingUp(SwingUpSpec {
            start: SwingUpStart::Maneuver,
            ..SwingUpSpec::default()
        });
        let d = LoopDesign::try_from(&swing).expect("designs");
        assert_eq!(d.initial, Vec4::from(swing.maneuver.initial));
        let mut bad = presets::table1();
        bad.params.m1 = -1.0;
        assert!(matches!(
            LoopDesign::try_from(&bad),
            Err(ControlError::Invalid(_))
        ));
    }
}
