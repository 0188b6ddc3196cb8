//! What the hypervisor takes from this machine: each CPU's *steal* time (time its vCPU
//! was runnable but the host ran something else) from `/proc/stat`. A stolen vCPU stalls
//! whatever runs on it, a SCHED_FIFO loop included, so a window's misses are read beside
//! the time the host stole in it: misses that come with steal are the host's, not the
//! server's.

/// Per-CPU steal time so far, ms (`/proc/stat`'s eighth field, in USER_HZ ticks of 10 ms
/// on Linux; the kernel accumulates it in ns, so a difference is exact to one tick).
/// Empty where `/proc/stat` is missing.
pub fn steal_ms() -> Vec<f64> {
    cpu_times().into_iter().map(|c| c.steal_ms).collect()
}

/// USER_HZ: every Linux architecture pendulab runs on exports 100 ticks a second.
const TICK_MS: f64 = 10.0;

/// One CPU's time so far (ms).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CpuTimes {
    /// Idle or waiting for I/O. Measured exactly on a tickless kernel, where the busy
    /// fields are sampled at the tick: a 1 kHz loop that sleeps between steps can be
    /// asleep at every tick and look idle there.
    pub idle_ms: f64,
    /// Runnable but not run by the host.
    pub steal_ms: f64,
}

/// Every CPU's times so far, from `/proc/stat` (empty where it is missing).
pub fn cpu_times() -> Vec<CpuTimes> {
    std::fs::read_to_string("/proc/stat")
        .map(|t| parse_cpu_times(&t))
        .unwrap_or_default()
}

fn parse_cpu_times(stat: &str) -> Vec<CpuTimes> {
    stat.lines()
        .filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit))
        .map(|l| {
            let f: Vec<f64> = l
                .split_whitespace()
                .skip(1)
                .map(|v| v.parse::<f64>().unwrap_or(0.0) * TICK_MS)
                .collect();
            let get = |i: usize| f.get(i).copied().unwrap_or(0.0);
            // user nice system idle iowait irq softirq steal …
            CpuTimes {
                idle_ms: get(3) + get(4),
                steal_ms: get(7),
            }
        })
        .collect()
}

/// The steal between two readings, per CPU, ms.
pub fn steal_delta(before: &[f64], after: &[f64]) -> Vec<f64> {
    after
        .iter()
        .zip(before)
        .map(|(a, b)| (a - b).max(0.0))
        .collect()
}

/// A stopwatch of the machine's CPUs: what the host stole from them, and how busy the
/// guest kept them, since [`Steal::start`].
pub struct Steal(Vec<CpuTimes>, std::time::Instant);

impl Steal {
    /// Reads the times so far.
    pub fn start() -> Steal {
        Steal(cpu_times(), std::time::Instant::now())
    }

    fn since(&self, f: impl Fn(&CpuTimes) -> f64) -> f64 {
        let now: Vec<f64> = cpu_times().iter().map(&f).collect();
        let then: Vec<f64> = self.0.iter().map(f).collect();
        steal_delta(&then, &now).iter().sum()
    }

    /// Steal since the start, summed over the CPUs (ms).
    pub fn total_ms(&self) -> f64 {
        self.since(|c| c.steal_ms)
    }

    /// The guest's busy time since the start, summed over the CPUs (ms): what was
    /// neither idle nor stolen.
    pub fn busy_ms(&self) -> f64 {
        let wall_ms = 1e3 * self.1.elapsed().as_secs_f64() * self.0.len() as f64;
        (wall_ms - self.since(|c| c.idle_ms) - self.total_ms()).max(0.0)
    }
}

/// Clock ticks per second of `/proc/*/stat` times.
fn ticks_per_s() -> f64 {
    rustix::param::clock_ticks_per_second() as f64
}

/// utime + stime of a `/proc/…/stat` file, in seconds.
pub fn proc_cpu_s(path: &str) -> f64 {
    let Ok(text) = std::fs::read_to_string(path) else {
        return 0.0;
    };
    // Fields after the command name, which may hold spaces: state is field 3, utime 14.
    let Some((_, rest)) = text.rsplit_once(')') else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let get = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (get(11) + get(12)) / ticks_per_s()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steal_is_the_eighth_field_of_each_cpu_line_only() {
        let stat = "cpu  2386 0 711 12077 94 0 19 7 0 0\n\
                    cpu0 1077 0 258 6279 13 0 7 3 0 0\n\
                    cpu1 1308 0 453 5798 81 0 12 4 0 0\n\
                    intr 1234 5 6\nctxt 999\n";
        let t = parse_cpu_times(stat);
        let steal: Vec<f64> = t.iter().map(|c| c.steal_ms).collect();
        assert_eq!(steal, vec![30.0, 40.0]);
        // idle + iowait, ticks → ms
        assert_eq!(t[0].idle_ms, (6279.0 + 13.0) * 10.0);
        assert_eq!(t[1].idle_ms, (5798.0 + 81.0) * 10.0);
        assert_eq!(steal_delta(&[30.0, 40.0], &[50.0, 40.0]), vec![20.0, 0.0]);
    }

    #[test]
    fn this_machine_reports_one_steal_figure_per_cpu() {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        let s = steal_ms();
        if std::path::Path::new("/proc/stat").exists() {
            // available_parallelism honours the affinity mask, /proc/stat lists every CPU.
            assert!(s.len() >= n, "{} CPUs in /proc/stat, {n} usable", s.len());
            assert!(s.iter().all(|v| *v >= 0.0));
        }
    }
}
