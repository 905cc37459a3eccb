//! The reach world's random streams: SplitMix64 (the simulator's generator) with Box–Muller
//! normals in f64. Every episode derives its own streams from its seed, so episodes are
//! reproducible one by one.

use crate::sim::synth::SplitMix64;

/// Uniform and normal draws in f64.
#[derive(Debug, Clone)]
pub struct Rng {
    inner: SplitMix64,
    spare: Option<f64>,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self {
            inner: SplitMix64(seed),
            spare: None,
        }
    }

    /// A generator for sub-stream `stream` of `seed` (independent of the others).
    pub fn derived(seed: u64, stream: u64) -> Self {
        let mut mix = SplitMix64(seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03));
        Self::new(mix.next_u64())
    }

    /// Uniform in (0, 1], 53 bits.
    fn open01(&mut self) -> f64 {
        ((self.inner.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let u = (self.inner.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    }

    /// One N(0, 1) draw.
    pub fn normal(&mut self) -> f64 {
        if let Some(v) = self.spare.take() {
            return v;
        }
        let r = (-2.0 * self.open01().ln()).sqrt();
        let a = std::f64::consts::TAU * self.open01();
        self.spare = Some(r * a.sin());
        r * a.cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normals_have_unit_spread_and_streams_differ() {
        let mut r = Rng::new(11);
        let xs: Vec<f64> = (0..20_000).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
        assert_ne!(
            Rng::derived(1, 0).normal().to_bits(),
            Rng::derived(1, 1).normal().to_bits()
        );
    }
}
