//! `weaver-flood`: a broken peer for the cross-process tests. It takes the publisher port of one
//! input stream and publishes zeroed (bad-magic) messages as fast as it can until killed or
//! `--seconds` have passed: what a crashed-loop tool or a second policy instance does to a stream.
//!
//! Prints `flooding` once its port exists. Exits 3 when the stream refuses it its port
//! (`PublisherTaken`, printed on stderr), 2 on any other setup error, 0 at the end.
//!
//! `cargo run -p tests --bin weaver-flood -- --domain D --stream batches --seconds 10`

use std::io::Write;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{Parser, ValueEnum};
use iceoryx2::prelude::*;
use shm_types::services::{IpcSetupError, Stream, WeaverIpc};
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, LatentFrame};

type Svc = ipc::Service;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Flooded {
    Batches,
    Frames,
}

#[derive(Debug, Parser)]
#[command(name = "weaver-flood", about = "Floods one input stream (test helper)")]
struct Cli {
    #[arg(long)]
    domain: String,
    #[arg(long, value_enum)]
    stream: Flooded,
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
}

fn flood<T: WireMessage + ZeroCopySend + core::fmt::Debug>(
    ipc: &WeaverIpc,
    stream: Stream,
    seconds: f64,
) -> ExitCode {
    let node = match ipc.node::<Svc>("weaver-flood") {
        Ok(n) => n,
        Err(e) => {
            eprintln!("weaver-flood: {e}");
            return ExitCode::from(2);
        }
    };
    let publisher = match ipc.publisher::<Svc, T>(&node, stream) {
        Ok(p) => p,
        Err(e @ IpcSetupError::PublisherTaken(_)) => {
            eprintln!("weaver-flood: {e}");
            return ExitCode::from(3);
        }
        Err(e) => {
            eprintln!("weaver-flood: {e}");
            return ExitCode::from(2);
        }
    };
    let notifier = match ipc.notifier(&node, stream) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("weaver-flood: {e}");
            return ExitCode::from(2);
        }
    };
    println!("flooding");
    let _ = std::io::stdout().flush();
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let mut sent = 0u64;
    while Instant::now() < end {
        let Ok(mut sample) = publisher.loan_uninit() else {
            continue;
        };
        T::zeroed_in(sample.payload_mut());
        // SAFETY: zeroed_in wrote the whole payload.
        if unsafe { sample.assume_init() }.send().is_ok() {
            sent += 1;
        }
        let _ = notifier.notify();
    }
    println!("sent {sent}");
    ExitCode::SUCCESS
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let ipc = match WeaverIpc::new(&cli.domain) {
        Ok(ipc) => ipc,
        Err(e) => {
            eprintln!("weaver-flood: {e}");
            return ExitCode::from(2);
        }
    };
    match cli.stream {
        Flooded::Batches => flood::<CandidateBatch>(&ipc, Stream::Batches, cli.seconds),
        Flooded::Frames => flood::<LatentFrame>(&ipc, Stream::Frames, cli.seconds),
    }
}
