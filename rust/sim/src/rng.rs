//! Counter-based randomness for the simulator: every draw is a pure function of
//! `(seed, stream, counter)` (splitmix64 finaliser chains), so terrain, sensor noise
//! and LiDAR dropouts are bit-identical for any thread count and stable across crate
//! versions (never `StdRng`).

pub use safenav_core::rng::mix64;

/// 64 random bits keyed by `(seed, stream, counter)`.
#[inline(always)]
pub fn bits(seed: u64, stream: u64, counter: u64) -> u64 {
    mix64(mix64(seed ^ mix64(stream)) ^ counter)
}

/// A uniform in [0, 1) from 24 random bits.
#[inline(always)]
pub fn unit_f32(b: u64) -> f32 {
    (b >> 40) as f32 * (1.0 / 16_777_216.0)
}

/// A standard normal (Box-Muller on two words of one key).
#[inline]
pub fn normal(seed: u64, stream: u64, counter: u64) -> f32 {
    let b = bits(seed, stream, counter);
    let u0 = ((b >> 40) as f32 + 1.0) * (1.0 / 16_777_216.0); // (0, 1]
    let u1 = ((b & 0xFF_FFFF) as f32) * (1.0 / 16_777_216.0);
    (-2.0 * u0.ln()).sqrt() * (std::f32::consts::TAU * u1).cos()
}

/// A sequential stream on top of the counter function, for generation code that
/// draws many values in a fixed order.
#[derive(Debug, Clone)]
pub struct Stream {
    seed: u64,
    stream: u64,
    counter: u64,
}

impl Stream {
    pub fn new(seed: u64, stream: u64) -> Self {
        Self {
            seed,
            stream,
            counter: 0,
        }
    }

    pub fn next_u64(&mut self) -> u64 {
        let b = bits(self.seed, self.stream, self.counter);
        self.counter += 1;
        b
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * unit_f32(self.next_u64())
    }

    /// Uniform integer in [0, n) (n > 0).
    pub fn below(&mut self, n: u64) -> u64 {
        // Multiply-shift: bias below 2^-32 for the small n used here.
        ((self.next_u64() >> 32) * n) >> 32
    }

    pub fn normal(&mut self) -> f32 {
        let v = normal(self.seed, self.stream, self.counter);
        self.counter += 1;
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pure_function_of_key() {
        assert_eq!(bits(1, 2, 3), bits(1, 2, 3));
        assert_ne!(bits(1, 2, 3), bits(1, 2, 4));
        assert_ne!(bits(1, 2, 3), bits(1, 3, 3));
        assert_ne!(bits(1, 2, 3), bits(2, 2, 3));
    }

    #[test]
    fn moments_of_uniform_and_normal() {
        let n = 200_000;
        let mut s = Stream::new(7, 0);
        let (mut su, mut sn, mut sn2) = (0.0f64, 0.0f64, 0.0f64);
        for _ in 0..n {
            su += s.uniform(0.0, 1.0) as f64;
            let z = s.normal() as f64;
            sn += z;
            sn2 += z * z;
        }
        let n = n as f64;
        assert!((su / n - 0.5).abs() < 0.005);
        assert!((sn / n).abs() < 0.01);
        assert!((sn2 / n - 1.0).abs() < 0.02);
    }

    #[test]
    fn below_stays_in_range() {
        let mut s = Stream::new(3, 1);
        let mut seen = [false; 5];
        for _ in 0..1000 {
            let k = s.below(5) as usize;
            seen[k] = true;
        }
        assert!(seen.iter().all(|&b| b));
    }
}
