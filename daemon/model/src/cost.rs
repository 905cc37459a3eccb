//! Analytic FLOP count of one planning decision on the cached path (what `weaver-bench` reports).
//!
//! Counted like doc §11: a GEMM of (m × k)·(k × n) is 2·m·k·n; dense attention 4·n_q·n_k·D
//! (scores and weighted sum, no causal saving). Element-wise work is not counted.

use super::config::{ModelConfig, WM_MLP_HIDDEN};
use super::sampler::schedule_rows;

/// FLOP per token row per ST block, excluding attention: qkv, out_proj, c_fc, c_proj.
pub fn block_gemm_flops_per_row(c: &ModelConfig) -> f64 {
    let (d, hid) = (c.width as f64, c.ffn_hidden as f64);
    2.0 * d * 3.0 * d + 2.0 * d * d + 2.0 * d * 2.0 * hid + 2.0 * hid * d
}

/// FLOP of one trunk pass over `batch` sequences of `frames` frames whose temporal keys span
/// `cached + frames` positions.
pub fn pass_flops(c: &ModelConfig, batch: usize, frames: usize, cached: usize) -> f64 {
    let (d, n) = (c.width as f64, c.tokens_per_frame() as f64);
    let seq_frames = (batch * frames) as f64;
    let rows = seq_frames * n;
    let units = c.n_units as f64;
    let blocks = rows * block_gemm_flops_per_row(c) * 2.0 * units;
    let fusion = rows * 2.0 * 2.0 * d * d;
    let spatial = units * seq_frames * 4.0 * n * n * d;
    // Query frame t (local) sees cached + t + 1 keys.
    let keys: f64 = (0..frames).map(|t| (cached + t + 1) as f64).sum();
    let temporal = units * batch as f64 * n * 4.0 * keys * d;
    let (kpf, ns, na) = (
        c.latent_per_frame() as f64,
        c.n_states as f64,
        c.n_actions as f64,
    );
    let h = WM_MLP_HIDDEN as f64;
    let embed = seq_frames * (2.0 * kpf * d + 2.0 * (ns + na) * h + 4.0 * h * d);
    blocks + fusion + spatial + temporal + embed
}

/// FLOP of the output heads for `frames` frames.
pub fn decode_flops(c: &ModelConfig, frames: usize) -> f64 {
    let d = c.width as f64;
    frames as f64 * 2.0 * d * (c.latent_per_frame() + c.n_states) as f64
}

/// FLOP of the batch-1 prefix pass as the CPU port runs it: the last temporal block computes only
/// its qkv (for the KV cache), not its attention, out-projection and FFN (`blocks::BlockPart`).
pub fn prefix_flops(c: &ModelConfig) -> f64 {
    let tp = c.prefix_frames();
    let (d, hid, n) = (
        c.width as f64,
        c.ffn_hidden as f64,
        c.tokens_per_frame() as f64,
    );
    let rows = tp as f64 * n;
    let skipped_gemm = rows * (2.0 * d * d + 2.0 * d * 2.0 * hid + 2.0 * hid * d);
    let keys: f64 = (0..tp).map(|t| (t + 1) as f64).sum();
    let skipped_attention = n * 4.0 * keys * d;
    pass_flops(c, 1, tp, 0) - skipped_gemm - skipped_attention
}

/// FLOP of one decision: batch-1 prefix pass, then S + w·(h − 1) future passes of B·h frames.
pub fn decision_flops(
    c: &ModelConfig,
    batch: usize,
    horizon: usize,
    steps: usize,
    stagger: usize,
) -> f64 {
    let tp = c.prefix_frames();
    let evals = (schedule_rows(steps, stagger, horizon) - 1) as f64;
    prefix_flops(c) + evals * (pass_flops(c, batch, horizon, tp) + decode_flops(c, batch * horizon))
}

/// The GEMM that dominates a future pass: (B·h·N × D)·(D × 2·hidden), the FFN input projection.
pub fn dominant_gemm(c: &ModelConfig, batch: usize, horizon: usize) -> (usize, usize, usize) {
    (
        batch * horizon * c.tokens_per_frame(),
        c.width,
        2 * c.ffn_hidden,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    // Doc §11: trunk GEMMs cost 56.62 MFLOP per token per ST block at the released width.
    #[test]
    fn released_block_gemm_cost_matches_doc_section_11() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../shared/fixtures/weaver-tiny-steer/config.yaml"
        );
        let text = std::fs::read_to_string(path)
            .unwrap()
            .replace("n_embed: 64", "n_embed: 1536")
            .replace("n_heads: 4", "n_heads: 16");
        let c = ModelConfig::from_yaml_str(&text).unwrap();
        let per_block = block_gemm_flops_per_row(&c);
        assert!((per_block / 1e6 - 56.62).abs() < 0.01, "{per_block}");
    }
}
