//! weaverd: the WEAVER planner daemon.
//!
//! The world model it runs is the `weaver-model` crate (`daemon/model`).
//!
//! * [`planner`] — context ring, per-batch cycle, deadline scheduling, decisions;
//! * [`io`] — the iceoryx2 I/O thread;
//! * [`log`] — the MCAP decision logger.

pub mod app;
pub mod config;
pub mod io;
pub mod log;
pub mod observer;
pub mod planner;
