//! A decision's trajectory activates late enough for the decision to reach the plugin's loop
//! first: the lead covers the measured publication cost and one loop tick. With a fixed 2 ms lead
//! a publication that took 4 ms (the smoother, the self-check and the copy on a loaded machine)
//! stamped a trajectory that was already due, and the plugin refused the on-time decision as
//! `LATE`. Publication times are injected on a virtual sink clock (never measured), and the
//! plugin is the real loop core, ticked on its 1 ms grid.

mod safety_common;

use std::sync::atomic::AtomicU8;
use std::sync::Arc;

use adapters::{PluginConfig, PluginCore, PluginStatus};
use daemon::planner::backend::PlanJob;
use daemon::planner::cycle::Planner;
use daemon::planner::handoff::ComputeHandle;
use daemon::planner::outbox::DecisionObserver;
use safety_common::*;
use shm_types::limits::ARM_JOINTS;
use shm_types::{DecisionReason, PlanDecision};
use weaver_decision::executor::{AdapterExecutor, ChunkExecutor};
use weaver_limits::safety::RefusalReason;

const SECOND: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;
const GRIPPER: f64 = 0.7;

/// The shared sink on the test's clock, started on a whole millisecond (the plugin's tick grid
/// in these tests); every send takes `send_ns` (the whole build-and-send cost, injected).
fn virtual_sink(send_ns: u64) -> ClockSink {
    ClockSink {
        send_ns,
        ..ClockSink::at(now() / MS * MS)
    }
}

/// Pumps until `sink` holds `n` decisions (bounded: 10 s).
fn until_published<E: ChunkExecutor>(
    planner: &mut Planner<E>,
    sink: &mut ClockSink,
    records: &mut dyn DecisionObserver,
    n: usize,
) -> PlanDecision {
    for _ in 0..10_000 {
        if sink.decisions.len() >= n {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
        planner.pump(now(), sink, records);
    }
    assert!(sink.decisions.len() >= n, "only {}", sink.decisions.len());
    *sink.decisions[n - 1]
}

/// The plugin's loop core, ticked every 1 ms from `t_ns`, tracking its commands exactly.
struct Loop {
    core: PluginCore,
    t_ns: u64,
}

impl Loop {
    fn new(t0_ns: u64) -> Self {
        let mut core = PluginCore::new(PluginConfig::default());
        core.report_state(&READY_Q, &[0.0; ARM_JOINTS], GRIPPER, t0_ns);
        Self { core, t_ns: t0_ns }
    }

    /// Every tick up to and including `until_ns`.
    fn run_through(&mut self, until_ns: u64) {
        while self.t_ns <= until_ns {
            let s = self.core.setpoint(self.t_ns);
            assert_ne!(s.status, PluginStatus::NoState);
            self.core
                .report_state(&s.q_rad, &[0.0; ARM_JOINTS], s.gripper, self.t_ns);
            self.t_ns += MS;
        }
    }

    /// `d` reaches the plugin at its publication (the ticks up to then ran), the loop ticks on
    /// from the next millisecond past its activation.
    fn deliver(&mut self, d: &PlanDecision) {
        self.run_through(d.published_ns);
        self.core.deliver(d, d.published_ns).expect("intake");
        self.run_through(d.trajectory.activation_ns + 5 * MS);
    }
}

fn assert_executed(plugin: &Loop, d: &PlanDecision, activated: u64) {
    let stats = plugin.core.stats();
    assert_eq!(
        stats.refused(RefusalReason::Late),
        0,
        "decision {} published {:.1} ms before its activation was refused late",
        d.header.seq,
        (d.trajectory.activation_ns as f64 - d.published_ns as f64) / 1e6
    );
    assert_eq!(stats.switches_refused, 0, "{:?}", plugin.core.feedback());
    assert_eq!(stats.trajectories_activated, activated);
    assert_eq!(
        plugin.core.feedback().active_decision_seq,
        d.header.seq,
        "executing it"
    );
}

/// Activation at least one loop tick after the publication.
fn assert_lead(d: &PlanDecision) {
    assert!(d.trajectory.n_samples > 0);
    assert!(
        d.trajectory.activation_ns >= d.published_ns + MS,
        "activation {:.1} ms after the publication",
        (d.trajectory.activation_ns as f64 - d.published_ns as f64) / 1e6
    );
}

#[test]
fn a_slow_publication_still_reaches_the_plugin_before_its_activation() {
    let mut h = Harness::new();
    h.context(2);
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    // What the start-up timing measured; this publication costs as much.
    h.planner.observe_publish_cost(4 * MS);
    let mut sink = virtual_sink(4 * MS);
    let mut plugin = Loop::new(sink.now_ns - 20 * MS);
    h.planner
        .on_batch(
            &batch(1, 2, 2, 5 * SECOND),
            1,
            now(),
            &mut sink,
            &mut h.records,
        )
        .unwrap();
    let d = until_published(&mut h.planner, &mut sink, &mut h.records, 1);
    assert_eq!(d.reason(), Some(DecisionReason::Best));
    assert_lead(&d);
    plugin.deliver(&d);
    assert_executed(&plugin, &d, 1);
    assert_eq!(h.planner.late_activations(), 0);
}

#[test]
fn a_publication_slower_than_measured_is_counted_and_the_next_lead_covers_it() {
    let mut h = Harness::new();
    h.context(2);
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    // Nothing measured yet (the start-up timing failed): the minimum lead, then a 10 ms send.
    let mut sink = virtual_sink(10 * MS);
    h.planner
        .on_batch(
            &batch(1, 2, 2, 5 * SECOND),
            1,
            now(),
            &mut sink,
            &mut h.records,
        )
        .unwrap();
    let first = until_published(&mut h.planner, &mut sink, &mut h.records, 1);
    assert!(first.trajectory.activation_ns < first.published_ns);
    assert_eq!(
        h.planner.late_activations(),
        1,
        "counted on the daemon side"
    );
    assert_eq!(h.planner.status().late_activations, 1, "and in Status");

    sink.now_ns += 100 * MS;
    h.planner
        .on_batch(
            &batch(2, 2, 2, 5 * SECOND),
            1,
            now(),
            &mut sink,
            &mut h.records,
        )
        .unwrap();
    let second = until_published(&mut h.planner, &mut sink, &mut h.records, 2);
    assert_eq!(second.reason(), Some(DecisionReason::Best));
    assert_lead(&second);
    assert_eq!(h.planner.late_activations(), 1);
}

#[test]
fn the_lead_is_bounded_by_the_maximum() {
    let mut h = Harness::new();
    h.context(2);
    h.planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    h.planner.observe_publish_cost(10 * SECOND);
    let mut sink = virtual_sink(0);
    h.planner
        .on_batch(
            &batch(1, 2, 2, 5 * SECOND),
            1,
            now(),
            &mut sink,
            &mut h.records,
        )
        .unwrap();
    let d = until_published(&mut h.planner, &mut sink, &mut h.records, 1);
    assert_eq!(
        d.trajectory.activation_ns - sink.now_ns,
        daemon::planner::activation::MAX_LEAD_NS
    );
}

/// A planner with the real executor (adapter, command model, smoother of weaverd-tiny.toml) and
/// the scripted backend, with its context and a robot state at `READY_Q`.
fn real_planner() -> (Planner<AdapterExecutor>, Records) {
    let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/assets");
    let config =
        daemon::config::DaemonConfig::from_file(&assets.join("weaverd-tiny.toml")).unwrap();
    let executor = daemon::app::executor(&config).unwrap();
    let backend = ScriptedBackend {
        script: Arc::new(AtomicU8::new(Script::Score as u8)),
    };
    let compute =
        ComputeHandle::spawn(backend, PlanJob::new(&layout()), || Box::new(|| {})).unwrap();
    let mut planner = Planner::new(layout(), settings(), compute, executor, now());
    planner.on_task(&task(), now()).unwrap();
    for seq in 1..=2 {
        planner.on_frame(&frame(seq, now()), 1, now()).unwrap();
    }
    planner.on_robot_state(&robot_state(1), 1, now()).unwrap();
    (planner, Records::default())
}

/// The real executor (adapter, command model, smoother) chains the second trajectory onto the
/// first at the later activation a slower publication gets: it starts from what the loop
/// commands then, and the plugin switches onto it mid-motion without a refusal.
#[test]
fn a_longer_lead_still_joins_the_moving_trajectory_it_chains_onto() {
    let (mut planner, mut records) = real_planner();

    planner.observe_publish_cost(2 * MS);
    let mut sink = virtual_sink(2 * MS);
    let mut plugin = Loop::new(sink.now_ns - 20 * MS);
    planner
        .on_batch(
            &batch(1, 2, 2, 5 * SECOND),
            1,
            now(),
            &mut sink,
            &mut records,
        )
        .unwrap();
    let first = until_published(&mut planner, &mut sink, &mut records, 1);
    assert_eq!(first.reason(), Some(DecisionReason::Best));
    assert_lead(&first);
    plugin.deliver(&first);
    assert_executed(&plugin, &first, 1);

    // One policy step later the machine is loaded: a 12 ms publication, which the reserve knows.
    sink.now_ns = first.published_ns + 60 * MS;
    sink.send_ns = 12 * MS;
    planner.observe_publish_cost(12 * MS);
    planner
        .on_batch(
            &batch(2, 2, 2, 5 * SECOND),
            1,
            now(),
            &mut sink,
            &mut records,
        )
        .unwrap();
    let second = until_published(&mut planner, &mut sink, &mut records, 2);
    assert_eq!(second.reason(), Some(DecisionReason::Best));
    assert_eq!(planner.status().decisions_self_refused, 0);
    assert_lead(&second);
    // 12 ms × 1.5 and one tick, on the first trajectory's sample grid.
    assert!(second.trajectory.activation_ns >= sink.now_ns + 19 * MS);
    // Still moving when it switches: a real chained join, not two holds.
    let k = ((second.trajectory.activation_ns - first.trajectory.activation_ns) / MS) as usize;
    assert!(k + 1 < first.trajectory.n_samples as usize);
    assert!(
        first.trajectory.velocity(k)[..ARM_JOINTS]
            .iter()
            .any(|v| v.abs() > 1e-3),
        "the first trajectory is at rest at the switch"
    );
    plugin.deliver(&second);
    assert_executed(&plugin, &second, 2);
    assert_eq!(planner.late_activations(), 0);
}

/// Two decisions in a row (a burst of fallbacks, or a decision right after a deadline fallback):
/// the second is built while the first waits pending in the plugin, and replaces it there. At a
/// later instant it would join the motion before the first, not the first it was planned from
/// (the plugin refused it: a velocity step, and the superseded first never ran either); at the
/// first's activation it joins exactly that. Reaching the loop after that instant, it is refused
/// late and the first executes.
#[test]
fn a_decision_built_while_its_predecessor_is_pending_replaces_it_at_its_activation() {
    // (gap after the first publication, second send) [ms]; the lead is 16 ms (a 10 ms reserve).
    for (gap_ms, send_ms, in_time) in [(1, 1, true), (5, 1, true), (12, 1, true), (12, 5, false)] {
        let (mut planner, mut records) = real_planner();
        planner.observe_publish_cost(10 * MS);
        let mut sink = virtual_sink(MS);
        let mut plugin = Loop::new(sink.now_ns - 20 * MS);
        planner
            .on_batch(
                &batch(1, 2, 2, 5 * SECOND),
                1,
                now(),
                &mut sink,
                &mut records,
            )
            .unwrap();
        let first = until_published(&mut planner, &mut sink, &mut records, 1);
        assert_lead(&first);
        sink.now_ns = first.published_ns + gap_ms * MS;
        sink.send_ns = send_ms * MS;
        planner
            .on_batch(
                &batch(2, 2, 2, 5 * SECOND),
                1,
                now(),
                &mut sink,
                &mut records,
            )
            .unwrap();
        let second = until_published(&mut planner, &mut sink, &mut records, 2);
        assert_eq!(second.reason(), Some(DecisionReason::Best));
        assert!(second.published_ns > first.published_ns);
        assert!(
            sink.now_ns < first.trajectory.activation_ns,
            "built while pending"
        );
        assert_eq!(
            second.trajectory.activation_ns, first.trajectory.activation_ns,
            "gap {gap_ms} ms"
        );
        plugin.run_through(first.published_ns);
        plugin.core.deliver(&first, first.published_ns).unwrap();
        plugin.deliver(&second);
        let stats = plugin.core.stats();
        let what = format!(
            "gap {gap_ms} ms, send {send_ms} ms: {:?}",
            plugin.core.feedback()
        );
        if in_time {
            assert_eq!(stats.switches_refused, 0, "{what}");
            assert_eq!(stats.trajectories_superseded, 1, "{what}");
            assert_eq!(plugin.core.feedback().active_decision_seq, 2, "{what}");
            assert_eq!(planner.late_activations(), 0, "{what}");
        } else {
            assert_eq!(stats.refused(RefusalReason::Late), 1, "{what}");
            assert_eq!(stats.trajectories_activated, 1, "{what}");
            assert_eq!(plugin.core.feedback().active_decision_seq, 1, "{what}");
            assert_eq!(planner.late_activations(), 1, "counted: {what}");
        }
    }
}
