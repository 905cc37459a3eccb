//! The arm's limits and the one check against them, shared by every layer that produces or
//! accepts setpoints (the plugin before activation, the motion code's guard, the daemon before
//! publishing).
//!
//! * [`limits`]: the Franka Panda joint limits and the scaled limits the smoother plans with.
//! * [`join`]: what a trajectory joins (the commanded history, the start-offset blend) and the
//!   position the loop executes at each sample.
//! * [`safety`]: the trajectory validator (positions, finite-difference velocity, acceleration
//!   and jerk, join, end at rest) and the `RefusalReason` codes.

pub mod join;
pub mod limits;
pub mod safety;
