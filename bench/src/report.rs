//! What a bench run produces: figures (median, min, max over `--runs`), the machine it ran
//! on, a terminal table and a JSON document.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;
use serde_json::Value;

/// One figure over several runs.
#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    /// The scenario (`core`, `sessions`, …) and its point, e.g. `sessions N=100`.
    pub scenario: String,
    /// What is measured, e.g. `miss_pct`.
    pub metric: String,
    /// Its unit, e.g. `%`, `µs`, `steps/s`.
    pub unit: String,
    /// Median over the runs.
    pub median: f64,
    /// Smallest run.
    pub min: f64,
    /// Largest run.
    pub max: f64,
    /// Every run's value, in order.
    pub runs: Vec<f64>,
    /// The goal, in words, when this figure has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal: Option<String>,
    /// Whether the median meets the goal.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ok: Option<bool>,
}

/// The median of `v` (the mean of the middle two for an even count); 0 for none.
pub fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| !x.is_nan()).collect();
    if s.is_empty() {
        return 0.0;
    }
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

impl Figure {
    /// A figure from each run's value.
    pub fn new(scenario: &str, metric: &str, unit: &str, runs: Vec<f64>) -> Figure {
        let min = runs.iter().copied().fold(f64::INFINITY, f64::min);
        let max = runs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Figure {
            scenario: scenario.into(),
            metric: metric.into(),
            unit: unit.into(),
            median: median(&runs),
            min: if runs.is_empty() { 0.0 } else { min },
            max: if runs.is_empty() { 0.0 } else { max },
            runs,
            goal: None,
            ok: None,
        }
    }

    /// With a goal and whether the median meets it.
    pub fn goal(mut self, goal: impl Into<String>, ok: bool) -> Figure {
        self.goal = Some(goal.into());
        self.ok = Some(ok);
        self
    }
}

/// Per-run values of several metrics, collected run by run, turned into figures.
#[derive(Debug, Default)]
pub struct Runs {
    /// metric → (unit, values) in insertion order of metrics.
    values: Vec<(String, String, Vec<f64>)>,
}

impl Runs {
    /// Records one run's value of `metric`.
    pub fn push(&mut self, metric: &str, unit: &str, v: f64) {
        match self.values.iter_mut().find(|(m, _, _)| m == metric) {
            Some((_, _, vals)) => vals.push(v),
            None => self.values.push((metric.into(), unit.into(), vec![v])),
        }
    }

    /// The median so far of `metric` (0 when never recorded).
    pub fn median_of(&self, metric: &str) -> f64 {
        self.values
            .iter()
            .find(|(m, _, _)| m == metric)
            .map(|(_, _, v)| median(v))
            .unwrap_or(0.0)
    }

    /// Every metric as a figure of `scenario`.
    pub fn figures(&self, scenario: &str) -> Vec<Figure> {
        self.values
            .iter()
            .map(|(m, u, v)| Figure::new(scenario, m, u, v.clone()))
            .collect()
    }
}

/// The machine a report was measured on.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    /// CPUs this process may use.
    pub cores: usize,
    /// `/proc/cpuinfo`'s model name.
    pub cpu_model: String,
    /// The kernel release.
    pub kernel: String,
    /// `/proc/loadavg` at the start of the run (1, 5, 15 min).
    pub load_start: [f64; 3],
    /// `/proc/loadavg` at the end.
    pub load_end: [f64; 3],
    /// Whether the bench's own baseline thread got SCHED_FIFO (`None`: no baseline ran,
    /// as in `soak` and `core`).
    pub fifo_granted: Option<bool>,
    /// What the server reported under `/healthz` → `rt` (the last server started).
    pub server_rt: Value,
    /// `kernel.sched_rt_runtime_us` (RT throttling; -1: off).
    pub sched_rt_runtime_us: Option<i64>,
    /// Unix time of the start (s).
    pub started_unix_s: u64,
}

/// `/proc/loadavg`'s three averages.
pub fn load_average() -> [f64; 3] {
    let text = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let mut it = text.split_whitespace().map(|s| s.parse().unwrap_or(0.0));
    [
        it.next().unwrap_or(0.0),
        it.next().unwrap_or(0.0),
        it.next().unwrap_or(0.0),
    ]
}

impl Machine {
    /// This machine, now.
    pub fn probe() -> Machine {
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, m)| m.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|_| "unknown".into());
        let sched_rt_runtime_us = std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us")
            .ok()
            .and_then(|s| s.trim().parse().ok());
        Machine {
            cores: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1),
            cpu_model,
            kernel,
            load_start: load_average(),
            load_end: [0.0; 3],
            fifo_granted: None,
            server_rt: Value::Null,
            sched_rt_runtime_us,
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
        }
    }
}

/// A whole bench run.
#[derive(Debug, Serialize)]
pub struct Report {
    /// The command line that produced it.
    pub command: Vec<String>,
    /// Where it ran.
    pub machine: Machine,
    /// Every figure.
    pub figures: Vec<Figure>,
    /// Scenario-specific detail (curves, per-thread CPU, search steps), by scenario.
    pub detail: BTreeMap<String, Value>,
}

impl Report {
    /// An empty report of this process's command line.
    pub fn new() -> Report {
        Report {
            command: std::env::args().collect(),
            machine: Machine::probe(),
            figures: Vec::new(),
            detail: BTreeMap::new(),
        }
    }

    /// The terminal table.
    pub fn table(&self) -> String {
        let mut o = String::new();
        let m = &self.machine;
        let _ = writeln!(
            o,
            "# {} cores, {}, Linux {}; load {:.2} {:.2} {:.2} → {:.2} {:.2} {:.2}; bench FIFO {}; server rt {}",
            m.cores,
            m.cpu_model,
            m.kernel,
            m.load_start[0],
            m.load_start[1],
            m.load_start[2],
            m.load_end[0],
            m.load_end[1],
            m.load_end[2],
            match m.fifo_granted {
                Some(true) => "yes",
                Some(false) => "no",
                None => "not run",
            },
            m.server_rt
        );
        let w = self
            .figures
            .iter()
            .map(|f| f.scenario.len())
            .max()
            .unwrap_or(8)
            .max(8);
        let mw = self
            .figures
            .iter()
            .map(|f| f.metric.len())
            .max()
            .unwrap_or(6)
            .max(6);
        let _ = writeln!(
            o,
            "{:w$}  {:mw$}  {:>12}  {:>12}  {:>12}  {:8}  {:4}  goal",
            "scenario", "metric", "median", "min", "max", "unit", "ok"
        );
        for f in &self.figures {
            let _ = writeln!(
                o,
                "{:w$}  {:mw$}  {:>12}  {:>12}  {:>12}  {:8}  {:4}  {}",
                f.scenario,
                f.metric,
                num(f.median),
                num(f.min),
                num(f.max),
                f.unit,
                match f.ok {
                    Some(true) => "yes",
                    Some(false) => "NO",
                    None => "",
                },
                f.goal.as_deref().unwrap_or("")
            );
        }
        o
    }
}

impl Default for Report {
    fn default() -> Self {
        Self::new()
    }
}

/// A number for the table: 4 significant digits, thousands as plain digits.
fn num(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 1000.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else if a >= 0.1 {
        format!("{v:.3}")
    } else {
        format!("{v:.4}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_min_max() {
        let f = Figure::new("s", "m", "u", vec![3.0, 1.0, 2.0, 10.0]);
        assert_eq!((f.median, f.min, f.max), (2.5, 1.0, 10.0));
        assert_eq!(median(&[5.0]), 5.0);
        assert_eq!(median(&[]), 0.0);
    }
}
