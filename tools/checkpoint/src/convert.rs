//! Checkpoint to safetensors conversion.
