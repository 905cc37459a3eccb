//! Builds `examples/sim_loop.c` against the plugin as `install-plugin.sh` installs it, runs it as
//! a separate process (a simulated 1 kHz loop) and feeds it decisions over iceoryx2 from this
//! test process, in a domain of its own.

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod package_common;

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::services::{monotonic_ns, Stream, EVENT_SAMPLE_READY};
use shm_types::{PlanDecision, RobotState, WeaverIpc};
use weaver_motion::adapter::ChunkView;
use weaver_motion::command::{CommandModel, JointTargets};
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

/// One example process at a time: the loop runs on the real clock, and a compiler or a second
/// loop beside it on a small machine makes it skip cycles (a slow loop is held).
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// Compiles the example into `<dir>/sim_loop`, a folder of its own per `label`, against the
/// package installed into `<dir>`: the tests of this binary run in parallel threads of one
/// process, and each removes its folder when done (see [`remove_example`]).
fn build_example(label: &str) -> PathBuf {
    let prefix =
        std::env::temp_dir().join(format!("weaver_sim_loop_{label}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&prefix);
    package_common::install_plugin(&prefix);
    let out = prefix.join("sim_loop");
    let status = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-O1"])
        .arg(package_common::crate_dir().join("examples/sim_loop.c"))
        .arg("-I")
        .arg(prefix.join("include"))
        .arg("-L")
        .arg(prefix.join("lib"))
        .arg(format!("-Wl,-rpath,{}", prefix.join("lib").display()))
        .args(["-lweaver_plugin", "-lm", "-o"])
        .arg(&out)
        .status()
        .expect("cc runs");
    assert!(status.success(), "compiling sim_loop.c failed");
    common::make_executable(&out);
    out
}

/// Removes what [`build_example`] made.
fn remove_example(exe: &std::path::Path) {
    std::fs::remove_dir_all(exe.parent().unwrap()).ok();
}

fn decision(seq: u64, traj: &shm_types::SetpointTrajectory) -> Box<PlanDecision> {
    // SAFETY: all-zero is a valid PlanDecision (numbers only); every checked field is set below.
    let mut d: Box<PlanDecision> = unsafe { Box::new_zeroed().assume_init() };
    d.header = MessageHeader::new(MessageKind::PlanDecision, seq, monotonic_ns());
    d.n_candidates = 1;
    d.evaluated_candidates = 1;
    d.trajectory = *traj;
    d.validate().expect("test decision is valid");
    d
}

#[test]
fn c_example_follows_published_trajectories_then_holds() {
    let _serial = serial();
    let exe = build_example("follows");
    let ipc = WeaverIpc::unique_for_test("cexample");
    let node = ipc.node::<ipc::Service>("test-daemon").unwrap();
    let decisions = ipc
        .data_service::<_, PlanDecision>(&node, Stream::Decisions)
        .unwrap();
    let decision_events = ipc.event_service(&node, Stream::Decisions).unwrap();
    let states = ipc
        .data_service::<_, RobotState>(&node, Stream::RobotState)
        .unwrap();
    let publisher = decisions.publisher_builder().create().unwrap();
    let notifier = decision_events.notifier_builder().create().unwrap();
    let subscriber = states.subscriber_builder().create().unwrap();

    let q_start = [0.1, -0.3, 0.2, -2.0, 0.1, 1.8, 0.8];
    let run_ms = 4000;
    let child = Command::new(&exe)
        .arg(&ipc.domain)
        .arg(run_ms.to_string())
        .args(q_start.iter().map(|v| format!("{v:.17}")))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();

    // The plugin reports the simulated robot's state; wait for the first one.
    let deadline = Instant::now() + Duration::from_secs(10);
    let measured = loop {
        if let Ok(Some(s)) = subscriber.receive() {
            break *s.payload();
        }
        assert!(Instant::now() < deadline, "no RobotState from the plugin");
        std::thread::sleep(Duration::from_millis(2));
    };
    measured.validate().unwrap();
    assert_eq!(measured.q, q_start);
    assert_eq!(
        measured.plugin_status, 0,
        "NoTrajectory before the first decision"
    );

    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    let model = CommandModel::default();
    let mut targets = JointTargets::default();
    let mut traj: Box<shm_types::SetpointTrajectory> = unsafe { Box::new_zeroed().assume_init() };
    let chunk: Vec<f32> = (0..9)
        .flat_map(|_| [0.5f32, 0.3, -0.4, 0.6, 0.0, -0.5, 0.7, 1.0])
        .collect();
    let view = ChunkView::new(&chunk, 1, 9, 9).unwrap();

    // Decision 1 from rest at the measured position, activating shortly after publication.
    let start = CommandedState::at_rest(measured.q, measured.gripper);
    model.from_chunk(&view, 0, &start.q_rad, &lim, &mut targets);
    // Activation well after publication: a loaded machine may deliver the decision late, and
    // an activation already past is not what this test is about.
    let act1 = monotonic_ns() + 200_000_000;
    gen.generate(&start, &targets, act1, &mut traj).unwrap();
    publisher.send_copy(*decision(1, &traj)).unwrap();
    notifier
        .notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY))
        .unwrap();

    // Decision 2 switches mid-motion, 300 ms into the first, from its commanded state.
    let act2 = gen.aligned_activation(act1 + 300_000_000);
    let s2 = gen.commanded_state_at(act2).unwrap();
    assert!(
        s2.dq_rad_s.iter().any(|v| v.abs() > 0.05),
        "switch happens while moving"
    );
    let back: Vec<f32> = (0..9)
        .flat_map(|_| [-0.5f32, -0.2, 0.4, -0.3, 0.2, 0.5, -0.7, 0.0])
        .collect();
    model.from_chunk(
        &ChunkView::new(&back, 1, 9, 9).unwrap(),
        0,
        &s2.q_rad,
        &lim,
        &mut targets,
    );
    gen.generate(&s2, &targets, act2, &mut traj).unwrap();
    let final_q: Vec<f64> = traj.position(traj.n_samples as usize - 1)[..7].to_vec();
    let final_gripper = traj.position(traj.n_samples as usize - 1)[7];
    // Decision 2 is sent once decision 1 is running (50 ms after its activation), so it
    // switches a trajectory that is really executing; sent earlier it would replace decision 1
    // before it ever ran and be refused as not at its join state.
    while monotonic_ns() < act1 + 50_000_000 {
        std::thread::sleep(Duration::from_millis(5));
    }
    publisher.send_copy(*decision(2, &traj)).unwrap();
    notifier
        .notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY))
        .unwrap();

    // An invalid decision (sample beyond the joint-4 limit) must be rejected, not executed.
    let mut bad = decision(3, &traj);
    bad.trajectory.positions[5 * 8 + 3] = 0.5;
    bad.trajectory.activation_ns = monotonic_ns() + 2_000_000_000;
    publisher.send_copy(*bad).unwrap();
    // And one deliberately without setpoints (a replayed batch's answer): counted as such.
    let mut empty = decision(4, &traj);
    empty.trajectory.n_samples = 0;
    publisher.send_copy(*empty).unwrap();
    notifier
        .notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY))
        .unwrap();

    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "sim_loop failed: {:?}\n{stdout}\n{stderr}",
        out.status
    );
    let summary = stdout
        .lines()
        .find(|l| l.starts_with("summary"))
        .expect("summary line");
    let field = |name: &str| -> String {
        summary
            .split_whitespace()
            .find_map(|kv| kv.strip_prefix(&format!("{name}=")))
            .unwrap_or_else(|| panic!("{name} in {summary}"))
            .to_string()
    };
    let count = |name: &str| field(name).parse::<u64>().unwrap();
    // How many 1 kHz cycles fall inside the trajectories depends on scheduling (a loaded machine
    // bunches or skips cycles), so only that tracking happened; reaching the end is checked below.
    assert!(count("tracking") > 0, "{stdout}");
    assert!(count("holding_end") > 0, "{stdout}");
    assert!(
        count("holding_stale") > 0,
        "daemon silence must be reported: {stdout}"
    );
    assert!(count("no_trajectory") > 0, "{stdout}");
    let q_end: Vec<f64> = field("final_q")
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    for j in 0..7 {
        assert!(
            (q_end[j] - final_q[j]).abs() < 1e-8,
            "joint {j}: {} vs {}",
            q_end[j],
            final_q[j]
        );
    }
    assert!((field("gripper").parse::<f64>().unwrap() - final_gripper).abs() < 1e-6);
    let stats = stdout.lines().find(|l| l.starts_with("stats")).unwrap();
    assert!(stats.contains("received=4"), "{stats}");
    assert!(stats.contains("no_setpoints=1"), "{stats}");
    assert!(stats.contains("rejected=1"), "{stats}");
    assert!(stats.contains("activated=2"), "{stats}");
    assert!(stats.contains("refused=0"), "{stats}");
    // The refusal is visible through the C ABI with its reason, not only as a count.
    let refusals = stdout.lines().find(|l| l.starts_with("refusals")).unwrap();
    assert!(
        refusals.contains("last=position_outside_limits seq=3"),
        "{refusals}"
    );
    assert!(
        refusals.contains(" position_outside_limits=1"),
        "{refusals}"
    );
    assert_eq!(
        refusals.split_whitespace().count(),
        4,
        "one reason only: {refusals}"
    );
    assert!(
        stdout.contains("before report: status 4 (no state)"),
        "{stdout}"
    );
    // weaver_plugin_reset: the next command is the position reported after it (NO_TRAJECTORY).
    assert!(
        stdout.contains("after reset: status 0, commands the reported position"),
        "{stdout}"
    );
    remove_example(&exe);
}

#[test]
fn a_start_outside_the_joint_range_is_not_reported_as_success() {
    // q3 = 0 lies outside joint 4's [-3.0718, -0.0698]: the plugin latches nothing and answers
    // NO_STATE with NaN every cycle. The example must neither take NaN as the robot's state nor
    // exit 0 (before: NaN passed its "violates limits" check, and it exited 0 with final_q=nan).
    let _serial = serial();
    let exe = build_example("outside");
    let ipc = WeaverIpc::unique_for_test("cexample_outside");
    let start = [0.0, -0.3, 0.0, 0.0, 0.0, 1.8, 0.8];
    let out = Command::new(&exe)
        .arg(&ipc.domain)
        .arg("100")
        .args(start.iter().map(|v| format!("{v:.17}")))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stdout}\n{stderr}");
    assert!(stderr.contains("violates the joint range"), "{stderr}");
    let summary = stdout
        .lines()
        .find(|l| l.starts_with("summary"))
        .expect("summary line");
    assert!(summary.contains(" no_state=100 "), "{summary}");
    assert!(summary.contains(" tracking=0 "), "{summary}");
    // The robot was never told anything: it stays at the start, never NaN.
    assert!(
        summary.contains("final_q=0.000000000,-0.300000000,0.000000000,0.000000000,"),
        "{summary}"
    );
    remove_example(&exe);
}
