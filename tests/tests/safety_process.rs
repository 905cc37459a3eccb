//! Motion safety against a real `weaverd` over real iceoryx2 services: a replayed batch from a
//! real peer is answered without setpoints, future frames / far deadlines / out-of-range commands
//! are refused with typed fallbacks (counted in `Status` v2), and `--check-config` names a
//! model-config size over the daemon's capacity instead of panicking on the first batch.

use std::time::Duration;

use shm_types::header::{MessageHeader, MessageKind};
use shm_types::services::{monotonic_ns, WeaverIpc};
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, DecisionReason, LatentFrame, TaskEmbedding};
use tests::{assets, program, scratch_dir, spawn_daemon, Client, Proc};
use tools::sim::synth::{fill_batch, fill_frame, fill_task, FrameLayout, HOME_Q_RAD};

const INSTRUCTION: u64 = 11;

fn frame(seq: u64, stamp_ns: u64) -> Box<LatentFrame> {
    let mut f = LatentFrame::boxed_zeroed();
    fill_frame(
        &mut f,
        FrameLayout::default(),
        3,
        seq,
        stamp_ns,
        &HOME_Q_RAD,
        0.0,
    );
    f
}

fn batch(seq: u64, frame_seq: u64, deadline_in: Duration) -> Box<CandidateBatch> {
    let mut b = CandidateBatch::boxed_zeroed();
    let now = monotonic_ns();
    fill_batch(
        &mut b,
        seq,
        frame_seq,
        INSTRUCTION,
        2,
        15,
        now + deadline_in.as_nanos() as u64,
        now,
        &HOME_Q_RAD,
        5,
    );
    b
}

fn decision(client: &Client, daemon: &Proc, seq: u64) -> Box<shm_types::PlanDecision> {
    let d = client
        .next_decision(Duration::from_secs(60))
        .unwrap_or_else(|| panic!("no decision for batch {seq}: {}", daemon.stderr()));
    assert_eq!(d.batch_seq, seq);
    d
}

#[test]
fn replays_future_frames_far_deadlines_and_out_of_range_commands_never_execute() {
    let ipc = WeaverIpc::unique_for_test("safety");
    let client = Client::open(&ipc);
    let dir = scratch_dir("safety");
    let daemon = spawn_daemon(&ipc.domain, &dir, "weaverd", &["--max-candidates", "2"]);
    assert!(
        client.wait_for_daemon(Duration::from_secs(60)),
        "daemon did not come up: {}",
        daemon.stderr()
    );
    let mut task = TaskEmbedding::boxed_zeroed();
    fill_task(&mut task, 1, INSTRUCTION, "stack", 32, monotonic_ns());
    client.send_task(&task);
    for seq in 1..=2 {
        client.send_frame(&frame(seq, monotonic_ns()));
        std::thread::sleep(Duration::from_millis(30));
    }
    // Frame 3 claims to be captured 30 s from now.
    client.send_frame(&frame(3, monotonic_ns() + 30_000_000_000));
    std::thread::sleep(Duration::from_millis(300));

    let first = batch(1, 2, Duration::from_secs(50));
    client.send_batch(&first);
    let d = decision(&client, &daemon, 1);
    assert!(d.reason().unwrap().is_model_choice(), "{:?}", d.reason());
    assert!(d.trajectory.n_samples > 0);

    // The very same batch, published again by the peer: answered, nothing to execute.
    client.send_batch(&first);
    let d = decision(&client, &daemon, 1);
    assert_eq!(d.reason(), Some(DecisionReason::FallbackReplayedBatch));
    assert_eq!(d.trajectory.n_samples, 0);

    // Conditioned on the future-stamped frame: it was refused, so there is no such context.
    client.send_batch(&batch(2, 3, Duration::from_secs(50)));
    assert_eq!(
        decision(&client, &daemon, 2).reason(),
        Some(DecisionReason::FallbackNoContext)
    );

    // A deadline an hour ahead (the default window is 60 s).
    client.send_batch(&batch(3, 2, Duration::from_secs(3600)));
    assert_eq!(
        decision(&client, &daemon, 3).reason(),
        Some(DecisionReason::FallbackInvalidInput)
    );

    // A joint-velocity command beyond the documented ±1.
    let mut wild = batch(4, 2, Duration::from_secs(50));
    wild.step_mut(1, 4)[2] = 3.0;
    client.send_batch(&wild);
    assert_eq!(
        decision(&client, &daemon, 4).reason(),
        Some(DecisionReason::FallbackInvalidInput)
    );

    // A stamp far in the future on the batch itself.
    let mut ahead = batch(5, 2, Duration::from_secs(50));
    ahead.header = MessageHeader::new(
        MessageKind::CandidateBatch,
        5,
        monotonic_ns() + 20_000_000_000,
    );
    client.send_batch(&ahead);
    assert_eq!(
        decision(&client, &daemon, 5).reason(),
        Some(DecisionReason::FallbackInvalidInput)
    );

    std::thread::sleep(Duration::from_millis(700));
    let s = client.latest_status(Duration::from_secs(3)).unwrap();
    assert_eq!(s.frames_rejected, 1, "{s:?}");
    assert_eq!(s.batches_rejected, 4, "{s:?}");
    assert_eq!(
        s.decisions_by_reason[DecisionReason::FallbackReplayedBatch as usize],
        1
    );
    assert_eq!(
        (s.compute_faults, s.send_failures, s.receive_errors),
        (0, 0, 0)
    );
}

/// A copy of the tiny model config with one top-level key replaced, and a daemon config using it.
fn config_with(dir: &std::path::Path, key: &str, value: &str) -> std::path::PathBuf {
    let model = assets().join("weaver-tiny-steer/config.yaml");
    let text = std::fs::read_to_string(&model).unwrap();
    let mut replaced = false;
    let mut patched = String::new();
    for l in text.lines() {
        if l.starts_with(&format!("{key}:")) {
            replaced = true;
            patched.push_str(&format!("{key}: {value}"));
        } else {
            patched.push_str(l);
        }
        patched.push('\n');
    }
    assert!(replaced, "no top-level {key} in {}", model.display());
    let yaml = dir.join("config.yaml");
    std::fs::write(&yaml, patched).unwrap();
    let toml = std::fs::read_to_string(assets().join("weaverd-tiny.toml")).unwrap();
    let a = assets();
    let toml = toml
        .replace(
            "config = \"weaver-tiny-steer/config.yaml\"",
            &format!("config = {:?}", yaml.display().to_string()),
        )
        .replace(
            "\"weaver-tiny-steer/",
            &format!("\"{}/weaver-tiny-steer/", a.display()),
        )
        .replace(
            "\"weaver-action-adapter/",
            &format!("\"{}/weaver-action-adapter/", a.display()),
        );
    let path = dir.join("weaverd.toml");
    std::fs::write(&path, toml).unwrap();
    path
}

#[test]
fn check_config_names_a_model_size_over_the_daemon_capacity() {
    for (key, value) in [("n_memory_frames", "20"), ("n_history", "9")] {
        let dir = scratch_dir(&format!("capacity_{key}"));
        let config = config_with(&dir, key, value);
        let out = std::process::Command::new(program("weaverd"))
            .arg("--check-config")
            .arg(&config)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{key}: {stderr}");
        assert!(
            stderr.contains(key) && stderr.contains(value) && !stderr.contains("panicked"),
            "{key}: {stderr}"
        );
    }
    // The unmodified copy passes (the test's rewriting is not what fails above).
    let dir = scratch_dir("capacity_ok");
    let config = config_with(&dir, "n_memory_frames", "6");
    let out = std::process::Command::new(program("weaverd"))
        .arg("--check-config")
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
