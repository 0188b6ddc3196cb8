//! The leaderboard metrics of realaigym.md §2 (DP `analysis/leaderboard.py`), one function
//! per row of its table.
//!
//! Notation: N rows, Δt_k = t_{k+1} − t_k, sums over the intervals k = 0…N−2 (the torque
//! u_k and the state x_k at the start of each). Sums run in row order; numpy sums pairwise,
//! so the two agree to rounding, not bit for bit.
//!
//! Where the table is terse, these functions follow `leaderboard.py`, and each says so:
//! the maximum torque and the smoothness read every row (not only k ≤ N−2), the uptime and
//! the swing-up count read every row with a backward interval, and the swing-up time never
//! looks at rows 0 and N−1.

use super::trajectory::{end_effector_height_m, RelState, Trajectory};

/// `height=0.9` of `get_swingup_time`: "up" is above 0.9 (l1 + l2).
pub const HEIGHT_FRACTION: f64 = 0.9;

/// A trajectory shorter than this fraction of t_final has swing-up time ∞ (§2).
pub const COMPLETE_FRACTION: f64 = 0.99;

/// `deadtime=1.0` of `get_number_of_swingups` (s): a rising edge counts only if more than
/// this has passed since the last counted one.
pub const SWINGUP_DEADTIME_S: f64 = 1.0;

/// The height rule of §1/§2: up_k ⇔ y_ee,k > fraction · (l1 + l2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeightRule {
    /// The real link lengths [l1, l2] (m) of the board's model file.
    pub link_lengths_m: [f64; 2],
    /// 0.9 on every board.
    pub fraction: f64,
}

impl HeightRule {
    /// The leaderboards' rule, 0.9 (l1 + l2), for these link lengths.
    pub fn new(link_lengths_m: [f64; 2]) -> Self {
        Self {
            link_lengths_m,
            fraction: HEIGHT_FRACTION,
        }
    }

    /// The threshold fraction · (l1 + l2) (m): 0.45 m on every board (l1 + l2 = 0.5).
    pub fn threshold_m(&self) -> f64 {
        self.fraction * (self.link_lengths_m[0] + self.link_lengths_m[1])
    }

    /// Whether the end effector is strictly above the threshold (`ee_pos_y > goal_height`).
    pub fn is_up(&self, x: &RelState) -> bool {
        end_effector_height_m(x.q_rad, self.link_lengths_m) > self.threshold_m()
    }

    /// up_k for every row k = 0…N−1.
    pub fn up_flags(&self, traj: &Trajectory) -> Vec<bool> {
        traj.rows().iter().map(|r| self.is_up(&r.x)).collect()
    }
}

/// Every metric of one trajectory (§2), in the leaderboard's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Metrics {
    /// Swing-up time (s); ∞ for a trajectory cut short (see [`swingup_time_s`]).
    pub swingup_time_s: f64,
    /// swing-up time < t_{N−1}.
    pub success: bool,
    /// max |u| over both joints and every row (N·m).
    pub max_tau_nm: f64,
    /// Σ |Δq1 u1| + Σ |Δq2 u2| (J).
    pub energy_j: f64,
    /// Σ (|u1| + |u2|) Δt (N·m·s).
    pub integrated_tau_nm_s: f64,
    /// Σ uᵀ R u Δt with R = I; RealAIGym labels it N²m² (it is N²·m²·s).
    pub torque_cost: f64,
    /// std(Δu1) + std(Δu2), population std (N·m).
    pub tau_smoothness_nm: f64,
    /// Σ q̇ᵀ Q q̇ Δt with Q = I; RealAIGym labels it m²/s² (it is rad²/s).
    pub velocity_cost: f64,
    /// Time spent up (s), the v3 score's numerator.
    pub uptime_s: f64,
    /// Rising edges of "up" at least the dead time apart (v3, shown, not scored).
    pub swingups: u32,
}

impl Metrics {
    /// All metrics of `traj` under `rule`, for a board whose runs last `t_final_s`.
    pub fn of(traj: &Trajectory, rule: &HeightRule, t_final_s: f64) -> Self {
        let swingup_time_s = swingup_time_s(traj, rule, t_final_s);
        Self {
            swingup_time_s,
            success: is_success(traj, swingup_time_s),
            max_tau_nm: max_tau_nm(traj),
            energy_j: energy_j(traj),
            integrated_tau_nm_s: integrated_tau_nm_s(traj),
            torque_cost: torque_cost(traj),
            tau_smoothness_nm: tau_smoothness_nm(traj),
            velocity_cost: velocity_cost(traj),
            uptime_s: uptime_s(traj, rule),
            swingups: number_of_swingups(traj, rule),
        }
    }
}

/// Swing-up time, `get_swingup_time(method="height", has_to_stay=True)` (§2).
///
/// ∞ if t_{N−1} < 0.99 · t_final. Otherwise the scan runs k = N−2 down to 1 while up_k and
/// returns the time of the last up row it reached, or t_{N−1} if up_{N−2} is false. As in
/// `leaderboard.py` (`range(len(up) - 2, 0, -1)`) the scan never reads row N−1 (a
/// trajectory that is up until N−2 and falls at the last row still swung up) nor row 0 (up
/// from the start gives t_1, not t_0).
pub fn swingup_time_s(traj: &Trajectory, rule: &HeightRule, t_final_s: f64) -> f64 {
    let rows = traj.rows();
    let last = rows.len() - 1;
    if rows[last].t_s < COMPLETE_FRACTION * t_final_s {
        return f64::INFINITY;
    }
    let mut index = last;
    for k in (1..last).rev() {
        if !rule.is_up(&rows[k].x) {
            break;
        }
        index = k;
    }
    rows[index].t_s
}

/// Success: swing-up time < t_{N−1} (§2). False for ∞ and for "never up" (time t_{N−1}).
pub fn is_success(traj: &Trajectory, swingup_time_s: f64) -> bool {
    swingup_time_s < traj.t_last_s()
}

/// `get_max_tau`: max |u| over both joints. `np.max(np.abs(U))` reads every row, the last
/// one included (it is a maximum, not a sum over intervals).
pub fn max_tau_nm(traj: &Trajectory) -> f64 {
    traj.rows()
        .iter()
        .flat_map(|r| r.u_nm)
        .fold(0.0, |m: f64, u| m.max(u.abs()))
}

/// `get_energy`: Σ_k |Δq1,k · u1,k| + Σ_k |Δq2,k · u2,k|, Δq_k = q_{k+1} − q_k, on the
/// relative angles as stored (not wrapped).
pub fn energy_j(traj: &Trajectory) -> f64 {
    let per_joint = |j: usize| -> f64 {
        traj.rows()
            .windows(2)
            .map(|w| ((w[1].x.q_rad[j] - w[0].x.q_rad[j]) * w[0].u_nm[j]).abs())
            .sum()
    };
    per_joint(0) + per_joint(1)
}

/// `get_integrated_torque`: Σ_k |u1,k| Δt_k + Σ_k |u2,k| Δt_k.
pub fn integrated_tau_nm_s(traj: &Trajectory) -> f64 {
    let per_joint = |j: usize| -> f64 {
        traj.rows()
            .windows(2)
            .map(|w| w[0].u_nm[j].abs() * (w[1].t_s - w[0].t_s))
            .sum()
    };
    per_joint(0) + per_joint(1)
}

/// `get_torque_cost` with R = I: Σ_k (u1,k² + u2,k²) Δt_k.
pub fn torque_cost(traj: &Trajectory) -> f64 {
    traj.rows()
        .windows(2)
        .map(|w| {
            let [u1, u2] = w[0].u_nm;
            (u1 * u1 + u2 * u2) * (w[1].t_s - w[0].t_s)
        })
        .sum()
}

/// `get_tau_smoothness`: std(diff u1) + std(diff u2), numpy's population std (ddof 0) of
/// the N−1 differences u_{k+1} − u_k, so the last row's torque enters through its
/// difference.
pub fn tau_smoothness_nm(traj: &Trajectory) -> f64 {
    let per_joint = |j: usize| -> f64 {
        let diffs: Vec<f64> = traj
            .rows()
            .windows(2)
            .map(|w| w[1].u_nm[j] - w[0].u_nm[j])
            .collect();
        population_std(&diffs)
    };
    per_joint(0) + per_joint(1)
}

/// √(mean((x − mean x)²)), numpy's two-pass `np.std`.
fn population_std(x: &[f64]) -> f64 {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    (x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n).sqrt()
}

/// `get_velocity_cost` with Q = I: Σ_k (q̇1,k² + q̇2,k²) Δt_k.
pub fn velocity_cost(traj: &Trajectory) -> f64 {
    traj.rows()
        .windows(2)
        .map(|w| {
            let [v1, v2] = w[0].x.qd_rad_s;
            (v1 * v1 + v2 * v2) * (w[1].t_s - w[0].t_s)
        })
        .sum()
}

/// `get_uptime(method="height")`: Σ over every row k with up_k of its backward interval
/// `np.diff(T, prepend=0.0)`, i.e. t_0 for row 0 and t_k − t_{k−1} after. The §2 row
/// "(Δt_0 = t_0)" is this backward interval, not the forward Δt_k of the sums above; the
/// last row counts too.
pub fn uptime_s(traj: &Trajectory, rule: &HeightRule) -> f64 {
    let rows = traj.rows();
    rows.iter()
        .enumerate()
        .filter(|(_, r)| rule.is_up(&r.x))
        .map(|(k, r)| {
            if k == 0 {
                r.t_s
            } else {
                r.t_s - rows[k - 1].t_s
            }
        })
        .sum()
}

/// `get_number_of_swingups(method="height", deadtime=1.0)`: rising edges of up (the row
/// before is down; before row 0 counts as down) whose time exceeds the last *counted*
/// edge's by more than the dead time (strictly), the first measured from −deadtime. An
/// edge inside the dead time is dropped, not deferred; so a trajectory up from t_0 = 0
/// counts no swing-up (0 − (−1) = 1 is not > 1), one starting at t_0 = 0.002 counts one.
pub fn number_of_swingups(traj: &Trajectory, rule: &HeightRule) -> u32 {
    let mut last_counted_s = -SWINGUP_DEADTIME_S;
    let mut was_up = false;
    let mut count = 0;
    for row in traj.rows() {
        let up = rule.is_up(&row.x);
        if up && !was_up && row.t_s - last_counted_s > SWINGUP_DEADTIME_S {
            count += 1;
            last_counted_s = row.t_s;
        }
        was_up = up;
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::benchmark::trajectory::Row;
    use std::f64::consts::PI;

    const TOL: f64 = 1e-12;
    const LINKS: [f64; 2] = [0.3, 0.2];
    const UP: [f64; 2] = [PI, 0.0];
    const DOWN: [f64; 2] = [0.0, 0.0];

    fn row(t: f64, q: [f64; 2], qd: [f64; 2], u: [f64; 2]) -> Row {
        Row {
            t_s: t,
            x: RelState {
                q_rad: q,
                qd_rad_s: qd,
            },
            u_nm: u,
        }
    }

    /// Rows at the given times, up or down as flagged, at rest, no torque.
    fn poses(times: &[f64], up: &[bool]) -> Trajectory {
        Trajectory::new(
            times
                .iter()
                .zip(up)
                .map(|(&t, &u)| row(t, if u { UP } else { DOWN }, [0.0; 2], [0.0; 2]))
                .collect(),
        )
        .expect("valid")
    }

    fn rule() -> HeightRule {
        HeightRule::new(LINKS)
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= TOL
    }

    /// Four rows, uneven Δt = [0.5, 0.5, 1.0], l = [0.3, 0.2] (threshold 0.45 m).
    ///
    /// | k | t   | q1 | q2   | q̇1 | q̇2 | u1 | u2  | y_ee                     | up |
    /// |---|-----|----|------|----|----|----|-----|--------------------------|----|
    /// | 0 | 0   | 0  | 0    | 0  | 0  | 1  | 0   | −0.5                     | no |
    /// | 1 | 0.5 | 1  | −0.5 | 2  | −1 | −2 | 0.5 | −0.3cos1 − 0.2cos0.5 < 0 | no |
    /// | 2 | 1   | π  | 0    | 1  | 0  | 3  | 0   | 0.5                      | yes|
    /// | 3 | 2   | π  | 0.1  | 5  | −5 | −4 | 0   | 0.3 + 0.2cos0.1 ≈ 0.499  | yes|
    ///
    /// Row 3's speeds and torque are large so that a sum that wrongly reads k = N−1 shows.
    fn four_rows() -> Trajectory {
        Trajectory::new(vec![
            row(0.0, [0.0, 0.0], [0.0, 0.0], [1.0, 0.0]),
            row(0.5, [1.0, -0.5], [2.0, -1.0], [-2.0, 0.5]),
            row(1.0, [PI, 0.0], [1.0, 0.0], [3.0, 0.0]),
            row(2.0, [PI, 0.1], [5.0, -5.0], [-4.0, 0.0]),
        ])
        .expect("valid")
    }

    #[test]
    fn every_metric_of_a_four_row_trajectory_by_hand() {
        let traj = four_rows();
        assert_eq!(rule().up_flags(&traj), [false, false, true, true]);
        let m = Metrics::of(&traj, &rule(), 2.0);
        // Scan k = 2 (up → t_2), k = 1 (down → stop): 1.0 s, and 1.0 < t_3 = 2.0.
        assert_eq!(m.swingup_time_s, 1.0);
        assert!(m.success);
        // max over every row, row 3 included: |−4|.
        assert_eq!(m.max_tau_nm, 4.0);
        // Δq1 = [1, π−1, 0], u1 = [1, −2, 3]: 1 + 2(π−1) + 0;
        // Δq2 = [−0.5, 0.5, 0.1], u2 = [0, 0.5, 0]: 0.25. Total 2π − 0.75.
        assert!(close(m.energy_j, 2.0 * PI - 0.75), "{}", m.energy_j);
        // (1 + 0)·0.5 + (2 + 0.5)·0.5 + (3 + 0)·1 = 0.5 + 1.25 + 3 = 4.75.
        assert!(close(m.integrated_tau_nm_s, 4.75));
        // 1·0.5 + (4 + 0.25)·0.5 + 9·1 = 0.5 + 2.125 + 9 = 11.625.
        assert!(close(m.torque_cost, 11.625));
        // diff u1 = [−3, 5, −7]: mean −5/3, deviations −4/3, 20/3, −16/3,
        // variance (16 + 400 + 256)/27 = 224/9, std = √224/3 = 4√14/3;
        // diff u2 = [0.5, −0.5, 0]: mean 0, variance 0.5/3 = 1/6, std = √(1/6).
        let smooth = 4.0 * 14f64.sqrt() / 3.0 + (1.0f64 / 6.0).sqrt();
        assert!(
            close(m.tau_smoothness_nm, smooth),
            "{}",
            m.tau_smoothness_nm
        );
        // (0 + 0)·0.5 + (4 + 1)·0.5 + (1 + 0)·1 = 3.5 (row 3's 50 rad²/s² not counted).
        assert!(close(m.velocity_cost, 3.5));
        // Backward intervals [t0 = 0, 0.5, 0.5, 1.0] at the up rows 2, 3: 0.5 + 1.0.
        assert!(close(m.uptime_s, 1.5));
        // One rising edge, at t = 1.0 (1.0 − (−1) = 2 > 1).
        assert_eq!(m.swingups, 1);
    }

    #[test]
    fn never_up_takes_the_last_time_and_fails() {
        let traj = poses(&[0.0, 1.0, 2.0, 3.0], &[false; 4]);
        let m = Metrics::of(&traj, &rule(), 3.0);
        // up_{N−2} is false: the scan stops at once and the time is t_{N−1} = 3.0,
        // finite, and 3.0 < 3.0 is false.
        assert_eq!(m.swingup_time_s, 3.0);
        assert!(!m.success);
        assert_eq!(m.uptime_s, 0.0);
        assert_eq!(m.swingups, 0);
    }

    #[test]
    fn up_from_the_start_gives_t1_and_counts_no_swingup_from_t0_zero() {
        let traj = poses(&[0.0, 0.5, 1.0, 2.0], &[true; 4]);
        let m = Metrics::of(&traj, &rule(), 2.0);
        // The scan stops at k = 1, never row 0: t_1 = 0.5.
        assert_eq!(m.swingup_time_s, 0.5);
        assert!(m.success);
        // Every backward interval: t0 + 0.5 + 0.5 + 1.0 = 2.0.
        assert!(close(m.uptime_s, 2.0));
        // The only rising edge is row 0 at t = 0: 0 − (−1) = 1, not > 1.
        assert_eq!(m.swingups, 0);

        // The v1 files start at t_0 = 0.002: Δt_0 = t_0 counts, and 1.002 > 1 counts.
        let shifted = poses(&[0.002, 0.5, 1.0, 2.0], &[true; 4]);
        let m = Metrics::of(&shifted, &rule(), 2.0);
        assert!(close(m.uptime_s, 2.0));
        assert_eq!(m.swingups, 1);
    }

    #[test]
    fn the_scan_starts_at_row_n_minus_2_and_ignores_the_last_row() {
        // Up through N−2, down at N−1: still a swing-up at t_1.
        let falls_last = poses(
            &[0.0, 1.0, 2.0, 3.0, 4.0],
            &[false, true, true, true, false],
        );
        let m = Metrics::of(&falls_last, &rule(), 4.0);
        assert_eq!(m.swingup_time_s, 1.0);
        assert!(m.success);
        // Up only at N−1: up_{N−2} is false, time t_{N−1}, no success; uptime 1.0 counts it.
        let up_last = poses(
            &[0.0, 1.0, 2.0, 3.0, 4.0],
            &[false, false, false, false, true],
        );
        let m = Metrics::of(&up_last, &rule(), 4.0);
        assert_eq!(m.swingup_time_s, 4.0);
        assert!(!m.success);
        assert!(close(m.uptime_s, 1.0));
        // Two rows: the scan range 1..1 is empty, so even up-up gives t_1 and fails.
        let two = poses(&[0.0, 1.0], &[true, true]);
        let m = Metrics::of(&two, &rule(), 1.0);
        assert_eq!(m.swingup_time_s, 1.0);
        assert!(!m.success);
    }

    #[test]
    fn dropping_out_restarts_the_swingup_after_the_gap() {
        // up, up, down, up, up, up: scanning back from k = 4 stops at the fall (k = 2).
        let traj = poses(
            &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
            &[true, true, false, true, true, true],
        );
        assert_eq!(swingup_time_s(&traj, &rule(), 5.0), 3.0);
        // Two rising edges: t = 0 (not counted: 1 is not > 1) and t = 3 (counted).
        assert_eq!(number_of_swingups(&traj, &rule()), 1);
    }

    #[test]
    fn the_099_rule_makes_a_short_trajectory_infinite() {
        // 0.99 · 10 rounds to the double 9.9, and 9.9 < 9.9 is false: complete.
        let full = poses(&[0.0, 5.0, 9.9], &[false, true, true]);
        assert_eq!(swingup_time_s(&full, &rule(), 10.0), 5.0);
        // 9.8 < 9.9: cut short, ∞, no success, though it is up at the end.
        let short = poses(&[0.0, 5.0, 9.8], &[false, true, true]);
        let m = Metrics::of(&short, &rule(), 10.0);
        assert_eq!(m.swingup_time_s, f64::INFINITY);
        assert!(!m.success);
        // The rule is the swing-up time's only: uptime still counts 5.0 + 4.8.
        assert!(close(m.uptime_s, 9.8));
    }

    #[test]
    fn swingups_respect_the_dead_time_from_the_last_counted_edge() {
        // Rising edges at 0.5 (0.5 + 1 > 1: counted), 1.2 (0.7 after 0.5: dropped),
        // 1.6 (1.1 after 0.5, the last *counted*: counted).
        let traj = poses(
            &[0.0, 0.5, 1.0, 1.2, 1.4, 1.6],
            &[false, true, false, true, false, true],
        );
        assert_eq!(number_of_swingups(&traj, &rule()), 2);
        // Backward intervals at the up rows: 0.5 + 0.2 + 0.2.
        assert!(close(uptime_s(&traj, &rule()), 0.9));
    }

    #[test]
    fn the_height_threshold_is_strict_and_uses_both_links() {
        let r = rule();
        assert!(close(r.threshold_m(), 0.45));
        // y = 0.3 + 0.2 cos φ at q1 = π, q2 = φ: up while cos φ > 0.75.
        let up = |phi: f64| {
            r.is_up(&RelState {
                q_rad: [PI, phi],
                qd_rad_s: [0.0; 2],
            })
        };
        assert!(up(0.75f64.acos() - 1e-6));
        assert!(!up(0.75f64.acos() + 1e-6));
        // Link 1 up, link 2 folded down: y = 0.3 − 0.2 = 0.1.
        assert!(!up(PI));
        // Exactly at the threshold is not up: with fraction 1, upright gives
        // y = 0.3 + 0.2 = 0.5 = 1 · (l1 + l2) exactly (cos π = −1 in f64).
        let full = HeightRule {
            link_lengths_m: LINKS,
            fraction: 1.0,
        };
        let upright = RelState {
            q_rad: [PI, 0.0],
            qd_rad_s: [0.0; 2],
        };
        assert_eq!(
            end_effector_height_m(upright.q_rad, LINKS),
            full.threshold_m()
        );
        assert!(!full.is_up(&upright));
    }

    #[test]
    fn smoothness_of_a_constant_torque_is_zero_and_of_a_ramp_too() {
        // Constant differences have zero spread: a ramp is as smooth as a constant.
        let traj = Trajectory::new(
            (0..5)
                .map(|k| row(k as f64, DOWN, [0.0; 2], [0.5 * k as f64, 2.0]))
                .collect(),
        )
        .expect("valid");
        assert_eq!(tau_smoothness_nm(&traj), 0.0);
        // A single step 0 → 1 among four differences: values [0, 1, 0, 0], mean 1/4,
        // variance (1/16·3 + 9/16)/4 = 3/16, std √3/4.
        let step = Trajectory::new(
            [0.0, 0.0, 1.0, 1.0, 1.0]
                .iter()
                .enumerate()
                .map(|(k, &u)| row(k as f64, DOWN, [0.0; 2], [u, 0.0]))
                .collect(),
        )
        .expect("valid");
        assert!(close(tau_smoothness_nm(&step), 3f64.sqrt() / 4.0));
    }
}
