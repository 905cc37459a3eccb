//! The planner: context, per-batch cycle, deadlines, decisions.
//!
//! The I/O thread ([`crate::io`]) feeds messages into [`cycle::Planner`], which owns the context
//! ring, the pending batches and the handoff to the compute thread, and emits decisions through
//! a [`outbox::DecisionSink`] on time whatever the compute does. What a decision computes from its
//! inputs (layout and capacities, action alignment, choice rule, executor, replay) is the
//! `weaver-decision` crate, shared with the offline tools.

pub mod activation;
mod admission;
pub mod answer;
pub mod backend;
mod collect;
pub mod context;
pub mod cuda;
pub mod cycle;
mod deadline;
pub mod executed;
pub mod handoff;
pub mod intake;
mod log_limit;
pub mod outbox;
mod pending;
pub mod rejoin;
pub mod scheduler;
pub mod self_check;
pub mod sequence;
mod shutdown;
mod staging;
pub mod weaver;
