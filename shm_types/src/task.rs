//! `TaskEmbedding`: the instruction and its precomputed text embedding (CLIP pooled output).

use iceoryx2::prelude::ZeroCopySend;

use crate::error::{check_count, check_finite_bounded, ValidationError};
use crate::header::{MessageHeader, MessageKind};
use crate::limits::*;
use crate::wire::{PlainData, WireMessage};

/// The current instruction. Used only by the reward and critic heads.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("weaver.TaskEmbedding.v1")]
pub struct TaskEmbedding {
    /// Kind [`MessageKind::TaskEmbedding`].
    pub header: MessageHeader,
    /// Caller-chosen id of the instruction; batches name the one they were sampled for.
    pub instruction_id: u64,
    /// Valid bytes of `text`, ≤ [`MAX_TASK_TEXT_BYTES`] (0 allowed: text is informational).
    pub text_len: u32,
    /// Valid elements of `embedding`, 1 ..= [`MAX_TASK_EMBEDDING`]; must equal the heads' task width.
    pub embedding_len: u32,
    /// Instruction text, UTF-8, `[text_len]` valid bytes.
    pub text: [u8; MAX_TASK_TEXT_BYTES],
    /// Embedding vector `[embedding_len]` (unitless), every element within
    /// ±[`MAX_TASK_EMBEDDING_ABS`] (1e4).
    pub embedding: [f32; MAX_TASK_EMBEDDING],
}

crate::assert_layout!(TaskEmbedding, size = 4_392, align = 8);
// SAFETY: only fixed-width numbers and arrays of them, no padding (layout asserted above).
unsafe impl PlainData for TaskEmbedding {}
// SAFETY: as above; the layout tests check it against the C header.
unsafe impl WireMessage for TaskEmbedding {}

impl TaskEmbedding {
    /// Intrinsic checks: header, counts, UTF-8 text, finite embedding within
    /// [`MAX_TASK_EMBEDDING_ABS`].
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.header.validate(MessageKind::TaskEmbedding)?;
        if self.text_len as usize > MAX_TASK_TEXT_BYTES {
            return Err(ValidationError::CountOverCapacity {
                field: "text_len",
                count: self.text_len as u64,
                capacity: MAX_TASK_TEXT_BYTES as u64,
            });
        }
        if core::str::from_utf8(&self.text[..self.text_len as usize]).is_err() {
            return Err(ValidationError::InvalidUtf8 { field: "text" });
        }
        check_count("embedding_len", self.embedding_len, MAX_TASK_EMBEDDING)?;
        check_finite_bounded("embedding", self.embedding(), MAX_TASK_EMBEDDING_ABS)
    }

    /// The valid part of the embedding.
    pub fn embedding(&self) -> &[f32] {
        &self.embedding[..(self.embedding_len as usize).min(MAX_TASK_EMBEDDING)]
    }

    /// The instruction text; empty if invalid (call `validate` first).
    pub fn text(&self) -> &str {
        let n = (self.text_len as usize).min(MAX_TASK_TEXT_BYTES);
        core::str::from_utf8(&self.text[..n]).unwrap_or("")
    }
}
