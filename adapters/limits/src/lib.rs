//! The arm's limits and the one check against them, shared by every layer that produces or
//! accepts setpoints (the plugin before activation, the motion code's guard, the daemon before
//! publishing).
//!
//! * [`limits`]: the Franka Panda joint limits and the scaled limits the smoother plans with.
//! * [`safety`]: the trajectory validator (positions, finite-difference velocity, acceleration
//!   and jerk, join, end at rest) and the `RefusalReason` codes.

pub mod limits;
pub mod safety;
