//! The planner's decision logic, shared by weaverd (`daemon`) and the offline tools
//! (`weaver-audit replay`, the reach world's base policy): what a decision computes from its
//! inputs, without the daemon's I/O, scheduling or logger.
//!
//! * [`layout`] — the shapes of one decision and every compile-time capacity, state normalisation;
//! * [`alignment`] — which WM action feeds which frame slot, and the imagination call for each;
//! * [`choice`] — which scored candidate a decision executes, and why;
//! * [`schedule`] — the decision record's schedule codes;
//! * [`executor`] — a chosen candidate's WM actions and setpoints (adapter, command model, smoother);
//! * [`replay`] — re-running the model and the choice rule on a logged decision;
//! * [`cuda`] — the model as `weaver-cuda` sees it (dimensions, tensors, device setup).

pub mod alignment;
pub mod choice;
pub mod cuda;
pub mod executor;
pub mod layout;
pub mod replay;
pub mod schedule;
