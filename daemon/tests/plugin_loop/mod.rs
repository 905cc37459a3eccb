//! The daemon's decisions executed by the plugin's real loop core (no iceoryx2): the planner with
//! the real executor (adapter, command model, smoother of weaverd-tiny.toml), a sink on the test's
//! clock, and the loop ticked on its 1 ms grid, its arm tracking the commands (exactly, or with a
//! steady-state error). Kept apart from `safety_common`, which the `tests` crate shares and which
//! has no plugin there.
#![allow(dead_code)]

use std::sync::atomic::AtomicU8;
use std::sync::Arc;

use adapters::{PluginConfig, PluginCore, PluginStatus};
use daemon::planner::backend::PlanJob;
use daemon::planner::cycle::Planner;
use daemon::planner::handoff::ComputeHandle;
use daemon::planner::outbox::DecisionObserver;
use shm_types::limits::ARM_JOINTS;
use shm_types::PlanDecision;
use weaver_decision::executor::{AdapterExecutor, ChunkExecutor};

use crate::safety_common::*;

pub const MS: u64 = 1_000_000;
/// The gripper the loop reports (the robot states' and frames').
pub const GRIPPER: f64 = 0.7;

/// The shared sink on the test's clock, started on a whole millisecond (the plugin's tick grid
/// in these tests); every send takes `send_ns` (the whole build-and-send cost, injected).
pub fn virtual_sink(send_ns: u64) -> ClockSink {
    ClockSink {
        send_ns,
        ..ClockSink::at(now() / MS * MS)
    }
}

/// Pumps until `sink` holds `n` decisions (bounded: 10 s).
pub fn until_published<E: ChunkExecutor>(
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

/// The plugin's loop core, ticked every 1 ms from `t_ns`; its arm reports the command plus
/// `offset_rad` (a steady-state tracking error: a payload, a contact; zero: tracking exactly).
pub struct Loop {
    pub core: PluginCore,
    pub t_ns: u64,
    pub offset_rad: [f64; ARM_JOINTS],
}

impl Loop {
    pub fn new(t0_ns: u64) -> Self {
        let mut core = PluginCore::new(PluginConfig::default());
        core.report_state(&READY_Q, &[0.0; ARM_JOINTS], GRIPPER, t0_ns);
        Self {
            core,
            t_ns: t0_ns,
            offset_rad: [0.0; ARM_JOINTS],
        }
    }

    /// Every tick up to and including `until_ns`.
    pub fn run_through(&mut self, until_ns: u64) {
        while self.t_ns <= until_ns {
            let s = self.core.setpoint(self.t_ns);
            assert_ne!(s.status, PluginStatus::NoState);
            let q: [f64; ARM_JOINTS] = std::array::from_fn(|j| s.q_rad[j] + self.offset_rad[j]);
            self.core
                .report_state(&q, &[0.0; ARM_JOINTS], s.gripper, self.t_ns);
            self.t_ns += MS;
        }
    }

    /// The loop stops and re-enters after `down_ns` with the same plugin (libfranka's `control()`
    /// after a reflex and `automaticErrorRecovery()`): `reset`, then the first report of the new
    /// loop, where the arm stands (its last report), latches the plugin's hold.
    pub fn restart(&mut self, down_ns: u64) {
        let last = self.core.robot_state(0).expect("reported before");
        self.core.reset();
        self.t_ns += down_ns;
        self.core
            .report_state(&last.q, &[0.0; ARM_JOINTS], last.gripper, self.t_ns);
    }

    /// `d` reaches the plugin at its publication (the ticks up to then ran), the loop ticks on
    /// from the next millisecond past its activation.
    pub fn deliver(&mut self, d: &PlanDecision) {
        self.run_through(d.published_ns);
        self.core.deliver(d, d.published_ns).expect("intake");
        self.run_through(d.trajectory.activation_ns + 5 * MS);
    }
}

/// A planner with the real executor (adapter, command model, smoother of weaverd-tiny.toml) and
/// the scripted backend, with its context and a robot state at `READY_Q`.
pub fn real_planner() -> (Planner<AdapterExecutor>, Records) {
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
