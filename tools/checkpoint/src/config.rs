//! config.yaml handling.
