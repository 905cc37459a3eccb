//! The deadline policy plans its fallbacks with the measured cost of publishing: a decision
//! whose send took 20 ms (smoother retries and a preempted I/O thread on a busy robot PC) moves
//! the next batch's fallback instant that much (× the safety factor) before `deadline − margin`,
//! so the fallback itself is still out before the deadline.

mod safety_common;

use safety_common::*;
use shm_types::DecisionReason;

const SECOND: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;

#[test]
fn a_slow_publication_moves_the_next_fallback_instant_earlier() {
    let mut h = Harness::new();
    h.context(3);
    let margin_ns = settings().margin_ns;
    h.sink.send_delay_ns = 20 * MS;
    h.batch(&batch(1, 3, 2, 5 * SECOND), 1).unwrap();
    assert_eq!(h.until_decisions(1).reason(), Some(DecisionReason::Best));

    let next = batch(2, 3, 2, 5 * SECOND);
    let planned = h.planner.fallback_at_ns(next.deadline_ns, now());
    assert!(
        planned <= next.deadline_ns - margin_ns - 30 * MS,
        "fallback planned {} ms before the deadline; the 20 ms send (× 1.5) and the {} ms margin \
         should both be reserved",
        (next.deadline_ns - planned) as f64 / 1e6,
        margin_ns as f64 / 1e6
    );
    // The same reserve governs the batch once it is in the planner: it is still served.
    h.sink.send_delay_ns = 0;
    h.batch(&next, 1).unwrap();
    let d = h.until_decisions(2);
    assert_eq!(d.reason(), Some(DecisionReason::Best));
    assert!(d.published_ns <= d.deadline_ns);
}

/// The start-up timing runs the configured executor (adapter, command model, smoother) on a
/// moving chunk: it must really produce a trajectory, and leave nothing to chain onto.
#[test]
fn the_start_up_timing_runs_the_real_executor_and_forgets_its_runs() {
    let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/assets");
    let config =
        daemon::config::DaemonConfig::from_file(&assets.join("weaverd-tiny.toml")).unwrap();
    let mut executor = daemon::app::executor(&config).unwrap();
    let ns = daemon::app::time_publication(&mut executor).expect("the synthetic chunk executes");
    assert!(ns > 0);
    // After the timing, a trajectory starts at rest from the state it is given (not chained
    // onto the timing runs' motion).
    use shm_types::wire::WireMessage;
    use weaver_decision::executor::ChunkExecutor;
    let mut b = batch(1, 1, 1, SECOND);
    b.n_steps = 15;
    let start = [0.2f32, -0.3, 0.1, -2.0, 0.0, 1.8, 0.7, 0.0];
    let mut d = shm_types::PlanDecision::boxed_zeroed();
    executor
        .trajectory(&b, 0, &start, now(), &mut d.trajectory)
        .unwrap();
    for (j, &q) in start[..7].iter().enumerate() {
        assert_eq!(d.trajectory.positions[j] as f32, q, "joint {j}");
        assert_eq!(d.trajectory.velocities[j], 0.0, "joint {j}");
    }
}

/// An executor slower than the default margin: its time is what the start-up timing reports,
/// and the executor is told to forget every run.
#[test]
fn the_start_up_timing_reports_the_slowest_run() {
    #[derive(Default)]
    struct Slow {
        runs: u32,
        forgotten_after_last_run: bool,
    }
    use weaver_decision::executor::ExecuteError;
    impl weaver_decision::executor::ChunkExecutor for Slow {
        fn wm_actions(
            &mut self,
            _: &shm_types::CandidateBatch,
            _: usize,
            _: &[f32; 8],
            _: &mut [[f32; 8]; 5],
        ) -> Result<(), ExecuteError> {
            Ok(())
        }
        fn trajectory(
            &mut self,
            _: &shm_types::CandidateBatch,
            _: usize,
            _: &[f32; 8],
            _: u64,
            _: &mut shm_types::SetpointTrajectory,
        ) -> Result<usize, ExecuteError> {
            self.runs += 1;
            self.forgotten_after_last_run = false;
            std::thread::sleep(std::time::Duration::from_millis(6));
            Ok(9)
        }
        fn hold(&mut self, _: &[f32; 8], _: u64, _: &mut shm_types::SetpointTrajectory) {}
        fn forget_previous(&mut self) {
            self.forgotten_after_last_run = true;
        }
    }
    let mut slow = Slow::default();
    let ns = daemon::app::time_publication(&mut slow).unwrap();
    assert!(ns >= 6 * MS, "{ns}");
    assert_eq!(slow.runs, 3);
    assert!(slow.forgotten_after_last_run);
}

// A burst of five batches sharing one deadline while the job in flight overruns its predicted
// time: the queued ones become hopeless one by one (each could no longer start in time behind
// those ahead of it) and the loop, which sleeps until the planner's next instant, is woken at
// each of those instants, so their fallbacks go out one at a time. (Before, nothing woke it
// before the shared fallback instant, where the in-flight and all four queued fallbacks went out
// back to back, 3 ms each, and the last ones missed the deadline.)
#[test]
fn a_burst_sharing_one_deadline_is_answered_on_time_when_the_compute_overruns() {
    burst_sharing_one_deadline(10 * MS);
}

// The same burst with a model cheaper per candidate (1 ms) than a publication (3 ms): the queue
// was spaced by the compute alone, so three queued batches fell hopeless in one cycle, their
// fallbacks went out back to back, and the job in flight's came 1.5 ms after the deadline.
#[test]
fn a_burst_sharing_one_deadline_is_answered_on_time_when_a_candidate_is_cheaper_than_a_send() {
    burst_sharing_one_deadline(MS);
}

fn burst_sharing_one_deadline(cost_per_candidate_ns: u64) {
    // weaverd's default margin (5 ms): the in-flight fallback's own send (3 ms) fits with room
    // for a late wake; each queued one added at the shared instant would not.
    let mut h = Harness::with_settings(daemon::planner::cycle::PlannerSettings {
        margin_ns: 5 * MS,
        ..settings()
    });
    h.context(3);
    h.set_script(Script::Stall);
    h.planner.observe_cost(1, cost_per_candidate_ns);
    h.planner.observe_publish_cost(3 * MS);
    // The test's own clock: each send takes 3 ms of it, so sends back to back queue up.
    let t0 = now();
    let mut sink = ClockSink {
        send_ns: 3 * MS,
        sends_take_time: true,
        ..ClockSink::at(t0)
    };
    let deadline = t0 + 200 * MS;
    for seq in 1..=5 {
        let mut b = batch(seq, 3, 1, SECOND);
        b.header.stamp_ns = t0 - 10 + seq;
        b.deadline_ns = deadline;
        h.planner
            .on_batch(&b, 1, t0, &mut sink, &mut h.records)
            .unwrap();
    }
    assert!(
        sink.decisions.is_empty(),
        "all five admitted, none hopeless yet"
    );
    // The I/O loop on that clock: sleep until the planner's next instant, then pump.
    while sink.decisions.len() < 5 && sink.now_ns < deadline + SECOND {
        sink.now_ns += h.planner.next_wake_ns(sink.now_ns).clamp(1, SECOND);
        let t = sink.now_ns;
        h.planner.pump(t, &mut sink, &mut h.records);
    }
    assert_eq!(sink.decisions.len(), 5);
    for d in &sink.decisions {
        assert_eq!(d.reason(), Some(DecisionReason::FallbackDeadline));
        assert!(
            d.published_ns <= d.deadline_ns,
            "batch {} answered {:.1} ms after the deadline",
            d.batch_seq,
            (d.published_ns - d.deadline_ns) as f64 / 1e6
        );
    }
}

// Two batches wait behind a job in flight: one due in 5 s, then one due in 1.5 s. Served in
// arrival order, the later one could not start before its deadline behind the first (700 ms
// each) and was answered with candidate 0 at once; earliest deadline first, it is computed
// right after the job in flight, and so is the other one after it.
#[test]
fn queued_batches_are_served_earliest_deadline_first() {
    let mut h = Harness::new();
    h.context(3);
    h.planner.observe_cost(1, 700 * MS);
    h.set_script(Script::StallOnce);
    h.batch(&batch(1, 3, 1, 300 * MS), 1).unwrap();
    h.batch(&batch(2, 3, 1, 5 * SECOND), 1).unwrap();
    h.batch(&batch(3, 3, 1, 1500 * MS), 1).unwrap();
    h.until_decisions(3);
    let reason = |seq: u64| {
        h.sink
            .decisions
            .iter()
            .find(|d| d.batch_seq == seq)
            .and_then(|d| d.reason())
    };
    assert_eq!(reason(1), Some(DecisionReason::FallbackDeadline));
    assert_eq!(
        reason(3),
        Some(DecisionReason::Best),
        "the batch due first waited behind one due later"
    );
    assert_eq!(reason(2), Some(DecisionReason::Best));
    let order: Vec<u64> = h.sink.decisions.iter().map(|d| d.batch_seq).collect();
    assert_eq!(order, [1, 3, 2]);
}
