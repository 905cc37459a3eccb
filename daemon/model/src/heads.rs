//! Reward and critic heads (`ScoreBlock`) and the planner's advantage (doc §6).
//!
//! score_f = MLP_out(concat[view means projected (K·E) | MLP_s(q_f) | MLP_a(a_f) | MLP_task(c)]).
//! The reference projects every patch then averages; the projection is affine, so averaging the
//! patches first and projecting once is the same value (and P times cheaper).

use faer::Accum;

use super::gemm::linear;
use super::norm::gelu_tanh;
use super::weights::{Mlp, ScoreHead};

/// Inputs for scoring `n` frames. Latents [n][K·P·F], states [n][n_s], actions [n][n_a].
pub struct HeadInputs<'a> {
    /// Frame latents.
    pub latents: &'a [f32],
    /// Frame states (normalised).
    pub states: &'a [f32],
    /// Frame actions (normalised).
    pub actions: &'a [f32],
    /// Task vector [task_dim].
    pub task: &'a [f32],
    /// Frames to score.
    pub n: usize,
    /// Views K, patches P, features F.
    pub views: usize,
    /// Patches per view.
    pub patches: usize,
    /// Features per patch.
    pub features: usize,
}

/// Scratch for [`score_frames`], borrowed from the workspace.
pub struct HeadScratch<'a> {
    /// Patch means [n][K·F].
    pub pool: &'a mut [f32],
    /// Concat [n][(K+3)·E].
    pub z: &'a mut [f32],
    /// Hidden [n][hidden].
    pub hid: &'a mut [f32],
    /// Task embedding [E].
    pub task_e: &'a mut [f32],
    /// Task hidden [hidden].
    pub task_hid: &'a mut [f32],
}

fn mlp(
    out: &mut [f32],
    out_stride: usize,
    inp: &[f32],
    in_stride: usize,
    n: usize,
    m: &Mlp,
    hid: &mut [f32],
) {
    let h = m.fc.n_out;
    linear(hid, h, inp, in_stride, n, &m.fc, Accum::Replace);
    for v in hid[..n * h].iter_mut() {
        *v = gelu_tanh(*v);
    }
    linear(out, out_stride, hid, h, n, &m.proj, Accum::Replace);
}

/// Patch means of every frame and view: pool[f][k·F + j] = mean_p latents[f][k][p][j].
pub fn pool_patches(pool: &mut [f32], inp: &HeadInputs<'_>) {
    let (k, p, f) = (inp.views, inp.patches, inp.features);
    let inv = 1.0 / p as f32;
    for fr in 0..inp.n {
        for v in 0..k {
            let dst = &mut pool[(fr * k + v) * f..(fr * k + v + 1) * f];
            dst.fill(0.0);
            for pi in 0..p {
                let src = &inp.latents[fr * k * p * f + (v * p + pi) * f..][..f];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += s;
                }
            }
            for d in dst.iter_mut() {
                *d *= inv;
            }
        }
    }
}

/// Score `n` frames with one head into out[n]; ws.pool must already hold the patch means.
pub fn score_frames(
    out: &mut [f32],
    head: &ScoreHead,
    inp: &HeadInputs<'_>,
    s: &mut HeadScratch<'_>,
) {
    let (k, f, n) = (inp.views, inp.features, inp.n);
    let e = head.embed();
    let zw = (k + 3) * e;
    for (v, lin) in head.views.iter().enumerate() {
        linear(
            &mut s.z[v * e..],
            zw,
            &s.pool[v * f..],
            k * f,
            n,
            lin,
            Accum::Replace,
        );
    }
    mlp(
        &mut s.z[k * e..],
        zw,
        inp.states,
        head.states.fc.n_in,
        n,
        &head.states,
        s.hid,
    );
    mlp(
        &mut s.z[(k + 1) * e..],
        zw,
        inp.actions,
        head.actions.fc.n_in,
        n,
        &head.actions,
        s.hid,
    );
    mlp(
        s.task_e,
        e,
        inp.task,
        head.task.fc.n_in,
        1,
        &head.task,
        s.task_hid,
    );
    for fr in 0..n {
        // task_e is sized for the wider of the two heads; this head wrote its first e.
        s.z[fr * zw + (k + 2) * e..fr * zw + (k + 3) * e].copy_from_slice(&s.task_e[..e]);
    }
    mlp(out, 1, s.z, zw, n, &head.out, s.hid);
}

/// The reference planner's advantage for one candidate (doc §6.2), T = n_h + H frames:
/// A = Σ_{i<H} γ^i · r[n_h − 1 + i] + γ^H · V[T − 1] − V[n_h − 1].
pub fn advantage(
    rewards: &[f32],
    values: &[f32],
    n_history: usize,
    horizon: usize,
    gamma: f64,
) -> f32 {
    let t = n_history + horizon;
    let mut acc = 0.0f64;
    let mut g = 1.0f64;
    for i in 0..horizon {
        acc += g * rewards[n_history - 1 + i] as f64;
        g *= gamma;
    }
    (acc + g * values[t - 1] as f64 - values[n_history - 1] as f64) as f32
}

/// Index of the largest advantage, first on ties; NaN never wins.
pub fn argmax_first(xs: &[f32]) -> usize {
    let mut best = 0;
    let mut best_v = f32::NEG_INFINITY;
    for (i, &v) in xs.iter().enumerate() {
        if v > best_v {
            best = i;
            best_v = v;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    // Doc §6.2 with H = 3, γ = 0.995: weights 1, 0.995, 0.990025 on r̃ and γ³ = 0.985075 on V_last.
    #[test]
    fn advantage_uses_rewards_from_the_last_history_slot() {
        let r = [9.0, 1.0, 0.0, 0.0, 9.0];
        let v = [9.0, 0.0, 9.0, 9.0, 0.0];
        assert!((advantage(&r, &v, 2, 3, 0.995) - 1.0).abs() < 1e-7);
        let r = [0.0, 0.0, 1.0, 0.0, 0.0];
        assert!((advantage(&r, &[0.0; 5], 2, 3, 0.995) - 0.995).abs() < 1e-7);
        let r = [0.0, 0.0, 0.0, 1.0, 0.0];
        assert!((advantage(&r, &[0.0; 5], 2, 3, 0.995) - 0.990025).abs() < 1e-7);
        let v = [0.0, 2.0, 0.0, 0.0, 1.0];
        assert!((advantage(&[0.0; 5], &v, 2, 3, 0.995) - (0.985_075 - 2.0)).abs() < 1e-6);
    }

    #[test]
    fn argmax_takes_the_first_of_equal_maxima_and_skips_nan() {
        assert_eq!(argmax_first(&[0.1, 0.7, 0.7, -1.0]), 1);
        assert_eq!(argmax_first(&[f32::NAN, 0.2, 0.1]), 1);
    }
}
