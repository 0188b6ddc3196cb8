//! The pacing of one loop: where its deadlines sit, what counts as a miss, and how a late
//! loop catches up. Pure arithmetic on instants the caller reads from its
//! [`crate::clock::Clock`], so every rule is unit-tested under a manual clock.
//!
//! - **Grid.** Deadlines sit on `epoch + n·period` of the shard, so sessions of the same
//!   period share their wake-ups ([`Pacer::align`]).
//! - **Miss.** A period whose step ends after the next deadline is one miss. Misses count
//!   steps, so there are never more misses than steps.
//! - **Catch-up.** A simulated loop that fell behind (its thread was preempted) steps back
//!   to back until it is on time again, so simulated time keeps pace with the wall clock;
//!   more than `max_behind` periods behind, it gives those periods up (counted as
//!   skipped, not as steps) and resynchronizes on the grid. A hardware loop has
//!   `max_behind = 0`: a missed period is gone, never replayed.

use std::time::{Duration, Instant};

/// What the end of one step meant for the pacing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepTiming {
    /// The step ended after its period: one miss.
    pub missed: bool,
    /// Periods given up to resynchronize (0 unless the loop fell too far behind).
    pub skipped: u64,
}

/// One loop's deadlines.
#[derive(Debug, Clone)]
pub struct Pacer {
    period: Duration,
    /// Periods a loop may fall behind and still catch up.
    max_behind: u64,
    /// The deadline of the next step (absolute).
    next_deadline: Instant,
    /// When the last step started (for the period histogram); cleared by a pause.
    last_start: Option<Instant>,
}

impl Pacer {
    /// A pacer of `period` (at least 1 ns) whose first deadline is `now` until aligned.
    pub fn new(period: Duration, max_behind: u64, now: Instant) -> Self {
        Self {
            period: period.max(Duration::from_nanos(1)),
            max_behind,
            next_deadline: now,
            last_start: None,
        }
    }

    /// The wall-clock period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// The deadline the next step starts at.
    pub fn deadline(&self) -> Instant {
        self.next_deadline
    }

    /// Puts the next deadline on the grid `epoch + n·period`, the first one after `now`
    /// (at start, and when a paused loop resumes).
    pub fn align(&mut self, epoch: Instant, now: Instant) {
        let p = self.period.as_nanos();
        let since = now.saturating_duration_since(epoch).as_nanos();
        let n = since / p + 1;
        self.next_deadline = epoch + Duration::from_nanos((n * p) as u64);
    }

    /// A step starts at `start`: its period since the last start (0 for the first after a
    /// start or pause) and its lateness against its deadline, both in ns.
    pub fn begin(&mut self, start: Instant) -> (u64, u64) {
        let lateness = start
            .saturating_duration_since(self.next_deadline)
            .as_nanos() as u64;
        let period = self
            .last_start
            .map(|l| start.saturating_duration_since(l).as_nanos() as u64)
            .unwrap_or(0);
        self.last_start = Some(start);
        (period, lateness)
    }

    /// The step that started at `deadline` ended at `end`: the next deadline moves one
    /// period on, and the step is judged.
    pub fn end(&mut self, deadline: Instant, end: Instant) -> StepTiming {
        self.next_deadline = deadline + self.period;
        if end <= self.next_deadline {
            return StepTiming::default();
        }
        let behind =
            (end.duration_since(self.next_deadline).as_nanos() / self.period.as_nanos()) as u64;
        let mut t = StepTiming {
            missed: true,
            skipped: 0,
        };
        if self.max_behind == 0 {
            // Hardware: the next deadline is the first grid point after `end`.
            t.skipped = behind + 1;
        } else if behind > self.max_behind {
            // Too far behind to catch up: within one period of `end` again.
            t.skipped = behind;
        }
        self.next_deadline += self.period * t.skipped as u32;
        t
    }

    /// The loop holds: the next step's period is not measured across the pause.
    pub fn pause(&mut self) {
        self.last_start = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{Clock, ManualClock};

    const MS: Duration = Duration::from_millis(1);
    const US: Duration = Duration::from_micros(1);

    /// Steps a pacer under `clock` for `n` periods, each step costing `cost(i)`.
    fn run(
        p: &mut Pacer,
        clock: &ManualClock,
        n: usize,
        cost: impl Fn(usize) -> Duration,
    ) -> (u64, u64, u64, Vec<u64>) {
        let (mut steps, mut misses, mut skipped) = (0, 0, 0);
        let mut lateness = Vec::new();
        for i in 0..n {
            let deadline = p.deadline();
            clock.sleep_until(deadline, 150 * US);
            let (_, late) = p.begin(clock.now());
            lateness.push(late);
            clock.advance(cost(i));
            let t = p.end(deadline, clock.now());
            steps += 1;
            misses += u64::from(t.missed);
            skipped += t.skipped;
        }
        (steps, misses, skipped, lateness)
    }

    #[test]
    fn on_time_steps_never_miss_and_keep_the_grid() {
        let clock = ManualClock::new();
        let epoch = clock.now();
        let mut p = Pacer::new(MS, 100, epoch);
        p.align(epoch, clock.now());
        assert_eq!(p.deadline() - epoch, MS);
        let (steps, misses, skipped, late) = run(&mut p, &clock, 1000, |_| 5 * US);
        assert_eq!((steps, misses, skipped), (1000, 0, 0));
        assert!(late.iter().all(|&l| l == 0));
        assert_eq!(p.deadline() - epoch, MS * 1001, "still on the grid");
    }

    #[test]
    fn a_stall_is_one_miss_then_catch_up_back_to_back() {
        let clock = ManualClock::new();
        let epoch = clock.now();
        let mut p = Pacer::new(MS, 100, epoch);
        p.align(epoch, epoch);
        // Step 10 stalls 5.5 ms (a host stall): it misses; the next steps start late and
        // run back to back until the loop is on time again.
        let (steps, misses, skipped, late) = run(&mut p, &clock, 30, |i| {
            if i == 10 {
                5 * MS + 500 * US
            } else {
                10 * US
            }
        });
        assert_eq!((steps, skipped), (30, 0));
        assert!(
            late[11] > 4 * 1_000_000,
            "the step after the stall starts late"
        );
        assert!(late[20..].iter().all(|&l| l == 0), "caught up: {late:?}");
        assert!(
            (5..=7).contains(&misses),
            "the stall and the catch-up steps that end late: {misses}"
        );
        assert!(misses <= steps);
        assert_eq!(p.deadline() - epoch, MS * 31, "no period lost");
    }

    #[test]
    fn too_far_behind_gives_periods_up_and_never_counts_more_misses_than_steps() {
        let clock = ManualClock::new();
        let epoch = clock.now();
        let mut p = Pacer::new(MS, 100, epoch);
        p.align(epoch, epoch);
        let (steps, misses, skipped, _) =
            run(
                &mut p,
                &clock,
                3,
                |i| if i == 1 { 250 * MS } else { 10 * US },
            );
        assert_eq!(steps, 3);
        assert_eq!(misses, 1, "one step overran; the rest were on the new grid");
        assert!((248..=250).contains(&skipped), "{skipped}");
        // An impossible period (0.1 µs of wall time) misses every step, never more.
        let mut tiny = Pacer::new(Duration::from_nanos(100), 100, epoch);
        tiny.align(epoch, clock.now());
        let (steps, misses, _, _) = run(&mut tiny, &clock, 1000, |_| US);
        assert_eq!((steps, misses), (1000, 1000));
    }

    #[test]
    fn hardware_never_catches_up() {
        let clock = ManualClock::new();
        let epoch = clock.now();
        let mut p = Pacer::new(MS, 0, epoch);
        p.align(epoch, epoch);
        let (steps, misses, skipped, late) = run(&mut p, &clock, 10, |i| {
            if i == 3 {
                2 * MS + 300 * US
            } else {
                10 * US
            }
        });
        assert_eq!((steps, misses, skipped), (10, 1, 2));
        assert!(
            late.iter().all(|&l| l == 0),
            "every step starts on a grid point"
        );
    }

    #[test]
    fn a_pause_is_not_a_period_and_resume_realigns() {
        let clock = ManualClock::new();
        let epoch = clock.now();
        let mut p = Pacer::new(MS, 100, epoch);
        p.align(epoch, epoch);
        run(&mut p, &clock, 5, |_| 10 * US);
        p.pause();
        clock.advance(Duration::from_millis(37) + 400 * US);
        p.align(epoch, clock.now());
        assert!(p.deadline() > clock.now() && p.deadline() - clock.now() <= MS);
        assert_eq!((p.deadline() - epoch).as_nanos() % MS.as_nanos(), 0);
        let deadline = p.deadline();
        clock.sleep_until(deadline, Duration::ZERO);
        let (period, late) = p.begin(clock.now());
        assert_eq!(
            (period, late),
            (0, 0),
            "no period measured across the pause"
        );
        let t = p.end(deadline, clock.now() + 10 * US);
        assert!(!t.missed);
    }

    #[test]
    fn many_loops_on_one_grid_share_their_deadlines() {
        let clock = ManualClock::new();
        let epoch = clock.now();
        let mut pacers: Vec<Pacer> = (0..100)
            .map(|i| {
                clock.advance(7 * US); // added one after another
                let mut p = Pacer::new(if i % 2 == 0 { MS } else { 2 * MS }, 100, epoch);
                p.align(epoch, clock.now());
                p
            })
            .collect();
        // A shard wakes at the earliest deadline and steps every due loop.
        let mut wakeups = 0;
        let mut steps = 0;
        while clock.elapsed() < Duration::from_millis(100) {
            let Some(next) = pacers.iter().map(Pacer::deadline).min() else {
                break;
            };
            clock.sleep_until(next, Duration::ZERO);
            wakeups += 1;
            let now = clock.now();
            for p in pacers.iter_mut().filter(|p| p.deadline() <= now) {
                let d = p.deadline();
                p.begin(now);
                assert!(!p.end(d, now + US).missed);
                steps += 1;
            }
        }
        assert!(
            wakeups <= 101,
            "one wake-up per millisecond, not per loop: {wakeups}"
        );
        assert!((7400..=7600).contains(&steps), "{steps}");
    }
}
