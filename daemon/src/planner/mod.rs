//! The planner: context, per-batch cycle, deadlines, decisions.
//!
//! The I/O thread ([`crate::io`]) feeds messages into [`cycle::Planner`], which owns the context
//! ring, the pending batches and the handoff to the compute thread, and emits decisions through
//! a [`cycle::DecisionSink`] on time whatever the compute does.

pub mod alignment;
pub mod backend;
pub mod context;
pub mod cuda;
pub mod cycle;
pub mod executor;
pub mod handoff;
pub mod layout;
pub mod outbox;
pub mod replay;
pub mod scheduler;
pub mod self_check;
pub mod weaver;
