//! The dynamics transformer over one pass: token embedding, SPRINT trunk, `ln_f` and output heads.
//!
//! Rows of ws.x are ((b · frames + t) · N + token), token order per frame:
//! [view 0 patches (P) | … | view K−1 patches | state | action | time].

use std::sync::atomic::{AtomicBool, Ordering};

use faer::Accum;

use super::blocks::{st_block, BlockKind, BlockPart, KvMode, Pass};
use super::config::WM_MLP_HIDDEN;
use super::error::ModelError;
use super::gemm::linear;
use super::norm::{gelu_tanh, rms_norm_rows};
use super::pool::Disjoint;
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

/// MLP on `n` rows: out rows (stride `out_stride`) = proj(GELU(fc(inp))); `hid` ≥ n × hidden.
fn mlp_rows(out: &mut [f32], out_stride: usize, inp: &[f32], n: usize, mlp: &Mlp, hid: &mut [f32]) {
    let h = mlp.fc.n_out;
    linear(hid, h, inp, mlp.fc.n_in, n, &mlp.fc, Accum::Replace);
    for v in hid[..n * h].iter_mut() {
        *v = gelu_tanh(*v);
    }
    linear(out, out_stride, hid, h, n, &mlp.proj, Accum::Replace);
}

/// Embed the staged frames (ws.st_*) into ws.x, one pool task per frame. Local frames
/// `t < mem_frames` of every sequence use the memory projector set, the rest the main one.
pub fn embed(model: &WeaverModel, ws: &mut Workspace, pass: &Pass, mem_frames: usize) {
    let c = &model.cfg;
    let (d, n_tok, p, f) = (c.width, c.tokens_per_frame(), c.patches, c.features);
    let (kpf, ns, na) = (c.latent_per_frame(), c.n_states, c.n_actions);
    let state_tok = c.state_token();
    let Workspace {
        pool,
        scratch,
        x,
        st_lat,
        st_state,
        st_action,
        st_tau,
        ..
    } = ws;
    debug_assert!(WM_MLP_HIDDEN >= model.weights.inp.states.fc.n_out);
    let xd = Disjoint::new(x);
    pool.run(pass.seq_frames(), &|fi, w| {
        let proj: &InputProjector = match (fi % pass.frames < mem_frames, &model.weights.mem) {
            (true, Some(m)) => m,
            _ => &model.weights.inp,
        };
        // SAFETY: worker w owns its scratch; task fi owns frame fi's rows of x.
        let s = unsafe { scratch.get(w) };
        let xf = unsafe { xd.part(fi * n_tok * d, n_tok * d) };
        for (k, lin) in proj.views.iter().enumerate() {
            let src = &st_lat[fi * kpf + k * p * f..];
            linear(&mut xf[k * p * d..], d, src, f, p, lin, Accum::Replace);
        }
        let (state_row, rest) = xf[state_tok * d..].split_at_mut(d);
        mlp_rows(
            state_row,
            d,
            &st_state[fi * ns..],
            1,
            &proj.states,
            &mut s.mlp,
        );
        mlp_rows(rest, d, &st_action[fi * na..], 1, &proj.actions, &mut s.mlp);
        time_token(&mut xf[(n_tok - 1) * d..], st_tau[fi]);
    });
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
    st_block(model, ws, sp, BlockKind::Spatial, u, pass, BlockPart::Full);
    if let Some(t) = tap.as_mut() {
        t(TapPoint::Spatial(u), &ws.x[..rows_d]);
    }
    // The prefix pass's last temporal block only has to write its K/V (see `BlockPart`); a
    // tapped pass (debugging) computes everything.
    let last_of_prefix = matches!(pass.kv, KvMode::Write | KvMode::WriteTail)
        && u + 1 == model.cfg.n_units
        && tap.is_none();
    let part = if last_of_prefix {
        BlockPart::KvOnly
    } else {
        BlockPart::Full
    };
    st_block(model, ws, tm, BlockKind::Temporal, u, pass, part);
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
    fusion(model, ws, pass);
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

/// x = fusion(concat[x_enc, x]) = x_enc · W[:, :D]ᵀ + x · W[:, D:]ᵀ + b per tile, without the
/// concat (the tile's result is built in the worker's scratch, then replaces the tile).
fn fusion(model: &WeaverModel, ws: &mut Workspace, pass: &Pass) {
    use super::gemm::{rows as view, rows_mut};
    use super::panel::product;
    let (d, n_tok) = (model.cfg.width, model.cfg.tokens_per_frame());
    let f = &model.weights.fusion;
    let Workspace {
        pool,
        scratch,
        x,
        x_enc,
        ..
    } = ws;
    let x_enc: &[f32] = x_enc;
    let xd = Disjoint::new(x);
    pool.run(pass.tiles(), &|t, w| {
        let (r0, nr) = pass.tile(n_tok, t);
        // SAFETY: worker w owns its scratch; tile t owns rows r0 .. r0 + nr of x.
        let h = &mut unsafe { scratch.get(w) }.h;
        let xt = unsafe { xd.part(r0 * d, nr * d) };
        // W's input features 0 .. D read x_enc, D .. 2D the residual stream.
        let enc = view(&x_enc[r0 * d..], nr, d, d);
        product(rows_mut(h, nr, d, d), enc, &f.w, 0..d, 0, Accum::Replace);
        let mid = view(xt, nr, d, d);
        product(rows_mut(h, nr, d, d), mid, &f.w, 0..d, d, Accum::Add);
        for (dst, src) in xt.chunks_exact_mut(d).zip(h.chunks_exact(d)) {
            dst.copy_from_slice(src);
            if let Some(b) = &f.b {
                for (y, bias) in dst.iter_mut().zip(b) {
                    *y += bias;
                }
            }
        }
    });
}

/// `ln_f` and output projections for local frames `out_from .. frames` of every sequence,
/// into ws.vel_lat [batch][frames − out_from][K·P·F] and ws.vel_state [batch][…][n_s];
/// one pool task per output frame.
pub fn decode(model: &WeaverModel, ws: &mut Workspace, pass: &Pass, out_from: usize) {
    let c = &model.cfg;
    let (d, n_tok, p, f) = (c.width, c.tokens_per_frame(), c.patches, c.features);
    let (kpf, ns) = (c.latent_per_frame(), c.n_states);
    let n_out = pass.frames - out_from;
    let Workspace {
        pool,
        scratch,
        x,
        vel_lat,
        vel_state,
        ..
    } = ws;
    let x: &[f32] = x;
    let (lat_d, st_d) = (Disjoint::new(vel_lat), Disjoint::new(vel_state));
    pool.run(pass.batch * n_out, &|o, w| {
        let (b, t) = (o / n_out, out_from + o % n_out);
        let x0 = (b * pass.frames + t) * n_tok * d;
        // SAFETY: worker w owns its scratch; task o owns output frame o of vel_lat/vel_state.
        let h = &mut unsafe { scratch.get(w) }.h;
        let (lat, st) = unsafe { (lat_d.part(o * kpf, kpf), st_d.part(o * ns, ns)) };
        rms_norm_rows(h, d, &x[x0..], d, n_tok, &model.weights.ln_f);
        for (k, lin) in model.weights.out_views.iter().enumerate() {
            let hk = &h[k * p * d..];
            linear(&mut lat[k * p * f..], f, hk, d, p, lin, Accum::Replace);
        }
        let hs = &h[c.state_token() * d..];
        let head = &model.weights.out_states;
        linear(st, ns, hs, d, 1, head, Accum::Replace);
    });
}
