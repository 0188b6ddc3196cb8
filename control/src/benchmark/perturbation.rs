//! The robustness_v2 perturbation family's torque pulses (realaigym.md §4, DP
//! `simulation/perturbations.py` `get_random_gauss_perturbation_array`): three Gaussian
//! pulses A·exp(−(t − μ)²/2s²) per joint, on both joints (the passive elbow too).
//!
//! Drawn from pendulab's seeded [`Rng`] in `perturbations.py`'s order: the 2n centres
//! μ_1 = gap + U·w, μ_{i+1} = μ_i + gap + U·w with w = (t_final − (2n+1)·gap)/2n (0.5 s on
//! the board), shuffled (Fisher–Yates from the end, as `np.random.shuffle`) and split
//! joint 1 first; then the 2×n widths s ~ U[s_min, s_max); then the 2×n amplitudes
//! A = v + A_min·sign(v), v ~ U(−(A_max − A_min), A_max − A_min), so |A| ~ U[A_min, A_max)
//! with a fair random sign. The stream is xoshiro256++, not numpy's MT19937: the same
//! distribution, not their draws.

use crate::noise::Rng;

/// Pulses per joint on the board.
pub const PULSES_PER_JOINT: usize = 3;

/// The generator's parameters (`n_per_joint`, `min_t_dist`, `sigma_minmax`,
/// `amplitude_min_max` of `benchmark_controller`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PulseSpec {
    /// The run's length (s): the centres spread over it.
    pub t_final_s: f64,
    /// Least gap between consecutive centres (s).
    pub min_gap_s: f64,
    /// [s_min, s_max) (s).
    pub width_s: [f64; 2],
    /// [A_min, A_max) of |A| (N·m).
    pub amplitude_nm: [f64; 2],
}

/// robustness_v2's pulses: 10 s runs, centres ≥ 1 s apart, s ~ U[0.05, 0.1] s,
/// |A| ~ U[0.5, 5] N·m.
pub const ROBUST_V2_PULSES: PulseSpec = PulseSpec {
    t_final_s: 10.0,
    min_gap_s: 1.0,
    width_s: [0.05, 0.1],
    amplitude_nm: [0.5, 5.0],
};

/// One Gaussian torque pulse.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pulse {
    /// μ (s).
    pub center_s: f64,
    /// s (s).
    pub width_s: f64,
    /// A (N·m), signed.
    pub amplitude_nm: f64,
}

impl Pulse {
    /// A·exp(−(t − μ)²/2s²) (N·m).
    pub fn torque_nm(&self, t_s: f64) -> f64 {
        let d = t_s - self.center_s;
        self.amplitude_nm * (-(d * d) / (2.0 * self.width_s * self.width_s)).exp()
    }
}

/// One run's pulses: `joints[j]` act on joint j + 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PulseSet {
    /// Three pulses per joint.
    pub joints: [[Pulse; PULSES_PER_JOINT]; 2],
}

impl PulseSet {
    /// Draws one run's pulses (the module doc gives the order of the draws).
    pub fn draw(spec: &PulseSpec, rng: &mut Rng) -> Self {
        const N: usize = 2 * PULSES_PER_JOINT;
        let wiggle_s = (spec.t_final_s - (N as f64 + 1.0) * spec.min_gap_s) / N as f64;
        let mut centers = [0.0; N];
        let mut previous = 0.0;
        for c in centers.iter_mut() {
            previous += spec.min_gap_s + rng.unit() * wiggle_s;
            *c = previous;
        }
        for i in (1..N).rev() {
            let j = ((rng.unit() * (i + 1) as f64) as usize).min(i);
            centers.swap(i, j);
        }
        let mut widths = [0.0; N];
        for s in widths.iter_mut() {
            *s = spec.width_s[0] + rng.unit() * (spec.width_s[1] - spec.width_s[0]);
        }
        let [a_min, a_max] = spec.amplitude_nm;
        let mut amplitudes = [0.0; N];
        for a in amplitudes.iter_mut() {
            let v = rng.uniform(-(a_max - a_min), a_max - a_min);
            // np.sign: 0 stays 0 (f64::signum would give ±1).
            let sign = if v > 0.0 {
                1.0
            } else if v < 0.0 {
                -1.0
            } else {
                0.0
            };
            *a = v + a_min * sign;
        }
        let pulse = |k: usize| Pulse {
            center_s: centers[k],
            width_s: widths[k],
            amplitude_nm: amplitudes[k],
        };
        Self {
            joints: [
                std::array::from_fn(pulse),
                std::array::from_fn(|i| pulse(PULSES_PER_JOINT + i)),
            ],
        }
    }

    /// The disturbance torques [τ1, τ2] (N·m) at time t: each joint's pulses summed.
    pub fn torque_nm(&self, t_s: f64) -> [f64; 2] {
        self.joints
            .map(|pulses| pulses.iter().map(|p| p.torque_nm(t_s)).sum())
    }

    /// The disturbance at step k of a run with step `dt_s`: their array samples
    /// `np.arange(0, t_final, dt)`, so step k is t = k·dt.
    pub fn torque_at_step_nm(&self, k: usize, dt_s: f64) -> [f64; 2] {
        self.torque_nm(k as f64 * dt_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all(set: &PulseSet) -> impl Iterator<Item = &Pulse> {
        set.joints.iter().flatten()
    }

    #[test]
    fn a_seed_names_its_pulses() {
        let a = PulseSet::draw(&ROBUST_V2_PULSES, &mut Rng::new(7));
        let b = PulseSet::draw(&ROBUST_V2_PULSES, &mut Rng::new(7));
        let c = PulseSet::draw(&ROBUST_V2_PULSES, &mut Rng::new(8));
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn draws_stay_in_their_ranges_and_centres_keep_their_gaps() {
        let mut rng = Rng::new(1);
        let (mut positive, mut negative) = (0, 0);
        let (mut max_first, mut min_first) = (0.0f64, f64::MAX);
        for _ in 0..2000 {
            let set = PulseSet::draw(&ROBUST_V2_PULSES, &mut rng);
            let mut centers: Vec<f64> = all(&set).map(|p| p.center_s).collect();
            centers.sort_by(f64::total_cmp);
            // μ_1 ∈ [1, 1.5), each next one 1 to 1.5 s later: all within (1, 9).
            assert!((1.0..1.5).contains(&centers[0]), "{centers:?}");
            max_first = max_first.max(centers[0]);
            min_first = min_first.min(centers[0]);
            for w in centers.windows(2) {
                let gap = w[1] - w[0];
                assert!((1.0 - 1e-12..1.5 + 1e-12).contains(&gap), "{centers:?}");
            }
            assert!(centers[5] < 9.0 + 1e-12);
            for p in all(&set) {
                assert!((0.05..0.1).contains(&p.width_s));
                let a = p.amplitude_nm.abs();
                assert!((0.5..=5.0).contains(&a), "{a}");
                if p.amplitude_nm > 0.0 {
                    positive += 1;
                } else {
                    negative += 1;
                }
            }
        }
        // Both signs, about evenly; the first centre covers its range.
        assert!((5400..6600).contains(&positive), "{positive} vs {negative}");
        assert!(min_first < 1.01 && max_first > 1.49);
    }

    #[test]
    fn the_shuffle_spreads_centres_over_both_joints() {
        // Without the shuffle joint 1 would always hold the three earliest centres.
        let mut rng = Rng::new(3);
        let mut joint2_has_first = 0;
        for _ in 0..1000 {
            let set = PulseSet::draw(&ROBUST_V2_PULSES, &mut rng);
            let first1 = set.joints[0]
                .iter()
                .map(|p| p.center_s)
                .fold(f64::MAX, f64::min);
            let first2 = set.joints[1]
                .iter()
                .map(|p| p.center_s)
                .fold(f64::MAX, f64::min);
            joint2_has_first += usize::from(first2 < first1);
        }
        // Half the time, by symmetry.
        assert!((430..570).contains(&joint2_has_first), "{joint2_has_first}");
    }

    #[test]
    fn the_torque_peaks_at_each_centre_with_its_amplitude() {
        let set = PulseSet::draw(&ROBUST_V2_PULSES, &mut Rng::new(21));
        for (j, pulses) in set.joints.iter().enumerate() {
            for p in pulses {
                // The other pulses are ≥ 1 s away with s ≤ 0.1 s: their tails are below
                // |A|·exp(−50) ≈ 1e-21 N·m.
                let tau = set.torque_nm(p.center_s)[j];
                assert!((tau - p.amplitude_nm).abs() < 1e-15, "{tau} vs {p:?}");
                // One width away: A·e^(−1/2) (μ + s − μ is s only to rounding of μ).
                let side = set.torque_nm(p.center_s + p.width_s)[j];
                let expected = p.amplitude_nm * (-0.5f64).exp();
                assert!((side - expected).abs() < 1e-12, "{side} vs {expected}");
            }
        }
        // Far from every pulse (t = 0, centres ≥ 1 s with s ≤ 0.1 s): nothing.
        let quiet = set.torque_at_step_nm(0, 0.002);
        assert!(quiet.iter().all(|t| t.abs() < 1e-20), "{quiet:?}");
        assert_eq!(set.torque_at_step_nm(2500, 0.002), set.torque_nm(5.0));
    }
}
