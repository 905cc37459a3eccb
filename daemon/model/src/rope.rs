//! Rotary position tables: the reference's 2-D "PIXEL" RoPE for patch tokens and 1-D RoPE over
//! frames, and the rotate-half application shared by both.
//!
//! Quirk reproduced on purpose (doc §3.3, §13.3): a patch's id is its raster index p over the true
//! `grid_rows × grid_cols` grid, but the table reads it on a `rope_grid`-wide grid (≥ 32), so patch p
//! is rotated as (ρ, κ) = (p / rope_grid, p mod rope_grid), not as its real (row, col).

use super::config::{ModelConfig, MAX_TEMPORAL_POSITIONS};
use super::simd::{lanes, LANES};

/// Base of the temporal RoPE frequencies.
pub const TEMPORAL_THETA: f64 = 10_000.0;

/// cos/sin of the rotation angles, one row of `head_dim / 2` angles per position.
#[derive(Debug, Clone)]
pub struct RopeTable {
    /// cos θ, shape [positions][half].
    pub cos: Vec<f32>,
    /// sin θ, shape [positions][half].
    pub sin: Vec<f32>,
    /// half = head_dim / 2 angles per position.
    pub half: usize,
}

impl RopeTable {
    /// (cos, sin) rows for one position.
    #[inline]
    pub fn row(&self, pos: usize) -> (&[f32], &[f32]) {
        let r = pos * self.half..(pos + 1) * self.half;
        (&self.cos[r.clone()], &self.sin[r])
    }

    fn from_angles(angles: &[f64], half: usize) -> Self {
        Self {
            cos: angles.iter().map(|a| (*a as f32).cos()).collect(),
            sin: angles.iter().map(|a| (*a as f32).sin()).collect(),
            half,
        }
    }
}

/// Per-axis spatial frequencies: linspace(1, rope_grid / 2, head_dim / 4).
pub fn spatial_frequencies(head_dim: usize, rope_grid: usize) -> Vec<f64> {
    let n = head_dim / 4;
    let hi = rope_grid as f64 / 2.0;
    (0..n)
        .map(|i| {
            if n == 1 {
                1.0
            } else {
                1.0 + i as f64 * (hi - 1.0) / (n - 1) as f64
            }
        })
        .collect()
}

/// Temporal frequencies φ_j = θ^(−2j/d_h), j < d_h/2.
pub fn temporal_frequencies(head_dim: usize) -> Vec<f64> {
    (0..head_dim / 2)
        .map(|j| TEMPORAL_THETA.powf(-(2.0 * j as f64) / head_dim as f64))
        .collect()
}

/// (ρ, κ) the reference assigns to patch raster index p.
#[inline]
pub fn pixel_rope_coords(p: usize, rope_grid: usize) -> (usize, usize) {
    (p / rope_grid, p % rope_grid)
}

/// Spatial table with one row per patch index p ∈ [0, P): angles [ρ·f | κ·f].
pub fn spatial_table(cfg: &ModelConfig) -> RopeTable {
    let half = cfg.head_dim / 2;
    let f = spatial_frequencies(cfg.head_dim, cfg.rope_grid);
    let mut angles = Vec::with_capacity(cfg.patches * half);
    for p in 0..cfg.patches {
        let (rho, kappa) = pixel_rope_coords(p, cfg.rope_grid);
        angles.extend(f.iter().map(|fi| rho as f64 * fi));
        angles.extend(f.iter().map(|fi| kappa as f64 * fi));
    }
    RopeTable::from_angles(&angles, half)
}

/// Temporal table with one row per frame position (`MAX_TEMPORAL_POSITIONS` rows).
pub fn temporal_table(cfg: &ModelConfig) -> RopeTable {
    let half = cfg.head_dim / 2;
    let phi = temporal_frequencies(cfg.head_dim);
    let mut angles = Vec::with_capacity(MAX_TEMPORAL_POSITIONS * half);
    for pos in 0..MAX_TEMPORAL_POSITIONS {
        angles.extend(phi.iter().map(|p| pos as f64 * p));
    }
    RopeTable::from_angles(&angles, half)
}

/// Rotate-half RoPE on one head vector x (len 2·half): pairs (j, j + half). Inlined into the
/// dispatched QK-norm + RoPE kernel.
///
/// Written over [`LANES`]-wide chunks because LLVM left the plain four-way zip scalar (one pair
/// per iteration: 3.3 % of a batch-1 cpu-small decision in the QK-norm + RoPE kernel); each
/// element is the same two products and one sum either way, so the bits do not change.
#[inline(always)]
pub fn apply(x: &mut [f32], cos: &[f32], sin: &[f32]) {
    let half = cos.len();
    let (lo, hi) = x.split_at_mut(half);
    let (hi, sin) = (&mut hi[..half], &sin[..half]);
    let mut lo_c = lo.chunks_exact_mut(LANES);
    let mut hi_c = hi.chunks_exact_mut(LANES);
    let (cos_c, sin_c) = (cos.chunks_exact(LANES), sin.chunks_exact(LANES));
    let tail = (cos_c.remainder(), sin_c.remainder());
    for (((l, h), c), s) in (&mut lo_c).zip(&mut hi_c).zip(cos_c).zip(sin_c) {
        // Every load before any store: inlined, LLVM cannot tell that the head (a view made from
        // a raw pointer) and the tables do not overlap, and would not vectorise otherwise.
        let (a, b): ([f32; LANES], [f32; LANES]) = (lanes(l), lanes(h));
        let (c, s): ([f32; LANES], [f32; LANES]) = (lanes(c), lanes(s));
        let (mut new_l, mut new_h) = ([0.0f32; LANES], [0.0f32; LANES]);
        for i in 0..LANES {
            new_l[i] = a[i] * c[i] - b[i] * s[i];
            new_h[i] = b[i] * c[i] + a[i] * s[i];
        }
        l.copy_from_slice(&new_l);
        h.copy_from_slice(&new_h);
    }
    let rest = lo_c.into_remainder().iter_mut().zip(hi_c.into_remainder());
    for ((l, h), (c, s)) in rest.zip(tail.0.iter().zip(tail.1)) {
        let (a, b) = (*l, *h);
        *l = a * c - b * s;
        *h = b * c + a * s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Doc §12.1: p = 0, 1, 20, 31, 32, 239 → (0,0), (0,1), (0,20), (0,31), (1,0), (7,15).
    #[test]
    fn pixel_ids_follow_the_32_wide_grid_of_the_reference() {
        let got: Vec<_> = [0, 1, 20, 31, 32, 239]
            .iter()
            .map(|&p| pixel_rope_coords(p, 32))
            .collect();
        assert_eq!(got, vec![(0, 0), (0, 1), (0, 20), (0, 31), (1, 0), (7, 15)]);
    }

    // Doc §12.2: released config d_h = 96 → 24 per-axis values 1.000000, 1.652174, 2.304348 … 16.
    #[test]
    fn spatial_frequencies_match_doc_table() {
        let f = spatial_frequencies(96, 32);
        assert_eq!(f.len(), 24);
        for (got, want) in f.iter().zip([1.000000, 1.652174, 2.304348]) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
        assert!((f[23] - 16.0).abs() < 1e-12);
    }

    // Doc §12.2: φ_0…φ_3 = 1, 0.825404, 0.681292, 0.562341; φ_47 ≈ 1.21e-4.
    #[test]
    fn temporal_frequencies_match_doc_table() {
        let phi = temporal_frequencies(96);
        for (got, want) in phi.iter().zip([1.0, 0.825404, 0.681292, 0.562341]) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
        assert!((phi[47] - 1.21e-4).abs() < 5e-7);
    }

    // The chunked loop and its tail give each pair exactly the per-pair formula, for head
    // sizes with and without a tail (cpu-small's half is 24, the released model's 48).
    #[test]
    fn chunked_rotation_is_the_per_pair_formula_bit_for_bit() {
        for half in [1usize, 3, 8, 12, 24, 29, 48] {
            let x0: Vec<f32> = (0..2 * half)
                .map(|i| (i as f32 * 0.731).sin() * 3.0)
                .collect();
            let cos: Vec<f32> = (0..half).map(|i| (i as f32 * 0.37).cos()).collect();
            let sin: Vec<f32> = (0..half).map(|i| (i as f32 * 0.37).sin()).collect();
            let mut got = x0.clone();
            apply(&mut got, &cos, &sin);
            for j in 0..half {
                let (a, b) = (x0[j], x0[j + half]);
                assert_eq!(
                    got[j].to_bits(),
                    (a * cos[j] - b * sin[j]).to_bits(),
                    "{half}/{j}"
                );
                assert_eq!(
                    got[j + half].to_bits(),
                    (b * cos[j] + a * sin[j]).to_bits(),
                    "{half}/{j}"
                );
            }
        }
    }

    #[test]
    fn rotation_preserves_norm_and_is_identity_at_zero_angle() {
        let mut x = [0.3f32, -1.2, 0.7, 2.0];
        let n0: f32 = x.iter().map(|v| v * v).sum();
        apply(&mut x, &[1.0, 1.0], &[0.0, 0.0]);
        assert_eq!(x, [0.3, -1.2, 0.7, 2.0]);
        apply(&mut x, &[0.6, 0.0], &[0.8, 1.0]);
        let n1: f32 = x.iter().map(|v| v * v).sum();
        assert!((n0 - n1).abs() < 1e-5);
        // Pair (1, 3) rotated by 90°: (a, b) → (−b, a).
        assert!((x[1] + 2.0).abs() < 1e-6 && (x[3] + 1.2).abs() < 1e-6);
    }
}
