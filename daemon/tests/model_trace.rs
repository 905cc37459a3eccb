//! Layer-by-layer agreement with the reference trace of `weaver-tiny-steer` (candidate 0).

use std::path::PathBuf;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/fixtures")
}

#[test]
fn every_trunk_stage_matches_the_reference_trace() {
    let errs = daemon::model::golden::run_trace(&fixtures().join("weaver-tiny-steer")).unwrap();
    for (name, e) in &errs {
        println!("{name:32} {e:.3e}");
    }
    for (name, e) in &errs {
        assert!(*e <= 1e-4, "{name}: max abs error {e}");
    }
}
