//! The model's matrix products: [`linear`] and its column-block forms for every layer (weights
//! packed once into panels, [`super::panel`]), and [`matmul`] (faer) for products of two
//! activations (attention scores and their values).
//!
//! Buffers are row-major `&[f32]` owned by the workspace; [`rows`]/[`rows_mut`] view a block of
//! them (with a row stride, so a column slice of a wider buffer is a view, not a copy).
//! Shapes are proven by the callers from the configuration, so a mismatch here is a bug in
//! this module tree, and faer's own shape assertions stand as the invariant check.

use faer::linalg::matmul::matmul as faer_matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::panel;
use super::simd::multiversion;
use super::weights::Linear;

/// View `nrows × ncols` starting at `data[0]`, row `r` at `data[r·stride..]`.
#[inline]
pub fn rows(data: &[f32], nrows: usize, ncols: usize, stride: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice_with_stride(
        &data[..span(nrows, ncols, stride)],
        nrows,
        ncols,
        stride,
    )
}

/// Mutable counterpart of [`rows`].
///
/// Built as the transpose of a column-major view on purpose: faer 0.24.4's
/// `MatMut::from_row_major_slice_with_stride_mut` swaps the strides (it returns the column-major
/// view), which writes products transposed and past the slice; the test below pins this.
#[inline]
pub fn rows_mut(data: &mut [f32], nrows: usize, ncols: usize, stride: usize) -> MatMut<'_, f32> {
    let len = span(nrows, ncols, stride);
    MatMut::from_column_major_slice_with_stride_mut(&mut data[..len], ncols, nrows, stride)
        .transpose_mut()
}

#[inline]
fn span(nrows: usize, ncols: usize, stride: usize) -> usize {
    if nrows == 0 {
        0
    } else {
        (nrows - 1) * stride + ncols
    }
}

/// dst (=|+=) lhs · rhs. With `Par::Seq` faer's f32 kernels allocate nothing on an x86-64 with
/// AVX2+FMA or AVX-512 (tested in `tests/model_alloc.rs`; elsewhere see [`GemmCpu`]), which the
/// zero-allocation workspace relies on.
#[inline]
pub fn matmul(
    dst: MatMut<'_, f32>,
    accum: Accum,
    lhs: MatRef<'_, f32>,
    rhs: MatRef<'_, f32>,
    par: Par,
) {
    faer_matmul(dst, accum, lhs, rhs, 1.0f32, par);
}

/// Sets up the calling thread's GEMM state: faer's x86 kernels keep their packing buffers in a
/// thread-local, allocated (about twice the L3 size, reserved, not touched) by the thread's
/// first product above the tiny-matrix threshold. Every pool thread calls this once when it
/// starts, so a pool spawned after the warm-up (the daemon respawns it on its compute thread)
/// does not allocate in its first real decision, whichever tasks its threads happen to claim.
pub fn prepare_thread() {
    const N: usize = 128; // large enough that faer packs (its tiny-matrix kernels do not)
    let a = vec![1.0f32; N * N];
    let mut c = vec![0.0f32; N * N];
    matmul(
        rows_mut(&mut c, N, N, N),
        Accum::Replace,
        rows(&a, N, N, N),
        rows(&a, N, N, N).transpose(),
        Par::Seq,
    );
    std::hint::black_box(&c);
}

/// The CPU features faer's matrix-product dispatch reads (faer 0.24 `linalg::matmul`): on
/// x86-64 with `avx512f`, or `avx2` and `fma`, it runs private-gemm-x86's kernels, whose
/// packing memory is per thread ([`prepare_thread`]); otherwise, and on every other target, it
/// falls back to the `gemm` crate, which allocates on every call (gemm-common's `did_pack_lhs`
/// vector and packing buffer) and rounds differently (no FMA, cache-dependent blocking).
/// Taken as data so that a CPU without them can be checked on any machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GemmCpu {
    /// The build targets x86-64 (the only target with faer's allocation-free kernels).
    pub x86_64: bool,
    pub avx512f: bool,
    pub avx2: bool,
    pub fma: bool,
}

impl GemmCpu {
    /// This process's target and CPU, by the same checks faer makes.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            Self {
                x86_64: true,
                avx512f: std::is_x86_feature_detected!("avx512f"),
                avx2: std::is_x86_feature_detected!("avx2"),
                fma: std::is_x86_feature_detected!("fma"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            Self {
                x86_64: false,
                avx512f: false,
                avx2: false,
                fma: false,
            }
        }
    }

    /// `Ok` when faer runs its allocation-free kernels here, else what is missing.
    pub fn check(self) -> Result<(), AllocatingGemm> {
        if !self.x86_64 {
            return Err(AllocatingGemm::NotX86 {
                arch: std::env::consts::ARCH,
            });
        }
        if self.avx512f || (self.avx2 && self.fma) {
            return Ok(());
        }
        let missing = match (self.avx2, self.fma) {
            (false, false) => "avx2 and fma",
            (false, true) => "avx2",
            _ => "fma",
        };
        Err(AllocatingGemm::MissingFeatures { missing })
    }
}

/// Why faer's matrix products would go through the allocating `gemm` crate (see [`GemmCpu`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AllocatingGemm {
    #[error("this x86-64 CPU lacks {missing} (faer's allocation-free kernels need avx512f, or avx2 and fma)")]
    MissingFeatures { missing: &'static str },
    #[error("this build targets {arch}: faer's allocation-free kernels exist for x86-64 only")]
    NotX86 { arch: &'static str },
}

/// out[r] (=|+=) inp[r] · Wᵀ (+ b) for `n_rows` rows; `out_stride`/`in_stride` are row strides.
/// The bias is added in both modes, so `Accum::Add` folds a residual connection into the product.
pub fn linear(
    out: &mut [f32],
    out_stride: usize,
    inp: &[f32],
    in_stride: usize,
    n_rows: usize,
    lin: &Linear,
    accum: Accum,
) {
    if n_rows == 0 {
        return;
    }
    linear_cols(
        rows_mut(out, n_rows, lin.n_out, out_stride),
        rows(inp, n_rows, lin.n_in, in_stride),
        lin,
        0..lin.n_out,
        accum,
    );
}

/// Output columns `cols` of `lin` for the rows of `inp`: out (=|+=) inp · W[cols]ᵀ (+ b[cols]),
/// `out` a strided `inp.nrows() × cols.len()` view (a column block of a wider buffer). Each
/// element is the same chain whatever else shares the call ([`panel`](super::panel)), so
/// splitting a layer's columns or rows between tasks changes no bit.
pub fn linear_cols(
    out: MatMut<'_, f32>,
    inp: MatRef<'_, f32>,
    lin: &Linear,
    cols: std::ops::Range<usize>,
    accum: Accum,
) {
    if inp.nrows() == 0 || cols.is_empty() {
        return;
    }
    let mut out = out;
    product_cols(out.as_mut(), inp, lin, cols.clone(), accum);
    if let Some(b) = &lin.b {
        add_bias_rows(out, &b[cols]);
    }
}

/// [`linear_cols`] without the bias, for a consumer that adds `b[cols]` in its own pass over
/// the output while it is in cache (SwiGLU): the same two roundings in the same order,
/// so the fusion changes no bit.
pub fn product_cols(
    out: MatMut<'_, f32>,
    inp: MatRef<'_, f32>,
    lin: &Linear,
    cols: std::ops::Range<usize>,
    accum: Accum,
) {
    panel::product(out, inp, &lin.w, cols, 0, accum);
}

multiversion! {
    /// out[r] += bias for every row of a strided view (a pass over the product while it is still
    /// in cache; the panel kernel keeps one epilogue). Rows are contiguous column blocks of a
    /// row-major buffer, so each is added as a slice (vectorised) rather than element by element
    /// through the view.
    fn add_bias_rows(out: MatMut<'_, f32>, bias: &[f32]) {
        let mut out = out;
        for r in 0..out.nrows() {
            match out.as_mut().row_mut(r).try_as_row_major_mut() {
                Some(row) => add_bias(row.as_slice_mut(), bias),
                None => {
                    for (j, b) in bias.iter().enumerate() {
                        out[(r, j)] += b;
                    }
                }
            }
        }
    }
}

#[inline(always)]
fn add_bias(row: &mut [f32], bias: &[f32]) {
    for (y, b) in row.iter_mut().zip(bias) {
        *y += b;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::panel::Panels;

    fn naive(
        m: usize,
        n: usize,
        k: usize,
        a: &[f32],
        a_rs: usize,
        b: &[f32],
        b_rs: usize,
    ) -> Vec<f32> {
        let mut out = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                out[i * n + j] = (0..k).map(|p| a[i * a_rs + p] * b[j * b_rs + p]).sum();
            }
        }
        out
    }

    // dst rows of a wider buffer, lhs/rhs column slices of wider buffers: the shapes the
    // attention and projection calls use; a canary after the destination catches overruns.
    #[test]
    fn strided_products_match_naive_and_stay_in_bounds() {
        for &(m, n, k, a_rs, b_rs, d_rs) in &[
            (2, 2, 2, 2, 2, 2),
            (8, 8, 16, 16, 16, 8),
            (8, 8, 16, 32, 32, 8),
            (123, 123, 16, 16, 16, 123),
            (123, 123, 16, 192, 192, 123),
            (123, 16, 123, 123, 123, 64),
            (60, 64, 256, 256, 256, 64),
            (1, 64, 512, 512, 512, 123 * 64),
            (3, 64, 512, 512, 512, 123 * 64),
            (1353, 192, 64, 64, 64, 192),
        ] {
            let a: Vec<f32> = (0..m * a_rs).map(|i| ((i * 7 % 13) as f32) - 6.0).collect();
            let b: Vec<f32> = (0..n * b_rs).map(|i| ((i * 5 % 11) as f32) - 5.0).collect();
            let len = (m - 1) * d_rs + n;
            let mut dst = vec![f32::NAN; len + 64];
            matmul(
                rows_mut(&mut dst, m, n, d_rs),
                Accum::Replace,
                rows(&a, m, k, a_rs),
                rows(&b, n, k, b_rs).transpose(),
                Par::Seq,
            );
            let want = naive(m, n, k, &a, a_rs, &b, b_rs);
            for i in 0..m {
                for j in 0..n {
                    assert_eq!(
                        dst[i * d_rs + j],
                        want[i * n + j],
                        "shape {m}x{n}x{k} at {i},{j}"
                    );
                }
            }
            assert!(
                dst[len..].iter().all(|v| v.is_nan()),
                "overrun for {m}x{n}x{k}"
            );
        }
    }

    fn layer(n_out: usize, n_in: usize) -> Linear {
        let w: Vec<f32> = (0..n_out * n_in)
            .map(|i| ((i * 31 % 17) as f32 - 8.0) * 0.25)
            .collect();
        Linear {
            w: Panels::pack(&w, n_out, n_in),
            b: Some((0..n_out).map(|j| j as f32 * 0.5 - 3.0).collect()),
            n_out,
            n_in,
        }
    }

    // A column block of a wider row-major buffer (the block regions' views) and a
    // column-major view (rows not contiguous: the element-wise fallback) both get
    // inp · W[cols]ᵀ + b[cols], bit for bit the columns of the whole layer, and nothing outside.
    #[test]
    fn column_blocks_with_bias_match_the_whole_layer() {
        let (m, k, n_out) = (5, 12, 9);
        let lin = layer(n_out, k);
        let inp: Vec<f32> = (0..m * k).map(|i| ((i * 13 % 7) as f32) - 3.0).collect();
        let mut whole = vec![0.0; m * n_out];
        linear(&mut whole, n_out, &inp, k, m, &lin, Accum::Replace);
        for r in 0..m {
            for j in 0..n_out {
                let dot: f32 = (0..k).map(|p| inp[r * k + p] * lin.w.get(j, p)).sum();
                assert_eq!(whole[r * n_out + j], dot + lin.b.as_ref().unwrap()[j]);
            }
        }
        let cols = 2..7;
        let mut wide = vec![f32::NAN; m * n_out];
        linear_cols(
            rows_mut(&mut wide[cols.start..], m, cols.len(), n_out),
            rows(&inp, m, k, k),
            &lin,
            cols.clone(),
            Accum::Replace,
        );
        let mut col_major = vec![0.0; m * cols.len()];
        linear_cols(
            MatMut::from_column_major_slice_mut(&mut col_major, m, cols.len()),
            rows(&inp, m, k, k),
            &lin,
            cols.clone(),
            Accum::Replace,
        );
        for r in 0..m {
            for j in 0..n_out {
                let got = wide[r * n_out + j];
                if cols.contains(&j) {
                    assert_eq!(got.to_bits(), whole[r * n_out + j].to_bits(), "({r}, {j})");
                    let cm = col_major[(j - cols.start) * m + r];
                    assert_eq!(cm.to_bits(), whole[r * n_out + j].to_bits(), "({r}, {j})");
                } else {
                    assert!(got.is_nan(), "({r}, {j}) written outside the block");
                }
            }
        }
    }

    // The block regions split a layer's output columns between tasks and give each call one
    // frame's rows; both are bit-identical to the whole layer only because the panel kernel's
    // result for an element does not depend on the other rows or columns of its call. Pinned here on the
    // model's shapes (qkv, FFN up and down, the reach model's widths) with inexact data, so a
    // change to the kernel's tiling that breaks it fails this rather than the decision tests.
    #[test]
    fn rows_and_columns_sharing_a_call_change_no_bit() {
        for &(k, n) in &[(192, 576), (192, 1024), (512, 192), (96, 288), (256, 96)] {
            let w: Vec<f32> = (0..n * k)
                .map(|i| (((i * 7919) % 1013) as f32 - 506.0) * 1.37e-3)
                .collect();
            let lin = Linear {
                w: Panels::pack(&w, n, k),
                b: Some((0..n).map(|j| (j as f32 * 0.37).sin()).collect()),
                n_out: n,
                n_in: k,
            };
            let frames = 3;
            let m = 123 * frames;
            let inp: Vec<f32> = (0..m * k)
                .map(|i| (((i * 104_729) % 997) as f32 - 498.0) * 1.13e-3)
                .collect();
            let mut whole = vec![0.0f32; m * n];
            linear(&mut whole, n, &inp, k, m, &lin, Accum::Replace);
            let mut split = vec![0.0f32; m * n];
            for f in 0..frames {
                let r0 = f * 123;
                for cols in [0..n / 2, n / 2..n] {
                    linear_cols(
                        rows_mut(&mut split[r0 * n + cols.start..], 123, cols.len(), n),
                        rows(&inp[r0 * k..], 123, k, k),
                        &lin,
                        cols,
                        Accum::Replace,
                    );
                }
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&split), bits(&whole), "k {k}, n {n}");
        }
    }
}
