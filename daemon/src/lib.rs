//! weaverd: the WEAVER planner daemon.
//!
//! The world model it runs is the `weaver-model` crate (`daemon/model`), the decision log it
//! writes the `weaver-log` crate (`daemon/log`); this crate starts the logger thread.
//!
//! * [`planner`] — context ring, per-batch cycle, deadline scheduling, decisions;
//! * [`io`] — the iceoryx2 I/O thread.

pub mod app;
pub mod config;
pub mod cpus;
pub mod io;
pub mod observer;
pub mod planner;
pub mod provenance;
