//! Seeded randomness that does not depend on any crate's version: SplitMix64 for the stream,
//! Box–Muller for exact Gaussians, and a quantile table for the camera's per-pixel noise (a frame
//! needs ~400 000 Gaussian draws, which Box–Muller's `ln` and `cos` would make too slow).
//!
//! Each consumer derives its own stream with [`Rng::derive`], so that adding draws in one place
//! (say, a longer probe) never shifts the noise of another (the camera).

/// Stream ids, one per consumer of randomness.
pub mod stream {
    pub const ROUGHNESS: u64 = 1;
    pub const CAMERA: u64 = 2;
    pub const PROBE: u64 = 3;
    pub const ODOMETRY: u64 = 4;
}

/// SplitMix64 (Steele, Lea, Flood 2014): tiny, fast, statistically good for simulation noise.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
}

/// The SplitMix64 finaliser: a good 64-bit hash of one value.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng { state: seed }
    }

    /// An independent stream for `(seed, stream, index)`, e.g. the camera's frame number 12.
    pub fn derive(seed: u64, stream: u64, index: u64) -> Self {
        Rng::new(mix64(
            mix64(seed ^ mix64(stream.wrapping_add(0x9E37_79B9_7F4A_7C15))) ^ index,
        ))
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix64(self.state)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal by Box–Muller.
    pub fn normal(&mut self) -> f64 {
        // 1 - u lies in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Bits of a random word used per table look-up.
const TABLE_BITS: u32 = 12;

/// Standard normal quantiles at `(i + 0.5) / 4096`: a 4096-point Gaussian, read with 12 random
/// bits, so that one `u64` gives five draws. Its tails stop at +-3.5 sigma, which does not matter
/// for sensor noise.
pub struct NormalTable {
    values: Vec<f32>,
}

impl Default for NormalTable {
    fn default() -> Self {
        Self::new()
    }
}

impl NormalTable {
    pub fn new() -> Self {
        let n = 1usize << TABLE_BITS;
        let values = (0..n)
            .map(|i| inverse_normal_cdf((i as f64 + 0.5) / n as f64) as f32)
            .collect();
        NormalTable { values }
    }

    /// Five standard normal draws from one random word.
    #[inline]
    pub fn five(&self, bits: u64) -> [f32; 5] {
        let mask = (1u64 << TABLE_BITS) - 1;
        let at = |k: u32| self.values[((bits >> (k * TABLE_BITS)) & mask) as usize];
        [at(0), at(1), at(2), at(3), at(4)]
    }
}

/// Acklam's rational approximation of the standard normal quantile (relative error < 1.2e-9).
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let p_low = 0.02425;
    if p < p_low {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - p_low {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -inverse_normal_cdf(1.0 - p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4)
            .map(|_| Rng::derive(7, stream::CAMERA, 3).next_u64())
            .collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(
            Rng::derive(7, stream::CAMERA, 3).next_u64(),
            Rng::derive(7, stream::PROBE, 3).next_u64()
        );
        assert_ne!(
            Rng::derive(7, stream::CAMERA, 3).next_u64(),
            Rng::derive(8, stream::CAMERA, 3).next_u64()
        );
    }

    #[test]
    fn gaussians_have_unit_variance() {
        let mut rng = Rng::new(1);
        let n = 20000;
        let xs: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );

        let table = NormalTable::new();
        let mut sum = 0.0f64;
        let mut sq = 0.0f64;
        for _ in 0..4000 {
            for v in table.five(rng.next_u64()) {
                sum += f64::from(v);
                sq += f64::from(v) * f64::from(v);
            }
        }
        let m = sum / 20000.0;
        let v = sq / 20000.0 - m * m;
        assert!(m.abs() < 0.03 && (v - 1.0).abs() < 0.05, "{m} {v}");
    }
}
