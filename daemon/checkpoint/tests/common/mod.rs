//! Test support: locating the read-only reference data (`../shared` beside the repository),
//! re-packing archives and writing pickles to build precisely broken inputs.

// Each test binary uses a different subset of these helpers.
#![allow(dead_code)]

pub mod rawzip;
pub mod writer;

use std::path::PathBuf;

/// `<root>/shared` for the nearest ancestor of this crate that has one.
pub fn shared_dir() -> PathBuf {
    let here = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    here.ancestors()
        .map(|a| a.join("shared"))
        .find(|p| p.join("fixtures").is_dir())
        .expect("shared/fixtures not found beside the repository")
}

pub fn adapter_pth() -> PathBuf {
    shared_dir().join("weights/weaver-action-adapter/model2_15_14.pth")
}

pub fn fixture(name: &str) -> PathBuf {
    shared_dir().join("fixtures").join(name)
}
