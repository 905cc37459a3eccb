//! `--backend cuda` in a build without the `cuda` feature: exit code 2 and the rebuild hint, for
//! weaver-golden and weaver-bench; a bad backend name is refused by the argument parser.
#![cfg(not(feature = "cuda"))]

use std::process::Command;

fn fixture() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/fixtures/weaver-tiny-steer")
}

fn run(bin: &str, args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(bin).args(args).output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn golden_and_bench_refuse_cuda_with_the_rebuild_hint() {
    let dir = fixture();
    let dir = dir.to_str().unwrap();
    let (code, err) = run(
        env!("CARGO_BIN_EXE_weaver-golden"),
        &[dir, "--backend", "cuda"],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--features cuda"), "{err}");
    let (code, err) = run(
        env!("CARGO_BIN_EXE_weaver-bench"),
        &["--backend", "cuda", "--config", "full"],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--features cuda"), "{err}");
    let (code, err) = run(env!("CARGO_BIN_EXE_weaver-bench"), &["--config", "full"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--backend cuda"), "{err}");
    let (code, err) = run(
        env!("CARGO_BIN_EXE_weaver-golden"),
        &[dir, "--backend", "opencl"],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("expected cpu or cuda"), "{err}");
}
