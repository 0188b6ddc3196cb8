//! Time, as the real-time loop sees it: a monotonic `now`, a way to wait for a deadline,
//! and the one conversion to Unix time that stamps telemetry frames and external
//! observations alike.
//!
//! The shards read time only through [`Clock`], so their pacing runs under a
//! [`ManualClock`] in tests: a test advances time by hand and checks misses, catch-up and
//! pauses exactly, with no dependence on how busy the machine is.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// A monotonic clock the loop can wait on.
pub trait Clock: Send + Sync {
    /// Now, monotonic.
    fn now(&self) -> Instant;

    /// Returns at `deadline` or just after: a real clock sleeps until `spin_margin` before
    /// it (the kernel's wake-up is late by tens of µs) and spins the rest.
    fn sleep_until(&self, deadline: Instant, spin_margin: Duration);

    /// Nanoseconds since the Unix epoch at a monotonic instant of this clock.
    fn unix_ns(&self, at: Instant) -> u64 {
        unix_ns(at)
    }
}

/// The machine's monotonic clock.
#[derive(Debug, Default, Clone, Copy)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now(&self) -> Instant {
        Instant::now()
    }

    fn sleep_until(&self, deadline: Instant, spin_margin: Duration) {
        let now = Instant::now();
        if deadline > now + spin_margin {
            std::thread::sleep(deadline - now - spin_margin);
        }
        while Instant::now() < deadline {
            std::hint::spin_loop();
        }
    }
}

/// A clock that moves only when told to (tests): `sleep_until` jumps straight to the
/// deadline, as if the sleep had been exact.
#[derive(Debug)]
pub struct ManualClock {
    origin: Instant,
    /// Nanoseconds since `origin`.
    offset_ns: AtomicU64,
}

impl Default for ManualClock {
    fn default() -> Self {
        Self::new()
    }
}

impl ManualClock {
    /// A clock at an arbitrary origin.
    pub fn new() -> Self {
        Self {
            origin: Instant::now(),
            offset_ns: AtomicU64::new(0),
        }
    }

    /// Moves time forward by `d`.
    pub fn advance(&self, d: Duration) {
        self.offset_ns
            .fetch_add(d.as_nanos() as u64, Ordering::SeqCst);
    }

    /// Time since the clock's origin.
    pub fn elapsed(&self) -> Duration {
        Duration::from_nanos(self.offset_ns.load(Ordering::SeqCst))
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Instant {
        self.origin + self.elapsed()
    }

    fn sleep_until(&self, deadline: Instant, _spin_margin: Duration) {
        let target = deadline.saturating_duration_since(self.origin).as_nanos() as u64;
        self.offset_ns.fetch_max(target, Ordering::SeqCst);
    }

    fn unix_ns(&self, at: Instant) -> u64 {
        at.saturating_duration_since(self.origin).as_nanos() as u64
    }
}

/// Nanoseconds since the Unix epoch at a monotonic instant, anchored once per process so
/// that stamps never jump with the wall clock (NTP steps, a changed date).
pub fn unix_ns(at: Instant) -> u64 {
    static ANCHOR: OnceLock<(Instant, u64)> = OnceLock::new();
    let (i0, u0) = *ANCHOR.get_or_init(|| {
        let u = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        (Instant::now(), u)
    });
    if at >= i0 {
        u0 + at.duration_since(i0).as_nanos() as u64
    } else {
        u0.saturating_sub(i0.duration_since(at).as_nanos() as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manual_clock_moves_only_when_told() {
        let c = ManualClock::new();
        let t0 = c.now();
        assert_eq!(c.now(), t0);
        c.advance(Duration::from_micros(250));
        assert_eq!(c.now() - t0, Duration::from_micros(250));
        c.sleep_until(t0 + Duration::from_millis(1), Duration::from_micros(150));
        assert_eq!(c.now() - t0, Duration::from_millis(1));
        // A deadline in the past does not move time back.
        c.sleep_until(t0, Duration::ZERO);
        assert_eq!(c.now() - t0, Duration::from_millis(1));
    }

    #[test]
    fn unix_stamps_follow_the_monotonic_clock() {
        let a = Instant::now();
        let b = a + Duration::from_millis(3);
        assert_eq!(unix_ns(b) - unix_ns(a), 3_000_000);
        let year_2020_ns = 1_577_836_800_000_000_000u64;
        assert!(unix_ns(a) > year_2020_ns);
    }
}
