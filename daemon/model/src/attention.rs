//! Scaled dot-product attention over the fused qkv buffer (after QK-norm and RoPE).
//!
//! qkv rows are [q (D) | k (D) | v (D)], head i at channels i·d_h .. (i+1)·d_h of each part.
//! Spatial: every frame's N tokens attend to each other (no mask), one task per (frame, head):
//! a GEMM pair around an N×N score tile in the worker's scratch. Temporal: token n of frame t
//! attends to token n of frames ≤ t (causal), with the prefix frames optionally read from the KV
//! cache instead of the current pass; one task per (sequence, group of tokens).

use faer::{Accum, Par};

use super::config::MAX_TEMPORAL_POSITIONS;
use super::gemm::{matmul, rows, rows_mut};
use super::norm::{scaled_softmax, scaled_softmax_rows};
use super::pool::{Disjoint, PerWorker, WorkerPool};
use super::simd::{axpy, dot, multiversion};
use super::workspace::TileScratch;

/// Tokens per temporal task.
pub const TEMPORAL_TOKENS_PER_TASK: usize = 16;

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
pub fn spatial(
    pool: &mut WorkerPool,
    scratch: &PerWorker<TileScratch>,
    att: &mut [f32],
    qkv: &[f32],
    n_frames: usize,
    dims: AttnDims,
) {
    let (n, d, dh) = (dims.tokens, dims.width, dims.head_dim);
    let scale = dims.scale();
    let att = Disjoint::new(&mut att[..n_frames * n * d]);
    pool.run(n_frames * dims.heads, &|task, w| {
        let (f, hd) = (task / dims.heads, task % dims.heads);
        let qkv_f = &qkv[f * n * 3 * d..(f + 1) * n * 3 * d];
        // SAFETY: worker w owns its scratch; task (f, hd) owns head hd's columns of frame f.
        let sc = &mut unsafe { scratch.get(w) }.scores[..n * n];
        let q = rows(&qkv_f[hd * dh..], n, dh, 3 * d);
        let k = rows(&qkv_f[d + hd * dh..], n, dh, 3 * d);
        matmul(
            rows_mut(sc, n, n, n),
            Accum::Replace,
            q,
            k.transpose(),
            Par::Seq,
        );
        scaled_softmax_rows(sc, n, n, scale);
        let v = rows(&qkv_f[2 * d + hd * dh..], n, dh, 3 * d);
        let out = unsafe { att.mat(f * n * d + hd * dh, n, dh, d) };
        matmul(out, Accum::Replace, rows(sc, n, n, n), v, Par::Seq);
    });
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
    /// Per-sequence keys/values of one more frame after the cached ones (position `cached`),
    /// `[B][N][D]` each: the candidate's own last prefix frame.
    pub tail: Option<(&'a [f32], &'a [f32])>,
}

/// Which rows one temporal task attends: sequence `b`, tokens `tok0 .. tok1`.
struct TemporalTask {
    b: usize,
    tok0: usize,
    tok1: usize,
    frames: usize,
}

multiversion! {
    /// Every head of every frame for one sequence and token group (att rows written in full).
    fn temporal_task(
        att: &Disjoint<'_>,
        qkv: &[f32],
        cache: &TemporalCache<'_>,
        job: &TemporalTask,
        dims: AttnDims,
    ) {
        let (n, d, dh) = (dims.tokens, dims.width, dims.head_dim);
        let scale = dims.scale();
        let (b, frames, cached) = (job.b, job.frames, cache.cached);
        // Keys in position order: the shared cache, the sequence's tail frame, this pass.
        let shared = cached;
        let cached = cached + usize::from(cache.tail.is_some());
        // keys ≤ MAX_TEMPORAL_POSITIONS is validated before any pass: a stack strip suffices.
        let mut sc = [0.0f32; MAX_TEMPORAL_POSITIONS];
        for tok in job.tok0..job.tok1 {
            for hd in 0..dims.heads {
                let off = hd * dh;
                for t in 0..frames {
                    let row = (b * frames + t) * n + tok;
                    let q = &qkv[row * 3 * d + off..row * 3 * d + off + dh];
                    let nk = cached + t + 1;
                    for (j, s) in sc[..shared].iter_mut().enumerate() {
                        let kr = (j * n + tok) * d + off;
                        *s = dot(q, &cache.k[kr..kr + dh]);
                    }
                    if let Some((tk, _)) = cache.tail {
                        let kr = (b * n + tok) * d + off;
                        sc[shared] = dot(q, &tk[kr..kr + dh]);
                    }
                    for tj in 0..=t {
                        let kr = ((b * frames + tj) * n + tok) * 3 * d + d + off;
                        sc[cached + tj] = dot(q, &qkv[kr..kr + dh]);
                    }
                    scaled_softmax(&mut sc[..nk], scale);
                    // SAFETY: this task owns rows (b, ·, tok0 .. tok1) of att.
                    let out = unsafe { att.part(row * d + off, dh) };
                    out.fill(0.0);
                    for (j, &p) in sc[..shared].iter().enumerate() {
                        let vr = (j * n + tok) * d + off;
                        axpy(out, p, &cache.v[vr..vr + dh]);
                    }
                    if let Some((_, tv)) = cache.tail {
                        let vr = (b * n + tok) * d + off;
                        axpy(out, sc[shared], &tv[vr..vr + dh]);
                    }
                    for tj in 0..=t {
                        let vr = ((b * frames + tj) * n + tok) * 3 * d + 2 * d + off;
                        axpy(out, sc[cached + tj], &qkv[vr..vr + dh]);
                    }
                }
            }
        }
    }
}

/// Causal temporal attention for `batch` sequences of `frames` frames each.
/// Query frame t (local) sees the `cache.cached` cached frames, then local frames 0..=t.
/// Requires `cache.cached + frames <= MAX_TEMPORAL_POSITIONS` (checked by the caller).
pub fn temporal(
    pool: &mut WorkerPool,
    att: &mut [f32],
    qkv: &[f32],
    cache: TemporalCache<'_>,
    batch: usize,
    frames: usize,
    dims: AttnDims,
) {
    let n = dims.tokens;
    let groups = n.div_ceil(TEMPORAL_TOKENS_PER_TASK);
    let att = Disjoint::new(&mut att[..batch * frames * n * dims.width]);
    pool.run(batch * groups, &|task, _| {
        let (b, g) = (task / groups, task % groups);
        let job = TemporalTask {
            b,
            tok0: g * TEMPORAL_TOKENS_PER_TASK,
            tok1: ((g + 1) * TEMPORAL_TOKENS_PER_TASK).min(n),
            frames,
        };
        temporal_task(&att, qkv, &cache, &job, dims);
    });
}
