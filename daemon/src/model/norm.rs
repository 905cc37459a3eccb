//! Element-wise and row-wise ops: RMSNorm, GELU(tanh), SiLU gating, softmax.

/// torch `nn.RMSNorm` epsilon used everywhere in the reference.
pub const RMS_EPS: f32 = 1e-6;

/// y = x / sqrt(mean(x²) + eps) ⊙ w, for one row (`x.len() == w.len()`), in place.
#[inline]
pub fn rms_norm_inplace(x: &mut [f32], w: &[f32]) {
    let mean_sq = x.iter().map(|v| v * v).sum::<f32>() / x.len() as f32;
    let inv = 1.0 / (mean_sq + RMS_EPS).sqrt();
    for (v, g) in x.iter_mut().zip(w) {
        *v = *v * inv * g;
    }
}

/// RMSNorm of `n_rows` rows of width `w.len()`: out[r] = norm(inp[r]) (row strides given).
pub fn rms_norm_rows(out: &mut [f32], out_stride: usize, inp: &[f32], in_stride: usize, n_rows: usize, w: &[f32]) {
    let d = w.len();
    for r in 0..n_rows {
        let src = &inp[r * in_stride..r * in_stride + d];
        let dst = &mut out[r * out_stride..r * out_stride + d];
        dst.copy_from_slice(src);
        rms_norm_inplace(dst, w);
    }
}

/// GELU, tanh approximation (torch `approximate='tanh'`).
#[inline]
pub fn gelu_tanh(x: f32) -> f32 {
    const C: f32 = 0.797_884_6; // sqrt(2/pi)
    0.5 * x * (1.0 + (C * (x + 0.044_715 * x * x * x)).tanh())
}

/// SiLU(x) = x·σ(x).
#[inline]
pub fn silu(x: f32) -> f32 {
    x / (1.0 + (-x).exp())
}

/// SwiGLU gate of the reference FFN: out[r][j] = a[j] · SiLU(b[j]) where the row of `inp` is
/// [a (hidden) | b (hidden)] — the **second** half is the gated one.
pub fn swiglu_rows(out: &mut [f32], inp: &[f32], n_rows: usize, hidden: usize) {
    for r in 0..n_rows {
        let g = &inp[r * 2 * hidden..(r + 1) * 2 * hidden];
        let (a, b) = g.split_at(hidden);
        let dst = &mut out[r * hidden..(r + 1) * hidden];
        for j in 0..hidden {
            dst[j] = a[j] * silu(b[j]);
        }
    }
}

/// In-place softmax of one row.
#[inline]
pub fn softmax_inplace(x: &mut [f32]) {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f32;
    for v in x.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    let inv = 1.0 / sum;
    for v in x.iter_mut() {
        *v *= inv;
    }
}
