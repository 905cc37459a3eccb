//! What the deadline policy learns from its own answers, and that it unlearns it: the
//! publication reserve (how long an answer takes to go out, how late the I/O thread wakes) and
//! the compute cost estimate. Driven on an explicit clock (the planner's `now_ns` and the sink's
//! clock are the test's), so no assertion depends on how fast this machine runs; only the
//! scripted compute thread is real, and the test waits for it before pumping.

mod safety_common;

use safety_common::*;
use shm_types::{CandidateBatch, DecisionReason};

const SECOND: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;

/// `batch` stamped at `t_ns` and due `budget_ns` later.
fn batch_at(seq: u64, candidates: usize, t_ns: u64, budget_ns: u64) -> Box<CandidateBatch> {
    let mut b = batch(seq, 3, candidates, 0);
    b.header.stamp_ns = t_ns;
    b.deadline_ns = t_ns + budget_ns;
    b
}

fn on_batch(h: &mut Harness, sink: &mut ClockSink, b: &CandidateBatch, t_ns: u64) {
    sink.now_ns = t_ns;
    h.planner
        .on_batch(b, 1, t_ns, sink, &mut h.records)
        .expect("accepted");
}

fn pump(h: &mut Harness, sink: &mut ClockSink, t_ns: u64) {
    sink.now_ns = t_ns;
    h.planner.pump(t_ns, sink, &mut h.records);
}

/// Waits (in real time, bounded) for the compute thread to finish its job, then pumps at `t_ns`.
fn collect(h: &mut Harness, sink: &mut ClockSink, t_ns: u64) {
    for _ in 0..10_000 {
        if h.planner.result_waiting() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    assert!(h.planner.result_waiting(), "the scripted job finished");
    pump(h, sink, t_ns);
}

/// A stalled job's deadline fallback, acted on `late_ns` after its instant (a preempted I/O
/// thread), and the cancelled job collected. Returns the time after it.
fn one_late_wake(h: &mut Harness, sink: &mut ClockSink, seq: u64, t_ns: u64, late_ns: u64) -> u64 {
    h.set_script(Script::Stall);
    let b = batch_at(seq, 2, t_ns, 5 * SECOND);
    on_batch(h, sink, &b, t_ns);
    let due = t_ns + h.planner.next_wake_ns(t_ns);
    let n = sink.decisions.len();
    pump(h, sink, due + late_ns);
    assert_eq!(sink.decisions.len(), n + 1);
    assert_eq!(
        sink.decisions[n].reason(),
        Some(DecisionReason::FallbackDeadline)
    );
    collect(h, sink, due + late_ns + MS);
    h.set_script(Script::Score);
    due + late_ns + MS
}

/// How much before its deadline a batch handed in at `t_ns` with a `budget_ns` is answered
/// whatever the compute does (margin + reserve): the job stalls, and the planner's next wake-up
/// is its fallback. Leaves that fallback out and the job collected.
fn lead_ns(h: &mut Harness, sink: &mut ClockSink, seq: u64, t_ns: u64, budget_ns: u64) -> u64 {
    h.set_script(Script::Stall);
    let b = batch_at(seq, 2, t_ns, budget_ns);
    on_batch(h, sink, &b, t_ns);
    let due = t_ns + h.planner.next_wake_ns(t_ns);
    pump(h, sink, due);
    collect(h, sink, due + MS);
    h.set_script(Script::Score);
    b.deadline_ns - due
}

// Review finding 2: one wake-up 40 ms late put 60 ms into the reserve (capped at 50 ms), so a
// batch with a 50 ms budget had its fallback instant before its receipt and was answered at once;
// nothing was ever dispatched again, so nothing in-flight ever fell back to decay it: every
// later tight batch was a fallback, forever. The wake part now takes at most half of what a
// batch's budget leaves after the margin and the publication estimate.
#[test]
fn one_late_wake_does_not_make_every_later_tight_batch_a_fallback() {
    let mut h = Harness::new();
    h.context(3);
    let t0 = now();
    let mut sink = ClockSink::at(t0);
    let mut t = one_late_wake(&mut h, &mut sink, 1, t0, 40 * MS);
    // The machine is fine again: 50 ms budgets, every job done within 1 ms.
    for seq in 2..=20 {
        t += 60 * MS;
        let n = sink.decisions.len();
        on_batch(&mut h, &mut sink, &batch_at(seq, 2, t, 50 * MS), t);
        if sink.decisions.len() == n {
            collect(&mut h, &mut sink, t + MS);
        }
        assert_eq!(sink.decisions.len(), n + 1, "batch {seq} answered once");
        let d = &sink.decisions[n];
        assert_eq!(
            d.reason(),
            Some(DecisionReason::Best),
            "batch {seq}: a 50 ms budget is still planned after one late wake"
        );
        assert!(d.published_ns <= d.deadline_ns);
    }
}

// Review finding 2: the wake part decayed only when an in-flight fallback fired, so on a machine
// where the compute fits it kept 50 ms of every budget reserved for as long as the daemon ran.
// It now halves every `PublishReserve::WAKE_HALF_LIFE_NS` whatever happens.
#[test]
fn the_wake_reserve_of_one_late_wake_is_given_back_with_time() {
    let mut h = Harness::new();
    h.context(3);
    let t0 = now();
    let mut sink = ClockSink::at(t0);
    let margin_ns = settings().margin_ns;
    let t = one_late_wake(&mut h, &mut sink, 1, t0, 40 * MS);
    let pinned = lead_ns(&mut h, &mut sink, 2, t + MS, 5 * SECOND);
    assert!(
        pinned >= margin_ns + 49 * MS,
        "right after the late wake the reserve holds it: lead {pinned} ns"
    );
    // Nothing happens for 30 s but the loop's idle wake-ups (no decision, no fallback).
    let quiet = t + 2 * MS + 30 * SECOND;
    pump(&mut h, &mut sink, quiet);
    let lead = lead_ns(&mut h, &mut sink, 3, quiet, 5 * SECOND);
    assert!(
        lead <= margin_ns + 2 * MS,
        "30 s after one late wake the reserve is still {} ms",
        (lead - margin_ns) as f64 / 1e6
    );
}

// Review finding 4: every answer lowered the publication estimate by 2 %, also one that builds no
// trajectory (a replay answered with nothing, a malformed batch answered with a hold): a peer's
// 100 cheap answers took a 12 ms reserve to 1.6 ms, and the next fallback, which runs the
// executor, went out late. Only an answer that executes a candidate lowers it now.
#[test]
fn cheap_answers_do_not_talk_the_publication_reserve_down() {
    let mut h = Harness::new();
    h.context(3);
    let t0 = now();
    let mut sink = ClockSink::at(t0);
    let margin_ns = settings().margin_ns;
    h.planner.observe_publish_cost(8 * MS); // a fallback takes 8 ms to go out: 12 ms reserved
    let mut t = t0;
    for seq in 1..=50 {
        t += MS;
        sink.now_ns = t;
        let mut bad = batch_at(seq, 2, t, SECOND);
        bad.step_mut(0, 0)[0] = 2.0; // out of range: refused with a hold
        let r = &mut h.records;
        assert!(h.planner.on_batch(&bad, 1, t, &mut sink, r).is_err());
        // The same again: a replay, answered without setpoints.
        assert!(h.planner.on_batch(&bad, 1, t, &mut sink, r).is_err());
    }
    assert_eq!(sink.decisions.len(), 100);
    assert_eq!(
        h.planner.executor().trajectories,
        0,
        "none executed a candidate"
    );
    let lead = lead_ns(&mut h, &mut sink, 51, t + MS, 5 * SECOND);
    assert!(
        lead >= margin_ns + 12 * MS,
        "after 100 cheap answers the reserve is {} ms, not the 12 ms a fallback needs",
        (lead - margin_ns) as f64 / 1e6
    );
    // That fallback executed candidate 0 and went out at once: that does lower it.
    let next = lead_ns(&mut h, &mut sink, 52, t + 10 * SECOND, 5 * SECOND);
    assert!(next < lead, "{next} ns after {lead} ns");
}

// Review finding 6: a job cancelled at its deadline never raised the cost estimate (every cancel
// marks the batch answered first, and only an unanswered cancelled job was observed), so a
// machine that became slower than its warm-up kept being asked for every candidate, and every
// decision was a deadline fallback. The cancelled job now counts as unfinished at its cancel.
#[test]
fn a_job_cancelled_at_its_deadline_raises_the_cost_estimate() {
    let mut s = settings();
    s.allow_degrade = true;
    let mut h = Harness::with_settings(s);
    h.context(3);
    h.planner.observe_cost(4, MS); // a fast warm-up: 4 candidates in 1 ms
    let t0 = now();
    let mut sink = ClockSink::at(t0);
    // Overloaded: the job of 4 has not finished its first group at its fallback instant.
    h.set_script(Script::Stall);
    on_batch(&mut h, &mut sink, &batch_at(1, 4, t0, 100 * MS), t0);
    let due = t0 + h.planner.next_wake_ns(t0);
    pump(&mut h, &mut sink, due);
    assert_eq!(
        sink.decisions[0].reason(),
        Some(DecisionReason::FallbackDeadline)
    );
    collect(&mut h, &mut sink, due + MS);
    // The same budget again: the estimate (unfinished after 99 ms: at least 1.5 × that for 4)
    // leaves room for 2 of them.
    h.set_script(Script::Score);
    let t1 = due + 10 * MS;
    on_batch(&mut h, &mut sink, &batch_at(2, 4, t1, 100 * MS), t1);
    collect(&mut h, &mut sink, t1 + MS);
    let d = &sink.decisions[1];
    assert_eq!(d.reason(), Some(DecisionReason::BestDegraded));
    assert_eq!(d.evaluated_candidates, 2);
}

// The other part cannot pin the reserve either: one publication that took 40 ms (60 ms, capped
// at 50) makes the next 50 ms batches fallbacks at receipt, which is what gets them out in time
// if publications stay that slow; each of them executes candidate 0 and measures the
// publication again, so the first fast ones give the budget back.
#[test]
fn one_slow_publication_makes_only_the_next_few_tight_batches_fallbacks() {
    let mut h = Harness::new();
    h.context(3);
    let t0 = now();
    let mut sink = ClockSink::at(t0);
    sink.send_ns = 40 * MS;
    on_batch(&mut h, &mut sink, &batch_at(1, 2, t0, 5 * SECOND), t0);
    collect(&mut h, &mut sink, t0 + MS);
    assert_eq!(sink.decisions[0].reason(), Some(DecisionReason::Best));
    sink.send_ns = 0;
    let mut t = t0 + 100 * MS;
    let mut fallbacks = 0;
    for seq in 2..=40 {
        t += 60 * MS;
        let n = sink.decisions.len();
        on_batch(&mut h, &mut sink, &batch_at(seq, 2, t, 50 * MS), t);
        if sink.decisions.len() == n {
            collect(&mut h, &mut sink, t + MS);
        }
        match sink.decisions[n].reason() {
            Some(DecisionReason::Best) => break,
            Some(DecisionReason::FallbackDeadline) => fallbacks += 1,
            other => panic!("batch {seq}: {other:?}"),
        }
    }
    assert!(
        (1..=5).contains(&fallbacks),
        "{fallbacks} fallbacks before the first planned 50 ms batch"
    );
}
