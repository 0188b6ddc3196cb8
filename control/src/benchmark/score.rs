//! The RealAI score (realaigym.md §3, DP `analysis/leaderboard.py` `leaderboard_scores`),
//! with each board's weights and normalisations as data (the boards'
//! `create_leaderboard.py`).
//!
//! - v1: S = success · (1 − Σ_c w_c m_c / n_c)
//! - v2: S = success · (1 − (1/N_w) Σ_c tanh(π w_c m_c / n_c)), N_w = number of non-zero
//!   weights
//! - v3: S = w_uptime · uptime / n_uptime = uptime / 60 s
//!
//! An unsuccessful run scores 0. `leaderboard.py` multiplies instead, and for a trajectory
//! cut short (swing-up time ∞, see [`super::metrics::swingup_time_s`]) v1 gives
//! 0 · (1 − ∞) = NaN there; 0 is what the multiplication means for every finite case.

use super::metrics::Metrics;

/// A scored criterion: one metric of §2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Criterion {
    /// Swing-up time (s).
    SwingupTime,
    /// Maximum |u| (N·m).
    MaxTau,
    /// Energy (J).
    Energy,
    /// Integrated torque (N·m·s).
    IntegratedTau,
    /// Torque cost (R = I).
    TorqueCost,
    /// Torque smoothness (N·m).
    TauSmoothness,
    /// Velocity cost (Q = I).
    VelocityCost,
    /// Uptime (s), v3 only.
    Uptime,
}

impl Metrics {
    /// The metric a criterion scores.
    pub fn value(&self, criterion: Criterion) -> f64 {
        match criterion {
            Criterion::SwingupTime => self.swingup_time_s,
            Criterion::MaxTau => self.max_tau_nm,
            Criterion::Energy => self.energy_j,
            Criterion::IntegratedTau => self.integrated_tau_nm_s,
            Criterion::TorqueCost => self.torque_cost,
            Criterion::TauSmoothness => self.tau_smoothness_nm,
            Criterion::VelocityCost => self.velocity_cost,
            Criterion::Uptime => self.uptime_s,
        }
    }
}

/// Which score formula of §3.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScoreVersion {
    /// Weighted sum.
    V1,
    /// tanh form.
    V2,
    /// Uptime over the run length.
    V3,
}

/// One criterion's weight w_c and normalisation n_c.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weight {
    /// The criterion.
    pub criterion: Criterion,
    /// w_c.
    pub weight: f64,
    /// n_c (the metric's unit).
    pub norm: f64,
}

const fn w(criterion: Criterion, weight: f64, norm: f64) -> Weight {
    Weight {
        criterion,
        weight,
        norm,
    }
}

/// A board's score: the formula and its weights. Criteria absent from `weights` have
/// weight 0 (the "0 / –" cells of §3) and neither score nor count in N_w.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoreTable {
    /// Which board's table (their leaderboard's directory name).
    pub name: &'static str,
    /// The formula.
    pub version: ScoreVersion,
    /// The scored criteria.
    pub weights: &'static [Weight],
}

/// §3 "v1 sim": DP `leaderboard/pendubot/simulation_v1/create_leaderboard.py`.
pub const SIM_V1: ScoreTable = ScoreTable {
    name: "simulation_v1",
    version: ScoreVersion::V1,
    weights: &[
        w(Criterion::SwingupTime, 0.2, 10.0),
        w(Criterion::MaxTau, 0.1, 6.0),
        w(Criterion::Energy, 0.1, 100.0),
        w(Criterion::IntegratedTau, 0.1, 60.0),
        w(Criterion::TorqueCost, 0.1, 360.0),
        w(Criterion::TauSmoothness, 0.2, 12.0),
        w(Criterion::VelocityCost, 0.2, 1000.0),
    ],
};

/// §3 "v2 sim": DP `leaderboard/pendubot/simulation_v2/create_leaderboard.py`.
pub const SIM_V2: ScoreTable = ScoreTable {
    name: "simulation_v2",
    version: ScoreVersion::V2,
    weights: &[
        w(Criterion::SwingupTime, 1.0, 20.0),
        w(Criterion::Energy, 1.0, 60.0),
        w(Criterion::TorqueCost, 1.0, 20.0),
        w(Criterion::TauSmoothness, 1.0, 0.1),
        w(Criterion::VelocityCost, 1.0, 400.0),
    ],
};

/// §3 "v1 real": DP `leaderboard/pendubot/real_hardware_v1/create_leaderboard.py` (the
/// simulation v1 table).
pub const REAL_V1: ScoreTable = ScoreTable {
    name: "real_hardware_v1",
    version: ScoreVersion::V1,
    weights: SIM_V1.weights,
};

/// §3 "v2 real, real-perturbed": DP `real_hardware_v2` and `real_hardware_perturbed_v2`.
pub const REAL_V2: ScoreTable = ScoreTable {
    name: "real_hardware_v2",
    version: ScoreVersion::V2,
    weights: &[
        w(Criterion::SwingupTime, 1.0, 20.0),
        w(Criterion::Energy, 1.0, 60.0),
        w(Criterion::TorqueCost, 1.0, 100.0),
        w(Criterion::TauSmoothness, 1.0, 4.0),
        w(Criterion::VelocityCost, 1.0, 400.0),
    ],
};

/// §3 "v3": DP `leaderboard/pendubot/simulation_v3` (`{"uptime": 1}/{"uptime": 60}`).
pub const SIM_V3: ScoreTable = ScoreTable {
    name: "simulation_v3",
    version: ScoreVersion::V3,
    weights: &[w(Criterion::Uptime, 1.0, 60.0)],
};

impl ScoreTable {
    /// N_w of v2: how many weights are non-zero.
    pub fn nonzero_weights(&self) -> usize {
        self.weights.iter().filter(|w| w.weight != 0.0).count()
    }

    /// The RealAI score of one trajectory's metrics (§3).
    pub fn score(&self, m: &Metrics) -> f64 {
        let ratio = |w: &Weight| w.weight * m.value(w.criterion) / w.norm;
        match self.version {
            ScoreVersion::V1 if m.success => 1.0 - self.weights.iter().map(ratio).sum::<f64>(),
            ScoreVersion::V2 if m.success => {
                let n_w = self.nonzero_weights() as f64;
                let penalty: f64 = self
                    .weights
                    .iter()
                    .map(|w| (std::f64::consts::PI * ratio(w)).tanh())
                    .sum();
                1.0 - penalty / n_w
            }
            ScoreVersion::V1 | ScoreVersion::V2 => 0.0,
            ScoreVersion::V3 => self
                .weights
                .iter()
                .filter(|w| w.criterion == Criterion::Uptime)
                .map(ratio)
                .sum(),
        }
    }

    /// A hardware row (§3): the experiments' scores, "Best" = the maximum, "Average" = the
    /// mean, the best experiment's metrics, successes counted. Ties for best go to the first
    /// experiment in the given order (`np.argmax`; `leaderboard.py` orders experiments by
    /// sorted path, `experiment01` … `experiment10`). `None` for no experiments.
    pub fn hardware_row(&self, experiments: &[Metrics]) -> Option<HardwareRow> {
        let scores: Vec<f64> = experiments.iter().map(|m| self.score(m)).collect();
        let (best_index, &best_score) = scores.iter().enumerate().fold(
            None,
            |best: Option<(usize, &f64)>, (i, s)| match best {
                Some((_, b)) if *s <= *b => best,
                _ => Some((i, s)),
            },
        )?;
        Some(HardwareRow {
            best_index,
            best: experiments[best_index],
            best_score,
            average_score: scores.iter().sum::<f64>() / scores.len() as f64,
            successes: experiments.iter().filter(|m| m.success).count(),
            experiments: experiments.len(),
        })
    }
}

/// One hardware leaderboard row: 10 experiments reduced as §3 says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HardwareRow {
    /// Index of the best-scoring experiment (the first of equals).
    pub best_index: usize,
    /// Its metrics: the row shows these.
    pub best: Metrics,
    /// "Best RealAI Score".
    pub best_score: f64,
    /// "Average RealAI Score": the mean over every experiment, failures (0) included.
    pub average_score: f64,
    /// Successful experiments (shown as `successes/experiments`).
    pub successes: usize,
    /// How many experiments the row has (10 on the boards).
    pub experiments: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// Metrics with the given values and success; uptime and swing-ups 0.
    fn metrics(t: f64, e: f64, tau: f64, int: f64, cost: f64, smooth: f64, v: f64) -> Metrics {
        Metrics {
            swingup_time_s: t,
            success: true,
            max_tau_nm: tau,
            energy_j: e,
            integrated_tau_nm_s: int,
            torque_cost: cost,
            tau_smoothness_nm: smooth,
            velocity_cost: v,
            uptime_s: 0.0,
            swingups: 0,
        }
    }

    /// `x` rounded to `places` decimals, as the leaderboard prints it (`round(x, places)`).
    fn rounded(x: f64, places: usize) -> f64 {
        format!("{x:.places$}").parse().expect("a number")
    }

    /// Half a unit of the published rounding per criterion: 2 decimals, smoothness 3
    /// (`leaderboard.py`'s `round(…, 2)` and `round(tau_smoothness, 3)`).
    fn half_unit(c: Criterion) -> f64 {
        if c == Criterion::TauSmoothness {
            0.0005
        } else {
            0.005
        }
    }

    /// The scores the true metrics can have, given their published rounding: every score
    /// is monotone (non-increasing) in each metric, so the extremes are at the corners.
    fn score_interval(table: &ScoreTable, m: &Metrics) -> (f64, f64) {
        let shifted = |sign: f64| {
            let mut s = *m;
            for w in table.weights {
                let h = sign * half_unit(w.criterion);
                match w.criterion {
                    Criterion::SwingupTime => s.swingup_time_s += h,
                    Criterion::MaxTau => s.max_tau_nm += h,
                    Criterion::Energy => s.energy_j += h,
                    Criterion::IntegratedTau => s.integrated_tau_nm_s += h,
                    Criterion::TorqueCost => s.torque_cost += h,
                    Criterion::TauSmoothness => {
                        s.tau_smoothness_nm = (s.tau_smoothness_nm + h).max(0.0)
                    }
                    Criterion::VelocityCost => s.velocity_cost += h,
                    Criterion::Uptime => s.uptime_s += h,
                }
            }
            table.score(&s)
        };
        (shifted(1.0), shifted(-1.0))
    }

    /// realaigym.md §3, v1 (LB `archived_leaderboards/pendubot_simulation_performance_leaderboard_v1.csv`):
    /// name, t_su, E, max τ, ∫|τ|, τ cost, smooth, v cost, published score.
    const V1_ROWS: [(&str, [f64; 7], f64); 8] = [
        (
            "MC-PILCO",
            [1.43, 12.67, 2.4, 3.48, 7.77, 0.07, 94.68],
            0.891,
        ),
        (
            "SAC LQR",
            [0.66, 9.29, 5.0, 2.14, 8.51, 0.174, 44.99],
            0.876,
        ),
        (
            "iLQR MPC (free)",
            [0.65, 9.98, 6.0, 2.39, 10.56, 0.026, 44.16],
            0.861,
        ),
        (
            "iLQR Riccati gains",
            [4.2, 9.06, 1.66, 2.64, 1.97, 0.008, 137.2],
            0.847,
        ),
        (
            "iLQR MPC stabilization",
            [4.19, 9.14, 1.75, 2.8, 2.04, 0.019, 136.95],
            0.845,
        ),
        ("TVLQR", [4.2, 9.06, 2.82, 2.57, 2.0, 0.031, 137.31], 0.827),
        (
            "DQN LQR",
            [1.95, 14.44, 5.0, 5.92, 25.44, 1.452, 34.79],
            0.815,
        ),
        (
            "Energy PFL",
            [4.8, 53.75, 3.0, 12.28, 33.06, 0.136, 870.16],
            0.594,
        ),
    ];

    /// realaigym.md §3, v2 (LB `leaderboards/pendubot_simulation_performance_leaderboard_v2.csv`):
    /// name, t_su, E, τ cost, smooth, v cost, published score (max τ, ∫|τ| not scored).
    const V2_ROWS: [(&str, [f64; 5], f64); 7] = [
        ("History SAC", [1.15, 7.67, 2.36, 0.007, 62.07], 0.682),
        ("AR-EAPO", [1.15, 7.72, 2.43, 0.01, 64.33], 0.659),
        ("evolsac", [0.71, 9.83, 4.37, 0.014, 58.15], 0.596),
        (
            "iLQR Riccati gains",
            [4.13, 9.53, 1.25, 0.005, 211.34],
            0.536,
        ),
        ("TVLQR", [4.13, 9.53, 1.26, 0.007, 211.12], 0.526),
        ("MC-PILCO", [1.14, 8.35, 2.42, 0.054, 114.26], 0.48),
        (
            "iLQR MPC stabilization",
            [4.12, 9.91, 1.77, 0.083, 211.98],
            0.353,
        ),
    ];

    fn v1_metrics(m: [f64; 7]) -> Metrics {
        metrics(m[0], m[1], m[2], m[3], m[4], m[5], m[6])
    }

    fn v2_metrics(m: [f64; 5]) -> Metrics {
        metrics(m[0], m[1], 0.0, 0.0, m[2], m[3], m[4])
    }

    #[test]
    fn every_published_v1_row_reproduces_its_score() {
        for (name, m, published) in V1_ROWS {
            let s = SIM_V1.score(&v1_metrics(m));
            // v1 is linear with small weights: the published metrics' rounding moves the
            // score by < 2.1e-4, and every row lands on its published three decimals.
            assert_eq!(rounded(s, 3), published, "{name}: {s}");
            let (lo, hi) = score_interval(&SIM_V1, &v1_metrics(m));
            assert!(lo - 5e-4 <= published && published <= hi + 5e-4, "{name}");
        }
    }

    #[test]
    fn every_published_v2_row_is_reachable_from_its_rounded_metrics() {
        // tanh(π m / 0.1) on the smoothness: its third decimal moves the score by up to
        // π/0.1 · 0.0005 / 5 ≈ 3e-3, so the published score is checked against the
        // interval the rounded metrics allow, widened by its own rounding.
        for (name, m, published) in V2_ROWS {
            let (lo, hi) = score_interval(&SIM_V2, &v2_metrics(m));
            assert!(
                lo - 5e-4 <= published && published <= hi + 5e-4,
                "{name}: published {published} outside [{lo}, {hi}]"
            );
        }
    }

    #[test]
    fn the_published_rows_tell_the_tables_apart() {
        // The same check with the hardware normalisations (τ cost / 100, smoothness / 4)
        // or the v1 formula misses published rows: the cross-check can fail.
        let misses = |table: &ScoreTable| {
            V2_ROWS
                .iter()
                .filter(|(_, m, published)| {
                    let (lo, hi) = score_interval(table, &v2_metrics(*m));
                    !(lo - 5e-4 <= *published && *published <= hi + 5e-4)
                })
                .count()
        };
        assert_eq!(misses(&SIM_V2), 0);
        assert_eq!(misses(&REAL_V2), V2_ROWS.len());
        let v1_misses = V1_ROWS
            .iter()
            .filter(|(_, m, p)| rounded(REAL_V2.score(&v1_metrics(*m)), 3) != *p)
            .count();
        assert_eq!(v1_misses, V1_ROWS.len());
    }

    #[test]
    fn full_precision_published_rows_match_to_rounding() {
        // The per-entry `scores.csv` files keep every digit (LB `data/pendubot/simulation/
        // <entry>/scores.csv` for v1, `data/pendubot/simulation_v2/<entry>/scores.csv`
        // for v2): t_su, E, max τ, ∫|τ|, τ cost, smooth, v cost → score.
        let v1 = [
            (
                [
                    1.434000000000001,
                    12.666905245850538,
                    2.3999999999999924,
                    3.4807781978300953,
                    7.771821158845827,
                    0.07019273534072612,
                    94.68325073068834,
                ],
                0.8905864294784924,
            ),
            (
                [
                    0.6560000000000005,
                    9.293453845362682,
                    5.0,
                    2.1410970767552406,
                    8.505682175792453,
                    0.1739748006061814,
                    44.991477664812365,
                ],
                0.8764241526570374,
            ),
            (
                [
                    0.6520000000000005,
                    9.981516565512239,
                    6.0,
                    2.3907457276568347,
                    10.564673084266172,
                    0.026090464241771163,
                    44.162615917281336,
                ],
                0.8607919115552778,
            ),
            (
                [
                    4.803999999999693,
                    53.75143174819061,
                    3.0,
                    12.283886153403476,
                    33.05626146018781,
                    0.1358392938407423,
                    870.1566319158671,
                ],
                0.594217815198905,
            ),
        ];
        for (m, published) in v1 {
            let s = SIM_V1.score(&v1_metrics(m));
            assert!((s - published).abs() < 1e-12, "{s} vs {published}");
        }
        // History SAC, MC-PILCO, iLQR Riccati gains: t_su, E, τ cost, smooth, v cost.
        let v2 = [
            (
                [
                    1.1520000000000008,
                    7.673973574502183,
                    2.359531440786147,
                    0.007146586919567306,
                    62.072620040729596,
                ],
                0.6823779743749803,
            ),
            (
                [
                    1.1380000000000008,
                    8.346170584799614,
                    2.424529125027399,
                    0.05389399646663416,
                    114.2579014428372,
                ],
                0.4797920906741808,
            ),
            (
                [
                    4.129999999999767,
                    9.529696854965655,
                    1.2545789509915404,
                    0.005226075499991789,
                    211.340945049372,
                ],
                0.5360782661781311,
            ),
        ];
        for (m, published) in v2 {
            let s = SIM_V2.score(&v2_metrics(m));
            assert!((s - published).abs() < 1e-12, "{s} vs {published}");
        }
    }

    #[test]
    fn weights_and_formulas_by_hand() {
        assert_eq!(SIM_V2.nonzero_weights(), 5);
        assert_eq!(REAL_V2.nonzero_weights(), 5);
        let sum: f64 = SIM_V1.weights.iter().map(|w| w.weight).sum();
        assert!((sum - 1.0).abs() < 1e-15);
        assert_eq!(REAL_V1.weights, SIM_V1.weights);

        // v1 at t_su 5, max τ 3, E 50, ∫|τ| 30, cost 180, smooth 6, v 500: every ratio
        // m/n is 1/2, so S = 1 − Σ w/2 = 1 − 1/2.
        let half = metrics(5.0, 50.0, 3.0, 30.0, 180.0, 6.0, 500.0);
        assert!((SIM_V1.score(&half) - 0.5).abs() < 1e-15);
        // v2 at t_su 20, E 60, cost 20, smooth 0.1, v 400: every ratio is 1,
        // S = 1 − tanh(π).
        let one = metrics(20.0, 60.0, 123.0, 456.0, 20.0, 0.1, 400.0);
        assert!((SIM_V2.score(&one) - (1.0 - PI.tanh())).abs() < 1e-15);
        // Metrics at zero score 1 in both.
        let zero = metrics(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        assert_eq!(SIM_V1.score(&zero), 1.0);
        assert_eq!(SIM_V2.score(&zero), 1.0);
    }

    #[test]
    fn failure_scores_zero_even_when_the_time_is_infinite() {
        let mut cut_short = metrics(f64::INFINITY, 10.0, 2.0, 3.0, 4.0, 0.1, 100.0);
        cut_short.success = false;
        assert_eq!(SIM_V1.score(&cut_short), 0.0);
        assert_eq!(SIM_V2.score(&cut_short), 0.0);
        assert_eq!(REAL_V2.score(&cut_short), 0.0);
        let mut never_up = metrics(10.0, 10.0, 2.0, 3.0, 4.0, 0.1, 100.0);
        never_up.success = false;
        assert_eq!(SIM_V1.score(&never_up), 0.0);
    }

    #[test]
    fn v3_is_uptime_over_sixty_seconds_and_reproduces_the_icra_rows() {
        let mut m = metrics(f64::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        m.success = false;
        m.uptime_s = 30.0;
        assert_eq!(SIM_V3.score(&m), 0.5);
        // LB `leaderboards/icra2025/ICRA_2025_pendubot_simulation_results.csv`: uptime
        // (three decimals; realaigym.md §3 rounds VIMPPI's to 47.9 s) → score.
        let rows = [
            ("MC-PILCO", 30.55, 0.509),
            ("VIMPPI", 47.926, 0.799),
            ("AcadosMpc", 43.554, 0.726),
            ("AR-EAPO", 45.538, 0.759),
            ("prx", 14.396, 0.24),
        ];
        for (name, uptime, published) in rows {
            m.uptime_s = uptime;
            assert_eq!(rounded(SIM_V3.score(&m), 3), published, "{name}");
        }
    }

    #[test]
    fn a_hardware_row_takes_the_best_experiment_and_averages_all() {
        // Scores 1 − 0.02·t_su with everything else 0: t_su 5 → 0.9, 2.5 → 0.95, 2.5 → 0.95.
        let at = |t: f64, success: bool| Metrics {
            success,
            ..metrics(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        };
        let runs = [at(5.0, true), at(2.5, true), at(9.0, false), at(2.5, true)];
        let row = REAL_V1.hardware_row(&runs).expect("four experiments");
        // The first of the two 0.95s.
        assert_eq!(row.best_index, 1);
        assert_eq!(row.best, runs[1]);
        assert!((row.best_score - 0.95).abs() < 1e-15);
        // (0.9 + 0.95 + 0 + 0.95) / 4 = 0.7.
        assert!((row.average_score - 0.7).abs() < 1e-15);
        assert_eq!((row.successes, row.experiments), (3, 4));
        assert!(REAL_V1.hardware_row(&[]).is_none());
    }
}
