//! The command line of the offline commands (`analyze`, `simulate`) and of the preset,
//! controller and `--set` every command that builds a configuration here reads.

use std::path::PathBuf;

use clap::{Args, ValueEnum};

/// What `analyze` and `simulate` use to build a configuration offline.
#[derive(Debug, Clone, Args)]
pub struct ConfigArgs {
    /// Starting configuration: `table1` (the paper's Table 1, ρ = 1, η = 10) or `figure6`
    /// (l1 = 0.2 m, m2 = 0.2 kg, ρ = 10, η = 1).
    #[arg(long, default_value = "table1", value_name = "NAME")]
    pub preset: String,
    /// Controller: `lqg` (the preset's LQR fed the EKF estimate), `lqr` (the same weights fed
    /// the true state) or `place` (pole placement, default poles). Default: the preset's (lqg).
    #[arg(long, value_enum)]
    pub controller: Option<ControllerChoice>,
    /// Change one setting, applied in order after the preset and --controller: a dotted
    /// path of the configuration document (params.m2=0.4, controller.rho=5, loop.u_max=1.2,
    /// maneuver.duration_s=3, the same paths `run` and `session` take) or a short name:
    /// m1, m2 (kg), l1, l2 (m), d1, d2 (N·m·s/rad), g (m/s²), i_o1, i_g2 (kg·m²), r1, r2
    /// (m), cf1, cf2 (N·m), cf_k (s/rad), ir (kg·m²), gr, rho, eta, ts (s), u_max (N·m),
    /// theta2_limit, theta1_min, theta1_max (rad), omega1_limit, omega2_limit (rad/s),
    /// duration (s), seed, noise_std (rad), velocity_noise_std (rad/s), delay_steps,
    /// torque_noise_std (N·m), torque_response; plant.NAME (plant.m2=0.6) for the
    /// simulated truth, a copy of params until set. Repeatable.
    #[arg(long = "set", value_name = "PATH=VALUE", value_parser = crate::assign::parse)]
    pub set: Vec<crate::assign::Assignment>,
}

/// `pendulab analyze`.
#[derive(Debug, Args)]
pub struct AnalyzeArgs {
    /// Preset, controller and settings.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// The equilibrium's θ1 (rad); default: the maneuver's initial θ1 (π/4).
    #[arg(long, value_name = "RAD", allow_negative_numbers = true)]
    pub theta1: Option<f64>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `pendulab simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Preset, controller and settings.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// What the controller is fed: `ekf` (the estimate from noisy angles) or `true` (the
    /// plant's state). Default: ekf for lqg, true for place; lqr always uses the true state.
    #[arg(long, value_enum)]
    pub estimator: Option<EstimatorChoice>,
    /// Maneuver duration (s); overrides the preset and --set duration.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Seed of the simulated sensor noise; overrides the preset and --set seed.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Write every step as CSV (k, t, state, estimate, measurement, reference, u).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Draw θ1 with its reference, θ2 and u against time as a PNG (like the paper's Fig. 6).
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Print the run summary as one JSON object instead of a readable summary.
    #[arg(long)]
    pub json: bool,
}

/// `--controller`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ControllerChoice {
    /// LQR fed the EKF estimate (the paper's simulations).
    Lqg,
    /// LQR fed the true state.
    Lqr,
    /// Pole placement (Ackermann) with the default poles.
    Place,
    /// Energy swing-up from hanging, then the LQR catch at upright (default 1.5 N·m;
    /// `--set u_max=X` sets its limit). The maneuver's path is not used.
    SwingUp,
    /// A swing-up trajectory optimised on the design model (iLQR, smooth torque), tracked
    /// by TVLQR, then the LQR catch (default 6 N·m). The maneuver's path is not used.
    TrajectorySwingUp,
}

/// `--estimator`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EstimatorChoice {
    /// The extended Kalman filter's estimate from the noisy angle measurements.
    Ekf,
    /// The plant's true state (the paper's "real state instead of the EKF").
    True,
}
