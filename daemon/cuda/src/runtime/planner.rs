//! [`CudaPlanner`]: the device path of one decision, set up once, replayed per decision.

use std::collections::HashMap;
use std::ffi::c_void;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use cudarc::driver::{
    result, sys, CudaContext, CudaEvent, CudaFunction, CudaGraph, CudaModule, CudaStream,
};
use cudarc::nvrtc::{compile_ptx_with_opts, CompileOptions};

use super::device::DeviceBuffers;
use super::lt::{LtHandle, PreparedGemm};
use super::{drv, probe, CudaError, DeviceInfo};
use crate::buffers::{upload_layout, BufferPlan};
use crate::dims::{Maxima, ModelDims, Precision, MAX_TEMPORAL_POSITIONS};
use crate::kernels::{nvrtc_options, source, KernelId};
use crate::launch::{Arg, CopyDir, DecisionShape, LaunchPlan, Op, Phase, PhaseKind};

/// Everything fixed at start.
#[derive(Debug, Clone)]
pub struct PlannerSetup {
    /// Model dimensions.
    pub dims: ModelDims,
    /// View names in token order (weight names).
    pub views: Vec<String>,
    /// Planner maxima; graphs are captured for every B ≤ `maxima.batch` at h = `maxima.horizon`.
    pub maxima: Maxima,
    /// Precision.
    pub precision: Precision,
    /// The CPU model's spatial RoPE table (cos, sin), [P][d_h/2] each (one implementation of the
    /// 32-wide id-grid quirk: the CPU's).
    pub rope_spatial: (Vec<f32>, Vec<f32>),
    /// The CPU model's temporal RoPE table (cos, sin), [256][d_h/2] each.
    pub rope_temporal: (Vec<f32>, Vec<f32>),
}

/// One decision's inputs (normalised; layouts as the CPU's `PlanInputs`), plus the noise and
/// the schedule the CPU sampler code produced.
#[derive(Debug, Clone, Copy)]
pub struct DecisionInputs<'a> {
    /// Memory latents [M][K][P][F].
    pub memory_latents: &'a [f32],
    /// Memory states [M][n_s].
    pub memory_states: &'a [f32],
    /// History latents [n_h][K][P][F].
    pub history_latents: &'a [f32],
    /// History states [n_h][n_s].
    pub history_states: &'a [f32],
    /// History actions [n_h][n_a].
    pub history_actions: &'a [f32],
    /// Task vector [task_dim].
    pub task: &'a [f32],
    /// Candidate actions [B][h][n_a].
    pub candidate_actions: &'a [f32],
    /// x₀ of the future latents [B][h][K·P·F].
    pub noise_latents: &'a [f32],
    /// x₀ of the future states [B][h][n_s].
    pub noise_states: &'a [f32],
    /// Schedule matrix [S + w·(h − 1) + 1][h].
    pub schedule: &'a [f32],
    /// Candidates B.
    pub batch: usize,
    /// Network evaluations S + w·(h − 1).
    pub evaluations: usize,
}

/// Scores of the last decision (views of pinned host memory).
#[derive(Debug)]
pub struct DecisionScores<'a> {
    /// Rewards [B][n_h + h].
    pub rewards: &'a [f32],
    /// Critic values [B][n_h + h].
    pub values: &'a [f32],
    /// Advantages [B].
    pub advantages: &'a [f32],
}

struct BatchGraphs {
    init: CudaGraph,
    step: CudaGraph,
    heads: CudaGraph,
}

/// The CUDA planner. Owns its context, stream, buffers, module, matmuls and graphs.
pub struct CudaPlanner {
    setup: PlannerSetup,
    info: DeviceInfo,
    plan: BufferPlan,
    ctx: Arc<CudaContext>,
    stream: Arc<CudaStream>,
    _module: Arc<CudaModule>,
    functions: HashMap<KernelId, CudaFunction>,
    // Field order is drop order: graphs before the matmuls and buffers they reference.
    prefix: Option<CudaGraph>,
    batches: Vec<BatchGraphs>,
    gemms: Vec<PreparedGemm>,
    lt: LtHandle,
    bufs: DeviceBuffers,
    events: [CudaEvent; 2],
}

// SAFETY: the planner is used by one thread at a time (`&mut self` for every device call), and
// every method that calls the driver binds the context to the calling thread first; CUDA driver
// objects (context, stream, graphs, cuBLASLt descriptors) may be used from any thread under
// those conditions. This lets the daemon build it at start and move it to its compute thread.
unsafe impl Send for CudaPlanner {}

impl CudaPlanner {
    /// Probes the device, allocates the whole buffer plan, uploads `weight(name)` for every
    /// tensor of the plan plus the tables, compiles the kernels, prepares every matmul and
    /// captures the graphs. Allocates; call before the hot path.
    pub fn new(
        setup: PlannerSetup,
        weight: &dyn Fn(&str) -> Option<Vec<f32>>,
    ) -> Result<Self, CudaError> {
        setup.dims.validate()?;
        setup.maxima.validate(&setup.dims)?;
        let info = probe()?;
        let ctx = CudaContext::new(0).map_err(drv)?;
        // One stream, raw pointers: cudarc's per-buffer event tracking is not used.
        // SAFETY: no CudaSlice of this context is shared across streams.
        unsafe { ctx.disable_event_tracking() };
        let stream = ctx.new_stream().map_err(drv)?;
        let views: Vec<&str> = setup.views.iter().map(String::as_str).collect();
        let plan = BufferPlan::new(&setup.dims, setup.maxima, setup.precision, &views);
        let (free, _) = ctx.mem_get_info().map_err(drv)?;
        if plan.device_bytes() > free {
            return Err(CudaError::OutOfMemory {
                need: plan.device_bytes(),
                free,
            });
        }
        let bufs = DeviceBuffers::allocate(&plan)?;
        for spec in crate::weights::weight_specs(&setup.dims, &views) {
            let values = weight(&spec.name).ok_or_else(|| CudaError::Weight {
                name: spec.name.clone(),
                why: "missing".into(),
            })?;
            bufs.upload_f32(&spec.name, &values)?;
        }
        bufs.upload_f32("rope_spatial_cos", &setup.rope_spatial.0)?;
        bufs.upload_f32("rope_spatial_sin", &setup.rope_spatial.1)?;
        let half = setup.dims.head_dim / 2;
        for (name, t) in [
            ("rope_temporal_cos", &setup.rope_temporal.0),
            ("rope_temporal_sin", &setup.rope_temporal.1),
        ] {
            if t.len() != MAX_TEMPORAL_POSITIONS * half {
                return Err(CudaError::Weight {
                    name: name.into(),
                    why: format!(
                        "{} values, expected {}",
                        t.len(),
                        MAX_TEMPORAL_POSITIONS * half
                    ),
                });
            }
            bufs.upload_f32(name, t)?;
        }

        let (major, minor) = info.compute_capability;
        let arch = format!("compute_{major}{minor}");
        let opts = CompileOptions {
            options: nvrtc_options(setup.precision, &arch),
            name: Some(format!("weaver_{}.cu", setup.precision.suffix())),
            ..Default::default()
        };
        let ptx = compile_ptx_with_opts(source(setup.precision), opts)
            .map_err(|e| CudaError::Nvrtc(format!("{e:?}")))?;
        let module = ctx.load_module(ptx).map_err(drv)?;
        let mut functions = HashMap::new();
        for k in KernelId::ALL {
            let f = module
                .load_function(&k.symbol(setup.precision))
                .map_err(drv)?;
            functions.insert(k, f);
        }
        let lt = LtHandle::new()?;
        let events = [
            ctx.new_event(None).map_err(drv)?,
            ctx.new_event(None).map_err(drv)?,
        ];
        let mut me = Self {
            setup,
            info,
            plan,
            ctx,
            stream,
            _module: module,
            functions,
            prefix: None,
            batches: Vec::new(),
            gemms: Vec::new(),
            lt,
            bufs,
            events,
        };
        for b in 1..=me.setup.maxima.batch {
            let lp = me.launch_plan(b);
            if b == 1 {
                me.prefix = Some(me.capture(lp.phase(PhaseKind::Prefix))?);
            }
            let init = me.capture(lp.phase(PhaseKind::Init))?;
            let step = me.capture(lp.phase(PhaseKind::Step))?;
            let heads = me.capture(lp.phase(PhaseKind::Heads))?;
            me.batches.push(BatchGraphs { init, step, heads });
        }
        for g in me.batches.iter().flat_map(|b| [&b.init, &b.step, &b.heads]) {
            g.upload().map_err(drv)?;
        }
        me.stream.synchronize().map_err(drv)?;
        Ok(me)
    }

    /// The device found at start.
    pub fn device(&self) -> &DeviceInfo {
        &self.info
    }

    /// The buffer plan allocated at start.
    pub fn buffer_plan(&self) -> &BufferPlan {
        &self.plan
    }

    /// The launch plan of a decision with `batch` candidates at the planner horizon.
    pub fn launch_plan(&self, batch: usize) -> LaunchPlan {
        let m = self.setup.maxima;
        LaunchPlan::new(
            &self.setup.dims,
            DecisionShape {
                batch,
                horizon: m.horizon,
                steps: m.steps,
                stagger: m.stagger,
            },
            self.setup.precision,
            &self.setup.views,
        )
    }

    fn capture(&mut self, phase: &Phase) -> Result<CudaGraph, CudaError> {
        self.stream
            .begin_capture(sys::CUstreamCaptureMode::CU_STREAM_CAPTURE_MODE_THREAD_LOCAL)
            .map_err(drv)?;
        let issued = self.issue(phase);
        let graph = self
            .stream
            .end_capture(sys::CUgraphInstantiate_flags(0))
            .map_err(drv)?;
        issued?;
        graph.ok_or_else(|| CudaError::Driver("empty graph capture".into()))
    }

    /// Enqueues the phase's ops (inside a capture at start).
    fn issue(&mut self, phase: &Phase) -> Result<(), CudaError> {
        let cu_stream = self.stream.cu_stream();
        for op in &phase.ops {
            match op {
                Op::Kernel(k) => {
                    let mut values: Vec<u64> = Vec::with_capacity(k.args.len());
                    for a in &k.args {
                        values.push(match a {
                            Arg::Buf(name, off) => self.bufs.addr(name, *off)?,
                            Arg::Null => 0,
                            Arg::I32(v) => *v as u32 as u64,
                            Arg::I64(v) => *v as u64,
                            Arg::F32(v) => v.to_bits() as u64,
                            Arg::F64(v) => v.to_bits(),
                        });
                    }
                    // The driver reads sizeof(param) bytes at each address: the low bytes of
                    // each little-endian u64 for the 4-byte int/float parameters.
                    let mut params: Vec<*mut c_void> = values
                        .iter_mut()
                        .map(|v| v as *mut u64 as *mut c_void)
                        .collect();
                    let f = &self.functions[&k.kernel];
                    // SAFETY: params match the kernel's signature (tested against the source);
                    // every pointer is a live buffer of the plan.
                    unsafe {
                        sys::cuLaunchKernel(
                            f.cu_function(),
                            k.grid.0,
                            k.grid.1,
                            k.grid.2,
                            k.block,
                            1,
                            1,
                            k.shared_bytes,
                            cu_stream,
                            params.as_mut_ptr(),
                            std::ptr::null_mut(),
                        )
                        .result()
                        .map_err(drv)?;
                    }
                }
                Op::Gemm(g) => {
                    let prepared = PreparedGemm::new(&self.lt, g, &self.bufs)?;
                    prepared.launch(&self.lt, cu_stream)?;
                    self.gemms.push(prepared);
                }
                Op::Copy {
                    dir: CopyDir::DeviceToDevice,
                    src,
                    dst,
                    elems,
                } => {
                    let (s, d) = (self.bufs.addr(src.0, src.1)?, self.bufs.addr(dst.0, dst.1)?);
                    // SAFETY: both ranges lie inside their buffers (tested).
                    unsafe { result::memcpy_dtod_async(d, s, elems * 4, cu_stream) }
                        .map_err(drv)?;
                }
                Op::Copy { .. } => {
                    return Err(CudaError::Driver(
                        "host copies are issued directly, not captured".into(),
                    ))
                }
            }
        }
        Ok(())
    }

    /// One decision. No allocation: pinned staging, async copies, graph replays. Checks
    /// `cancel` before the prefix and before every step; at most two steps are in flight.
    pub fn decide(
        &mut self,
        inp: &DecisionInputs<'_>,
        cancel: &AtomicBool,
    ) -> Result<DecisionScores<'_>, CudaError> {
        self.ctx.bind_to_thread().map_err(drv)?;
        let d = &self.setup.dims;
        let m = self.setup.maxima;
        let (kpf, ns, na, h) = (d.latent_per_frame(), d.n_states, d.n_actions, m.horizon);
        let b = inp.batch;
        if b == 0 || b > m.batch {
            return Err(CudaError::Input {
                what: "batch (1 ..= maxima.batch)",
                expected: m.batch,
                got: b,
            });
        }
        let rows = inp.evaluations + 1;
        if rows > m.schedule_rows() {
            return Err(CudaError::Input {
                what: "schedule rows (S + w·(h − 1) + 1 ≤ the maxima's)",
                expected: m.schedule_rows(),
                got: rows,
            });
        }
        let check = |what, got: &[f32], expected: usize| {
            if got.len() == expected {
                Ok(())
            } else {
                Err(CudaError::Input {
                    what,
                    expected,
                    got: got.len(),
                })
            }
        };
        check("memory_latents", inp.memory_latents, d.n_memory * kpf)?;
        check("memory_states", inp.memory_states, d.n_memory * ns)?;
        check("history_latents", inp.history_latents, d.n_history * kpf)?;
        check("history_states", inp.history_states, d.n_history * ns)?;
        check("history_actions", inp.history_actions, d.n_history * na)?;
        check("task", inp.task, d.task_dim)?;
        check("candidate_actions", inp.candidate_actions, b * h * na)?;
        check("noise_latents", inp.noise_latents, b * h * kpf)?;
        check("noise_states", inp.noise_states, b * h * ns)?;
        check("schedule", inp.schedule, rows * h)?;
        let layout = upload_layout(d, b, h, rows);
        {
            let pinned = self.bufs.pinned_mut("pinned_upload");
            let mut off = 0;
            let parts: [&[&[f32]]; 8] = [
                &[inp.memory_latents, inp.history_latents],
                &[inp.memory_states, inp.history_states],
                &[inp.history_actions],
                &[inp.task],
                &[inp.candidate_actions],
                &[inp.noise_latents],
                &[inp.noise_states],
                &[inp.schedule],
            ];
            for group in parts {
                for s in group {
                    pinned[off..off + s.len()].copy_from_slice(s);
                    off += s.len();
                }
            }
        }
        let cu_stream = self.stream.cu_stream();
        let pinned = self.bufs.addr("pinned_upload", 0)?;
        let mut off = 0;
        for (name, elems) in layout {
            let dst = self.bufs.addr(name, 0)?;
            // SAFETY: pinned source and device destination both hold `elems` f32.
            unsafe {
                sys::cuMemcpyHtoDAsync_v2(
                    dst,
                    (pinned as usize + off * 4) as *const c_void,
                    elems * 4,
                    cu_stream,
                )
                .result()
                .map_err(drv)?;
            }
            off += elems;
        }
        let graphs = &self.batches[b - 1];
        graphs.init.launch().map_err(drv)?;
        if cancel.load(Ordering::Relaxed) {
            self.stream.synchronize().map_err(drv)?;
            return Err(CudaError::Cancelled);
        }
        self.prefix
            .as_ref()
            .expect("captured at start")
            .launch()
            .map_err(drv)?;
        for step in 0..inp.evaluations {
            if step >= 2 {
                self.events[step % 2].synchronize().map_err(drv)?;
            }
            if cancel.load(Ordering::Relaxed) {
                self.stream.synchronize().map_err(drv)?;
                return Err(CudaError::Cancelled);
            }
            graphs.step.launch().map_err(drv)?;
            self.events[step % 2].record(&self.stream).map_err(drv)?;
        }
        graphs.heads.launch().map_err(drv)?;
        let t = d.n_history + h;
        let download = self.bufs.addr("pinned_download", 0)?;
        let mut off = 0;
        for (name, elems) in [("rewards", b * t), ("values", b * t), ("advantages", b)] {
            let src = self.bufs.addr(name, 0)?;
            // SAFETY: device source and pinned destination both hold `elems` f32.
            unsafe {
                sys::cuMemcpyDtoHAsync_v2(
                    (download as usize + off * 4) as *mut c_void,
                    src,
                    elems * 4,
                    cu_stream,
                )
                .result()
                .map_err(drv)?;
            }
            off += elems;
        }
        self.stream.synchronize().map_err(drv)?;
        let out = self.bufs.pinned_mut("pinned_download");
        let (rewards, rest) = out.split_at(b * t);
        let (values, rest) = rest.split_at(b * t);
        Ok(DecisionScores {
            rewards,
            values,
            advantages: &rest[..b],
        })
    }

    /// The context (for the bench's roofline GEMM).
    pub fn context(&self) -> &Arc<CudaContext> {
        &self.ctx
    }
}
