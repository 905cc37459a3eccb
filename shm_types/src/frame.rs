//! `LatentFrame`: one 5 Hz camera frame as world-model latents, plus the robot state at capture.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::{check_count, check_finite, check_finite_bounded, ValidationError};
use crate::header::{MessageHeader, MessageKind};
use crate::limits::*;
use crate::wire::{PlainData, WireMessage};

/// Latents of every camera view of one frame (published by the camera encoder).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("weaver.LatentFrame.v2")]
pub struct LatentFrame {
    /// Kind [`MessageKind::LatentFrame`]; `stamp_ns` = capture time [ns], at most
    /// `MAX_STAMP_AHEAD_NS` (1 ms) ahead of the receiver's clock (see
    /// [`MessageHeader::validate_stamp`]).
    pub header: MessageHeader,
    /// Trial (episode) this frame belongs to. A frame whose `trial_id` differs from the previous
    /// frame's starts a new trial: the daemon forgets every earlier frame (memory, history) and the
    /// executed-action history, as the reference does at each trial start. 0 = unmarked (a
    /// publisher that never starts trials stays in trial 0).
    pub trial_id: u64,
    /// Views present, 1 ..= [`MAX_VIEWS`], in the model's `img_keys` order.
    pub n_views: u32,
    /// Patch tokens per view (240 for `spatial_size` 2, 60 for 4), ≤ [`MAX_TOKENS_PER_VIEW`].
    pub tokens_per_view: u32,
    /// Features per patch token (64 or 256), ≤ [`MAX_FEATURES_PER_TOKEN`].
    pub features_per_token: u32,
    /// Explicit padding, zero (a frame with anything else is refused: the field may carry a
    /// meaning in a later schema).
    pub _pad0: u32,
    /// Raw robot state at capture: `[7]` joint positions [rad] then gripper closedness [0 = open, 1 = closed].
    /// The daemon refuses the whole frame unless every joint is within one turn (2π) and the
    /// gripper within 0.1 of [0, 1].
    pub state: [f32; STATE_DIM],
    /// Scaled VAE latents, `[views][tokens][features]` flattened with the *actual* counts
    /// (element `(v, t, f)` at `v·tokens·features + t·features + f`); the rest is unused. Every
    /// used element within ±[`MAX_LATENT_ABS`] (1e4), else the frame is refused.
    pub latents: [f32; MAX_LATENT_ELEMENTS],
}

crate::assert_layout!(LatentFrame, size = 122_960, align = 8);
// SAFETY: only fixed-width numbers and arrays of them, no padding (layout asserted above).
unsafe impl PlainData for LatentFrame {}
// SAFETY: as above; the layout tests check it against the C header.
unsafe impl WireMessage for LatentFrame {}

impl LatentFrame {
    /// Elements per view in the actual layout.
    pub fn elements_per_view(&self) -> usize {
        self.tokens_per_view as usize * self.features_per_token as usize
    }

    /// The valid latents of view `v`: `[tokens][features]` flattened.
    pub fn view(&self, v: usize) -> &[f32] {
        let n = self.elements_per_view();
        &self.latents[v * n..(v + 1) * n]
    }

    /// Mutable view `v` (publisher side).
    pub fn view_mut(&mut self, v: usize) -> &mut [f32] {
        let n = self.elements_per_view();
        &mut self.latents[v * n..(v + 1) * n]
    }

    /// Intrinsic checks: header, zero padding, counts within capacity, every used float finite, every used
    /// latent within [`MAX_LATENT_ABS`].
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.header.validate(MessageKind::LatentFrame)?;
        if self._pad0 != 0 {
            return Err(ValidationError::OutOfRange {
                field: "_pad0",
                index: 0,
            });
        }
        check_count("n_views", self.n_views, MAX_VIEWS)?;
        check_count("tokens_per_view", self.tokens_per_view, MAX_TOKENS_PER_VIEW)?;
        check_count(
            "features_per_token",
            self.features_per_token,
            MAX_FEATURES_PER_TOKEN,
        )?;
        let per_view = self.elements_per_view();
        if per_view > MAX_LATENT_ELEMENTS_PER_VIEW {
            return Err(ValidationError::CountOverCapacity {
                field: "tokens_per_view*features_per_token",
                count: per_view as u64,
                capacity: MAX_LATENT_ELEMENTS_PER_VIEW as u64,
            });
        }
        check_finite("state", &self.state)?;
        check_finite_bounded(
            "latents",
            &self.latents[..self.n_views as usize * per_view],
            MAX_LATENT_ABS,
        )
    }

    /// Checks the frame against the layout the model is configured for.
    pub fn validate_layout(
        &self,
        n_views: usize,
        tokens_per_view: usize,
        features_per_token: usize,
    ) -> Result<(), ValidationError> {
        let pairs = [
            ("n_views", n_views, self.n_views),
            ("tokens_per_view", tokens_per_view, self.tokens_per_view),
            (
                "features_per_token",
                features_per_token,
                self.features_per_token,
            ),
        ];
        for (field, expected, found) in pairs {
            if expected as u64 != found as u64 {
                return Err(ValidationError::LayoutMismatch {
                    field,
                    expected: expected as u64,
                    found: found as u64,
                });
            }
        }
        Ok(())
    }
}
