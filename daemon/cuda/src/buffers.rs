//! The device buffer plan: every allocation the backend makes, sized once at start from the model
//! dimensions, the planner maxima and the precision. A decision allocates nothing; passes with a
//! smaller B or h use prefixes of these buffers.
//!
//! Row counts: a pass holds at most `max_frames = max(Tp, B_max · h_max)` frames (the batch-1
//! prefix pass or the future pass of all candidates), i.e. `rows = max_frames · N` token rows.

use crate::dims::{Maxima, ModelDims, Precision, MAX_TEMPORAL_POSITIONS, WM_MLP_HIDDEN};
use crate::weights::weight_specs;

/// Every device allocation starts on this boundary (cuBLASLt and vector loads want ≥ 16 B;
/// 256 B is what `cudaMalloc` guarantees, and what sub-allocations keep).
pub const ALIGN_BYTES: usize = 256;

/// Element type of a buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DType {
    /// IEEE f32.
    F32,
    /// bfloat16 (stored as u16 bits).
    Bf16,
    /// u32 (the graph's step counter).
    U32,
}

impl DType {
    /// Bytes per element.
    pub fn bytes(self) -> usize {
        match self {
            Self::F32 | Self::U32 => 4,
            Self::Bf16 => 2,
        }
    }
}

/// Which budget a buffer counts against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BufferKind {
    /// Model weights (one arena).
    Weights,
    /// Per-pass activations (residual stream, qkv, FFN, attention output, staging of one pass).
    Activations,
    /// Temporal K/V of the shared batch-1 prefix, every unit.
    KvCache,
    /// Per-candidate sampler state, noise, velocities and head scratch.
    Latents,
    /// RoPE tables, the schedule matrix and the step counter.
    Tables,
    /// Page-locked host memory for the uploads and downloads of one decision.
    PinnedHost,
}

/// One allocation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BufferSpec {
    /// Name (the launch plan refers to buffers by it).
    pub name: String,
    /// Budget.
    pub kind: BufferKind,
    /// Element type.
    pub dtype: DType,
    /// Elements.
    pub elems: usize,
}

impl BufferSpec {
    /// Bytes of the data.
    pub fn bytes(&self) -> usize {
        self.elems * self.dtype.bytes()
    }
    /// Bytes the allocation occupies (rounded up to [`ALIGN_BYTES`]).
    pub fn padded_bytes(&self) -> usize {
        self.bytes().div_ceil(ALIGN_BYTES) * ALIGN_BYTES
    }
}

/// All allocations of one backend instance.
#[derive(Debug, Clone, PartialEq)]
pub struct BufferPlan {
    /// Model dimensions planned for.
    pub dims: ModelDims,
    /// Maxima planned for.
    pub maxima: Maxima,
    /// Precision planned for.
    pub precision: Precision,
    /// Every buffer, weights first (one entry per tensor, sub-allocated in the weight arena).
    pub buffers: Vec<BufferSpec>,
}

impl BufferPlan {
    /// Plan for `dims` at `maxima` in `precision`; `views` names the camera views (weight names).
    pub fn new(dims: &ModelDims, maxima: Maxima, precision: Precision, views: &[&str]) -> Self {
        let mut b = Vec::new();
        let p = match precision {
            Precision::F32 => DType::F32,
            Precision::Bf16 => DType::Bf16,
        };
        for w in weight_specs(dims, views) {
            b.push(BufferSpec {
                dtype: w.dtype(precision),
                elems: w.elems(),
                name: w.name,
                kind: BufferKind::Weights,
            });
        }
        let mut add = |name: &str, kind, dtype, elems| {
            b.push(BufferSpec {
                name: name.to_string(),
                kind,
                dtype,
                elems,
            })
        };
        let (d, n, hid, kpf) = (
            dims.width,
            dims.tokens(),
            dims.ffn_hidden,
            dims.latent_per_frame(),
        );
        let (ns, na, tp) = (dims.n_states, dims.n_actions, dims.prefix_frames());
        let (bm, hm) = (maxima.batch, maxima.horizon);
        let frames = max_frames(dims, &maxima);
        let rows = frames * n;
        use BufferKind::*;
        use DType::{F32, U32};
        // Activations of one pass.
        add("x", Activations, F32, rows * d);
        add("x_enc", Activations, F32, rows * d);
        add("hn", Activations, p, rows * d);
        add("qkv", Activations, F32, rows * 3 * d);
        add("qkv_act", Activations, p, rows * 3 * d);
        add("att", Activations, p, rows * d);
        add("ffn", Activations, F32, rows * 2 * hid);
        add("gated", Activations, p, rows * hid);
        add("fusion_in", Activations, p, rows * 2 * d);
        add("st_lat", Activations, p, frames * kpf);
        add("st_state", Activations, p, frames * ns);
        add("st_action", Activations, p, frames * na);
        add("st_tau", Activations, F32, frames);
        add("emb_hid", Activations, F32, frames * 2 * WM_MLP_HIDDEN);
        add("emb_hid_act", Activations, p, frames * 2 * WM_MLP_HIDDEN);
        // K/V of the prefix (batch 1), after QK-norm and temporal RoPE, read by every candidate.
        add("k_cache", KvCache, p, dims.units * tp * n * d);
        add("v_cache", KvCache, p, dims.units * tp * n * d);
        // Per-candidate state, T = n_h + h frames.
        let t = dims.n_history + hm;
        let bt = bm * t;
        let (e, hh, k) = (dims.head_embed, dims.head_hidden, dims.views);
        add("ctx_lat", Latents, F32, tp * kpf);
        add("ctx_state", Latents, F32, tp * ns);
        add("hist_actions", Latents, F32, dims.n_history * na);
        add("task", Latents, F32, dims.task_dim);
        add("cand_actions", Latents, F32, bm * hm * na);
        add("noise_lat", Latents, F32, bm * hm * kpf);
        add("noise_state", Latents, F32, bm * hm * ns);
        add("roll_lat", Latents, F32, bt * kpf);
        add("roll_state", Latents, F32, bt * ns);
        add("vel_lat", Latents, F32, bm * hm * kpf);
        add("vel_state", Latents, F32, bm * hm * ns);
        add("head_pool", Latents, p, bt * k * dims.features);
        add("head_state", Latents, p, bt * ns);
        add("head_action", Latents, p, bt * na);
        add("head_task_in", Latents, p, dims.task_dim);
        add("head_z_f32", Latents, F32, bt * (k + 3) * e);
        add("head_z", Latents, p, bt * (k + 3) * e);
        add("head_hid", Latents, F32, bt * hh);
        add("head_hid_act", Latents, p, bt * hh);
        add("head_task_e", Latents, F32, e);
        add("rewards", Latents, F32, bt);
        add("values", Latents, F32, bt);
        add("advantages", Latents, F32, bm);
        // Tables.
        let half = dims.head_dim / 2;
        add("rope_spatial_cos", Tables, F32, dims.patches * half);
        add("rope_spatial_sin", Tables, F32, dims.patches * half);
        add(
            "rope_temporal_cos",
            Tables,
            F32,
            MAX_TEMPORAL_POSITIONS * half,
        );
        add(
            "rope_temporal_sin",
            Tables,
            F32,
            MAX_TEMPORAL_POSITIONS * half,
        );
        add("schedule", Tables, F32, maxima.schedule_rows() * hm);
        add("step", Tables, U32, 1);
        // Pinned host staging: one upload of the decision's inputs, one download of its scores.
        let upload: usize = upload_layout(dims, bm, hm, maxima.schedule_rows())
            .iter()
            .map(|(_, n)| n)
            .sum();
        add("pinned_upload", PinnedHost, F32, upload);
        add("pinned_download", PinnedHost, F32, 2 * bt + bm);
        Self {
            dims: dims.clone(),
            maxima,
            precision,
            buffers: b,
        }
    }

    /// Padded bytes of one kind.
    pub fn bytes(&self, kind: BufferKind) -> usize {
        self.buffers
            .iter()
            .filter(|b| b.kind == kind)
            .map(BufferSpec::padded_bytes)
            .sum()
    }

    /// Data bytes of one kind (before padding).
    pub fn data_bytes(&self, kind: BufferKind) -> usize {
        self.buffers
            .iter()
            .filter(|b| b.kind == kind)
            .map(BufferSpec::bytes)
            .sum()
    }

    /// Padded device bytes (everything but the pinned host staging).
    pub fn device_bytes(&self) -> usize {
        self.buffers
            .iter()
            .filter(|b| b.kind != BufferKind::PinnedHost)
            .map(BufferSpec::padded_bytes)
            .sum()
    }

    /// The buffer called `name`.
    pub fn get(&self, name: &str) -> Option<&BufferSpec> {
        self.buffers.iter().find(|b| b.name == name)
    }

    /// One line per kind and the device total, in MiB.
    pub fn summary(&self) -> String {
        use BufferKind::*;
        let mib = |b: usize| b as f64 / (1024.0 * 1024.0);
        let mut s = String::new();
        for k in [Weights, Activations, KvCache, Latents, Tables, PinnedHost] {
            s.push_str(&format!("{k:?}: {:.1} MiB\n", mib(self.bytes(k))));
        }
        s.push_str(&format!(
            "device total: {:.1} MiB\n",
            mib(self.device_bytes())
        ));
        s
    }
}

/// The decision's inputs in the pinned upload block, in order: (device buffer, f32 elements) for
/// B candidates, h imagined frames and `schedule_rows` rows of the schedule matrix [rows][h].
pub fn upload_layout(
    dims: &ModelDims,
    batch: usize,
    horizon: usize,
    schedule_rows: usize,
) -> [(&'static str, usize); 8] {
    let (kpf, ns, na, tp) = (
        dims.latent_per_frame(),
        dims.n_states,
        dims.n_actions,
        dims.prefix_frames(),
    );
    [
        ("ctx_lat", tp * kpf),
        ("ctx_state", tp * ns),
        ("hist_actions", dims.n_history * na),
        ("task", dims.task_dim),
        ("cand_actions", batch * horizon * na),
        ("noise_lat", batch * horizon * kpf),
        ("noise_state", batch * horizon * ns),
        ("schedule", schedule_rows * horizon),
    ]
}

/// Frames in the largest pass: the batch-1 prefix or all candidates' future frames.
pub fn max_frames(dims: &ModelDims, maxima: &Maxima) -> usize {
    dims.prefix_frames().max(maxima.batch * maxima.horizon)
}
