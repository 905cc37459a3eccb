//! Trials on the wire: a frame with a new `trial_id` starts a fresh context. Through the real
//! planner (tiny model, in-process), no frame of an earlier trial reaches a later decision's memory
//! or history, and no action executed in an earlier trial reaches its history actions — under both
//! action-slot conventions.

use std::time::Duration;

use daemon::config::DaemonConfig;
use daemon::planner::backend::PlanJob;
use daemon::planner::cycle::{Planner, PlannerSettings};
use daemon::planner::handoff::ComputeHandle;
use daemon::planner::outbox::{DecisionInfo, DecisionObserver, DecisionStamp};
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::limits::STATE_DIM;
use shm_types::services::monotonic_ns;
use shm_types::wire::WireMessage;
use shm_types::{
    CandidateBatch, DecisionReason, LatentFrame, RobotState, SetpointTrajectory, TaskEmbedding,
};
use tests::LastDecision;
use weaver_decision::alignment::ActionAlignment;

/// What each computed decision's context was made of.
#[derive(Default)]
struct Contexts {
    /// (memory seqs, history seqs, history actions `[n_h][8]`) per decision.
    seen: Vec<(Vec<u64>, Vec<u64>, Vec<f32>)>,
    /// The chosen candidate's normalised WM actions `[5][8]` per computed decision.
    chosen_wm: Vec<[[f32; STATE_DIM]; 5]>,
}

impl DecisionObserver for Contexts {
    fn on_decision(&mut self, info: &DecisionInfo<'_>) {
        let actions = info
            .computed
            .map(|(job, _)| job.history_actions.clone())
            .unwrap_or_default();
        if let Some((_, result)) = info.computed {
            self.chosen_wm
                .push(result.wm_actions[info.decision.chosen_index as usize]);
        }
        self.seen.push((
            info.memory_frame_seqs.to_vec(),
            info.history_frame_seqs.to_vec(),
            actions,
        ));
    }
}

fn planner(
    alignment: ActionAlignment,
) -> (Planner<weaver_decision::executor::AdapterExecutor>, usize) {
    let mut config = DaemonConfig::from_file(&tests::assets().join("weaverd-tiny.toml")).unwrap();
    config.planner.max_candidates = 2;
    config.planner.action_alignment = alignment;
    let mut loaded = daemon::app::load(config).unwrap();
    let layout = loaded.layout;
    daemon::app::warm_up(&mut loaded.backend, &layout).unwrap();
    let compute =
        ComputeHandle::spawn(loaded.backend, PlanJob::new(&layout), || Box::new(|| {})).unwrap();
    let settings = PlannerSettings {
        margin_ns: 5_000_000,
        max_frame_age_ns: u64::MAX / 4,
        max_robot_state_age_ns: u64::MAX / 4,
        max_deadline_ahead_ns: 60_000_000_000,
        advantage_threshold: None,
        allow_degrade: false,
        action_alignment: alignment,
        state_mean: loaded.state_mean,
        state_std: loaded.state_std,
        stamp: DecisionStamp {
            model_id: loaded.model.model_id(),
            base_seed: 1,
            denoise_steps: 4,
            horizon_frames: layout.horizon_frames,
            activation_delay_ns: 2_000_000,
        },
    };
    let mut p = Planner::new(layout, settings, compute, loaded.executor, monotonic_ns());
    let mut task = TaskEmbedding::boxed_zeroed();
    tools::sim::synth::fill_task(&mut task, 1, 3, "pick", layout.task_dim, monotonic_ns());
    p.on_task(&task, monotonic_ns()).unwrap();
    (p, layout.history_frames)
}

fn run_two_trials(alignment: ActionAlignment) {
    let (mut planner, nh) = planner(alignment);
    let mut sink = LastDecision::new();
    let mut seen = Contexts::default();
    let mut frame = LatentFrame::boxed_zeroed();
    let mut batch = CandidateBatch::boxed_zeroed();
    let (mut frame_seq, mut batch_seq) = (0u64, 0u64);
    let mut first_seq_of_trial = [0u64; 3];
    for trial in 1..=2u64 {
        for k in 0..6 {
            let mut q = tools::sim::synth::HOME_Q_RAD;
            q[1] += 0.02 * k as f64 + 0.3 * trial as f64;
            // A batch after every 3 frames (one executed chunk), as the reference runs.
            for _ in 0..3 {
                frame_seq += 1;
                if first_seq_of_trial[trial as usize] == 0 {
                    first_seq_of_trial[trial as usize] = frame_seq;
                }
                tools::sim::synth::fill_frame(
                    &mut frame,
                    Default::default(),
                    5,
                    frame_seq,
                    monotonic_ns(),
                    &q,
                    0.0,
                );
                frame.trial_id = trial;
                planner.on_frame(&frame, 1, monotonic_ns()).unwrap();
            }
            batch_seq += 1;
            let now = monotonic_ns();
            tools::sim::synth::fill_batch(
                &mut batch,
                batch_seq,
                frame_seq,
                3,
                2,
                15,
                now + 60_000_000_000,
                now,
                &q,
                9,
            );
            let before = sink.published;
            planner
                .on_batch(&batch, 1, now, &mut sink, &mut seen)
                .unwrap();
            while sink.published == before {
                std::thread::sleep(Duration::from_millis(1));
                planner.pump(monotonic_ns(), &mut sink, &mut seen);
            }
            assert_eq!(sink.last.reason(), Some(DecisionReason::Best));
        }
    }
    assert_eq!(seen.seen.len(), 12);
    let trial2 = first_seq_of_trial[2];
    // Trial 1 had executed actions in its history (the test would be vacuous otherwise).
    let (_, _, a) = &seen.seen[5];
    assert!(
        a.iter().any(|x| *x != 0.0),
        "{alignment:?}: trial 1 history actions all zero"
    );
    for (i, (memory, history, actions)) in seen.seen.iter().enumerate().skip(6) {
        for s in memory.iter().chain(history) {
            assert!(
                *s >= trial2,
                "{alignment:?}: decision {i} of trial 2 uses frame {s} of trial 1 ({memory:?} {history:?})"
            );
        }
        if i == 6 {
            // First decision of trial 2: memory and history are all its first frame's era, and
            // no action has been executed in this trial yet.
            assert!(
                actions.iter().all(|x| *x == 0.0),
                "{alignment:?}: trial 1's executed actions leaked: {actions:?}"
            );
            assert_eq!(memory, &vec![trial2; memory.len()]);
        }
        assert_eq!(actions.len(), nh * STATE_DIM);
    }
}

#[test]
fn a_new_trial_starts_a_fresh_context_with_reference_slots() {
    run_two_trials(ActionAlignment::Reference);
}

#[test]
fn a_new_trial_starts_a_fresh_context_with_training_slots() {
    run_two_trials(ActionAlignment::Training);
}

/// One decision for a batch after `frames` frames at `q` in `trial` (and, when given, a robot
/// state measured at `measured` after the frames).
#[allow(clippy::too_many_arguments)]
fn decide_in_trial(
    planner: &mut Planner<weaver_decision::executor::AdapterExecutor>,
    sink: &mut LastDecision,
    seen: &mut Contexts,
    seqs: &mut (u64, u64, u64),
    trial: u64,
    q: &[f64; 7],
    measured: Option<&[f64; 7]>,
) {
    let mut frame = LatentFrame::boxed_zeroed();
    for _ in 0..3 {
        seqs.0 += 1;
        tools::sim::synth::fill_frame(
            &mut frame,
            Default::default(),
            5,
            seqs.0,
            monotonic_ns(),
            q,
            0.0,
        );
        frame.trial_id = trial;
        planner.on_frame(&frame, 1, monotonic_ns()).unwrap();
    }
    if let Some(m) = measured {
        seqs.2 += 1;
        let mut r = RobotState::boxed_zeroed();
        r.header = MessageHeader::new(MessageKind::RobotState, seqs.2, monotonic_ns());
        r.q = *m;
        r.commanded_q = *m;
        planner.on_robot_state(&r, 1, monotonic_ns()).unwrap();
    }
    decide(planner, sink, seen, seqs, q, 1.0);
}

/// One decision for a batch on the newest frame, its commands scaled by `chunk_scale`.
fn decide(
    planner: &mut Planner<weaver_decision::executor::AdapterExecutor>,
    sink: &mut LastDecision,
    seen: &mut Contexts,
    seqs: &mut (u64, u64, u64),
    q: &[f64; 7],
    chunk_scale: f32,
) {
    let mut batch = CandidateBatch::boxed_zeroed();
    seqs.1 += 1;
    let now = monotonic_ns();
    tools::sim::synth::fill_batch(
        &mut batch,
        seqs.1,
        seqs.0,
        3,
        2,
        15,
        now + 60_000_000_000,
        now,
        q,
        9,
    );
    batch.chunks.iter_mut().for_each(|c| *c *= chunk_scale);
    let before = sink.published;
    planner.on_batch(&batch, 1, now, sink, seen).unwrap();
    while sink.published == before {
        std::thread::sleep(Duration::from_millis(1));
        planner.pump(monotonic_ns(), sink, seen);
    }
    assert_eq!(sink.last.reason(), Some(DecisionReason::Best));
}

fn starts_at_rest_at(t: &SetpointTrajectory, q: &[f64; 7], what: &str) {
    assert!(t.n_samples > 1, "{what}: no setpoints");
    for (j, qj) in q.iter().enumerate() {
        assert!(
            (t.position(0)[j] - qj).abs() < 1e-6,
            "{what}: joint {j} starts at {} instead of {qj}",
            t.position(0)[j],
        );
        assert_eq!(t.velocity(0)[j], 0.0, "{what}: joint {j} starts moving");
    }
}

#[test]
fn a_new_trial_plans_from_its_own_start_not_from_the_earlier_trials_motion() {
    let (mut planner, _) = planner(ActionAlignment::Reference);
    let mut sink = LastDecision::new();
    let mut seen = Contexts::default();
    let mut seqs = (0, 0, 0);
    let q1 = tools::sim::synth::HOME_Q_RAD;
    // Trial 1: measured at q1, two chained decisions (the second continues the first).
    decide_in_trial(
        &mut planner,
        &mut sink,
        &mut seen,
        &mut seqs,
        1,
        &q1,
        Some(&q1),
    );
    starts_at_rest_at(&sink.last.trajectory, &q1, "trial 1");
    decide_in_trial(&mut planner, &mut sink, &mut seen, &mut seqs, 1, &q1, None);
    // Trial 2 starts elsewhere (the arm was reset); no robot state has arrived for it yet: its
    // first trajectory starts at rest at its first frame's state, not from trial 1's motion or
    // trial 1's measured state.
    let mut q2 = q1;
    q2[1] += 0.3;
    q2[3] -= 0.2;
    decide_in_trial(&mut planner, &mut sink, &mut seen, &mut seqs, 2, &q2, None);
    starts_at_rest_at(&sink.last.trajectory, &q2, "trial 2 without a robot state");
    // Trial 3, measured after its first frames: planned from the measurement.
    let mut q3 = q1;
    q3[0] -= 0.25;
    let mut m3 = q3;
    m3[2] += 1e-3;
    decide_in_trial(
        &mut planner,
        &mut sink,
        &mut seen,
        &mut seqs,
        3,
        &q3,
        Some(&m3),
    );
    starts_at_rest_at(&sink.last.trajectory, &m3, "trial 3 measured");
}

/// The normalised WM action of no motion, `(0 − μ_a)/(σ_a + 1e−8)`, read from the norm stats
/// file the planner's configuration names.
fn no_motion_from_norm_stats() -> [f32; STATE_DIM] {
    let config = DaemonConfig::from_file(&tests::assets().join("weaverd-tiny.toml")).unwrap();
    let text = std::fs::read_to_string(&config.model.norm_stats).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let actions = &v["norm_stats"]["actions"];
    std::array::from_fn(|c| {
        let mean = actions["mean"][c].as_f64().unwrap();
        let std = actions["std"][c].as_f64().unwrap();
        ((0.0 - mean) / (std + 1e-8)) as f32
    })
}

/// Commits a frame of trial 1 captured at `stamp_ns` (waiting until then: frames are never
/// stamped ahead of their receipt).
fn commit_at(
    planner: &mut Planner<weaver_decision::executor::AdapterExecutor>,
    seqs: &mut (u64, u64, u64),
    q: &[f64; 7],
    stamp_ns: u64,
) {
    while monotonic_ns() < stamp_ns {
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut frame = LatentFrame::boxed_zeroed();
    seqs.0 += 1;
    tools::sim::synth::fill_frame(&mut frame, Default::default(), 5, seqs.0, stamp_ns, q, 0.0);
    frame.trial_id = 1;
    planner.on_frame(&frame, 1, monotonic_ns()).unwrap();
}

/// With the control-loop plugin's clock, each frame carries the action of the motion it shows,
/// placed by its capture stamp against the trajectory's activation: a frame captured before
/// the activation but committed after the publication shows the arm before the new chunk, and
/// frames after the chunk's 3 executed WM frames show it at rest (the normalised action of no
/// motion). By commit order the frames after a decision got a₀ … a₄, one slot late here, and
/// the last two claimed motion the arm never made.
#[test]
fn frames_carry_the_executed_action_their_capture_time_shows() {
    let (mut planner, nh) = planner(ActionAlignment::Reference);
    assert_eq!(nh, 2);
    let mut sink = LastDecision::new();
    let mut seen = Contexts::default();
    let mut seqs = (0, 0, 0);
    let q = tools::sim::synth::HOME_Q_RAD;
    let mut r = RobotState::boxed_zeroed();
    r.header = MessageHeader::new(MessageKind::RobotState, 1, monotonic_ns());
    (r.q, r.commanded_q) = (q, q);
    planner.on_robot_state(&r, 1, monotonic_ns()).unwrap();
    for _ in 0..3 {
        commit_at(&mut planner, &mut seqs, &q, monotonic_ns());
    }
    // Slow commands: the smoother keeps all 9 targets (3 WM frames) from rest.
    decide(&mut planner, &mut sink, &mut seen, &mut seqs, &q, 0.05);
    let activation_ns = sink.last.trajectory.activation_ns;
    let wm = *seen.chosen_wm.last().unwrap();
    // Captured just before the activation, committed after the publication.
    commit_at(&mut planner, &mut seqs, &q, activation_ns - 1_000_000);
    // Then one frame per 200 ms WM frame of the chunk, and one after it (9 control steps
    // executed: 3 WM frames).
    for k in 1..=4u64 {
        commit_at(&mut planner, &mut seqs, &q, activation_ns + k * 200_000_000);
    }
    decide(&mut planner, &mut sink, &mut seen, &mut seqs, &q, 0.05);
    // Reference slots: the history's actions are those into its 2 frames (the 3rd and 4th
    // after the activation).
    let (_, history, actions) = seen.seen.last().unwrap();
    assert_eq!(history, &vec![seqs.0 - 1, seqs.0]);
    let no_motion = no_motion_from_norm_stats();
    assert!(
        no_motion.iter().any(|x| x.abs() > 1e-3),
        "vacuous: {no_motion:?}"
    );
    assert_eq!(&actions[..STATE_DIM], &wm[2], "the chunk's third WM frame");
    assert_eq!(
        &actions[STATE_DIM..],
        &no_motion,
        "after the chunk: at rest"
    );
}
