//! Layer-by-layer agreement with the reference trace of `weaver-tiny-steer` (candidate 0).

use std::path::PathBuf;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures")
}

#[test]
fn every_trunk_stage_matches_the_reference_trace() {
    let errs = weaver_model::golden::run_trace(&fixtures().join("weaver-tiny-steer")).unwrap();
    for (name, e) in &errs {
        println!("{name:32} {e:.3e}");
    }
    // Every reference stage was compared, once: names read here with the safetensors crate.
    let bytes = std::fs::read(fixtures().join("weaver-tiny-steer/trace.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut want: Vec<String> = st.names().into_iter().map(str::to_string).collect();
    want.sort();
    let mut got: Vec<String> = errs.iter().map(|(n, _)| n.clone()).collect();
    got.sort();
    assert_eq!(got, want);
    assert_eq!(
        errs.len(),
        14,
        "memory, tokens in, 5 × 2 units, fusion, ln_f"
    );
    for (name, e) in &errs {
        assert!(*e <= 1e-4, "{name}: max abs error {e}");
    }
}
