//! A window on every Ruckig plan the smoother makes, for cross-checks against a reference
//! implementation (`tests/ruckig_cross_check.rs` compares each one with the official Ruckig): the
//! exact input — interface, synchronisation, discretisation, minimum duration, limits — is what
//! the smoother configured, not a copy of it in a test that could drift from it.

use rsruckig::prelude::{InputParameter, RuckigResult, Trajectory};
use shm_types::limits::ARM_JOINTS;

/// One `calculate` call of the smoother and its outcome.
pub struct PlannedSegment<'a> {
    /// What the smoother passed to Ruckig.
    pub input: &'a InputParameter<ARM_JOINTS>,
    /// `None` when rsruckig returned an error.
    pub result: Option<&'a RuckigResult>,
    /// The profile (meaningful only when `result` is `Working`/`Finished`).
    pub trajectory: &'a Trajectory<ARM_JOINTS>,
    /// The Ruckig control cycle [s] (the discretisation step).
    pub delta_time_s: f64,
}

/// Called after every plan; `Send + Sync` so that the generator stays both.
pub type PlanObserver = Box<dyn FnMut(&PlannedSegment<'_>) + Send + Sync>;
