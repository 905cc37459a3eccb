//! The robot-side conversions the planner needs for whichever candidate it executes: the
//! WM actions that go into the history, and the setpoint trajectory the control loop follows.
//! Implemented over the `adapters` crate by [`super::weaver::AdapterExecutor`].

use shm_types::limits::STATE_DIM;
use shm_types::{CandidateBatch, SetpointTrajectory};

use super::layout::ADAPTER_FRAMES;

/// Converts a chosen candidate into what is executed and remembered.
pub trait ChunkExecutor {
    /// Normalised WM actions `[5][8]` of `candidate`, starting from the raw `start_state`.
    fn wm_actions(
        &mut self,
        batch: &CandidateBatch,
        candidate: usize,
        start_state: &[f32; STATE_DIM],
        out: &mut [[f32; STATE_DIM]; ADAPTER_FRAMES],
    ) -> Result<(), String>;

    /// Setpoints for executing `candidate`, activated at `activation_ns`, continuous with the
    /// previously issued trajectory.
    fn trajectory(
        &mut self,
        batch: &CandidateBatch,
        candidate: usize,
        start_state: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    ) -> Result<(), String>;

    /// A trajectory that holds the current commanded position from `activation_ns` (used when
    /// the batch itself is unusable).
    fn hold(
        &mut self,
        start_state: &[f32; STATE_DIM],
        activation_ns: u64,
        out: &mut SetpointTrajectory,
    );

    /// Period of the setpoints this executor writes [ns]; the daemon validates its own
    /// trajectories on this grid.
    fn setpoint_period_ns(&self) -> u64 {
        1_000_000
    }

    /// Forgets the previous trajectory: the next one starts at rest from the state it is given
    /// (the plugin refused or stopped executing the previous one). Executors that do not chain
    /// need nothing.
    fn forget_previous(&mut self) {}
}
