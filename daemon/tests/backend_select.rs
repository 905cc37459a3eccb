//! `[model] backend`: the CPU default loads as before; `cuda` in a build without the feature is
//! refused at start with a typed error that says how to get it (and the same via weaverd's
//! `--backend cuda`), before any weights are read.

use std::path::{Path, PathBuf};

use daemon::config::{DaemonConfig, ModelBackend};

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/assets")
}

fn tiny() -> DaemonConfig {
    let mut c = DaemonConfig::from_file(&assets().join("weaverd-tiny.toml")).unwrap();
    c.planner.max_candidates = 2;
    c
}

#[test]
fn cpu_is_the_default_backend_and_loads() {
    let c = tiny();
    assert_eq!(c.model.backend, ModelBackend::Cpu);
    let mut loaded = daemon::app::load(c).unwrap();
    daemon::app::warm_up(&mut loaded.backend, &loaded.layout).unwrap();
}

#[cfg(not(feature = "cuda"))]
#[test]
fn cuda_without_the_feature_is_a_typed_start_error() {
    let mut c = tiny();
    c.model.backend = ModelBackend::Cuda;
    // Not even the weights are read: a missing file does not change the error.
    c.model.weights = PathBuf::from("/nonexistent/model.safetensors");
    match daemon::app::load(c) {
        Err(e @ daemon::app::StartError::BackendNotBuilt { backend: "cuda" }) => {
            let msg = e.to_string();
            assert!(msg.contains("--features cuda"), "{msg}");
        }
        Err(other) => panic!("expected BackendNotBuilt, got {other}"),
        Ok(_) => panic!("a build without the cuda feature loaded backend = cuda"),
    }
}

#[cfg(not(feature = "cuda"))]
#[test]
fn weaverd_backend_cuda_flag_exits_2_with_the_rebuild_hint() {
    use std::process::Command;
    let out = Command::new(env!("CARGO_BIN_EXE_weaverd"))
        .arg("--check-config")
        .arg(assets().join("weaverd-tiny.toml"))
        .args(["--backend", "cuda"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("model.backend = \"cuda\" is not in this build"),
        "{err}"
    );
    let bad = Command::new(env!("CARGO_BIN_EXE_weaverd"))
        .arg("--check-config")
        .arg(assets().join("weaverd-tiny.toml"))
        .args(["--backend", "tpu"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected cpu or cuda"));
}
