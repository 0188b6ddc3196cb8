//! A trajectory recorded elsewhere ([`pendulab_protocol::trajectory::Recorded`]) as a run
//! the store keeps like any other: one sample per row, its summary, and the torque at A
//! beside the samples when the file had one.
//!
//! A file records what a rig's encoders and motors saw, not a true state, an estimate or
//! a reference, so every state column of a sample holds the recorded one: `x`, `x_hat`
//! and `r` are the measured angles with the file's speeds (or, in a file without speeds,
//! the central differences of its angles, one-sided at the ends), `y` the angles, `u` the
//! torque at O. Rows keep their own times, however irregular.

use std::f64::consts::FRAC_PI_2;

use pendulab_protocol::trajectory::Recorded;
use pendulab_protocol::{RunConfig, RunSummary, Sample};

use crate::store::ImportedRun;

/// The speeds of a file without them: the derivative of the angle at each row's time,
/// by the central difference over its neighbours (one-sided at the first and last row).
fn differentiate(t: &[f64], q: &[f64]) -> Vec<f64> {
    let n = t.len();
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            if b > a {
                (q[b] - q[a]) / (t[b] - t[a])
            } else {
                0.0
            }
        })
        .collect()
}

/// What a run's summary says of a recording: steps, span, the torque at O's peak and RMS
/// (over rows), the pendulum's largest departure from upright, the last state.
fn summary_of(samples: &[Sample]) -> RunSummary {
    let n = samples.len().max(1) as f64;
    let span = match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => b.t - a.t,
        _ => 0.0,
    };
    RunSummary {
        steps: samples.len() as u64,
        duration_s: span,
        max_abs_u: samples.iter().map(|s| s.u.abs()).fold(0.0, f64::max),
        rms_u: (samples.iter().map(|s| s.u * s.u).sum::<f64>() / n).sqrt(),
        saturated_steps: 0,
        settling_time_s: None,
        max_theta2_dev: samples
            .iter()
            .map(|s| (s.x[2] - FRAC_PI_2).abs())
            .fold(0.0, f64::max),
        final_state: samples.last().map_or([0.0; 4], |s| s.x),
        diverged: false,
        divergence: None,
    }
}

/// The run a recording becomes: `id`, filed under `session_id` with its design model
/// `config`, stamped `now_ms`.
pub fn run_of(
    rec: &Recorded,
    id: String,
    session_id: Option<String>,
    config: RunConfig,
    now_ms: i64,
) -> ImportedRun {
    let (w1, w2) = match &rec.omega {
        Some((w1, w2)) => (w1.clone(), w2.clone()),
        None => (
            differentiate(&rec.t, &rec.theta1),
            differentiate(&rec.t, &rec.theta2),
        ),
    };
    let samples: Vec<Sample> = (0..rec.t.len())
        .map(|i| {
            let x = [rec.theta1[i], w1[i], rec.theta2[i], w2[i]];
            Sample {
                k: i as u64,
                t: rec.t[i],
                x,
                x_hat: x,
                y: [rec.theta1[i], rec.theta2[i]],
                r: x,
                u: rec.u1[i],
            }
        })
        .collect();
    ImportedRun {
        id,
        session_id,
        plant: format!("imported:{}", rec.layout.name()),
        imported_ms: now_ms,
        config,
        summary: summary_of(&samples),
        samples,
        torque2: rec.u2.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::trajectory::parse_csv;

    #[test]
    fn a_file_without_speeds_gets_the_derivative_of_its_angles() {
        // θ1 = −π/2 + 0.5 t² sampled irregularly: the central difference of a quadratic
        // on uneven steps is exact at the midpoint of its neighbours, not at the row; the
        // speeds at interior rows are within the step's size of t.
        let t = [0.0, 0.002, 0.01, 0.04, 0.05];
        let mut text = String::from("time,pos1,pos2,tau_con1,tau_con2\n");
        for &ti in &t {
            text.push_str(&format!("{ti},{},0,0.1,-0.2\n", 0.5 * ti * ti));
        }
        let rec = parse_csv(&text).unwrap();
        let run = run_of(&rec, "r".into(), None, RunConfig::default(), 7);
        assert_eq!(run.samples.len(), 5);
        for (i, s) in run.samples.iter().enumerate().skip(1).take(3) {
            let (a, b) = (t[i - 1], t[i + 1]);
            // (q(b) − q(a)) / (b − a) = (a + b) / 2 for q = t²/2.
            assert!((s.x[1] - (a + b) / 2.0).abs() < 1e-12, "{i}: {}", s.x[1]);
            assert_eq!(s.y, [s.x[0], s.x[2]]);
        }
        assert_eq!(run.torque2.as_deref(), Some(&[-0.2; 5][..]));
        assert_eq!(run.summary.steps, 5);
        assert!((run.summary.duration_s - 0.05).abs() < 1e-15);
        assert!((run.summary.rms_u - 0.1).abs() < 1e-15);
        assert_eq!(run.plant, "imported:realaigym");
    }
}
