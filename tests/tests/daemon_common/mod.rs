//! The daemon process tests' inputs, waits and start-up: one daemon per test, one test at a time.
#![allow(dead_code)] // each test binary uses a different part of this module

use std::time::Duration;

use shm_types::services::{monotonic_ns, WeaverIpc};
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, LatentFrame, Status, TaskEmbedding};
use tests::{scratch_dir, spawn_daemon, Client, Proc};
use tools::sim::synth::{fill_batch, fill_frame, fill_task, FrameLayout, HOME_Q_RAD};

pub const TASK_DIM: usize = 32;
pub const INSTRUCTION: u64 = 11;
pub const SEED: u64 = 99;

pub fn frame(seq: u64) -> Box<LatentFrame> {
    let mut f = LatentFrame::boxed_zeroed();
    let mut q = HOME_Q_RAD;
    q[0] += 0.01 * seq as f64; // distinct states per frame
    fill_frame(
        &mut f,
        FrameLayout::default(),
        SEED,
        seq,
        monotonic_ns(),
        &q,
        0.1 * seq as f64,
    );
    f
}

pub fn task() -> Box<TaskEmbedding> {
    let mut t = TaskEmbedding::boxed_zeroed();
    fill_task(
        &mut t,
        1,
        INSTRUCTION,
        "stack the blocks",
        TASK_DIM,
        monotonic_ns(),
    );
    t
}

pub fn batch(
    seq: u64,
    frame_seq: u64,
    candidates: usize,
    deadline_in: Duration,
) -> Box<CandidateBatch> {
    let mut b = CandidateBatch::boxed_zeroed();
    let now = monotonic_ns();
    fill_batch(
        &mut b,
        seq,
        frame_seq,
        INSTRUCTION,
        candidates,
        15,
        now + deadline_in.as_nanos() as u64,
        now,
        &HOME_Q_RAD,
        SEED,
    );
    b
}

/// Waits until the daemon's status satisfies `done` and returns it. The bound turns a hang into a
/// failure; nothing is asserted about how long it took.
pub fn wait_status(client: &Client, what: &str, done: impl Fn(&Status) -> bool) -> Status {
    let end = std::time::Instant::now() + Duration::from_secs(120);
    loop {
        if let Some(s) = client.latest_status(Duration::from_millis(200)) {
            if done(&s) {
                return s;
            }
        }
        assert!(
            std::time::Instant::now() < end,
            "daemon status never showed {what}"
        );
    }
}

/// Publishes task + frames `first..=last` (the frame buffer holds 4) and waits until the daemon
/// has taken all of them (`frames` counted by a daemon started `already` frames ago).
pub fn send_frames(client: &Client, first: u64, last: u64, already: u64) {
    client.send_task(&task());
    for seq in first..=last {
        client.send_frame(&frame(seq));
    }
    let n = already + last + 1 - first;
    wait_status(client, "the frames and the task taken", |s| {
        s.frames_received >= n && s.tasks_received >= 1
    });
}

/// Publishes task + frames 1..=n and waits until the daemon has taken them.
pub fn send_context(client: &Client, frames: u64) {
    send_frames(client, 1, frames, 0);
}

/// Each test runs its own daemon; run them one at a time so one test's compute does not eat the
/// others' deadline margins on a 2-core machine.
pub static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

pub fn start(label: &str, extra: &[&str]) -> (WeaverIpc, Client, Proc) {
    start_as(label, extra, Client::open)
}

/// [`start`] with the test's client opened by `open` ([`Client::watch`] when another process
/// publishes the inputs: each stream admits one publisher).
pub fn start_as(
    label: &str,
    extra: &[&str],
    open: fn(&WeaverIpc) -> Client,
) -> (WeaverIpc, Client, Proc) {
    let ipc = WeaverIpc::unique_for_test(label);
    let client = open(&ipc);
    let dir = scratch_dir(label);
    let daemon = spawn_daemon(&ipc.domain, &dir, "weaverd", extra);
    assert!(
        client.wait_for_daemon(Duration::from_secs(60)),
        "daemon did not come up: {}",
        daemon.stderr()
    );
    (ipc, client, daemon)
}
