//! Which executed WM action leads into each committed frame: the action history of the context.
//!
//! The reference appends, at each frame commit, the chosen candidate's normalised WM action
//! (c−1)//3 (doc §8.3), and there every chunk is executed whole, 3 frames per chunk, in lockstep
//! with the frames. The daemon publishes asynchronously, so three cases the reference never
//! meets are decided here:
//! - A trajectory executes only part of the chunk's 5 WM frames (9 control steps: 3 frames; a
//!   shorter chunk fewer; a hold none). Frames after that part show the arm at rest and carry
//!   the normalised action of no motion, `−μ_a/(σ_a + 1e−8)`, not 0 (which is the mean action).
//! - With the control-loop plugin, a frame belongs to the trajectory whose motion it shows: one
//!   captured before the newest trajectory's activation shows the previous one, and its slot is
//!   the frame interval after that activation whose end lies nearest its capture stamp. (The
//!   order of commits would give a frame captured just before a publication but committed after
//!   it the new chunk's first action, and every later frame of the chunk a slot late.) A lockstep
//!   simulation publishes each chunk's frames in order after its decision, stamped by wall clock:
//!   there the k-th frame committed after a decision carries its k-th action.
//! - The plugin refused a trajectory: nothing of it is executed (or, when the plugin continues
//!   the one published before it, that one's actions go on).
//!
//! Frames before the trial's first decision carry zeros, as the reference's start does.

use shm_types::limits::STATE_DIM;
use shm_types::RobotState;
use weaver_decision::executor::ExecutionClock;
use weaver_decision::layout::ADAPTER_FRAMES;

/// What one published decision executes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Execution {
    /// The executed candidate's normalised WM actions `[5][8]`.
    pub actions: [[f32; STATE_DIM]; ADAPTER_FRAMES],
    /// Leading WM frames of `actions` the trajectory executes (0: a hold, nothing executed).
    pub frames: usize,
    /// The trajectory's activation [ns, CLOCK_MONOTONIC].
    pub activation_ns: u64,
    /// When its decision was published [ns].
    pub published_ns: u64,
    /// `header.seq` of the decision that carries it (0: none).
    pub decision_seq: u64,
}

impl Execution {
    /// A decision that moves nothing from `activation_ns` (a hold, a refusal).
    pub fn nothing(activation_ns: u64, published_ns: u64, decision_seq: u64) -> Self {
        Self {
            actions: [[0.0; STATE_DIM]; ADAPTER_FRAMES],
            frames: 0,
            activation_ns,
            published_ns,
            decision_seq,
        }
    }

    /// The WM frames of a trajectory that executes `control_steps` of its chunk: a frame with
    /// any executed step of motion counts.
    pub fn frames_of(control_steps: usize) -> usize {
        control_steps
            .div_ceil(weaver_motion::adapter::STEPS_PER_FRAME)
            .min(ADAPTER_FRAMES)
    }
}

#[derive(Debug, Clone, Copy)]
struct Plan {
    execution: Execution,
    /// Lockstep only: frames committed since the decision.
    committed: usize,
}

impl Plan {
    fn action(&self, slot: usize, no_motion: &[f32; STATE_DIM]) -> [f32; STATE_DIM] {
        if slot < self.execution.frames {
            self.execution.actions[slot]
        } else {
            *no_motion
        }
    }

    /// The slot of a frame captured at `stamp_ns`: the frame interval after the activation whose
    /// end lies nearest it; `None` when that end is the activation itself (the frame shows the
    /// arm before this trajectory moved it).
    fn slot_at(&self, stamp_ns: u64, frame_period_ns: u64) -> Option<usize> {
        let period = frame_period_ns.max(1);
        let since = stamp_ns.checked_sub(self.execution.activation_ns)?;
        let nearest_end = since.saturating_add(period / 2) / period;
        let slot = nearest_end.checked_sub(1)?;
        Some(usize::try_from(slot).unwrap_or(usize::MAX))
    }
}

/// The executions of the current trial that frames can still show: the newest and the one
/// before it. Fixed size, no allocation.
pub struct ExecutedActions {
    clock: ExecutionClock,
    current: Option<Plan>,
    previous: Option<Plan>,
    /// `RobotState.refusals` of the last state seen (`None` before the first).
    refusals_seen: Option<u64>,
}

impl ExecutedActions {
    pub fn new(clock: ExecutionClock) -> Self {
        Self {
            clock,
            current: None,
            previous: None,
            refusals_seen: None,
        }
    }

    /// A new trial: nothing executed yet.
    pub fn reset(&mut self) {
        self.current = None;
        self.previous = None;
    }

    /// A decision was published: its execution is the newest. One published while the newest
    /// was still pending (its activation later than this publication) replaces it in the
    /// plugin, which keeps one pending trajectory: that one never ran, and the one before it
    /// stays the previous.
    pub fn start(&mut self, execution: Execution) {
        let plan = Plan {
            execution,
            committed: 0,
        };
        let replaces_pending = self.current.is_some_and(|c| {
            !self.clock.lockstep && c.execution.activation_ns > execution.published_ns
        });
        if !replaces_pending {
            self.previous = self.current.take();
        }
        self.current = Some(plan);
    }

    /// A validated robot state: a trajectory the plugin refused executes nothing; when the
    /// plugin executes the one published before our refused newest, that one goes on.
    pub fn on_robot_state(&mut self, r: &RobotState) {
        let new = super::self_check::new_refusals(self.refusals_seen, r.refusals);
        self.refusals_seen = Some(r.refusals);
        let refused = r.last_refused_decision_seq;
        if new == 0 || refused == 0 {
            return;
        }
        if let Some(p) = self.previous.as_mut() {
            if p.execution.decision_seq == refused {
                p.execution.frames = 0;
            }
        }
        let Some(current) = self.current.as_mut() else {
            return;
        };
        if current.execution.decision_seq != refused {
            return;
        }
        match self.previous {
            Some(p)
                if p.execution.decision_seq != 0
                    && r.active_decision_seq == p.execution.decision_seq =>
            {
                self.current = self.previous.take();
            }
            _ => current.execution.frames = 0,
        }
    }

    /// The action leading into a frame captured at `stamp_ns` that is committed now.
    pub fn action_into(&mut self, stamp_ns: u64) -> [f32; STATE_DIM] {
        let no_motion = self.clock.no_motion;
        if self.clock.lockstep {
            let Some(plan) = self.current.as_mut() else {
                return [0.0; STATE_DIM];
            };
            plan.committed += 1;
            return plan.action(plan.committed - 1, &no_motion);
        }
        let period = self.clock.frame_period_ns;
        for plan in [&self.current, &self.previous].into_iter().flatten() {
            if let Some(slot) = plan.slot_at(stamp_ns, period) {
                return plan.action(slot, &no_motion);
            }
        }
        // Captured before every execution known: at the trial's start the arm had not moved
        // (the reference's zeros); otherwise it shows an execution already forgotten, whose
        // motion ended long ago.
        if self.previous.is_none() {
            [0.0; STATE_DIM]
        } else {
            no_motion
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD_NS: u64 = 200_000_000;

    fn clock(lockstep: bool) -> ExecutionClock {
        ExecutionClock {
            frame_period_ns: PERIOD_NS,
            no_motion: [-7.0; STATE_DIM],
            lockstep,
        }
    }

    /// Actions `first`, `first + 1`, … in component 0.
    fn execution(first: f32, frames: usize, activation_ns: u64, seq: u64) -> Execution {
        let mut actions = [[0.0; STATE_DIM]; ADAPTER_FRAMES];
        for (k, a) in actions.iter_mut().enumerate() {
            a[0] = first + k as f32;
        }
        Execution {
            actions,
            frames,
            activation_ns,
            // Published 20 ms before its activation (the activation lead).
            published_ns: activation_ns.saturating_sub(20_000_000),
            decision_seq: seq,
        }
    }

    fn labels(h: &mut ExecutedActions, stamps_ms: &[u64]) -> Vec<f32> {
        stamps_ms
            .iter()
            .map(|ms| h.action_into(ms * 1_000_000)[0])
            .collect()
    }

    #[test]
    fn frames_after_the_executed_part_carry_no_motion_not_the_mean_action() {
        for lockstep in [false, true] {
            let mut h = ExecutedActions::new(clock(lockstep));
            assert_eq!(labels(&mut h, &[0]), [0.0], "trial start: zeros");
            // 9 control steps: 3 of the 5 WM frames executed; activation at 1 s.
            h.start(execution(1.0, 3, 1_000_000_000, 1));
            let got = labels(&mut h, &[1_200, 1_400, 1_600, 1_800, 2_000]);
            assert_eq!(got, [1.0, 2.0, 3.0, -7.0, -7.0], "lockstep {lockstep}");
            // A hold executes nothing.
            h.start(execution(11.0, 0, 2_100_000_000, 2));
            assert_eq!(labels(&mut h, &[2_300]), [-7.0], "lockstep {lockstep}");
        }
    }

    #[test]
    fn a_frame_captured_before_the_activation_shows_the_previous_trajectory() {
        let mut h = ExecutedActions::new(clock(false));
        h.start(execution(1.0, 3, 0, 1));
        assert_eq!(labels(&mut h, &[200]), [1.0]);
        // The next decision activates at 1 000 ms, after the previous chunk ended (600 ms).
        h.start(execution(11.0, 3, 1_000_000_000, 2));
        // Captured at 395 ms (committed only now): the previous chunk's second action. At
        // 995 ms: the previous chunk had ended, at rest. Then the new chunk's slots by the
        // nearest interval end, jitter of a few ms either way.
        assert_eq!(
            labels(&mut h, &[395, 995, 1_190, 1_405, 1_610, 1_790]),
            [2.0, -7.0, 11.0, 12.0, 13.0, -7.0]
        );
    }

    #[test]
    fn a_trajectory_superseded_while_pending_keeps_the_executing_one() {
        let mut h = ExecutedActions::new(clock(false));
        h.start(execution(1.0, 3, 500_000_000, 1));
        h.start(execution(11.0, 3, 1_000_000_000, 2));
        // Published at 985 ms, before decision 2's activation at 1 000 ms: the plugin replaces
        // the pending decision 2 (taking over its activation); decision 1 ran until then.
        let mut third = execution(21.0, 3, 1_000_000_000, 3);
        third.published_ns = 985_000_000;
        h.start(third);
        assert_eq!(
            labels(&mut h, &[1_010]),
            [3.0],
            "decision 1's last executed frame"
        );
        assert_eq!(labels(&mut h, &[1_200]), [21.0]);
    }

    #[test]
    fn a_refused_trajectory_executes_nothing_or_gives_way_to_the_previous() {
        use shm_types::wire::WireMessage;
        let mut state = *RobotState::boxed_zeroed();
        for continues_previous in [false, true] {
            let mut h = ExecutedActions::new(clock(false));
            state.refusals = 0;
            h.on_robot_state(&state);
            h.start(execution(1.0, 3, 0, 1));
            h.start(execution(11.0, 3, 100_000_000, 2));
            state.refusals = 1;
            state.last_refused_decision_seq = 2;
            state.active_decision_seq = if continues_previous { 1 } else { 0 };
            h.on_robot_state(&state);
            let got = labels(&mut h, &[300, 500]);
            if continues_previous {
                // Decision 1's chunk, activated at 0, goes on: its second and third frames.
                assert_eq!(got, [2.0, 3.0]);
            } else {
                assert_eq!(got, [-7.0, -7.0]);
            }
        }
        // The same refusal count seen again changes nothing.
        let mut h = ExecutedActions::new(clock(false));
        h.on_robot_state(&state);
        h.start(execution(1.0, 3, 0, 2));
        h.on_robot_state(&state);
        assert_eq!(labels(&mut h, &[200]), [1.0]);
    }
}
