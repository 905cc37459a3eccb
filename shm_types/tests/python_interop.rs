//! Real processes, real shared memory: a Python peer (`tools/python/interop_peer.py` on the
//! pinned `iceoryx2==0.10.0` wheel) publishes a `LatentFrame` that this Rust process must
//! receive byte-identical to the frame it builds itself from the documented pattern, and then
//! receives a `PlanDecision` published from here, whose fields it reports back as JSON.

mod common;

use std::io::Read;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{python, python_tool};
use iceoryx2::prelude::*;
use shm_types::services::Stream;
use shm_types::wire::WireMessage;
use shm_types::*;

const TIMEOUT: Duration = Duration::from_secs(30);

/// The frame `interop_peer.py` publishes, built from its documented pattern.
fn expected_frame() -> Box<LatentFrame> {
    let mut f = LatentFrame::boxed_zeroed();
    f.header = MessageHeader::new(MessageKind::LatentFrame, 1, 123_456_789);
    f.n_views = 2;
    f.tokens_per_view = 240;
    f.features_per_token = 64;
    for (j, s) in f.state.iter_mut().enumerate() {
        *s = j as f32 / 8.0 - 0.5;
    }
    for (i, v) in f.latents[..2 * 240 * 64].iter_mut().enumerate() {
        *v = ((i * 7919) % 65536) as f32 / 256.0 - 128.0;
    }
    f
}

fn expected_task() -> Box<TaskEmbedding> {
    let mut t = TaskEmbedding::boxed_zeroed();
    t.header = MessageHeader::new(MessageKind::TaskEmbedding, 1, 1_000);
    t.instruction_id = 77;
    let text = "pick up the red block — bitte".as_bytes();
    t.text[..text.len()].copy_from_slice(text);
    t.text_len = text.len() as u32;
    t.embedding_len = 128;
    for (i, v) in t.embedding[..128].iter_mut().enumerate() {
        *v = i as f32 / 64.0 - 1.0;
    }
    t
}

fn expected_batch() -> Box<CandidateBatch> {
    let mut b = CandidateBatch::boxed_zeroed();
    b.header = MessageHeader::new(MessageKind::CandidateBatch, 1, 1_500);
    b.frame_seq = 1;
    b.deadline_ns = 987_654_321;
    b.instruction_id = 77;
    b.n_candidates = 3;
    b.n_steps = 15;
    for c in 0..3 {
        for s in 0..15 {
            for (k, v) in b.step_mut(c, s).iter_mut().enumerate() {
                // Dyadic (exact in f32 and f64) and inside the documented command ranges.
                *v = (c as f32 + s as f32 / 16.0 + k as f32 / 256.0) / 4.0;
            }
        }
    }
    b
}

fn expected_robot() -> Box<RobotState> {
    let mut r = RobotState::boxed_zeroed();
    r.header = MessageHeader::new(MessageKind::RobotState, 1, 2_000);
    for j in 0..7 {
        r.q[j] = j as f64 * 0.25 - 1.0;
        r.dq[j] = 0.5 - j as f64 * 0.125;
        r.commanded_q[j] = j as f64 * 0.25 - 1.0 + 1.0 / 64.0;
    }
    r.gripper = 0.75;
    r.commanded_gripper = 0.5;
    r.plugin_status = 3;
    r
}

/// Copies the next sample of `sub` into `slot` if the slot is still empty.
fn take<T: WireMessage + core::fmt::Debug>(
    sub: &iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>,
    slot: &mut Option<Box<T>>,
) {
    if slot.is_some() {
        return;
    }
    if let Some(sample) = sub.receive().unwrap() {
        let mut copy = T::boxed_zeroed();
        copy.copy_from_bytes(sample.payload().as_bytes()).unwrap();
        *slot = Some(copy);
    }
}

fn assert_same_bytes(what: &str, got: &[u8], want: &[u8]) {
    assert_eq!(got.len(), want.len(), "{what}: size");
    if let Some(i) = got.iter().zip(want).position(|(a, b)| a != b) {
        panic!(
            "{what} from Python differs from the expected message at byte {i} of {}",
            want.len()
        );
    }
}

fn write_decision(d: &mut PlanDecision) {
    d.header = MessageHeader::new(MessageKind::PlanDecision, 1, 555);
    d.batch_seq = 42;
    d.frame_seq = 1;
    d.deadline_ns = 9_000_000_000;
    d.noise_seed = 0xDEAD_BEEF_1234;
    d.chosen_index = 2;
    d.reason = DecisionReason::BestDegraded as u32;
    d.n_candidates = 8;
    d.evaluated_candidates = 3;
    d.advantages[..3].copy_from_slice(&[-0.5, 0.25, 1.5]);
    for (i, b) in d.model_id.iter_mut().enumerate() {
        *b = i as u8 * 7;
    }
    d.trajectory.activation_ns = 10_000_000;
    d.trajectory.period_ns = 1_000_000;
    d.trajectory.n_samples = 1000;
    for k in 0..1000 {
        for c in 0..8 {
            d.trajectory.positions[k * 8 + c] = k as f64 * 0.001 + c as f64;
            d.trajectory.velocities[k * 8 + c] = if k == 0 { c as f64 * -0.5 } else { 1.0 };
        }
    }
}

struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn fail_with_stderr(child: &mut Child, what: &str) -> ! {
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    panic!("{what}; Python peer stderr:\n{err}");
}

#[test]
fn python_frame_to_rust_and_rust_decision_to_python() {
    let ipc = WeaverIpc::unique_for_test("py_interop");
    let node = ipc.node::<ipc::Service>("interop_rust").unwrap();
    // Both ports exist before the peer starts, so neither side's first sample can be missed.
    let frames = ipc
        .data_service::<ipc::Service, LatentFrame>(&node, Stream::Frames)
        .unwrap();
    let frame_sub = frames.subscriber_builder().create().unwrap();
    let tasks = ipc
        .data_service::<ipc::Service, TaskEmbedding>(&node, Stream::Task)
        .unwrap();
    let task_sub = tasks.subscriber_builder().create().unwrap();
    let batches = ipc
        .data_service::<ipc::Service, CandidateBatch>(&node, Stream::Batches)
        .unwrap();
    let batch_sub = batches.subscriber_builder().create().unwrap();
    let robots = ipc
        .data_service::<ipc::Service, RobotState>(&node, Stream::RobotState)
        .unwrap();
    let robot_sub = robots.subscriber_builder().create().unwrap();
    let decisions = ipc
        .data_service::<ipc::Service, PlanDecision>(&node, Stream::Decisions)
        .unwrap();
    let decision_pub = decisions.publisher_builder().create().unwrap();
    let decision_events = ipc.event_service(&node, Stream::Decisions).unwrap();
    let notifier = decision_events.notifier_builder().create().unwrap();

    let child = Command::new(python())
        .arg(python_tool("interop_peer.py"))
        .args(["--domain", &ipc.domain])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start Python peer");
    let mut child = KillOnDrop(child);

    // 1. Python -> Rust: every message the helpers publish, byte for byte.
    let mut frame: Option<Box<LatentFrame>> = None;
    let mut task: Option<Box<TaskEmbedding>> = None;
    let mut batch: Option<Box<CandidateBatch>> = None;
    let mut robot: Option<Box<RobotState>> = None;
    let start = Instant::now();
    while frame.is_none() || task.is_none() || batch.is_none() || robot.is_none() {
        take(&frame_sub, &mut frame);
        take(&task_sub, &mut task);
        take(&batch_sub, &mut batch);
        take(&robot_sub, &mut robot);
        if let Some(status) = child.0.try_wait().unwrap() {
            fail_with_stderr(
                &mut child.0,
                &format!("Python peer exited ({status}) before sending"),
            );
        }
        if start.elapsed() > TIMEOUT {
            fail_with_stderr(&mut child.0, "not every message arrived from Python");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let frame = frame.unwrap();
    assert_eq!(frame.validate(), Ok(()));
    assert_same_bytes("LatentFrame", frame.as_bytes(), expected_frame().as_bytes());
    let task = task.unwrap();
    assert_eq!(task.validate(), Ok(()));
    assert_eq!(task.text(), "pick up the red block — bitte");
    assert_same_bytes("TaskEmbedding", task.as_bytes(), expected_task().as_bytes());
    let batch = batch.unwrap();
    assert_eq!(batch.validate(), Ok(()));
    assert_same_bytes(
        "CandidateBatch",
        batch.as_bytes(),
        expected_batch().as_bytes(),
    );
    let robot = robot.unwrap();
    assert_eq!(robot.validate(), Ok(()));
    assert_same_bytes("RobotState", robot.as_bytes(), expected_robot().as_bytes());

    // 2. Rust -> Python: the decision, republished until the peer has it and exits.
    let start = Instant::now();
    let status = loop {
        let mut sample = decision_pub.loan_uninit().unwrap();
        write_decision(PlanDecision::zeroed_in(sample.payload_mut()));
        // SAFETY: zeroed_in initialised every byte.
        unsafe { sample.assume_init() }.send().unwrap();
        notifier.notify().unwrap();
        if let Some(status) = child.0.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > TIMEOUT {
            fail_with_stderr(&mut child.0, "Python peer did not report a PlanDecision");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    if !status.success() {
        fail_with_stderr(&mut child.0, &format!("Python peer failed ({status})"));
    }
    let mut out = String::new();
    child
        .0
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let d: serde_json::Value = serde_json::from_str(out.trim()).expect("peer prints one JSON line");
    assert_eq!(d["magic"], 0x3152_5657);
    assert_eq!(d["kind"], 5);
    assert_eq!(d["seq"], 1);
    assert_eq!(d["stamp_ns"], 555);
    assert_eq!(d["batch_seq"], 42);
    assert_eq!(d["frame_seq"], 1);
    assert_eq!(d["deadline_ns"], 9_000_000_000u64);
    assert_eq!(d["noise_seed"], 0xDEAD_BEEF_1234u64);
    assert_eq!(d["chosen_index"], 2);
    assert_eq!(d["reason"], "BestDegraded");
    assert_eq!(d["n_candidates"], 8);
    assert_eq!(d["evaluated_candidates"], 3);
    assert_eq!(
        d["model_id"],
        "00070e151c232a31383f464d545b626970777e858c939aa1a8afb6bdc4cbd2d9"
    );
    assert_eq!(d["advantages"], serde_json::json!([-0.5, 0.25, 1.5]));
    assert_eq!(d["activation_ns"], 10_000_000);
    assert_eq!(d["period_ns"], 1_000_000);
    assert_eq!(d["n_samples"], 1000);
    assert_eq!(
        d["last_position"],
        serde_json::json!([0.999, 1.999, 2.999, 3.999, 4.999, 5.999, 6.999, 7.999])
    );
    assert_eq!(
        d["first_velocity"],
        serde_json::json!([0.0, -0.5, -1.0, -1.5, -2.0, -2.5, -3.0, -3.5])
    );
}

#[test]
fn python_mirror_with_wrong_size_is_refused() {
    let ipc = WeaverIpc::unique_for_test("py_incompatible");
    let node = ipc.node::<ipc::Service>("interop_rust").unwrap();
    let _frames = ipc
        .data_service::<ipc::Service, LatentFrame>(&node, Stream::Frames)
        .unwrap();
    let out = Command::new(python())
        .arg(python_tool("interop_peer.py"))
        .args(["--domain", &ipc.domain, "--incompatible"])
        .output()
        .expect("start Python peer");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "an 8-bytes-short mirror was not refused ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("IncompatibleTypes"),
        "refused for another reason: {stdout}"
    );
}

/// Ctrl-C must stop a camera encoder or policy process blocked in the client's wait. A SIGINT
/// during the listener's wait surfaces from iceoryx2 as `ListenerWaitError('InterruptSignal')`,
/// which killed the peer with that error instead of a KeyboardInterrupt (67 of 80 runs under two
/// CPU hogs before the client treated it as a spurious wake-up). The client also gives Python its
/// handlers back after creating ports, in case iceoryx2 installs its own (0.10 does so on the
/// first `Node.wait`, which the client never calls).
#[test]
fn python_client_stays_interruptible() {
    use std::io::BufRead;
    let ipc = WeaverIpc::unique_for_test("py_sigint");
    let child = Command::new(python())
        .arg(python_tool("interop_peer.py"))
        .args(["--domain", &ipc.domain, "--sigint", "--timeout-s", "30"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start Python peer");
    let mut child = KillOnDrop(child);
    let mut stdout = std::io::BufReader::new(child.0.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    if line.trim() != "ready" {
        fail_with_stderr(&mut child.0, &format!("peer did not get ready: {line:?}"));
    }
    let killed = Command::new("kill")
        .args(["-INT", &child.0.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = child.0.wait().unwrap();
    let mut rest = String::new();
    stdout.read_to_string(&mut rest).unwrap();
    if !status.success() {
        fail_with_stderr(
            &mut child.0,
            &format!("SIGINT did not interrupt the client ({status})"),
        );
    }
    assert_eq!(rest.trim(), "KeyboardInterrupt");
}

/// Out-of-contract arguments to the Python helpers raise `ValueError`, and nothing reaches the
/// wire.
#[test]
fn python_helpers_reject_bad_input_before_sending() {
    let ipc = WeaverIpc::unique_for_test("py_bad_input");
    let node = ipc.node::<ipc::Service>("interop_rust").unwrap();
    let frames = ipc
        .data_service::<ipc::Service, LatentFrame>(&node, Stream::Frames)
        .unwrap();
    let frame_sub = frames.subscriber_builder().create().unwrap();
    let batches = ipc
        .data_service::<ipc::Service, CandidateBatch>(&node, Stream::Batches)
        .unwrap();
    let batch_sub = batches.subscriber_builder().create().unwrap();
    let robot = ipc
        .data_service::<ipc::Service, RobotState>(&node, Stream::RobotState)
        .unwrap();
    let robot_sub = robot.subscriber_builder().create().unwrap();
    let out = Command::new(python())
        .arg(python_tool("interop_peer.py"))
        .args(["--domain", &ipc.domain, "--bad-input"])
        .output()
        .expect("start Python peer");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "a helper accepted bad input ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        stdout
            .lines()
            .filter(|l| l.starts_with("rejected "))
            .count(),
        19
    );
    for line in [
        "rejected batch 17 candidates: n_candidates 17",
        "rejected batch ragged candidates: chunks[1]: 1 steps",
        "rejected batch joint command 1.5: chunks[0, 0, 0] (flat index 0)",
        "rejected batch frame_seq -1: frame_seq = -1",
        "rejected batch float deadline: deadline_ns must be an integer",
        "rejected frame joint beyond a turn: state[0] = 7.0 rad",
        "rejected robot gripper NaN: gripper = nan",
        "rejected robot commanded NaN: commanded_q[0] = nan rad",
    ] {
        assert!(stdout.contains(line), "{line:?} missing:\n{stdout}");
    }
    assert!(
        frame_sub.receive().unwrap().is_none(),
        "a rejected frame was published"
    );
    assert!(
        batch_sub.receive().unwrap().is_none(),
        "a rejected batch was published"
    );
    assert!(
        robot_sub.receive().unwrap().is_none(),
        "a rejected robot state was published"
    );
}
