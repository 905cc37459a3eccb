//! weaverd as a real process over real iceoryx2 services: decisions equal the in-process model's,
//! deadlines are honoured with on-time fallbacks, and bad batches get typed fallbacks while later
//! ones are served (recovery from SIGKILL, the configuration check and a full log disk:
//! `daemon_recovery.rs`).
//!
//! Robust on a loaded machine by construction: the tests wait for the daemon's own counters
//! (bounded waits that only turn a hang into a failure), never for a fixed time, and the deadline
//! test derives its window from the compute time the daemon reports, with a margin of seconds.

mod daemon_common;

use std::time::Duration;

use core::sync::atomic::AtomicBool;
use daemon::config::DaemonConfig;
use daemon::planner::backend::{PlanBackend, PlanJob, PlanResult};
use daemon::planner::scheduler::decision_seed;
use shm_types::limits::STATE_DIM;
use shm_types::{DecisionReason, LatentFrame};
use tests::assets;

use daemon_common::*;

#[test]
fn decisions_across_processes_equal_the_in_process_model_on_the_same_inputs() {
    let _serial = serial();
    let (_ipc, client, daemon) = start("equal", &["--max-candidates", "2"]);
    send_context(&client, 3);
    client.send_batch(&batch(1, 3, 2, Duration::from_secs(60)));
    let d = client
        .next_decision(Duration::from_secs(60))
        .unwrap_or_else(|| panic!("no decision: {}", daemon.stderr()));
    assert_eq!(d.reason(), Some(DecisionReason::Best));
    assert_eq!(
        (d.batch_seq, d.frame_seq, d.evaluated_candidates),
        (1, 3, 2)
    );

    // The same decision in this process, with the context the reference planner picks for head = 3
    // committed frames: memory R[max(0, 3 − (6 − j)·5)] = R[0] ×6, history R[1], R[2], zero
    // executed actions, candidates starting from the conditioned frame's state.
    let mut config = DaemonConfig::from_file(&assets().join("weaverd-tiny.toml")).unwrap();
    config.planner.max_candidates = 2;
    let seed = decision_seed(config.planner.noise_seed, 1);
    let mut loaded = daemon::app::load(config).unwrap();
    let layout = loaded.layout;
    let n = layout.frame_latents();
    let mut job = PlanJob::new(&layout);
    *job.batch = *batch(1, 3, 2, Duration::from_secs(60));
    let normalise = |s: &[f32; STATE_DIM], out: &mut [f32]| {
        for k in 0..STATE_DIM {
            out[k] = (s[k] - loaded.state_mean[k]) / (loaded.state_std[k] + 1e-8);
        }
    };
    let frames: Vec<Box<LatentFrame>> = (1..=3).map(frame).collect();
    for j in 0..6 {
        job.memory_latents[j * n..(j + 1) * n].copy_from_slice(&frames[0].latents[..n]);
        normalise(&frames[0].state, &mut job.memory_states[j * 8..(j + 1) * 8]);
    }
    for (j, f) in frames[1..].iter().enumerate() {
        job.history_latents[j * n..(j + 1) * n].copy_from_slice(&f.latents[..n]);
        normalise(&f.state, &mut job.history_states[j * 8..(j + 1) * 8]);
    }
    job.task.copy_from_slice(task().embedding());
    job.start_state = frames[2].state;
    job.seed = seed;
    job.candidates = 2;
    job.denoise_steps = 4;
    let mut expected = PlanResult::default();
    loaded
        .backend
        .plan(&job, &AtomicBool::new(false), &mut expected)
        .unwrap();
    assert_eq!(d.noise_seed, seed);
    assert_eq!(d.chosen_index as usize, expected.best);
    for c in 0..2 {
        assert_eq!(
            d.advantages[c].to_bits(),
            expected.advantages[c].to_bits(),
            "advantage {c}"
        );
    }
    assert!(d.trajectory.n_samples > 0);

    // Anchors independent of the backend call above:
    // 1. The daemon's weights and config are the reference fixture's, whose forward, rollouts,
    //    heads and advantages `model_golden` checks against the reference's own numbers.
    let fixture = tests::repo_root().join("../shared/fixtures/weaver-tiny-steer");
    for f in ["model.safetensors", "config.yaml"] {
        assert!(
            std::fs::read(assets().join("weaver-tiny-steer").join(f)).unwrap()
                == std::fs::read(fixture.join(f)).unwrap(),
            "tools/assets/weaver-tiny-steer/{f} is not the reference fixture's"
        );
    }
    // 2. The published advantages follow the reference planner's formula (doc §6.2), written out
    //    here for n_h = 2, H = 3 on the rewards and critic values of the scored frames:
    //    A = r[1] + γ r[2] + γ² r[3] + γ³ V[4] − V[1].
    let gamma = 0.995f64; // config.yaml model.discount_factor
    assert_eq!(expected.scored_frames, 5);
    for c in 0..2 {
        let (r, v) = (&expected.rewards[c], &expected.values[c]);
        let a = r[1] as f64
            + gamma * r[2] as f64
            + gamma * gamma * r[3] as f64
            + gamma.powi(3) * v[4] as f64
            - v[1] as f64;
        assert!(
            (d.advantages[c] as f64 - a).abs() <= 1e-5 * (1.0 + a.abs()),
            "candidate {c}: advantage {} vs the formula's {a}",
            d.advantages[c]
        );
        assert!(r[..5].iter().chain(&v[..5]).all(|x| x.is_finite()));
    }
    // 3. The choice is the first largest advantage.
    let best = if d.advantages[1] > d.advantages[0] {
        1
    } else {
        0
    };
    assert_eq!(d.chosen_index, best);
    // The candidates differ, so the choice above is not vacuous.
    assert_ne!(d.advantages[0].to_bits(), d.advantages[1].to_bits());
}

#[test]
fn a_deadline_shorter_than_the_compute_gives_an_on_time_fallback_and_nothing_late() {
    let _serial = serial();
    // A margin of seconds: the I/O thread has that long to publish the fallback, however loaded
    // the machine is. The window the compute gets (deadline − margin) is derived below from the
    // compute time the daemon itself measured, never assumed.
    let margin = Duration::from_secs(3);
    let margin_ms = margin.as_millis().to_string();
    let (_ipc, client, daemon) = start(
        "deadline",
        &["--max-candidates", "8", "--margin-ms", &margin_ms],
    );
    send_context(&client, 2);
    // Warm-up: one-candidate decisions (the least the degrading planner would run) measure the
    // compute; keep the fastest.
    let mut one_candidate_ns = u64::MAX;
    for seq in 1..=2 {
        // A fresh frame (seqs 3, 4) each time: under load one warm-up decision can outlast
        // max_frame_age, and the next would be a `fallback_no_context`.
        send_frames(&client, seq + 2, seq + 2, seq + 1);
        client.send_batch(&batch(seq, seq + 2, 1, margin + Duration::from_secs(30)));
        let d = client
            .next_decision(Duration::from_secs(60))
            .unwrap_or_else(|| panic!("no warm-up decision: {}", daemon.stderr()));
        assert_eq!(d.reason(), Some(DecisionReason::Best), "warm-up {seq}");
        let s = wait_status(&client, "the warm-up decision", |s| {
            s.decisions_published >= seq && s.last_compute_ns > 0
        });
        one_candidate_ns = one_candidate_ns.min(s.last_compute_ns);
    }
    // A tenth of the cheapest decision: no candidate count fits, the compute is in flight when
    // the fallback falls due.
    let window = Duration::from_nanos(one_candidate_ns / 10);
    for seq in 3..=5 {
        // A fresh frame each time: on a loaded machine the warm-up can outlast max_frame_age.
        send_frames(&client, seq + 2, seq + 2, seq + 1);
        client.send_batch(&batch(seq, seq + 2, 8, margin + window));
        let d = client
            .next_decision(Duration::from_secs(60))
            .unwrap_or_else(|| panic!("no decision: {}", daemon.stderr()));
        assert_eq!(d.batch_seq, seq);
        assert_eq!(
            d.reason(),
            Some(DecisionReason::FallbackDeadline),
            "batch {seq} (window {window:?}, one candidate {one_candidate_ns} ns)"
        );
        assert_eq!(d.chosen_index, 0);
        // Seconds of slack: a behaviour check (published by the I/O thread, not the compute).
        assert!(
            d.published_ns <= d.deadline_ns,
            "published {} ns after the deadline",
            d.published_ns - d.deadline_ns
        );
        // Candidate 0 is still executed: a real trajectory, not an empty decision.
        assert!(d.trajectory.n_samples > 1);
    }
    // Whatever the compute finished later was never published.
    assert!(
        client.next_decision(Duration::from_secs(3)).is_none(),
        "a late result was published"
    );
    let status = wait_status(&client, "the three fallbacks", |s| {
        s.decisions_by_reason[DecisionReason::FallbackDeadline as usize] >= 3
    });
    assert_eq!(status.decisions_late, 0);
    assert_eq!(status.decisions_published, 5);
    assert_eq!(
        status.decisions_by_reason[DecisionReason::FallbackDeadline as usize],
        3
    );
}

#[test]
fn an_invalid_batch_gets_a_typed_fallback_and_later_batches_are_served() {
    let _serial = serial();
    let (_ipc, client, daemon) = start("invalid", &["--max-candidates", "2"]);
    send_context(&client, 2);
    let mut bad = batch(1, 2, 2, Duration::from_secs(60));
    bad.chunks[5] = f32::NAN;
    client.send_batch(&bad);
    let d = client
        .next_decision(Duration::from_secs(30))
        .unwrap_or_else(|| panic!("no decision: {}", daemon.stderr()));
    assert_eq!(
        (d.batch_seq, d.reason()),
        (1, Some(DecisionReason::FallbackInvalidInput))
    );
    assert_eq!(d.evaluated_candidates, 0);

    let mut wrong_count = batch(2, 2, 2, Duration::from_secs(60));
    wrong_count.n_candidates = 40;
    client.send_batch(&wrong_count);
    let d = client.next_decision(Duration::from_secs(30)).unwrap();
    assert_eq!(
        (d.batch_seq, d.reason()),
        (2, Some(DecisionReason::FallbackInvalidInput))
    );

    // Unknown frame: a valid batch conditioned on a frame the daemon never saw.
    client.send_batch(&batch(3, 77, 2, Duration::from_secs(60)));
    let d = client.next_decision(Duration::from_secs(30)).unwrap();
    assert_eq!(
        (d.batch_seq, d.reason()),
        (3, Some(DecisionReason::FallbackNoContext))
    );

    client.send_batch(&batch(4, 2, 2, Duration::from_secs(60)));
    let d = client.next_decision(Duration::from_secs(60)).unwrap();
    assert_eq!((d.batch_seq, d.reason()), (4, Some(DecisionReason::Best)));
    let status = client.latest_status(Duration::from_secs(3)).unwrap();
    assert_eq!(status.batches_rejected, 2);
}
