//! The ceiling under `weaver-bench`'s numbers, measured in the same run: the CPU's fused
//! multiply-add peak (independent FMA chains in registers, every thread at once), and the
//! model's linear layers one at a time on their own kernel ([`weaver_model::panel`]) and on
//! faer's, set against that peak.
//!
//! A decision spends most of its FLOPs in those layers, so the two ratios split "how far is the
//! decision from the machine" into the kernel's share (how close one product comes to the FMA
//! units) and everything around it (attention, norms, gating, the pool's hand-offs).

use std::time::Instant;

use faer::{Accum, Par};
use weaver_model::blocks::{COLUMN_PARTS, TILES_PER_FRAME};
use weaver_model::gemm::{matmul, rows, rows_mut};
use weaver_model::panel::{product, Panels};
use weaver_model::simd::{level, Level};
use weaver_model::ModelConfig;

/// Independent accumulators of the peak loop: enough chains to cover FMA latency × pipes on
/// current x86 cores (latency 4–5 cycles, two pipes), within the 16 AVX2 registers.
pub const CHAINS_AVX2: usize = 12;
/// The same for AVX-512's 32 registers.
pub const CHAINS_AVX512: usize = 24;

/// Multiplier and addend of every chain step: x ← x·B + C moves from chain k's start k / chains
/// towards 1 and stays in [0, 1] (no overflow, no subnormals), so the loop's speed does not
/// depend on its values. They reach the loop through `black_box`: with constants LLVM folds the
/// whole loop (it did, at a start that was the recurrence's fixed point).
const B: f32 = 0.999_999;
const C: f32 = 1e-6;

/// Start of chain `k` of `chains`: distinct, so no two chains are the same computation.
fn chain_start(k: usize, chains: usize) -> f32 {
    k as f32 / chains as f32
}

/// FLOP of one chain step over the widest registers of `level` (16 per AVX2 FMA, 32 per
/// AVX-512 FMA), or `None` where the CPU has neither.
pub fn flop_per_step(level: Level) -> Option<f64> {
    match level {
        Level::Avx2 => Some((CHAINS_AVX2 * 8 * 2) as f64),
        Level::Avx512 => Some((CHAINS_AVX512 * 16 * 2) as f64),
        Level::Portable => None,
    }
}

/// Runs `steps` steps of every chain of `level` (chain k from [`chain_start`]) and returns one
/// lane of the chains' sum (summed in chain order), so no step is dead code; `None` without
/// AVX2.
pub fn fma_chains(level: Level, steps: u64) -> Option<f32> {
    use std::hint::black_box as bb;
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: capped at the level the CPU reports (`simd::detected`), whatever is asked.
        match level.min(weaver_model::simd::detected()) {
            Level::Avx512 => return Some(unsafe { x86::chains512(steps, bb(B), bb(C)) }),
            Level::Avx2 => return Some(unsafe { x86::chains256(steps, bb(B), bb(C)) }),
            Level::Portable => {}
        }
    }
    let _ = steps;
    None
}

/// GFLOP/s of the FMA chains on `threads` threads at once (each its own chains), the best of
/// ≥ 5 rounds of ~0.1 s and ≥ `min_s` seconds: a peak, which on a shared machine the median
/// would understate. `None` where the CPU has no AVX2.
pub fn fma_peak_gflops(threads: usize, min_s: f64) -> Option<f64> {
    let lvl = level();
    let per_step = flop_per_step(lvl)?;
    let threads = threads.max(1);
    // Size a round from one short single-thread run.
    let t = Instant::now();
    std::hint::black_box(fma_chains(lvl, std::hint::black_box(1 << 20)));
    let steps_per_s = (1u64 << 20) as f64 / t.elapsed().as_secs_f64().max(1e-9);
    let steps = ((steps_per_s * 0.1) as u64).max(1 << 16);
    let mut best = 0.0f64;
    let start = Instant::now();
    let mut rounds = 0;
    while rounds < 5 || start.elapsed().as_secs_f64() < min_s {
        let t = Instant::now();
        std::thread::scope(|s| {
            for _ in 0..threads {
                s.spawn(|| std::hint::black_box(fma_chains(lvl, std::hint::black_box(steps))));
            }
        });
        let rate = per_step * steps as f64 * threads as f64 / t.elapsed().as_secs_f64() / 1e9;
        best = best.max(rate);
        rounds += 1;
    }
    Some(best)
}

/// One linear layer and one product call of it as a future pass makes it (the block layers on a
/// frame's rows and one of its [`COLUMN_PARTS`] output parts, the fusion on one of a frame's
/// [`TILES_PER_FRAME`] row tiles and one of its two input halves, `weaver_model::blocks` and
/// `forward::fusion`): the calls that carry nearly all of a decision's FLOPs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerShape {
    /// The layer's name in the checkpoint (the tensor name's tail before `.weight`).
    pub name: &'static str,
    /// The layer's weight `[outputs][inputs]`.
    pub layer: (usize, usize),
    /// Rows of one call.
    pub rows: usize,
    /// Depth of one call (the first `depth` inputs).
    pub depth: usize,
    /// Output columns of one call (the first `outputs`).
    pub outputs: usize,
}

/// The trunk's linear layers of `c` with the first call of each in a future pass (the others of
/// a pass are the same shape, give or take a row or column of an uneven split).
pub fn trunk_layers(c: &ModelConfig) -> [LayerShape; 5] {
    let (n_tok, d, hid) = (c.tokens_per_frame(), c.width, c.ffn_hidden);
    let layer = |name, (n_out, n_in): (usize, usize), rows, depth, outputs| LayerShape {
        name,
        layer: (n_out, n_in),
        rows,
        depth,
        outputs,
    };
    let part = |total: usize| total / COLUMN_PARTS;
    [
        // qkv parts are whole heads of the 3H q/k/v head chunks.
        layer(
            "attn.qkv_proj",
            (3 * d, d),
            n_tok,
            d,
            part(3 * c.n_heads) * c.head_dim,
        ),
        layer("attn.out_proj", (d, d), n_tok, d, part(d)),
        // Two calls per part, the hidden units and their gates.
        layer("ffn.c_fc", (2 * hid, d), n_tok, d, part(hid)),
        layer("ffn.c_proj", (d, hid), n_tok, hid, part(d)),
        layer("fusion_proj", (d, 2 * d), n_tok / TILES_PER_FRAME, d, d),
    ]
}

/// One layer's call on both kernels, single-threaded, hot in cache.
#[derive(Debug, Clone, Copy)]
pub struct LayerRate {
    /// The layer.
    pub shape: LayerShape,
    /// GFLOP/s of the panel kernel (weights packed once, as the model loads them).
    pub panel_gflops: f64,
    /// GFLOP/s of faer's product on the same operands (weight transposed, as it was called).
    pub faer_gflops: f64,
}

/// The best GFLOP/s of `once` (`flop` FLOP) over ≥ 5 runs and ≥ `min_s` seconds, after one
/// untimed run.
fn best_rate(flop: f64, min_s: f64, mut once: impl FnMut()) -> f64 {
    once();
    let (mut best, start, mut runs) = (0.0f64, Instant::now(), 0);
    while runs < 5 || start.elapsed().as_secs_f64() < min_s {
        let t = Instant::now();
        once();
        best = best.max(flop / t.elapsed().as_secs_f64() / 1e9);
        runs += 1;
    }
    best
}

/// GFLOP/s of faer at (m × k)·(k × n) with the weight operand transposed (the model's layout).
/// The best of ≥ 0.5 s of repetitions: a roofline is a peak, and on a shared machine the median
/// mostly measures the neighbours.
pub fn roofline(m: usize, k: usize, n: usize, par: Par) -> f64 {
    let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 * 0.1).collect();
    let w: Vec<f32> = (0..n * k).map(|i| (i % 5) as f32 * 0.1).collect();
    let mut c = vec![0.0f32; m * n];
    best_rate(2.0 * (m * k * n) as f64, 0.5, || {
        matmul(
            rows_mut(&mut c, m, n, n),
            Accum::Replace,
            rows(&a, m, k, k),
            rows(&w, n, k, k).transpose(),
            par,
        )
    })
}

/// One core's FMA peak and every layer of [`trunk_layers`] on both kernels, all measured now.
#[derive(Debug, Clone)]
pub struct KernelProbe {
    /// [`fma_peak_gflops`] on one thread.
    pub fma_peak_gflops: f64,
    /// The layers, in [`trunk_layers`] order.
    pub layers: Vec<LayerRate>,
}

/// Times one core's FMA peak and every layer of [`trunk_layers`] on the panel kernel and on
/// faer in `rounds` interleaved rounds (≥ 0.1 s per measurement), keeping each one's best: a
/// stall of the VM then has to cover the same measurement in every round to lower it, and the
/// peak and the layers are measured in the same minutes. `None` where the CPU has no AVX2.
pub fn probe_layers(c: &ModelConfig, rounds: usize) -> Option<KernelProbe> {
    struct Operands {
        a: Vec<f32>,
        w: Vec<f32>,
        panels: Panels,
        out: Vec<f32>,
    }
    let shapes = trunk_layers(c);
    let mut ops: Vec<Operands> = shapes
        .iter()
        .map(|s| {
            let (n_out, n_in) = s.layer;
            let w: Vec<f32> = (0..n_out * n_in)
                .map(|i| ((i % 11) as f32 - 5.0) * 0.02)
                .collect();
            Operands {
                a: (0..s.rows * s.depth)
                    .map(|i| ((i % 13) as f32 - 6.0) * 0.05)
                    .collect(),
                panels: Panels::pack(&w, n_out, n_in),
                w,
                out: vec![0.0f32; s.rows * s.outputs],
            }
        })
        .collect();
    let mut probe = KernelProbe {
        fma_peak_gflops: 0.0,
        layers: shapes
            .iter()
            .map(|&shape| LayerRate {
                shape,
                panel_gflops: 0.0,
                faer_gflops: 0.0,
            })
            .collect(),
    };
    for _ in 0..rounds.max(1) {
        probe.fma_peak_gflops = probe.fma_peak_gflops.max(fma_peak_gflops(1, 0.1)?);
        for (rate, o) in probe.layers.iter_mut().zip(&mut ops) {
            let (m, k, n) = (rate.shape.rows, rate.shape.depth, rate.shape.outputs);
            let (n_out, n_in) = rate.shape.layer;
            let flop = 2.0 * (m * k * n) as f64;
            let Operands { a, w, panels, out } = o;
            let panel = best_rate(flop, 0.1, || {
                product(
                    rows_mut(out, m, n, n),
                    rows(a, m, k, k),
                    panels,
                    0..n,
                    0,
                    Accum::Replace,
                )
            });
            let faer = best_rate(flop, 0.1, || {
                matmul(
                    rows_mut(out, m, n, n),
                    Accum::Replace,
                    rows(a, m, k, k),
                    rows(w, n_out, n_in, n_in)
                        .subrows(0, n)
                        .subcols(0, k)
                        .transpose(),
                    Par::Seq,
                )
            });
            rate.panel_gflops = rate.panel_gflops.max(panel);
            rate.faer_gflops = rate.faer_gflops.max(faer);
        }
    }
    Some(probe)
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::{chain_start, CHAINS_AVX2, CHAINS_AVX512};

    /// # Safety
    /// The CPU has AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn chains256(steps: u64, b: f32, c: f32) -> f32 {
        let (b, c) = (_mm256_set1_ps(b), _mm256_set1_ps(c));
        let acc: [__m256; CHAINS_AVX2] =
            std::array::from_fn(|k| _mm256_set1_ps(chain_start(k, CHAINS_AVX2)));
        let mut acc = acc;
        for _ in 0..steps {
            for x in acc.iter_mut() {
                *x = _mm256_fmadd_ps(*x, b, c);
            }
        }
        let mut sum = acc[0];
        for x in &acc[1..] {
            sum = _mm256_add_ps(sum, *x);
        }
        _mm256_cvtss_f32(sum)
    }

    /// # Safety
    /// The CPU has AVX-512 F.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn chains512(steps: u64, b: f32, c: f32) -> f32 {
        let (b, c) = (_mm512_set1_ps(b), _mm512_set1_ps(c));
        let acc: [__m512; CHAINS_AVX512] =
            std::array::from_fn(|k| _mm512_set1_ps(chain_start(k, CHAINS_AVX512)));
        let mut acc = acc;
        for _ in 0..steps {
            for x in acc.iter_mut() {
                *x = _mm512_fmadd_ps(*x, b, c);
            }
        }
        let mut sum = acc[0];
        for x in &acc[1..] {
            sum = _mm512_add_ps(sum, *x);
        }
        _mm512_cvtss_f32(sum)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // The vector loop runs exactly `steps` fused steps on every chain: its result is the scalar
    // recurrence's, summed over the chains in the same order, to the bit.
    #[test]
    fn the_peak_loop_runs_the_steps_it_counts() {
        for lvl in [Level::Avx2, Level::Avx512] {
            if lvl > weaver_model::simd::detected() {
                continue;
            }
            let chains = match lvl {
                Level::Avx2 => CHAINS_AVX2,
                _ => CHAINS_AVX512,
            };
            for steps in [0u64, 1, 1000, 123_457] {
                let end = |k| (0..steps).fold(chain_start(k, chains), |x, _| x.mul_add(B, C));
                let want = (1..chains).fold(end(0), |s, k| s + end(k));
                let got = fma_chains(lvl, steps).unwrap();
                assert_eq!(got.to_bits(), want.to_bits(), "{lvl:?} {steps}");
            }
        }
        assert_eq!(fma_chains(Level::Portable, 10), None);
    }

    // The layers the probe times are the trunk's: each weight shape is the shipped tiny model's
    // tensor of that name (a layer the probe got wrong would not be the model's), and each call
    // lies inside its layer.
    #[test]
    fn the_probed_layers_are_the_models_own() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/weaver-tiny-steer");
        let yaml = std::fs::read_to_string(format!("{dir}/config.yaml")).unwrap();
        let c = ModelConfig::from_yaml_str(&yaml).unwrap();
        let bytes = std::fs::read(format!("{dir}/model.safetensors")).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let names = st.names();
        for l in trunk_layers(&c) {
            let suffix = format!("{}.weight", l.name);
            let hit = names
                .iter()
                .find(|n| n.ends_with(&suffix))
                .unwrap_or_else(|| panic!("no tensor ends with {suffix}"));
            let shape = st.tensor(hit).unwrap().shape().to_vec();
            assert_eq!(shape, vec![l.layer.0, l.layer.1], "{hit}");
            assert!(l.outputs <= l.layer.0 && l.depth <= l.layer.1, "{l:?}");
            assert!(l.rows >= 1 && l.rows <= c.tokens_per_frame(), "{l:?}");
        }
    }
}
