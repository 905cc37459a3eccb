//! Intake of the context messages: camera frames, the task embedding and the measured robot
//! state, each validated before it reaches the context ring; the daemon's readiness follows.

use shm_types::limits::STATE_DIM;
use shm_types::{DaemonState, LatentFrame, RobotState, TaskEmbedding, ValidationError};

use super::context::Commit;
use super::cycle::Planner;
use weaver_decision::executor::ChunkExecutor;

pub use shm_types::limits::{MAX_MEASURED_JOINT_RAD, MEASURED_GRIPPER_SLACK};

/// Result of handing a message to the planner.
pub type Accepted = Result<(), ValidationError>;

/// A measured arm state the planner can work with: every joint within one turn and the gripper
/// within its slack around [0, 1]. Finite values beyond that are refused, not clamped: the
/// planner works in f32, where a finite 1e38 or 1e300 becomes ±inf in the normalised state,
/// the adapter's actions and every trajectory built from them. `joint_field` / `gripper_field`
/// (and the gripper's index) name the message's own fields in the error.
fn check_measured(
    joints: impl IntoIterator<Item = f64>,
    gripper: f64,
    joint_field: &'static str,
    (gripper_field, gripper_index): (&'static str, usize),
) -> Accepted {
    for (j, q) in joints.into_iter().enumerate() {
        // Written so that a NaN is refused too (the finiteness check runs first anyway).
        if q.is_nan() || q.abs() > MAX_MEASURED_JOINT_RAD {
            return Err(ValidationError::OutOfRange {
                field: joint_field,
                index: j,
            });
        }
    }
    if !(-MEASURED_GRIPPER_SLACK..=1.0 + MEASURED_GRIPPER_SLACK).contains(&gripper) {
        return Err(ValidationError::OutOfRange {
            field: gripper_field,
            index: gripper_index,
        });
    }
    Ok(())
}

/// The commanded joints and gripper of a robot state, as plausible as measured ones: the daemon
/// plans from them. NaN joints only while the plugin has nothing to command (`NoState`; the
/// message's own check refused ±inf and a NaN with any other status).
fn check_commanded(state: &RobotState) -> Accepted {
    let nothing = state.commanded_joints().is_none();
    check_measured(
        state
            .commanded_q
            .iter()
            .map(|&q| if nothing && q.is_nan() { 0.0 } else { q }),
        state.commanded_gripper,
        "commanded_q",
        ("commanded_gripper", 0),
    )
}

impl<E: ChunkExecutor> Planner<E> {
    /// A frame from the camera encoder (a private copy, never shared memory). `origin` identifies
    /// the publisher port: a new publisher (restarted encoder) starts a new sequence. A frame
    /// stamped ahead of `now_ns` is refused: it would pass every age check. So is one stamped
    /// longer ago than `max_frame_age` (no batch could be planned from it, and committed it would
    /// be the newest history frame of the next contexts) and, like a robot state or a task, one
    /// not stamped later than every frame accepted before, whichever port sent it (a replay).
    pub fn on_frame(&mut self, frame: &LatentFrame, origin: u64, now_ns: u64) -> Accepted {
        self.status.frames_received += 1;
        let layout = self.layout;
        let max_age_ns = self.settings.max_frame_age_ns;
        let checked = frame
            .validate()
            .and_then(|_| frame.header.validate_stamp(now_ns))
            .and_then(|_| frame.header.validate_age(now_ns, max_age_ns))
            .and_then(|_| {
                // The frame's state is the memory/history state and, at a trial start, the
                // start state: the same plausibility as a measured `RobotState`.
                let (joints, gripper) = frame.state.split_at(STATE_DIM - 1);
                check_measured(
                    joints.iter().map(|&q| f64::from(q)),
                    f64::from(gripper[0]),
                    "state",
                    ("state", STATE_DIM - 1),
                )
            })
            .and_then(|_| {
                frame.validate_layout(
                    layout.views,
                    layout.tokens_per_view,
                    layout.features_per_token,
                )
            })
            // Checked before the seq is recorded, recorded after: a stale frame uses up neither.
            .and_then(|_| self.frame_stamp.check(frame.header.stamp_ns))
            .and_then(|_| self.frame_seq.accept(origin, frame.header.seq))
            .and_then(|_| self.frame_stamp.accept(frame.header.stamp_ns));
        match checked {
            Ok(()) => {
                if self.ring.commit(frame) == Commit::NewTrial {
                    // A new trial starts wherever the robot was put (reset, moved by hand):
                    // neither the last trajectory nor the last measured state of the earlier
                    // trial may shape its first trajectory. Until a new robot state arrives,
                    // the trial's first frame is the start state.
                    self.robot = None;
                    self.outbox.new_trial();
                }
                self.refresh_state();
                Ok(())
            }
            Err(e) => {
                self.status.frames_rejected += 1;
                Err(e)
            }
        }
    }

    /// The instruction embedding; its width must match the heads. Like a robot state, it must
    /// not be stamped ahead of `now_ns` and must be stamped later than every task accepted before,
    /// whichever port sent it: with two instruction publishers, iceoryx2 hands their samples over
    /// in connection order, and a replayed or older task would replace the current instruction.
    pub fn on_task(&mut self, task: &TaskEmbedding, now_ns: u64) -> Accepted {
        let checked = task
            .validate()
            .and_then(|_| task.header.validate_stamp(now_ns))
            .and_then(|_| {
                if task.embedding_len as usize != self.layout.task_dim {
                    return Err(ValidationError::LayoutMismatch {
                        field: "embedding_len",
                        expected: self.layout.task_dim as u64,
                        found: task.embedding_len as u64,
                    });
                }
                Ok(())
            })
            // Last: a task refused for its content does not use up its stamp.
            .and_then(|_| self.task_stamp.accept(task.header.stamp_ns));
        if let Err(e) = checked {
            self.status.tasks_rejected += 1;
            return Err(e);
        }
        self.task.copy_from_slice(task.embedding());
        self.task_id = Some(task.instruction_id);
        self.task_seq = task.header.seq;
        self.status.tasks_received += 1;
        self.refresh_state();
        Ok(())
    }

    /// The measured robot state (latest wins) from publisher port `origin`. Like a frame, it must
    /// not be stamped ahead of `now_ns` nor longer ago than its maximum age
    /// (`max_robot_state_age`), and its sequence must rise on its port; like a batch, its stamp
    /// must be newer than every state accepted before, whichever port sent it. A replayed or
    /// stale state would make the daemon re-plan from where the arm was, not where it is.
    pub fn on_robot_state(&mut self, state: &RobotState, origin: u64, now_ns: u64) -> Accepted {
        let max_age_ns = self.settings.max_robot_state_age_ns;
        let checked = state
            .validate()
            .and_then(|_| state.header.validate_stamp(now_ns))
            .and_then(|_| state.header.validate_age(now_ns, max_age_ns))
            // A finite f64 such as 1e300 would become ±inf in every trajectory built from it
            // (found by the mutation fuzzer).
            .and_then(|_| check_measured(state.q, state.gripper, "q", ("gripper", 0)))
            .and_then(|_| check_commanded(state))
            // Checked before the seq is recorded, recorded after: a stale state uses up neither.
            .and_then(|_| self.robot_stamp.check(state.header.stamp_ns))
            .and_then(|_| self.robot_seq.accept(origin, state.header.seq))
            .and_then(|_| self.robot_stamp.accept(state.header.stamp_ns));
        if let Err(e) = checked {
            self.status.robot_states_rejected += 1;
            return Err(e);
        }
        self.robot = Some(*state);
        self.outbox.on_robot_state(state);
        self.ring.on_robot_state(state);
        self.status.robot_states_received += 1;
        self.robot_state_lost = false;
        if std::mem::take(&mut self.robot_state_loss_logged) {
            tracing::info!(
                decisions_without = self.status.decisions_robot_state_too_old,
                "robot states arrive again: planning from them"
            );
        }
        Ok(())
    }

    /// Ready once a frame and a task arrived.
    fn refresh_state(&mut self) {
        let ready = self.ring.committed() > 0 && self.task_id.is_some();
        self.status.state = if ready {
            DaemonState::Ready
        } else {
            DaemonState::WaitingForContext
        } as u32;
    }
}
