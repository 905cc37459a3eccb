//! The planner's intake and decision path against untrusted input and a faulty compute side:
//! replays never execute, future stamps / far deadlines / out-of-range commands are refused with
//! their typed errors, non-finite scores never produce `best`, and a compute panic becomes a
//! counted fallback while the compute thread keeps serving.

mod safety_common;

use safety_common::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::limits::MAX_STAMP_AHEAD_NS;
use shm_types::{DecisionReason, ValidationError};

const SECOND: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;

#[test]
fn a_repeated_or_stale_batch_is_answered_without_executing_anything() {
    let mut h = Harness::new();
    h.context(3);
    let b = batch(1, 3, 2, 5 * SECOND);
    h.batch(&b, 1).unwrap();
    let first = h.until_decisions(1);
    assert_eq!(first.reason(), Some(DecisionReason::Best));
    assert!(first.trajectory.n_samples > 0);
    let executed = h.planner.executor().trajectories;

    // The same bytes again from the same publisher port: a replay.
    let err = h.batch(&b, 1).unwrap_err();
    assert!(
        matches!(
            err,
            ValidationError::SequenceRegression {
                previous: 1,
                found: 1
            }
        ),
        "{err:?}"
    );
    let d = h.until_decisions(2);
    assert_eq!(d.reason(), Some(DecisionReason::FallbackReplayedBatch));
    assert_eq!(d.batch_seq, 1);
    assert_eq!(d.trajectory.n_samples, 0, "a replay carries no setpoints");

    // The same batch from a fresh publisher port (its sequence restarts): still stale by stamp.
    let err = h.batch(&b, 2).unwrap_err();
    assert!(matches!(err, ValidationError::StaleStamp { .. }), "{err:?}");
    assert_eq!(
        h.until_decisions(3).reason(),
        Some(DecisionReason::FallbackReplayedBatch)
    );

    // An old batch whose deadline has long passed is a replay, not a deadline fallback (which
    // would execute candidate 0).
    let mut old = batch(1, 3, 2, 5 * SECOND);
    old.header.stamp_ns = b.header.stamp_ns - 1;
    old.deadline_ns = 10;
    let err = h.batch(&old, 3).unwrap_err();
    assert!(matches!(err, ValidationError::StaleStamp { .. }), "{err:?}");
    let d = h.until_decisions(4);
    assert_eq!(d.reason(), Some(DecisionReason::FallbackReplayedBatch));
    assert_eq!(d.trajectory.n_samples, 0);

    assert_eq!(
        h.planner.executor().trajectories,
        executed,
        "nothing executed for any replay"
    );
    let s = h.planner.status();
    assert_eq!(
        s.decisions_by_reason[DecisionReason::FallbackReplayedBatch as usize],
        3
    );
    assert_eq!(s.batches_rejected, 3);

    // A fresh batch afterwards is served normally.
    h.batch(&batch(2, 3, 2, 5 * SECOND), 3).unwrap();
    assert_eq!(h.until_decisions(5).reason(), Some(DecisionReason::Best));
}

// With the queue full (a job computing, MAX_PENDING batches waiting), a replayed batch is
// refused without costing the oldest queued batch its place. (Before, a slot was freed for it
// first: the oldest honest batch was answered `fallback_deadline` at once, then the replay was
// refused anyway.)
#[test]
fn a_refused_batch_does_not_evict_a_queued_one() {
    use daemon::planner::cycle::MAX_PENDING;
    let mut h = Harness::new();
    h.set_script(Script::Stall);
    h.context(3);
    let batches: Vec<_> = (1..=1 + MAX_PENDING as u64)
        .map(|seq| batch(seq, 3, 2, 5 * SECOND))
        .collect();
    for b in &batches {
        h.batch(b, 1).unwrap();
    }
    assert!(
        h.sink.decisions.is_empty(),
        "one computing, the rest queued"
    );
    let err = h.batch(&batches[4], 1).unwrap_err();
    assert!(
        matches!(err, ValidationError::SequenceRegression { .. }),
        "{err:?}"
    );
    let answered: Vec<_> = h
        .sink
        .decisions
        .iter()
        .map(|d| (d.batch_seq, d.reason()))
        .collect();
    assert_eq!(
        answered,
        [(5, Some(DecisionReason::FallbackReplayedBatch))],
        "only the replay is answered"
    );
    // A valid batch still takes the oldest waiting one's place.
    h.batch(&batch(2 + MAX_PENDING as u64, 3, 2, 5 * SECOND), 1)
        .unwrap();
    assert_eq!(
        (h.last().batch_seq, h.last().reason()),
        (2, Some(DecisionReason::FallbackDeadline))
    );
}

// `decisions_late` is the daemon's miss: a batch received while its deadline lay ahead and
// answered after it. Answers to a malformed batch (deadline 0), a replay (an old deadline) and
// a batch already past its deadline on arrival cannot be on time and are not counted; they are
// counted as rejections. (Before, a peer could raise `decisions_late` at will.)
#[test]
fn decisions_late_counts_only_batches_that_arrived_before_their_deadline() {
    let mut h = Harness::new();
    h.context(3);
    let mut garbage = batch(1, 3, 2, 5 * SECOND);
    garbage.header.magic ^= 1;
    garbage.deadline_ns = 0;
    assert!(h.batch(&garbage, 1).is_err());
    h.batch(&batch(1, 3, 2, 5 * SECOND), 1).unwrap();
    h.until_decisions(2);
    let mut replay = batch(1, 3, 2, 5 * SECOND);
    replay.deadline_ns = 10;
    assert!(h.batch(&replay, 1).is_err());
    let mut expired = batch(2, 3, 2, 5 * SECOND);
    expired.deadline_ns = expired.header.stamp_ns;
    assert!(h.batch(&expired, 1).is_err());
    h.until_decisions(4);
    let s = h.planner.status();
    assert_eq!((s.batches_rejected, s.decisions_late), (3, 0));

    // A batch that arrived in time and whose answer went out after its deadline is late.
    h.sink.send_delay_ns = 10 * SECOND;
    h.batch(&batch(3, 3, 2, 5 * SECOND), 1).unwrap();
    h.until_decisions(5);
    assert_eq!(h.planner.status().decisions_late, 1);
}

// A deadline closer than the margin cannot be planned for by `deadline − margin`: the batch is
// refused (`deadline_too_close`, counted), still answered at once with candidate 0, and its late
// answer is the sender's miss, not in `decisions_late`. One exactly the margin ahead is accepted,
// and answering it late is the daemon's miss. (Before, a batch due in 0.5 ms was accepted and
// counted as a late decision of the daemon's.)
#[test]
fn a_deadline_closer_than_the_margin_is_refused_and_not_the_daemons_miss() {
    let mut h = Harness::new();
    h.context(3);
    let margin_ns = settings().margin_ns;
    let t0 = now();
    let mut sink = ClockSink {
        send_ns: 3 * MS,
        ..ClockSink::at(t0)
    };
    let mut close = batch(1, 3, 2, SECOND);
    close.header.stamp_ns = t0 - 10;
    close.deadline_ns = t0 + margin_ns / 2;
    let err = h
        .planner
        .on_batch(&close, 1, t0, &mut sink, &mut h.records)
        .unwrap_err();
    assert_eq!(
        err,
        ValidationError::DeadlineTooClose {
            deadline_ns: close.deadline_ns,
            now_ns: t0,
            min_ahead_ns: margin_ns,
        }
    );
    assert_eq!(err.code(), "deadline_too_close");
    let d = sink.decisions.last().expect("answered at once");
    assert_eq!(d.reason(), Some(DecisionReason::FallbackDeadline));
    assert_eq!(d.chosen_index, 0);
    assert!(d.trajectory.n_samples > 0, "candidate 0 is executed");
    assert!(d.published_ns > d.deadline_ns);
    let s = h.planner.status();
    assert_eq!((s.batches_rejected, s.decisions_late), (1, 0));

    let mut at_margin = batch(2, 3, 2, SECOND);
    at_margin.header.stamp_ns = t0 - 9;
    at_margin.deadline_ns = t0 + margin_ns;
    h.planner
        .on_batch(&at_margin, 1, t0, &mut sink, &mut h.records)
        .unwrap();
    assert_eq!(sink.decisions.len(), 2, "due now: answered at once");
    let s = h.planner.status();
    assert_eq!((s.batches_rejected, s.decisions_late), (1, 1));
}

// A refused batch's answer goes out after the validation, so one whose deadline is the margin
// ahead (what a broken or hostile peer controls) was answered past it and counted as the daemon's
// miss: `decisions_late` (the "should stay 0" counter) could be raised at will.
#[test]
fn a_refused_batch_due_at_the_margin_is_not_the_daemons_miss() {
    let mut h = Harness::new();
    h.context(3);
    let margin_ns = settings().margin_ns;
    let t0 = now();
    let mut sink = ClockSink {
        send_ns: 3 * MS,
        ..ClockSink::at(t0)
    };
    let mut bad = batch(1, 3, 2, SECOND);
    bad.header.stamp_ns = t0 - 10;
    bad.deadline_ns = t0 + margin_ns;
    bad.chunks[0] = 2.0;
    let err = h
        .planner
        .on_batch(&bad, 1, t0, &mut sink, &mut h.records)
        .unwrap_err();
    assert!(
        matches!(
            err,
            ValidationError::OutOfRange {
                field: "chunks",
                ..
            }
        ),
        "{err:?}"
    );
    let d = sink.decisions.last().expect("answered at once");
    assert_eq!(d.reason(), Some(DecisionReason::FallbackInvalidInput));
    assert!(d.published_ns > d.deadline_ns, "answered past its deadline");
    let s = h.planner.status();
    assert_eq!((s.batches_rejected, s.decisions_late), (1, 0));

    // A replay of an accepted batch, due at the margin: answered late too, not the miss either.
    let mut good = batch(2, 3, 2, SECOND);
    good.header.stamp_ns = t0 - 5;
    good.deadline_ns = t0 + 10 * SECOND;
    h.planner
        .on_batch(&good, 1, t0, &mut sink, &mut h.records)
        .unwrap();
    let mut replay = good.clone();
    replay.deadline_ns = t0 + margin_ns;
    let err = h
        .planner
        .on_batch(&replay, 1, t0, &mut sink, &mut h.records)
        .unwrap_err();
    assert!(
        matches!(err, ValidationError::SequenceRegression { .. }),
        "{err:?}"
    );
    let d = sink.decisions.last().unwrap();
    assert_eq!(d.reason(), Some(DecisionReason::FallbackReplayedBatch));
    assert!(d.published_ns > d.deadline_ns);
    assert_eq!(h.planner.status().decisions_late, 0);

    // A malformed one while the daemon stops: answered as a stopping daemon answers, still not
    // the daemon's miss.
    h.planner.shut_down(t0, &mut sink, &mut h.records);
    let mut bad = batch(3, 3, 2, SECOND);
    bad.header.stamp_ns = t0 - 1;
    bad.deadline_ns = t0 + margin_ns;
    bad.chunks[0] = 2.0;
    let err = h
        .planner
        .on_batch(&bad, 1, t0, &mut sink, &mut h.records)
        .unwrap_err();
    assert!(matches!(err, ValidationError::OutOfRange { .. }), "{err:?}");
    let d = sink.decisions.last().unwrap();
    assert_eq!(d.reason(), Some(DecisionReason::FallbackShutdown));
    assert!(d.published_ns > d.deadline_ns);
    assert_eq!(h.planner.status().decisions_late, 0);
}

// Status v4 shows what was only logged or nowhere: a refused task, batch sequence numbers that
// never arrived (never answered), the plugin refusing our last trajectory (re-planned from the
// measured state) and the deadline reserve, in the copy the I/O thread publishes too.
#[test]
fn status_v4_counts_rejected_tasks_missed_batches_replans_and_the_reserve() {
    let mut h = Harness::new();
    h.context(3);
    let mut bad_task = task();
    bad_task.embedding_len = 3;
    assert!(h.planner.on_task(&bad_task, now()).is_err());
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    h.planner.observe_publish_cost(4 * MS);
    h.batch(&batch(1, 3, 2, 5 * SECOND), 1).unwrap();
    let first = h.until_decisions(1).header.seq;
    // Batches 2 and 3 were lost on the way.
    h.batch(&batch(4, 3, 2, 5 * SECOND), 1).unwrap();
    h.until_decisions(2);
    let mut refused = robot_state(2);
    refused.last_refused_decision_seq = h.last().header.seq;
    // The plugin counts every refusal it shows.
    refused.refusals = 1;
    assert_ne!(refused.last_refused_decision_seq, first);
    h.planner.on_robot_state(&refused, 1, now()).unwrap();

    for s in [h.planner.status(), *h.planner.status_mut()] {
        assert_eq!(s.tasks_rejected, 1);
        assert_eq!(s.tasks_received, 1);
        assert_eq!(s.batches_missed, 2);
        assert_eq!(s.replans, 1);
        // 4 ms measured × the 1.5 safety factor, less 2 % for each of the two fast ones since.
        assert!(
            (5 * MS..6 * MS).contains(&s.reserve_publish_ns),
            "{}",
            s.reserve_publish_ns
        );
        assert_eq!(s.reserve_wake_ns, 0);
    }
}

// A backend call that ignores its cancel: the batch still gets its deadline fallback, and once
// the job has outlived its cancel by COMPUTE_HUNG_AFTER_NS the planner reports the compute as
// hung (one counted fault), which makes the I/O loop exit for its supervisor; dropping the
// planner then does not wait for the hung thread. (Before, every later batch got a fallback
// forever with the state Ready, and the exit would have waited for the thread.)
#[test]
fn a_compute_job_that_ignores_its_cancel_is_reported_hung_and_not_waited_for() {
    use daemon::planner::cycle::COMPUTE_HUNG_AFTER_NS;
    let mut h = Harness::new();
    h.context(3);
    h.set_script(Script::Hang);
    let b = batch(1, 3, 2, SECOND / 10);
    h.batch(&b, 1).unwrap();
    for _ in 0..10_000 {
        if h.script.load(std::sync::atomic::Ordering::Acquire) == Script::Hung as u8 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    assert_eq!(
        h.script.load(std::sync::atomic::Ordering::Acquire),
        Script::Hung as u8,
        "the job is inside its hang"
    );
    let due = h.planner.fallback_at_ns(b.deadline_ns, now());
    let t = due.max(now());
    h.planner.pump(t, &mut h.sink, &mut h.records);
    assert_eq!(h.last().reason(), Some(DecisionReason::FallbackDeadline));
    h.planner
        .pump(t + COMPUTE_HUNG_AFTER_NS - 1, &mut h.sink, &mut h.records);
    assert!(
        !h.planner.compute_hung(),
        "still within the cancel allowance"
    );
    h.planner
        .pump(t + COMPUTE_HUNG_AFTER_NS, &mut h.sink, &mut h.records);
    assert!(h.planner.compute_hung());
    assert_eq!(h.planner.status().compute_faults, 1);
    h.planner
        .pump(t + 2 * COMPUTE_HUNG_AFTER_NS, &mut h.sink, &mut h.records);
    assert_eq!(h.planner.status().compute_faults, 1, "counted once");

    // Dropping the planner returns although the thread is still in its job (a watchdog fails
    // the test instead of letting it hang).
    let dropped = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let watch = dropped.clone();
    std::thread::spawn(move || {
        std::thread::sleep(std::time::Duration::from_secs(60));
        if !watch.load(std::sync::atomic::Ordering::Acquire) {
            eprintln!("dropping the planner waited for the hung compute thread");
            std::process::exit(1);
        }
    });
    let script = h.script.clone();
    drop(h);
    dropped.store(true, std::sync::atomic::Ordering::Release);
    script.store(Script::Score as u8, std::sync::atomic::Ordering::Release);
}

// A fresh daemon (no stamp order yet) gets the batch a policy re-sends after the restart: stamped
// 3 s ago, due 2.5 s ago. Older than a frame may be to plan from, so it is answered without
// setpoints; a batch only just past its deadline still gets candidate 0. (Before, the old one
// executed candidate 0 of a 3 s old chunk from the current state.)
#[test]
fn a_batch_stamped_longer_ago_than_the_frame_age_moves_nothing() {
    let mut h = Harness::new();
    h.context(3);
    let max_age = settings().max_frame_age_ns;
    let t = now();
    let mut old = batch(1, 3, 2, 5 * SECOND);
    old.header.stamp_ns = t - max_age - 3 * SECOND / 2;
    old.deadline_ns = t - max_age - SECOND;
    let err = h.batch(&old, 1).unwrap_err();
    assert!(
        matches!(err, ValidationError::DeadlineInPast { .. }),
        "{err:?}"
    );
    let d = h.until_decisions(1);
    assert_eq!(
        (d.reason(), d.trajectory.n_samples),
        (Some(DecisionReason::FallbackDeadline), 0)
    );
    assert_eq!(h.planner.executor().trajectories, 0);
    assert_eq!(h.planner.status().batches_rejected, 1);

    // Just past its deadline, stamped within the frame age: the policy's default is executed.
    let t = now();
    let mut late = batch(2, 3, 2, 5 * SECOND);
    late.header.stamp_ns = t - max_age / 2;
    late.deadline_ns = t - 1;
    assert!(matches!(
        h.batch(&late, 1).unwrap_err(),
        ValidationError::DeadlineInPast { .. }
    ));
    let d = h.until_decisions(2);
    assert_eq!(d.reason(), Some(DecisionReason::FallbackDeadline));
    assert!(d.trajectory.n_samples > 0);
    assert_eq!(h.planner.executor().trajectories, 1);
}

// The same stale batch with its deadline still ahead (a fresh daemon has no stamp order yet):
// it was planned and its best candidate executed (with an unknown frame, candidate 0 as the
// no-context fallback), for a robot state long gone.
#[test]
fn a_batch_stamped_longer_ago_than_the_frame_age_moves_nothing_with_its_deadline_ahead() {
    let mut h = Harness::new();
    h.context(3);
    let max_age = settings().max_frame_age_ns;
    for (seq, frame_seq) in [(1, 3), (2, 99)] {
        let t = now();
        let mut old = batch(seq, 3, 2, 5 * SECOND);
        old.frame_seq = frame_seq;
        old.header.stamp_ns = t - max_age - 3 * SECOND / 2 + seq;
        let err = h.batch(&old, 1).unwrap_err();
        assert!(
            matches!(err, ValidationError::StampTooOld { max_age_ns, .. } if max_age_ns == max_age),
            "{err:?}"
        );
        let d = h.until_decisions(seq as usize);
        assert_eq!(
            (d.reason(), d.trajectory.n_samples),
            (Some(DecisionReason::FallbackReplayedBatch), 0),
            "frame {frame_seq}"
        );
    }
    assert_eq!(h.planner.executor().trajectories, 0);
    assert_eq!(h.planner.status().batches_rejected, 2);
    // A fresh one is planned as ever.
    h.batch(&batch(3, 3, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(3).reason(), Some(DecisionReason::Best));
}

#[test]
fn a_frame_stamped_in_the_future_is_refused_and_cannot_serve_as_context() {
    let mut h = Harness::new();
    h.context(1);
    let t = now();
    let ahead = frame(2, t + 10 * SECOND);
    let err = h.planner.on_frame(&ahead, 1, t).unwrap_err();
    assert!(
        matches!(err, ValidationError::StampInFuture { .. }),
        "{err:?}"
    );
    assert_eq!(h.planner.status().frames_rejected, 1);
    // Within the documented tolerance it is accepted (clock read just before stamping).
    let t = now();
    h.planner
        .on_frame(&frame(3, t + MAX_STAMP_AHEAD_NS / 2), 1, t)
        .unwrap();
    // A batch conditioned on the refused frame finds no context: candidate 0, no model result.
    h.batch(&batch(1, 2, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(
        h.until_decisions(1).reason(),
        Some(DecisionReason::FallbackNoContext)
    );
}

#[test]
fn a_deadline_absurdly_far_ahead_and_a_future_batch_stamp_are_refused_with_a_hold() {
    let mut h = Harness::new();
    h.context(2);
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    let far = batch(1, 2, 2, 3600 * SECOND);
    let err = h.batch(&far, 1).unwrap_err();
    assert!(
        matches!(err, ValidationError::DeadlineTooFar { max_ahead_ns, .. } if max_ahead_ns == 10 * SECOND),
        "{err:?}"
    );
    let d = h.until_decisions(1);
    assert_eq!(d.reason(), Some(DecisionReason::FallbackInvalidInput));
    assert_eq!(
        d.trajectory.n_samples, 1,
        "a hold, nothing of the batch executed"
    );

    let mut future = batch(2, 2, 2, 5 * SECOND);
    future.header = MessageHeader::new(MessageKind::CandidateBatch, 2, now() + 60 * SECOND);
    let err = h.batch(&future, 1).unwrap_err();
    assert!(
        matches!(err, ValidationError::StampInFuture { .. }),
        "{err:?}"
    );
    assert_eq!(
        h.until_decisions(2).reason(),
        Some(DecisionReason::FallbackInvalidInput)
    );
    // The refused future stamp was not recorded as "newest": a normal batch still passes.
    h.batch(&batch(3, 2, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(3).reason(), Some(DecisionReason::Best));
    assert_eq!(h.planner.executor().trajectories, 1);
}

#[test]
fn chunk_values_outside_the_documented_range_are_refused_not_clamped() {
    let mut h = Harness::new();
    h.context(2);
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    let cases: [(usize, usize, usize, f32); 4] = [
        (0, 0, 0, 1.0001), // joint velocity above +1
        (1, 14, 6, -1.5),  // joint velocity below −1
        (1, 3, 7, 1.2),    // gripper above 1
        (0, 9, 7, -0.01),  // gripper below 0
    ];
    for (n, (c, k, ch, v)) in cases.into_iter().enumerate() {
        let mut b = batch(n as u64 + 1, 2, 2, 5 * SECOND);
        b.step_mut(c, k)[ch] = v;
        let err = h.batch(&b, 1).unwrap_err();
        let index = shm_types::CandidateBatch::index(c, k, ch);
        assert_eq!(
            err,
            ValidationError::OutOfRange {
                field: "chunks",
                index
            },
            "value {v} at ({c},{k},{ch})"
        );
        let d = h.until_decisions(n + 1);
        assert_eq!(d.reason(), Some(DecisionReason::FallbackInvalidInput));
        assert_eq!(d.trajectory.n_samples, 1);
    }
    assert_eq!(h.planner.executor().trajectories, 0);
    // The range ends themselves are valid.
    let mut b = batch(10, 2, 2, 5 * SECOND);
    b.step_mut(0, 0)[0] = -1.0;
    b.step_mut(1, 0)[1] = 1.0;
    b.step_mut(0, 1)[7] = 0.0;
    b.step_mut(1, 1)[7] = 1.0;
    h.batch(&b, 1).unwrap();
    assert_eq!(h.until_decisions(5).reason(), Some(DecisionReason::Best));
}

#[test]
fn non_finite_scores_never_produce_best() {
    for script in [Script::NaN, Script::Inf] {
        let mut h = Harness::new();
        h.context(2);
        h.set_script(script);
        h.batch(&batch(1, 2, 3, 5 * SECOND), 1).unwrap();
        let d = h.until_decisions(1);
        assert_eq!(
            d.reason(),
            Some(DecisionReason::FallbackNonFinite),
            "{script:?}"
        );
        assert_eq!(d.chosen_index, 0);
        assert_eq!(
            d.evaluated_candidates, 0,
            "non-finite scores are not published"
        );
        assert!(d.advantages.iter().all(|a| a.is_finite()));
        d.validate().unwrap();
        // Candidate 0 is still executed as the declared fallback.
        assert!(d.trajectory.n_samples > 0);
    }
}

#[test]
fn a_compute_panic_gives_that_batch_a_fallback_and_a_counted_fault_and_compute_recovers() {
    let mut h = Harness::new();
    h.context(2);
    h.set_script(Script::Panic);
    h.batch(&batch(1, 2, 2, 5 * SECOND), 1).unwrap();
    let d = h.until_decisions(1);
    assert_eq!(d.reason(), Some(DecisionReason::FallbackComputeFault));
    assert_eq!(d.chosen_index, 0);
    let s = h.planner.status();
    assert_eq!(s.compute_faults, 1);
    assert!(s.last_fault_ns > 0);
    assert_eq!(h.planner.consecutive_compute_faults(), 1);
    h.batch(&batch(2, 2, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(
        h.until_decisions(2).reason(),
        Some(DecisionReason::FallbackComputeFault)
    );
    assert_eq!(h.planner.consecutive_compute_faults(), 2);

    // The same compute thread serves the next batch once the backend behaves.
    h.set_script(Script::Score);
    h.batch(&batch(3, 2, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(3).reason(), Some(DecisionReason::Best));
    assert_eq!(h.planner.consecutive_compute_faults(), 0);
    assert_eq!(h.planner.status().compute_faults, 2);
}

// A camera frame's joint state is the memory/history state and, at a trial start, the start
// state: a finite but implausible value (1e38 overflows f32 once normalised, and would poison
// every decision whose memory window holds the frame) is refused like a `RobotState`'s, counted,
// and does not use up the frame's sequence number.
#[test]
fn a_frame_with_an_implausible_joint_state_is_refused_and_counted() {
    let mut h = Harness::new();
    h.context(2);
    let cases: [(usize, f32); 5] = [
        (0, 1e38),  // finite, overflows once normalised
        (3, -7.0),  // beyond one turn
        (6, 6.3),   // beyond one turn
        (7, 1.2),   // gripper above its slack
        (7, -0.11), // gripper below its slack
    ];
    for (n, (index, value)) in cases.into_iter().enumerate() {
        let mut f = frame(3, now());
        f.state[index] = value;
        assert_eq!(
            h.planner.on_frame(&f, 1, now()).unwrap_err(),
            ValidationError::OutOfRange {
                field: "state",
                index
            },
            "state[{index}] = {value}"
        );
        assert_eq!(h.planner.status().frames_rejected, n as u64 + 1);
    }
    // Values just inside the limits are plausible, and sequence 3 was not used up by the
    // refusals.
    let mut f = frame(3, now());
    f.state[0] = 6.2;
    f.state[7] = 1.099;
    h.planner.on_frame(&f, 1, now()).unwrap();
    assert_eq!(h.planner.status().frames_rejected, cases.len() as u64);
    // Planning goes on from the next ordinary frame.
    h.planner.on_frame(&frame(4, now()), 1, now()).unwrap();
    h.batch(&batch(1, 4, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(1).reason(), Some(DecisionReason::Best));
}

// A trajectory's activation is counted from when its decision is built, not from when the I/O
// cycle began: a cycle that spent longer than the activation lead on other work (earlier
// publications, a burst of input) must not send a trajectory already due, which the plugin
// refuses as late. Simulated here by a cycle whose start lies 50 ms in the past.
#[test]
fn the_activation_lead_counts_from_the_decision_not_from_the_cycle_start() {
    let mut h = Harness::new();
    h.context(2);
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    h.batch(&batch(1, 2, 2, 5 * SECOND), 1).unwrap();
    let mut cycle_start = 0;
    for _ in 0..10_000 {
        if !h.sink.decisions.is_empty() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
        cycle_start = now() - 50_000_000;
        h.planner.pump(cycle_start, &mut h.sink, &mut h.records);
    }
    let d = &h.sink.decisions[0];
    assert_eq!(d.reason(), Some(DecisionReason::Best));
    assert!(d.trajectory.n_samples > 0);
    // The decision was built after the clock read 50 ms past the cycle's start, so counted from
    // the build its activation lies at least that far after the start (counted from the start,
    // it was the start + 2 ms). An ordering of clock reads, not a duration.
    assert!(
        d.trajectory.activation_ns >= cycle_start + 50_000_000,
        "activation {} ns after the cycle start",
        d.trajectory.activation_ns - cycle_start
    );
}

/// A backend whose compute-thread set-up panics (e.g. the model pool cannot spawn its workers).
struct PanicsOnStart(safety_common::ScriptedBackend);

impl daemon::planner::backend::PlanBackend for PanicsOnStart {
    fn model_id(&self) -> [u8; 32] {
        self.0.model_id()
    }
    fn default_steps(&self) -> usize {
        self.0.default_steps()
    }
    fn on_compute_thread(&mut self) {
        panic!("no threads left");
    }
    fn plan(
        &mut self,
        job: &daemon::planner::backend::PlanJob,
        cancel: &core::sync::atomic::AtomicBool,
        out: &mut daemon::planner::backend::PlanResult,
    ) -> Result<(), daemon::planner::backend::BackendError> {
        self.0.plan(job, cancel, out)
    }
}

// A panic before the compute thread's first job used to leave a dead thread behind the first
// submitted job: every batch fell back on its deadline, no fault was counted and the daemon
// never exited for its supervisor. Now each job fails as a counted compute fault.
#[test]
fn a_compute_thread_that_panics_while_starting_fails_every_job_as_a_fault() {
    use daemon::planner::backend::{BackendError, PlanJob};
    use daemon::planner::handoff::{ComputeHandle, Poll};
    let backend = PanicsOnStart(safety_common::ScriptedBackend {
        script: Default::default(),
    });
    let mut compute =
        ComputeHandle::spawn(backend, PlanJob::new(&layout()), || Box::new(|| {})).unwrap();
    for _ in 0..2 {
        assert!(compute.submit());
        let mut outcome = None;
        for _ in 0..5_000 {
            if let Poll::Done(o, _) = compute.poll() {
                outcome = Some(o.clone());
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        match outcome {
            Some(Err(BackendError::Panicked(m))) => {
                assert!(
                    m.contains("start-up") && m.contains("no threads left"),
                    "{m}"
                )
            }
            other => panic!("expected a start-up fault, got {other:?}"),
        }
        compute.release();
    }
}

// The record of a computed decision names the task and trial its job was staged with: a new
// task message or a new trial arriving while the model computes must not be written into the
// earlier job's record (replay would feed it the wrong embedding and the per-trial report would
// file it under the wrong trial).
#[test]
fn a_decision_record_names_the_task_and_trial_its_job_was_staged_with() {
    use daemon::planner::outbox::StagedContext;
    let mut h = Harness::new();
    h.context(2);
    h.batch(&batch(1, 2, 2, 5 * SECOND), 1).unwrap();
    // While the job is in flight (nothing pumped yet): a new task message and a new trial.
    let mut newer = task();
    newer.header = MessageHeader::new(MessageKind::TaskEmbedding, 2, now());
    newer.embedding[0] = -0.5;
    h.planner.on_task(&newer, now()).unwrap();
    let mut f = frame(3, now());
    f.trial_id = 9;
    h.planner.on_frame(&f, 1, now()).unwrap();
    assert_eq!(h.until_decisions(1).reason(), Some(DecisionReason::Best));
    assert_eq!(
        h.records.staged,
        [Some(StagedContext {
            task_seq: 1,
            trial_id: 0
        })]
    );
    // The next job is staged with the new ones.
    h.batch(&batch(2, 3, 2, 5 * SECOND), 1).unwrap();
    h.until_decisions(2);
    assert_eq!(
        h.records.staged[1],
        Some(StagedContext {
            task_seq: 2,
            trial_id: 9
        })
    );
}

/// margin + reserve in front of `deadline_ns` as the planner plans it now: deadline minus the
/// instant the planner will next act at (the fallback of the job in flight).
fn lead_ns(h: &Harness, deadline_ns: u64) -> u64 {
    let t = now();
    deadline_ns - (t + h.planner.next_wake_ns(t))
}

// The job in flight is answered by the fallback instant the current reserve gives, not only the
// one planned at its dispatch: publications that got slower while it computed (here measured at
// 20 ms) move its fallback earlier, or its own publication would miss the deadline.
#[test]
fn a_reserve_that_grows_while_a_job_computes_moves_its_fallback_earlier() {
    let mut h = Harness::new();
    h.context(2);
    let b = batch(1, 2, 2, 5 * SECOND);
    h.batch(&b, 1).unwrap();
    let before = lead_ns(&h, b.deadline_ns);
    h.planner.observe_publish_cost(20_000_000);
    let after = lead_ns(&h, b.deadline_ns);
    assert!(
        after >= before + 29_000_000,
        "lead {before} ns → {after} ns after a 20 ms publication (× 1.5 safety)"
    );
}

// A result collected after its fallback instant (the I/O thread woke late) is published, and the
// late wake-up is learned by the reserve as the deadline path learns it: the next batch's
// fallback is planned that much earlier.
#[test]
fn a_late_wake_that_collects_a_result_is_learned_by_the_reserve() {
    let mut h = Harness::new();
    h.context(2);
    let b1 = batch(1, 2, 2, 5 * SECOND);
    h.batch(&b1, 1).unwrap();
    let lead = lead_ns(&h, b1.deadline_ns);
    let due = b1.deadline_ns - lead;
    // Pumped 10 ms after the fallback instant, with the (instant) result waiting: wait for the
    // compute thread first, or a loaded machine gets the deadline fallback instead.
    for _ in 0..10_000 {
        if h.planner.result_waiting() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    assert!(h.planner.result_waiting(), "the scripted job finished");
    for _ in 0..10_000 {
        if !h.sink.decisions.is_empty() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
        h.planner
            .pump(due + 10_000_000, &mut h.sink, &mut h.records);
    }
    assert_eq!(h.sink.decisions[0].reason(), Some(DecisionReason::Best));
    let b2 = batch(2, 2, 2, 5 * SECOND);
    h.batch(&b2, 1).unwrap();
    let next = lead_ns(&h, b2.deadline_ns);
    assert!(
        next >= lead + 14_000_000,
        "lead {lead} ns → {next} ns after waking 10 ms late (× 1.5 safety)"
    );
}

#[test]
fn stopping_answers_the_job_in_flight_and_every_queued_batch_once_without_setpoints() {
    let mut h = Harness::new();
    h.context(3);
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    h.set_script(Script::Stall);
    for seq in 1..=3 {
        h.batch(&batch(seq, 3, 2, 10 * SECOND), 1).unwrap();
    }
    // Batch 1 computes (stalled), 2 and 3 wait: nothing is due for 10 s.
    h.planner.pump(now(), &mut h.sink, &mut h.records);
    assert!(h.sink.decisions.is_empty());
    let executed = h.planner.executor().trajectories;

    h.planner.shut_down(now(), &mut h.sink, &mut h.records);
    let answered: Vec<_> = h
        .sink
        .decisions
        .iter()
        .map(|d| (d.batch_seq, d.reason(), d.trajectory.n_samples))
        .collect();
    let shutdown = Some(DecisionReason::FallbackShutdown);
    assert_eq!(
        answered,
        [(1, shutdown, 0), (2, shutdown, 0), (3, shutdown, 0)]
    );
    // The in-flight job's record names what it was staged with; the queued ones were not staged.
    assert!(h.records.staged[0].is_some());
    assert_eq!(&h.records.staged[1..], [None, None]);
    assert_eq!(h.sink.decisions[0].frame_seq, 3);
    let s = h.planner.status();
    assert_eq!(s.state, shm_types::DaemonState::ShuttingDown as u32);
    assert_eq!(
        s.decisions_by_reason[DecisionReason::FallbackShutdown as usize],
        3
    );

    // While stopping: a valid batch is answered the same way, never planned; a malformed one or
    // one whose deadline has passed is refused (typed error, counted) and moves nothing either,
    // no hold and no candidate 0; a replay keeps its own answer (also without setpoints).
    h.batch(&batch(4, 3, 2, 10 * SECOND), 1).unwrap();
    assert_eq!(h.last().reason(), shutdown);
    let rejected = h.planner.status().batches_rejected;
    let mut bad = batch(5, 3, 2, 10 * SECOND);
    bad.n_candidates = 0;
    assert!(h.batch(&bad, 1).is_err());
    assert_eq!(
        (h.last().reason(), h.last().trajectory.n_samples),
        (shutdown, 0)
    );
    let mut expired = batch(6, 3, 2, 10 * SECOND);
    expired.deadline_ns = expired.header.stamp_ns;
    let err = h.batch(&expired, 1).unwrap_err();
    assert!(
        matches!(err, ValidationError::DeadlineInPast { .. }),
        "{err:?}"
    );
    assert_eq!(
        (h.last().reason(), h.last().trajectory.n_samples),
        (shutdown, 0)
    );
    assert_eq!(h.planner.status().batches_rejected, rejected + 2);
    assert!(h.batch(&batch(2, 3, 2, 10 * SECOND), 1).is_err());
    assert_eq!(
        h.last().reason(),
        Some(DecisionReason::FallbackReplayedBatch)
    );

    // The cancelled job ends without a second decision for batch 1, and nothing was executed.
    for _ in 0..50 {
        std::thread::sleep(std::time::Duration::from_millis(2));
        h.planner.pump(now(), &mut h.sink, &mut h.records);
    }
    assert_eq!(h.sink.decisions.len(), 7);
    let seqs: Vec<u64> = h.sink.decisions.iter().map(|d| d.batch_seq).collect();
    assert_eq!(seqs, [1, 2, 3, 4, 5, 6, 2]);
    assert_eq!(h.planner.executor().holds, 0);
    assert_eq!(h.planner.executor().trajectories, executed);
}

// A measured state that is replayed, stale or stamped ahead would make the daemon plan from
// where the arm was (or claims to be), not where it is: refused with its typed error, counted,
// and never used. (Before, any plausible state replaced the last one.)
#[test]
fn a_replayed_stale_or_future_robot_state_is_refused_counted_and_not_used() {
    let mut h = Harness::new();
    h.context(3);
    let accepted = robot_state(5);
    h.planner.on_robot_state(&accepted, 1, now()).unwrap();

    let moved = |seq: u64, stamp_ns: u64| {
        let mut r = robot_state(seq);
        r.header.stamp_ns = stamp_ns;
        r.q[0] += 0.3;
        r
    };
    // The same sequence number again from the same port.
    let err = h
        .planner
        .on_robot_state(&moved(5, now()), 1, now())
        .unwrap_err();
    assert!(
        matches!(
            err,
            ValidationError::SequenceRegression {
                previous: 5,
                found: 5
            }
        ),
        "{err:?}"
    );
    // A fresh port (its sequence restarts) with a state older than the accepted one.
    let err = h
        .planner
        .on_robot_state(&moved(1, accepted.header.stamp_ns - 1), 2, now())
        .unwrap_err();
    assert!(matches!(err, ValidationError::StaleStamp { .. }), "{err:?}");
    // Stamped further ahead of the daemon's clock than a clock step allows.
    let t = now();
    let err = h
        .planner
        .on_robot_state(&moved(6, t + 10 * MAX_STAMP_AHEAD_NS), 1, t)
        .unwrap_err();
    assert!(
        matches!(err, ValidationError::StampInFuture { .. }),
        "{err:?}"
    );

    let s = h.planner.status();
    assert_eq!((s.robot_states_received, s.robot_states_rejected), (1, 3));
    // A refused batch is answered with a hold where the arm is: the accepted state, not a
    // refused one.
    let mut bad = batch(1, 3, 2, 5 * SECOND);
    bad.n_candidates = 0;
    assert!(h.batch(&bad, 1).is_err());
    let hold = h.last();
    assert_eq!(hold.reason(), Some(DecisionReason::FallbackInvalidInput));
    assert_eq!(hold.trajectory.position(0)[0], READY_Q[0] as f32 as f64);

    // A newer state from the fresh port is used.
    h.planner
        .on_robot_state(&moved(2, now()), 2, now())
        .unwrap();
    assert_eq!(h.planner.status().robot_states_received, 2);
}

// An object in the grasp stops the gripper short of its command. A trajectory planned from the
// measured gripper would step the command open at the switch (the plugin refuses it, and every
// re-plan from the measured state again: stuck); the daemon starts from the commanded gripper.
#[test]
fn trajectories_start_from_the_commanded_gripper_not_the_measured_one() {
    let mut h = Harness::new();
    h.context(3);
    let mut r = robot_state(1);
    r.gripper = 0.4;
    r.commanded_gripper = 1.0;
    h.planner.on_robot_state(&r, 1, now()).unwrap();
    h.batch(&batch(1, 3, 2, 5 * SECOND), 1).unwrap();
    let planned = h.until_decisions(1);
    assert_eq!(planned.reason(), Some(DecisionReason::Best));
    assert_eq!(planned.trajectory.position(0)[7], 1.0);
    let mut bad = batch(2, 3, 2, 5 * SECOND);
    bad.n_candidates = 0;
    assert!(h.batch(&bad, 1).is_err());
    let hold = h.last();
    assert_eq!(hold.reason(), Some(DecisionReason::FallbackInvalidInput));
    assert_eq!(hold.trajectory.position(0)[7], 1.0);

    // A commanded gripper the plugin could never command is refused like a measured one.
    let mut r = robot_state(2);
    r.commanded_gripper = 3.0;
    let err = h.planner.on_robot_state(&r, 1, now()).unwrap_err();
    assert!(
        matches!(
            err,
            ValidationError::OutOfRange {
                field: "commanded_gripper",
                ..
            }
        ),
        "{err:?}"
    );
}
