//! The robot state's age limit (`planner.max_robot_state_age_ms`). A control loop that stops
//! publishing (its process died, its stream broke) left the daemon planning from the last state
//! it heard, however old: trajectories that start where the arm was long ago. The age is checked
//! on receipt and whenever a decision is built; while the newest state is too old, decisions carry
//! no setpoints, a batch that would be planned is answered `fallback_no_context`, and each is
//! counted in `Status.decisions_robot_state_too_old`.
//!
//! The planner is driven on the test's clock: `now() + LATER_NS` is a moment `LATER_NS` after the
//! robot state, without waiting for it.

mod safety_common;

use safety_common::*;
use shm_types::{DecisionReason, PlanDecision, ValidationError};

const SECOND: u64 = 1_000_000_000;
const MAX_AGE_NS: u64 = 5 * SECOND;
/// Just past the age limit of a state stamped at the start of the test.
const LATER_NS: u64 = MAX_AGE_NS + 1_000_000;

fn harness() -> Harness {
    let mut h = Harness::with_settings(daemon::planner::cycle::PlannerSettings {
        max_robot_state_age_ns: MAX_AGE_NS,
        ..settings()
    });
    h.context(2);
    h
}

fn reason(d: &PlanDecision) -> Option<DecisionReason> {
    DecisionReason::from_u32(d.reason)
}

/// Pumps on the test's clock `now() + offset_ns` until `n` decisions went out (bounded: 10 s).
fn until_decisions_at(h: &mut Harness, n: usize, offset_ns: u64) -> &PlanDecision {
    for _ in 0..10_000 {
        if h.sink.decisions.len() >= n {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
        h.planner
            .pump(now() + offset_ns, &mut h.sink, &mut h.records);
    }
    assert!(
        h.sink.decisions.len() >= n,
        "only {}",
        h.sink.decisions.len()
    );
    &h.sink.decisions[n - 1]
}

#[test]
fn a_batch_planned_when_the_newest_robot_state_is_too_old_moves_nothing_and_is_counted() {
    let mut h = harness();
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    // Fresh: planned from it, with setpoints.
    h.batch(&batch(1, 2, 2, 8 * SECOND), 1).unwrap();
    let d = h.until_decisions(1);
    assert_eq!(reason(d), Some(DecisionReason::Best));
    assert!(d.trajectory.n_samples > 0);

    // The loop went silent: a batch decided later than the age limit.
    let b = batch(2, 2, 2, 8 * SECOND);
    h.planner
        .on_batch(&b, 1, now() + LATER_NS, &mut h.sink, &mut h.records)
        .unwrap();
    let d = until_decisions_at(&mut h, 2, LATER_NS);
    assert_eq!(
        (reason(d), d.trajectory.n_samples, d.evaluated_candidates),
        (Some(DecisionReason::FallbackNoContext), 0, 0),
        "nothing planned from a state that old"
    );
    let s = h.planner.status();
    assert_eq!(s.decisions_robot_state_too_old, 1);
    assert_eq!(
        s.decisions_by_reason[DecisionReason::FallbackNoContext as usize],
        1
    );

    // A state that old is refused on receipt too, and does not count as heard.
    let t = now() + LATER_NS;
    let mut old = robot_state(2);
    old.header.stamp_ns = t - MAX_AGE_NS - 1;
    assert_eq!(
        h.planner.on_robot_state(&old, 1, t),
        Err(ValidationError::StampTooOld {
            stamp_ns: t - MAX_AGE_NS - 1,
            now_ns: t,
            max_age_ns: MAX_AGE_NS
        })
    );
    assert_eq!(h.planner.status().robot_states_rejected, 1);

    // States again (its seq not used up by the refused one): planned from, with setpoints.
    let t = now() + LATER_NS;
    let mut fresh = robot_state(2);
    fresh.header.stamp_ns = t;
    h.planner.on_robot_state(&fresh, 1, t).unwrap();
    let b = batch(3, 2, 2, 8 * SECOND);
    h.planner
        .on_batch(&b, 1, now() + LATER_NS, &mut h.sink, &mut h.records)
        .unwrap();
    let d = until_decisions_at(&mut h, 3, LATER_NS);
    assert_eq!(reason(d), Some(DecisionReason::Best));
    assert!(d.trajectory.n_samples > 0);
    assert_eq!(h.planner.status().decisions_robot_state_too_old, 1);
}

// Checked when the decision is built, not only at dispatch: a state that was fresh when the job
// started computing and is too old when its result comes.
#[test]
fn a_result_that_comes_after_the_robot_state_went_too_old_moves_nothing() {
    let mut h = harness();
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    h.batch(&batch(1, 2, 2, 8 * SECOND), 1).unwrap();
    for _ in 0..10_000 {
        if h.planner.result_waiting() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    assert!(h.planner.result_waiting());
    let d = until_decisions_at(&mut h, 1, LATER_NS);
    assert_eq!(
        (reason(d), d.trajectory.n_samples, d.chosen_index),
        (Some(DecisionReason::FallbackNoContext), 0, 0)
    );
    assert_eq!(h.planner.status().decisions_robot_state_too_old, 1);
    // Recorded as what went out: nothing of the model's choice.
    let no_context = DecisionReason::FallbackNoContext as u32;
    assert_eq!(h.records.choices, vec![(no_context, no_context, 0)]);
}

// Without any robot state the frames' state is planned from, as before: the limit applies to a
// control loop that was heard, not to a setup without one.
#[test]
fn without_any_robot_state_the_frames_state_is_planned_from_at_any_time() {
    let mut h = harness();
    let b = batch(1, 2, 2, 8 * SECOND);
    h.planner
        .on_batch(&b, 1, now() + LATER_NS, &mut h.sink, &mut h.records)
        .unwrap();
    let d = until_decisions_at(&mut h, 1, LATER_NS);
    assert_eq!(reason(d), Some(DecisionReason::Best));
    assert!(d.trajectory.n_samples > 0);
    assert_eq!(h.planner.status().decisions_robot_state_too_old, 0);
}

// A control loop whose gaps flap around the age limit: a loss and a return every cycle. The I/O
// thread, whose stderr write can block, logs one loss and its return a second at most, not a
// pair per cycle; every logged loss is followed by its return.
#[test]
fn a_flapping_robot_state_logs_one_loss_and_its_return_a_second() {
    let lines = logged_lines(|| {
        let mut h = harness();
        h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
        for k in 0..5u64 {
            // Too old when the decision is built (the test's clock just past the limit)…
            let b = batch(k + 1, 2, 2, 8 * SECOND);
            h.planner
                .on_batch(&b, 1, now() + LATER_NS, &mut h.sink, &mut h.records)
                .unwrap();
            until_decisions_at(&mut h, k as usize + 1, LATER_NS);
            // …then the loop is heard again.
            h.planner
                .on_robot_state(&robot_state(k + 2), 1, now())
                .unwrap();
        }
        assert_eq!(h.planner.status().decisions_robot_state_too_old, 5);
    });
    let count = |what: &str| lines.iter().filter(|l| l.contains(what)).count();
    assert_eq!(
        (
            count("newest robot state is too old"),
            count("robot states arrive again")
        ),
        (1, 1),
        "{lines:#?}"
    );
}
