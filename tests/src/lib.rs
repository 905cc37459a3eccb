//! Helpers for the cross-process tests: locate the built programs and assets, run `weaverd` and
//! `weaver-sim` as real child processes in an isolated iceoryx2 domain, and talk to the daemon
//! from the test process over real iceoryx2 services.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use daemon::planner::outbox::DecisionSink;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shm_types::services::{Stream, WeaverIpc};
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, LatentFrame, PlanDecision, Status, TaskEmbedding};

pub mod reach_diagnose;

pub type Svc = ipc::Service;

/// An in-process [`DecisionSink`] (stands in for the iceoryx2 publisher): stamps each decision
/// as the daemon's port does and copies it into one preallocated buffer (no allocation).
pub struct LastDecision {
    /// The newest decision published.
    pub last: Box<PlanDecision>,
    /// Decisions published so far.
    pub published: usize,
}

impl LastDecision {
    pub fn new() -> Self {
        Self {
            last: PlanDecision::boxed_zeroed(),
            published: 0,
        }
    }
}

impl Default for LastDecision {
    fn default() -> Self {
        Self::new()
    }
}

impl DecisionSink for LastDecision {
    fn publish(&mut self, d: &mut PlanDecision) -> Option<u64> {
        let now = shm_types::services::monotonic_ns();
        d.published_ns = now;
        d.header.stamp_ns = now;
        *self.last = *d;
        self.published += 1;
        Some(now)
    }
}

/// The workspace root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// `tools/assets` (tiny model, adapter weights, daemon config).
pub fn assets() -> PathBuf {
    repo_root().join("tools/assets")
}

pub use tools::harness::Proc;

/// A built program of the workspace (`target/<profile>/<name>`), next to the test executable.
pub fn program(name: &str) -> PathBuf {
    tools::harness::sibling_program(name).unwrap_or_else(|| {
        panic!(
            "{name} is not built; run `cargo build --workspace --bins` first (tools/test.sh does)"
        )
    })
}

/// A scratch directory under `target/test-tmp/<label>-<pid>-<n>`, emptied first.
pub fn scratch_dir(label: &str) -> PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let dir = repo_root().join("target/test-tmp").join(format!(
        "{label}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Starts `weaverd` on the tiny model in `domain` with extra CLI arguments.
pub fn spawn_daemon(domain: &str, dir: &Path, label: &str, extra: &[&str]) -> Proc {
    let mut args = vec![
        "--config".to_string(),
        assets().join("weaverd-tiny.toml").display().to_string(),
        "--domain".into(),
        domain.into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    Proc::spawn(&program("weaverd"), &args, dir, label)
}

/// The test process as camera, instruction source and policy, plus a decision subscriber.
/// Each stream admits one publisher process, so a test that runs another publisher (weaver-sim)
/// watches with [`Client::watch`] instead.
pub struct Client {
    pub ipc: WeaverIpc,
    _node: Node<Svc>,
    inputs: Option<Inputs>,
    decisions: Subscriber<Svc, PlanDecision, ()>,
    decisions_ev: Listener<Svc>,
    status: Subscriber<Svc, Status, ()>,
}

/// The publishers of a [`Client`] that feeds the daemon.
struct Inputs {
    frames: Publisher<Svc, LatentFrame, ()>,
    frames_ev: Notifier<Svc>,
    tasks: Publisher<Svc, TaskEmbedding, ()>,
    tasks_ev: Notifier<Svc>,
    batches: Publisher<Svc, CandidateBatch, ()>,
    batches_ev: Notifier<Svc>,
}

impl Client {
    /// Publishes frames, tasks and batches and watches decisions and status.
    pub fn open(ipc: &WeaverIpc) -> Client {
        Self::build(ipc, true)
    }

    /// Only watches decisions and status (another process publishes the inputs).
    pub fn watch(ipc: &WeaverIpc) -> Client {
        Self::build(ipc, false)
    }

    fn build(ipc: &WeaverIpc, publish: bool) -> Client {
        let node = ipc.node::<Svc>("test-client").expect("node");
        let notifier = |s| ipc.notifier(&node, s).expect("notifier");
        let inputs = publish.then(|| Inputs {
            frames: ipc
                .publisher(&node, Stream::Frames)
                .expect("frames publisher"),
            frames_ev: notifier(Stream::Frames),
            tasks: ipc.publisher(&node, Stream::Task).expect("task publisher"),
            tasks_ev: notifier(Stream::Task),
            batches: ipc
                .publisher(&node, Stream::Batches)
                .expect("batches publisher"),
            batches_ev: notifier(Stream::Batches),
        });
        Client {
            inputs,
            decisions: ipc
                .subscriber(&node, Stream::Decisions)
                .expect("decisions subscriber"),
            decisions_ev: ipc
                .listener(&node, Stream::Decisions)
                .expect("decisions listener"),
            status: ipc
                .subscriber(&node, Stream::Status)
                .expect("status subscriber"),
            ipc: ipc.clone(),
            _node: node,
        }
    }

    fn inputs(&self) -> &Inputs {
        self.inputs
            .as_ref()
            .expect("a Client::watch does not publish")
    }

    pub fn send_frame(&self, frame: &LatentFrame) {
        let p = self.inputs();
        let mut s = p.frames.loan_uninit().expect("loan");
        *LatentFrame::zeroed_in(s.payload_mut()) = *frame;
        unsafe { s.assume_init() }.send().expect("send");
        p.frames_ev.notify().expect("notify");
    }

    pub fn send_task(&self, task: &TaskEmbedding) {
        let p = self.inputs();
        p.tasks.send_copy(*task).expect("send");
        p.tasks_ev.notify().expect("notify");
    }

    pub fn send_batch(&self, batch: &CandidateBatch) {
        let p = self.inputs();
        let mut s = p.batches.loan_uninit().expect("loan");
        *CandidateBatch::zeroed_in(s.payload_mut()) = *batch;
        unsafe { s.assume_init() }.send().expect("send");
        p.batches_ev.notify().expect("notify");
    }

    /// Waits for the next decision (boxed copy), up to `timeout`.
    pub fn next_decision(&self, timeout: Duration) -> Option<Box<PlanDecision>> {
        let end = Instant::now() + timeout;
        loop {
            if let Ok(Some(s)) = self.decisions.receive() {
                let mut d = PlanDecision::boxed_zeroed();
                *d = *s;
                return Some(d);
            }
            let now = Instant::now();
            if now >= end {
                return None;
            }
            let _ = self
                .decisions_ev
                .timed_wait(|_| {}, (end - now).min(Duration::from_millis(50)));
        }
    }

    /// The latest status the daemon published, waiting up to `timeout` for one.
    pub fn latest_status(&self, timeout: Duration) -> Option<Status> {
        let end = Instant::now() + timeout;
        let mut latest = None;
        loop {
            while let Ok(Some(s)) = self.status.receive() {
                latest = Some(*s);
            }
            if latest.is_some() || Instant::now() >= end {
                return latest;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits until the daemon's services are up (its first status), up to `timeout`.
    pub fn wait_for_daemon(&self, timeout: Duration) -> bool {
        self.latest_status(timeout).is_some()
    }
}
