//! Scaled dot-product attention over the fused qkv buffer (after QK-norm and RoPE).
//!
//! qkv rows are [q (D) | k (D) | v (D)], head i at channels i·d_h .. (i+1)·d_h of each part.
//! Spatial: every frame's N tokens attend to each other (no mask), one GEMM pair per
//! (frame, head). Temporal: token n of frame t attends to token n of frames ≤ t (causal), with
//! the prefix frames optionally read from the KV cache instead of the current pass.

use faer::{Accum, Par};
use rayon::prelude::*;

use super::config::MAX_TEMPORAL_POSITIONS;
use super::gemm::{matmul, rows, rows_mut};
use super::norm::softmax_inplace;

/// Dimensions of one attention call.
#[derive(Debug, Clone, Copy)]
pub struct AttnDims {
    /// Model width D.
    pub width: usize,
    /// Heads H.
    pub heads: usize,
    /// Head dim d_h.
    pub head_dim: usize,
    /// Tokens per frame N.
    pub tokens: usize,
}

impl AttnDims {
    fn scale(&self) -> f32 {
        1.0 / (self.head_dim as f32).sqrt()
    }
}

/// Spatial attention for `n_frames` consecutive frames: att [frames·N][D] from qkv [frames·N][3D].
/// `scores` holds one N×N block per worker; frames are split across `workers` groups.
pub fn spatial(
    att: &mut [f32],
    qkv: &[f32],
    scores: &mut [f32],
    n_frames: usize,
    dims: AttnDims,
    workers: usize,
) {
    let (n, d) = (dims.tokens, dims.width);
    let block = n * n;
    let groups = workers.min(n_frames).min(scores.len() / block).max(1);
    let per_group = n_frames.div_ceil(groups);
    let att = &mut att[..n_frames * n * d];
    let run = |g: usize, att_g: &mut [f32], sc: &mut [f32]| {
        let f0 = g * per_group;
        let frames_here = att_g.len() / (n * d);
        for lf in 0..frames_here {
            let f = f0 + lf;
            let q_base = &qkv[f * n * 3 * d..(f + 1) * n * 3 * d];
            let att_f = &mut att_g[lf * n * d..(lf + 1) * n * d];
            frame_attention(att_f, q_base, sc, dims);
        }
    };
    if groups == 1 {
        run(0, att, &mut scores[..block]);
    } else {
        att.par_chunks_mut(per_group * n * d)
            .zip(scores.par_chunks_mut(block))
            .enumerate()
            .for_each(|(g, (att_g, sc))| run(g, att_g, sc));
    }
}

/// All heads of one frame: att_f [N][D], qkv_f [N][3D], sc [N][N].
fn frame_attention(att_f: &mut [f32], qkv_f: &[f32], sc: &mut [f32], dims: AttnDims) {
    let (n, d, dh) = (dims.tokens, dims.width, dims.head_dim);
    let scale = dims.scale();
    for hd in 0..dims.heads {
        let q = rows(&qkv_f[hd * dh..], n, dh, 3 * d);
        let k = rows(&qkv_f[d + hd * dh..], n, dh, 3 * d);
        matmul(
            rows_mut(sc, n, n, n),
            Accum::Replace,
            q,
            k.transpose(),
            Par::Seq,
        );
        for r in 0..n {
            let row = &mut sc[r * n..(r + 1) * n];
            for v in row.iter_mut() {
                *v *= scale;
            }
            softmax_inplace(row);
        }
        let v = rows(&qkv_f[2 * d + hd * dh..], n, dh, 3 * d);
        matmul(
            rows_mut(&mut att_f[hd * dh..], n, dh, d),
            Accum::Replace,
            rows(sc, n, n, n),
            v,
            Par::Seq,
        );
    }
}

/// Where a temporal call finds the keys/values of earlier frames.
#[derive(Debug, Clone, Copy)]
pub struct TemporalCache<'a> {
    /// Cached keys [cached][N][D] (after QK-norm and RoPE), batch 1, shared by every candidate.
    pub k: &'a [f32],
    /// Cached values [cached][N][D].
    pub v: &'a [f32],
    /// Number of cached frames (positions 0 .. cached).
    pub cached: usize,
}

#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Causal temporal attention for `batch` sequences of `frames` frames each.
/// Query frame t (local) sees the `cache.cached` cached frames, then local frames 0..=t.
/// Requires `cache.cached + frames <= MAX_TEMPORAL_POSITIONS` (checked by the caller).
#[allow(clippy::too_many_arguments)]
pub fn temporal(
    att: &mut [f32],
    qkv: &[f32],
    cache: TemporalCache<'_>,
    batch: usize,
    frames: usize,
    dims: AttnDims,
    workers: usize,
) {
    let (n, d, dh) = (dims.tokens, dims.width, dims.head_dim);
    let scale = dims.scale();
    let keys_max = cache.cached + frames;
    let frame_stride = n * d;
    // One job per (batch element, token index); att_b holds that batch element's rows.
    let one = |b: usize, tok: usize, att_b: &mut [f32], sc: &mut [f32]| {
        for hd in 0..dims.heads {
            let off = hd * dh;
            for t in 0..frames {
                let qrow = ((b * frames + t) * n + tok) * 3 * d;
                let q = &qkv[qrow + off..qrow + off + dh];
                let nk = cache.cached + t + 1;
                for (j, s) in sc[..cache.cached].iter_mut().enumerate() {
                    let kr = (j * n + tok) * d + off;
                    *s = dot(q, &cache.k[kr..kr + dh]) * scale;
                }
                for tj in 0..=t {
                    let kr = ((b * frames + tj) * n + tok) * 3 * d + d + off;
                    sc[cache.cached + tj] = dot(q, &qkv[kr..kr + dh]) * scale;
                }
                softmax_inplace(&mut sc[..nk]);
                let out_at = t * frame_stride + tok * d + off;
                let out = &mut att_b[out_at..out_at + dh];
                out.fill(0.0);
                for (j, &p) in sc[..cache.cached].iter().enumerate() {
                    let vr = (j * n + tok) * d + off;
                    for (o, v) in out.iter_mut().zip(&cache.v[vr..vr + dh]) {
                        *o += p * v;
                    }
                }
                for tj in 0..=t {
                    let vr = ((b * frames + tj) * n + tok) * 3 * d + 2 * d + off;
                    let p = sc[cache.cached + tj];
                    for (o, v) in out.iter_mut().zip(&qkv[vr..vr + dh]) {
                        *o += p * v;
                    }
                }
            }
        }
    };
    let per_b = frames * frame_stride;
    let att = &mut att[..batch * per_b];
    let per_batch = |(b, att_b): (usize, &mut [f32])| {
        // keys_max ≤ MAX_TEMPORAL_POSITIONS is validated before any pass, so a stack strip
        // replaces a shared scores buffer and parallel jobs need no coordination.
        let mut sc = [0.0f32; MAX_TEMPORAL_POSITIONS];
        for tok in 0..n {
            one(b, tok, att_b, &mut sc[..keys_max]);
        }
    };
    if workers <= 1 || batch == 1 {
        att.chunks_mut(per_b).enumerate().for_each(per_batch);
    } else {
        att.par_chunks_mut(per_b).enumerate().for_each(per_batch);
    }
}
