//! The shapes the CUDA backend is planned from: the model's dimensions, the planner's maxima and
//! the precision. Filled by the caller from the resolved `ModelConfig` and the weights (this crate
//! does not depend on the model crate, so its plans build and test anywhere).
//!
//! Legend as in the CPU model: D width, H heads, d_h head dim, K views, P patches/view,
//! F features/patch, N = K·P + 3 tokens/frame, n_s / n_a state / action dims, M memory frames,
//! n_h history frames, h imagined frames, Tp = M + n_h prefix frames, E head embed, task_dim.

use thiserror::Error;

/// Hidden width of the world model's state/action embedding MLPs (512 in the reference).
pub const WM_MLP_HIDDEN: usize = 512;
/// Rows of the temporal RoPE table (`max_T` of the reference).
pub const MAX_TEMPORAL_POSITIONS: usize = 256;
/// Largest denoising steps S the maxima may ask for (`weaver_model::config::MAX_DENOISE_STEPS`,
/// asserted equal in the daemon).
pub const MAX_DENOISE_STEPS: usize = 1 << 16;
/// Largest stagger width w the maxima may ask for (`weaver_model::config::MAX_STAGGER_WIDTH`,
/// asserted equal in the daemon).
pub const MAX_STAGGER_WIDTH: usize = 1 << 16;

/// Numeric mode of the device path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Precision {
    /// Everything f32 (GEMMs with f32 compute, no TF32): must match the CPU fixtures.
    F32,
    /// GEMM weights and GEMM/attention inputs bf16, f32 accumulation; residual stream, norms,
    /// softmax, RoPE tables and sampler state f32 (the reference's bf16 autocast).
    Bf16,
}

impl Precision {
    /// Kernel-name suffix of this mode's variants.
    pub fn suffix(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
        }
    }
    /// Parse `f32` / `bf16`.
    pub fn parse(s: &str) -> Result<Self, DimsError> {
        match s {
            "f32" => Ok(Self::F32),
            "bf16" => Ok(Self::Bf16),
            other => Err(DimsError::Precision(other.to_string())),
        }
    }
}

/// Model dimensions (all from the resolved config, except `task_dim` and `head_embed`, which
/// the CPU model reads from the head weights).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDims {
    /// Width D.
    pub width: usize,
    /// Heads H.
    pub heads: usize,
    /// Head dim d_h = D / H.
    pub head_dim: usize,
    /// BlockCausalDynamics units (each one spatial + one temporal ST block).
    pub units: usize,
    /// SPRINT encoder units.
    pub encoder_units: usize,
    /// SPRINT decoder units.
    pub decoder_units: usize,
    /// SwiGLU hidden = int(8/3 · D).
    pub ffn_hidden: usize,
    /// Camera views K.
    pub views: usize,
    /// Patches per view P.
    pub patches: usize,
    /// Features per patch F.
    pub features: usize,
    /// Width of the 2-D RoPE id grid (≥ 32; the reference's quirk).
    pub rope_grid: usize,
    /// State dims n_s.
    pub n_states: usize,
    /// Action dims n_a.
    pub n_actions: usize,
    /// History frames n_h.
    pub n_history: usize,
    /// Memory frames M.
    pub n_memory: usize,
    /// Reward/critic hidden width.
    pub head_hidden: usize,
    /// Reward/critic embed width E of each concatenated part.
    pub head_embed: usize,
    /// Task vector length.
    pub task_dim: usize,
    /// Discount γ of the advantage.
    pub discount: f64,
}

impl ModelDims {
    /// Tokens per frame N = K·P + 3.
    pub fn tokens(&self) -> usize {
        self.views * self.patches + 3
    }
    /// Latent floats per frame K·P·F.
    pub fn latent_per_frame(&self) -> usize {
        self.views * self.patches * self.features
    }
    /// Prefix frames Tp = M + n_h.
    pub fn prefix_frames(&self) -> usize {
        self.n_memory + self.n_history
    }
    /// Token index of the state token.
    pub fn state_token(&self) -> usize {
        self.views * self.patches
    }
    /// Patch tokens (rotated by the 2-D RoPE) K·P.
    pub fn patch_tokens(&self) -> usize {
        self.views * self.patches
    }

    /// The released WEAVER configuration (doc table: D 1536, 16 heads, 32 ST blocks = 16 units,
    /// s = 2 → 240 patches/view, F 64, n_h 2, M 6, heads n_hidden 512, CLIP task 768).
    pub fn released() -> Self {
        Self {
            width: 1536,
            heads: 16,
            head_dim: 96,
            units: 16,
            encoder_units: 2,
            decoder_units: 2,
            ffn_hidden: 4096,
            views: 2,
            patches: 240,
            features: 64,
            rope_grid: 32,
            n_states: 8,
            n_actions: 8,
            n_history: 2,
            n_memory: 6,
            head_hidden: 512,
            head_embed: 1536,
            task_dim: 768,
            discount: 0.995,
        }
    }

    /// Checks what the kernels assume; every other shape is served.
    pub fn validate(&self) -> Result<(), DimsError> {
        let bad = |what: &'static str, got: usize, why: &'static str| {
            Err(DimsError::Unsupported { what, got, why })
        };
        if self.heads == 0 || self.head_dim.checked_mul(self.heads) != Some(self.width) {
            return bad("heads", self.heads, "H · d_h must equal D");
        }
        if !self.head_dim.is_multiple_of(4) || self.head_dim > 128 {
            return bad(
                "head_dim",
                self.head_dim,
                "a multiple of 4 and at most 128 (one warp holds a head's q row in registers)",
            );
        }
        if self.encoder_units == 0
            || self
                .encoder_units
                .checked_add(self.decoder_units)
                .is_none_or(|enc_dec| enc_dec > self.units)
        {
            return bad(
                "encoder_units",
                self.encoder_units,
                "1 ≤ enc, enc + dec ≤ units",
            );
        }
        if self.views == 0
            || self.patches == 0
            || self
                .rope_grid
                .checked_mul(self.rope_grid)
                .is_none_or(|grid| self.patches > grid)
        {
            return bad("patches", self.patches, "1 ≤ P ≤ rope_grid²");
        }
        Ok(())
    }
}

/// What the planner may ask for: every device buffer is sized for these at start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Maxima {
    /// Largest batch B (candidates per decision).
    pub batch: usize,
    /// Largest imagined horizon h.
    pub horizon: usize,
    /// Largest denoising steps S.
    pub steps: usize,
    /// Largest stagger width w.
    pub stagger: usize,
}

impl Maxima {
    /// Largest schedule rows R = S + w·(h − 1) + 1; `None` where that overflows.
    pub fn checked_schedule_rows(&self) -> Option<usize> {
        self.stagger
            .checked_mul(self.horizon.saturating_sub(1))?
            .checked_add(self.steps)?
            .checked_add(1)
    }

    /// Largest schedule rows R = S + w·(h − 1) + 1 of maxima that passed [`Maxima::validate`].
    pub fn schedule_rows(&self) -> usize {
        self.checked_schedule_rows()
            .expect("schedule rows of maxima that passed validate")
    }
}

/// Shapes the device path cannot serve.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DimsError {
    /// A dimension outside what the kernels handle.
    #[error("unsupported {what} = {got}: {why}")]
    Unsupported {
        /// The dimension.
        what: &'static str,
        /// Its value.
        got: usize,
        /// The constraint.
        why: &'static str,
    },
    /// Maxima out of range.
    #[error("maxima: {0}")]
    Maxima(String),
    /// Unknown precision name.
    #[error("unknown precision {0:?} (expected f32 or bf16)")]
    Precision(String),
}

impl Maxima {
    /// Checks the maxima against the model (B, h, S ≥ 1; S and w within the planner's limits;
    /// positions fit the temporal RoPE table), so the buffers sized from them are bounded.
    pub fn validate(&self, dims: &ModelDims) -> Result<(), DimsError> {
        if self.batch == 0 || self.horizon == 0 || self.steps == 0 {
            return Err(DimsError::Maxima(format!(
                "batch, horizon and steps must be ≥ 1 (got {self:?})"
            )));
        }
        if self.steps > MAX_DENOISE_STEPS || self.stagger > MAX_STAGGER_WIDTH {
            return Err(DimsError::Maxima(format!(
                "steps {} and stagger {} must be at most {MAX_DENOISE_STEPS} and {MAX_STAGGER_WIDTH}",
                self.steps, self.stagger
            )));
        }
        let positions = dims
            .n_memory
            .checked_add(dims.n_history)
            .and_then(|prefix| prefix.checked_add(self.horizon));
        if positions.is_none_or(|p| p > MAX_TEMPORAL_POSITIONS) {
            return Err(DimsError::Maxima(format!(
                "memory {} + history {} + horizon {} exceeds the {MAX_TEMPORAL_POSITIONS} temporal positions",
                dims.n_memory, dims.n_history, self.horizon
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn maxima(steps: usize, stagger: usize) -> Maxima {
        Maxima {
            batch: 16,
            horizon: 3,
            steps,
            stagger,
        }
    }

    // The host and device schedule buffers hold schedule_rows() · h floats, sized from these
    // maxima: an unbounded stagger asked for terabytes, and a huge one overflowed the rows.
    #[test]
    fn maxima_beyond_the_planner_limits_are_refused_without_overflow() {
        let dims = ModelDims::released();
        for (steps, stagger) in [
            (4, MAX_STAGGER_WIDTH + 1),
            (4, 1 << 40),
            (4, usize::MAX / 2),
            (MAX_DENOISE_STEPS + 1, 0),
            (usize::MAX, 0),
        ] {
            let m = maxima(steps, stagger);
            assert!(
                matches!(m.validate(&dims), Err(DimsError::Maxima(_))),
                "{m:?}"
            );
        }
        let edge = maxima(MAX_DENOISE_STEPS, MAX_STAGGER_WIDTH);
        edge.validate(&dims).unwrap();
        assert_eq!(
            edge.schedule_rows(),
            MAX_DENOISE_STEPS + 2 * MAX_STAGGER_WIDTH + 1
        );
        let far = Maxima {
            horizon: usize::MAX,
            ..maxima(4, 0)
        };
        assert!(far.validate(&dims).is_err());
    }

    // Dimensions filled by hand from a config: products and sums that wrap must not pass.
    #[test]
    fn model_dims_whose_products_overflow_are_refused() {
        let wide = ModelDims {
            heads: 1 << 33,
            head_dim: 1 << 31,
            width: 0,
            ..ModelDims::released()
        };
        assert!(wide.validate().is_err());
        let sprint = ModelDims {
            encoder_units: 2,
            decoder_units: usize::MAX,
            ..ModelDims::released()
        };
        assert!(sprint.validate().is_err());
        let grid = ModelDims {
            rope_grid: 1 << 32,
            ..ModelDims::released()
        };
        assert!(grid.validate().is_err());
        let prefix = ModelDims {
            n_memory: usize::MAX,
            ..ModelDims::released()
        };
        assert!(maxima(4, 0).validate(&prefix).is_err());
        ModelDims::released().validate().unwrap();
    }
}
