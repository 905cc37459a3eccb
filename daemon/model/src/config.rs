//! Typed model configuration, parsed from the reference `config.yaml` layout.
//!
//! Two types, as in candle: [`ConfigFile`] mirrors the YAML (optional keys stay `Option`),
//! [`ModelConfig`] is resolved, validated and has no `Option`s. Every default is stated once,
//! in [`ConfigFile::resolve`], with the reference default it copies.

use serde::{Deserialize, Serialize};
/// The one rule for where the reference namespace sits in a `config.yaml` (shared with the
/// converter and the daemon).
pub use weaver_checkpoint::config::namespace_mut;

use super::error::ConfigError;

/// Channels of the SD3 VAE latent; fixed by the image encoder, not by `config.yaml`.
pub const VAE_LATENT_CHANNELS: usize = 16;
/// Spatial down-sampling of the SD3 VAE.
pub const VAE_DOWNSAMPLE: usize = 8;
/// Rows of the temporal RoPE table (`max_T` in the reference); bounds the sequence length in frames.
pub const MAX_TEMPORAL_POSITIONS: usize = 256;
/// The reference's 2-D RoPE grid is at least this wide (`max(grid_h, grid_w, 32)`).
pub const MIN_ROPE_GRID: usize = 32;
/// Hidden width of the world model's state/action MLPs (hard-coded 512 in the reference).
pub const WM_MLP_HIDDEN: usize = 512;

// Port limits on what `config.yaml` may ask for. Each lies well above the released model
// (reference §3.7/§10.3: width 1536, 16 units, head MLPs 512 wide, 2 views, 8 state and action
// dims); they exist so that a typo or a crafted file cannot size a weight list, a RoPE table or
// a workspace beyond anything a plausible model needs, and so that every product of them fits
// a `usize` without a check at each use.

/// Largest model width D (`model.n_embed`; released 1536).
pub const MAX_WIDTH: usize = 8192;
/// Largest number of BlockCausalDynamics units (`model.n_layers` / 2; released 16).
pub const MAX_UNITS: usize = 64;
/// Largest reward/critic MLP hidden width (`model.n_hidden`; released 512).
pub const MAX_HEAD_HIDDEN: usize = 8192;
/// Largest number of camera views (`dataset.img_keys`; released 2).
pub const MAX_VIEWS: usize = 8;
/// Largest state or action dimension (`dataset.n_states`, `dataset.n_actions`; released 8).
pub const MAX_STATE_ACTION_DIMS: usize = 1024;
/// Largest number of denoising steps (`model.val_steps`); the planner refuses more per call.
pub const MAX_DENOISE_STEPS: usize = 1 << 16;
/// Largest stagger width (`inference.pyramid_stagger_width`); the planner refuses more per call.
pub const MAX_STAGGER_WIDTH: usize = 1 << 16;

/// Largest patch pooling `im_encoder.spatial_size` (released 2; F = 16 · s² ≤ 4096).
pub const MAX_SPATIAL_SIZE: usize = 16;
/// Largest image side in `dataset.image_size` [px] (released 192 × 320).
pub const MAX_IMAGE_SIDE_PX: usize = 8192;
/// Largest patch count per view P (released 240); P sizes the spatial RoPE table.
pub const MAX_PATCHES: usize = 4096;
/// Largest latent size per view P · F (released 240 · 64 = 15 360).
pub const MAX_LATENT_PER_VIEW: usize = 1 << 20;

/// Largest reward/critic embedding width E accepted from a weights file (the released heads
/// use 1536, the model width); E sizes the heads' concat buffers.
pub const MAX_HEAD_EMBED: usize = 8192;
/// Largest task-vector length accepted from a weights file (CLIP ViT-L/14 gives 768).
pub const MAX_TASK_DIM: usize = 8192;

/// Largest memory stride `t_memory` accepted [frames]: the daemon's context ring holds
/// M · t_memory frames, so the stride sizes memory at start.
pub const MAX_MEMORY_STRIDE: usize = 256;

/// The reference's camera views in the order its planner forces (`dataset.img_keys`).
pub const REFERENCE_VIEWS: [&str; 2] = ["wrist_left", "exterior_1_left"];

/// The names `inference.pyramid_schedule` takes.
pub const SCHEDULE_NAMES: [&str; 4] = ["linear", "cosine", "power", "sigmoid"];

/// Flow-time schedule shape (`inference.pyramid_schedule`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum ScheduleKind {
    /// τ = 1 − u.
    Linear,
    /// τ = cos(u·π/2).
    Cosine,
    /// τ = (1 − u)^p.
    Power {
        /// Exponent `pyramid_schedule_power`.
        power: f64,
    },
    /// Normalised logistic in u.
    Sigmoid {
        /// `pyramid_schedule_steepness`.
        steepness: f64,
        /// `pyramid_schedule_center`.
        center: f64,
    },
}

impl ScheduleKind {
    /// Why the parameters give no usable schedule, if they do not: a power ≤ 0 makes τ = 1 on
    /// every row (no Euler step ever runs, and noise is scored as clean frames), a steepness of 0
    /// makes the normalised logistic 0/0, and a non-finite parameter gives NaN flow times.
    pub fn check(self) -> Result<(), (&'static str, f64, &'static str)> {
        match self {
            Self::Linear | Self::Cosine => Ok(()),
            Self::Power { power } if !(power.is_finite() && power > 0.0) => Err((
                "inference.pyramid_schedule_power",
                power,
                "must be finite and > 0",
            )),
            Self::Sigmoid { steepness, .. } if !(steepness.is_finite() && steepness != 0.0) => {
                Err((
                    "inference.pyramid_schedule_steepness",
                    steepness,
                    "must be finite and non-zero",
                ))
            }
            Self::Sigmoid { center, .. } if !center.is_finite() => Err((
                "inference.pyramid_schedule_center",
                center,
                "must be finite",
            )),
            Self::Sigmoid { .. } => self.check_shape(),
            Self::Power { .. } if (power_f32(self)) == 0.0 => Err((
                "inference.pyramid_schedule_power",
                power_f64(self),
                "is 0 in f32 (the schedule runs in f32): τ = 1 on every row",
            )),
            Self::Power { .. } => self.check_shape(),
        }
    }

    /// The shape as the sampler evaluates it (f32) must run from τ = 0 at the first row to
    /// τ = 1 at the last, finite and never falling: a sigmoid centred far outside [0, 1], or
    /// nearly flat, normalises 0/0 in f32 (NaN flow times, blamed on the weights by the
    /// warm-up's non-finite check), and a power that rounds to 0 in f32 keeps τ = 1.
    fn check_shape(self) -> Result<(), (&'static str, f64, &'static str)> {
        const POINTS: u32 = 1024;
        let (field, value) = match self {
            Self::Sigmoid { center, .. } if !(0.0..=1.0).contains(&center) => {
                ("inference.pyramid_schedule_center", center)
            }
            Self::Sigmoid { steepness, .. } => ("inference.pyramid_schedule_steepness", steepness),
            Self::Power { power } => ("inference.pyramid_schedule_power", power),
            Self::Linear | Self::Cosine => return Ok(()),
        };
        let why = "gives no usable schedule in f32 (τ must rise finite from 0 at the first row \
                   to 1 at the last); for a sigmoid keep the centre in [0, 1] and |steepness| ≥ 1e-3";
        let mut previous = crate::sampler::tau_of_u(self, 1.0);
        if previous != 0.0 {
            return Err((field, value, why));
        }
        for j in 1..=POINTS {
            let tau = crate::sampler::tau_of_u(self, 1.0 - j as f32 / POINTS as f32);
            if !tau.is_finite() || tau < previous {
                return Err((field, value, why));
            }
            previous = tau;
        }
        if previous != 1.0 {
            return Err((field, value, why));
        }
        Ok(())
    }
}

fn power_f64(kind: ScheduleKind) -> f64 {
    match kind {
        ScheduleKind::Power { power } => power,
        _ => 0.0,
    }
}

fn power_f32(kind: ScheduleKind) -> f32 {
    power_f64(kind) as f32
}

/// Resolved, validated configuration. Shapes in tokens/features are derived here once.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelConfig {
    /// Model width D (`model.n_embed`).
    pub width: usize,
    /// Attention heads H.
    pub n_heads: usize,
    /// Head dim d_h = D / H; divisible by 4 (two RoPE axes, rotate-half pairs).
    pub head_dim: usize,
    /// BlockCausalDynamics units (= `n_layers` / 2; each is one spatial + one temporal block).
    pub n_units: usize,
    /// SPRINT encoder units (run first, their output feeds the fusion).
    pub sprint_encoder_units: usize,
    /// SPRINT decoder units (run last, after the fusion projection).
    pub sprint_decoder_units: usize,
    /// SwiGLU hidden width = int(8/3 · D).
    pub ffn_hidden: usize,
    /// Hidden width of the reward/critic MLPs (`model.n_hidden`).
    pub head_hidden: usize,
    /// Camera views in token order (`dataset.img_keys`).
    pub views: Vec<String>,
    /// Image size (rows, cols) in pixels (`dataset.image_size`).
    pub image_size: (usize, usize),
    /// Patch pooling `im_encoder.spatial_size`.
    pub spatial_size: usize,
    /// Patch grid rows = image rows / 8 / s.
    pub grid_rows: usize,
    /// Patch grid cols = image cols / 8 / s.
    pub grid_cols: usize,
    /// Width of the 2-D RoPE id grid: max(grid_rows, grid_cols, 32).
    pub rope_grid: usize,
    /// Patch tokens per view P.
    pub patches: usize,
    /// Features per patch token F = 16 · s².
    pub features: usize,
    /// State dims n_s.
    pub n_states: usize,
    /// Action dims n_a.
    pub n_actions: usize,
    /// History frames n_h.
    pub n_history: usize,
    /// Memory frames M (0 disables memory).
    pub n_memory: usize,
    /// Memory frame stride t_mem [frames].
    pub t_memory: usize,
    /// Training chunk length (`horizon`); informational, the imagined h is a call setting.
    pub train_horizon: usize,
    /// Denoising steps S (`model.val_steps`).
    pub val_steps: usize,
    /// Schedule shape.
    pub schedule: ScheduleKind,
    /// Stagger width w (`inference.pyramid_stagger_width`).
    pub stagger: usize,
    /// Discount γ (`model.discount_factor`).
    pub discount: f64,
}

impl ModelConfig {
    /// Tokens per frame N = K·P + 3 (views' patches, state, action, time).
    pub fn tokens_per_frame(&self) -> usize {
        self.views.len() * self.patches + 3
    }
    /// Latent floats per frame (all views), K·P·F.
    pub fn latent_per_frame(&self) -> usize {
        self.views.len() * self.patches * self.features
    }
    /// Token index of the state token within a frame.
    pub fn state_token(&self) -> usize {
        self.views.len() * self.patches
    }
    /// Frames before the imagined ones: M + n_h.
    pub fn prefix_frames(&self) -> usize {
        self.n_memory + self.n_history
    }
    /// Parse a YAML string.
    pub fn from_yaml_str(text: &str) -> Result<Self, ConfigError> {
        let mut value: serde_yaml::Value = serde_yaml::from_str(text)?;
        let value = namespace_mut(&mut value)
            .map_err(ConfigError::Layout)?
            .clone();
        let file: ConfigFile = serde_yaml::from_value(value)?;
        file.resolve()
    }
    /// Parses a model config a decision log carries (`model/config.yaml`), for replay: as
    /// [`Self::from_yaml_str`], except that the file an earlier daemon logged from a config
    /// nested under `defaults:` (its planner settings written beside the namespace, where its
    /// model never read them) is read as that daemon read it: the `defaults:` namespace alone.
    /// The namespace rule refuses such a file as ambiguous, which would make its log unreplayable.
    pub fn from_logged_yaml_str(text: &str) -> Result<Self, ConfigError> {
        match Self::from_yaml_str(text) {
            Err(ConfigError::Layout(why)) => {
                let value: serde_yaml::Value = serde_yaml::from_str(text)?;
                match value.get("defaults") {
                    Some(inner) if inner.is_mapping() => {
                        let file: ConfigFile = serde_yaml::from_value(inner.clone())?;
                        file.resolve()
                    }
                    _ => Err(ConfigError::Layout(why)),
                }
            }
            other => other,
        }
    }

    /// Read and parse a `config.yaml`.
    pub fn from_yaml_file(path: impl AsRef<std::path::Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_yaml_str(&text)
    }
}

/// Serde mirror of the reference `config.yaml` (only the keys inference needs; others are ignored).
#[derive(Debug, Deserialize)]
pub struct ConfigFile {
    n_history: usize,
    horizon: Option<usize>,
    n_memory_frames: usize,
    t_memory: Option<usize>,
    dataset: DatasetSection,
    model: ModelSection,
    inference: Option<InferenceSection>,
    im_encoder: ImEncoderSection,
}

#[derive(Debug, Deserialize)]
struct DatasetSection {
    n_states: Option<usize>,
    n_actions: Option<usize>,
    img_keys: Vec<String>,
    image_size: Vec<usize>,
}

#[derive(Debug, Deserialize)]
struct ModelSection {
    n_embed: usize,
    n_layers: usize,
    n_heads: usize,
    n_spatial: Option<usize>,
    qk_norm: Option<bool>,
    val_steps: usize,
    n_hidden: usize,
    loss_target: Option<String>,
    use_linear_proj: Option<bool>,
    discount_factor: Option<f64>,
    use_sprint: Option<bool>,
    sprint_encoder_blocks: Option<usize>,
    sprint_decoder_blocks: Option<usize>,
}

#[derive(Debug, Deserialize, Default)]
struct InferenceSection {
    pyramid_schedule: Option<String>,
    pyramid_stagger_width: Option<usize>,
    pyramid_schedule_power: Option<f64>,
    pyramid_schedule_steepness: Option<f64>,
    pyramid_schedule_center: Option<f64>,
}

#[derive(Debug, Deserialize)]
struct ImEncoderSection {
    spatial_size: usize,
}

fn unsupported(
    field: &'static str,
    value: impl std::fmt::Debug,
    reason: &'static str,
) -> ConfigError {
    ConfigError::Unsupported {
        field,
        value: format!("{value:?}"),
        reason,
    }
}

impl ConfigFile {
    /// Validate and derive; defaults are those of the reference `weaver/config.yaml`.
    pub fn resolve(self) -> Result<ModelConfig, ConfigError> {
        let m = &self.model;
        if m.n_spatial.unwrap_or(1) != 1 {
            return Err(unsupported(
                "model.n_spatial",
                m.n_spatial,
                "only 1 spatial block per unit is implemented",
            ));
        }
        if !m.qk_norm.unwrap_or(true) {
            return Err(unsupported(
                "model.qk_norm",
                false,
                "the port implements the QK-norm variant only",
            ));
        }
        if !m.use_sprint.unwrap_or(true) {
            return Err(unsupported(
                "model.use_sprint",
                false,
                "the port implements the SPRINT skip layout only",
            ));
        }
        if !m.use_linear_proj.unwrap_or(true) {
            return Err(unsupported(
                "model.use_linear_proj",
                false,
                "only linear view projections are implemented",
            ));
        }
        let target = m.loss_target.clone().unwrap_or_else(|| "v-pred".into());
        if target != "v-pred" {
            return Err(unsupported(
                "model.loss_target",
                target,
                "the sampler integrates velocities (v-pred)",
            ));
        }
        if m.n_embed == 0 || m.n_heads == 0 || !m.n_embed.is_multiple_of(m.n_heads) {
            return Err(unsupported(
                "model.n_heads",
                m.n_heads,
                "must divide model.n_embed",
            ));
        }
        if m.n_embed > MAX_WIDTH {
            return Err(unsupported(
                "model.n_embed",
                m.n_embed,
                "must be at most 8192 (MAX_WIDTH)",
            ));
        }
        let head_dim = m.n_embed / m.n_heads;
        if !head_dim.is_multiple_of(4) {
            return Err(unsupported(
                "model.n_heads",
                m.n_heads,
                "head dim n_embed/n_heads must be divisible by 4 (2-D RoPE splits it into two rotate-half axes)",
            ));
        }
        if m.n_layers == 0 || !m.n_layers.is_multiple_of(2) || m.n_layers > 2 * MAX_UNITS {
            return Err(unsupported(
                "model.n_layers",
                m.n_layers,
                "must be a positive multiple of n_spatial + 1 = 2, at most 128 (MAX_UNITS units)",
            ));
        }
        let n_units = m.n_layers / 2;
        let enc = m.sprint_encoder_blocks.unwrap_or(2);
        let dec = m.sprint_decoder_blocks.unwrap_or(2);
        if enc == 0 || enc.checked_add(dec).is_none_or(|n| n > n_units) {
            return Err(unsupported(
                "model.sprint_encoder_blocks",
                (enc, dec),
                "need 1 <= encoder and encoder + decoder <= n_layers / 2",
            ));
        }
        if !(1..=MAX_DENOISE_STEPS).contains(&m.val_steps) {
            return Err(unsupported(
                "model.val_steps",
                m.val_steps,
                "must lie in [1, 65536] denoising steps",
            ));
        }
        if !(1..=MAX_HEAD_HIDDEN).contains(&m.n_hidden) {
            return Err(unsupported(
                "model.n_hidden",
                m.n_hidden,
                "must lie in [1, 8192] (MAX_HEAD_HIDDEN)",
            ));
        }
        let views = self.dataset.img_keys.clone();
        if views.is_empty() || views.len() > MAX_VIEWS {
            return Err(unsupported(
                "dataset.img_keys",
                views,
                "between 1 and 8 (MAX_VIEWS) camera views",
            ));
        }
        // The world model finds each view's weights by name, but the reward and critic heads
        // concatenate the views in this order, and the reference planner forces it
        // (`wm_eval.build_model`): the other order scored every candidate with swapped head
        // inputs (rewards off by 0.25 on the tiny fixture) while every rollout still matched.
        let mut sorted = views.clone();
        sorted.sort();
        let mut reference = REFERENCE_VIEWS.map(String::from).to_vec();
        reference.sort();
        if sorted == reference && views != REFERENCE_VIEWS {
            return Err(unsupported(
                "dataset.img_keys",
                views,
                "the reference planner forces [wrist_left, exterior_1_left]: list the views in \
                 that order (the order frames carry them in)",
            ));
        }
        let n_states = self.dataset.n_states.unwrap_or(8);
        if !(1..=MAX_STATE_ACTION_DIMS).contains(&n_states) {
            return Err(unsupported(
                "dataset.n_states",
                n_states,
                "must lie in [1, 1024] (MAX_STATE_ACTION_DIMS)",
            ));
        }
        let n_actions = self.dataset.n_actions.unwrap_or(8);
        if !(1..=MAX_STATE_ACTION_DIMS).contains(&n_actions) {
            return Err(unsupported(
                "dataset.n_actions",
                n_actions,
                "must lie in [1, 1024] (MAX_STATE_ACTION_DIMS)",
            ));
        }
        if self.dataset.image_size.len() != 2 {
            return Err(unsupported(
                "dataset.image_size",
                self.dataset.image_size,
                "expected [rows, cols]",
            ));
        }
        let (rows, cols) = (self.dataset.image_size[0], self.dataset.image_size[1]);
        if !(1..=MAX_IMAGE_SIDE_PX).contains(&rows) || !(1..=MAX_IMAGE_SIDE_PX).contains(&cols) {
            return Err(unsupported(
                "dataset.image_size",
                (rows, cols),
                "each side must lie in [1, 8192] pixels (MAX_IMAGE_SIDE_PX)",
            ));
        }
        let s = self.im_encoder.spatial_size;
        if !(1..=MAX_SPATIAL_SIZE).contains(&s) {
            return Err(unsupported(
                "im_encoder.spatial_size",
                s,
                "must lie in [1, 16] (MAX_SPATIAL_SIZE)",
            ));
        }
        // Both bounds above keep this and every product below far from overflow.
        let cell = VAE_DOWNSAMPLE * s;
        if !rows.is_multiple_of(cell) || !cols.is_multiple_of(cell) {
            return Err(unsupported(
                "im_encoder.spatial_size",
                s,
                "image_size must be divisible by 8 · spatial_size",
            ));
        }
        let (grid_rows, grid_cols) = (rows / cell, cols / cell);
        let rope_grid = grid_rows.max(grid_cols).max(MIN_ROPE_GRID);
        let patches = grid_rows * grid_cols;
        if patches > MAX_PATCHES {
            return Err(unsupported(
                "dataset.image_size",
                (rows, cols),
                "gives more than 4096 patches per view (MAX_PATCHES) at this spatial_size",
            ));
        }
        let features = VAE_LATENT_CHANNELS * s * s;
        if patches * features > MAX_LATENT_PER_VIEW {
            return Err(unsupported(
                "dataset.image_size",
                (rows, cols),
                "gives more than 2^20 latent values per view (MAX_LATENT_PER_VIEW)",
            ));
        }
        if self.n_history == 0 {
            return Err(unsupported("n_history", 0, "at least one history frame"));
        }
        let inf = self.inference.unwrap_or_default();
        let kind = inf.pyramid_schedule.unwrap_or_else(|| "linear".into());
        let schedule = match kind.as_str() {
            "linear" => ScheduleKind::Linear,
            "cosine" => ScheduleKind::Cosine,
            "power" => ScheduleKind::Power {
                power: inf.pyramid_schedule_power.unwrap_or(0.5),
            },
            "sigmoid" => ScheduleKind::Sigmoid {
                steepness: inf.pyramid_schedule_steepness.unwrap_or(5.0),
                center: inf.pyramid_schedule_center.unwrap_or(0.5),
            },
            _ => {
                return Err(unsupported(
                    "inference.pyramid_schedule",
                    kind,
                    "one of linear, cosine, power, sigmoid",
                ))
            }
        };
        schedule
            .check()
            .map_err(|(field, value, reason)| unsupported(field, value, reason))?;
        // Reference default `pyramid_stagger_width: 1`.
        let stagger = inf.pyramid_stagger_width.unwrap_or(1);
        if stagger > MAX_STAGGER_WIDTH {
            return Err(unsupported(
                "inference.pyramid_stagger_width",
                stagger,
                "must be at most 65536",
            ));
        }
        // The reference merges the package config.yaml (γ = 0.995) under every checkpoint's, so
        // a checkpoint without the key plans with 0.995; its code's own fallback 0.99 is never
        // reached. The same merge gives the stagger fallback above.
        let discount = m.discount_factor.unwrap_or(0.995);
        if !(discount > 0.0 && discount <= 1.0) {
            return Err(unsupported(
                "model.discount_factor",
                discount,
                "must lie in (0, 1]",
            ));
        }
        let t_memory = self.t_memory.unwrap_or(5);
        if !(1..=MAX_MEMORY_STRIDE).contains(&t_memory) {
            return Err(unsupported(
                "t_memory",
                t_memory,
                "must lie in [1, 256] (the context ring holds M · t_memory frames)",
            ));
        }
        // The temporal RoPE table has MAX_TEMPORAL_POSITIONS rows: the prefix and at least one
        // imagined frame must fit.
        if self
            .n_memory_frames
            .checked_add(self.n_history)
            .is_none_or(|n| n >= MAX_TEMPORAL_POSITIONS)
        {
            return Err(unsupported(
                "n_memory_frames",
                self.n_memory_frames,
                "n_memory_frames + n_history must stay below 256 (the temporal RoPE table)",
            ));
        }
        let width = m.n_embed;
        Ok(ModelConfig {
            width,
            n_heads: m.n_heads,
            head_dim,
            n_units,
            sprint_encoder_units: enc,
            sprint_decoder_units: dec,
            // Python's int(8 / 3 * D): float product then truncation, reproduced bit for bit.
            ffn_hidden: (8.0f64 / 3.0 * width as f64) as usize,
            head_hidden: m.n_hidden,
            views,
            image_size: (rows, cols),
            spatial_size: s,
            grid_rows,
            grid_cols,
            rope_grid,
            patches,
            features,
            n_states,
            n_actions,
            n_history: self.n_history,
            n_memory: self.n_memory_frames,
            t_memory,
            train_horizon: self.horizon.unwrap_or(8),
            val_steps: m.val_steps,
            schedule,
            stagger,
            discount,
        })
    }
}
