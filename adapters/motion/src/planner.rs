//! The daemon's one call per decision: chosen chunk → [`SetpointTrajectory`], continuous with the
//! previous one.
//!
//! Bundles the [`CommandModel`] and the [`SetpointGenerator`] and keeps the continuity bookkeeping
//! in one place: the activation stamp is aligned to the previous trajectory's sample grid and the
//! new trajectory starts from that trajectory's exact commanded state there (position, velocity and
//! acceleration), which is what the plugin checks at the switch. Only before the first trajectory
//! (or after [`SetpointPlanner::reset`]) does it start at rest from the measured state.

use shm_types::SetpointTrajectory;

use crate::adapter::{AdapterOutput, ChunkView, RawState};
use crate::command::{CommandConfig, CommandModel, JointTargets};
use crate::smoothing::{
    CommandedState, SetpointGenerator, SmoothingConfig, SmoothingError, SmoothingReport,
};

/// Command model + smoother, preallocated.
pub struct SetpointPlanner {
    command: CommandModel,
    generator: SetpointGenerator,
    targets: JointTargets,
}

impl SetpointPlanner {
    pub fn new(command: CommandConfig, smoothing: SmoothingConfig) -> Result<Self, SmoothingError> {
        Ok(Self {
            command: CommandModel::new(command),
            generator: SetpointGenerator::new(smoothing)?,
            targets: JointTargets::default(),
        })
    }

    /// Plans candidate `chosen` of `chunks` (`predictions` from the adapter, used by
    /// [`crate::command::CommandMode::FollowAdapter`]) into `out`, activating at the first sample
    /// instant `≥ earliest_activation_ns`. `measured` is used only when there is no previous
    /// trajectory. Allocation-free after the first call.
    pub fn plan(
        &mut self,
        chunks: &ChunkView<'_>,
        predictions: &AdapterOutput,
        chosen: usize,
        earliest_activation_ns: u64,
        measured: &RawState,
        out: &mut SetpointTrajectory,
    ) -> Result<SmoothingReport, SmoothingError> {
        let (activation, start) = self.switch_point(earliest_activation_ns, measured);
        let chosen = chosen.min(chunks.n_candidates() - 1);
        self.command.targets(
            chunks,
            predictions,
            chosen,
            &start.q_rad,
            self.generator.planned_limits(),
            &mut self.targets,
        );
        let mut report = self
            .generator
            .generate(&start, &self.targets, activation, out)?;
        report.activation_pushed_ns = activation.saturating_sub(earliest_activation_ns);
        Ok(report)
    }

    /// Where the next trajectory starts: the first sample instant `≥ earliest_activation_ns` on
    /// the previous trajectory's grid at which its motion can still stop inside the limits, and
    /// its exact commanded state there; at rest at `measured` before the first trajectory.
    fn switch_point(
        &self,
        earliest_activation_ns: u64,
        measured: &RawState,
    ) -> (u64, CommandedState) {
        let mut activation = self.generator.aligned_activation(earliest_activation_ns);
        let start = match self.generator.commanded_state_at(activation) {
            Some(mut s) => {
                // Its end is at rest, so the search is bounded by its length.
                let period = self.generator.config().period_ns;
                for _ in 0..shm_types::limits::MAX_SETPOINT_SAMPLES {
                    if self
                        .generator
                        .can_stop(&s.q_rad, &s.dq_rad_s, &s.ddq_rad_s2)
                    {
                        break;
                    }
                    activation = activation.saturating_add(period);
                    s = self.generator.commanded_state_at(activation).unwrap_or(s);
                }
                s
            }
            None => CommandedState::at_rest(measured.q_rad, measured.gripper),
        };
        (activation, start)
    }

    /// A trajectory that brings the commanded motion to rest where it is and holds there (no
    /// targets), continuous like [`Self::plan`]: what the daemon sends for a batch it cannot use.
    pub fn hold(
        &mut self,
        earliest_activation_ns: u64,
        measured: &RawState,
        out: &mut SetpointTrajectory,
    ) -> Result<SmoothingReport, SmoothingError> {
        let (activation, start) = self.switch_point(earliest_activation_ns, measured);
        self.targets.n_targets = 0;
        let mut report = self
            .generator
            .generate(&start, &self.targets, activation, out)?;
        report.activation_pushed_ns = activation.saturating_sub(earliest_activation_ns);
        Ok(report)
    }

    /// The commanded state at `t_ns` of the last planned trajectory (`None` before the first).
    pub fn commanded_state_at(&self, t_ns: u64) -> Option<CommandedState> {
        self.generator.commanded_state_at(t_ns)
    }

    /// The smoother (limits, configuration).
    pub fn generator(&self) -> &SetpointGenerator {
        &self.generator
    }

    /// Forgets the previous trajectory: the next plan starts at rest from the measured state.
    pub fn reset(&mut self) {
        self.generator.reset();
    }

    /// The next plan continues `to`, the trajectory planned before the last one, instead of the
    /// last ([`SetpointGenerator::rewind`]); false when `to` is not that one.
    pub fn rewind(&mut self, to: &SetpointTrajectory) -> bool {
        self.generator.rewind(to)
    }
}
