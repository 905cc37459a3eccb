//! `weaver-sim` and `weaver-stress` refuse option values they cannot run with: exit 2 with a
//! message naming the option, before they open a port or start a process. Such values used to
//! panic (a zero camera rate overflowed the frame clock, an infinite startup timeout panicked
//! in `Duration::from_secs_f64`) or run something else than asked (`--seconds 1e300` ran for no
//! time at all and exited 0).

use std::process::Command;

/// Runs `program args…`: its exit code and stderr.
fn run(program: &str, args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(program)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("run {program}: {e}"));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn assert_refused(program: &str, args: &[&str], option: &str) {
    let (code, stderr) = run(program, args);
    assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    assert_eq!(code, Some(2), "{args:?}: {stderr}");
    assert!(stderr.contains(option), "{args:?}: {stderr}");
}

#[test]
fn weaver_sim_refuses_a_zero_camera_rate_an_endless_run_and_a_deadline_not_above_zero() {
    let sim = env!("CARGO_BIN_EXE_weaver-sim");
    // A domain of its own: nothing may reach the default one if an option slipped through.
    let domain = format!("sim_cli_{}", std::process::id());
    let base = ["--domain", domain.as_str(), "--no-robot"];
    for (args, option) in [
        (&["--frame-hz", "0"][..], "--frame-hz 0"),
        (&["--frame-hz=-1"], "--frame-hz -1"),
        (&["--seconds", "1e300"], "--seconds"),
        (&["--seconds", "inf"], "--seconds inf"),
        (&["--deadline-ms", "0"], "--deadline-ms 0"),
        (&["--deadline-ms=-5"], "--deadline-ms -5"),
        (&["--deadline-ms", "NaN"], "--deadline-ms NaN"),
        (&["--frames-per-batch", "0"], "--frames-per-batch 0"),
        (&["--candidates", "17"], "--candidates 17"),
    ] {
        let all: Vec<&str> = base.iter().chain(args).copied().collect();
        assert_refused(sim, &all, option);
    }
}

#[test]
fn weaver_stress_refuses_an_infinite_startup_timeout_an_endless_run_and_a_bad_deadline() {
    let stress = env!("CARGO_BIN_EXE_weaver-stress");
    let out = std::env::temp_dir().join(format!("stress-cli-{}", std::process::id()));
    let out = out.to_str().unwrap();
    for (args, option) in [
        (
            &["--startup-timeout-s", "inf"][..],
            "--startup-timeout-s inf",
        ),
        (&["--startup-timeout-s", "0"], "--startup-timeout-s 0"),
        (&["--seconds", "1e300"], "--seconds"),
        (&["--deadline-ms", "0"], "--deadline-ms 0"),
        (&["--deadline-ms", "NaN"], "--deadline-ms NaN"),
        (&["--margin-ms=-1"], "--margin-ms -1"),
    ] {
        let all: Vec<&str> = ["--scenario", "nominal", "--out", out]
            .iter()
            .chain(args)
            .copied()
            .collect();
        assert_refused(stress, &all, option);
    }
    assert!(
        !std::path::Path::new(out).exists(),
        "a refused run wrote its output folder"
    );
}
