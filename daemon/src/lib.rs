//! weaverd: the WEAVER planner daemon.
//!
//! * [`model`] — the WEAVER world model (dynamics transformer, sampler, reward and critic heads)
//!   on CPU, with a preallocated workspace;
//! * [`planner`] — context ring, per-batch cycle, deadline scheduling, decisions;
//! * [`io`] — the iceoryx2 I/O thread;
//! * [`log`] — the MCAP decision logger.

pub mod app;
pub mod config;
pub mod io;
pub mod log;
pub mod model;
pub mod observer;
pub mod planner;
