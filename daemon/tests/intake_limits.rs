//! The intake against values that pass the wire format but mean nothing: finite latents and task
//! embeddings far beyond what an encoder sends, sequence numbers jumping far ahead, enum codes
//! without a meaning, and a task stream that is replayed, reordered or stamped in the future.
//! Each is refused with its typed error, counted, and leaves the last good context in use.

mod safety_common;

use safety_common::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::{DecisionReason, ValidationError};

const SECOND: u64 = 1_000_000_000;

// A finite 1e30 in a latent or the task embedding makes the model's f32 sums lose every O(1)
// contribution: every candidate scores the same and candidate 0 is reported as `best` (or the
// sums overflow to NaN and the model is blamed). Both are refused at intake instead.
#[test]
fn absurd_finite_latents_and_embeddings_are_refused_and_keep_the_old_context() {
    let mut h = Harness::new();
    h.context(2);
    let mut f = frame(3, now());
    f.latents[5] = 1e30;
    assert_eq!(
        h.planner.on_frame(&f, 1, now()),
        Err(ValidationError::OutOfRange {
            field: "latents",
            index: 5
        })
    );
    assert_eq!(h.planner.status().frames_rejected, 1);

    // A new instruction whose embedding is absurd: refused, the old instruction stays in use.
    let mut t = task();
    t.header = MessageHeader::new(MessageKind::TaskEmbedding, 2, now());
    t.instruction_id = INSTRUCTION + 1;
    t.embedding[0] = 1e30;
    assert_eq!(
        h.planner.on_task(&t, now()),
        Err(ValidationError::OutOfRange {
            field: "embedding",
            index: 0
        })
    );
    let s = h.planner.status();
    assert_eq!((s.tasks_rejected, s.tasks_received), (1, 1));

    h.batch(&batch(1, 2, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(1).reason(), Some(DecisionReason::Best));
}

// The task stream had no stamp rule at all: a replayed older task (or an older one handed over
// after a newer one, iceoryx2 serving publisher ports in connection order) replaced the current
// instruction, and a future-stamped one was the only future-stamped input accepted.
#[test]
fn a_replayed_older_or_future_stamped_task_is_refused_and_keeps_the_current_one() {
    const MS: u64 = 1_000_000;
    let mut h = Harness::new();
    let old = task();
    h.planner.on_task(&old, now()).unwrap();
    for seq in 1..=2 {
        h.planner.on_frame(&frame(seq, now()), 1, now()).unwrap();
    }
    let mut current = task();
    current.header = MessageHeader::new(MessageKind::TaskEmbedding, 2, now());
    current.instruction_id = INSTRUCTION + 1;
    h.planner.on_task(&current, now()).unwrap();

    // The old task again (a replay, or the slower port's sample handed over second).
    assert_eq!(
        h.planner.on_task(&old, now()),
        Err(ValidationError::StaleStamp {
            previous_ns: current.header.stamp_ns,
            found_ns: old.header.stamp_ns
        })
    );
    // The same stamp from another publisher is not newer either.
    let mut same = current.clone();
    same.instruction_id = INSTRUCTION + 2;
    assert!(matches!(
        h.planner.on_task(&same, now()),
        Err(ValidationError::StaleStamp { .. })
    ));
    // Stamped ahead of the daemon's clock.
    let mut future = task();
    let t = now();
    future.header = MessageHeader::new(MessageKind::TaskEmbedding, 3, t + 50 * MS);
    future.instruction_id = INSTRUCTION + 3;
    assert!(matches!(
        h.planner.on_task(&future, t),
        Err(ValidationError::StampInFuture { .. })
    ));
    let s = h.planner.status();
    assert_eq!((s.tasks_received, s.tasks_rejected), (2, 3));

    // The current instruction is still the one in use.
    let mut b = batch(1, 2, 2, 5 * SECOND);
    b.instruction_id = INSTRUCTION + 1;
    h.batch(&b, 1).unwrap();
    assert_eq!(h.until_decisions(1).reason(), Some(DecisionReason::Best));

    // A task refused for its content does not use up its stamp: the corrected one with the
    // same stamp is taken.
    let mut wrong_width = task();
    wrong_width.header = MessageHeader::new(MessageKind::TaskEmbedding, 4, now());
    wrong_width.embedding_len = 3;
    assert!(matches!(
        h.planner.on_task(&wrong_width, now()),
        Err(ValidationError::LayoutMismatch { .. })
    ));
    wrong_width.embedding_len = 4;
    assert_eq!(h.planner.on_task(&wrong_width, now()), Ok(()));
}

// One accepted message with a huge `seq` made every later message of its port a regression,
// for good: no context (frames), no new measured state (robot states), every batch a replay.
#[test]
fn a_single_huge_seq_does_not_lock_out_its_port() {
    let mut h = Harness::new();
    h.context(3);
    let jump = |previous| ValidationError::SequenceJump {
        previous,
        found: u64::MAX,
        max_ahead: daemon::planner::sequence::MAX_SEQ_AHEAD,
    };
    let mut huge = frame(4, now());
    huge.header.seq = u64::MAX;
    assert_eq!(h.planner.on_frame(&huge, 1, now()), Err(jump(3)));
    assert_eq!(h.planner.on_frame(&frame(4, now()), 1, now()), Ok(()));
    assert_eq!(h.planner.status().frames_rejected, 1);

    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    assert_eq!(
        h.planner.on_robot_state(&robot_state(u64::MAX), 1, now()),
        Err(jump(1))
    );
    assert_eq!(h.planner.on_robot_state(&robot_state(2), 1, now()), Ok(()));

    h.batch(&batch(1, 4, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(1).reason(), Some(DecisionReason::Best));
    assert_eq!(h.batch(&batch(u64::MAX, 4, 2, 5 * SECOND), 1), Err(jump(1)));
    assert_eq!(
        h.until_decisions(2).reason(),
        Some(DecisionReason::FallbackInvalidInput)
    );
    h.batch(&batch(2, 4, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(3).reason(), Some(DecisionReason::Best));
    let s = h.planner.status();
    assert_eq!(s.batches_missed, 0, "a refused jump skips nothing");
    assert_eq!(s.batches_rejected, 1);
}

/// A stale batch (a replay, or a peer whose clock ran back) is refused before its seq is
/// recorded: one carrying a seq far ahead (below the jump bound) does not lock out the honest
/// batches that follow on its port, nor count the seqs it skipped as missed.
#[test]
fn a_stale_batch_does_not_use_up_its_seq() {
    let mut h = Harness::new();
    h.context(3);
    h.batch(&batch(1, 3, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(1).reason(), Some(DecisionReason::Best));
    let mut stale = batch(1_000_000, 3, 2, 5 * SECOND);
    stale.header.stamp_ns = 1;
    assert!(
        matches!(
            h.batch(&stale, 1),
            Err(ValidationError::StaleStamp { found_ns: 1, .. })
        ),
        "the stale batch is refused for its stamp"
    );
    assert_eq!(
        h.until_decisions(2).reason(),
        Some(DecisionReason::FallbackReplayedBatch)
    );
    assert_eq!(h.batch(&batch(2, 3, 2, 5 * SECOND), 1), Ok(()));
    assert_eq!(h.until_decisions(3).reason(), Some(DecisionReason::Best));
    let s = h.planner.status();
    assert_eq!(s.batches_missed, 0, "the stale batch's seq skipped nothing");
    assert_eq!(s.batches_rejected, 1);
}

// Status and refusal codes without a meaning were written raw into the log and the re-plan
// message; a frame's padding was never looked at.
#[test]
fn unknown_plugin_codes_and_nonzero_frame_padding_are_refused_and_counted() {
    let mut h = Harness::new();
    h.context(2);
    let mut r = robot_state(1);
    r.plugin_status = 5;
    assert_eq!(
        h.planner.on_robot_state(&r, 1, now()),
        Err(ValidationError::UnknownEnumValue {
            field: "plugin_status",
            value: 5
        })
    );
    let mut r = robot_state(1);
    r.last_refusal_code = 15;
    assert_eq!(
        h.planner.on_robot_state(&r, 1, now()),
        Err(ValidationError::UnknownEnumValue {
            field: "last_refusal_code",
            value: 15
        })
    );
    // What the plugin writes: its highest status and refusal codes (and 0 = none) pass.
    let mut r = robot_state(1);
    r.plugin_status = 4;
    r.last_refusal_code = 14;
    assert_eq!(h.planner.on_robot_state(&r, 1, now()), Ok(()));
    assert_eq!(h.planner.status().robot_states_rejected, 2);

    let mut f = frame(3, now());
    f._pad0 = 7;
    assert_eq!(
        h.planner.on_frame(&f, 1, now()),
        Err(ValidationError::OutOfRange {
            field: "_pad0",
            index: 0
        })
    );
    assert_eq!(h.planner.status().frames_rejected, 1);
}

// The daemon plans from `RobotState.commanded_q`: it gets the measured joints' plausibility (one
// turn, finite), and NaN only with `NoState` (nothing to command; the measured joints are used).
// Each refusal is typed and counted, and the first trajectory starts at the commanded joints,
// not at the measured ones 3 mrad off (the plugin joins its command).
#[test]
fn commanded_joints_are_checked_like_measured_ones_and_planned_from() {
    let mut h = Harness::new();
    h.context(3);
    let refused = [
        (
            [7.0, 0.0, 0.0],
            0,
            ValidationError::OutOfRange {
                field: "commanded_q",
                index: 0,
            },
        ),
        (
            [0.0, -1e300, 0.0],
            2,
            ValidationError::OutOfRange {
                field: "commanded_q",
                index: 1,
            },
        ),
        (
            [0.0, 0.0, f64::NAN],
            1,
            ValidationError::NonFinite {
                field: "commanded_q",
                index: 2,
            },
        ),
        (
            [0.0, f64::INFINITY, 0.0],
            4,
            ValidationError::NonFinite {
                field: "commanded_q",
                index: 1,
            },
        ),
    ];
    for (seq, (head, status, err)) in refused.into_iter().enumerate() {
        let mut r = robot_state(seq as u64 + 1);
        r.commanded_q[..3].copy_from_slice(&head);
        r.plugin_status = status;
        assert_eq!(h.planner.on_robot_state(&r, 1, now()), Err(err), "{head:?}");
    }
    assert_eq!(h.planner.status().robot_states_rejected, 4);
    // Nothing to command: NaN passes.
    let mut r = robot_state(5);
    r.commanded_q = [f64::NAN; 7];
    r.plugin_status = 4;
    assert_eq!(h.planner.on_robot_state(&r, 1, now()), Ok(()));

    let mut r = robot_state(6);
    r.q[1] += 3e-3;
    r.plugin_status = 0;
    assert_eq!(h.planner.on_robot_state(&r, 1, now()), Ok(()));
    assert_eq!(h.planner.status().robot_states_rejected, 4);
    h.batch(&batch(1, 3, 2, 5 * SECOND), 1).unwrap();
    let d = h.until_decisions(1);
    assert_eq!(d.reason(), Some(DecisionReason::Best));
    let start = &d.trajectory.position(0)[..7];
    let commanded: Vec<f64> = READY_Q.iter().map(|&q| q as f32 as f64).collect();
    assert_eq!(start, &commanded[..], "starts at the commanded joints");
}

// A frame stamped longer ago than `max_frame_age` can never be planned from, yet it was committed
// as the newest frame (the history of the next batches' contexts) and a batch conditioned on it
// got `fallback_no_context`, with `frames_rejected` at 0. It is refused at intake, and so is a
// frame not stamped later than the last accepted one, whichever port sent it (a replay from a
// fresh port), as robot states and tasks are; neither uses up its seq or the stamp order.
#[test]
fn a_frame_stamped_longer_ago_than_the_frame_age_or_not_newer_is_refused_and_counted() {
    let mut h = Harness::new();
    h.planner.on_task(&task(), now()).unwrap();
    let max_age = settings().max_frame_age_ns;
    // Exactly `max_frame_age` old is still accepted.
    let t = now();
    h.planner.on_frame(&frame(1, t - max_age), 1, t).unwrap();
    h.planner.on_frame(&frame(2, now()), 1, now()).unwrap();
    let t = now();
    for stamp_ns in [t - max_age - 1, t - 3600 * SECOND, 0] {
        assert_eq!(
            h.planner.on_frame(&frame(3, stamp_ns), 1, t),
            Err(ValidationError::StampTooOld {
                stamp_ns,
                now_ns: t,
                max_age_ns: max_age
            })
        );
    }
    assert_eq!(h.planner.status().frames_rejected, 3);

    let t = now();
    h.planner.on_frame(&frame(3, t), 1, t).unwrap();
    // A fresh port (a restarted encoder starts again at seq 1) sending an older frame, and the
    // same port repeating the stamp.
    assert_eq!(
        h.planner.on_frame(&frame(1, t - 1), 2, t),
        Err(ValidationError::StaleStamp {
            previous_ns: t,
            found_ns: t - 1
        })
    );
    assert_eq!(
        h.planner.on_frame(&frame(4, t), 1, t),
        Err(ValidationError::StaleStamp {
            previous_ns: t,
            found_ns: t
        })
    );
    let s = h.planner.status();
    assert_eq!((s.frames_rejected, s.frames_received), (5, 8));

    // The context is intact, and frame 4 (its seq not used up) is accepted.
    h.planner.on_frame(&frame(4, now()), 1, now()).unwrap();
    h.batch(&batch(1, 4, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(1).reason(), Some(DecisionReason::Best));
}

// A robot state not stamped later than the last accepted one was refused (`stale_stamp`) only
// after its seq had been recorded: the same port's next state, with that seq and a good stamp,
// was then refused as a `sequence_regression`, and a plugin that re-sends after a clock
// correction lost a fresh state to it. Checked before the seq is recorded, as for frames.
#[test]
fn a_stale_robot_state_does_not_use_up_its_seq() {
    let mut h = Harness::new();
    h.context(2);
    let t = now();
    let mut r = robot_state(1);
    r.header.stamp_ns = t;
    h.planner.on_robot_state(&r, 1, t).unwrap();
    for stamp_ns in [t, t - 1] {
        let mut stale = robot_state(2);
        stale.header.stamp_ns = stamp_ns;
        assert_eq!(
            h.planner.on_robot_state(&stale, 1, t),
            Err(ValidationError::StaleStamp {
                previous_ns: t,
                found_ns: stamp_ns
            })
        );
    }
    assert_eq!(h.planner.status().robot_states_rejected, 2);
    // Seq 2 with a newer stamp: accepted, nothing skipped or repeated.
    assert_eq!(h.planner.on_robot_state(&robot_state(2), 1, now()), Ok(()));
    let s = h.planner.status();
    assert_eq!((s.robot_states_received, s.robot_states_rejected), (2, 2));
}
