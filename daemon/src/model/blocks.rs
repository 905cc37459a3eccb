//! One ST attention block (pre-norm residual) and its QK-norm + RoPE step:
//! u = x + Attn(RMSNorm₁(x)); out = u + FFN(RMSNorm₂(u)), FFN = SwiGLU (second half gated).

use faer::{Accum, Par};

use super::attention::{self, AttnDims, TemporalCache};
use super::gemm::linear;
use super::norm::{rms_norm_inplace, rms_norm_rows, swiglu_rows};
use super::rope;
use super::weights::StBlock;
use super::workspace::{Workspace, FFN_CHUNK_ROWS};
use super::WeaverModel;

/// Which attention pattern a block uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlockKind {
    /// Within a frame, 2-D RoPE on patch tokens.
    Spatial,
    /// Across frames per token index, causal, 1-D RoPE on every token.
    Temporal,
}

/// Temporal KV-cache use of one pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KvMode {
    /// No cache: the pass holds the whole sequence.
    Off,
    /// The pass is the batch-1 prefix; store its temporal K/V.
    Write,
    /// The pass holds frames after the prefix; read the prefix K/V.
    Read,
}

/// Geometry of one trunk pass: `batch` sequences of `frames` frames, the first at temporal
/// position `pos0` of the full sequence.
#[derive(Debug, Clone, Copy)]
pub struct Pass {
    /// Sequences in the pass.
    pub batch: usize,
    /// Frames per sequence in the pass.
    pub frames: usize,
    /// Temporal position of local frame 0.
    pub pos0: usize,
    /// Cache use.
    pub kv: KvMode,
    /// faer parallelism for the GEMMs.
    pub par: Par,
    /// Workers for the attention loops.
    pub workers: usize,
}

impl Pass {
    /// Token rows in the pass.
    pub fn rows(&self, n_tok: usize) -> usize {
        self.batch * self.frames * n_tok
    }
}

/// Run `f(first_row, rows_chunk)` over `rows` rows of `row_len` floats of `buf`, split into
/// `workers` contiguous chunks run in parallel (sequential when `workers <= 1`). The element-wise
/// steps would otherwise be the serial part of a multi-threaded pass.
pub fn par_rows(
    buf: &mut [f32],
    row_len: usize,
    rows: usize,
    workers: usize,
    f: impl Fn(usize, &mut [f32]) + Sync,
) {
    use rayon::prelude::*;
    let buf = &mut buf[..rows * row_len];
    if workers <= 1 || rows < 2 * workers {
        f(0, buf);
        return;
    }
    let per = rows.div_ceil(workers);
    buf.par_chunks_mut(per * row_len)
        .enumerate()
        .for_each(|(i, chunk)| f(i * per, chunk));
}

/// QK-norm then RoPE on the q and k parts of every qkv row, in place.
fn qk_norm_rope(
    model: &WeaverModel,
    ws: &mut Workspace,
    blk: &StBlock,
    kind: BlockKind,
    pass: &Pass,
) {
    let c = &model.cfg;
    let (d, dh, n_tok) = (c.width, c.head_dim, c.tokens_per_frame());
    let n_patch_tokens = c.views.len() * c.patches;
    par_rows(
        &mut ws.qkv,
        3 * d,
        pass.rows(n_tok),
        pass.workers,
        |r0, chunk| {
            for (lr, row3) in chunk.chunks_exact_mut(3 * d).enumerate() {
                let r = r0 + lr;
                let tok = r % n_tok;
                let angles = match kind {
                    // The reference leaves the last 3 tokens (state, action, time) unrotated.
                    BlockKind::Spatial => {
                        (tok < n_patch_tokens).then(|| model.rope_spatial.row(tok % c.patches))
                    }
                    BlockKind::Temporal => Some(
                        model
                            .rope_temporal
                            .row(pass.pos0 + (r / n_tok) % pass.frames),
                    ),
                };
                let (q_all, rest) = row3.split_at_mut(d);
                let k_all = &mut rest[..d];
                for (q, k) in q_all.chunks_exact_mut(dh).zip(k_all.chunks_exact_mut(dh)) {
                    rms_norm_inplace(q, &blk.q_norm);
                    rms_norm_inplace(k, &blk.k_norm);
                    if let Some((cos, sin)) = angles {
                        rope::apply(q, cos, sin);
                        rope::apply(k, cos, sin);
                    }
                }
            }
        },
    );
}

/// Copy the pass's temporal K/V (batch 1) into unit `unit`'s cache slot.
fn write_cache(model: &WeaverModel, ws: &mut Workspace, unit: usize, pass: &Pass) {
    let c = &model.cfg;
    let (d, n_tok) = (c.width, c.tokens_per_frame());
    let slot = c.prefix_frames() * n_tok * d;
    let base = unit * slot;
    for r in 0..pass.rows(n_tok) {
        let src = &ws.qkv[r * 3 * d..(r + 1) * 3 * d];
        ws.k_cache[base + r * d..base + (r + 1) * d].copy_from_slice(&src[d..2 * d]);
        ws.v_cache[base + r * d..base + (r + 1) * d].copy_from_slice(&src[2 * d..]);
    }
}

/// out = RMSNorm(inp) row by row ([rows][D] both), split across workers.
fn norm_rows_par(out: &mut [f32], inp: &[f32], rows: usize, w: &[f32], workers: usize) {
    let d = w.len();
    par_rows(out, d, rows, workers, |r0, chunk| {
        rms_norm_rows(chunk, d, &inp[r0 * d..], d, chunk.len() / d, w)
    });
}

/// Run one ST block on ws.x in place.
pub fn st_block(
    model: &WeaverModel,
    ws: &mut Workspace,
    blk: &StBlock,
    kind: BlockKind,
    unit: usize,
    pass: &Pass,
) {
    let c = &model.cfg;
    let (d, n_tok, hid) = (c.width, c.tokens_per_frame(), c.ffn_hidden);
    let rows = pass.rows(n_tok);
    let dims = AttnDims {
        width: d,
        heads: c.n_heads,
        head_dim: c.head_dim,
        tokens: n_tok,
    };

    norm_rows_par(&mut ws.h, &ws.x, rows, &blk.norm1, pass.workers);
    linear(
        &mut ws.qkv,
        3 * d,
        &ws.h,
        d,
        rows,
        &blk.qkv,
        Accum::Replace,
        pass.par,
    );
    qk_norm_rope(model, ws, blk, kind, pass);
    match kind {
        BlockKind::Spatial => attention::spatial(
            &mut ws.att,
            &ws.qkv,
            &mut ws.scores,
            pass.batch * pass.frames,
            dims,
            pass.workers,
        ),
        BlockKind::Temporal => {
            if pass.kv == KvMode::Write {
                write_cache(model, ws, unit, pass);
            }
            let slot = c.prefix_frames() * n_tok * d;
            let cache = TemporalCache {
                k: &ws.k_cache[unit * slot..(unit + 1) * slot],
                v: &ws.v_cache[unit * slot..(unit + 1) * slot],
                cached: if pass.kv == KvMode::Read {
                    c.prefix_frames()
                } else {
                    0
                },
            };
            attention::temporal(
                &mut ws.att,
                &ws.qkv,
                cache,
                pass.batch,
                pass.frames,
                dims,
                pass.workers,
            );
        }
    }
    // Residual folded into the product: x += att · W_outᵀ + b.
    linear(
        &mut ws.x,
        d,
        &ws.att,
        d,
        rows,
        &blk.out,
        Accum::Add,
        pass.par,
    );

    norm_rows_par(&mut ws.h, &ws.x, rows, &blk.norm2, pass.workers);
    let mut r0 = 0;
    while r0 < rows {
        let nr = (rows - r0).min(FFN_CHUNK_ROWS);
        linear(
            &mut ws.ffn,
            2 * hid,
            &ws.h[r0 * d..],
            d,
            nr,
            &blk.fc,
            Accum::Replace,
            pass.par,
        );
        let ffn = &ws.ffn;
        par_rows(&mut ws.gated, hid, nr, pass.workers, |r0, chunk| {
            swiglu_rows(chunk, &ffn[r0 * 2 * hid..], chunk.len() / hid, hid)
        });
        linear(
            &mut ws.x[r0 * d..],
            d,
            &ws.gated,
            hid,
            nr,
            &blk.proj,
            Accum::Add,
            pass.par,
        );
        r0 += nr;
    }
}
