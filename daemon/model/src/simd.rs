//! Runtime CPU dispatch for the element-wise kernels (one binary, fast on any x86-64).
//!
//! [`multiversion!`] compiles one kernel body three times: for the baseline target (SSE2 on
//! x86-64, the portable path), with AVX2 + FMA, and with AVX-512 (F + VL) enabled, and picks the
//! widest the CPU has at run time. All are the same Rust source, and Rust never reassociates or
//! contracts f32 arithmetic (no fast-math, no implicit FMA), so the paths are bit-identical:
//! element-wise loops only get wider registers, and reductions are written with [`LANES`]
//! explicit accumulators, which every path keeps in the same order. `tests` checks the equality
//! on every kernel, so these kernels give the same bits on machines of any width. A decision's
//! bits depend on two more things: the matrix products (the layers' [`panel`](crate::panel)
//! kernel is one FMA chain per element on every path; faer's, for attention, see
//! [`GemmCpu`](crate::gemm::GemmCpu)), and the platform libm, which the decision path calls for
//! `tanhf` (GELU), `cosf`/`powf`/`expf` (the τ schedule), `expf`/`sinf`/`cosf` (time token, RoPE
//! tables): those are not correctly rounded and differ in the last bit between libm
//! implementations and releases, so replay is exact on the same libm, not across all machines.

use std::sync::atomic::{AtomicU8, Ordering};

/// Independent accumulators of a reduction: one AVX2 register of f32.
pub const LANES: usize = 8;

/// A kernel variant, narrowest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// The baseline target (SSE2 on x86-64; any other architecture).
    Portable = 0,
    /// AVX2 + FMA (256-bit).
    Avx2 = 1,
    /// AVX-512 F + VL (512-bit).
    Avx512 = 2,
}

/// The widest level callers allow (tests lower it to compare the paths).
static CAP: AtomicU8 = AtomicU8::new(Level::Avx512 as u8);

/// The detected level once known (`UNKNOWN` before the first call).
static DETECTED: AtomicU8 = AtomicU8::new(UNKNOWN);
const UNKNOWN: u8 = u8::MAX;

fn from_code(code: u8) -> Level {
    match code {
        0 => Level::Portable,
        1 => Level::Avx2,
        _ => Level::Avx512,
    }
}

/// The widest level this CPU supports: detected on the first call, then one load (every kernel
/// call dispatches through here, so the four feature checks are not repeated per call).
pub fn detected() -> Level {
    let code = DETECTED.load(Ordering::Relaxed);
    if code != UNKNOWN {
        return from_code(code);
    }
    let level = detect();
    DETECTED.store(level as u8, Ordering::Relaxed);
    level
}

fn detect() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
        let avx512 =
            std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512vl");
        match (avx2, avx512) {
            (true, true) => Level::Avx512,
            (true, false) => Level::Avx2,
            _ => Level::Portable,
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Level::Portable
    }
}

/// The level the kernels run at: the detected one, lowered to the cap.
#[inline]
pub fn level() -> Level {
    detected().min(from_code(CAP.load(Ordering::Relaxed)))
}

/// Caps the kernels at `level` (tests compare the paths; results are identical either way).
pub fn cap_level(level: Level) {
    CAP.store(level as u8, Ordering::Relaxed);
}

/// `fn name(args) { body }` compiled for baseline, AVX2+FMA and AVX-512, dispatched by [`level`].
/// Helpers the body calls must be `#[inline(always)]` so they compile inside each variant.
macro_rules! multiversion {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn portable($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2($($arg: $ty),*) $(-> $ret)? {
                portable($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
            unsafe fn avx512($($arg: $ty),*) $(-> $ret)? {
                portable($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            match $crate::simd::level() {
                // SAFETY: the CPU supports the variant's features (checked by `level`).
                $crate::simd::Level::Avx512 => return unsafe { avx512($($arg),*) },
                $crate::simd::Level::Avx2 => return unsafe { avx2($($arg),*) },
                $crate::simd::Level::Portable => {}
            }
            portable($($arg),*)
        }
    };
}
pub(crate) use multiversion;

/// A [`LANES`]-long chunk (from `chunks_exact(LANES)`) as an array: a copy into registers, so a
/// kernel can read all its inputs before it writes ([`update_lanes`], `rope::apply`).
#[inline(always)]
pub fn lanes(chunk: &[f32]) -> [f32; LANES] {
    let mut a = [0.0f32; LANES];
    a.copy_from_slice(chunk);
    a
}

/// Sum of the lanes in a fixed tree order.
#[inline(always)]
pub fn fold_sum(a: [f32; LANES]) -> f32 {
    ((a[0] + a[4]) + (a[1] + a[5])) + ((a[2] + a[6]) + (a[3] + a[7]))
}

/// Σ aᵢ·bᵢ with [`LANES`] accumulators (then the tail in order).
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..LANES {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = fold_sum(acc);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// Σ xᵢ².
#[inline(always)]
pub fn sum_sq(x: &[f32]) -> f32 {
    dot(x, x)
}

/// Σ xᵢ.
#[inline(always)]
pub fn sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let c = x.chunks_exact(LANES);
    let r = c.remainder();
    for v in c {
        for l in 0..LANES {
            acc[l] += v[l];
        }
    }
    let mut s = fold_sum(acc);
    for v in r {
        s += v;
    }
    s
}

/// max xᵢ (−∞ for an empty slice; NaN-free inputs).
#[inline(always)]
pub fn max(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let c = x.chunks_exact(LANES);
    let r = c.remainder();
    for v in c {
        for l in 0..LANES {
            acc[l] = if v[l] > acc[l] { v[l] } else { acc[l] };
        }
    }
    let mut m = acc.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for &v in r {
        m = m.max(v);
    }
    m
}

/// y[i] = f(y[i], x[i]) for i < min(len): a [`LANES`]-wide chunk at a time, every load of a
/// chunk before its stores. Inlined into a dispatched kernel, LLVM cannot tell that `y` (often a
/// view made from a raw pointer) and `x` do not overlap and leaves the plain in-place zip scalar;
/// each element is `f` of the same two values either way, so the bits do not change.
#[inline(always)]
pub fn update_lanes(y: &mut [f32], x: &[f32], f: impl Fn(f32, f32) -> f32) {
    let n = y.len().min(x.len());
    let (y, x) = (&mut y[..n], &x[..n]);
    let mut yc = y.chunks_exact_mut(LANES);
    let xc = x.chunks_exact(LANES);
    let x_tail = xc.remainder();
    for (yv, xv) in (&mut yc).zip(xc) {
        let (old, xs) = (lanes(yv), lanes(xv));
        let mut new = [0.0f32; LANES];
        for i in 0..LANES {
            new[i] = f(old[i], xs[i]);
        }
        yv.copy_from_slice(&new);
    }
    for (yi, xi) in yc.into_remainder().iter_mut().zip(x_tail) {
        *yi = f(*yi, *xi);
    }
}

/// y += a·x.
#[inline(always)]
pub fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    update_lanes(y, x, |yi, xi| yi + a * xi);
}

#[cfg(test)]
mod tests {
    use super::*;

    multiversion! {
        fn dot_mv(a: &[f32], b: &[f32]) -> f32 { dot(a, b) }
    }

    // Chunks and tail: every element y + a·x, for lengths around the lane width; a longer y
    // keeps its elements past x.
    #[test]
    fn axpy_updates_each_element_once_and_nothing_past_x() {
        for n in 0..=19 {
            let x: Vec<f32> = (0..n).map(|i| i as f32 * 0.5 - 2.0).collect();
            let mut y: Vec<f32> = (0..n + 3).map(|i| i as f32 * 0.25).collect();
            let y0 = y.clone();
            axpy(&mut y, 1.5, &x);
            for i in 0..n + 3 {
                let want = if i < n { y0[i] + 1.5 * x[i] } else { y0[i] };
                assert_eq!(y[i].to_bits(), want.to_bits(), "n {n}, i {i}");
            }
        }
    }

    #[test]
    fn lane_reductions_match_a_hand_summed_case() {
        let x: Vec<f32> = (1..=19).map(|i| i as f32).collect();
        assert_eq!(sum(&x), 190.0);
        assert_eq!(sum_sq(&x), (1..=19).map(|i| (i * i) as f32).sum::<f32>());
        assert_eq!(max(&x), 19.0);
        assert_eq!(max(&[]), f32::NEG_INFINITY);
        let ones = vec![1.0f32; 19];
        assert_eq!(dot_mv(&x, &ones), 190.0);
    }
}
