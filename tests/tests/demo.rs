//! The README's main job: weaver-demo runs weaverd + weaver-sim as processes, writes an MCAP log
//! whose decisions replay bit-for-bit, and prints the audit summary.

use std::process::Command;

use tests::{program, scratch_dir};

/// Runs weaver-demo for `seconds` into `out` (2 candidates, a 3 s deadline) and returns its
/// stdout, asserting it succeeded.
fn demo(seconds: &str, out: &std::path::Path) -> String {
    let run = Command::new(program("weaver-demo"))
        .args([
            "--seconds",
            seconds,
            "--candidates",
            "2",
            "--deadline-ms",
            "3000",
            "--out",
        ])
        .arg(out)
        .output()
        .expect("run weaver-demo");
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(
        run.status.success(),
        "weaver-demo failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    stdout
}

#[test]
fn the_demo_runs_the_stack_writes_a_replayable_log_and_prints_the_audit() {
    let out = scratch_dir("demo");
    let stdout = demo("4", &out);
    assert!(stdout.contains("on time: 100.00 %"), "{stdout}");
    assert!(stdout.contains("\"lost\":0"), "{stdout}");
    let replay = Command::new(program("weaver-audit"))
        .args(["replay", "--model"])
        .arg(tests::assets().join("weaver-tiny-steer/model.safetensors"))
        .arg(out.join("mcap"))
        .output()
        .expect("run weaver-audit replay");
    let report = String::from_utf8_lossy(&replay.stdout);
    assert!(
        replay.status.success(),
        "replay: {report}{}",
        String::from_utf8_lossy(&replay.stderr)
    );
    assert!(report.contains(" 0 mismatches"), "{report}");
    assert!(!report.contains("replayed 0 decisions"), "{report}");

    // Run again into the same folder, as anyone trying the README does: the summary is of this
    // run only, not of the earlier run's log left beside it.
    let stdout = demo("2", &out);
    assert!(stdout.contains("files: 1\n"), "{stdout}");
    assert!(
        stdout.contains("removed 1 log file(s) of an earlier run"),
        "{stdout}"
    );
}
