//! The per-decision launch plan: the ordered kernel launches, GEMMs and copies of one decision on
//! the backend's single stream, grouped in phases, and which phases run as a CUDA graph.
//!
//! Phases (same semantics as the CPU cached path, `plan.rs`):
//! 1. `Upload` — one pinned host → device copy of the decision's inputs, noise and schedule.
//! 2. `Prefix` — the batch-1 prefix (memory with the memory projector, then history), all units,
//!    writing every temporal block's K/V into the cache. Its shapes depend only on the config:
//!    captured once at start, replayed once per decision.
//! 3. `Step` — one network evaluation of the B·h future frames reading the cache, the output
//!    heads and the masked Euler update, then the device step counter advances. τ comes from the
//!    uploaded schedule matrix at that counter, so the same graph (captured per (B, h) at start)
//!    is replayed S + w·(h − 1) times; the host checks `cancel` before each replay (the deadline
//!    granularity is one step) and keeps at most two replays in flight.
//! 4. `Heads` — reward and critic on all n_h + h frames of every candidate, the advantages.
//! 5. `Download` — rewards, values, advantages to pinned host memory.

use crate::buffers::{upload_layout, DType};
use crate::dims::{ModelDims, Precision, WM_MLP_HIDDEN};
use crate::gemm::{shape_list, Epilogue, Gemm, Operand, ShapeEntry};
use crate::kernels::{spatial_shared_bytes, KernelId};

/// Threads per block of the row-wise kernels (norms, casts, element-wise).
pub const ROW_BLOCK: u32 = 256;
/// Queries per block of the spatial attention kernel (4 warps × 4 queries).
pub const SPATIAL_QUERIES_PER_BLOCK: usize = 16;
/// Keys per shared-memory tile of the spatial attention kernel (one per lane).
pub const SPATIAL_KEY_TILE: usize = 32;
/// Largest head dim the attention kernels hold (4 dims per lane).
pub const MAX_HEAD_DIM: usize = 128;

/// A kernel launch: grid (x, y, z), threads per block, dynamic shared memory [bytes].
#[derive(Debug, Clone, PartialEq)]
pub struct KernelLaunch {
    /// Which kernel (its precision variant is the plan's).
    pub kernel: KernelId,
    /// Grid.
    pub grid: (u32, u32, u32),
    /// Threads per block.
    pub block: u32,
    /// Dynamic shared memory [bytes].
    pub shared_bytes: u32,
    /// Arguments in the kernel's parameter order.
    pub args: Vec<Arg>,
    /// What it does here (for the printed plan).
    pub note: String,
}

/// One kernel argument. Buffers and weights are referred to by name ([`crate::buffers`]) with an
/// element offset; the runtime turns them into device pointers.
#[derive(Debug, Clone, PartialEq)]
pub enum Arg {
    /// Pointer to element `off` of the named buffer or weight.
    Buf(String, usize),
    /// A null pointer (optional outputs, e.g. no K/V write).
    Null,
    /// `int`.
    I32(i32),
    /// `long` (64-bit on the CUDA targets).
    I64(i64),
    /// `float`.
    F32(f32),
    /// `double`.
    F64(f64),
}

fn buf(name: &str) -> Arg {
    Arg::Buf(name.to_string(), 0)
}

fn i32a(v: usize) -> Arg {
    Arg::I32(i32::try_from(v).expect("dimension fits an int"))
}

fn i64a(v: usize) -> Arg {
    Arg::I64(v as i64)
}

/// Direction of a copy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CopyDir {
    /// Pinned host → device.
    HostToDevice,
    /// Device → pinned host.
    DeviceToHost,
    /// Device → device.
    DeviceToDevice,
}

/// One operation on the stream.
#[derive(Debug, Clone, PartialEq)]
pub enum Op {
    /// An NVRTC kernel.
    Kernel(KernelLaunch),
    /// A cuBLASLt matmul.
    Gemm(Gemm),
    /// An async copy of `elems` f32 from `src` to `dst` (buffer, element offset).
    Copy {
        /// Direction.
        dir: CopyDir,
        /// Source buffer and element offset.
        src: (&'static str, usize),
        /// Destination buffer and element offset.
        dst: (&'static str, usize),
        /// f32 elements.
        elems: usize,
    },
}

/// Phases of a decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhaseKind {
    /// Inputs to the device.
    Upload,
    /// Sampler state from the context and the noise.
    Init,
    /// Shared prefix, KV write.
    Prefix,
    /// One denoising step (future frames, KV read, decode, Euler).
    Step,
    /// Reward, critic, advantage.
    Heads,
    /// Scores to the host.
    Download,
}

/// How a phase is issued.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Issue {
    /// Launched op by op (copies between pinned host memory and the device).
    Direct,
    /// Captured once into a CUDA graph at start and replayed.
    Graph,
}

/// One phase.
#[derive(Debug, Clone, PartialEq)]
pub struct Phase {
    /// Which.
    pub kind: PhaseKind,
    /// Direct or graph.
    pub issue: Issue,
    /// Times the phase runs per decision.
    pub replays: usize,
    /// Its operations in stream order.
    pub ops: Vec<Op>,
}

/// The decision being planned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecisionShape {
    /// Candidates B.
    pub batch: usize,
    /// Imagined frames h.
    pub horizon: usize,
    /// Denoising steps S.
    pub steps: usize,
    /// Stagger w.
    pub stagger: usize,
}

impl DecisionShape {
    /// Network evaluations S + w·(h − 1).
    pub fn evaluations(&self) -> usize {
        self.steps + self.stagger * self.horizon.saturating_sub(1)
    }
}

/// Every operation of one decision.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchPlan {
    /// The decision.
    pub shape: DecisionShape,
    /// Precision of the kernels and GEMM operands.
    pub precision: Precision,
    /// Phases in order.
    pub phases: Vec<Phase>,
}

/// Geometry of a trunk pass (as `blocks::Pass` on the CPU).
#[derive(Debug, Clone, Copy)]
struct Pass {
    batch: usize,
    frames: usize,
    pos0: usize,
    kv: Kv,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kv {
    Write,
    Read,
}

struct Builder<'a> {
    d: &'a ModelDims,
    p: DType,
    ops: Vec<Op>,
}

fn blocks_for(threads: usize, block: u32) -> u32 {
    threads.div_ceil(block as usize).max(1) as u32
}

impl Builder<'_> {
    #[allow(clippy::too_many_arguments)]
    fn kernel(
        &mut self,
        kernel: KernelId,
        grid: (u32, u32, u32),
        block: u32,
        shared: u32,
        args: Vec<Arg>,
        note: String,
    ) {
        self.ops.push(Op::Kernel(KernelLaunch {
            kernel,
            grid,
            block,
            shared_bytes: shared,
            args,
            note,
        }));
    }
    fn elementwise(&mut self, kernel: KernelId, n: usize, args: Vec<Arg>, note: String) {
        self.kernel(
            kernel,
            (blocks_for(n, ROW_BLOCK), 1, 1),
            ROW_BLOCK,
            0,
            args,
            note,
        );
    }
    fn rms_norm(&mut self, rows: usize, weight: String, note: String) {
        let d = self.d.width;
        let args = vec![
            buf("x"),
            i64a(d),
            buf("hn"),
            i64a(d),
            Arg::Buf(weight, 0),
            i32a(d),
        ];
        self.kernel(
            KernelId::RmsNorm,
            (rows as u32, 1, 1),
            ROW_BLOCK,
            0,
            args,
            note,
        );
    }
    fn gelu(&mut self, inp: &str, out: &str, n: usize, note: String) {
        let args = vec![buf(inp), buf(out), i64a(n)];
        self.elementwise(KernelId::GeluTanh, n, args, note);
    }
    #[allow(clippy::too_many_arguments)]
    fn gemm(
        &mut self,
        (m, n, k, batch): (usize, usize, usize, usize),
        a: Operand,
        w: String,
        d: Operand,
        epilogue: Epilogue,
    ) {
        self.ops.push(Op::Gemm(Gemm {
            m,
            n,
            k,
            batch,
            a,
            w,
            d,
            epilogue,
            ab: self.p,
            out: DType::F32,
        }));
    }

    /// Token embedding of the pass's frames; in the prefix (one sequence) the first `mem`
    /// frames use the memory projector set, future passes have no memory frames.
    fn embed(&mut self, pass: &Pass, mem: usize, views: &[String]) {
        let d = self.d;
        let (dm, n, p, f) = (d.width, d.tokens(), d.patches, d.features);
        let (kpf, st) = (d.latent_per_frame(), d.state_token());
        let fr = pass.batch * pass.frames;
        let groups: Vec<(&str, usize, usize)> = if mem > 0 {
            vec![
                ("wm.mem_inp_prj", 0, mem),
                ("wm.inp_prj", mem, pass.frames - mem),
            ]
        } else {
            vec![("wm.inp_prj", 0, fr)]
        };
        for (set, f0, frames) in groups {
            for (k, v) in views.iter().enumerate() {
                // One GEMM per frame (strided batch): P patch rows → that frame's view-k token rows.
                self.gemm(
                    (p, dm, f, frames),
                    Operand::batched("st_lat", f0 * kpf + k * p * f, f, kpf),
                    format!("{set}.{v}.weight"),
                    Operand::batched("x", (f0 * n + k * p) * dm, dm, n * dm),
                    Epilogue::Bias,
                );
            }
            for (i, (what, inp, width)) in [
                ("states", "st_state", d.n_states),
                ("actions", "st_action", d.n_actions),
            ]
            .into_iter()
            .enumerate()
            {
                self.gemm(
                    (frames, WM_MLP_HIDDEN, width, 1),
                    Operand::rows(inp, f0 * width, width),
                    format!("{set}.{what}.c_fc.weight"),
                    Operand::rows("emb_hid", 0, WM_MLP_HIDDEN),
                    Epilogue::Bias,
                );
                self.gelu(
                    "emb_hid",
                    "emb_hid_act",
                    frames * WM_MLP_HIDDEN,
                    format!("{set}.{what} GELU"),
                );
                // Output rows land on the state/action token of each frame (ld = N·D).
                self.gemm(
                    (frames, dm, WM_MLP_HIDDEN, 1),
                    Operand::rows("emb_hid_act", 0, WM_MLP_HIDDEN),
                    format!("{set}.{what}.c_proj.weight"),
                    Operand::rows("x", (f0 * n + st + i) * dm, n * dm),
                    Epilogue::Bias,
                );
            }
        }
        // ω step ln(10⁴)/(D/2 − 1) in f64, rounded to f32, as the CPU's time_token.
        let step = (10_000f64.ln() / ((dm / 2) as f64 - 1.0)) as f32;
        let args = vec![
            buf("x"),
            buf("st_tau"),
            i32a(fr),
            i32a(n),
            i32a(dm),
            Arg::F32(step),
        ];
        self.elementwise(
            KernelId::TimeToken,
            fr * dm / 2,
            args,
            "time token [sin | cos](τ·ω)".into(),
        );
    }

    fn st_block(&mut self, pass: &Pass, unit: usize, j: usize) {
        let d = self.d;
        let (dm, n, hid, dh) = (d.width, d.tokens(), d.ffn_hidden, d.head_dim);
        let fr = pass.batch * pass.frames;
        let rows = fr * n;
        let w = |s: &str| format!("wm.self_attn_blocks.{unit}.blocks.{j}.{s}");
        let spatial = j == 0;
        let scale = 1.0 / (dh as f32).sqrt();
        let slot = unit * d.prefix_frames() * n * dm;
        self.rms_norm(
            rows,
            w("norm1.weight"),
            format!("unit {unit} block {j} norm1"),
        );
        self.gemm(
            (rows, 3 * dm, dm, 1),
            Operand::rows("hn", 0, dm),
            w("attn.qkv_proj.weight"),
            Operand::rows("qkv", 0, 3 * dm),
            Epilogue::None,
        );
        // One warp per (row, head).
        let grid = (blocks_for(rows * d.heads * 32, ROW_BLOCK), 1, 1);
        let norms = [
            Arg::Buf(w("attn.q_norm.weight"), 0),
            Arg::Buf(w("attn.k_norm.weight"), 0),
        ];
        let geom = [i64a(rows), i32a(dm), i32a(dh), i32a(d.heads), i32a(n)];
        if spatial {
            let mut args = vec![buf("qkv"), buf("qkv_act")];
            args.extend(norms);
            args.extend([buf("rope_spatial_cos"), buf("rope_spatial_sin")]);
            args.extend(geom);
            args.extend([i32a(d.patch_tokens()), i32a(d.patches)]);
            self.kernel(
                KernelId::QkNormRopeSpatial,
                grid,
                ROW_BLOCK,
                0,
                args,
                format!("unit {unit} block {j} QK-norm + 2-D RoPE (32-wide id grid)"),
            );
            let qb = n.div_ceil(SPATIAL_QUERIES_PER_BLOCK) as u32;
            let args = vec![
                buf("qkv_act"),
                buf("att"),
                i32a(n),
                i32a(dm),
                i32a(dh),
                Arg::F32(scale),
            ];
            self.kernel(
                KernelId::SpatialAttention,
                (qb, d.heads as u32, fr as u32),
                128,
                spatial_shared_bytes(dh),
                args,
                format!("unit {unit} spatial attention, {n} keys per frame"),
            );
        } else {
            let write = pass.kv == Kv::Write;
            let mut args = vec![buf("qkv"), buf("qkv_act")];
            if write {
                args.extend([
                    Arg::Buf("k_cache".into(), slot),
                    Arg::Buf("v_cache".into(), slot),
                ]);
            } else {
                args.extend([Arg::Null, Arg::Null]);
            }
            args.extend(norms);
            args.extend([buf("rope_temporal_cos"), buf("rope_temporal_sin")]);
            args.extend(geom);
            args.extend([i32a(pass.frames), i32a(pass.pos0)]);
            let note = if write {
                "QK-norm + 1-D RoPE, K/V → cache"
            } else {
                "QK-norm + 1-D RoPE"
            };
            self.kernel(
                KernelId::QkNormRopeTemporal,
                grid,
                ROW_BLOCK,
                0,
                args,
                format!("unit {unit} block {j} {note}"),
            );
            // One warp per (sequence, token, head, query frame).
            let warps = pass.batch * n * d.heads * pass.frames;
            let cached = if pass.kv == Kv::Read {
                d.prefix_frames()
            } else {
                0
            };
            let args = vec![
                buf("qkv_act"),
                Arg::Buf("k_cache".into(), slot),
                Arg::Buf("v_cache".into(), slot),
                buf("att"),
                i32a(pass.batch),
                i32a(pass.frames),
                i32a(n),
                i32a(dm),
                i32a(dh),
                i32a(d.heads),
                i32a(cached),
                Arg::F32(scale),
            ];
            self.kernel(
                KernelId::TemporalAttention,
                (blocks_for(warps * 32, ROW_BLOCK), 1, 1),
                ROW_BLOCK,
                0,
                args,
                format!(
                    "unit {unit} causal temporal attention, {cached} cached + ≤ {} pass frames, positions from {}",
                    pass.frames, pass.pos0
                ),
            );
        }
        self.gemm(
            (rows, dm, dm, 1),
            Operand::rows("att", 0, dm),
            w("attn.out_proj.weight"),
            Operand::rows("x", 0, dm),
            Epilogue::BiasAccumulate,
        );
        self.rms_norm(
            rows,
            w("norm2.weight"),
            format!("unit {unit} block {j} norm2"),
        );
        self.gemm(
            (rows, 2 * hid, dm, 1),
            Operand::rows("hn", 0, dm),
            w("ffn.c_fc.weight"),
            Operand::rows("ffn", 0, 2 * hid),
            Epilogue::Bias,
        );
        self.elementwise(
            KernelId::SwiGlu,
            rows * hid,
            vec![buf("ffn"), buf("gated"), i64a(rows), i32a(hid)],
            format!("unit {unit} block {j} SwiGLU"),
        );
        self.gemm(
            (rows, dm, hid, 1),
            Operand::rows("gated", 0, hid),
            w("ffn.c_proj.weight"),
            Operand::rows("x", 0, dm),
            Epilogue::BiasAccumulate,
        );
    }

    fn trunk(&mut self, pass: &Pass) {
        let d = self.d;
        let rows = pass.batch * pass.frames * d.tokens();
        let mid_end = d.units - d.decoder_units;
        for u in 0..d.units {
            if u == d.encoder_units {
                self.ops.push(Op::Copy {
                    dir: CopyDir::DeviceToDevice,
                    src: ("x", 0),
                    dst: ("x_enc", 0),
                    elems: rows * d.width,
                });
            }
            if u == mid_end {
                self.fusion(rows);
            }
            self.st_block(pass, u, 0);
            self.st_block(pass, u, 1);
        }
        if mid_end == d.units {
            self.fusion(rows);
        }
    }

    fn fusion(&mut self, rows: usize) {
        let dm = self.d.width;
        self.elementwise(
            KernelId::FusionConcat,
            rows * 2 * dm,
            vec![
                buf("x_enc"),
                buf("x"),
                buf("fusion_in"),
                i64a(rows),
                i32a(dm),
            ],
            "[x_enc | x] → fusion input".into(),
        );
        self.gemm(
            (rows, dm, 2 * dm, 1),
            Operand::rows("fusion_in", 0, 2 * dm),
            "wm.fusion_proj.weight".into(),
            Operand::rows("x", 0, dm),
            Epilogue::Bias,
        );
    }

    fn decode(&mut self, frames: usize, views: &[String]) {
        let d = self.d;
        let (dm, n, p, f) = (d.width, d.tokens(), d.patches, d.features);
        let kpf = d.latent_per_frame();
        self.rms_norm(frames * n, "wm.ln_f.weight".into(), "ln_f".into());
        for (k, v) in views.iter().enumerate() {
            self.gemm(
                (p, f, dm, frames),
                Operand::batched("hn", k * p * dm, dm, n * dm),
                format!("wm.out_prj.{v}.weight"),
                Operand::batched("vel_lat", k * p * f, f, kpf),
                Epilogue::None,
            );
        }
        self.gemm(
            (frames, d.n_states, dm, 1),
            Operand::rows("hn", d.state_token() * dm, n * dm),
            "wm.out_prj.states.weight".into(),
            Operand::rows("vel_state", 0, d.n_states),
            Epilogue::None,
        );
    }

    fn head(&mut self, name: &str, bt: usize, views: &[String], out: &'static str) {
        let d = self.d;
        let (e, hh, k) = (d.head_embed, d.head_hidden, d.views);
        let zw = (k + 3) * e;
        let p = |s: &str| format!("{name}.net.{s}");
        for (kv, v) in views.iter().enumerate() {
            self.gemm(
                (bt, e, d.features, 1),
                Operand::rows("head_pool", kv * d.features, k * d.features),
                p(&format!("inp_prj.{v}.weight")),
                Operand::rows("head_z_f32", kv * e, zw),
                Epilogue::Bias,
            );
        }
        for (i, (what, inp, width, rows)) in [
            ("states", "head_state", d.n_states, bt),
            ("actions", "head_action", d.n_actions, bt),
            ("task", "head_task_in", d.task_dim, 1),
        ]
        .into_iter()
        .enumerate()
        {
            self.gemm(
                (rows, hh, width, 1),
                Operand::rows(inp, 0, width),
                p(&format!("inp_prj.{what}.c_fc.weight")),
                Operand::rows("head_hid", 0, hh),
                Epilogue::Bias,
            );
            self.gelu(
                "head_hid",
                "head_hid_act",
                rows * hh,
                format!("{name} {what} GELU"),
            );
            let dst = if what == "task" {
                Operand::rows("head_task_e", 0, e)
            } else {
                Operand::rows("head_z_f32", (k + i) * e, zw)
            };
            self.gemm(
                (rows, e, hh, 1),
                Operand::rows("head_hid_act", 0, hh),
                p(&format!("inp_prj.{what}.c_proj.weight")),
                dst,
                Epilogue::Bias,
            );
        }
        self.elementwise(
            KernelId::HeadConcat,
            bt * zw,
            vec![
                buf("head_z_f32"),
                buf("head_task_e"),
                buf("head_z"),
                i32a(bt),
                i32a(zw),
                i32a(e),
                i32a((k + 2) * e),
            ],
            format!("{name}: [parts | task embedding] → z"),
        );
        self.gemm(
            (bt, hh, zw, 1),
            Operand::rows("head_z", 0, zw),
            p("out_prj.c_fc.weight"),
            Operand::rows("head_hid", 0, hh),
            Epilogue::Bias,
        );
        self.gelu(
            "head_hid",
            "head_hid_act",
            bt * hh,
            format!("{name} out GELU"),
        );
        self.gemm(
            (bt, 1, hh, 1),
            Operand::rows("head_hid_act", 0, hh),
            p("out_prj.c_proj.weight"),
            Operand::rows(out, 0, 1),
            Epilogue::Bias,
        );
    }
}

impl LaunchPlan {
    /// The plan of one decision of `shape` for `dims` in `precision`; `views` names the views.
    pub fn new(
        dims: &ModelDims,
        shape: DecisionShape,
        precision: Precision,
        views: &[String],
    ) -> Self {
        let p = match precision {
            Precision::F32 => DType::F32,
            Precision::Bf16 => DType::Bf16,
        };
        let mut b = Builder {
            d: dims,
            p,
            ops: Vec::new(),
        };
        let (kpf, ns, na, tp) = (
            dims.latent_per_frame(),
            dims.n_states,
            dims.n_actions,
            dims.prefix_frames(),
        );
        let (nh, nm) = (dims.n_history, dims.n_memory);
        let (bb, h) = (shape.batch, shape.horizon);
        let t = nh + h;
        let mut off = 0;
        let mut upload_ops = Vec::new();
        for (name, elems) in upload_layout(dims, bb, h, shape.evaluations() + 1) {
            upload_ops.push(Op::Copy {
                dir: CopyDir::HostToDevice,
                src: ("pinned_upload", off),
                dst: (name, 0),
                elems,
            });
            off += elems;
        }
        let upload = Phase {
            kind: PhaseKind::Upload,
            issue: Issue::Direct,
            replays: 1,
            ops: upload_ops,
        };

        let n = bb * t * kpf;
        b.elementwise(
            KernelId::InitRollout,
            n,
            vec![
                buf("ctx_lat"),
                buf("ctx_state"),
                buf("noise_lat"),
                buf("noise_state"),
                buf("roll_lat"),
                buf("roll_state"),
                i32a(bb),
                i32a(h),
                i32a(nh),
                i32a(nm),
                i32a(kpf),
                i32a(ns),
            ],
            "history slots ← context, future slots ← x₀".into(),
        );
        let init_ops = std::mem::take(&mut b.ops);

        let prefix = Pass {
            batch: 1,
            frames: tp,
            pos0: 0,
            kv: Kv::Write,
        };
        b.kernel(
            KernelId::StepReset,
            (1, 1, 1),
            1,
            0,
            vec![buf("step")],
            "step := 0".into(),
        );
        b.elementwise(
            KernelId::StagePrefix,
            tp * kpf,
            vec![
                buf("ctx_lat"),
                buf("ctx_state"),
                buf("hist_actions"),
                buf("st_lat"),
                buf("st_state"),
                buf("st_action"),
                buf("st_tau"),
                i32a(tp),
                i32a(nm),
                i32a(kpf),
                i32a(ns),
                i32a(na),
            ],
            "stage prefix frames (τ = 1, memory action 0)".into(),
        );
        b.embed(&prefix, nm, views);
        b.trunk(&prefix);
        let prefix_ops = std::mem::take(&mut b.ops);

        let fut = Pass {
            batch: bb,
            frames: h,
            pos0: tp,
            kv: Kv::Read,
        };
        b.elementwise(
            KernelId::StageFuture,
            bb * h * kpf,
            vec![
                buf("roll_lat"),
                buf("roll_state"),
                buf("cand_actions"),
                buf("schedule"),
                buf("step"),
                buf("st_lat"),
                buf("st_state"),
                buf("st_action"),
                buf("st_tau"),
                i32a(bb),
                i32a(h),
                i32a(nh),
                i32a(kpf),
                i32a(ns),
                i32a(na),
            ],
            "stage future frames, τ = schedule[step]".into(),
        );
        b.embed(&fut, 0, views);
        b.trunk(&fut);
        b.decode(bb * h, views);
        b.elementwise(
            KernelId::Euler,
            bb * h * (kpf + ns),
            vec![
                buf("roll_lat"),
                buf("roll_state"),
                buf("vel_lat"),
                buf("vel_state"),
                buf("schedule"),
                buf("step"),
                i32a(bb),
                i32a(h),
                i32a(nh),
                i32a(kpf),
                i32a(ns),
            ],
            "x += v·(τ' − τ) where τ changes".into(),
        );
        b.kernel(
            KernelId::StepAdvance,
            (1, 1, 1),
            1,
            0,
            vec![buf("step")],
            "step += 1".into(),
        );
        let step_ops = std::mem::take(&mut b.ops);

        let bt = bb * t;
        let pool_threads = (bt * dims.views * dims.features)
            .max(bt * ns.max(na))
            .max(dims.task_dim);
        b.elementwise(
            KernelId::PoolPatches,
            pool_threads,
            vec![
                buf("roll_lat"),
                buf("roll_state"),
                buf("hist_actions"),
                buf("cand_actions"),
                buf("task"),
                buf("head_pool"),
                buf("head_state"),
                buf("head_action"),
                buf("head_task_in"),
                i32a(bt),
                i32a(t),
                i32a(nh),
                i32a(h),
                i32a(dims.views),
                i32a(dims.patches),
                i32a(dims.features),
                i32a(ns),
                i32a(na),
                i32a(dims.task_dim),
            ],
            "patch means, states, actions → head inputs".into(),
        );
        b.head("rm", bt, views, "rewards");
        b.head("critic", bt, views, "values");
        b.kernel(
            KernelId::Advantage,
            (1, 1, 1),
            bb.next_power_of_two().max(32) as u32,
            0,
            vec![
                buf("rewards"),
                buf("values"),
                buf("advantages"),
                i32a(bb),
                i32a(t),
                i32a(nh),
                i32a(h),
                Arg::F64(dims.discount),
            ],
            "advantage per candidate (f64 sum)".into(),
        );
        let head_ops = std::mem::take(&mut b.ops);

        let mut off = 0;
        let mut download_ops = Vec::new();
        for (name, elems) in [("rewards", bt), ("values", bt), ("advantages", bb)] {
            download_ops.push(Op::Copy {
                dir: CopyDir::DeviceToHost,
                src: (name, 0),
                dst: ("pinned_download", off),
                elems,
            });
            off += elems;
        }
        let graph = |kind, replays, ops| Phase {
            kind,
            issue: Issue::Graph,
            replays,
            ops,
        };
        Self {
            shape,
            precision,
            phases: vec![
                upload,
                graph(PhaseKind::Init, 1, init_ops),
                graph(PhaseKind::Prefix, 1, prefix_ops),
                graph(PhaseKind::Step, shape.evaluations(), step_ops),
                graph(PhaseKind::Heads, 1, head_ops),
                Phase {
                    kind: PhaseKind::Download,
                    issue: Issue::Direct,
                    replays: 1,
                    ops: download_ops,
                },
            ],
        }
    }

    /// The phase of `kind`.
    pub fn phase(&self, kind: PhaseKind) -> &Phase {
        self.phases
            .iter()
            .find(|p| p.kind == kind)
            .expect("every plan has all phases")
    }

    /// Every GEMM with how often it runs per decision.
    pub fn gemms(&self) -> impl Iterator<Item = (&Gemm, usize)> {
        self.phases.iter().flat_map(|p| {
            p.ops.iter().filter_map(move |o| match o {
                Op::Gemm(g) => Some((g, p.replays)),
                _ => None,
            })
        })
    }

    /// GEMM FLOP per decision.
    pub fn gemm_flops(&self) -> f64 {
        self.gemms().map(|(g, r)| g.flops() * r as f64).sum()
    }

    /// Distinct GEMM shapes, largest FLOP share first: the first is the roofline's shape.
    pub fn gemm_shapes(&self) -> Vec<ShapeEntry> {
        shape_list(self.gemms())
    }

    /// Launches (kernels + GEMMs + copies) per decision, and of those how many are replayed
    /// from graphs.
    pub fn launch_counts(&self) -> (usize, usize) {
        let mut all = 0;
        let mut graphed = 0;
        for p in &self.phases {
            let n = p.ops.len() * p.replays;
            all += n;
            if p.issue == Issue::Graph {
                graphed += n;
            }
        }
        (all, graphed)
    }
}
