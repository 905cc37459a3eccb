//! Smoothing: 15 Hz joint-position targets → a dense, jerk-limited setpoint stream (default 1 kHz)
//! within the Franka Panda limits, written into a preallocated [`SetpointTrajectory`].
//!
//! Each target is one rsruckig position-interface segment (state-to-state, `Ruckig<7, _>`) whose
//! minimum duration is its slot on the 15 Hz grid, so a feasible target is reached exactly on time;
//! an infeasible one is reached late (a segment is always followed to its end: its samples are
//! checked against the position limits when it is planned, a state cut out of it is not). The
//! lateness is not carried: the next segment's minimum duration is what is left to its own slot,
//! so the chunk is back on the grid at the first target reachable in that time. A plan that fails
//! or leaves the limits is retried at rest, then unsynchronised, then replaced by a
//! velocity-interface brake. Intermediate targets carry a finite-difference velocity, bounded by
//! the stopping distance to the position limits; the last target is reached at rest, because
//! Franka asks for `dq = ddq = 0` at the end of a motion and the plugin holds the last sample.
//!
//! Continuity: a trajectory starts from [`CommandedState`] — the previous trajectory's commanded
//! position, velocity and acceleration at the new activation stamp
//! ([`SetpointGenerator::commanded_state_at`] gives it exactly on the previous sample grid). Sample
//! 0 *is* that state, so switching is continuous in p, v and a.
//!
//! Safety: samples are never taken past a segment's duration (no extrapolation, the rsruckig
//! velocity-interface trap of `mcap-ruckig.md` §4.6), every sample goes through [`guard`], and a
//! trajectory that would not come to rest within [`SmoothingConfig::max_samples`] drops trailing
//! targets until it does.
//!
//! Every emitted trajectory passes [`validate_trajectory`] — the plugin's check — against the
//! motion it joins. Margins: the planned limits (velocity 0.9, acceleration 0.4, jerk 0.05 × the
//! Panda table by default, positions 0.05 rad inside) must lie inside the validator's
//! (checked in [`SetpointGenerator::new`]), and the sampled positions lie on one C² Ruckig curve,
//! whose first/second/third finite differences on the sample grid are averages of its
//! velocity/acceleration/jerk, so they cannot exceed the planned limits. What breaks that curve —
//! a position clamped by the guard (a brake through a limit), a history the start state does not
//! continue — is caught by validating the sampled result: an attempt the validator refuses is
//! re-planned with fewer targets (at most `n_targets + 1` attempts, down to a plain stop), and
//! when not even the stop passes, [`SmoothingError::Refused`] is returned and nothing is emitted.
//! Targets are clamped into the planned position range first (the command model already keeps
//! them there; raw callers may not).

mod continuity;
pub mod gripper;
pub mod guard;
pub mod observer;
mod plan;
pub mod stopping;
pub mod types;

use rsruckig::prelude::*;
use shm_types::limits::{ARM_JOINTS, MAX_SETPOINT_SAMPLES, SETPOINT_CHANNELS};
use shm_types::SetpointTrajectory;

use crate::command::JointTargets;
use gripper::GripperRateLimiter;
pub use guard::{GuardReport, LimitKind, LimitViolation};
pub use types::{CommandedState, SmoothingConfig, SmoothingError, SmoothingReport};
use weaver_limits::limits::JointLimits;
use weaver_limits::safety::{validate_trajectory, JoinState, TrajectoryLimits, TrajectoryRefusal};

type Otg = Ruckig<ARM_JOINTS, ThrowErrorHandler>;
type Vec7 = DataArrayOrVec<f64, ARM_JOINTS>;

/// Internal: one attempt ran out of samples.
struct TooLong;

/// The generator with its Ruckig instance and every buffer preallocated.
pub struct SetpointGenerator {
    config: SmoothingConfig,
    planned: JointLimits,
    guarded: JointLimits,
    /// `guarded` widened per joint to include the current start, never beyond the validator's
    /// range: what the guard enforces on the trajectory being generated (see [`Self::generate`]).
    guarding: JointLimits,
    otg: Otg,
    input: InputParameter<ARM_JOINTS>,
    traj: Trajectory<ARM_JOINTS>,
    p: Vec7,
    v: Vec7,
    a: Vec7,
    j: Vec7,
    /// The last trajectory written, for exact continuity: positions/velocities as emitted and the
    /// accelerations `[MAX_SETPOINT_SAMPLES][7]` the wire does not carry. Allocated once at
    /// construction: a reset (new trial, plugin refusal) only marks it absent, so the next
    /// trajectory after a reset allocates nothing either.
    last_store: Box<SetpointTrajectory>,
    /// `last_store` holds the last trajectory (false before the first and after a reset).
    has_last: bool,
    /// What `last` joined (its validation history): the history of a switch within two samples
    /// of `last`'s activation reaches back into it.
    last_join: JoinState,
    last_acc: Vec<f64>,
    /// The trajectory written before `last` ([`Self::rewind`]).
    prev: continuity::Previous,
    acc: Vec<f64>,
    /// The caller's targets clamped into the planned position range.
    clamped: JointTargets,
    /// See [`Self::observe_plans`].
    observer: Option<observer::PlanObserver>,
}

impl SetpointGenerator {
    /// Checks the configuration and allocates everything once.
    pub fn new(config: SmoothingConfig) -> Result<Self, SmoothingError> {
        let planned = config
            .limits
            .planned()
            .ok_or(SmoothingError::InvalidConfig { field: "limits" })?;
        let guarded = config
            .limits
            .guarded()
            .ok_or(SmoothingError::InvalidConfig { field: "limits" })?;
        if config.period_ns == 0 {
            return Err(SmoothingError::InvalidConfig { field: "period_ns" });
        }
        if config.control_step_ns < config.period_ns {
            return Err(SmoothingError::InvalidConfig {
                field: "control_step_ns",
            });
        }
        if !(config.gripper_max_rate_per_s.is_finite() && config.gripper_max_rate_per_s > 0.0) {
            return Err(SmoothingError::InvalidConfig {
                field: "gripper_max_rate_per_s",
            });
        }
        if !(2..=MAX_SETPOINT_SAMPLES).contains(&config.max_samples) {
            return Err(SmoothingError::InvalidConfig {
                field: "max_samples",
            });
        }
        let v = &config.validator;
        if !(v.period_min_ns..=v.period_max_ns).contains(&config.period_ns) {
            return Err(SmoothingError::InvalidConfig { field: "period_ns" });
        }
        if !planned_inside_validator(&guarded, v) {
            return Err(SmoothingError::InvalidConfig { field: "validator" });
        }
        let dt = config.period_ns as f64 * 1e-9;
        let mut input = InputParameter::new(None);
        input.max_velocity = Vec7::Stack(planned.dq_max_rad_s);
        input.max_acceleration = Vec7::Stack(planned.ddq_max_rad_s2);
        input.max_jerk = Vec7::Stack(planned.dddq_max_rad_s3);
        let mut traj = Trajectory::new(None);
        // Sized for a waypoint-free trajectory up front, so `calculate` never grows it.
        traj.reserve_sections(1);
        Ok(Self {
            config,
            planned,
            guarded,
            guarding: guarded,
            otg: Otg::new(None, dt),
            input,
            traj,
            p: Vec7::Stack([0.0; ARM_JOINTS]),
            v: Vec7::Stack([0.0; ARM_JOINTS]),
            a: Vec7::Stack([0.0; ARM_JOINTS]),
            j: Vec7::Stack([0.0; ARM_JOINTS]),
            last_store: shm_types::wire::boxed_zeroed(),
            has_last: false,
            last_join: JoinState::default(),
            last_acc: vec![0.0; MAX_SETPOINT_SAMPLES * ARM_JOINTS],
            prev: continuity::Previous::new(),
            acc: vec![0.0; MAX_SETPOINT_SAMPLES * ARM_JOINTS],
            clamped: JointTargets::default(),
            observer: None,
        })
    }

    /// Calls `observer` after every Ruckig plan (position segments and brakes, failed ones
    /// included) with its input and result; `None` stops it. For cross-checks, not the hot path.
    pub fn observe_plans(&mut self, observer: Option<observer::PlanObserver>) {
        self.observer = observer;
    }

    /// The configuration.
    pub fn config(&self) -> &SmoothingConfig {
        &self.config
    }

    /// The limits trajectories are planned with and guarded against (scaled, margin-shrunk).
    pub fn planned_limits(&self) -> &JointLimits {
        &self.planned
    }

    /// The limits every emitted sample is guaranteed to satisfy (see [`guard`]), for a start
    /// inside them. A start between them and the validator's position margin widens the range
    /// of that trajectory to include it, as for planning: the guard never moves a sample further
    /// out than the start, and never clamps the start itself (a jump the validator refuses).
    pub fn guard_limits(&self) -> &JointLimits {
        &self.guarded
    }

    /// First instant `≥ earliest_ns` on the last trajectory's sample grid (so that
    /// [`Self::commanded_state_at`] is exact), never before the last trajectory's activation (a
    /// trajectory replacing a still-pending one starts where that one would have: from its
    /// sample 0, the state it was planned from); `earliest_ns` itself when there is none. Where
    /// that instant is past `u64::MAX` (an `earliest_ns` saturated there: no plugin starts it),
    /// the grid's last instant before it.
    pub fn aligned_activation(&self, earliest_ns: u64) -> u64 {
        match self.last() {
            Some(t) => {
                let period = t.period_ns.max(1);
                let steps = earliest_ns.saturating_sub(t.activation_ns).div_ceil(period);
                let last_steps = (u64::MAX - t.activation_ns) / period;
                t.activation_ns + steps.min(last_steps) * period
            }
            None => earliest_ns,
        }
    }

    /// The last trajectory's commanded state at `t_ns` (the sample at or before it; the final,
    /// at-rest sample after its end; sample 0 before its activation). `None` before the first.
    pub fn commanded_state_at(&self, t_ns: u64) -> Option<CommandedState> {
        let t = self.last()?;
        let n = t.n_samples as usize;
        let k = (t_ns.saturating_sub(t.activation_ns) / t.period_ns).min(n as u64 - 1) as usize;
        let mut s = CommandedState::default();
        s.q_rad.copy_from_slice(&t.position(k)[..ARM_JOINTS]);
        s.dq_rad_s.copy_from_slice(&t.velocity(k)[..ARM_JOINTS]);
        s.ddq_rad_s2
            .copy_from_slice(&self.last_acc[k * ARM_JOINTS..(k + 1) * ARM_JOINTS]);
        s.gripper = t.position(k)[ARM_JOINTS];
        Some(s)
    }

    /// The last trajectory written, if any since construction or the last reset.
    fn last(&self) -> Option<&SetpointTrajectory> {
        self.has_last.then_some(&*self.last_store)
    }

    /// Forgets the last trajectory and the one before it (e.g. after the robot was moved by hand).
    pub fn reset(&mut self) {
        self.last_store.n_samples = 0;
        self.has_last = false;
        self.prev.forget();
    }

    /// The daemon's entry point: from `start` (the commanded state at `activation_ns`) through
    /// `targets`, written into `out`, which passes [`validate_trajectory`] against
    /// [`Self::join_for`]`(start, activation_ns)`. Allocation-free (the continuity copy is
    /// allocated with the generator); an error leaves `out` with `n_samples = 0`.
    pub fn generate(
        &mut self,
        start: &CommandedState,
        targets: &JointTargets,
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    ) -> Result<SmoothingReport, SmoothingError> {
        self.check_input(start, targets)?;
        let join = self.join_for(start, activation_ns);
        let n = targets.n_targets;
        self.clamp_targets(targets);
        let targets = self.clamped;
        self.guard_for(start);
        let mut refused: Option<TrajectoryRefusal> = None;
        let mut retries = 0;
        for used in (0..=n).rev() {
            let Ok(mut report) = self.attempt(start, &targets, used, out) else {
                continue;
            };
            out.activation_ns = activation_ns;
            out.period_ns = self.config.period_ns;
            out._pad0 = 0;
            if let Err(r) = validate_trajectory(out, &join, &self.config.validator) {
                // Sampled result outside the plugin's limits (a clamped brake, a start that does
                // not continue its history): fewer targets, down to a plain stop.
                refused = Some(r);
                retries += 1;
                continue;
            }
            report.targets_dropped = n - used;
            report.validator_retries = retries;
            self.remember(out, join);
            return Ok(report);
        }
        out.n_samples = 0;
        Err(match refused {
            Some(r) => SmoothingError::Refused {
                reason: r.reason,
                sample: r.sample,
                joint: r.joint,
            },
            None => SmoothingError::NoFeasibleTrajectory {
                max_samples: self.config.max_samples,
            },
        })
    }

    /// The motion a trajectory from `start` at `activation_ns` joins: the last trajectory's
    /// commanded history ([`JoinState::continuing`]) when `start` is exactly its commanded state
    /// there on its grid (what [`Self::commanded_state_at`] gives); otherwise `start` extended
    /// backwards without jerk (`q − k·dt·v + (k·dt)²·a/2`, at rest when `v = a = 0`), the
    /// history a state of a smooth motion has to first order.
    pub fn join_for(&self, start: &CommandedState, activation_ns: u64) -> JoinState {
        if let Some(last) = self.last() {
            let on_grid = activation_ns >= last.activation_ns
                && (activation_ns - last.activation_ns).is_multiple_of(last.period_ns);
            if on_grid && self.commanded_state_at(activation_ns).as_ref() == Some(start) {
                return JoinState::continuing(last, &self.last_join, activation_ns, 0);
            }
        }
        let dt = self.config.period_ns as f64 * 1e-9;
        JoinState {
            q_rad: std::array::from_fn(|i| {
                let back = (2 - i) as f64 * dt;
                std::array::from_fn(|j| {
                    let (q, v, a) = (start.q_rad[j], start.dq_rad_s[j], start.ddq_rad_s2[j]);
                    if v == 0.0 && a == 0.0 {
                        q
                    } else {
                        q - back * v + 0.5 * back * back * a
                    }
                })
            }),
            // Its sample 0 is `start.gripper` (clamped into [0, 1]); what was commanded before is
            // not known here.
            gripper: None,
            // Sample 0 is `start` itself: no offset, and no blend of the plugin's to continue.
            blend: Default::default(),
        }
    }

    /// Sets `self.guarding` for a trajectory from `start`: the guard range widened to include the
    /// start (as [`Self::plan_position`] widens the planned range), but never beyond what the
    /// validator accepts, so that a start inside the guard band (the plugin's 0.03 rad margin is
    /// narrower than the guard's 0.04) is sample 0 as it is and moves back inside.
    fn guard_for(&mut self, start: &CommandedState) {
        let v = &self.config.validator;
        let mut g = self.guarded;
        for j in 0..ARM_JOINTS {
            let lo = v.joints.q_min_rad[j] + v.position_margin_rad;
            let hi = v.joints.q_max_rad[j] - v.position_margin_rad;
            // `max(lo)`/`min(hi)` after the widening: `planned_inside_validator` keeps
            // `guarded` itself inside `[lo, hi]`.
            g.q_min_rad[j] = g.q_min_rad[j].min(start.q_rad[j]).max(lo);
            g.q_max_rad[j] = g.q_max_rad[j].max(start.q_rad[j]).min(hi);
        }
        self.guarding = g;
    }

    /// Copies `targets` into `self.clamped` with positions inside the planned range.
    fn clamp_targets(&mut self, targets: &JointTargets) {
        let lim = &self.planned;
        self.clamped.n_targets = targets.n_targets;
        for k in 0..targets.n_targets {
            for j in 0..ARM_JOINTS {
                self.clamped.q_rad[k][j] =
                    targets.q_rad[k][j].clamp(lim.q_min_rad[j], lim.q_max_rad[j]);
            }
            self.clamped.gripper[k] = targets.gripper[k];
        }
    }

    fn check_input(
        &self,
        start: &CommandedState,
        targets: &JointTargets,
    ) -> Result<(), SmoothingError> {
        let fields: [(&'static str, &[f64]); 4] = [
            ("start.q_rad", &start.q_rad),
            ("start.dq_rad_s", &start.dq_rad_s),
            ("start.ddq_rad_s2", &start.ddq_rad_s2),
            ("start.gripper", std::slice::from_ref(&start.gripper)),
        ];
        for (field, values) in fields {
            if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                return Err(SmoothingError::NonFiniteInput { field, index });
            }
        }
        let capacity = targets.q_rad.len();
        if targets.n_targets > capacity {
            return Err(SmoothingError::TooManyTargets {
                n_targets: targets.n_targets,
                capacity,
            });
        }
        for k in 0..targets.n_targets {
            if let Some(j) = targets.q_rad[k].iter().position(|v| !v.is_finite()) {
                return Err(SmoothingError::NonFiniteInput {
                    field: "targets.q_rad",
                    index: k * 7 + j,
                });
            }
            if !targets.gripper[k].is_finite() {
                return Err(SmoothingError::NonFiniteInput {
                    field: "targets.gripper",
                    index: k,
                });
            }
        }
        Ok(())
    }

    fn remember(&mut self, out: &SetpointTrajectory, join: JoinState) {
        self.keep_last_as_previous();
        self.last_join = join;
        let n = out.n_samples as usize;
        let last = &mut *self.last_store;
        last.activation_ns = out.activation_ns;
        last.period_ns = out.period_ns;
        last.n_samples = out.n_samples;
        last.positions[..n * SETPOINT_CHANNELS]
            .copy_from_slice(&out.positions[..n * SETPOINT_CHANNELS]);
        last.velocities[..n * SETPOINT_CHANNELS]
            .copy_from_slice(&out.velocities[..n * SETPOINT_CHANNELS]);
        self.has_last = true;
        self.last_acc[..n * ARM_JOINTS].copy_from_slice(&self.acc[..n * ARM_JOINTS]);
    }

    /// Gripper target at sample `s`: command k is issued at slot k and held after the last one.
    fn gripper_target(&self, s: usize, targets: &JointTargets, used: usize, initial: f64) -> f64 {
        (0..used)
            .rev()
            .find(|&k| s >= self.slot_sample(k))
            .map_or(initial, |k| targets.gripper[k])
    }

    /// Fills the gripper channel of samples `0..n_joint`, and extends the trajectory (joints held
    /// at rest) while the gripper still moves, up to `max_samples`. Returns the sample count and
    /// whether the gripper reached its last target.
    ///
    /// The trajectory ends with the gripper at rest, as the joints: the plugin holds the last
    /// sample, so a gripper still moving there would be stopped dead mid-stroke by the hold (and
    /// the validator refuses it, [`weaver_limits::safety::RefusalReason::EndsMoving`]). A ramp
    /// that completes gets one at-rest sample after it when it ends on or after the joints' last
    /// sample. One that does not fit moves at its rate up to the sample before the last that
    /// `max_samples` allows and is held there: the channel is first order (rate-limited, no
    /// acceleration limit), so it stops within one sample as at every target it reaches, never
    /// faster than its rate.
    fn fill_gripper(
        &mut self,
        start: &CommandedState,
        targets: &JointTargets,
        used: usize,
        n_joint: usize,
        out: &mut SetpointTrajectory,
    ) -> (usize, bool) {
        let dt = self.config.period_ns as f64 * 1e-9;
        let cap = self.config.max_samples;
        let mut g = GripperRateLimiter::new(start.gripper, self.config.gripper_max_rate_per_s, dt);
        let initial = g.value;
        let hold_target = if used == 0 {
            initial
        } else {
            targets.gripper[used - 1]
        };
        let mut n = n_joint;
        // Rate over the sample written last [1/s].
        let mut rate = 0.0;
        for s in 0..cap {
            // Done once the joints are written and the gripper, at its last target, did not move
            // into the last sample written: that sample is at rest in every channel.
            if s >= n_joint && g.settled(hold_target) && rate == 0.0 {
                break;
            }
            let value;
            (value, rate) = if s == 0 || s + 1 == cap {
                // Sample 0 is the start state; the last sample the capacity allows holds.
                (g.value, 0.0)
            } else {
                g.step(self.gripper_target(s, targets, used, initial), dt)
            };
            if s >= n_joint {
                // Joints hold their final, at-rest sample while the gripper finishes.
                let last = (n_joint - 1) * SETPOINT_CHANNELS;
                out.positions
                    .copy_within(last..last + ARM_JOINTS, s * SETPOINT_CHANNELS);
                out.velocities[s * SETPOINT_CHANNELS..s * SETPOINT_CHANNELS + ARM_JOINTS].fill(0.0);
                self.acc[s * ARM_JOINTS..(s + 1) * ARM_JOINTS].fill(0.0);
                n = s + 1;
            }
            out.positions[s * SETPOINT_CHANNELS + ARM_JOINTS] = value;
            out.velocities[s * SETPOINT_CHANNELS + ARM_JOINTS] = rate;
        }
        (n, g.settled(hold_target))
    }
}

fn arr(v: &Vec7) -> [f64; ARM_JOINTS] {
    let mut out = [0.0; ARM_JOINTS];
    out.copy_from_slice(v);
    out
}

/// Whether every trajectory inside `guarded` (the positions the guard enforces, the planned
/// velocity, acceleration and jerk) is inside what `v` accepts (its limits less its execution
/// margin): what makes the sampled Ruckig curve pass the validator by construction (see the
/// module docs). Planned beyond, every fast enough trajectory would be refused by our own check.
fn planned_inside_validator(guarded: &JointLimits, v: &TrajectoryLimits) -> bool {
    let hard = &v.joints;
    let s = v.derivative_scale();
    (0..ARM_JOINTS).all(|j| {
        guarded.q_min_rad[j] >= hard.q_min_rad[j] + v.position_margin_rad
            && guarded.q_max_rad[j] <= hard.q_max_rad[j] - v.position_margin_rad
            && guarded.dq_max_rad_s[j] <= hard.dq_max_rad_s[j] * s
            && guarded.ddq_max_rad_s2[j] <= hard.ddq_max_rad_s2[j] * s
            && guarded.dddq_max_rad_s3[j] <= hard.dddq_max_rad_s3[j] * s
    })
}
