//! The live residual of a run: the design model's one-step-ahead prediction error
//! ([`pendulab_control::residual`]) computed in the loop as one more consumer of its
//! samples, and the cell the loop leaves it in for `/metrics`.
//!
//! The loop's rule here: one RK4 step of the design model per period, a fixed ring for the
//! RMS, and relaxed atomic stores; no lock, no allocation, nothing that waits.

use std::sync::atomic::{AtomicU64, Ordering};

use pendulab_control::residual::{OneStep, RmsWindow};
use pendulab_protocol::{RunConfig, Sample};

/// A value no residual has been computed for (NaN's bits).
const NONE_BITS: u64 = 0x7ff8_0000_0000_0000;

/// The latest residual and its RMS over the window, as the loop left them: f64 bits in
/// atomics, NaN until the first prediction.
#[derive(Debug)]
pub struct ResidualCell {
    latest: [AtomicU64; 4],
    rms: [AtomicU64; 4],
}

impl Default for ResidualCell {
    fn default() -> Self {
        Self {
            latest: std::array::from_fn(|_| AtomicU64::new(NONE_BITS)),
            rms: std::array::from_fn(|_| AtomicU64::new(NONE_BITS)),
        }
    }
}

fn load(a: &[AtomicU64; 4]) -> Option<[f64; 4]> {
    let v = a
        .each_ref()
        .map(|x| f64::from_bits(x.load(Ordering::Relaxed)));
    v.iter().all(|x| x.is_finite()).then_some(v)
}

impl ResidualCell {
    /// The latest residual e_k (`None` before the first prediction).
    pub fn latest(&self) -> Option<[f64; 4]> {
        load(&self.latest)
    }

    /// The RMS of each component over the last [`RmsWindow::LEN`] periods.
    pub fn rms(&self) -> Option<[f64; 4]> {
        load(&self.rms)
    }

    fn store(&self, e: &[f64; 4], rms: &[f64; 4]) {
        for i in 0..4 {
            self.latest[i].store(e[i].to_bits(), Ordering::Relaxed);
            self.rms[i].store(rms[i].to_bits(), Ordering::Relaxed);
        }
    }
}

/// The loop's side: the predictor, the window, and whether the plant reports its truth.
#[derive(Debug, Clone)]
pub struct ResidualSink {
    one: OneStep,
    window: RmsWindow,
    /// The plant's samples carry its true state (a simulation), not an estimate (a rig).
    truth: bool,
}

impl ResidualSink {
    /// The residual of a run of `cfg`; `truth`: its plant reports its true state.
    pub fn new(cfg: &RunConfig, truth: bool) -> Self {
        Self {
            one: OneStep::of(cfg),
            window: RmsWindow::new(),
            truth,
        }
    }

    /// One period's sample: its residual, also left in `cell` with the window's RMS.
    #[inline]
    pub fn sample(&mut self, s: &Sample, cell: &ResidualCell) -> Option<[f64; 4]> {
        let e = self.one.observe(s, self.truth)?;
        self.window.push(&e);
        if let Some(rms) = self.window.rms() {
            cell.store(&e, &rms);
        }
        Some(e)
    }
}
