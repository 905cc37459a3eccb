//! What the daemon plans from and checks against is what the plugin joins: the daemon's decisions
//! executed by the plugin's real loop core, whose arm reports its command plus a steady-state
//! tracking error (3 mrad on joint 1: a payload, a contact; above the plugin's 2 mrad join
//! offset). The plugin joins its own commanded hold or trajectory, never the measured position,
//! so the daemon must keep continuing what it published: re-planned at rest from the measured
//! joints, every later decision was refused `NotAtJoinState` for as long as the error lasted.

mod plugin_loop;
mod safety_common;

use adapters::PluginStatus;
use daemon::planner::cycle::Planner;
use plugin_loop::*;
use safety_common::*;
use shm_types::limits::{ARM_JOINTS, SETPOINT_CHANNELS};
use shm_types::PlanDecision;
use weaver_decision::executor::AdapterExecutor;
use weaver_limits::safety::RefusalReason;

const SECOND: u64 = 1_000_000_000;
const ERROR_RAD: f64 = 3e-3;

/// The closed loop: the planner, its sink, the plugin and its robot-state sequence.
struct Rig {
    planner: Planner<AdapterExecutor>,
    records: Records,
    sink: ClockSink,
    plugin: Loop,
    state_seq: u64,
    batch_seq: u64,
}

impl Rig {
    fn new() -> Self {
        let (planner, records) = real_planner();
        let mut sink = virtual_sink(MS);
        // Ahead of every state stamped so far on the real clock (the planner's first one): the
        // plugin's states are stamped on the loop's clock, which the test drives.
        sink.now_ns += 100 * MS;
        let plugin = Loop::new(sink.now_ns - 20 * MS);
        Self {
            planner,
            records,
            sink,
            plugin,
            state_seq: 0,
            batch_seq: 0,
        }
    }

    /// The robot state the plugin publishes now, received by the daemon at its stamp.
    fn feed_state(&mut self) -> shm_types::RobotState {
        self.state_seq += 1;
        let r = self
            .plugin
            .core
            .robot_state(self.state_seq)
            .expect("reported");
        self.planner
            .on_robot_state(&r, 2, r.header.stamp_ns)
            .expect("accepted");
        r
    }

    /// A batch answered at the loop's current time; the decision is returned unsent.
    fn decide(&mut self) -> PlanDecision {
        self.batch_seq += 1;
        self.sink.now_ns = self.plugin.t_ns;
        let n = self.sink.decisions.len() + 1;
        self.planner
            .on_batch(
                &batch(self.batch_seq, 2, 2, 9 * SECOND),
                1,
                now(),
                &mut self.sink,
                &mut self.records,
            )
            .unwrap();
        until_published(&mut self.planner, &mut self.sink, &mut self.records, n)
    }

    /// The plugin gets `d` at its publication and runs 5 ms into it; a state is fed.
    fn deliver(&mut self, d: &PlanDecision) -> shm_types::RobotState {
        self.plugin.deliver(d);
        self.feed_state()
    }

    /// The loop runs `ms` on; a state is fed.
    fn run_for(&mut self, ms: u64) -> shm_types::RobotState {
        self.plugin.run_through(self.plugin.t_ns + ms * MS);
        self.feed_state()
    }

    /// The loop runs until `d` has ended and 20 ms past; a state is fed.
    fn run_out(&mut self, d: &PlanDecision) -> shm_types::RobotState {
        let t = &d.trajectory;
        let end = t.activation_ns + t.period_ns * t.n_samples as u64;
        self.plugin.run_through(end + 20 * MS);
        self.feed_state()
    }

    /// The next decision reaches the loop 2 ms after its activation (the I/O thread was
    /// preempted) and is refused late; the state two ticks later.
    fn deliver_late(&mut self) -> shm_types::RobotState {
        let late = self.decide();
        self.plugin
            .run_through(late.trajectory.activation_ns + 2 * MS);
        self.plugin
            .core
            .deliver(&late, self.plugin.t_ns)
            .expect("intake");
        let r = self.run_for(2);
        assert_eq!(r.last_refused_decision_seq, late.header.seq);
        assert_eq!(r.last_refusal_code, RefusalReason::Late.code());
        r
    }

    /// The late refusal was the plugin's only one, and the daemon continued its previous
    /// trajectory instead of re-planning from the robot state.
    fn assert_one_refusal_continued(&self) {
        let refused: u64 = self.plugin.core.stats().refusals_by_reason.iter().sum();
        assert_eq!(refused, 1, "{}", self.refusals());
        let s = self.planner.status();
        assert_eq!((s.replans, s.decisions_self_refused), (0, 0));
        assert_eq!(self.planner.rechains(), 1);
    }

    fn refusals(&self) -> String {
        format!(
            "{:?}, refused by reason {:?}",
            self.plugin.core.feedback(),
            self.plugin.core.stats().refusals_by_reason
        )
    }
}

fn assert_executing(rig: &Rig, r: &shm_types::RobotState, d: &PlanDecision) {
    assert_eq!(
        r.active_decision_seq,
        d.header.seq,
        "decision {} not executed: {}",
        d.header.seq,
        rig.refusals()
    );
}

// After our own trajectory ran out, the plugin holds its last sample, not the measured position 3
// mrad away: each next decision must continue that sample and be activated. Then a decision
// refused late after the one before it ended: the next one continues the one the plugin holds.
#[test]
fn with_a_tracking_error_every_decision_after_a_finished_one_is_activated() {
    let mut rig = Rig::new();
    let first = rig.decide();
    let r = rig.deliver(&first);
    assert_executing(&rig, &r, &first);
    // From here the arm lags its command by 3 mrad on joint 1 (it carries a load).
    rig.plugin.offset_rad[0] = ERROR_RAD;
    let r = rig.run_out(&first);
    assert_eq!(r.active_decision_seq, 0, "ran out");
    assert_eq!(r.plugin_status, PluginStatus::HoldingEnd as u32);
    assert!(
        (r.q[0]
            - first
                .trajectory
                .position(first.trajectory.n_samples as usize - 1)[0]
            - ERROR_RAD)
            .abs()
            < 1e-9
    );

    for _ in 0..3 {
        let d = rig.decide();
        let r = rig.deliver(&d);
        assert_executing(&rig, &r, &d);
        rig.run_out(&d);
    }
    let stats = rig.plugin.core.stats();
    assert_eq!(stats.trajectories_activated, 4, "{}", rig.refusals());
    assert_eq!(stats.switches_refused, 0, "{}", rig.refusals());

    // Decision 5 reaches the loop after its activation (the I/O thread was preempted): refused
    // late while the plugin holds decision 4's end.
    let r = rig.deliver_late();
    assert_eq!(r.active_decision_seq, 0);
    let d = rig.decide();
    let r = rig.deliver(&d);
    assert_executing(&rig, &r, &d);
    rig.assert_one_refusal_continued();
}

// A decision chained onto a moving trajectory is refused late: the plugin keeps executing the
// earlier one. The next decision must continue that one on its grid (at rest from the measured
// position of the moving arm it was refused: an acceleration step, or off its grid).
#[test]
fn a_late_refusal_while_the_previous_trajectory_moves_continues_the_previous_one() {
    let mut rig = Rig::new();
    let first = rig.decide();
    let r = rig.deliver(&first);
    assert_executing(&rig, &r, &first);
    rig.run_for(50);
    let r = rig.deliver_late();
    assert_eq!(
        r.active_decision_seq, first.header.seq,
        "still executing the first"
    );

    let next = rig.decide();
    // The first is still moving when the next one activates: a real switch, not two holds.
    let k = ((next.trajectory.activation_ns - first.trajectory.activation_ns) / MS) as usize;
    assert!(k + 1 < first.trajectory.n_samples as usize);
    assert!(
        first.trajectory.velocity(k)[..ARM_JOINTS]
            .iter()
            .any(|v| v.abs() > 1e-3),
        "the first trajectory is at rest at the switch"
    );
    let r = rig.deliver(&next);
    assert_executing(&rig, &r, &next);
    rig.assert_one_refusal_continued();
}

// The loop restarts (libfranka's `control()` after a reflex) while the arm lags its command by 3
// mrad: the plugin latches the measured position as its hold, and the arm then stands 3 mrad off
// that hold for as long as the load stays. The plugin joins the hold, so the daemon must plan
// from the commanded position the plugin publishes: at rest from the measured joints every
// decision after the restart was refused `NotAtJoinState`, for good.
#[test]
fn after_a_loop_restart_with_a_tracking_error_the_next_decisions_are_activated() {
    let mut rig = Rig::new();
    let first = rig.decide();
    let r = rig.deliver(&first);
    assert_executing(&rig, &r, &first);
    rig.plugin.offset_rad[0] = ERROR_RAD;
    rig.run_out(&first);

    rig.plugin.restart(200 * MS);
    let r = rig.run_for(5);
    assert_eq!(r.plugin_status, PluginStatus::NoTrajectory as u32);
    assert_eq!(r.active_decision_seq, 0);
    let last = first
        .trajectory
        .position(first.trajectory.n_samples as usize - 1);
    // Latched 3 mrad past the last command; the arm stands another 3 mrad past that hold.
    assert!(
        (r.q[0] - last[0] - 2.0 * ERROR_RAD).abs() < 1e-9,
        "{:?}",
        r.q
    );

    for _ in 0..3 {
        let d = rig.decide();
        let r = rig.deliver(&d);
        assert_executing(&rig, &r, &d);
        rig.run_out(&d);
    }
    let stats = rig.plugin.core.stats();
    assert_eq!(stats.trajectories_activated, 4, "{}", rig.refusals());
    assert_eq!(stats.switches_refused, 0, "{}", rig.refusals());
    let s = rig.planner.status();
    // One re-plan: after the restart the plugin holds a latched position, nothing of ours.
    assert_eq!((s.replans, s.decisions_self_refused), (1, 0));
}

// A decision is still pending in the plugin (delivered, not yet activated) when the next one,
// which replaces it at its activation instant, is refused (corrupted on the way: refused whole at
// intake). The plugin keeps the pending one, which activates as planned; the daemon must continue
// that one, not re-plan from the robot state, and the decision after the refusal is activated.
// The three decisions are built and delivered before the loop ticks again (a burst of batches).
#[test]
fn a_refusal_while_the_previous_trajectory_is_pending_continues_the_pending_one() {
    let mut rig = Rig::new();
    let first = rig.decide();
    let r = rig.deliver(&first);
    assert_executing(&rig, &r, &first);
    rig.run_out(&first);

    let pending = rig.decide();
    let t_pending = pending.trajectory.activation_ns;
    rig.plugin
        .core
        .deliver(&pending, pending.published_ns)
        .expect("intake");
    // One tick: the loop takes it (pending) and reports.
    rig.plugin.run_through(rig.plugin.t_ns);

    let mut refused = rig.decide();
    assert_eq!(
        refused.trajectory.activation_ns, t_pending,
        "replaces the pending one at its instant"
    );
    refused.trajectory.positions[SETPOINT_CHANNELS] = f64::NAN;
    assert!(rig
        .plugin
        .core
        .deliver(&refused, refused.published_ns)
        .is_err());
    let r = rig.feed_state();
    assert_eq!(r.last_refused_decision_seq, refused.header.seq);
    assert_eq!(
        r.active_decision_seq, 0,
        "the pending one is not active yet"
    );
    assert!(
        r.header.stamp_ns < t_pending,
        "reported while pending: {r:?}"
    );

    let next = rig.decide();
    assert!(next.published_ns < t_pending, "delivered while pending");
    let r = rig.deliver(&next);
    assert_executing(&rig, &r, &next);
    rig.assert_one_refusal_continued();
}
