//! Linear-layer weights packed once at load into 16-column panels, and the product kernel that
//! streams them: every `x · Wᵀ` of the model (block GEMMs, embeddings, fusion, decoder, heads).
//!
//! faer's x86 kernel packs the weight operand on every call; with one frame's 123 rows per call
//! at cpu-small that repacking was 6–7 % of a batch-1 decision. Packed here once, a panel
//! (16 outputs × depth, 12 KB at depth 192) is read linearly from memory on a call's first rows
//! and from L1 for the rest, and the kernel runs on it with no copy: a 6 × 16 tile on AVX2 (12
//! accumulators, two weight registers, one broadcast: the 16 AVX2 registers), 12 × 32 (two
//! panels) on AVX-512 (24 of its 32 registers accumulate). An AVX2-only kernel on an AVX-512
//! machine was measured 1.48× slower than faer, which dispatches to AVX-512 there, hence both.
//!
//! Every output element is one fused multiply-add chain over the depth, in depth order, from 0,
//! then stored (or added to the destination). That depends on nothing but the element's row and
//! column, so results do not change with the rows or columns sharing a call, the column split
//! between tasks, or the thread count; the portable path (`f32::mul_add`, the same fused
//! rounding) gives the same bits as the AVX2 and AVX-512 ones. faer's blocked kernel computes
//! the same chain where its depth block covers the depth (measured: all cpu-small block GEMMs on an AVX-512
//! machine, whose 512-deep block kept their bits in the switch); its small-matrix kernels (the
//! one-row heads) sum in another order. `tests` pins the chain and the agreement with faer.

use std::ops::Range;

use faer::{Accum, MatMut, MatRef};

use super::simd::{self, Level};

/// Output columns per panel: two AVX2 registers.
pub const PANEL: usize = 16;

/// Rows per full tile.
const TILE_ROWS: usize = 6;

/// A linear layer's weight W `[n_out][n_in]` as panels `[⌈n_out / 16⌉][n_in][16]`: panel q holds
/// outputs 16q .. 16q + 16 (zero-padded past `n_out`), depth-major, so depth p of a panel is 16
/// contiguous floats.
#[derive(Debug, Clone, Default)]
pub struct Panels {
    data: Vec<f32>,
    n_out: usize,
    n_in: usize,
}

impl Panels {
    /// Packs `w` (`[n_out][n_in]` row-major, the reference's layout). A `w` of another length
    /// (a tensor already refused as mis-shaped: the load fails with that error) gives no panels.
    pub fn pack(w: &[f32], n_out: usize, n_in: usize) -> Self {
        if w.len() != n_out * n_in {
            return Self::default();
        }
        let mut data = vec![0.0f32; n_out.div_ceil(PANEL) * n_in * PANEL];
        for (j, row) in w.chunks_exact(n_in.max(1)).enumerate().take(n_out) {
            let base = (j / PANEL) * n_in * PANEL + j % PANEL;
            for (p, &v) in row.iter().enumerate() {
                data[base + p * PANEL] = v;
            }
        }
        Self { data, n_out, n_in }
    }

    /// W[j][p], for checks.
    pub fn get(&self, j: usize, p: usize) -> f32 {
        self.data[(j / PANEL) * self.n_in * PANEL + p * PANEL + j % PANEL]
    }

    /// Depth p of panel q onwards.
    #[inline]
    fn at(&self, q: usize, p: usize) -> &[f32] {
        &self.data[(q * self.n_in + p) * PANEL..]
    }
}

/// out (=|+=) inp · W[cols, depth .. depth + inp.ncols()]ᵀ: output columns `cols` of the layer
/// over a depth range of its inputs (the fusion projection reads its two input halves from two
/// buffers). `out` is `inp.nrows() × cols.len()`. Shapes are proven by the callers from the
/// configuration; a mismatch is a bug here and panics.
pub fn product(
    out: MatMut<'_, f32>,
    inp: MatRef<'_, f32>,
    w: &Panels,
    cols: Range<usize>,
    depth: usize,
    accum: Accum,
) {
    let (m, k) = (inp.nrows(), inp.ncols());
    assert!(
        out.nrows() == m && out.ncols() == cols.len() && cols.end <= w.n_out && depth + k <= w.n_in,
        "panel product {m}x{k} -> {}x{} of a {}x{} layer (cols {cols:?}, depth {depth})",
        out.nrows(),
        out.ncols(),
        w.n_out,
        w.n_in
    );
    if m == 0 || cols.is_empty() {
        return;
    }
    let add = accum == Accum::Add;
    #[cfg(target_arch = "x86_64")]
    if inp.col_stride() == 1 && out.col_stride() == 1 {
        // SAFETY: the CPU has the features of the level (`level`); the views' rows are
        // contiguous (checked), and the bounds above keep every access inside `inp`, `out`
        // and the panels.
        match simd::level() {
            Level::Avx512 => return unsafe { x86::product_avx512(out, inp, w, cols, depth, add) },
            Level::Avx2 => return unsafe { x86::product(out, inp, w, cols, depth, add) },
            Level::Portable => {}
        }
    }
    portable(out, inp, w, cols, depth, add);
}

fn portable(
    mut out: MatMut<'_, f32>,
    inp: MatRef<'_, f32>,
    w: &Panels,
    cols: Range<usize>,
    depth: usize,
    add: bool,
) {
    for r in 0..inp.nrows() {
        for (c, j) in cols.clone().enumerate() {
            let panel = w.at(j / PANEL, depth);
            let mut acc = 0.0f32;
            for p in 0..inp.ncols() {
                acc = inp[(r, p)].mul_add(panel[p * PANEL + j % PANEL], acc);
            }
            out[(r, c)] = if add { out[(r, c)] + acc } else { acc };
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;
    use std::ops::Range;

    use faer::{MatMut, MatRef};

    use super::{Panels, PANEL, TILE_ROWS};

    /// Where one tile reads and writes.
    #[derive(Clone, Copy)]
    struct Tile {
        a: *const f32,
        lda: isize,
        b: *const f32,
        depth: usize,
        c: *mut f32,
        ldc: isize,
        /// First panel column stored, and how many (a column range need not start or end on a
        /// panel boundary).
        lo: usize,
        cnt: usize,
        add: bool,
    }

    /// One call's operands, from which each panel column block's first tile is set up.
    struct Call {
        a: *const f32,
        lda: isize,
        c: *mut f32,
        ldc: isize,
        /// Output column of `c`'s first column, and the depth of `a`'s first column.
        col0: usize,
        depth0: usize,
        depth: usize,
        add: bool,
    }

    impl Call {
        fn new(
            out: MatMut<'_, f32>,
            inp: MatRef<'_, f32>,
            col0: usize,
            depth0: usize,
            add: bool,
        ) -> Self {
            Self {
                a: inp.as_ptr(),
                lda: inp.row_stride(),
                c: out.as_ptr_mut(),
                ldc: out.row_stride(),
                col0,
                depth0,
                depth: inp.ncols(),
                add,
            }
        }

        /// The tile at the call's first rows for output columns `j .. j + cnt`, inside panel
        /// `j / 16` (or, from a panel boundary, the panels that follow it).
        ///
        /// # Safety
        /// `j - col0` is a column of `out`.
        unsafe fn tile(&self, w: &Panels, j: usize, cnt: usize) -> Tile {
            let q = j / PANEL;
            Tile {
                a: self.a,
                lda: self.lda,
                b: w.at(q, self.depth0).as_ptr(),
                depth: self.depth,
                c: unsafe { self.c.add(j - self.col0) },
                ldc: self.ldc,
                lo: j - q * PANEL,
                cnt,
                add: self.add,
            }
        }
    }

    /// Stores (or adds) the tile's columns of one row's panel, `lane`, at `row`.
    ///
    /// # Safety
    /// `row .. row + t.cnt` is inside the output.
    #[inline]
    unsafe fn store_part(lane: &[f32; PANEL], t: &Tile, row: *mut f32) {
        for (cc, v) in lane[t.lo..t.lo + t.cnt].iter().enumerate() {
            let dst = unsafe { &mut *row.add(cc) };
            *dst = if t.add { *dst + v } else { *v };
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn product(
        out: MatMut<'_, f32>,
        inp: MatRef<'_, f32>,
        w: &Panels,
        cols: Range<usize>,
        depth: usize,
        add: bool,
    ) {
        let m = inp.nrows();
        let (lda, ldc) = (inp.row_stride(), out.row_stride());
        let call = Call::new(out, inp, cols.start, depth, add);
        // Panel-major: a panel stays in L1 while every row block of the call runs on it.
        let mut j = cols.start;
        while j < cols.end {
            let lo = j % PANEL;
            let cnt = (PANEL - lo).min(cols.end - j);
            let mut t = unsafe { call.tile(w, j, cnt) };
            let mut i = 0;
            while i + TILE_ROWS <= m {
                unsafe { tile::<TILE_ROWS>(t) };
                t.a = unsafe { t.a.offset(TILE_ROWS as isize * lda) };
                t.c = unsafe { t.c.offset(TILE_ROWS as isize * ldc) };
                i += TILE_ROWS;
            }
            unsafe {
                match m - i {
                    0 => {}
                    1 => tile::<1>(t),
                    2 => tile::<2>(t),
                    3 => tile::<3>(t),
                    4 => tile::<4>(t),
                    _ => tile::<5>(t),
                }
            }
            j += cnt;
        }
    }

    /// R rows × one panel: acc[r] = Σ_p a[r][p] · b[p] as one FMA chain per element.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tile<const R: usize>(t: Tile) {
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        for p in 0..t.depth {
            let (b0, b1) = unsafe {
                (
                    _mm256_loadu_ps(t.b.add(p * PANEL)),
                    _mm256_loadu_ps(t.b.add(p * PANEL + 8)),
                )
            };
            for (r, acc) in acc.iter_mut().enumerate() {
                let x =
                    unsafe { _mm256_broadcast_ss(&*t.a.offset(r as isize * t.lda + p as isize)) };
                acc[0] = _mm256_fmadd_ps(x, b0, acc[0]);
                acc[1] = _mm256_fmadd_ps(x, b1, acc[1]);
            }
        }
        for (r, acc) in acc.iter().enumerate() {
            let row = unsafe { t.c.offset(r as isize * t.ldc) };
            if t.lo == 0 && t.cnt == PANEL {
                let (mut v0, mut v1) = (acc[0], acc[1]);
                if t.add {
                    unsafe {
                        v0 = _mm256_add_ps(_mm256_loadu_ps(row), v0);
                        v1 = _mm256_add_ps(_mm256_loadu_ps(row.add(8)), v1);
                    }
                }
                unsafe {
                    _mm256_storeu_ps(row, v0);
                    _mm256_storeu_ps(row.add(8), v1);
                }
            } else {
                let mut lane = [0.0f32; PANEL];
                unsafe {
                    _mm256_storeu_ps(lane.as_mut_ptr(), acc[0]);
                    _mm256_storeu_ps(lane.as_mut_ptr().add(8), acc[1]);
                    store_part(&lane, &t, row);
                }
            }
        }
    }

    /// Rows per full AVX-512 tile: 12 rows × two panels is 24 accumulators, two weight
    /// registers and one broadcast of the 32 registers.
    const TILE_ROWS_512: usize = 12;

    /// The AVX-512 product: tiles of up to 12 rows × two panels (32 columns, one register per
    /// panel), a single panel where the range has an odd one or starts or ends inside one.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn product_avx512(
        out: MatMut<'_, f32>,
        inp: MatRef<'_, f32>,
        w: &Panels,
        cols: Range<usize>,
        depth: usize,
        add: bool,
    ) {
        let m = inp.nrows();
        let (lda, ldc) = (inp.row_stride(), out.row_stride());
        let call = Call::new(out, inp, cols.start, depth, add);
        let mut j = cols.start;
        while j < cols.end {
            let lo = j % PANEL;
            let pair = lo == 0 && j + 2 * PANEL <= cols.end;
            let cnt = if pair {
                2 * PANEL
            } else {
                (PANEL - lo).min(cols.end - j)
            };
            let mut t = unsafe { call.tile(w, j, cnt) };
            // The second panel of a pair starts n_in × 16 floats after the first.
            let next = (w.n_in * PANEL) as isize;
            let mut i = 0;
            while i + TILE_ROWS_512 <= m {
                unsafe {
                    if pair {
                        tile512::<TILE_ROWS_512, 2>(t, next)
                    } else {
                        tile512::<TILE_ROWS_512, 1>(t, next)
                    }
                };
                t.a = unsafe { t.a.offset(TILE_ROWS_512 as isize * lda) };
                t.c = unsafe { t.c.offset(TILE_ROWS_512 as isize * ldc) };
                i += TILE_ROWS_512;
            }
            macro_rules! rest {
                ($np:literal) => {
                    unsafe {
                        match m - i {
                            0 => {}
                            1 => tile512::<1, $np>(t, next),
                            2 => tile512::<2, $np>(t, next),
                            3 => tile512::<3, $np>(t, next),
                            4 => tile512::<4, $np>(t, next),
                            5 => tile512::<5, $np>(t, next),
                            6 => tile512::<6, $np>(t, next),
                            7 => tile512::<7, $np>(t, next),
                            8 => tile512::<8, $np>(t, next),
                            9 => tile512::<9, $np>(t, next),
                            10 => tile512::<10, $np>(t, next),
                            _ => tile512::<11, $np>(t, next),
                        }
                    }
                };
            }
            if pair {
                rest!(2)
            } else {
                rest!(1)
            }
            j += cnt;
        }
    }

    /// R rows × NP panels (`next` floats apart): the same FMA chain per element as [`tile`].
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn tile512<const R: usize, const NP: usize>(t: Tile, next: isize) {
        let mut acc = [[_mm512_setzero_ps(); NP]; R];
        for p in 0..t.depth {
            let mut b = [_mm512_setzero_ps(); NP];
            for (n, b) in b.iter_mut().enumerate() {
                *b = unsafe {
                    _mm512_loadu_ps(t.b.offset(n as isize * next + (p * PANEL) as isize))
                };
            }
            for (r, acc) in acc.iter_mut().enumerate() {
                let x = unsafe { _mm512_set1_ps(*t.a.offset(r as isize * t.lda + p as isize)) };
                for (acc, b) in acc.iter_mut().zip(b) {
                    *acc = _mm512_fmadd_ps(x, b, *acc);
                }
            }
        }
        for (r, acc) in acc.iter().enumerate() {
            let row = unsafe { t.c.offset(r as isize * t.ldc) };
            if t.lo == 0 && t.cnt == NP * PANEL {
                for (n, &v) in acc.iter().enumerate() {
                    let dst = unsafe { row.add(n * PANEL) };
                    let v = if t.add {
                        unsafe { _mm512_add_ps(_mm512_loadu_ps(dst), v) }
                    } else {
                        v
                    };
                    unsafe { _mm512_storeu_ps(dst, v) };
                }
            } else {
                let mut lane = [0.0f32; PANEL];
                unsafe {
                    _mm512_storeu_ps(lane.as_mut_ptr(), acc[0]);
                    store_part(&lane, &t, row);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gemm::{matmul, rows, rows_mut};
    use faer::Par;

    fn values(n: usize, seed: usize) -> Vec<f32> {
        (0..n)
            .map(|i| ((((i + seed) * 7919) % 1013) as f32 - 506.0) * 1.37e-3)
            .collect()
    }

    /// The chain every element must be: fused multiply-adds in depth order from 0.
    fn chain(inp: &[f32], k: usize, w: &[f32], n_in: usize, r: usize, j: usize, d0: usize) -> f32 {
        (0..k).fold(0.0f32, |acc, p| {
            inp[r * k + p].mul_add(w[j * n_in + d0 + p], acc)
        })
    }

    // Edge rows (1–5 past a full tile), outputs not a multiple of 16, column ranges starting
    // and ending inside panels, a depth offset, both modes, on every path this CPU has.
    #[test]
    fn every_element_is_its_fused_chain_on_both_paths() {
        let (n_out, n_in) = (37, 29);
        let w = values(n_out * n_in, 3);
        let panels = Panels::pack(&w, n_out, n_in);
        for m in [1usize, 5, 6, 7, 13, 24] {
            for (cols, d0, k) in [
                (0..37, 0, 29),
                (3..21, 0, 29),
                (17..18, 4, 20),
                (16..32, 9, 20),
            ] {
                let inp = values(m * k, m);
                for level in [Level::Portable, Level::Avx2, Level::Avx512] {
                    if level > simd::detected() {
                        continue;
                    }
                    simd::cap_level(level);
                    for add in [false, true] {
                        let n = cols.len();
                        let base = values(m * (n + 5), 11);
                        let mut out = base.clone();
                        product(
                            rows_mut(&mut out, m, n, n + 5),
                            rows(&inp, m, k, k),
                            &panels,
                            cols.clone(),
                            d0,
                            if add { Accum::Add } else { Accum::Replace },
                        );
                        for r in 0..m {
                            for c in 0..n + 5 {
                                let got = out[r * (n + 5) + c];
                                let want = if c >= n {
                                    base[r * (n + 5) + c]
                                } else {
                                    let v = chain(&inp, k, &w, n_in, r, cols.start + c, d0);
                                    if add {
                                        base[r * (n + 5) + c] + v
                                    } else {
                                        v
                                    }
                                };
                                assert_eq!(
                                    got.to_bits(),
                                    want.to_bits(),
                                    "{level:?} m {m} cols {cols:?} depth {d0} add {add} at ({r}, {c})"
                                );
                            }
                        }
                    }
                    simd::cap_level(Level::Avx512);
                }
            }
        }
    }

    // On the model's layer shapes the panel product is faer's product up to f32 rounding: within
    // the classic bound k·ε·Σ|a·w| per element. (Where faer's depth block covers the whole depth,
    // as its 512-deep block did on the AVX-512 machine this was measured on, the two are the same
    // chain and equal to the bit; the block size follows the cache, so only the bound is
    // asserted.)
    #[test]
    fn the_model_shapes_agree_with_faer_to_rounding() {
        for &(m, k, n) in &[
            (123usize, 192usize, 576usize),
            (123, 192, 1024),
            (123, 512, 192),
            (60, 256, 192),
            (1, 192, 7),
        ] {
            let w = values(n * k, 1);
            let inp = values(m * k, 2);
            let mut ours = vec![0.0f32; m * n];
            product(
                rows_mut(&mut ours, m, n, n),
                rows(&inp, m, k, k),
                &Panels::pack(&w, n, k),
                0..n,
                0,
                Accum::Replace,
            );
            let mut theirs = vec![0.0f32; m * n];
            matmul(
                rows_mut(&mut theirs, m, n, n),
                Accum::Replace,
                rows(&inp, m, k, k),
                rows(&w, n, k, k).transpose(),
                Par::Seq,
            );
            for r in 0..m {
                for j in 0..n {
                    let magnitude: f64 = (0..k)
                        .map(|p| (inp[r * k + p] as f64 * w[j * k + p] as f64).abs())
                        .sum();
                    let bound = k as f64 * f32::EPSILON as f64 * magnitude;
                    let diff = (ours[r * n + j] as f64 - theirs[r * n + j] as f64).abs();
                    assert!(
                        diff <= bound,
                        "{m}x{k}x{n} at ({r}, {j}): {diff:e} > {bound:e}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_mis_shaped_weight_packs_to_nothing_and_packing_keeps_every_element() {
        assert!(Panels::pack(&[1.0; 5], 2, 3).data.is_empty());
        let w = values(37 * 29, 0);
        let p = Panels::pack(&w, 37, 29);
        for j in 0..37 {
            for q in 0..29 {
                assert_eq!(p.get(j, q), w[j * 29 + q]);
            }
        }
    }
}
