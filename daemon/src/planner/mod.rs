//! The planner: context, per-batch cycle, deadlines, decisions.
//!
//! The I/O thread ([`crate::io`]) feeds messages into [`cycle::Planner`], which owns the context
//! ring, the pending batches and the handoff to the compute thread, and emits decisions through
//! a [`outbox::DecisionSink`] on time whatever the compute does.

mod admission;
pub mod alignment;
pub mod backend;
pub mod choice;
mod collect;
pub mod context;
pub mod cycle;
mod deadline;
pub mod executor;
pub mod handoff;
pub mod intake;
pub mod layout;
pub mod outbox;
mod pending;
pub mod replay;
pub mod scheduler;
pub mod self_check;
pub mod sequence;
mod staging;
pub mod weaver;
