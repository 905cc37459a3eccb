//! The Python client checks a measured state (a frame's `state`, a `RobotState`) with the
//! daemon's own plausibility rule before publishing it: its copies of the limits must be the
//! intake's values, or the client would pass what the daemon refuses (or refuse what it takes).

use std::path::PathBuf;
use std::process::Command;

use daemon::planner::intake::{MAX_MEASURED_JOINT_RAD, MEASURED_GRIPPER_SLACK};

/// The test suite's Python (tools/test.sh sets WEAVER_PYTHON), else the repository's venv.
fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("WEAVER_PYTHON") {
        return PathBuf::from(p);
    }
    workspace_root().join("target/weaver-venv/bin/python")
}

fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn python_measured_state_limits_match_the_intake() {
    let py = python();
    assert!(
        py.exists(),
        "no Python at {}; run tools/test.sh",
        py.display()
    );
    let out = Command::new(py)
        .arg(workspace_root().join("tools/python/weaver_client.py"))
        .arg("layout")
        .output()
        .expect("run weaver_client.py");
    assert!(
        out.status.success(),
        "weaver_client.py layout failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let layout: serde_json::Value = serde_json::from_slice(&out.stdout).expect("layout JSON");
    let limits = &layout["float_constants"];
    assert_eq!(
        limits["MAX_MEASURED_JOINT_RAD"].as_f64(),
        Some(MAX_MEASURED_JOINT_RAD)
    );
    assert_eq!(
        limits["MEASURED_GRIPPER_SLACK"].as_f64(),
        Some(MEASURED_GRIPPER_SLACK)
    );
}
