//! The README's libfranka snippet, as written there: extracted from `adapters/README.md`,
//! compiled with `tests/franka_stub` (libfranka's names and signatures, no robot) against the
//! plugin as `install-plugin.sh` installs it, and run through a reflex: `control()` at q_a throws, the arm is moved to q_b,
//! `control()` is entered again. No daemon: the plugin holds what it measured.

use std::path::{Path, PathBuf};
use std::process::Command;

use shm_types::WeaverIpc;

mod package_common;

/// The first ```cpp block of the README's `### libfranka` section.
fn libfranka_snippet() -> String {
    let readme =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../README.md"))
            .unwrap();
    let section = &readme[readme.find("### libfranka").expect("libfranka section")..];
    let start = section.find("```cpp\n").expect("a cpp block") + "```cpp\n".len();
    let len = section[start..].find("```").expect("block end");
    section[start..start + len].to_string()
}

fn build(dir: &Path) -> PathBuf {
    let tests = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/franka_stub");
    let prefix = dir.join("prefix");
    package_common::install_plugin(&prefix);
    let snippet = dir.join("snippet.cpp");
    std::fs::write(&snippet, libfranka_snippet()).unwrap();
    let exe = dir.join("readme_harness");
    let out = Command::new("g++")
        .args(["-std=c++17", "-O1", "-Wall", "-Wextra", "-Werror"])
        .arg(&snippet)
        .arg(tests.join("readme_harness.cpp"))
        .arg("-I")
        .arg(&tests)
        .arg("-I")
        .arg(prefix.join("include"))
        .arg("-L")
        .arg(prefix.join("lib"))
        .arg(format!("-Wl,-rpath,{}", prefix.join("lib").display()))
        .args(["-lweaver_plugin", "-o"])
        .arg(&exe)
        .output()
        .expect("g++ runs (tools/test.sh installs it)");
    assert!(
        out.status.success(),
        "the README's libfranka snippet does not compile:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    exe
}

fn run(exe: &Path, domain: &str, root: &str, gripper: &str) -> String {
    let out = Command::new(exe)
        .args([domain, root, gripper])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn the_readme_libfranka_loop_compiles_and_restarts_from_the_measured_position() {
    let dir = std::env::temp_dir().join(format!("weaver_readme_franka_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let exe = build(&dir);
    let domain = WeaverIpc::unique_for_test("readme_franka").domain;

    // Default root, a gripper: the first command of each control() is the measured position,
    // also after the reflex (the arm was moved to q_b), and nothing non-finite reaches libfranka.
    let out = run(&exe, &domain, "-", "0.25");
    assert!(
        out.contains("rc=0 runs=2 recoveries=1 non_finite=0 gripper_cmd=0.250"),
        "{out}"
    );
    assert!(out.contains("run0 first_command=measured"), "{out}");
    // Without weaver_plugin_reset: the held q_a, a jump libfranka refuses.
    assert!(out.contains("run1 first_command=measured"), "{out}");

    // A measured gripper that is NaN: nothing latches, the plugin reports NO_STATE (NaN outputs)
    // every cycle, and the snippet sends the measured q instead (gripper command untouched).
    let out = run(&exe, &domain, "-", "nan");
    assert!(
        out.contains("rc=0 runs=2 recoveries=1 non_finite=0 gripper_cmd=-1.000"),
        "{out}"
    );
    assert!(out.contains("run1 first_command=measured"), "{out}");

    // A relative root: open_at gives NULL and the snippet never enters control().
    let out = run(&exe, &domain, "run/weaver/iceoryx2", "0.25");
    assert!(out.contains("rc=1 runs=0 recoveries=0"), "{out}");
    std::fs::remove_dir_all(&dir).ok();
}
