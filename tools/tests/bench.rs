//! `weaver-bench` as a user runs it from a clone: its default model folder is the copy shipped
//! in the repository, and `--json` prints one JSON document per line (a skipped roofline is
//! null, not NaN). Timing itself is never asserted. The reference arm runs the PyTorch port of
//! the reference planner (tools/reference) in the environment tools/test.sh sets up.

use std::process::{Command, Output};

use tools::harness::Reaped;

fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_weaver-bench"))
        .args(args)
        .output()
        .unwrap()
}

/// `--config tiny --no-roofline` and the given extra arguments (`--runs 1` unless given).
fn bench_tiny(extra: &[&str]) -> Output {
    let mut args = vec!["--config", "tiny", "--no-roofline"];
    if !extra.contains(&"--runs") {
        args.extend(["--runs", "1"]);
    }
    args.extend_from_slice(extra);
    bench(&args)
}

#[test]
fn bench_json_lines_parse_without_a_roofline_from_the_shipped_model() {
    let lines = json_lines(&bench_tiny(&["--batch", "1", "--threads", "1", "--json"]));
    assert_eq!(lines.len(), 1, "{lines:?}");
    let line = &lines[0];
    assert_eq!(line["config"], "tiny");
    assert_eq!(line["batch"], 1);
    assert!(
        line["roofline_gflops"].is_null() && line["ratio"].is_null(),
        "{line}"
    );
    assert!(line["quiet"].is_boolean(), "{line}");
    // Without --reference-cmd the reference's slots are there and null.
    for key in [
        "reference_ms",
        "speedup",
        "reference_max_abs_advantage_diff",
        "reference_same_best",
    ] {
        assert!(line.get(key).is_some_and(|v| v.is_null()), "{key}: {line}");
    }
    assert!(
        line["ms_median"].as_f64().is_some_and(|ms| ms > 0.0),
        "{line}"
    );
}

#[test]
fn a_missing_model_folder_is_named_in_the_error() {
    let out = bench_tiny(&["--batch", "1", "--tiny-dir", "/nonexistent/tiny"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/tiny/config.yaml"), "{stderr}");
}

/// The Python of target/weaver-torch-venv (tools/test.sh sets it up and exports it).
fn torch_python() -> String {
    let path = std::env::var("WEAVER_TORCH_PYTHON").unwrap_or_else(|_| {
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../target/weaver-torch-venv/bin/python"
        )
        .into()
    });
    assert!(
        std::path::Path::new(&path).exists(),
        "{path} missing: run tools/test.sh once (it installs PyTorch for the reference port)"
    );
    path
}

/// weaver-bench's `--reference-cmd` for the PyTorch port in the torch venv.
fn reference_cmd() -> String {
    format!(
        "{} {}/reference/weaver_ref.py serve",
        torch_python(),
        env!("CARGO_MANIFEST_DIR")
    )
}

fn json_lines(out: &Output) -> Vec<serde_json::Value> {
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect()
}

/// The reference arm gets our weights, inputs and warm-up noise: its decision is ours, within
/// the fixtures' tolerance on advantages and with the same pick, at a batch imagined in groups.
#[test]
fn the_pytorch_reference_arm_decides_as_ours_on_the_shipped_model() {
    let cmd = reference_cmd();
    let lines = json_lines(&bench_tiny(&[
        "--batch",
        "1,4",
        "--threads",
        "1",
        "--json",
        "--reference-cmd",
        &cmd,
    ]));
    assert_eq!(lines.len(), 2, "{lines:?}");
    for line in &lines {
        assert_eq!(line["reference_same_best"], true, "{line}");
        let diff = line["reference_max_abs_advantage_diff"].as_f64().unwrap();
        assert!(diff <= 2e-4, "{line}");
        assert!(line["reference_cpu_ms"].as_f64().is_some(), "{line}");
        let ms = line["reference_ms"].as_f64().unwrap();
        let speedup = line["speedup"].as_f64().unwrap();
        assert!(ms > 0.0 && speedup > 0.0, "{line}");
        assert!(
            line["reference_torch"]
                .as_str()
                .is_some_and(|v| v.starts_with("2.")),
            "{line}"
        );
    }
}

#[test]
fn a_reference_that_dies_before_answering_is_reported() {
    let out = bench_tiny(&["--batch", "1", "--reference-cmd", "exit 3; :"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("reference exited"), "{stderr}");
}

/// Load does not slow the arms alike (the reference's threads spin on a contended core), so a
/// line says whether anything else ran: under a busy loop it is not quiet.
#[test]
fn a_run_disturbed_by_another_process_is_flagged() {
    let cmd = reference_cmd();
    let hog = Reaped::busy_loop();
    let out = bench_tiny(&[
        "--batch",
        "1",
        "--runs",
        "3",
        "--threads",
        "2",
        "--json",
        "--reference-cmd",
        &cmd,
    ]);
    drop(hog);
    let lines = json_lines(&out);
    let line = &lines[0];
    assert_eq!(line["quiet"], false, "{line}");
    assert!(
        line["other_cores"].as_f64().is_some_and(|o| o > 0.05),
        "{line}"
    );
}

/// cpu-small's random weights exist only in memory: the file written for the reference must
/// give it the same model (same decision).
#[test]
fn cpu_small_random_weights_reach_the_reference() {
    let cmd = reference_cmd();
    let lines = json_lines(&bench(&[
        "--config",
        "cpu-small",
        "--batch",
        "2",
        "--runs",
        "1",
        "--threads",
        "2",
        "--group",
        "0",
        "--json",
        "--no-roofline",
        "--reference-cmd",
        &cmd,
    ]));
    let line = &lines[0];
    assert_eq!(line["config"], "cpu-small");
    assert_eq!(line["reference_same_best"], true, "{line}");
    let diff = line["reference_max_abs_advantage_diff"].as_f64().unwrap();
    assert!(diff <= 2e-4, "{line}");
}

/// A reference that loads and then never answers costs the timeout, not the bench.
#[test]
fn a_reference_that_stops_answering_is_killed_after_the_timeout() {
    let out = bench_tiny(&[
        "--batch",
        "1",
        "--reference-timeout-s",
        "2",
        "--reference-cmd",
        "echo '{\"ready\": true, \"torch\": \"none\", \"pid\": '$$'}'; sleep 60; :",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("did not answer within 2 s"), "{stderr}");
}
