//! The one `Plant` trait every session drives, and the simulated plant.

use pendulab_protocol::{DisturbanceSpec, RunConfig};

use crate::integrate::{advance, advance_with_joint_a};
use crate::noise::Rng;
use crate::{Model, Vec4};

/// What a plant reports at the top of a control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Measured angles y = Hx + v (eq. 33) (rad).
    pub y: [f64; 2],
    /// The true state, where the plant knows it (a simulation does; a rig does not).
    pub x_true: Option<[f64; 4]>,
}

/// Why a plant could not measure or actuate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// The device link is down or timed out.
    #[error("plant link: {0}")]
    Link(String),
    /// The plant refused the command (e.g. its own watchdog or limit tripped).
    #[error("plant refused: {0}")]
    Refused(String),
    /// The latest measurement is older than the plant allows (the sensors went quiet).
    #[error("stale measurement: {0}")]
    Stale(String),
    /// The link delivers corrupted frames faster than the plant tolerates.
    #[error("corrupted link: {0}")]
    Corrupt(String),
}

/// A pendulum the loop can drive: simulated or hardware. A session never knows which.
pub trait Plant: Send {
    /// Reads the sensors for this period.
    fn measure(&mut self) -> Result<Measurement, PlantError>;
    /// Applies torque u (N·m) until the next call.
    fn apply(&mut self, u_nm: f64) -> Result<(), PlantError>;
    /// A short name of the plant kind (`simulated`, `device`).
    fn kind(&self) -> &'static str;
    /// The run is over (after a last `apply(0.0)`): a rig disarms its motor. Never blocks.
    fn disarm(&mut self) -> Result<(), PlantError> {
        Ok(())
    }
}

/// The nonlinear model integrated by RK4, with seeded Gaussian angle noise and the run's
/// torque pulses.
#[derive(Debug, Clone)]
pub struct SimPlant {
    /// The truth: the run's `plant` block when it has one, else the design's `params`.
    model: Model,
    x: Vec4,
    ts: f64,
    substeps: u32,
    noise_std: [f64; 2],
    rng: Rng,
    /// Torque pulses the world adds on either joint, after the loop's torque limit.
    disturbance: DisturbanceSpec,
    /// Periods applied so far: the pulses are held over period k at their value at k·Ts.
    k: u64,
}

impl SimPlant {
    /// A plant at the run's initial state ([`RunConfig::initial_state`]: the maneuver's,
    /// or hanging for a swing-up), integrating [`RunConfig::plant_params`]; the
    /// configuration is assumed valid. The one place a run's truth is read.
    pub fn new(cfg: &RunConfig) -> Self {
        Self {
            model: Model::new(&cfg.plant_params()),
            x: Vec4::from(cfg.initial_state()),
            ts: cfg.loop_.ts,
            substeps: cfg.loop_.substeps,
            noise_std: cfg.sensor.noise_std_rad,
            rng: Rng::new(cfg.sensor.seed),
            disturbance: cfg.disturbance.clone(),
            k: 0,
        }
    }

    /// The true state now.
    pub fn state(&self) -> Vec4 {
        self.x
    }

    /// The model it integrates (the truth).
    pub fn model(&self) -> &Model {
        &self.model
    }
}

impl Plant for SimPlant {
    #[inline]
    fn measure(&mut self) -> Result<Measurement, PlantError> {
        let y = [
            self.x[0] + self.noise_std[0] * self.rng.gaussian(),
            self.x[2] + self.noise_std[1] * self.rng.gaussian(),
        ];
        Ok(Measurement {
            y,
            x_true: Some(self.x.into()),
        })
    }

    #[inline]
    fn apply(&mut self, u_nm: f64) -> Result<(), PlantError> {
        self.x = if self.disturbance.is_empty() {
            advance(&self.model, &self.x, u_nm, self.ts, self.substeps)
        } else {
            let (at_o, at_a) = self.disturbance.torques_at(self.k as f64 * self.ts);
            advance_with_joint_a(
                &self.model,
                &self.x,
                u_nm + at_o,
                at_a,
                self.ts,
                self.substeps,
            )
        };
        self.k += 1;
        Ok(())
    }

    fn kind(&self) -> &'static str {
        "simulated"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::presets;

    #[test]
    fn measurements_are_the_true_angles_plus_noise_of_the_configured_sigma() {
        let mut cfg = presets::table1();
        cfg.sensor.noise_std_rad = [0.01, 0.002];
        let mut plant = SimPlant::new(&cfg);
        let n = 50_000;
        let (mut s1, mut s2, mut m1) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let m = plant.measure().unwrap();
            let x = m.x_true.unwrap();
            let e1 = m.y[0] - x[0];
            s1 += e1 * e1;
            m1 += e1;
            s2 += (m.y[1] - x[2]).powi(2);
        }
        let nf = n as f64;
        assert!(((s1 / nf).sqrt() / 0.01 - 1.0).abs() < 0.02);
        assert!(((s2 / nf).sqrt() / 0.002 - 1.0).abs() < 0.02);
        // The mean error is within 4 standard errors of zero.
        assert!((m1 / nf).abs() < 4.0 * 0.01 / nf.sqrt());
    }

    #[test]
    fn apply_integrates_the_model_and_equilibrium_torque_holds_the_start() {
        let cfg = presets::table1();
        let mut plant = SimPlant::new(&cfg);
        let model = Model::new(&cfg.params);
        let u0 = crate::equilibrium::u0(&model, cfg.maneuver.initial[0]);
        let x0 = plant.state();
        for _ in 0..1000 {
            plant.apply(u0).unwrap();
        }
        // An equilibrium held exactly stays put for a second (it is unstable, but RK4 of
        // an exact equilibrium has nothing to amplify but rounding).
        assert!(
            (plant.state() - x0).norm() < 1e-9,
            "{:?}",
            plant.state() - x0
        );
        let before = plant.state();
        plant.apply(u0 + 0.5).unwrap();
        let expected = advance(&model, &before, u0 + 0.5, cfg.loop_.ts, cfg.loop_.substeps);
        assert_eq!(plant.state(), expected);
    }

    #[test]
    fn pulses_act_on_their_joint_at_the_period_s_time_on_top_of_the_torque() {
        use pendulab_protocol::{Joint, TorquePulse};
        let mut cfg = presets::table1();
        let pulse = |joint, amplitude_nm, center_s| TorquePulse {
            joint,
            amplitude_nm,
            center_s,
            width_s: 0.01,
        };
        cfg.disturbance.pulses = vec![pulse(Joint::A, 0.3, 0.02), pulse(Joint::O, -0.5, 0.05)];
        let model = Model::new(&cfg.params);
        let u0 = crate::equilibrium::u0(&model, cfg.maneuver.initial[0]);
        let mut plant = SimPlant::new(&cfg);
        let mut quiet = SimPlant::new(&presets::table1());
        let mut x = plant.state();
        for k in 0..100 {
            let t = k as f64 * cfg.loop_.ts;
            let (o, a) = cfg.disturbance.torques_at(t);
            x = advance_with_joint_a(&model, &x, u0 + o, a, cfg.loop_.ts, 1);
            plant.apply(u0).unwrap();
            quiet.apply(u0).unwrap();
            assert_eq!(plant.state(), x, "period {k}");
        }
        // The equilibrium held without pulses; the pulse at A alone moved link 2 against
        // link 1 before the pulse at O began.
        assert!((quiet.state() - Vec4::from(cfg.maneuver.initial)).norm() < 1e-12);
        let mut only_a = cfg.clone();
        only_a.disturbance.pulses.truncate(1);
        let mut p = SimPlant::new(&only_a);
        for _ in 0..30 {
            p.apply(u0).unwrap();
        }
        let x = p.state();
        let (w1, w2) = (x[1], x[3]);
        assert!(
            w2 > 0.0 && w1 < 0.0,
            "link 2 pushed forward, link 1 back: {x:?}"
        );
    }
}
