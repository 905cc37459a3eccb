//! `weaver-bench` as a user runs it from a clone: its default model folder is the copy shipped
//! in the repository, and `--json` prints one JSON document per line (a skipped roofline is
//! null, not NaN). Timing itself is never asserted.

use std::process::{Command, Output};

fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_weaver-bench"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn bench_json_lines_parse_without_a_roofline_from_the_shipped_model() {
    let out = bench(&[
        "--config",
        "tiny",
        "--batch",
        "1",
        "--runs",
        "1",
        "--threads",
        "1",
        "--json",
        "--no-roofline",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    assert_eq!(lines.len(), 1, "{stdout}");
    let line = &lines[0];
    assert_eq!(line["config"], "tiny");
    assert_eq!(line["batch"], 1);
    assert!(
        line["roofline_gflops"].is_null() && line["ratio"].is_null(),
        "{line}"
    );
    assert!(
        line["ms_median"].as_f64().is_some_and(|ms| ms > 0.0),
        "{line}"
    );
}

#[test]
fn a_missing_model_folder_is_named_in_the_error() {
    let out = bench(&[
        "--config",
        "tiny",
        "--batch",
        "1",
        "--runs",
        "1",
        "--tiny-dir",
        "/nonexistent/tiny",
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/tiny/config.yaml"), "{stderr}");
}
