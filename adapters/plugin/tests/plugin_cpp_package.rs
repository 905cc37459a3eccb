//! The C/C++ package as a user gets it: `install-plugin.sh` installs the built library, headers,
//! CMake config and pkg-config file into a fresh prefix; `examples/cpp` (over the header-only
//! `weaver_plugin.hpp`, built with `-fno-exceptions`) is configured with `find_package` and run
//! against decisions this test publishes; the same source also builds from `pkg-config` flags.

// The shared test helpers (here: `make_executable`), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod package_common;

use package_common::{crate_dir, header_abi, target_profile_dir};

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::services::{monotonic_ns, Stream, EVENT_SAMPLE_READY};
use shm_types::{PlanDecision, RobotState, WeaverIpc};
use weaver_motion::adapter::ChunkView;
use weaver_motion::command::{CommandModel, JointTargets};
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

fn run_ok(cmd: &mut Command, what: &str) -> Output {
    let out = cmd.output().unwrap_or_else(|e| {
        panic!("{what}: cannot run ({e}); tools/test.sh installs cmake, g++ and pkg-config")
    });
    assert!(
        out.status.success(),
        "{what} failed: {:?}\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Installs into a fresh prefix from this build's cdylib/staticlib.
fn install(prefix: &Path) {
    let out = package_common::install_plugin(prefix);
    // Not a system prefix: no ldconfig, but how a binary finds the library (the rpath below).
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        said.contains(&format!("-Wl,-rpath,{}/lib", prefix.display()))
            && !said.contains("ldconfig:"),
        "{said}"
    );
    let soname = format!("lib/libweaver_plugin.so.{}", header_abi());
    for f in [
        soname.as_str(),
        "lib/libweaver_plugin.so",
        "lib/libweaver_plugin.a",
        "include/weaver_plugin.h",
        "include/weaver_plugin.hpp",
        "lib/cmake/weaver_plugin/weaver_pluginConfig.cmake",
        "lib/cmake/weaver_plugin/weaver_pluginConfigVersion.cmake",
        "lib/pkgconfig/weaver_plugin.pc",
    ] {
        assert!(prefix.join(f).is_file(), "{f} not installed");
    }
}

#[test]
fn install_runs_ldconfig_when_asked() {
    // A stand-in ldconfig first on PATH records that it ran (the real one needs root and a
    // system prefix, and would touch the machine's loader cache).
    let tmp = std::env::temp_dir().join(format!("weaver_ldconfig_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let bin = tmp.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let marker = tmp.join("ran");
    let fake = bin.join("ldconfig");
    std::fs::write(&fake, format!("#!/bin/sh\ntouch {}\n", marker.display())).unwrap();
    std::fs::set_permissions(&fake, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let out = run_ok(
        Command::new(crate_dir().join("install-plugin.sh"))
            .arg("--prefix")
            .arg(tmp.join("prefix"))
            .arg("--lib-dir")
            .arg(target_profile_dir())
            .arg("--ldconfig")
            .env("PATH", path),
        "install-plugin.sh --ldconfig",
    );
    assert!(marker.exists(), "ldconfig did not run: {out:?}");
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        said.contains("ran ldconfig") && !said.contains("rpath"),
        "{said}"
    );
    let _ = std::fs::remove_dir_all(&tmp);
}

fn cmake_build(prefix: &Path, build: &Path) -> PathBuf {
    run_ok(
        Command::new("cmake")
            .arg("-S")
            .arg(crate_dir().join("examples/cpp"))
            .arg("-B")
            .arg(build)
            .arg(format!("-DCMAKE_PREFIX_PATH={}", prefix.display()))
            .arg("-DCMAKE_BUILD_TYPE=Release"),
        "cmake configure",
    );
    run_ok(
        Command::new("cmake").arg("--build").arg(build),
        "cmake --build",
    );
    let exe = build.join("sim_loop_cpp");
    common::make_executable(&exe);
    exe
}

fn pkg_config_build(prefix: &Path, out: &Path) -> PathBuf {
    let flags = run_ok(
        Command::new("pkg-config")
            .args(["--cflags", "--libs", "weaver_plugin"])
            .env("PKG_CONFIG_PATH", prefix.join("lib/pkgconfig")),
        "pkg-config",
    );
    let flags = String::from_utf8(flags.stdout).unwrap();
    assert!(flags.contains("-lweaver_plugin"), "{flags}");
    let exe = out.join("sim_loop_pkgconfig");
    run_ok(
        Command::new("g++")
            .args([
                "-std=c++17",
                "-O1",
                "-Wall",
                "-Wextra",
                "-Werror",
                "-fno-exceptions",
            ])
            .arg(crate_dir().join("examples/cpp/sim_loop.cpp"))
            .args(flags.split_whitespace())
            .arg(format!("-Wl,-rpath,{}", prefix.join("lib").display()))
            .arg("-o")
            .arg(&exe),
        "g++ with pkg-config flags",
    );
    common::make_executable(&exe);
    exe
}

fn summary_field(stdout: &str, line: &str, name: &str) -> String {
    let summary = stdout
        .lines()
        .find(|l| l.starts_with(line))
        .unwrap_or_else(|| panic!("no {line} line in {stdout}"));
    summary
        .split_whitespace()
        .find_map(|kv| kv.strip_prefix(&format!("{name}=")))
        .unwrap_or_else(|| panic!("{name} in {summary}"))
        .to_string()
}

#[test]
fn cmake_and_pkg_config_packages_build_a_cpp_loop_that_follows_decisions() {
    let tmp = std::env::temp_dir().join(format!("weaver_cpp_pkg_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let prefix = tmp.join("prefix");
    install(&prefix);
    let exe = cmake_build(&prefix, &tmp.join("build"));
    let pc_exe = pkg_config_build(&prefix, &tmp);

    // Both binaries load the installed library by its versioned name, not the build tree's.
    let soname = format!("libweaver_plugin.so.{}", header_abi());
    for exe in [&exe, &pc_exe] {
        let ldd = run_ok(Command::new("ldd").arg(exe), "ldd");
        let ldd = String::from_utf8_lossy(&ldd.stdout);
        assert!(
            ldd.contains(&format!(
                "{soname} => {}",
                prefix.join("lib").join(&soname).display()
            )),
            "{ldd}"
        );
    }

    // The loop opens with Plugin::open_at under a private root, as the shipped deployment does
    // (weaverd.toml [ipc] root); a plugin on the default root would never see this decision.
    // Short: iceoryx2 puts unix sockets under it.
    let root = std::env::temp_dir().join(format!("wvc{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let ipc = WeaverIpc::unique_for_test("cpppkg")
        .with_root(&root)
        .unwrap();
    let node = ipc.node::<ipc::Service>("test-daemon").unwrap();
    let publisher = ipc
        .publisher::<_, PlanDecision>(&node, Stream::Decisions)
        .unwrap();
    let notifier = ipc.notifier(&node, Stream::Decisions).unwrap();
    let subscriber = ipc
        .subscriber::<_, RobotState>(&node, Stream::RobotState)
        .unwrap();

    let q_start = [0.1, -0.3, 0.2, -2.0, 0.1, 1.8, 0.8];
    let child = Command::new(&exe)
        .env("WEAVER_IPC_ROOT", &root)
        .arg(&ipc.domain)
        .arg("2500")
        .args(q_start.iter().map(|v| format!("{v:.17}")))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let measured = loop {
        if let Ok(Some(s)) = subscriber.receive() {
            break *s.payload();
        }
        assert!(Instant::now() < deadline, "no RobotState from the C++ loop");
        std::thread::sleep(Duration::from_millis(2));
    };
    assert_eq!(measured.q, q_start);

    // One decision from rest at the measured position.
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    let mut targets = JointTargets::default();
    let chunk: Vec<f32> = (0..9)
        .flat_map(|_| [0.5f32, 0.3, -0.4, 0.6, 0.0, -0.5, 0.7, 1.0])
        .collect();
    let start = CommandedState::at_rest(measured.q, measured.gripper);
    CommandModel::default().from_chunk(
        &ChunkView::new(&chunk, 1, 9, 9).unwrap(),
        0,
        &start.q_rad,
        &lim,
        &mut targets,
    );
    // SAFETY: all-zero is a valid PlanDecision (numbers only); every checked field is set below.
    let mut d: Box<PlanDecision> = unsafe { Box::new_zeroed().assume_init() };
    gen.generate(
        &start,
        &targets,
        // Activation 200 ms ahead: a loaded machine can delay the delivery by tens of ms, and a
        // trajectory whose activation has passed is refused (never joined mid-motion).
        monotonic_ns() + 200_000_000,
        &mut d.trajectory,
    )
    .unwrap();
    d.header = MessageHeader::new(MessageKind::PlanDecision, 1, monotonic_ns());
    d.n_candidates = 1;
    d.evaluated_candidates = 1;
    d.validate().expect("test decision is valid");
    let last = d.trajectory.n_samples as usize - 1;
    let final_q: Vec<f64> = d.trajectory.position(last)[..7].to_vec();
    publisher.send_copy(*d).unwrap();
    notifier
        .notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY))
        .unwrap();

    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "sim_loop_cpp failed: {:?}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    // Before the first report: NoState, and the measured fallback back unchanged (the wrapper
    // once mapped code 4 to Unknown and overwrote the fallback with the C side's NaN).
    assert!(
        stdout.contains("before report: status no_state, fallback kept"),
        "{stdout}"
    );
    // Plugin::reset: the first command after it is the position reported after it.
    assert!(
        stdout.contains("after reset: no_state then no_trajectory at the reported q"),
        "{stdout}"
    );
    // A closed Plugin gives NaN, not all-zero joints (outside joint 4's range).
    assert!(
        stdout.contains("closed: status not_open, no command"),
        "{stdout}"
    );
    let count = |name: &str| -> u64 { summary_field(&stdout, "summary", name).parse().unwrap() };
    assert!(count("no_trajectory") > 0, "{stdout}");
    // How many cycles fall inside the trajectory depends on scheduling; the end position is exact.
    assert!(count("tracking") > 0, "{stdout}");
    assert!(count("holding_end") > 0, "{stdout}");
    assert_eq!(summary_field(&stdout, "stats", "received"), "1");
    assert_eq!(summary_field(&stdout, "stats", "activated"), "1");
    assert_eq!(summary_field(&stdout, "stats", "rejected"), "0");
    assert_eq!(summary_field(&stdout, "stats", "no_setpoints"), "0");
    let q_end: Vec<f64> = summary_field(&stdout, "summary", "final_q")
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    for j in 0..7 {
        assert!((q_end[j] - final_q[j]).abs() < 1e-8, "joint {j}");
    }

    // The pkg-config build of the same source runs too: without a daemon it holds the start.
    let other = ipc.domain.clone() + "_nodaemon";
    let out = run_ok(
        Command::new(&pc_exe)
            .env_remove("WEAVER_IPC_ROOT")
            .arg(&other)
            .arg("200")
            .args(q_start.iter().map(|v| format!("{v:.17}"))),
        "sim_loop_pkgconfig",
    );
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert_eq!(summary_field(&stdout, "summary", "no_trajectory"), "200");
    assert_eq!(summary_field(&stdout, "summary", "tracking"), "0");
    assert_eq!(summary_field(&stdout, "stats", "received"), "0");
    // A start outside the joint range (q3 = 0): NoState every cycle, nothing commanded (never
    // NaN), and not a success.
    let outside = [0.0, -0.3, 0.0, 0.0, 0.0, 1.8, 0.8];
    let out = Command::new(&pc_exe)
        .env_remove("WEAVER_IPC_ROOT")
        .arg(&other)
        .arg("50")
        .args(outside.iter().map(|v| format!("{v:.17}")))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("violates the joint range"),
        "{out:?}"
    );
    assert_eq!(summary_field(&stdout, "summary", "no_state"), "50");
    let q_end: Vec<f64> = summary_field(&stdout, "summary", "final_q")
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(q_end, outside, "the robot stays where it is");
    // A relative root is refused: open_at gives an empty Plugin, and the loop stops before it
    // starts instead of sitting on a root no daemon uses; it says why.
    let out = Command::new(&pc_exe)
        .env("WEAVER_IPC_ROOT", "run/weaver/iceoryx2")
        .arg(&other)
        .arg("10")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("open_at"),
        "{out:?}"
    );
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("run/weaver/iceoryx2"),
        "the reason names the root: {out:?}"
    );
    let _ = std::fs::remove_dir_all(&tmp);
    let _ = std::fs::remove_dir_all(&root);
}

/// Whether the dynamic loader started `exe` (it exits 1 with its usage when given no arguments):
/// the loader's own refusal to find a library is `Err` with its message.
fn loader_starts(exe: &Path) -> Result<(), String> {
    let out = Command::new(exe).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    if stderr.contains("error while loading shared libraries") {
        return Err(stderr);
    }
    assert!(
        out.status.code() == Some(1) && stderr.starts_with("usage:"),
        "usage exit expected: {out:?}"
    );
    Ok(())
}

/// The installed shared library is `libweaver_plugin.so.<C ABI>` (its SONAME) with the link-time
/// name `libweaver_plugin.so` pointing at it: a loop needs only the versioned name to run, and one
/// built against this ABI does not start on a library of another (rather than calling functions
/// whose meaning changed on a robot).
#[test]
fn the_installed_library_carries_its_c_abi_in_its_name() {
    let tmp = std::env::temp_dir().join(format!("weaver_soname_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let prefix = tmp.join("prefix");
    install(&prefix);
    let lib = prefix.join("lib");
    let abi = header_abi();
    let soname = format!("libweaver_plugin.so.{abi}");
    assert_eq!(
        std::fs::read_link(lib.join("libweaver_plugin.so")).unwrap(),
        PathBuf::from(&soname),
        "the link-time name points at the versioned file"
    );
    let exe = pkg_config_build(&prefix, &tmp);
    loader_starts(&exe).unwrap();

    // Run time needs the SONAME only.
    std::fs::remove_file(lib.join("libweaver_plugin.so")).unwrap();
    loader_starts(&exe).unwrap();

    // A library of the next C ABI in its place: the loop does not start.
    let next = format!("libweaver_plugin.so.{}", abi + 1);
    std::fs::rename(lib.join(&soname), lib.join(&next)).unwrap();
    let refused = loader_starts(&exe).unwrap_err();
    assert!(refused.contains(&soname), "{refused}");

    // Reinstalling over an install that left a plain file under the link-time name (as one
    // before versioned names did) puts the link back.
    std::fs::write(lib.join("libweaver_plugin.so"), b"old").unwrap();
    install(&prefix);
    assert_eq!(
        std::fs::read_link(lib.join("libweaver_plugin.so")).unwrap(),
        PathBuf::from(&soname)
    );
    loader_starts(&exe).unwrap();
    let _ = std::fs::remove_dir_all(&tmp);
}
