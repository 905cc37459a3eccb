//! Library side of the command-line tools (shared by the binaries in `src/bin/` and their tests).

pub mod audit;
pub mod cpuload;
#[cfg(feature = "cuda")]
pub mod cuda;
pub mod harness;
pub mod peak;
pub mod progress;
pub mod reach;
pub mod reference;
pub mod sim;
pub mod status_view;
pub mod stress;

/// Makes `log_dir` a demo run's own log folder: creates it and removes the `*.mcap` files an
/// earlier run left there (the demo's summary and the README's replay read the whole folder, and
/// would take them for part of this run). Returns how many were removed.
pub fn fresh_log_dir(log_dir: &std::path::Path) -> Result<usize, String> {
    let err = |e: std::io::Error| format!("{}: {e}", log_dir.display());
    std::fs::create_dir_all(log_dir).map_err(err)?;
    let mut removed = 0;
    for entry in std::fs::read_dir(log_dir).map_err(err)?.flatten() {
        if entry.path().extension().is_some_and(|x| x == "mcap") {
            std::fs::remove_file(entry.path()).map_err(err)?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// What `--backend cuda` says in a build without the `cuda` feature (exit code 2).
pub const CUDA_NOT_BUILT: &str = "--backend cuda is not in this build: rebuild with \
     `cargo build --release -p tools --features cuda` (needs no CUDA toolkit; running needs an \
     NVIDIA GPU, its driver and the CUDA 12 runtime libraries)";

/// `--backend` of weaver-golden and weaver-bench.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// The CPU port.
    Cpu,
    /// The CUDA backend (feature `cuda`).
    Cuda,
}

impl Backend {
    /// Parse `cpu` / `cuda`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda),
            other => Err(format!("unknown backend {other:?} (expected cpu or cuda)")),
        }
    }
}
