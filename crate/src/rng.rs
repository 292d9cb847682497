//! Seeded random numbers, passed down explicitly and split per stage (never global), so that the
//! same seed gives the same layout, noise and trajectory natively and in wasm.
//!
//! SplitMix64 (Steele, Lea, Flood 2014): tiny, fast, statistically sound for simulation noise, and
//! bit-identical on every target because it is integer arithmetic only.

/// SplitMix64's increment, the golden ratio's 64 bits.
pub const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's finaliser: the generator's output function, and a 64-bit hash of `z`'s bits.
pub fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The top 24 bits of `bits` as a value in `[0, 1)` (exactly representable in `f32`).
pub fn unit_of(bits: u64) -> f32 {
    (bits >> 40) as f32 / (1u64 << 24) as f32
}

/// A SplitMix64 generator.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
}

impl Rng {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        Self { state: seed ^ 0x5851_F42D_4C95_7F2D }
    }

    /// An independent stream for one stage (layout, noise, ...), derived from this generator's seed
    /// and a stage label; does not advance `self`.
    pub fn split(&self, stream: u64) -> Self {
        let mut r = Self { state: self.state ^ stream.wrapping_mul(GAMMA) };
        r.next_u64();
        r
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GAMMA);
        mix(self.state)
    }

    /// Uniform in `[0, 1)`, 24 bits of precision (exactly representable in `f32`).
    pub fn unit(&mut self) -> f32 {
        unit_of(self.next_u64())
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// Standard normal (Box–Muller with libm, so bit-identical natively and in wasm).
    pub fn normal(&mut self) -> f32 {
        let u1 = (self.unit() + 1.0 / (1u64 << 25) as f32).min(1.0);
        let u2 = self.unit();
        let r = libm::sqrtf(-2.0 * libm::logf(u1));
        r * crate::mathx::cos(core::f32::consts::TAU * u2)
    }

    /// Uniform integer in `0..n` (`n > 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_splits_differ() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        let xs: Vec<u64> = (0..8).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..8).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        let mut s1 = Rng::new(7).split(1);
        let mut s2 = Rng::new(7).split(2);
        assert_ne!(s1.next_u64(), s2.next_u64());
    }

    #[test]
    fn unit_is_in_range_and_roughly_uniform() {
        let mut r = Rng::new(1);
        let n = 20_000;
        let mut sum = 0.0f64;
        for _ in 0..n {
            let u = r.unit();
            assert!((0.0..1.0).contains(&u), "{u} outside [0, 1)");
            sum += f64::from(u);
        }
        let mean = sum / f64::from(n);
        assert!((mean - 0.5).abs() < 0.01, "mean {mean} far from 0.5");
    }

    #[test]
    fn normal_has_zero_mean_and_unit_variance() {
        let mut r = Rng::new(3);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| f64::from(r.normal())).collect();
        assert!(xs.iter().all(|x| x.is_finite()));
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "variance {var}");
    }
}
