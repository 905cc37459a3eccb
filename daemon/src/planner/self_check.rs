//! The daemon's own check of every trajectory it publishes, with the plugin's validator
//! ([`weaver_limits::safety::validate_trajectory`]), and the rule for what the next trajectory joins:
//! the last published trajectory, or the measured state at rest once the plugin reports that it
//! is holding or refused that trajectory (re-plan from the measured state).

use shm_types::limits::{ARM_JOINTS, STATE_DIM};
use shm_types::wire::WireMessage;
use shm_types::{PlanDecision, RobotState, SetpointTrajectory};
use weaver_limits::safety::{validate_trajectory, JoinState, TrajectoryLimits, TrajectoryRefusal};

/// What the next trajectory must continue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JoinBase {
    /// The last published trajectory (the plugin executes it or will activate it).
    LastPublished,
    /// The measured state at rest: nothing published yet, or the plugin holds / refused ours.
    Measured,
}

/// Whether a robot state changes what the next trajectory joins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Replan {
    /// Keep chaining onto the last published trajectory.
    Chain,
    /// The plugin is not executing our last trajectory: forget it, start from the measured state.
    FromMeasured,
}

/// The robot state as the planner's raw start state `[q (7) rad, gripper]`: the measured joints
/// (the plugin blends a small start offset out) and the *commanded* gripper, which a new
/// trajectory must continue without a step (a grasped object keeps the measured gripper short of
/// its command; starting there would open the grasp, and the plugin refuses the step).
pub fn measured_state(r: &RobotState) -> [f32; STATE_DIM] {
    let mut s = [0.0f32; STATE_DIM];
    for (k, q) in r.q.iter().enumerate() {
        s[k] = *q as f32;
    }
    s[ARM_JOINTS] = r.commanded_gripper as f32;
    s
}

/// Preallocated state of the self-check (no allocation after construction).
pub struct SelfCheck {
    limits: TrajectoryLimits,
    /// Holds the last published trajectory (a whole decision only because that is the
    /// preallocatable wire message that contains one).
    last: Box<PlanDecision>,
    /// What `last` was validated against: the history of a trajectory activated within two
    /// samples of `last`'s activation (or replacing it while pending) reaches back into it.
    last_join: JoinState,
    /// `header.seq` of the decision that carried `last`; 0 = none published yet.
    last_seq: u64,
    base: JoinBase,
    measured_q: Option<[f64; ARM_JOINTS]>,
    measured: Option<[f32; STATE_DIM]>,
    /// `RobotState.refusals` of the previous state (`None` before the first): the plugin keeps
    /// showing its last refusal, so `last_refused_decision_seq` names a new one only when the
    /// count grew (a daemon restarted numbers its decisions from 1 again, and the plugin still
    /// shows the earlier session's refusal of, say, decision 2000).
    refusals_seen: Option<u64>,
}

impl SelfCheck {
    pub fn new(limits: TrajectoryLimits) -> Self {
        Self {
            limits,
            last: PlanDecision::boxed_zeroed(),
            last_join: JoinState::default(),
            last_seq: 0,
            base: JoinBase::Measured,
            measured_q: None,
            measured: None,
            refusals_seen: None,
        }
    }

    /// What the next trajectory joins.
    pub fn base(&self) -> JoinBase {
        self.base
    }

    /// The activation of the last published trajectory while the next one chains onto it and it
    /// is not due yet at `now_ns` (the plugin still holds it pending).
    pub fn pending_activation(&self, now_ns: u64) -> Option<u64> {
        let t_a = self.last.trajectory.activation_ns;
        (self.base == JoinBase::LastPublished && self.last_seq != 0 && now_ns < t_a).then_some(t_a)
    }

    /// The latest measured raw state, if any robot state arrived.
    pub fn measured(&self) -> Option<[f32; STATE_DIM]> {
        self.measured
    }

    /// Records the latest (validated) robot state and applies the re-plan rule: the plugin
    /// refused the decision we chain onto (a refusal since the previous state), or it is holding (`active_decision_seq == 0`) at a
    /// time our trajectory should already be active (before its activation the plugin has not
    /// switched yet, and holding is expected).
    pub fn on_robot_state(&mut self, r: &RobotState) -> Replan {
        let mut q = [0.0; ARM_JOINTS];
        q.copy_from_slice(&r.q[..ARM_JOINTS]);
        self.measured_q = Some(q);
        self.measured = Some(measured_state(r));
        // A plugin that opened again counts from zero.
        let new_refusal = self.refusals_seen.is_some_and(|n| {
            if r.refusals >= n {
                r.refusals > n
            } else {
                r.refusals > 0
            }
        });
        self.refusals_seen = Some(r.refusals);
        if self.base == JoinBase::Measured || self.last_seq == 0 {
            return Replan::Chain;
        }
        let refused = new_refusal && r.last_refused_decision_seq == self.last_seq;
        let holding =
            r.active_decision_seq == 0 && r.header.stamp_ns >= self.last.trajectory.activation_ns;
        if refused || holding {
            self.base = JoinBase::Measured;
            Replan::FromMeasured
        } else {
            Replan::Chain
        }
    }

    /// The state `t` must join: what the loop commands at `t`'s activation while executing the
    /// last published trajectory as the plugin does (from the state it joined, start offset
    /// blended out), or the measured state at rest (`fallback_q` when no robot state arrived:
    /// the state planned from).
    pub fn join_for(&self, t: &SetpointTrajectory, fallback_q: &[f64; ARM_JOINTS]) -> JoinState {
        match self.base {
            JoinBase::LastPublished => JoinState::continuing(
                &self.last.trajectory,
                &self.last_join,
                t.activation_ns,
                self.limits.blend_samples,
            ),
            JoinBase::Measured => JoinState::at_rest(self.measured_q.unwrap_or(*fallback_q)),
        }
    }

    /// The plugin's whole check of `t` against what it joins.
    pub fn check(
        &self,
        t: &SetpointTrajectory,
        fallback_q: &[f64; ARM_JOINTS],
    ) -> Result<(), TrajectoryRefusal> {
        validate_trajectory(t, &self.join_for(t, fallback_q), &self.limits)
    }

    /// A new trial: nothing published or measured in the earlier one is joined or planned from.
    pub fn new_trial(&mut self) {
        self.last_seq = 0;
        self.base = JoinBase::Measured;
        self.last_join = JoinState::default();
        self.measured_q = None;
        self.measured = None;
    }

    /// `t` was published in decision `seq` (checked with the same `fallback_q`): the next
    /// trajectory chains onto it.
    pub fn record_published(
        &mut self,
        t: &SetpointTrajectory,
        seq: u64,
        fallback_q: &[f64; ARM_JOINTS],
    ) {
        self.last_join = self.join_for(t, fallback_q);
        self.last.trajectory = *t;
        self.last_seq = seq;
        self.base = JoinBase::LastPublished;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use weaver_motion::command::JointTargets;
    use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

    const MS: u64 = 1_000_000;

    fn targets(q0: &[f64; ARM_JOINTS], delta: f64, n: usize) -> JointTargets {
        let mut t = JointTargets {
            n_targets: n,
            ..Default::default()
        };
        for k in 0..n {
            t.q_rad[k] = std::array::from_fn(|j| q0[j] + delta * (k + 1) as f64 / n as f64);
        }
        t
    }

    #[test]
    fn a_stop_one_sample_after_a_moving_switch_is_checked_against_what_the_loop_commanded() {
        // A from rest; B switches onto A mid-motion (moving at its sample 0); C stops 1 ms after
        // B's activation. C's history reaches back before B: A's positions, not B's sample 0 at
        // rest (which made this correct stop fail the check: jerk -3906 against 3750 rad/s³).
        let home = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
        let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
        let mut d = PlanDecision::boxed_zeroed();
        let mut check = SelfCheck::new(TrajectoryLimits::default());
        let t0 = 1_000 * MS;
        let start = CommandedState::at_rest(home, 0.0);
        gen.generate(&start, &targets(&home, 0.3, 6), t0, &mut d.trajectory)
            .unwrap();
        assert_eq!(check.check(&d.trajectory, &home), Ok(()));
        check.record_published(&d.trajectory, 1, &home);
        let act_b = t0 + 150 * MS;
        let s = gen.commanded_state_at(act_b).unwrap();
        assert!(
            s.dq_rad_s.iter().all(|v| v.abs() > 0.05),
            "B joins a moving arm"
        );
        gen.generate(&s, &targets(&s.q_rad, -0.3, 4), act_b, &mut d.trajectory)
            .unwrap();
        assert_eq!(check.check(&d.trajectory, &home), Ok(()));
        check.record_published(&d.trajectory, 2, &home);
        let act_c = act_b + MS;
        let s = gen.commanded_state_at(act_c).unwrap();
        gen.generate(&s, &JointTargets::default(), act_c, &mut d.trajectory)
            .unwrap();
        assert_eq!(check.check(&d.trajectory, &home), Ok(()));
    }

    /// A robot state at `q`, stamped `stamp_ns`, with the plugin's feedback.
    fn state(
        q: [f64; ARM_JOINTS],
        stamp_ns: u64,
        active: u64,
        refused: u64,
        refusals: u64,
    ) -> Box<RobotState> {
        let mut r = RobotState::boxed_zeroed();
        r.header.stamp_ns = stamp_ns;
        r.q = q;
        r.active_decision_seq = active;
        r.last_refused_decision_seq = refused;
        r.refusals = refusals;
        r
    }

    #[test]
    fn a_refusal_reported_before_our_decision_existed_is_not_a_refusal_of_it() {
        // The plugin still shows the refusal of decision 3 of the daemon's earlier session; this
        // session's decision 3 is executed, not refused: keep chaining onto it.
        let home = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
        let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
        let mut d = PlanDecision::boxed_zeroed();
        let mut check = SelfCheck::new(TrajectoryLimits::default());
        let t0 = 1_000 * MS;
        assert_eq!(
            check.on_robot_state(&state(home, t0 - MS, 0, 3, 1)),
            Replan::Chain
        );
        let start = CommandedState::at_rest(home, 0.0);
        gen.generate(&start, &targets(&home, 0.3, 6), t0, &mut d.trajectory)
            .unwrap();
        check.record_published(&d.trajectory, 3, &home);
        let r = state(home, t0 + 10 * MS, 3, 3, 1);
        assert_eq!(check.on_robot_state(&r), Replan::Chain);
        assert_eq!(check.base(), JoinBase::LastPublished);
        // A refusal of it after all: the count grows.
        let r = state(home, t0 + 20 * MS, 3, 3, 2);
        assert_eq!(check.on_robot_state(&r), Replan::FromMeasured);
        assert_eq!(check.base(), JoinBase::Measured);
    }
}
