//! What the hypervisor takes from this machine: each CPU's *steal* time (time its vCPU
//! was runnable but the host ran something else) from `/proc/stat`. A stolen vCPU stalls
//! whatever runs on it, a SCHED_FIFO loop included, so a window's misses are read beside
//! the time the host stole in it: misses that come with steal are the host's, not the
//! server's.

/// Per-CPU steal time so far, ms (`/proc/stat`'s eighth field, in USER_HZ ticks of 10 ms
/// on Linux; the kernel accumulates it in ns, so a difference is exact to one tick).
/// Empty where `/proc/stat` is missing.
pub fn steal_ms() -> Vec<f64> {
    std::fs::read_to_string("/proc/stat")
        .map(|t| parse_steal_ms(&t))
        .unwrap_or_default()
}

/// USER_HZ: every Linux architecture pendulab runs on exports 100 ticks a second.
const TICK_MS: f64 = 10.0;

fn parse_steal_ms(stat: &str) -> Vec<f64> {
    stat.lines()
        .filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit))
        .map(|l| {
            l.split_whitespace()
                .nth(8)
                .and_then(|v| v.parse::<f64>().ok())
                .unwrap_or(0.0)
                * TICK_MS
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

/// A stopwatch of the host's steal: what it took from all CPUs since [`Steal::start`].
pub struct Steal(Vec<f64>);

impl Steal {
    /// Reads the steal so far.
    pub fn start() -> Steal {
        Steal(steal_ms())
    }

    /// Steal since the start, summed over the CPUs (ms).
    pub fn total_ms(&self) -> f64 {
        steal_delta(&self.0, &steal_ms()).iter().sum()
    }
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
        assert_eq!(parse_steal_ms(stat), vec![30.0, 40.0]);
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
