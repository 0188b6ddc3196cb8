//! The command line of `pendulab emulate-device`.

use clap::Args;

/// `pendulab emulate-device`.
#[derive(Debug, Clone, Args)]
pub struct EmulateArgs {
    /// Listen for the host on this UDP address (port 0: any free port); the bound address
    /// is printed as `udp: ADDR`. Answers the sender of the latest datagram that held a
    /// valid frame (garbage from elsewhere moves nothing).
    #[arg(long, value_name = "ADDR", conflicts_with = "pty")]
    pub udp: Option<std::net::SocketAddr>,
    /// Open a pseudo-terminal instead and print its path as `pty: PATH`; the host opens it
    /// as `serial://PATH`.
    #[arg(long)]
    pub pty: bool,
    /// The pendulum: `table1` or `figure6`; it is held at the maneuver's initial state
    /// until the first Enable (and put back there by each HelloRequest).
    #[arg(long, default_value = "table1", value_name = "NAME")]
    pub preset: String,
    /// Change one setting of the emulated pendulum, as `simulate --set` takes it
    /// (params.m2=0.4, or a short name: m1, m2, l1, l2, d1, d2, g, ts, …). Repeatable.
    #[arg(long = "set", value_name = "PATH=VALUE", value_parser = crate::assign::parse)]
    pub set: Vec<crate::assign::Assignment>,
    /// Encoder counts per revolution, both joints (the quantization).
    #[arg(long, default_value_t = 4096, value_name = "N")]
    pub counts_per_rev: u32,
    /// Commands are clamped to ±this (N·m); default: the preset's u_max, else 5.
    #[arg(long, value_name = "NM")]
    pub torque_limit: Option<f64>,
    /// Standard deviation of the noise on each encoder's angle before quantization (rad).
    #[arg(long, default_value_t = 0.0, value_name = "RAD")]
    pub noise_std: f64,
    /// Enabled and no Command or Heartbeat for this long: torque zero, Fault{watchdog}.
    /// Within DEVICE.md's range, 20..=250.
    #[arg(long, default_value_t = pendulab_protocol::device::WATCHDOG_DEFAULT_MS, value_name = "MS")]
    pub watchdog_ms: u32,
    /// Drop each frame sent or received with this probability (%).
    #[arg(long, default_value_t = 0.0, value_name = "PCT")]
    pub drop_pct: f64,
    /// Delay every frame sent by this much (ms).
    #[arg(long, default_value_t = 0.0, value_name = "MS")]
    pub delay_ms: f64,
    /// Delay each frame sent by a further uniform [0, this) (ms); frames may reorder.
    #[arg(long, default_value_t = 0.0, value_name = "MS")]
    pub jitter_ms: f64,
    /// Flip one bit of each frame sent with this probability (%).
    #[arg(long, default_value_t = 0.0, value_name = "PCT")]
    pub corrupt_pct: f64,
    /// Stop answering and streaming after this many seconds (a pulled cable).
    #[arg(long, value_name = "S")]
    pub stop_after_s: Option<f64>,
    /// Fault after this many seconds (torque zero, a Fault sent).
    #[arg(long, value_name = "S")]
    pub fault_after_s: Option<f64>,
    /// The injected fault's code: watchdog, overcurrent, limit, internal, or a number
    /// (1..=65535) for a code without a name.
    #[arg(long, default_value = "internal", value_name = "NAME")]
    pub fault_code: String,
    /// Lose the Fault frame sent when the injected fault fires (its repeats every 100 ms
    /// still go): the host sees FAULT in the status before it has the code.
    #[arg(long)]
    pub lose_fault_frame: bool,
    /// Seed of the encoder noise and every fault-injection decision.
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub seed: u64,
    /// The device id in Hello.
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub device_id: u32,
    /// Exit after this many seconds (default: run until killed).
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
}
