//! The context of a decision: a preallocated ring of committed frames, the executed-action
//! history, and the memory/history selection of the reference planner (doc §4.1, §8.3).

use shm_types::header::validate_age;
use shm_types::limits::STATE_DIM;
use shm_types::LatentFrame;

use shm_types::RobotState;
use weaver_decision::executor::ExecutionClock;
use weaver_decision::layout::{PlanLayout, MAX_HISTORY_FRAMES, MAX_MEMORY_FRAMES};

use super::executed::{ExecutedActions, Execution};

/// One committed frame as the model consumes it.
#[derive(Debug, Clone)]
struct RingFrame {
    seq: u64,
    stamp_ns: u64,
    /// `[views][P][F]` latents.
    latents: Vec<f32>,
    /// Raw state: 7 joints [rad] + gripper closedness.
    raw_state: [f32; STATE_DIM],
    /// The normalised WM action that led into this frame (see [`super::executed`]).
    action_in: [f32; STATE_DIM],
}

/// Why no context could be built for a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ContextError {
    /// No frame has been committed yet.
    NoFrames,
    /// The batch's frame is not (or no longer) in the ring.
    UnknownFrame { frame_seq: u64 },
    /// The batch's frame is older than the configured maximum age.
    FrameTooOld { frame_seq: u64, age_ns: u64 },
}

/// Preallocated ring of the last `capacity` committed frames (absolute index = commit count).
pub struct FrameRing {
    layout: PlanLayout,
    frames: Vec<RingFrame>,
    /// Frames committed since start (R's length in the reference).
    committed: u64,
    executed: ExecutedActions,
    /// `trial_id` of the committed frames.
    trial_id: u64,
    /// Trials started since start (bumped at every reset): a plan chosen in an earlier trial is
    /// never attributed to this trial's frames.
    generation: u64,
}

/// What committing a frame did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Commit {
    /// Appended to the current trial.
    Appended,
    /// The frame's `trial_id` differs: every earlier frame and the executed-action history were
    /// forgotten, and the frame is R[0] of the new trial.
    NewTrial,
}

/// Indices into the ring that make up one decision's context, oldest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ContextSelection {
    /// Absolute frame indices of the memory frames `[M]` (≤ [`MAX_MEMORY_FRAMES`] used).
    pub memory: [u64; MAX_MEMORY_FRAMES],
    /// Absolute frame indices of the history frames `[n_h]` (≤ [`MAX_HISTORY_FRAMES`] used).
    pub history: [u64; MAX_HISTORY_FRAMES],
}

impl FrameRing {
    /// Frames the ring of `layout` holds: the memory span (M · t_mem frames back), the history
    /// and slack for frames that arrive while a batch waits. Nothing older can be a decision's
    /// context.
    pub fn capacity_for(layout: PlanLayout) -> usize {
        (layout.memory_frames * layout.memory_stride + layout.history_frames + 8)
            .next_power_of_two()
    }

    /// A ring big enough for the memory span (M · t_mem frames back) plus slack, labelling
    /// frames with the executed actions on `clock`.
    pub fn new(layout: PlanLayout, clock: ExecutionClock) -> Self {
        let capacity = Self::capacity_for(layout);
        let frame = RingFrame {
            seq: 0,
            stamp_ns: 0,
            latents: vec![0.0; layout.frame_latents()],
            raw_state: [0.0; STATE_DIM],
            action_in: [0.0; STATE_DIM],
        };
        Self {
            layout,
            frames: vec![frame; capacity],
            committed: 0,
            executed: ExecutedActions::new(clock),
            trial_id: 0,
            generation: 0,
        }
    }

    /// The current trial's generation (see [`Self::start_executing`]).
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// `trial_id` of the current trial.
    pub fn trial_id(&self) -> u64 {
        self.trial_id
    }

    /// Frames committed so far.
    pub fn committed(&self) -> u64 {
        self.committed
    }

    fn slot(&self, index: u64) -> &RingFrame {
        &self.frames[(index % self.frames.len() as u64) as usize]
    }

    /// Commits a validated frame (layout already checked). Appends the executed action that led
    /// into it ([`ExecutedActions::action_into`] at its capture stamp).
    /// A frame of another trial first resets the ring (the reference's per-trial reset of its frame
    /// list, history deque, history actions and memory).
    pub fn commit(&mut self, frame: &LatentFrame) -> Commit {
        let outcome = if self.committed > 0 && frame.trial_id != self.trial_id {
            self.committed = 0;
            self.executed.reset();
            self.generation += 1;
            Commit::NewTrial
        } else {
            Commit::Appended
        };
        self.trial_id = frame.trial_id;
        let n = self.layout.frame_latents();
        let len = self.frames.len() as u64;
        let action_in = self.executed.action_into(frame.header.stamp_ns);
        let slot = &mut self.frames[(self.committed % len) as usize];
        slot.seq = frame.header.seq;
        slot.stamp_ns = frame.header.stamp_ns;
        slot.latents.copy_from_slice(&frame.latents[..n]);
        slot.raw_state = frame.state;
        slot.action_in = action_in;
        self.committed += 1;
        outcome
    }

    /// A published decision's execution labels the frames that show it (the reference appends
    /// index (c−1)//3 at each commit). One for a batch received in an earlier trial
    /// (`generation` ≠ the current one) is ignored.
    pub fn start_executing(&mut self, generation: u64, execution: Execution) {
        if generation != self.generation {
            return;
        }
        self.executed.start(execution);
    }

    /// A validated robot state: what the plugin refused executes nothing.
    pub fn on_robot_state(&mut self, r: &RobotState) {
        self.executed.on_robot_state(r);
    }

    /// Selects the context for a batch conditioned on frame `frame_seq`.
    ///
    /// head = (index of that frame) + 1; history = the last n_h frames up to it (repeating the
    /// first frame at trial start); memory j = R[max(0, head − (M − j)·t_mem)] (doc §4.1).
    pub fn select(
        &self,
        frame_seq: u64,
        now_ns: u64,
        max_age_ns: u64,
    ) -> Result<ContextSelection, ContextError> {
        if self.committed == 0 {
            return Err(ContextError::NoFrames);
        }
        let len = self.frames.len() as u64;
        let oldest = self.committed.saturating_sub(len);
        let newest_back = (oldest..self.committed)
            .rev()
            .find(|&i| self.slot(i).seq == frame_seq);
        let Some(index) = newest_back else {
            return Err(ContextError::UnknownFrame { frame_seq });
        };
        let stamp_ns = self.slot(index).stamp_ns;
        if validate_age(stamp_ns, now_ns, max_age_ns).is_err() {
            let age_ns = now_ns.saturating_sub(stamp_ns);
            return Err(ContextError::FrameTooOld { frame_seq, age_ns });
        }
        let head = index + 1;
        let l = &self.layout;
        let mut selection = ContextSelection {
            memory: [0; MAX_MEMORY_FRAMES],
            history: [0; MAX_HISTORY_FRAMES],
        };
        for j in 0..l.memory_frames {
            let back = ((l.memory_frames - j) * l.memory_stride) as u64;
            // Frames that fell out of the ring clamp to the oldest one kept (the ring spans the
            // whole memory window, so this only happens at start, where the reference clamps to R[0]).
            selection.memory[j] = head.saturating_sub(back).max(oldest);
        }
        for j in 0..l.history_frames {
            let back = (l.history_frames - 1 - j) as u64;
            selection.history[j] = index.saturating_sub(back).max(oldest);
        }
        Ok(selection)
    }

    /// Latents `[views][P][F]` of absolute frame `index`.
    pub fn latents(&self, index: u64) -> &[f32] {
        &self.slot(index).latents
    }

    /// Raw state of absolute frame `index`.
    pub fn raw_state(&self, index: u64) -> &[f32; STATE_DIM] {
        &self.slot(index).raw_state
    }

    /// The normalised WM action that led into absolute frame `index`.
    pub fn action_in(&self, index: u64) -> &[f32; STATE_DIM] {
        &self.slot(index).action_in
    }

    /// Sequence number of absolute frame `index`.
    pub fn seq(&self, index: u64) -> u64 {
        self.slot(index).seq
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::header::{MessageHeader, MessageKind};
    use shm_types::wire::WireMessage;

    fn layout() -> PlanLayout {
        PlanLayout {
            views: 2,
            tokens_per_view: 4,
            features_per_token: 2,
            memory_frames: 6,
            memory_stride: 5,
            history_frames: 2,
            horizon_frames: 3,
            task_dim: 4,
            max_candidates: 4,
        }
    }

    /// Frames labelled in commit order (the stamps of these tests say nothing of the motion).
    fn lockstep() -> ExecutionClock {
        ExecutionClock {
            lockstep: true,
            no_motion: [-7.0; STATE_DIM],
            ..ExecutionClock::default()
        }
    }

    fn frame(seq: u64, stamp_ns: u64) -> Box<LatentFrame> {
        let mut f = LatentFrame::boxed_zeroed();
        f.header = MessageHeader::new(MessageKind::LatentFrame, seq, stamp_ns);
        f.n_views = 2;
        f.tokens_per_view = 4;
        f.features_per_token = 2;
        f.latents[0] = seq as f32;
        f
    }

    #[test]
    fn start_of_trial_clamps_everything_to_the_first_frame() {
        let mut ring = FrameRing::new(layout(), lockstep());
        ring.commit(&frame(7, 100));
        let s = ring.select(7, 100, u64::MAX).unwrap();
        assert_eq!(&s.memory[..6], &[0; 6]);
        assert_eq!(&s.history[..2], &[0, 0]);
        assert_eq!(ring.latents(0)[0], 7.0);
    }

    #[test]
    fn memory_offsets_follow_the_deploy_convention() {
        let mut ring = FrameRing::new(layout(), lockstep());
        for i in 0..40u64 {
            ring.commit(&frame(i + 1, i));
        }
        // Conditioned on seq 40 = absolute index 39, head = 40: memory at 10, 15, …, 35.
        let s = ring.select(40, 39, u64::MAX).unwrap();
        assert_eq!(&s.memory[..6], &[10, 15, 20, 25, 30, 35]);
        assert_eq!(&s.history[..2], &[38, 39]);
        // Conditioned on an older frame still in the ring (seq 33 = index 32, head 33).
        let s = ring.select(33, 39, u64::MAX).unwrap();
        assert_eq!(&s.memory[..6], &[3, 8, 13, 18, 23, 28]);
        assert_eq!(&s.history[..2], &[31, 32]);
    }

    #[test]
    fn unknown_old_and_missing_frames_are_typed_errors() {
        let mut ring = FrameRing::new(layout(), lockstep());
        assert_eq!(ring.select(1, 0, u64::MAX), Err(ContextError::NoFrames));
        ring.commit(&frame(5, 1_000));
        assert_eq!(
            ring.select(4, 1_000, u64::MAX),
            Err(ContextError::UnknownFrame { frame_seq: 4 })
        );
        assert_eq!(
            ring.select(5, 10_000, 5_000),
            Err(ContextError::FrameTooOld {
                frame_seq: 5,
                age_ns: 9_000
            })
        );
    }

    fn execution(first: f32, frames: usize) -> Execution {
        let mut e = Execution::nothing(0, 0, 1);
        for (k, a) in e.actions.iter_mut().enumerate() {
            a[0] = first + k as f32;
        }
        e.frames = frames;
        e
    }

    #[test]
    fn executed_actions_follow_the_chosen_candidate_frame_by_frame() {
        let mut ring = FrameRing::new(layout(), lockstep());
        ring.commit(&frame(1, 0));
        // 9 control steps executed: 3 of the chunk's 5 WM frames.
        ring.start_executing(ring.generation(), execution(1.0, Execution::frames_of(9)));
        for seq in 2..=8 {
            ring.commit(&frame(seq, 0));
        }
        let firsts: Vec<f32> = (0..8).map(|i| ring.action_in(i)[0]).collect();
        // Frame 0 precedes the plan (trial start: zeros); frames 1..=3 carry actions 1..=3; the
        // arm is at rest after them: the normalised action of no motion, not the mean action 0.
        assert_eq!(firsts, vec![0.0, 1.0, 2.0, 3.0, -7.0, -7.0, -7.0, -7.0]);
    }

    fn trial_frame(seq: u64, trial: u64) -> Box<LatentFrame> {
        let mut f = frame(seq, 0);
        f.trial_id = trial;
        f.latents[1] = trial as f32;
        f
    }

    #[test]
    fn a_new_trial_forgets_every_earlier_frame_and_action() {
        let mut ring = FrameRing::new(layout(), lockstep());
        for seq in 1..=20 {
            assert_eq!(ring.commit(&trial_frame(seq, 1)), Commit::Appended);
        }
        let old = ring.generation();
        ring.start_executing(old, execution(9.0, 3));
        assert_eq!(ring.commit(&trial_frame(21, 2)), Commit::NewTrial);
        // A plan chosen for a batch of trial 1 that completes now must not leak into trial 2.
        ring.start_executing(old, execution(9.0, 3));
        assert_eq!(ring.commit(&trial_frame(22, 2)), Commit::Appended);
        assert_eq!(ring.committed(), 2);
        let s = ring.select(22, 0, u64::MAX).unwrap();
        for &i in s.memory[..6].iter().chain(&s.history[..2]) {
            assert_eq!(ring.latents(i)[1], 2.0, "frame {i} is from trial 1");
            assert_eq!(ring.action_in(i), &[0.0; STATE_DIM]);
        }
        assert_eq!(&s.memory[..6], &[0; 6]);
        assert_eq!(&s.history[..2], &[0, 1]);
        // The earlier trial's frames are gone even though their slots were not overwritten.
        assert_eq!(
            ring.select(20, 0, u64::MAX),
            Err(ContextError::UnknownFrame { frame_seq: 20 })
        );
    }
}
