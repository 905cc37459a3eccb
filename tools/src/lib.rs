//! Library side of the command-line tools (shared by the binaries in `src/bin/` and their tests).

pub mod audit;
pub mod harness;
pub mod progress;
pub mod reach;
pub mod sim;
pub mod stress;
