//! The robot side of the weaver planner: everything between a chosen candidate chunk and the
//! robot's 1 kHz control loop.
//!
//! * [`adapter`]: the reference action adapter (15 Hz joint-velocity chunk → predicted joint and
//!   gripper trajectory → normalised 5 Hz world-model actions and states), batched over B.
//! * [`golden`]: checks the adapter against the reference fixture.
//! * [`limits`]: Franka Panda joint limits and the scaled limits we plan with.
//!
//! Daemon entry points:
//! 1. `ActionAdapter::convert_batch(&batch, &RawState { q_rad, gripper }, &mut AdapterOutput)` →
//!    `out.candidate_actions_norm(b)` / `candidate_states_norm(b)` are `[5][8]` per candidate.
// weaver-golden: for an adapter fixture dir call `adapters::golden::check_adapter_fixture(dir, weights)`.

pub mod adapter;
pub mod command;
pub mod golden;
pub mod limits;
pub mod plugin;
pub mod smoothing;
