//! Every trajectory the daemon's smoother emits passes the plugin's validator
//! ([`validate_trajectory`]) against the motion it joins, including switches and stops right after
//! a switch onto a moving trajectory, replacements of a pending trajectory, and raw targets beyond
//! the position limits. The joined motion is computed two ways: as the daemon's self-check does
//! ([`JoinState::continuing`] from the last published trajectory and its own join) and from the
//! executed command stream spliced sample by sample (what the plugin really commanded, the
//! gripper channel included: its step onto sample 0 is checked against the commanded gripper).

mod common;

use common::Rng;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::{CandidateBatch, SetpointTrajectory};
use weaver_limits::safety::{validate_trajectory, JoinState, TrajectoryLimits, TrajectoryRefusal};
use weaver_motion::adapter::{AdapterOutput, ChunkView, RawState};
use weaver_motion::command::{CommandConfig, JointTargets};
use weaver_motion::planner::SetpointPlanner;
use weaver_motion::smoothing::{
    CommandedState, SetpointGenerator, SmoothingConfig, SmoothingError,
};

const MS: u64 = 1_000_000;
const T0: u64 = 1_000 * MS;
const HOME: [f64; 7] = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];

fn zeroed<T: shm_types::wire::PlainData>() -> Box<T> {
    shm_types::wire::boxed_zeroed()
}

/// The executed command stream on the 1 ms grid (what a perfect 1 kHz loop commanded), and the
/// daemon's view of the chain (last published trajectory and what it joined).
struct Chain {
    limits: TrajectoryLimits,
    start_ns: u64,
    stream: Vec<[f64; 7]>,
    /// The gripper channel of `stream`.
    grip: Vec<f64>,
    last: Box<SetpointTrajectory>,
    last_join: JoinState,
    started: bool,
}

#[derive(Debug, Default)]
struct Verdicts {
    emitted: usize,
    refused_daemon_join: Vec<(usize, TrajectoryRefusal)>,
    refused_executed: Vec<(usize, TrajectoryRefusal)>,
}

impl Chain {
    fn new() -> Self {
        Self {
            limits: TrajectoryLimits::default(),
            start_ns: 0,
            stream: Vec::new(),
            grip: Vec::new(),
            last: zeroed(),
            last_join: JoinState::default(),
            started: false,
        }
    }

    /// A fresh start at rest at `q` (nothing executing).
    fn restart(&mut self) {
        self.started = false;
    }

    /// Validates `t` both ways and makes it the executing trajectory.
    fn push(&mut self, case: usize, t: &SetpointTrajectory, rest_q: &[f64; 7], v: &mut Verdicts) {
        v.emitted += 1;
        let (daemon, executed) = if self.started {
            let daemon = JoinState::continuing(
                &self.last,
                &self.last_join,
                t.activation_ns,
                self.limits.blend_samples,
            );
            let k = ((t.activation_ns - self.start_ns) / MS) as usize;
            let hold = *self.stream.last().unwrap();
            self.stream.resize(self.stream.len().max(k + 1), hold);
            let hold = *self.grip.last().unwrap();
            self.grip.resize(self.grip.len().max(k + 1), hold);
            let executed = JoinState {
                q_rad: [
                    self.stream[k.saturating_sub(2)],
                    self.stream[k.saturating_sub(1)],
                    self.stream[k],
                ],
                gripper: Some([
                    self.grip[k.saturating_sub(2)],
                    self.grip[k.saturating_sub(1)],
                    self.grip[k],
                ]),
                // The smoother plans from its own commanded state: nothing to blend.
                blend: Default::default(),
            };
            self.stream.truncate(k);
            self.grip.truncate(k);
            (daemon, executed)
        } else {
            self.start_ns = t.activation_ns;
            self.stream.clear();
            self.grip.clear();
            (JoinState::at_rest(*rest_q), JoinState::at_rest(*rest_q))
        };
        if let Err(r) = validate_trajectory(t, &daemon, &self.limits) {
            v.refused_daemon_join.push((case, r));
        }
        if let Err(r) = validate_trajectory(t, &executed, &self.limits) {
            v.refused_executed.push((case, r));
        }
        for k in 0..t.n_samples as usize {
            self.stream.push(std::array::from_fn(|j| t.position(k)[j]));
            self.grip.push(t.position(k)[7]);
        }
        *self.last = *t;
        self.last_join = daemon;
        self.started = true;
    }
}

fn targets_from(q0: &[f64; 7], delta: &[f64; 7], n: usize) -> JointTargets {
    let mut jt = JointTargets {
        n_targets: n,
        ..Default::default()
    };
    for k in 0..n {
        jt.q_rad[k] = std::array::from_fn(|j| q0[j] + delta[j] * ((k + 1) as f64 / n as f64));
        jt.gripper[k] = 0.5;
    }
    jt
}

#[test]
fn a_stop_right_after_a_switch_onto_a_moving_trajectory_passes_the_validator() {
    // Move from rest; 150 ms in, switch to another move (B starts moving); 1 ms after B's
    // activation, stop (the daemon's hold for a batch it cannot use).
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let mut chain = Chain::new();
    let mut v = Verdicts::default();
    let mut t: Box<SetpointTrajectory> = zeroed();
    let start = CommandedState::at_rest(HOME, 0.5);
    let delta = [0.3, 0.25, -0.3, 0.3, 0.3, 0.3, -0.3];
    gen.generate(&start, &targets_from(&HOME, &delta, 6), T0, &mut t)
        .unwrap();
    chain.push(0, &t, &HOME, &mut v);
    let act_b = gen.aligned_activation(T0 + 150 * MS);
    let s = gen.commanded_state_at(act_b).unwrap();
    assert!(
        s.dq_rad_s.iter().any(|v| v.abs() > 0.1),
        "B joins a moving arm"
    );
    let back: [f64; 7] = std::array::from_fn(|j| -delta[j]);
    gen.generate(&s, &targets_from(&s.q_rad, &back, 4), act_b, &mut t)
        .unwrap();
    chain.push(1, &t, &HOME, &mut v);
    // A stop replacing B while still pending (same instant: the daemon answers a bad batch at
    // once), then a stop 1 ms after that one's activation. The histories of both reach back
    // before the trajectory they switch from, which itself started moving.
    let mut prev = t.clone();
    let mut act_c = act_b;
    for (case, after_ms) in [(2, 0), (3, 1)] {
        act_c = gen.aligned_activation(act_c + after_ms * MS);
        assert_eq!(act_c, prev.activation_ns + after_ms * MS);
        let s = gen.commanded_state_at(act_c).unwrap();
        let report = gen
            .generate(&s, &JointTargets::default(), act_c, &mut t)
            .unwrap();
        assert_eq!(report.targets_used, 0, "a stop");
        chain.push(case, &t, &HOME, &mut v);
        // The history the daemon used to assume (the previous trajectory at rest before its
        // activation) is not what the loop commanded: against it this stop would be refused.
        let assumed =
            validate_trajectory(&t, &JoinState::from_trajectory(&prev, act_c), &chain.limits);
        if after_ms == 1 {
            assert!(assumed.is_err());
        }
        prev = t.clone();
    }
    assert!(v.refused_daemon_join.is_empty(), "{v:?}");
    assert!(v.refused_executed.is_empty(), "{v:?}");
    // An activation asked for before a pending trajectory's is its activation: a replacement
    // starts where the pending one would have.
    assert_eq!(gen.aligned_activation(act_c - 5 * MS), act_c);
}

fn cases() -> usize {
    std::env::var("WEAVER_SMOOTHER_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3000)
}

/// When the next decision comes: mostly mid-motion, often within 0–3 ms of the last activation
/// (a fallback answered at once), sometimes after the end.
fn next_earliest(rng: &mut Rng, t: &SetpointTrajectory) -> u64 {
    let spread = match rng.next_u64() % 3 {
        0 => 3,
        _ => t.n_samples as u64 + 50,
    };
    t.activation_ns + (rng.next_u64() % spread) * MS + rng.next_u64() % MS
}

#[test]
fn chained_and_switching_decisions_from_random_mid_motion_states_all_pass_the_validator() {
    let n_cases = cases();
    let mut planner =
        SetpointPlanner::new(CommandConfig::default(), SmoothingConfig::default()).unwrap();
    let lim = *planner.generator().planned_limits();
    let mut batch: Box<CandidateBatch> = zeroed();
    batch.header = MessageHeader::new(MessageKind::CandidateBatch, 1, 0);
    batch.n_candidates = 1;
    batch.n_steps = 15;
    let adapted = AdapterOutput::default();
    let mut t: Box<SetpointTrajectory> = zeroed();
    let mut rng = Rng(0x5EED_0912);
    // Gripper commands from their own stream, so the joint cases stay those of the fixed seed:
    // ramps still moving at a switch exercise the gripper's join.
    let mut grip_rng = Rng(0x6219);
    let mut chain = Chain::new();
    let mut v = Verdicts::default();
    let (mut stops, mut errors) = (0, 0);
    let mut earliest = T0;
    for case in 0..n_cases {
        if case % 50 == 0 {
            planner.reset();
            chain.restart();
        }
        // Only used after a reset (the planner starts from the measured state at rest).
        let q: [f64; 7] = std::array::from_fn(|j| rng.uniform(lim.q_min_rad[j], lim.q_max_rad[j]));
        let measured = RawState {
            q_rad: q,
            gripper: 0.5,
        };
        let result = if rng.next_u64().is_multiple_of(4) {
            stops += 1;
            planner.hold(earliest, &measured, &mut t)
        } else {
            // Smooth, random and sign-flipping commands (saturating ones reach the limits).
            let style = rng.next_u64() % 3;
            let base: [f64; 7] = std::array::from_fn(|_| rng.uniform(-1.0, 1.0));
            let grip = grip_rng.uniform(0.0, 1.0) as f32;
            for k in 0..15 {
                for j in 0..7 {
                    let x = match style {
                        0 => base[j],
                        1 => rng.uniform(-1.0, 1.0),
                        _ if k % 2 == 0 => base[j],
                        _ => -base[j],
                    };
                    batch.chunks[CandidateBatch::index(0, k, j)] = x as f32;
                }
                batch.chunks[CandidateBatch::index(0, k, 7)] = grip;
            }
            let view = ChunkView::from_batch(&batch).unwrap();
            planner.plan(&view, &adapted, 0, earliest, &measured, &mut t)
        };
        if let Err(e) = result {
            // Nothing emitted: the plugin keeps executing (and ends at rest).
            errors += 1;
            println!("case {case}: {e}");
            continue;
        }
        chain.push(case, &t, &q, &mut v);
        earliest = next_earliest(&mut rng, &t);
    }
    println!(
        "planner: {} trajectories ({stops} stops), {errors} errors, refused: {} against the \
         daemon's join, {} against the executed stream",
        v.emitted,
        v.refused_daemon_join.len(),
        v.refused_executed.len()
    );
    assert!(
        v.refused_daemon_join.is_empty(),
        "{:?}",
        &v.refused_daemon_join[..]
    );
    assert!(
        v.refused_executed.is_empty(),
        "{:?}",
        &v.refused_executed[..]
    );
    assert_eq!(errors, 0);
    assert!(v.emitted > n_cases * 9 / 10);
}

#[test]
fn raw_targets_beyond_the_position_limits_still_give_valid_trajectories() {
    // The generator's own API with random walks of ±0.4 rad per chunk (drifting to and past the
    // joint limits), switching mid-motion: what the guard used to clamp (a brake through a limit:
    // finite-difference acceleration 48.6 rad/s² against 12.5) must not be emitted.
    let n_cases = cases() / 3;
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let mut t: Box<SetpointTrajectory> = zeroed();
    let mut rng = Rng(12);
    let mut chain = Chain::new();
    let mut v = Verdicts::default();
    let (mut errors, mut retried) = (0, 0);
    let mut s = CommandedState::at_rest(HOME, 0.5);
    let mut act = T0;
    for case in 0..n_cases {
        let delta: [f64; 7] = std::array::from_fn(|_| rng.uniform(-0.4, 0.4));
        match gen.generate(&s, &targets_from(&s.q_rad, &delta, 4), act, &mut t) {
            Ok(report) => {
                retried += (report.validator_retries > 0) as usize;
                chain.push(case, &t, &HOME, &mut v);
            }
            Err(e) => {
                assert!(matches!(e, SmoothingError::Refused { .. }), "{e}");
                assert_eq!(t.n_samples, 0, "nothing emitted");
                errors += 1;
            }
        }
        act = gen.aligned_activation(next_earliest(&mut rng, &t).max(act));
        s = gen.commanded_state_at(act).unwrap_or(s);
    }
    println!(
        "raw targets: {} trajectories ({retried} re-planned after a refusal), {errors} errors, \
         refused: {} / {}",
        v.emitted,
        v.refused_daemon_join.len(),
        v.refused_executed.len()
    );
    assert!(
        v.refused_daemon_join.is_empty(),
        "{:?}",
        &v.refused_daemon_join[..]
    );
    assert!(
        v.refused_executed.is_empty(),
        "{:?}",
        &v.refused_executed[..]
    );
    assert!(v.emitted > n_cases * 9 / 10);
}

#[test]
fn planned_limits_outside_the_validator_are_a_config_error() {
    let mut config = SmoothingConfig::default();
    config.validator.joints.dddq_max_rad_s3[1] = 100.0; // below the planned 187.5
    assert_eq!(
        SetpointGenerator::new(config).err(),
        Some(SmoothingError::InvalidConfig { field: "validator" })
    );
    let config = SmoothingConfig {
        period_ns: 2_000_000, // the validator accepts 1 ms only
        ..SmoothingConfig::default()
    };
    assert_eq!(
        SetpointGenerator::new(config).err(),
        Some(SmoothingError::InvalidConfig { field: "period_ns" })
    );
}
