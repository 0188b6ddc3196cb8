//! One recorder batch of samples as one compact blob: the run store keeps a row per batch
//! (about 100 ms of a 1 kHz run), not a row per sample.
//!
//! A row per sample made SQLite bind 18 values and walk a B-tree once per sample; at 300
//! sessions that is 300 k inserts a second, more than one writer keeps up with. A batch row is one insert per 100 samples, and the encoding is a straight copy of
//! the bits, so every value reads back exactly as the loop produced it.
//!
//! Layout, little-endian throughout (version 1):
//!
//! | bytes | field |
//! |---|---|
//! | 1 | format version (1) |
//! | 1 | flags: bit 0 set when the steps are consecutive (`k = k0, k0+1, …`) |
//! | 4 | n, the number of samples (u32) |
//! | 8 | k0, the first step (u64) |
//! | 8·n | only without bit 0: every step k (u64) |
//! | 16 × 8·n | the columns `t, x0..x3, xh0..xh3, y0, y1, r0..r3, u` (f64, one column after another) |

use pendulab_protocol::Sample;

/// The format version this module writes.
pub const VERSION: u8 = 1;
/// Flag: the steps are consecutive, so only k0 is stored.
const CONSECUTIVE: u8 = 1;
/// Bytes before the columns.
const HEADER: usize = 1 + 1 + 4 + 8;
/// The f64 columns per sample.
const COLUMNS: usize = 16;

/// Why a stored batch could not be read.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum BatchError {
    /// Written by a later version.
    #[error("sample batch of format version {0}; this build reads version {VERSION}")]
    Version(u8),
    /// Shorter or longer than its header says.
    #[error("sample batch of {got} bytes; its header says {want}")]
    Length {
        /// Bytes there are.
        got: usize,
        /// Bytes the header implies.
        want: usize,
    },
}

/// The value of column `c` of a sample (the order of the layout).
#[inline]
fn column(s: &Sample, c: usize) -> f64 {
    match c {
        0 => s.t,
        1..=4 => s.x[c - 1],
        5..=8 => s.x_hat[c - 5],
        9..=10 => s.y[c - 9],
        11..=14 => s.r[c - 11],
        _ => s.u,
    }
}

#[inline]
fn set_column(s: &mut Sample, c: usize, v: f64) {
    match c {
        0 => s.t = v,
        1..=4 => s.x[c - 1] = v,
        5..=8 => s.x_hat[c - 5] = v,
        9..=10 => s.y[c - 9] = v,
        11..=14 => s.r[c - 11] = v,
        _ => s.u = v,
    }
}

/// Encodes `samples` (in step order) into `out`, which is cleared first.
pub fn encode_into(samples: &[Sample], out: &mut Vec<u8>) {
    out.clear();
    let n = samples.len();
    let k0 = samples.first().map_or(0, |s| s.k);
    let consecutive = samples
        .iter()
        .enumerate()
        .all(|(i, s)| s.k == k0.wrapping_add(i as u64));
    out.reserve(HEADER + n * 8 * (COLUMNS + usize::from(!consecutive)));
    out.push(VERSION);
    out.push(if consecutive { CONSECUTIVE } else { 0 });
    out.extend_from_slice(&(n as u32).to_le_bytes());
    out.extend_from_slice(&k0.to_le_bytes());
    if !consecutive {
        for s in samples {
            out.extend_from_slice(&s.k.to_le_bytes());
        }
    }
    for c in 0..COLUMNS {
        for s in samples {
            out.extend_from_slice(&column(s, c).to_bits().to_le_bytes());
        }
    }
}

/// Encodes `samples` into a new blob.
pub fn encode(samples: &[Sample]) -> Vec<u8> {
    let mut out = Vec::new();
    encode_into(samples, &mut out);
    out
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut w = [0u8; 8];
    w.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(w)
}

/// Decodes a blob, appending its samples with `k >= from_k` to `out`, at most `limit` of
/// them in all (`out.len()` counts). Returns how many it appended.
pub fn decode_into(
    blob: &[u8],
    from_k: u64,
    limit: usize,
    out: &mut Vec<Sample>,
) -> Result<usize, BatchError> {
    if blob.len() < HEADER {
        return Err(BatchError::Length {
            got: blob.len(),
            want: HEADER,
        });
    }
    if blob[0] != VERSION {
        return Err(BatchError::Version(blob[0]));
    }
    let consecutive = blob[1] & CONSECUTIVE != 0;
    let mut nw = [0u8; 4];
    nw.copy_from_slice(&blob[2..6]);
    let n = u32::from_le_bytes(nw) as usize;
    let k0 = u64_at(blob, 6);
    let ks = if consecutive { 0 } else { n * 8 };
    let want = HEADER + ks + n * 8 * COLUMNS;
    if blob.len() != want {
        return Err(BatchError::Length {
            got: blob.len(),
            want,
        });
    }
    let cols = HEADER + ks;
    let before = out.len();
    for i in 0..n {
        if out.len() >= limit {
            break;
        }
        let k = if consecutive {
            k0.wrapping_add(i as u64)
        } else {
            u64_at(blob, HEADER + i * 8)
        };
        if k < from_k {
            continue;
        }
        let mut s = Sample {
            k,
            t: 0.0,
            x: [0.0; 4],
            x_hat: [0.0; 4],
            y: [0.0; 2],
            r: [0.0; 4],
            u: 0.0,
        };
        for c in 0..COLUMNS {
            set_column(
                &mut s,
                c,
                f64::from_bits(u64_at(blob, cols + (c * n + i) * 8)),
            );
        }
        out.push(s);
    }
    Ok(out.len() - before)
}

/// The number of samples a blob holds, from its header alone.
pub fn count(blob: &[u8]) -> Option<usize> {
    let w: [u8; 4] = blob.get(2..6)?.try_into().ok()?;
    Some(u32::from_le_bytes(w) as usize)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use proptest::prelude::*;

    fn sample(k: u64, seed: f64) -> Sample {
        let v = |i: f64| (seed * 1.618 + i).sin() * 1e3_f64.powf((seed + i).cos());
        Sample {
            k,
            t: k as f64 * 1e-3,
            x: [v(1.0), v(2.0), v(3.0), v(4.0)],
            x_hat: [v(5.0), v(6.0), v(7.0), v(8.0)],
            y: [v(9.0), v(10.0)],
            r: [v(11.0), v(12.0), v(13.0), v(14.0)],
            u: v(15.0),
        }
    }

    fn same_bits(a: &Sample, b: &Sample) -> bool {
        (0..COLUMNS).all(|c| column(a, c).to_bits() == column(b, c).to_bits()) && a.k == b.k
    }

    #[test]
    fn consecutive_steps_store_only_the_first() {
        let s: Vec<Sample> = (500..600).map(|k| sample(k, k as f64)).collect();
        let blob = encode(&s);
        assert_eq!(blob.len(), HEADER + 100 * 8 * COLUMNS);
        assert_eq!(count(&blob), Some(100));
        let mut back = Vec::new();
        assert_eq!(decode_into(&blob, 0, usize::MAX, &mut back), Ok(100));
        assert!(s.iter().zip(&back).all(|(a, b)| same_bits(a, b)));
    }

    #[test]
    fn gaps_keep_every_step() {
        let s = vec![sample(3, 1.0), sample(4, 2.0), sample(9, 3.0)];
        let blob = encode(&s);
        assert_eq!(blob.len(), HEADER + 3 * 8 * (COLUMNS + 1));
        let mut back = Vec::new();
        decode_into(&blob, 4, usize::MAX, &mut back).unwrap();
        assert_eq!(back.iter().map(|s| s.k).collect::<Vec<_>>(), vec![4, 9]);
        assert!(same_bits(&back[1], &s[2]));
    }

    #[test]
    fn limit_counts_what_is_already_there() {
        let s: Vec<Sample> = (0..10).map(|k| sample(k, 0.5)).collect();
        let blob = encode(&s);
        let mut back = vec![sample(99, 0.0); 3];
        assert_eq!(decode_into(&blob, 0, 5, &mut back), Ok(2));
        assert_eq!(back[4].k, 1);
    }

    #[test]
    fn damaged_blobs_are_refused_not_misread() {
        let blob = encode(&[sample(1, 1.0), sample(2, 2.0)]);
        let mut out = Vec::new();
        assert!(matches!(
            decode_into(&blob[..blob.len() - 1], 0, 10, &mut out),
            Err(BatchError::Length { .. })
        ));
        let mut later = blob.clone();
        later[0] = 2;
        assert_eq!(
            decode_into(&later, 0, 10, &mut out),
            Err(BatchError::Version(2))
        );
        assert!(decode_into(&[], 0, 10, &mut out).is_err());
        assert!(out.is_empty());
    }

    proptest! {
        #[test]
        fn every_bit_comes_back(
            k0 in 0u64..u64::MAX / 2,
            steps in proptest::collection::vec(1u64..3, 0..200),
            bits in proptest::collection::vec(any::<u64>(), 16),
        ) {
            let mut k = k0;
            let s: Vec<Sample> = steps.iter().enumerate().map(|(i, d)| {
                k += d;
                let mut x = sample(k, i as f64);
                // Any bit pattern, NaNs and infinities included.
                set_column(&mut x, i % COLUMNS, f64::from_bits(bits[i % 16]));
                x
            }).collect();
            let blob = encode(&s);
            let mut back = Vec::new();
            prop_assert_eq!(decode_into(&blob, 0, usize::MAX, &mut back), Ok(s.len()));
            prop_assert!(s.iter().zip(&back).all(|(a, b)| same_bits(a, b)));
        }
    }
}
