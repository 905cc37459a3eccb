//! Issue 12's table, rerun exactly as an integrator would: the plugin opened through the C ABI
//! (`weaver_plugin_open`), hostile `PlanDecision`s published on the real iceoryx2 decisions
//! stream, and a perfect 1 kHz robot calling `weaver_plugin_setpoint` /
//! `weaver_plugin_report_state` on an exact 1 ms grid. Every row: a valid move runs, the hostile
//! decision arrives mid-motion, and the commanded stream's finite differences stay inside the
//! Franka Panda table (checked by `safety_common`, limits written out there), the hostile decision
//! is refused for the asserted reason (through `weaver_plugin_last_refusal` and the stats), and
//! the arm finishes the first move, then holds it.
//!
//! Timing is robust by construction: the grid instants are the `now_ns` the loop passes, paced
//! never ahead of the real clock, and the loop waits for the plugin's I/O thread to take each
//! published decision before it steps on, so a loaded machine only slows the test down.

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod safety_common;

use std::ffi::CString;
use std::time::{Duration, Instant};

use adapters::ffi::WeaverPlugin;
use adapters::ffi::{
    weaver_plugin_close, weaver_plugin_last_refusal, weaver_plugin_open,
    weaver_plugin_report_state, weaver_plugin_setpoint, weaver_plugin_stats,
};
use adapters::{PluginStats, PluginStatus};
use iceoryx2::node::Node;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use safety_common::{first_violation, joint0_profile, zeroed, Moves, Worst, HOME, MS};
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::services::{monotonic_ns, Stream, EVENT_SAMPLE_READY};
use shm_types::{PlanDecision, SetpointTrajectory, WeaverIpc};
use weaver_limits::safety::RefusalReason;

const DELTA: [f64; 7] = [0.3, -0.2, 0.25, 0.3, -0.3, 0.2, 0.3];

/// A control loop on the C ABI plus a "daemon" publishing decisions to it over iceoryx2.
struct Loop {
    plugin: *mut WeaverPlugin,
    _node: Node<ipc::Service>,
    publisher: Publisher<ipc::Service, PlanDecision, ()>,
    notifier: Notifier<ipc::Service>,
    /// The next grid instant [ns].
    t_ns: u64,
    commands: Vec<[f64; 7]>,
    published: u64,
}

impl Loop {
    fn open(label: &str) -> Self {
        let ipc = WeaverIpc::unique_for_test(label);
        let domain = CString::new(ipc.domain.clone()).unwrap();
        // SAFETY: a NUL-terminated domain name.
        let plugin = unsafe { weaver_plugin_open(domain.as_ptr()) };
        assert!(!plugin.is_null(), "weaver_plugin_open failed");
        let node = ipc.node::<ipc::Service>("hostile-daemon").unwrap();
        let publisher = ipc.publisher(&node, Stream::Decisions).unwrap();
        let notifier = ipc.notifier(&node, Stream::Decisions).unwrap();
        let t_ns = (monotonic_ns() / MS + 1) * MS;
        let l = Self {
            plugin,
            _node: node,
            publisher,
            notifier,
            t_ns,
            commands: Vec::new(),
            published: 0,
        };
        let mut q = [0.0; 7];
        // SAFETY: live handle, 7 doubles out.
        let status = unsafe {
            weaver_plugin_setpoint(l.plugin, l.t_ns, q.as_mut_ptr(), std::ptr::null_mut())
        };
        assert_eq!(
            status,
            PluginStatus::NoState as u32,
            "nothing before the first report"
        );
        assert!(
            q.iter().all(|v| v.is_nan()),
            "no usable command before the first report"
        );
        // SAFETY: live handle, 7 doubles each.
        unsafe {
            weaver_plugin_report_state(l.plugin, HOME.as_ptr(), [0.0; 7].as_ptr(), 0.0, l.t_ns)
        };
        l
    }

    fn stats(&self) -> PluginStats {
        let mut s = PluginStats::default();
        // SAFETY: live handle, valid out pointer.
        unsafe { weaver_plugin_stats(self.plugin, &mut s) };
        s
    }

    /// Publishes `traj` as decision `seq` and waits until the plugin's I/O thread has taken it
    /// (forwarded to the loop or rejected), bounded so a hang fails instead of stalling.
    fn publish(&mut self, seq: u64, traj: &SetpointTrajectory) {
        let mut d: Box<PlanDecision> = zeroed();
        d.header = MessageHeader::new(MessageKind::PlanDecision, seq, monotonic_ns());
        d.n_candidates = 1;
        d.evaluated_candidates = 1;
        d.trajectory = *traj;
        self.publisher.send_copy(*d).unwrap();
        self.notifier
            .notify_with_custom_event_id(EventId::new(EVENT_SAMPLE_READY))
            .unwrap();
        self.published += 1;
        let end = Instant::now() + Duration::from_secs(30);
        loop {
            let s = self.stats();
            if s.trajectories_forwarded + s.decisions_rejected >= self.published {
                return;
            }
            assert!(Instant::now() < end, "decision {seq} never taken: {s:?}");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// One 1 kHz cycle at the grid instant (never ahead of the real clock); the perfect robot
    /// reports exactly what it was commanded.
    fn step(&mut self) -> u32 {
        while monotonic_ns() < self.t_ns {
            std::thread::sleep(Duration::from_micros(200));
        }
        let mut q = [0.0; 7];
        let mut g = 0.0;
        // SAFETY: live handle, 7 doubles + 1 double out.
        let status =
            unsafe { weaver_plugin_setpoint(self.plugin, self.t_ns, q.as_mut_ptr(), &mut g) };
        assert_ne!(status, PluginStatus::NoState as u32);
        let dq: [f64; 7] = match self.commands.last() {
            Some(p) => std::array::from_fn(|j| (q[j] - p[j]) / 1e-3),
            None => [0.0; 7],
        };
        // SAFETY: live handle, 7 doubles each.
        unsafe { weaver_plugin_report_state(self.plugin, q.as_ptr(), dq.as_ptr(), g, self.t_ns) };
        self.commands.push(q);
        self.t_ns += MS;
        status
    }

    fn run_ms(&mut self, ms: u64) -> u32 {
        (0..ms).map(|_| self.step()).last().unwrap()
    }

    fn run_until_holding(&mut self, extra_ms: u64) -> u32 {
        for _ in 0..5_000 {
            if self.step() != PluginStatus::Tracking as u32 {
                break;
            }
        }
        self.run_ms(extra_ms)
    }
}

impl Drop for Loop {
    fn drop(&mut self) {
        // SAFETY: the handle is live and closed once.
        unsafe { weaver_plugin_close(self.plugin) };
    }
}

/// A loop tracking a valid decision 1 for `ms` milliseconds.
fn moving(label: &str, ms: u64) -> (Loop, Moves, Box<SetpointTrajectory>) {
    let mut l = Loop::open(label);
    let mut moves = Moves::default();
    let v1 = moves.start_at_rest(HOME, DELTA, l.t_ns + 2 * MS);
    l.publish(1, &v1);
    l.run_ms(ms);
    assert_eq!(
        l.step(),
        PluginStatus::Tracking as u32,
        "{label}: decision 1 runs"
    );
    (l, moves, v1)
}

/// Publishes `hostile` as decision 2 mid-motion and checks the row: refused for `reason` only,
/// decision 1 runs to its end and is held, every finite difference inside the limits.
fn row(
    what: &str,
    mut l: Loop,
    v1: &SetpointTrajectory,
    hostile: &SetpointTrajectory,
    reason: RefusalReason,
) {
    l.publish(2, hostile);
    let end_status = l.run_until_holding(300);
    assert_eq!(end_status, PluginStatus::HoldingEnd as u32, "{what}");
    let mut seq = 0;
    // SAFETY: live handle, valid out pointer.
    let code = unsafe { weaver_plugin_last_refusal(l.plugin, &mut seq) };
    assert_eq!(
        (code, seq),
        (reason.code(), 2),
        "{what}: refused as {reason:?}"
    );
    let stats = l.stats();
    assert_eq!(
        stats.refusals_by_reason[reason.code() as usize],
        1,
        "{what}: {stats:?}"
    );
    assert_eq!(
        stats.refusals_by_reason.iter().sum::<u64>(),
        1,
        "{what}: only {reason:?}"
    );
    assert_eq!(stats.trajectories_activated, 1, "{what}: {stats:?}");
    assert_eq!(stats.active_decision_seq, 0, "{what}: holding");
    let last = v1.n_samples as usize - 1;
    assert_eq!(
        l.commands.last().unwrap()[..],
        v1.position(last)[..7],
        "{what}: finished, then held"
    );
    let mut worst = Worst::default();
    if let Some(v) = first_violation(&l.commands, &mut worst) {
        panic!("{what}: {v}");
    }
}

#[test]
fn a_step_between_two_samples_is_refused_through_the_c_abi() {
    let (l, mut moves, v1) = moving("cabi_step", 100);
    let mut h = moves.continuation(l.t_ns + 2 * MS, [0.1; 7]);
    for k in 50..h.n_samples as usize {
        h.positions[k * 8] += 0.3;
    }
    row("0.3 rad step", l, &v1, &h, RefusalReason::Velocity);
}

#[test]
fn a_microsecond_period_is_refused_through_the_c_abi() {
    let (l, mut moves, v1) = moving("cabi_period", 100);
    let mut h = moves.continuation(l.t_ns + 2 * MS, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    h.period_ns = 1_000;
    row("1 µs period", l, &v1, &h, RefusalReason::PeriodOutOfRange);
}

#[test]
fn ending_while_moving_is_refused_through_the_c_abi() {
    let (l, _moves, v1) = moving("cabi_ends", 100);
    // 5 rad/s² for 200 ms (1 rad/s), then 100 ms at 1 rad/s: ends still moving.
    let h = joint0_profile(
        HOME,
        l.t_ns + 2 * MS,
        300,
        |k| if k <= 200 { 5.0 } else { 0.0 },
    );
    row("ends at 1 rad/s", l, &v1, &h, RefusalReason::EndsMoving);
}

#[test]
fn acceleration_beyond_the_limit_is_refused_through_the_c_abi() {
    let (l, _moves, v1) = moving("cabi_accel", 100);
    // 60 rad/s² (limit 15) for 20 ms, then −60 for 20 ms: ends at rest.
    let h = joint0_profile(HOME, l.t_ns + 2 * MS, 41, |k| {
        if k <= 20 {
            60.0
        } else {
            -60.0
        }
    });
    row("60 rad/s²", l, &v1, &h, RefusalReason::Acceleration);
}

#[test]
fn a_late_delivery_is_never_joined_mid_motion_through_the_c_abi() {
    let (l, mut moves, v1) = moving("cabi_late", 200);
    // Valid in every other respect: planned from decision 1's state 120 ms ago.
    let h = moves.continuation(l.t_ns - 120 * MS, [0.1; 7]);
    row("120 ms late", l, &v1, &h, RefusalReason::Late);
}

#[test]
fn a_position_beyond_a_joint_limit_is_refused_through_the_c_abi() {
    let (l, mut moves, v1) = moving("cabi_limit", 100);
    let mut h = moves.continuation(l.t_ns + 2 * MS, [0.1; 7]);
    h.positions[20 * 8 + 3] = 0.1; // joint 4's upper limit is −0.0698
    row(
        "beyond limit",
        l,
        &v1,
        &h,
        RefusalReason::PositionOutsideLimits,
    );
}
