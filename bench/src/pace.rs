//! The empty-loop baseline (what the machine's own stalls cost a 1 kHz loop), and the
//! percentiles of a set of durations.

use std::time::{Duration, Instant};

use serde::Serialize;

/// p50, p99 and max of a set of durations (µs).
#[derive(Debug, Clone, Copy, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct Pct {
    /// Median (µs).
    pub p50: f64,
    /// 99th percentile (µs).
    pub p99: f64,
    /// Largest (µs).
    pub max: f64,
    /// How many.
    pub n: u64,
}

/// The percentiles of `us` (sorted here).
pub fn percentiles(us: &mut [f64]) -> Pct {
    if us.is_empty() {
        return Pct::default();
    }
    us.sort_by(f64::total_cmp);
    let at = |q: f64| us[((q * us.len() as f64).ceil() as usize).clamp(1, us.len()) - 1];
    Pct {
        p50: at(0.5),
        p99: at(0.99),
        max: us[us.len() - 1],
        n: us.len() as u64,
    }
}

/// What the empty loop saw.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Baseline {
    /// Periods paced.
    pub steps: u64,
    /// Periods that ended after their own deadline (the shard's rule).
    pub misses: u64,
    /// Time between consecutive starts (µs).
    pub period_us: Pct,
    /// Whether the thread got SCHED_FIFO.
    pub fifo: bool,
    /// Whether it ran where it was asked to (always, when asked for no CPU).
    pub pinned: bool,
    /// What the host stole from all CPUs meanwhile (ms; see [`crate::host`]).
    pub steal_ms: f64,
}

impl Baseline {
    /// Misses in percent of steps.
    pub fn miss_pct(&self) -> f64 {
        100.0 * self.misses as f64 / self.steps.max(1) as f64
    }
}

/// Paces an empty loop at 1 kHz for `seconds` like a shard does (sleep until
/// `spin_margin` before the deadline, then spin; a late loop catches up) at SCHED_FIFO
/// `priority` (0: normal), in its own thread on `cpus` (empty: anywhere; the server's
/// shard CPUs, so both loops meet the same CPU), and counts the periods it overran.
pub fn empty_loop(seconds: f64, priority: u8, spin_margin: Duration, cpus: &[usize]) -> Baseline {
    let cpus = cpus.to_vec();
    let handle = std::thread::Builder::new()
        .name("bench-empty-loop".into())
        .spawn(move || {
            // Pinned first, so FIFO applies where the loop will run.
            let pinned = cpus.is_empty() || pendulab_lab::rt::pin_current_thread(&cpus).is_ok();
            let fifo = priority > 0 && pendulab_lab::rt::set_fifo(priority).is_ok();
            let period = Duration::from_millis(1);
            let start = Instant::now();
            let end = start + Duration::from_secs_f64(seconds);
            let mut deadline = start + period;
            let (mut steps, mut misses) = (0u64, 0u64);
            let mut periods = Vec::with_capacity((seconds * 1000.0) as usize + 16);
            let mut last: Option<Instant> = None;
            while deadline < end {
                let now = Instant::now();
                if deadline > now + spin_margin {
                    std::thread::sleep(deadline - now - spin_margin);
                }
                while Instant::now() < deadline {
                    std::hint::spin_loop();
                }
                let began = Instant::now();
                if let Some(l) = last {
                    periods.push(began.duration_since(l).as_secs_f64() * 1e6);
                }
                last = Some(began);
                steps += 1;
                deadline += period;
                if Instant::now() > deadline {
                    misses += 1;
                }
            }
            Baseline {
                steps,
                misses,
                period_us: percentiles(&mut periods),
                fifo,
                pinned,
                steal_ms: 0.0,
            }
        });
    match handle {
        Ok(h) => h.join().unwrap_or_default(),
        Err(_) => Baseline::default(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_ramp() {
        let mut v: Vec<f64> = (1..=100).map(f64::from).collect();
        let p = percentiles(&mut v);
        assert_eq!((p.p50, p.p99, p.max, p.n), (50.0, 99.0, 100.0, 100));
    }

    #[test]
    fn an_empty_loop_paces() {
        let b = empty_loop(0.05, 0, Duration::from_micros(150), &[]);
        assert!(b.steps >= 40, "{b:?}");
    }
}
