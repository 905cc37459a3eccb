//! One ST attention block (pre-norm residual) and its QK-norm + RoPE step:
//! u = x + Attn(RMSNorm₁(x)); out = u + FFN(RMSNorm₂(u)), FFN = SwiGLU (second half gated).
//!
//! A block is three parallel regions of the worker pool ([`super::pool`]):
//! 1. per row tile: RMSNorm₁ → qkv GEMM → QK-norm + RoPE (→ KV-cache copy), in cache;
//! 2. attention: per (frame, head) for spatial blocks, per (sequence, token group) for temporal;
//! 3. per row tile: out-projection + residual → RMSNorm₂ → FFN GEMMs + SwiGLU + residual.
//!
//! Tiles are fixed by the shapes only ([`TILES_PER_FRAME`] per frame), so every row is computed
//! by the same GEMM shapes whatever the thread count or batch: results are bit-identical across
//! thread counts, and a candidate's numbers do not depend on which others share its pass.

use faer::{Accum, Par};

use super::attention::{self, AttnDims, TemporalCache};
use super::gemm::linear;
use super::norm::{rms_norm_row, rms_norm_rows, swiglu_rows};
use super::pool::Disjoint;
use super::rope::{self, RopeTable};
use super::simd::multiversion;
use super::weights::StBlock;
use super::workspace::Workspace;
use super::WeaverModel;

/// Row tiles per frame of the future passes: enough tasks to keep two threads busy on a batch-1
/// future pass (3 frames), few enough that the tile GEMMs keep their efficiency (≈ 62 rows each
/// at N = 123).
pub const TILES_PER_FRAME: usize = 2;

/// Row tiles per frame of the prefix pass: its M + n_h = 8 frames already give every thread
/// tasks, and a whole-frame tile packs each weight half as often (faer packs the weight operand
/// on every product; issue 13's profile).
pub const PREFIX_TILES_PER_FRAME: usize = 1;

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
}

impl Pass {
    /// Token rows in the pass.
    pub fn rows(&self, n_tok: usize) -> usize {
        self.batch * self.frames * n_tok
    }
    /// Frames in the pass over all sequences.
    pub fn seq_frames(&self) -> usize {
        self.batch * self.frames
    }
    /// Row tiles in the pass.
    pub fn tiles(&self) -> usize {
        self.seq_frames() * self.tiles_per_frame()
    }
    /// Row tiles per frame: fixed by the pass kind alone (never by batch or thread count), so a
    /// row is computed by the same GEMM shapes whatever else shares the pass.
    pub fn tiles_per_frame(&self) -> usize {
        match self.kv {
            KvMode::Write => PREFIX_TILES_PER_FRAME,
            KvMode::Off | KvMode::Read => TILES_PER_FRAME,
        }
    }
    /// Rows `[start, start + len)` of tile `task`: frame `task / tiles_per_frame`, part
    /// `task % tiles_per_frame` of its `n_tok` rows.
    #[inline]
    pub fn tile(&self, n_tok: usize, task: usize) -> (usize, usize) {
        let per = self.tiles_per_frame();
        let (f, p) = (task / per, task % per);
        let a = p * n_tok / per;
        let b = (p + 1) * n_tok / per;
        (f * n_tok + a, b - a)
    }
}

/// Most rows of one tile of any pass.
pub fn tile_max_rows(n_tok: usize) -> usize {
    n_tok.div_ceil(TILES_PER_FRAME.min(PREFIX_TILES_PER_FRAME))
}

/// How much of a block a pass needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlockPart {
    /// Attention and FFN: the block's output feeds later blocks or the decoder.
    Full,
    /// Only the qkv step and its KV-cache copy: the prefix pass's last temporal block, whose
    /// output nothing reads (the prefix is never decoded; only its K/V are used).
    KvOnly,
}

/// What QK-norm + RoPE needs to know about a pass.
struct QkGeom<'a> {
    width: usize,
    head_dim: usize,
    tokens: usize,
    patch_tokens: usize,
    patches: usize,
    frames: usize,
    pos0: usize,
    kind: BlockKind,
    q_norm: &'a [f32],
    k_norm: &'a [f32],
    spatial: &'a RopeTable,
    temporal: &'a RopeTable,
}

multiversion! {
    /// QK-norm then RoPE on the q and k parts of `n_rows` qkv rows (pass rows `row0 ..`), in place.
    fn qk_norm_rope_rows(qkv: &mut [f32], row0: usize, n_rows: usize, g: &QkGeom<'_>) {
        let (d, dh) = (g.width, g.head_dim);
        for (lr, row3) in qkv[..n_rows * 3 * d].chunks_exact_mut(3 * d).enumerate() {
            let r = row0 + lr;
            let tok = r % g.tokens;
            let angles = match g.kind {
                // The reference leaves the last 3 tokens (state, action, time) unrotated.
                BlockKind::Spatial => (tok < g.patch_tokens).then(|| g.spatial.row(tok % g.patches)),
                BlockKind::Temporal => Some(g.temporal.row(g.pos0 + (r / g.tokens) % g.frames)),
            };
            let (q_all, rest) = row3.split_at_mut(d);
            let k_all = &mut rest[..d];
            for (q, k) in q_all.chunks_exact_mut(dh).zip(k_all.chunks_exact_mut(dh)) {
                rms_norm_row(q, g.q_norm);
                rms_norm_row(k, g.k_norm);
                if let Some((cos, sin)) = angles {
                    rope::apply(q, cos, sin);
                    rope::apply(k, cos, sin);
                }
            }
        }
    }
}

/// Run one ST block on ws.x in place.
pub fn st_block(
    model: &WeaverModel,
    ws: &mut Workspace,
    blk: &StBlock,
    kind: BlockKind,
    unit: usize,
    pass: &Pass,
    part: BlockPart,
) {
    let c = &model.cfg;
    let (d, n_tok, hid) = (c.width, c.tokens_per_frame(), c.ffn_hidden);
    let dims = AttnDims {
        width: d,
        heads: c.n_heads,
        head_dim: c.head_dim,
        tokens: n_tok,
    };
    let Workspace {
        pool,
        scratch,
        x,
        qkv,
        att,
        k_cache,
        v_cache,
        ..
    } = ws;
    let slot = c.prefix_frames() * n_tok * d;
    let (k_cache, v_cache) = (
        &mut k_cache[unit * slot..(unit + 1) * slot],
        &mut v_cache[unit * slot..(unit + 1) * slot],
    );
    let geom = QkGeom {
        width: d,
        head_dim: c.head_dim,
        tokens: n_tok,
        patch_tokens: c.views.len() * c.patches,
        patches: c.patches,
        frames: pass.frames,
        pos0: pass.pos0,
        kind,
        q_norm: &blk.q_norm,
        k_norm: &blk.k_norm,
        spatial: &model.rope_spatial,
        temporal: &model.rope_temporal,
    };
    let write_kv = kind == BlockKind::Temporal && pass.kv == KvMode::Write;

    // 1. RMSNorm₁ → qkv → QK-norm + RoPE, per tile.
    {
        let xs: &[f32] = x;
        let (qkv_d, kd, vd) = (
            Disjoint::new(qkv),
            Disjoint::new(k_cache),
            Disjoint::new(v_cache),
        );
        pool.run(pass.tiles(), &|t, w| {
            let (r0, nr) = pass.tile(n_tok, t);
            // SAFETY: worker w owns its scratch; tile t owns rows r0 .. r0 + nr of qkv and,
            // when writing the cache, of the batch-1 prefix's K/V slot.
            let s = unsafe { scratch.get(w) };
            let q = unsafe { qkv_d.part(r0 * 3 * d, nr * 3 * d) };
            rms_norm_rows(&mut s.h, d, &xs[r0 * d..], d, nr, &blk.norm1);
            linear(q, 3 * d, &s.h, d, nr, &blk.qkv, Accum::Replace, Par::Seq);
            qk_norm_rope_rows(q, r0, nr, &geom);
            if write_kv {
                let (kc, vc) = unsafe { (kd.part(r0 * d, nr * d), vd.part(r0 * d, nr * d)) };
                for (lr, row3) in q.chunks_exact(3 * d).enumerate() {
                    kc[lr * d..(lr + 1) * d].copy_from_slice(&row3[d..2 * d]);
                    vc[lr * d..(lr + 1) * d].copy_from_slice(&row3[2 * d..]);
                }
            }
        });
    }

    if part == BlockPart::KvOnly {
        return;
    }

    // 2. Attention into att.
    match kind {
        BlockKind::Spatial => attention::spatial(pool, scratch, att, qkv, pass.seq_frames(), dims),
        BlockKind::Temporal => {
            let cache = TemporalCache {
                k: k_cache,
                v: v_cache,
                cached: if pass.kv == KvMode::Read {
                    c.prefix_frames()
                } else {
                    0
                },
            };
            attention::temporal(pool, att, qkv, cache, pass.batch, pass.frames, dims);
        }
    }

    // 3. x += att·W_outᵀ + b; x += FFN(RMSNorm₂(x)), per tile.
    let atts: &[f32] = att;
    let xd = Disjoint::new(x);
    pool.run(pass.tiles(), &|t, w| {
        let (r0, nr) = pass.tile(n_tok, t);
        // SAFETY: worker w owns its scratch; tile t owns rows r0 .. r0 + nr of x.
        let s = unsafe { scratch.get(w) };
        let xt = unsafe { xd.part(r0 * d, nr * d) };
        linear(
            xt,
            d,
            &atts[r0 * d..],
            d,
            nr,
            &blk.out,
            Accum::Add,
            Par::Seq,
        );
        rms_norm_rows(&mut s.h, d, xt, d, nr, &blk.norm2);
        linear(
            &mut s.ffn,
            2 * hid,
            &s.h,
            d,
            nr,
            &blk.fc,
            Accum::Replace,
            Par::Seq,
        );
        swiglu_rows(&mut s.gated, &s.ffn, nr, hid);
        linear(xt, d, &s.gated, hid, nr, &blk.proj, Accum::Add, Par::Seq);
    });
}
