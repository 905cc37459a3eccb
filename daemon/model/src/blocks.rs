//! One ST attention block (pre-norm residual) and its QK-norm + RoPE step:
//! u = x + Attn(RMSNorm₁(x)); out = u + FFN(RMSNorm₂(u)), FFN = SwiGLU (second half gated).
//!
//! A block is seven parallel regions of the worker pool ([`super::pool`]); the GEMM regions are
//! (frame, part) tasks over one weight, so a worker runs all its tasks against a weight while
//! that weight is in its L2 (running the whole out-projection + FFN chain per tile streamed three
//! weights, 1.3 MB at cpu-small, through a 2 MB L2 on every tile):
//! 1. RMSNorm₁ per frame (once, not once per column part that reads it);
//! 2. qkv GEMM → QK-norm + RoPE (→ KV-cache copy) for the part's heads;
//! 3. attention: per (frame, head) for spatial blocks, per (sequence, token group) for temporal;
//! 4. out-projection + residual; RMSNorm₂ per frame; FFN up-projection + SwiGLU; FFN
//!    down-projection + residual, each GEMM on the part's output columns.
//!
//! Every block GEMM takes a whole frame's rows (a weight panel is read from memory on a call's
//! first rows and from L1 for the rest, so taller calls stream less), and a frame's output
//! columns are split into [`Pass::column_parts`] parts so a batch-1 future pass (3 frames) still
//! gives two threads six equal tasks. Tasks are fixed by the pass kind alone, never by batch or
//! thread count, and an element's product does not depend on the columns sharing its call:
//! results are bit-identical across thread counts, and a candidate's numbers do not depend on
//! which others share its pass.

use faer::Accum;

use super::attention::{self, AttnDims, TemporalCache};
use super::gemm::{linear_cols, product_cols, rows, rows_mut};
use super::norm::{rms_norm_row, rms_norm_rows, swiglu_rows};
use super::pool::{Disjoint, WorkerPool};
use super::rope::{self, RopeTable};
use super::simd::multiversion;
use super::weights::{Linear, StBlock};
use super::workspace::Workspace;
use super::WeaverModel;

/// Row tiles per frame of the fusion projection in the future passes, the one row-tiled step
/// left (it reads whole rows of x and rewrites them): two keep two threads busy on a batch-1
/// future pass.
pub const TILES_PER_FRAME: usize = 2;

/// Row tiles per frame of the prefix pass's fusion: its M + n_h = 8 frames already give every
/// thread tasks.
pub const PREFIX_TILES_PER_FRAME: usize = 1;

/// Output-column parts per frame of the block GEMMs in the future passes: a batch-1 future pass
/// (3 frames) then gives two threads six equal tasks.
pub const COLUMN_PARTS: usize = 2;

/// Output-column parts per frame in the prefix pass: its 8 frames already give every thread
/// tasks.
pub const PREFIX_COLUMN_PARTS: usize = 1;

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
    /// One frame per sequence right after the shared prefix (the last history frame when its
    /// action differs per candidate, as under the training action slots): read the prefix K/V,
    /// store this frame's per sequence (the tail cache, `[B][N][D]` per unit).
    WriteTail,
    /// The pass holds frames after the prefix; read the prefix K/V (and the sequence's tail).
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
    /// Frames of the shared prefix cache the temporal attention reads first (0 unless
    /// `WriteTail` or `Read`).
    pub cached: usize,
    /// `Read` only: each sequence also reads its own tail frame (after the shared ones).
    pub tail: bool,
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
            KvMode::Off | KvMode::WriteTail | KvMode::Read => TILES_PER_FRAME,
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
    /// Output-column parts per frame of the block GEMMs: fixed by the pass kind alone.
    pub fn column_parts(&self) -> usize {
        match self.kv {
            KvMode::Write => PREFIX_COLUMN_PARTS,
            KvMode::Off | KvMode::WriteTail | KvMode::Read => COLUMN_PARTS,
        }
    }
    /// (frame, column part) tasks of one block region.
    pub fn frame_tasks(&self) -> usize {
        self.seq_frames() * self.column_parts()
    }
}

/// Part `p` of `parts` of `0 .. total` (units: columns, or head chunks for the qkv layer).
#[inline]
fn part_range(total: usize, parts: usize, p: usize) -> std::ops::Range<usize> {
    p * total / parts..(p + 1) * total / parts
}

/// Most rows of one GEMM call of any pass (a whole frame; fusion tiles are at most that).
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
    heads: usize,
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
    /// QK-norm then RoPE on head chunks `chunks` of `n_rows` qkv rows (pass rows `row0 ..`), in
    /// place; chunk c is q head c (c < H), k head c − H (c < 2H) or v head c − 2H. With `kv`,
    /// the k and v heads are also copied to the prefix's K/V cache rows.
    fn qk_norm_rope_part(
        qkv: &Disjoint<'_>,
        kv: Option<(&Disjoint<'_>, &Disjoint<'_>)>,
        row0: usize,
        n_rows: usize,
        chunks: std::ops::Range<usize>,
        g: &QkGeom<'_>,
    ) {
        let (d, dh, heads) = (g.width, g.head_dim, g.heads);
        for r in row0..row0 + n_rows {
            let tok = r % g.tokens;
            let angles = match g.kind {
                // The reference leaves the last 3 tokens (state, action, time) unrotated.
                BlockKind::Spatial => (tok < g.patch_tokens).then(|| g.spatial.row(tok % g.patches)),
                BlockKind::Temporal => Some(g.temporal.row(g.pos0 + (r / g.tokens) % g.frames)),
            };
            for c in chunks.clone() {
                // SAFETY: the calling task owns chunks `chunks` of rows row0 .. row0 + n_rows
                // (of qkv, and of the cache's k/v heads).
                let head = unsafe { qkv.part(r * 3 * d + c * dh, dh) };
                let (part, h) = (c / heads, c % heads);
                if part < 2 {
                    rms_norm_row(head, if part == 0 { g.q_norm } else { g.k_norm });
                    if let Some((cos, sin)) = angles {
                        rope::apply(head, cos, sin);
                    }
                }
                if let (Some((kc, vc)), true) = (kv, part > 0) {
                    let cache = if part == 1 { kc } else { vc };
                    unsafe { cache.part(r * d + h * dh, dh) }.copy_from_slice(head);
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
        h: normed,
        qkv,
        att,
        gated,
        k_cache,
        v_cache,
        k_tail,
        v_tail,
        b_max,
        ..
    } = ws;
    let slot = c.prefix_frames() * n_tok * d;
    let (k_cache, v_cache) = (
        &mut k_cache[unit * slot..(unit + 1) * slot],
        &mut v_cache[unit * slot..(unit + 1) * slot],
    );
    // Empty unless the workspace carries candidate tails (`validate` refuses a tail pass then).
    let tail_slot = if k_tail.is_empty() {
        0
    } else {
        *b_max * n_tok * d
    };
    let (k_tail, v_tail) = (
        &mut k_tail[unit * tail_slot..(unit + 1) * tail_slot],
        &mut v_tail[unit * tail_slot..(unit + 1) * tail_slot],
    );
    let geom = QkGeom {
        width: d,
        head_dim: c.head_dim,
        heads: c.n_heads,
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
    let write_kv =
        kind == BlockKind::Temporal && matches!(pass.kv, KvMode::Write | KvMode::WriteTail);

    let parts = pass.column_parts();

    // 1. RMSNorm₁ (once per frame) → qkv → QK-norm + RoPE, per (frame, part of the 3H heads).
    norm_frames(pool, normed, x, &blk.norm1, pass, n_tok);
    {
        let hs: &[f32] = normed;
        // The prefix writes the shared cache (pass row r at cache row r); a tail pass writes
        // the tail cache (sequence b's frame at row b).
        let (k_dst, v_dst) = if pass.kv == KvMode::WriteTail {
            (&mut *k_tail, &mut *v_tail)
        } else {
            (&mut *k_cache, &mut *v_cache)
        };
        let (qkv_d, kd, vd) = (
            Disjoint::new(qkv),
            Disjoint::new(k_dst),
            Disjoint::new(v_dst),
        );
        let kv = write_kv.then_some((&kd, &vd));
        pool.run(pass.frame_tasks(), &|t, _| {
            let (r0, p) = ((t / parts) * n_tok, t % parts);
            let chunks = part_range(3 * c.n_heads, parts, p);
            let cols = chunks.start * c.head_dim..chunks.end * c.head_dim;
            // SAFETY: worker w owns its scratch; task t owns columns `cols` of the frame's
            // rows r0 .. r0 + N of qkv (and their heads of the prefix K/V slot).
            let out = unsafe { qkv_d.mat(r0 * 3 * d + cols.start, n_tok, cols.len(), 3 * d) };
            let h = rows(&hs[r0 * d..], n_tok, d, d);
            linear_cols(out, h, &blk.qkv, cols, Accum::Replace);
            qk_norm_rope_part(&qkv_d, kv, r0, n_tok, chunks, &geom);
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
                cached: pass.cached,
                tail: pass.tail.then_some((&*k_tail, &*v_tail)),
            };
            attention::temporal(pool, att, qkv, cache, pass.batch, pass.frames, dims);
        }
    }

    // 3. x += att·W_outᵀ + b; x += FFN(RMSNorm₂(x)), one region per weight, per (frame, part
    //    of the output columns).
    // 3a. x += att·W_outᵀ + b.
    add_projection(pool, x, att, &blk.out, pass, n_tok);
    // 3b. gated = SwiGLU(RMSNorm₂(x)·W_fcᵀ + b): part p computes hidden units `cols` from their
    //     two halves (a in W_fc rows `cols`, the gated b in rows hidden + `cols`).
    norm_frames(pool, normed, x, &blk.norm2, pass, n_tok);
    {
        let hs: &[f32] = normed;
        let gd = Disjoint::new(gated);
        pool.run(pass.frame_tasks(), &|t, w| {
            let (r0, cols) = ((t / parts) * n_tok, part_range(hid, parts, t % parts));
            let n = cols.len();
            // SAFETY: worker w owns its scratch; task t owns hidden units `cols` of the frame's
            // rows of gated.
            let s = unsafe { scratch.get(w) };
            let h = rows(&hs[r0 * d..], n_tok, d, d);
            let ffn = &mut s.ffn[..n_tok * 2 * n];
            let gates = cols.start + hid..cols.end + hid;
            product_cols(
                rows_mut(ffn, n_tok, n, 2 * n),
                h,
                &blk.fc,
                cols.clone(),
                Accum::Replace,
            );
            product_cols(
                rows_mut(&mut ffn[n..], n_tok, n, 2 * n),
                h,
                &blk.fc,
                gates.clone(),
                Accum::Replace,
            );
            // The up-projection's bias is added inside SwiGLU, on data already in cache.
            let bias = blk.fc.b.as_deref().map(|b| (&b[cols.clone()], &b[gates]));
            for lr in 0..n_tok {
                let out = unsafe { gd.part((r0 + lr) * hid + cols.start, n) };
                swiglu_rows(out, &ffn[lr * 2 * n..(lr + 1) * 2 * n], 1, n, bias);
            }
        });
    }
    // 3c. x += gated·W_projᵀ + b.
    add_projection(pool, x, gated, &blk.proj, pass, n_tok);
}

/// normed = RMSNorm(x) for the pass's rows, one task per frame: once, not once per column part
/// of the GEMM region that reads it.
fn norm_frames(
    pool: &mut WorkerPool,
    normed: &mut [f32],
    x: &[f32],
    w: &[f32],
    pass: &Pass,
    n_tok: usize,
) {
    let d = w.len();
    let nd = Disjoint::new(&mut normed[..pass.rows(n_tok) * d]);
    pool.run(pass.seq_frames(), &|f, _| {
        let r0 = f * n_tok;
        // SAFETY: task f owns frame f's rows of normed.
        let out = unsafe { nd.part(r0 * d, n_tok * d) };
        rms_norm_rows(out, d, &x[r0 * d..], d, n_tok, w);
    });
}

/// Residual projection x += inp·Wᵀ + b over the pass's rows, per (frame, part of x's columns):
/// the out-projection (inp = attention, [rows][D]) and the FFN down-projection (inp = gated,
/// [rows][hidden]).
fn add_projection(
    pool: &mut WorkerPool,
    x: &mut [f32],
    inp: &[f32],
    lin: &Linear,
    pass: &Pass,
    n_tok: usize,
) {
    let (d, k, parts) = (lin.n_out, lin.n_in, pass.column_parts());
    let xd = Disjoint::new(x);
    pool.run(pass.frame_tasks(), &|t, _| {
        let (r0, cols) = ((t / parts) * n_tok, part_range(d, parts, t % parts));
        // SAFETY: task t owns columns `cols` of the frame's rows of x.
        let out = unsafe { xd.mat(r0 * d + cols.start, n_tok, cols.len(), d) };
        linear_cols(
            out,
            rows(&inp[r0 * k..], n_tok, k, k),
            lin,
            cols,
            Accum::Add,
        );
    });
}
