//! Timing statistics of a real-time loop: counters the loop stores without locking, and
//! period/lateness histograms it merges into under `try_lock` (never waiting).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use pendulab_protocol::session::{Percentiles, SessionStats};
use pendulab_protocol::SCHEMA_VERSION;

/// Fine buckets of 1 µs up to this many µs…
const FINE_US: u64 = 5_000;
/// …then coarse buckets of this many µs…
const COARSE_WIDTH_US: u64 = 100;
/// …up to this many µs; beyond it everything lands in the last bucket.
const COARSE_END_US: u64 = 1_000_000;
const BUCKETS: usize = (FINE_US + (COARSE_END_US - FINE_US) / COARSE_WIDTH_US + 1) as usize;

/// A histogram of durations in nanoseconds, 1 µs resolution below 5 ms.
#[derive(Clone)]
pub struct Histogram {
    counts: Vec<u32>,
    total: u64,
    max_ns: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            total: 0,
            max_ns: 0,
        }
    }
}

impl Histogram {
    fn bucket(ns: u64) -> usize {
        let us = ns / 1_000;
        let b = if us < FINE_US {
            us
        } else {
            FINE_US + (us - FINE_US) / COARSE_WIDTH_US
        };
        (b as usize).min(BUCKETS - 1)
    }

    fn bucket_mid_us(b: usize) -> f64 {
        let b = b as u64;
        if b < FINE_US {
            b as f64 + 0.5
        } else {
            (FINE_US + (b - FINE_US) * COARSE_WIDTH_US) as f64 + COARSE_WIDTH_US as f64 / 2.0
        }
    }

    /// Adds one duration.
    pub fn record(&mut self, ns: u64) {
        let b = Self::bucket(ns);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.total += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// Number of durations recorded.
    pub fn len(&self) -> u64 {
        self.total
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.total == 0
    }

    /// The `q`-quantile (0..=1) in µs, from bucket midpoints, never above the maximum.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        let rank = ((q * self.total as f64).ceil() as u64).clamp(1, self.total);
        let mut seen = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                return Self::bucket_mid_us(b).min(self.max_ns as f64 / 1_000.0);
            }
        }
        self.max_ns as f64 / 1_000.0
    }

    /// p50, p99 and max.
    pub fn percentiles(&self) -> Percentiles {
        Percentiles {
            p50: self.quantile_us(0.5),
            p99: self.quantile_us(0.99),
            max: self.max_ns as f64 / 1_000.0,
        }
    }

    /// Adds another histogram's counts.
    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a = a.saturating_add(*b);
        }
        self.total += other.total;
        self.max_ns = self.max_ns.max(other.max_ns);
    }
}

/// Period and lateness histograms.
#[derive(Default, Clone)]
pub struct Timing {
    /// Time between consecutive step starts.
    pub period: Histogram,
    /// Step start minus its deadline.
    pub lateness: Histogram,
}

/// Statistics shared between one loop (writer) and the API (readers).
pub struct LoopStats {
    /// Steps executed.
    pub steps: AtomicU64,
    /// Steps that ended after their period (never more than `steps`).
    pub misses: AtomicU64,
    /// Periods given up to resynchronize after the loop fell too far behind (not steps).
    pub skipped: AtomicU64,
    /// Telemetry frames dropped.
    pub drops: AtomicU64,
    /// Sample batches waiting in the loop for room in the recorder's queue.
    pub backlog: AtomicU64,
    /// Running wall time, pauses excluded (ns).
    pub wall_ns: AtomicU64,
    /// Target period (ns).
    pub target_period_ns: u64,
    /// The histograms; the loop only ever `try_lock`s this.
    timing: Mutex<Timing>,
}

impl LoopStats {
    /// Empty statistics for a loop of the given wall-clock period.
    pub fn new(target_period_ns: u64) -> Self {
        Self {
            steps: AtomicU64::new(0),
            misses: AtomicU64::new(0),
            skipped: AtomicU64::new(0),
            drops: AtomicU64::new(0),
            backlog: AtomicU64::new(0),
            wall_ns: AtomicU64::new(0),
            target_period_ns,
            timing: Mutex::new(Timing::default()),
        }
    }

    /// Merges the loop's pending measurements if the histograms are free; returns whether
    /// it did (the loop keeps them for the next tick otherwise).
    pub fn try_merge(&self, pending: &mut Vec<(u64, u64)>) -> bool {
        let Ok(mut t) = self.timing.try_lock() else {
            return false;
        };
        for &(period_ns, lateness_ns) in pending.iter() {
            if period_ns > 0 {
                t.period.record(period_ns);
            }
            t.lateness.record(lateness_ns);
        }
        pending.clear();
        true
    }

    /// A copy of the histograms (for benchmarks that merge many loops).
    pub fn timing(&self) -> Timing {
        self.timing.lock().map(|t| t.clone()).unwrap_or_default()
    }

    /// The API's view.
    pub fn snapshot(&self) -> SessionStats {
        let (period_us, lateness_us) = match self.timing.lock() {
            Ok(t) => (t.period.percentiles(), t.lateness.percentiles()),
            Err(_) => (Percentiles::default(), Percentiles::default()),
        };
        SessionStats {
            v: SCHEMA_VERSION,
            steps: self.steps.load(Ordering::Relaxed),
            wall_s: self.wall_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            target_period_us: self.target_period_ns as f64 / 1_000.0,
            period_us,
            lateness_us,
            deadline_misses: self.misses.load(Ordering::Relaxed),
            skipped_periods: self.skipped.load(Ordering::Relaxed),
            queue_drops: self.drops.load(Ordering::Relaxed),
            recorder_backlog: self.backlog.load(Ordering::Relaxed),
            external: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles() {
        let mut h = Histogram::default();
        for i in 0..100u64 {
            h.record(1_000_000 + i * 1_000); // 1000..1099 µs
        }
        assert!(
            (h.quantile_us(0.5) - 1049.5).abs() < 1.0,
            "{}",
            h.quantile_us(0.5)
        );
        assert!((h.quantile_us(0.99) - 1098.5).abs() < 1.0);
        assert_eq!(h.percentiles().max, 1099.0);
        h.record(20_000_000_000);
        assert_eq!(h.len(), 101);
        assert_eq!(h.percentiles().max, 20_000_000.0);
    }
}
