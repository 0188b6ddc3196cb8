//! A seeded Gaussian generator, so that a seed names a run bit for bit.
//!
//! xoshiro256++ (Blackman & Vigna) seeded through SplitMix64, and the Box–Muller
//! transform. Written out here, not taken from `rand`, so the numbers can never
//! change under a dependency upgrade.

/// A small, fast, reproducible pseudo-random generator.
#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
    /// The second Box–Muller variate, kept for the next call.
    spare: Option<f64>,
}

impl Rng {
    /// A generator whose whole stream is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        let mut sm = seed;
        let mut next = || {
            sm = sm.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = sm;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Self {
            s: [next(), next(), next(), next()],
            spare: None,
        }
    }

    /// Stream `n` of `seed`: the generator of [`Rng::new`] advanced by n·2¹²⁸ draws (the
    /// xoshiro256 jump), so the streams of one seed never overlap. Stream 0 is `new(seed)`.
    /// One run's noise sources each take a stream of the run's seed, so turning one on
    /// leaves the others' numbers as they were.
    pub fn stream(seed: u64, n: u32) -> Self {
        let mut rng = Self::new(seed);
        for _ in 0..n {
            rng.jump();
        }
        rng
    }

    /// Advances the state by 2¹²⁸ draws (Blackman & Vigna's jump polynomial for
    /// xoshiro256).
    fn jump(&mut self) {
        const JUMP: [u64; 4] = [
            0x180e_c6d3_3cfd_0aba,
            0xd5a6_1266_f0c9_392c,
            0xa958_2618_e03f_c9aa,
            0x39ab_dc45_29b1_661c,
        ];
        let mut acc = [0u64; 4];
        for word in JUMP {
            for bit in 0..64 {
                if word & (1u64 << bit) != 0 {
                    for (a, s) in acc.iter_mut().zip(&self.s) {
                        *a ^= s;
                    }
                }
                self.next_u64();
            }
        }
        self.s = acc;
        self.spare = None;
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// Standard normal N(0, 1).
    #[inline]
    pub fn gaussian(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        // 1 − unit() lies in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.unit();
        let u2 = self.unit();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_moments_are_standard_normal() {
        let mut a = Rng::new(42);
        let mut b = Rng::new(42);
        let mut c = Rng::new(43);
        let n = 200_000;
        let (mut sum, mut sum2, mut sum4, mut differs) = (0.0, 0.0, 0.0, false);
        for _ in 0..n {
            let z = a.gaussian();
            assert_eq!(z.to_bits(), b.gaussian().to_bits());
            differs |= z != c.gaussian();
            sum += z;
            sum2 += z * z;
            sum4 += z * z * z * z;
        }
        let nf = n as f64;
        assert!(differs);
        assert!((sum / nf).abs() < 0.01, "mean {}", sum / nf);
        assert!((sum2 / nf - 1.0).abs() < 0.01, "variance {}", sum2 / nf);
        assert!((sum4 / nf - 3.0).abs() < 0.05, "kurtosis {}", sum4 / nf);
    }

    #[test]
    fn streams_of_one_seed_are_distinct_and_uncorrelated() {
        let mut zero = Rng::stream(7, 0);
        let mut same = Rng::new(7);
        for _ in 0..100 {
            assert_eq!(zero.next_u64(), same.next_u64());
        }
        let mut a = Rng::stream(7, 1);
        let mut b = Rng::stream(7, 2);
        let mut again = Rng::stream(7, 1);
        let mut base = Rng::new(7);
        let n = 100_000;
        let (mut ab, mut a0, mut aa) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let (x, y, z) = (a.gaussian(), b.gaussian(), base.gaussian());
            assert_eq!(x.to_bits(), again.gaussian().to_bits());
            ab += x * y;
            a0 += x * z;
            aa += x * x;
        }
        let nf = n as f64;
        // Sample correlations of independent normals: within 4/√n of zero.
        assert!((ab / nf).abs() < 4.0 / nf.sqrt(), "{}", ab / nf);
        assert!((a0 / nf).abs() < 4.0 / nf.sqrt(), "{}", a0 / nf);
        assert!((aa / nf - 1.0).abs() < 0.02);
        // The jump is a linear map of the state: it never reaches the all-zero state.
        assert_ne!(Rng::stream(0, 3).s, [0; 4]);
    }

    #[test]
    fn uniform_stays_in_range_and_covers_it() {
        let mut r = Rng::new(1);
        let (mut lo, mut hi) = (1.0_f64, 0.0_f64);
        for _ in 0..100_000 {
            let u = r.unit();
            assert!((0.0..1.0).contains(&u));
            lo = lo.min(u);
            hi = hi.max(u);
        }
        assert!(lo < 1e-3 && hi > 1.0 - 1e-3);
    }
}
