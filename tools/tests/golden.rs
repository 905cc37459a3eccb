//! `weaver-golden` as a user runs it: exit status 0 and a PASS line on the shipped fixtures.

use std::path::PathBuf;
use std::process::Command;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/fixtures")
}

fn run(dir: &str) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_weaver-golden"))
        .arg(fixtures().join(dir))
        .output()
        .expect("weaver-golden runs");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

#[test]
fn weaver_golden_passes_on_the_steer_fixture() {
    let (ok, text) = run("weaver-tiny-steer");
    assert!(
        ok && text.contains("PASS") && text.contains("best 2 (expected 2) ok"),
        "{text}"
    );
}

#[test]
fn weaver_golden_passes_on_the_pyramid_fixture() {
    let (ok, text) = run("weaver-tiny-pyramid");
    assert!(
        ok && text.contains("PASS") && text.contains("best 1 (expected 1) ok"),
        "{text}"
    );
}

#[test]
fn weaver_golden_dispatches_adapter_fixtures_to_the_adapter_check() {
    let (ok, text) = run("adapter");
    assert!(
        ok && text.contains("adapter fixture") && text.contains("PASS"),
        "{text}"
    );
}

#[test]
fn weaver_golden_fails_with_status_2_on_a_folder_that_is_not_a_fixture() {
    let out = Command::new(env!("CARGO_BIN_EXE_weaver-golden"))
        .arg(std::env::temp_dir().join("weaver-golden-no-such-dir"))
        .output()
        .expect("weaver-golden runs");
    assert_eq!(out.status.code(), Some(2));
}
