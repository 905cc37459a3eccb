//! The dynamics transformer over one pass: token embedding, SPRINT trunk, `ln_f` and output heads.
//!
//! Rows of ws.x are ((b · frames + t) · N + token), token order per frame:
//! [view 0 patches (P) | … | view K−1 patches | state | action | time].

use std::sync::atomic::{AtomicBool, Ordering};

use faer::Accum;

use super::blocks::{st_block, BlockKind, Pass};
use super::config::WM_MLP_HIDDEN;
use super::error::ModelError;
use super::gemm::linear;
use super::norm::{gelu_tanh, rms_norm_rows};
use super::weights::{InputProjector, Mlp};
use super::workspace::Workspace;
use super::WeaverModel;

/// Points of the trunk a debugging tap can observe (the `trace.*` names of the fixtures).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TapPoint {
    /// Sequence entering the first block.
    TokensIn,
    /// After unit i's spatial block.
    Spatial(usize),
    /// After unit i's temporal block.
    Temporal(usize),
    /// After the 2D → D fusion projection.
    Fusion,
    /// After `ln_f` (all rows).
    LnF,
}

/// Observer of trunk activations ([rows][D]); `None` on the hot path.
pub type Tap<'a> = Option<&'a mut dyn FnMut(TapPoint, &[f32])>;

/// Parameter-free time token: [sin(τ·ω_i) | cos(τ·ω_i)], ω_i = exp(−i·ln(10⁴)/(D/2 − 1)), τ raw in [0, 1].
/// Computed in f32 the way the reference's `SinusoidalPosEmb` does.
pub fn time_token(out: &mut [f32], tau: f32) {
    let half = out.len() / 2;
    let step = (10_000f64.ln() / (half as f64 - 1.0)) as f32;
    for i in 0..half {
        let arg = tau * (i as f32 * -step).exp();
        out[i] = arg.sin();
        out[half + i] = arg.cos();
    }
}

/// MLP on `n` rows: out rows (stride `out_stride`) = proj(GELU(fc(inp))).
fn mlp_rows(
    out: &mut [f32],
    out_stride: usize,
    inp: &[f32],
    n: usize,
    mlp: &Mlp,
    hid: &mut [f32],
    pass: &Pass,
) {
    let h = mlp.fc.n_out;
    linear(
        hid,
        h,
        inp,
        mlp.fc.n_in,
        n,
        &mlp.fc,
        Accum::Replace,
        pass.par,
    );
    for v in hid[..n * h].iter_mut() {
        *v = gelu_tanh(*v);
    }
    linear(
        out,
        out_stride,
        hid,
        h,
        n,
        &mlp.proj,
        Accum::Replace,
        pass.par,
    );
}

/// Embed the staged frames (ws.st_*) into ws.x. Local frames `t < mem_frames` of every sequence
/// use the memory projector set, the rest the main one.
pub fn embed(model: &WeaverModel, ws: &mut Workspace, pass: &Pass, mem_frames: usize) {
    let c = &model.cfg;
    let (d, n_tok, p, f) = (c.width, c.tokens_per_frame(), c.patches, c.features);
    let (kpf, ns, na) = (c.latent_per_frame(), c.n_states, c.n_actions);
    let frames = pass.batch * pass.frames;
    let state_tok = c.state_token();
    // Frames of one projector set form runs [start, end); embed each run with batched GEMMs.
    let mut fr = 0;
    while fr < frames {
        let is_mem = fr % pass.frames < mem_frames;
        let mut end = fr + 1;
        while end < frames && (end % pass.frames < mem_frames) == is_mem {
            end += 1;
        }
        let proj: &InputProjector = match (is_mem, &model.weights.mem) {
            (true, Some(m)) => m,
            _ => &model.weights.inp,
        };
        let run = end - fr;
        for fi in fr..end {
            for (k, lin) in proj.views.iter().enumerate() {
                let dst = &mut ws.x[(fi * n_tok + k * p) * d..];
                let src = &ws.st_lat[fi * kpf + k * p * f..];
                linear(dst, d, src, f, p, lin, Accum::Replace, pass.par);
            }
        }
        let x_state = &mut ws.x[(fr * n_tok + state_tok) * d..];
        mlp_rows(
            x_state,
            n_tok * d,
            &ws.st_state[fr * ns..],
            run,
            &proj.states,
            &mut ws.mlp_hid,
            pass,
        );
        let x_action = &mut ws.x[(fr * n_tok + state_tok + 1) * d..];
        mlp_rows(
            x_action,
            n_tok * d,
            &ws.st_action[fr * na..],
            run,
            &proj.actions,
            &mut ws.mlp_hid,
            pass,
        );
        fr = end;
    }
    debug_assert!(WM_MLP_HIDDEN * frames <= ws.mlp_hid.len());
    for fi in 0..frames {
        let at = (fi * n_tok + n_tok - 1) * d;
        time_token(&mut ws.x[at..at + d], ws.st_tau[fi]);
    }
}

fn check_cancel(cancel: &AtomicBool) -> Result<(), ModelError> {
    if cancel.load(Ordering::Relaxed) {
        Err(ModelError::Cancelled)
    } else {
        Ok(())
    }
}

fn unit(
    model: &WeaverModel,
    ws: &mut Workspace,
    u: usize,
    pass: &Pass,
    tap: &mut Tap<'_>,
    rows_d: usize,
) {
    let [sp, tm] = &model.weights.units[u];
    st_block(model, ws, sp, BlockKind::Spatial, u, pass);
    if let Some(t) = tap.as_mut() {
        t(TapPoint::Spatial(u), &ws.x[..rows_d]);
    }
    st_block(model, ws, tm, BlockKind::Temporal, u, pass);
    if let Some(t) = tap.as_mut() {
        t(TapPoint::Temporal(u), &ws.x[..rows_d]);
    }
}

/// SPRINT trunk on ws.x: encoder units, middle units, fusion([x_enc, x_mid]), decoder units.
/// Checks `cancel` before every unit.
pub fn trunk(
    model: &WeaverModel,
    ws: &mut Workspace,
    pass: &Pass,
    cancel: &AtomicBool,
    mut tap: Tap<'_>,
) -> Result<(), ModelError> {
    let c = &model.cfg;
    let d = c.width;
    let rows = pass.rows(c.tokens_per_frame());
    let rows_d = rows * d;
    if let Some(t) = tap.as_mut() {
        t(TapPoint::TokensIn, &ws.x[..rows_d]);
    }
    let enc = c.sprint_encoder_units;
    let mid_end = c.n_units - c.sprint_decoder_units;
    for u in 0..enc {
        check_cancel(cancel)?;
        unit(model, ws, u, pass, &mut tap, rows_d);
    }
    ws.x_enc[..rows_d].copy_from_slice(&ws.x[..rows_d]);
    for u in enc..mid_end {
        check_cancel(cancel)?;
        unit(model, ws, u, pass, &mut tap, rows_d);
    }
    fusion_into_h(model, ws, rows, pass);
    std::mem::swap(&mut ws.x, &mut ws.h);
    if let Some(t) = tap.as_mut() {
        t(TapPoint::Fusion, &ws.x[..rows_d]);
    }
    for u in mid_end..c.n_units {
        check_cancel(cancel)?;
        unit(model, ws, u, pass, &mut tap, rows_d);
    }
    if let Some(t) = tap.as_mut() {
        rms_norm_rows(&mut ws.h, d, &ws.x, d, rows, &model.weights.ln_f);
        t(TapPoint::LnF, &ws.h[..rows_d]);
    }
    Ok(())
}

/// ws.h = fusion(concat[x_enc, x]) = x_enc · W[:, :D]ᵀ + x · W[:, D:]ᵀ + b, without the concat.
fn fusion_into_h(model: &WeaverModel, ws: &mut Workspace, rows: usize, pass: &Pass) {
    use super::gemm::{matmul, rows as view, rows_mut};
    let d = model.cfg.width;
    let f = &model.weights.fusion;
    let w_enc = view(&f.w, d, d, 2 * d).transpose();
    let w_mid = view(&f.w[d..], d, d, 2 * d).transpose();
    matmul(
        rows_mut(&mut ws.h, rows, d, d),
        Accum::Replace,
        view(&ws.x_enc, rows, d, d),
        w_enc,
        pass.par,
    );
    matmul(
        rows_mut(&mut ws.h, rows, d, d),
        Accum::Add,
        view(&ws.x, rows, d, d),
        w_mid,
        pass.par,
    );
    if let Some(b) = &f.b {
        for r in 0..rows {
            for (y, bias) in ws.h[r * d..(r + 1) * d].iter_mut().zip(b) {
                *y += bias;
            }
        }
    }
}

/// `ln_f` and output projections for local frames `out_from .. frames` of every sequence,
/// into ws.vel_lat [batch][frames − out_from][K·P·F] and ws.vel_state [batch][…][n_s].
pub fn decode(model: &WeaverModel, ws: &mut Workspace, pass: &Pass, out_from: usize) {
    let c = &model.cfg;
    let (d, n_tok, p, f) = (c.width, c.tokens_per_frame(), c.patches, c.features);
    let (kpf, ns) = (c.latent_per_frame(), c.n_states);
    let n_out = pass.frames - out_from;
    for b in 0..pass.batch {
        for t in out_from..pass.frames {
            let fr = b * pass.frames + t;
            let o = b * n_out + (t - out_from);
            let x0 = fr * n_tok * d;
            rms_norm_rows(
                &mut ws.h[x0..],
                d,
                &ws.x[x0..],
                d,
                n_tok,
                &model.weights.ln_f,
            );
            for (k, lin) in model.weights.out_views.iter().enumerate() {
                let dst = &mut ws.vel_lat[o * kpf + k * p * f..];
                linear(
                    dst,
                    f,
                    &ws.h[x0 + k * p * d..],
                    d,
                    p,
                    lin,
                    Accum::Replace,
                    pass.par,
                );
            }
            let st = x0 + c.state_token() * d;
            linear(
                &mut ws.vel_state[o * ns..],
                ns,
                &ws.h[st..],
                d,
                1,
                &model.weights.out_states,
                Accum::Replace,
                pass.par,
            );
        }
    }
}
