//! `core`'s live-residual figure: the 1 kHz loop's period with and without the design
//! model's one-step-ahead prediction error computed beside it, as the lab's loop computes
//! it (the predictor's RK4 step, the RMS window, the cell `/metrics` reads), alternated
//! in rounds on one thread so both see the same machine. The ratio is the stable figure;
//! `residual_ns_per_step` against the 1 ms period is what the loop's deadline sees.

use std::hint::black_box;
use std::time::{Duration, Instant};

use pendulab_control::closed_loop::LoopCore;
use pendulab_control::plant::SimPlant;
use pendulab_lab::residual::{ResidualCell, ResidualSink};
use pendulab_protocol::presets;

/// Periods per round: one round of each kind, then the next pair.
const ROUND: usize = 5_000;

/// Busy time of `ROUND` periods of a fresh Table 1 LQG loop, with the residual or not.
fn round(with_residual: bool) -> Option<Duration> {
    let cfg = presets::table1();
    let mut core = LoopCore::new(&cfg).ok()?;
    let mut plant = SimPlant::new(&cfg);
    let mut sink = ResidualSink::new(&cfg, true);
    let cell = ResidualCell::default();
    let start = Instant::now();
    for _ in 0..ROUND {
        let out = core.step(&mut plant).ok()?;
        if with_residual {
            black_box(sink.sample(&out.sample, &cell));
        }
        black_box(&out);
    }
    Some(start.elapsed())
}

/// One run of about `secs`: periods per second of both loops, their ratio, and the
/// residual's own cost per period.
pub fn run_once(secs: f64, runs: &mut crate::report::Runs) {
    let budget = Duration::from_secs_f64(secs);
    let (mut plain, mut with, mut n) = (Duration::ZERO, Duration::ZERO, 0u64);
    let start = Instant::now();
    while start.elapsed() < budget {
        let (Some(a), Some(b)) = (round(false), round(true)) else {
            return;
        };
        plain += a;
        with += b;
        n += ROUND as u64;
    }
    let per_s = |d: Duration| n as f64 / d.as_secs_f64().max(1e-12);
    let (p, w) = (per_s(plain), per_s(with));
    let cost_ns = (with.as_secs_f64() - plain.as_secs_f64()) / n.max(1) as f64 * 1e9;
    runs.push("loop_steps_per_s", "1/s", p);
    runs.push("loop_with_residual_steps_per_s", "1/s", w);
    runs.push("residual_loop_ratio", "×", w / p.max(1e-9));
    runs.push("residual_ns_per_step", "ns", cost_ns);
    runs.push("residual_share_of_1ms_period", "%", cost_ns / 1e6 * 100.0);
}
