//! Shared by the plugin safety tests: a perfect 1 kHz robot on an exact 1 ms grid driving
//! [`PluginCore`] (the plugin the C ABI wraps, minus iceoryx2) with an explicit clock, an
//! independent finite-difference checker with the Franka Panda table written out here, and
//! trajectory builders.
#![allow(dead_code)]

use adapters::{PluginConfig, PluginCore, PluginStatus, Setpoint};
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::{PlanDecision, SetpointTrajectory};
use weaver_motion::command::JointTargets;
use weaver_motion::smoothing::{
    CommandedState, SetpointGenerator, SmoothingConfig, SmoothingReport,
};

/// Franka Panda (FER) limits, copied from `shared/reference/mcap-ruckig.md` §6 (not from the
/// code under test).
pub const Q_MIN: [f64; 7] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
pub const Q_MAX: [f64; 7] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
pub const DQ_MAX: [f64; 7] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
pub const DDQ_MAX: [f64; 7] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
pub const DDDQ_MAX: [f64; 7] = [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0];
/// Relative slack for floating-point round-off of differencing (documented plugin tolerance).
pub const FD_SLACK: f64 = 1e-6;

pub const MS: u64 = 1_000_000;
/// Loop start: on the 1 ms grid.
pub const T0: u64 = 1_000_000 * MS;
pub const HOME: [f64; 7] = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];

pub fn zeroed<T>() -> Box<T> {
    // SAFETY: only used for the wire types, which are plain numbers.
    unsafe { Box::new_zeroed().assume_init() }
}

pub fn decision(seq: u64, traj: &SetpointTrajectory) -> Box<PlanDecision> {
    let mut d: Box<PlanDecision> = zeroed();
    d.header = MessageHeader::new(MessageKind::PlanDecision, seq, T0);
    d.n_candidates = 1;
    d.evaluated_candidates = 1;
    d.trajectory = *traj;
    d
}

/// The worst finite difference of a command stream relative to its limit (≤ 1 + slack is inside).
#[derive(Debug, Clone, Copy, Default)]
pub struct Worst {
    pub velocity: f64,
    pub acceleration: f64,
    pub jerk: f64,
}

/// First violation in `stream` (positions on an exact 1 ms grid): index, joint, what.
pub fn first_violation(stream: &[[f64; 7]], worst: &mut Worst) -> Option<String> {
    let dt = 1e-3;
    for (k, q) in stream.iter().enumerate() {
        for j in 0..7 {
            if !(q[j] > Q_MIN[j] && q[j] < Q_MAX[j]) {
                return Some(format!("sample {k} joint {j}: position {}", q[j]));
            }
            let ok = |x: f64, lim: f64, w: &mut f64| {
                *w = w.max(x.abs() / lim);
                x.abs() <= lim * (1.0 + FD_SLACK)
            };
            if k >= 1 {
                let v = (q[j] - stream[k - 1][j]) / dt;
                if !ok(v, DQ_MAX[j], &mut worst.velocity) {
                    return Some(format!("sample {k} joint {j}: velocity {v}"));
                }
            }
            if k >= 2 {
                let a = (q[j] - 2.0 * stream[k - 1][j] + stream[k - 2][j]) / (dt * dt);
                if !ok(a, DDQ_MAX[j], &mut worst.acceleration) {
                    return Some(format!("sample {k} joint {j}: acceleration {a}"));
                }
            }
            if k >= 3 {
                let jk = (q[j] - 3.0 * stream[k - 1][j] + 3.0 * stream[k - 2][j]
                    - stream[k - 3][j])
                    / (dt * dt * dt);
                if !ok(jk, DDDQ_MAX[j], &mut worst.jerk) {
                    return Some(format!("sample {k} joint {j}: jerk {jk}"));
                }
            }
        }
    }
    None
}

/// A perfect robot: measures exactly what it was commanded, one cycle per millisecond.
pub struct Robot {
    pub core: PluginCore,
    pub t_ns: u64,
    pub commands: Vec<[f64; 7]>,
    pub last: Option<Setpoint>,
}

impl Robot {
    /// At rest at `q0`; checks that nothing usable is commanded before the first report.
    pub fn new(q0: [f64; 7]) -> Self {
        Self::with_config(q0, PluginConfig::default())
    }

    pub fn with_config(q0: [f64; 7], config: PluginConfig) -> Self {
        let mut core = PluginCore::new(config);
        let s = core.setpoint(T0);
        assert_eq!(s.status, PluginStatus::NoState);
        assert!(s.q_rad.iter().all(|v| v.is_nan()) && s.gripper.is_nan());
        core.report_state(&q0, &[0.0; 7], 0.0, T0);
        Self {
            core,
            t_ns: T0,
            commands: Vec::new(),
            last: None,
        }
    }

    /// One cycle at the current time, then the clock advances 1 ms.
    pub fn step(&mut self) -> Setpoint {
        let s = self.core.setpoint(self.t_ns);
        assert_ne!(s.status, PluginStatus::NoState);
        let dq = match self.commands.last() {
            Some(prev) => std::array::from_fn(|j| (s.q_rad[j] - prev[j]) / 1e-3),
            None => [0.0; 7],
        };
        self.core.report_state(&s.q_rad, &dq, s.gripper, self.t_ns);
        self.commands.push(s.q_rad);
        self.last = Some(s);
        self.t_ns += MS;
        s
    }

    pub fn run_ms(&mut self, ms: u64) -> Setpoint {
        let mut s = self.last;
        for _ in 0..ms {
            s = Some(self.step());
        }
        s.expect("ran at least one cycle")
    }

    /// Runs until the plugin holds (bounded), then `extra_ms` more.
    pub fn run_until_holding(&mut self, extra_ms: u64) -> Setpoint {
        for _ in 0..5_000 {
            let s = self.step();
            if s.status != PluginStatus::Tracking {
                break;
            }
        }
        self.run_ms(extra_ms.max(1))
    }

    pub fn assert_within_limits(&self, what: &str) -> Worst {
        let mut worst = Worst::default();
        if let Some(v) = first_violation(&self.commands, &mut worst) {
            panic!("{what}: {v}");
        }
        worst
    }
}

/// The daemon's generator and a few moves.
pub struct Moves {
    pub gen: SetpointGenerator,
}

impl Default for Moves {
    fn default() -> Self {
        Self {
            gen: SetpointGenerator::new(SmoothingConfig::default()).unwrap(),
        }
    }
}

impl Moves {
    /// From `start` through one target per 15 Hz step (`targets` absolute [rad]).
    pub fn through(
        &mut self,
        start: &CommandedState,
        targets: &[[f64; 7]],
        activation_ns: u64,
    ) -> Box<SetpointTrajectory> {
        self.through_report(start, targets, activation_ns).0
    }

    /// [`Self::through`] with the smoother's report (`guard.is_clean()` false: it clamped or
    /// flagged samples).
    pub fn through_report(
        &mut self,
        start: &CommandedState,
        targets: &[[f64; 7]],
        activation_ns: u64,
    ) -> (Box<SetpointTrajectory>, SmoothingReport) {
        let mut jt = JointTargets {
            n_targets: targets.len(),
            ..Default::default()
        };
        for (k, q) in targets.iter().enumerate() {
            jt.q_rad[k] = *q;
            jt.gripper[k] = start.gripper;
        }
        let mut out: Box<SetpointTrajectory> = zeroed();
        let report = self
            .gen
            .generate(start, &jt, activation_ns, &mut out)
            .unwrap();
        (out, report)
    }

    /// A move from rest at `q0` by `delta` on every joint, reached over ~0.4 s.
    pub fn start_at_rest(
        &mut self,
        q0: [f64; 7],
        delta: [f64; 7],
        act: u64,
    ) -> Box<SetpointTrajectory> {
        self.gen.reset();
        let targets: Vec<[f64; 7]> = (1..=6)
            .map(|k| std::array::from_fn(|j| q0[j] + delta[j] * (k as f64 / 6.0)))
            .collect();
        self.through(&CommandedState::at_rest(q0, 0.0), &targets, act)
    }

    /// The generator's continuation of its last trajectory at the first grid instant ≥ `earliest`.
    pub fn continuation(&mut self, earliest: u64, delta: [f64; 7]) -> Box<SetpointTrajectory> {
        self.continuation_report(earliest, delta).0
    }

    /// [`Self::continuation`] with the smoother's report.
    pub fn continuation_report(
        &mut self,
        earliest: u64,
        delta: [f64; 7],
    ) -> (Box<SetpointTrajectory>, SmoothingReport) {
        let act = self.gen.aligned_activation(earliest);
        let s = self.gen.commanded_state_at(act).unwrap();
        let targets: Vec<[f64; 7]> = (1..=4)
            .map(|k| std::array::from_fn(|j| s.q_rad[j] + delta[j] * (k as f64 / 4.0)))
            .collect();
        self.through_report(&s, &targets, act)
    }
}

/// Joint 0 from `q0` with acceleration profile `acc(k)` [rad/s²] per 1 ms sample (explicit
/// Euler on the grid), velocity field = the finite difference.
pub fn joint0_profile(
    q0: [f64; 7],
    act: u64,
    n: usize,
    acc: impl Fn(usize) -> f64,
) -> Box<SetpointTrajectory> {
    let mut t: Box<SetpointTrajectory> = zeroed();
    t.activation_ns = act;
    t.period_ns = MS;
    t.n_samples = n as u32;
    let (mut p, mut v) = (q0[0], 0.0);
    for k in 0..n {
        if k > 0 {
            v += acc(k) * 1e-3;
            p += v * 1e-3;
        }
        for j in 0..7 {
            t.positions[k * 8 + j] = q0[j];
        }
        t.positions[k * 8] = p;
        t.velocities[k * 8] = v;
    }
    t
}
