//! The daemon's own check of every trajectory it publishes, with the plugin's validator
//! ([`weaver_limits::safety::validate_trajectory`]), and the rule for what the next trajectory joins:
//! what the plugin executes or holds, as far as the robot state tells.
//!
//! * The plugin holds exactly the last sample of a finished trajectory (status `HoldingEnd`), so
//!   a trajectory of ours that ran out is still joined: the next one chains onto it. Planning
//!   from the measured joints instead was refused `NotAtJoinState` forever whenever the arm's
//!   steady-state tracking error exceeded the plugin's 2 mrad join offset (a payload, contact).
//! * It refused our last trajectory: the next one continues the one published before it when the
//!   plugin executes, holds or will activate that one, and starts at rest from the measured state
//!   only otherwise.
//! * It holds a measured position latched without a trajectory (`NoTrajectory`: a loop restart,
//!   or a lockstep simulator that holds where its arm stopped) once ours should be active: the
//!   next one starts from the robot state at rest.
//!
//! "The robot state at rest" ([`start_state`]) is what the plugin commands, `RobotState.commanded_q`
//! and `commanded_gripper`, never the measured joints while it commands something: the plugin
//! joins its command, and after a loop restart it latches the measured position as its hold, so
//! with a steady tracking error above its 2 mrad join offset (a payload, a contact) every plan
//! from the measured joints was refused `NotAtJoinState`, for good. Only a plugin with nothing
//! to command (`NoState`) gives the measured joints.
//!
//! A refusal counts only when `RobotState.refusals` grew since the previous state: the plugin
//! keeps showing its last refusal, also one of a decision of an earlier daemon session with the
//! same number.

use shm_types::limits::{ARM_JOINTS, STATE_DIM};
use shm_types::wire::WireMessage;
use shm_types::{PlanDecision, RobotState, SetpointTrajectory};
use weaver_limits::safety::{
    executed_len, joins_on_grid, validate_trajectory, JoinState, RefusalReason, StartBlend,
    TrajectoryLimits, TrajectoryRefusal,
};

/// Refusals the plugin counted since `seen` (`RobotState.refusals` of the previous state; `None`
/// before the first, which counts none). A plugin that opened again counts from zero.
pub(super) fn new_refusals(seen: Option<u64>, refusals: u64) -> u64 {
    seen.map_or(0, |n| {
        if refusals >= n {
            refusals - n
        } else {
            refusals
        }
    })
}

/// `RobotState.plugin_status` codes the rule reads (`adapters::PluginStatus`, the
/// `WEAVER_PLUGIN_*` codes of weaver_plugin.h; the daemon does not link the plugin).
pub mod plugin_status {
    /// Holding a position latched from a report: no trajectory defines the hold.
    pub const NO_TRAJECTORY: u32 = 0;
    /// Holding the last sample of the trajectory that ran out.
    pub const HOLDING_END: u32 = 2;
    /// As `HOLDING_END`, no decision for the stale timeout.
    pub const HOLDING_STALE: u32 = 3;
    /// Nothing reported since a reset: nothing is held (`commanded_q` is NaN).
    pub const NO_STATE: u32 = shm_types::limits::PLUGIN_STATUS_NO_STATE;
}

/// What the next trajectory must continue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JoinBase {
    /// The last published trajectory (the plugin executes, holds or will activate it).
    LastPublished,
    /// The robot state at rest ([`start_state`]: what the plugin commands): nothing published
    /// yet, or the plugin executes nothing of ours.
    Measured,
}

/// Whether a robot state changes what the next trajectory joins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Replan {
    /// Keep chaining onto the last published trajectory.
    Chain,
    /// The plugin refused our last trajectory and executes, holds or will activate the one
    /// published before it: that one is the last published again, and the executor must continue
    /// it ([`ChunkExecutor::rewind`]); if it cannot, [`SelfCheck::to_measured`].
    ///
    /// [`ChunkExecutor::rewind`]: weaver_decision::executor::ChunkExecutor::rewind
    OntoPrevious,
    /// The plugin is not executing our last trajectory: forget it, start from the robot state at
    /// rest ([`start_state`]).
    FromMeasured,
}

/// A published trajectory and what it was validated against (preallocated; a whole decision only
/// because that is the preallocatable wire message that contains one).
struct Published {
    decision: Box<PlanDecision>,
    /// The history of a trajectory activated within two samples of this one's activation (or
    /// replacing it while pending) reaches back into it.
    join: JoinState,
    /// `header.seq` of its decision; 0 = none.
    seq: u64,
    /// The plugin refused it, or re-planning from the measured state left it: never continued.
    not_executed: bool,
}

impl Published {
    fn none() -> Self {
        Self {
            decision: PlanDecision::boxed_zeroed(),
            join: JoinState::default(),
            seq: 0,
            not_executed: false,
        }
    }

    fn trajectory(&self) -> &SetpointTrajectory {
        &self.decision.trajectory
    }
}

/// The robot state as the planner's raw start state `[q (7) rad, gripper]`: what the plugin
/// commands, which a new trajectory must continue: the commanded joints (the measured ones only
/// while the plugin has nothing to command; they differ by the arm's tracking error, which may
/// exceed the plugin's join offset for good) and the commanded gripper (a grasped object keeps
/// the measured gripper short of its command; starting there would open the grasp, and the
/// plugin refuses the step).
pub fn start_state(r: &RobotState) -> [f32; STATE_DIM] {
    let mut s = [0.0f32; STATE_DIM];
    for (k, q) in start_joints(r).iter().enumerate() {
        s[k] = *q as f32;
    }
    s[ARM_JOINTS] = r.commanded_gripper as f32;
    s
}

/// The joints of [`start_state`] `[7]` [rad], in f64 (what the self-check joins at rest).
fn start_joints(r: &RobotState) -> &[f64; ARM_JOINTS] {
    r.commanded_joints().unwrap_or(&r.q)
}

/// Preallocated state of the self-check (no allocation after construction).
pub struct SelfCheck {
    limits: TrajectoryLimits,
    /// The last published trajectory, and the one published before it.
    last: Published,
    prev: Published,
    base: JoinBase,
    /// The latest robot state at rest ([`start_state`]), joints in f64 and as the raw state.
    rest_q: Option<[f64; ARM_JOINTS]>,
    rest: Option<[f32; STATE_DIM]>,
    /// `RobotState.refusals` of the previous state (`None` before the first).
    refusals_seen: Option<u64>,
    /// The latest decision a robot state showed the plugin executing.
    seen_active: u64,
    /// The decision whose trajectory the latest robot state shows the plugin on (executing, or
    /// holding its end); 0 when none is shown.
    plugin_on: u64,
    /// The decision last continued without a robot state showing the plugin on it (inferred): a
    /// refusal of one chained onto it is not inferred again.
    inferred_seq: u64,
}

impl SelfCheck {
    pub fn new(limits: TrajectoryLimits) -> Self {
        Self {
            limits,
            last: Published::none(),
            prev: Published::none(),
            base: JoinBase::Measured,
            rest_q: None,
            rest: None,
            refusals_seen: None,
            seen_active: 0,
            plugin_on: 0,
            inferred_seq: 0,
        }
    }

    /// What the next trajectory joins.
    pub fn base(&self) -> JoinBase {
        self.base
    }

    /// The last published trajectory (after [`Replan::OntoPrevious`]: the one it continues).
    pub fn last_trajectory(&self) -> &SetpointTrajectory {
        self.last.trajectory()
    }

    /// The activation of the last published trajectory while the next one chains onto it and it
    /// is not due yet at `now_ns` (the plugin still holds it pending).
    pub fn pending_activation(&self, now_ns: u64) -> Option<u64> {
        let t_a = self.last.trajectory().activation_ns;
        (self.base == JoinBase::LastPublished && self.last.seq != 0 && now_ns < t_a).then_some(t_a)
    }

    /// The latest robot state at rest as a raw state ([`start_state`]), if any robot state
    /// arrived: what a trajectory that joins [`JoinBase::Measured`] starts from.
    pub fn rest_state(&self) -> Option<[f32; STATE_DIM]> {
        self.rest
    }

    /// Records the latest (validated) robot state and applies the rule of the module doc.
    pub fn on_robot_state(&mut self, r: &RobotState) -> Replan {
        self.rest_q = Some(*start_joints(r));
        self.rest = Some(start_state(r));
        let new_refusals = new_refusals(self.refusals_seen, r.refusals);
        self.refusals_seen = Some(r.refusals);
        if r.active_decision_seq != 0 {
            self.seen_active = r.active_decision_seq;
        }
        let holding_end = matches!(
            r.plugin_status,
            plugin_status::HOLDING_END | plugin_status::HOLDING_STALE
        );
        self.plugin_on = match r.active_decision_seq {
            0 if holding_end => self.seen_active,
            seq => seq,
        };
        if self.base == JoinBase::Measured || self.last.seq == 0 {
            return Replan::Chain;
        }
        let refused = |seq: u64| new_refusals > 0 && seq != 0 && r.last_refused_decision_seq == seq;
        if refused(self.prev.seq) {
            self.prev.not_executed = true;
        }
        if refused(self.last.seq) {
            self.last.not_executed = true;
            if self.plugin_continues_previous(r, new_refusals) {
                std::mem::swap(&mut self.last, &mut self.prev);
                self.prev.seq = 0;
                return Replan::OntoPrevious;
            }
            self.base = JoinBase::Measured;
            return Replan::FromMeasured;
        }
        let t = self.last.trajectory();
        let no_trajectory = match r.plugin_status {
            plugin_status::NO_TRAJECTORY | plugin_status::NO_STATE => true,
            // Stale is also shown while the plugin holds its own latched position (no decision
            // reached it since open or a reset): unless it was seen executing ours, it holds
            // that, not our end.
            plugin_status::HOLDING_STALE => self.seen_active != self.last.seq,
            _ => false,
        };
        // A report reflects the loop's command of the tick before it at the latest (a loop
        // reports, then asks for its setpoint), so one period after the activation.
        let due = t.activation_ns.saturating_add(t.period_ns);
        if r.active_decision_seq == 0 && no_trajectory && r.header.stamp_ns >= due {
            self.last.not_executed = true;
            self.base = JoinBase::Measured;
            return Replan::FromMeasured;
        }
        Replan::Chain
    }

    /// Our last trajectory was refused: whether the plugin executes, holds or will activate the
    /// one published before it (then the next trajectory must continue that one exactly).
    fn plugin_continues_previous(&mut self, r: &RobotState, new_refusals: u64) -> bool {
        let p = &self.prev;
        if p.seq == 0 || p.not_executed {
            return false;
        }
        let holding_end = r.active_decision_seq == 0
            && matches!(
                r.plugin_status,
                plugin_status::HOLDING_END | plugin_status::HOLDING_STALE
            );
        // Shown: it executes it, or it ran out and nothing activated since.
        if r.active_decision_seq == p.seq || (holding_end && self.seen_active == p.seq) {
            return true;
        }
        // Otherwise only when the refusal of the last one is the only one since the previous
        // state (so none of `prev` went unseen), once per trajectory continued.
        if new_refusals != 1 || self.inferred_seq == p.seq {
            return false;
        }
        let t = p.trajectory();
        // Still pending: it activates at its instant onto what the loop executes, as planned. Or
        // it ran without a state showing it (a one-sample hold ends in the tick that activates
        // it) and the plugin holds its end.
        let pending = r.header.stamp_ns < t.activation_ns;
        let ran = holding_end && r.header.stamp_ns >= t.activation_ns.saturating_add(t.period_ns);
        if pending || ran {
            self.inferred_seq = p.seq;
            return true;
        }
        false
    }

    /// After [`Replan::OntoPrevious`], when the executor cannot continue that trajectory: the
    /// next one starts from the measured state after all.
    pub fn to_measured(&mut self) {
        self.last.not_executed = true;
        self.base = JoinBase::Measured;
    }

    /// The state `t` must join: what the loop commands at `t`'s activation while executing the
    /// last published trajectory as the plugin does (from the state it joined, start offset
    /// blended out), or the robot state at rest: the plugin's commanded joints ([`start_state`];
    /// `fallback_q` when no robot state arrived: the state planned from).
    pub fn join_for(&self, t: &SetpointTrajectory, fallback_q: &[f64; ARM_JOINTS]) -> JoinState {
        match self.base {
            JoinBase::LastPublished => JoinState::continuing(
                self.last.trajectory(),
                &self.last.join,
                t.activation_ns,
                self.limits.blend_samples,
            ),
            JoinBase::Measured => JoinState::at_rest(self.rest_q.unwrap_or(*fallback_q)),
        }
    }

    /// The plugin's whole check of `t` against what it joins: its grid rule
    /// ([`joins_on_grid`], refused `OffGrid`) against the trajectory it switches from, then the
    /// validator.
    pub fn check(
        &self,
        t: &SetpointTrajectory,
        fallback_q: &[f64; ARM_JOINTS],
    ) -> Result<(), TrajectoryRefusal> {
        if let Some(old) = self.switched_from() {
            let len = executed_len(
                old.trajectory(),
                &StartBlend::new(old.trajectory(), &old.join),
                self.limits.blend_samples,
            );
            if !joins_on_grid(old.trajectory(), len, t.activation_ns, t.period_ns) {
                let from_old = t.activation_ns as f64 - old.trajectory().activation_ns as f64;
                return Err(TrajectoryRefusal {
                    value: from_old,
                    ..TrajectoryRefusal::new(RefusalReason::OffGrid)
                });
            }
        }
        validate_trajectory(t, &self.join_for(t, fallback_q), &self.limits)
    }

    /// The trajectory of ours the plugin switches from at the next activation: the last
    /// published while chaining onto it; at rest, one a robot state shows it on (a trajectory
    /// that ended still defines the grid for three periods).
    fn switched_from(&self) -> Option<&Published> {
        match self.base {
            JoinBase::LastPublished => (self.last.seq != 0).then_some(&self.last),
            JoinBase::Measured => [&self.last, &self.prev]
                .into_iter()
                .find(|p| p.seq != 0 && p.seq == self.plugin_on),
        }
    }

    /// A new trial: nothing published or measured in the earlier one is joined or planned from
    /// (what the plugin reported executing and refused stays known: it is not reset).
    pub fn new_trial(&mut self) {
        self.last.seq = 0;
        self.prev.seq = 0;
        self.base = JoinBase::Measured;
        self.last.join = JoinState::default();
        self.rest_q = None;
        self.rest = None;
    }

    /// `t` was published in decision `seq` (checked with the same `fallback_q`): the next
    /// trajectory chains onto it; the one it replaces as the last is kept as the previous.
    pub fn record_published(
        &mut self,
        t: &SetpointTrajectory,
        seq: u64,
        fallback_q: &[f64; ARM_JOINTS],
    ) {
        let join = self.join_for(t, fallback_q);
        std::mem::swap(&mut self.last, &mut self.prev);
        let last = &mut self.last;
        last.decision.trajectory = *t;
        last.join = join;
        last.seq = seq;
        last.not_executed = false;
        self.base = JoinBase::LastPublished;
    }
}

#[cfg(test)]
#[path = "self_check_grid_tests.rs"]
mod grid_tests;

#[cfg(test)]
#[path = "self_check_tests.rs"]
mod tests;
