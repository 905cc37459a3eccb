//! The wire contract of the weaver planner.
//!
//! Every process of the system (camera encoder, policy, planner daemon, control-loop plugin,
//! simulator, audit tools, Python and C peers) exchanges exactly these `#[repr(C)]` messages over
//! iceoryx2 shared memory. They are fixed-size so a publisher's pool is sized once, and every field
//! is a fixed-width integer or float (no Rust enums, no implicit padding) so C and Python `ctypes`
//! mirrors lay them out identically; `weaver_shm_types.h` and `tools/python/weaver_client.py` are
//! checked against these definitions by tests.
//!
//! Conventions:
//! * time is `CLOCK_MONOTONIC` nanoseconds (`*_ns`), one clock for every process on the host;
//! * joint positions are radians, velocities rad/s, gripper closedness is 0 (open) … 1 (closed);
//! * multi-dimensional arrays are flattened row-major; each field's doc gives its logical shape
//!   (e.g. `latents: [views][tokens][features]`) and the count fields that bound the valid part;
//! * every message starts with a [`MessageHeader`] and has a `validate()` that must pass before
//!   any other field is read.

#![warn(missing_docs)]
// Units are written in brackets (`[ns]`, `[rad]`), which rustdoc would take for links.
#![allow(rustdoc::broken_intra_doc_links)]

pub mod batch;
pub mod decision;
pub mod error;
pub mod frame;
pub mod header;
pub mod ipc_checks;
pub mod limits;
pub mod robot;
pub mod services;
pub mod status;
pub mod task;
pub mod wire;

pub use batch::CandidateBatch;
pub use decision::{DecisionReason, PlanDecision, SetpointTrajectory};
pub use error::ValidationError;
pub use frame::LatentFrame;
pub use header::{MessageHeader, MessageKind, SequenceTracker};
pub use robot::RobotState;
pub use services::{ServiceNames, WeaverIpc};
pub use status::{DaemonState, LogState, Status};
pub use task::TaskEmbedding;
pub use wire::WireMessage;
