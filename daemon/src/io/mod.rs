//! The I/O thread: owns every iceoryx2 port (they are `!Send`), sleeps on one wait set of event
//! listeners (never busy-spins), drains all inputs on each wake-up (latest-wins state, every
//! frame and batch), drives the [`Planner`] and publishes decisions and status.
//!
//! Pitfalls handled (see `reference/iceoryx2.md`): explicit config per domain; dead nodes of
//! crashed peers cleaned at start; safe-overflow services so a slow or dead subscriber never blocks
//! a publisher; every listener drained on each wake-up (otherwise the wait set spins);
//! SIGINT/SIGTERM handlers installed after the ports exist (iceoryx2 installs its own on first
//! shared-memory creation and would swallow them).

pub mod root;
pub mod signals;

use core::sync::atomic::{AtomicBool, Ordering};
use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::services::{monotonic_ns, Stream, WeaverIpc};
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, LatentFrame, PlanDecision, RobotState, Status, TaskEmbedding};

use crate::planner::cycle::Planner;
use crate::planner::outbox::{DecisionObserver, DecisionSink};
use weaver_decision::executor::ChunkExecutor;

type Svc = ipc::Service;

/// Error while opening the daemon's ports.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct IoError(pub String);

fn io_err(what: &str, e: impl core::fmt::Debug) -> IoError {
    IoError(format!("{what}: {e:?}"))
}

/// Everything the logger sees besides decisions. Implementations must not block.
pub trait IoObserver: DecisionObserver {
    fn on_frame(&mut self, frame: &LatentFrame);
    fn on_task(&mut self, task: &TaskEmbedding);
    fn on_robot_state(&mut self, state: &RobotState);
    fn on_status(&mut self, status: &Status);
    fn on_rejection(&mut self, stream: Stream, error: &shm_types::ValidationError);
    /// Records the logger lost so far, queue full or I/O failure (`Status::log_records_dropped`).
    fn log_records_dropped(&self) -> u64;
    /// What the decision log is doing now (`Status::log_state`); `Off` without a logger.
    fn log_state(&self) -> shm_types::LogState {
        shm_types::LogState::Off
    }
}

/// Name of the daemon-internal event the compute thread raises when a job is done.
pub fn compute_done_service(ipc: &WeaverIpc) -> String {
    format!("weaver/{}/daemon/compute_done", ipc.domain)
}

/// Opens (or creates) the compute-done event service, with the streams' wake-up settings and
/// checked like theirs: it lives in the domain's namespace, where a peer could have created it
/// first (with a deadline, every notify logs a missed deadline; with notifier created/dropped
/// events, the I/O thread wakes for nothing).
pub fn compute_done_event(
    ipc: &WeaverIpc,
    node: &Node<Svc>,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, IoError> {
    ipc.internal_event_service(node, &compute_done_service(ipc))
        .map_err(|e| IoError(format!("compute event service: {e}")))
}

/// Creates the compute thread's notifier (call on the compute thread: ports are `!Send`).
/// Returns a closure that wakes the I/O thread.
pub fn compute_done_notifier(ipc: &WeaverIpc) -> Result<Box<dyn FnMut()>, IoError> {
    let node = ipc
        .node::<Svc>("weaverd-compute")
        .map_err(|e| io_err("compute node", e))?;
    let service = compute_done_event(ipc, &node)?;
    let notifier = service
        .notifier_builder()
        .create()
        .map_err(|e| io_err("compute notifier", e))?;
    Ok(Box::new(move || {
        let _keep_node_alive = &node;
        let _ = notifier.notify();
    }))
}

struct DecisionPort {
    publisher: Publisher<Svc, PlanDecision, ()>,
    notifier: Notifier<Svc>,
    send_failures: u64,
}

impl DecisionSink for DecisionPort {
    fn publish(&mut self, decision: &mut PlanDecision) -> Option<u64> {
        let mut sample = match self.publisher.loan_uninit() {
            Ok(s) => s,
            Err(_) => {
                self.send_failures += 1;
                return None;
            }
        };
        let now = monotonic_ns();
        decision.header.stamp_ns = now;
        decision.published_ns = now;
        // One 131 KB copy straight into shared memory (no zeroing first, no stack temporary).
        // SAFETY: `decision` is a valid PlanDecision and the loaned slot is exactly one of them.
        unsafe {
            core::ptr::copy_nonoverlapping(
                decision as *const PlanDecision,
                sample.payload_mut().as_mut_ptr(),
                1,
            )
        };
        // SAFETY: the payload was fully written above.
        let sample = unsafe { sample.assume_init() };
        if sample.send().is_err() {
            self.send_failures += 1;
            return None;
        }
        let _ = self.notifier.notify();
        Some(now)
    }
}

fn origin_of(id: u128) -> u64 {
    (id as u64) ^ ((id >> 64) as u64)
}

/// Every iceoryx2 port the serve loop uses, opened before anything else of the run starts
/// (the decision log among it): a daemon refused a port (another weaverd already serves the
/// domain: `PublisherTaken`) then fails before it has written a log session of its own.
pub struct ServePorts {
    ctx: ContextPorts,
    batches: Subscriber<Svc, CandidateBatch, ()>,
    decisions: DecisionPort,
    status_pub: Publisher<Svc, Status, ()>,
    status_notifier: Notifier<Svc>,
    /// frames, task, batches, robot state, compute done.
    listeners: Vec<Listener<Svc>>,
}

impl ServePorts {
    pub fn open(ipc: &WeaverIpc, node: &Node<Svc>) -> Result<Self, IoError> {
        let port = |e: shm_types::services::IpcSetupError| IoError(e.to_string());
        // The one publisher port a second daemon cannot get comes first: it fails before it
        // has subscribed anywhere.
        let decisions = DecisionPort {
            publisher: ipc.publisher(node, Stream::Decisions).map_err(port)?,
            notifier: ipc.notifier(node, Stream::Decisions).map_err(port)?,
            send_failures: 0,
        };
        let status_pub = ipc.publisher(node, Stream::Status).map_err(port)?;
        let status_notifier = ipc.notifier(node, Stream::Status).map_err(port)?;
        let ctx = ContextPorts {
            frames: ipc.subscriber(node, Stream::Frames).map_err(port)?,
            tasks: ipc.subscriber(node, Stream::Task).map_err(port)?,
            robot: ipc.subscriber(node, Stream::RobotState).map_err(port)?,
        };
        let batches = ipc.subscriber(node, Stream::Batches).map_err(port)?;
        let mut listeners = Vec::with_capacity(5);
        for stream in [
            Stream::Frames,
            Stream::Task,
            Stream::Batches,
            Stream::RobotState,
        ] {
            listeners.push(ipc.listener(node, stream).map_err(port)?);
        }
        let compute_done = compute_done_event(ipc, node)?
            .listener_builder()
            .create()
            .map_err(|e| io_err("compute listener", e))?;
        listeners.push(compute_done);
        Ok(Self {
            ctx,
            batches,
            decisions,
            status_pub,
            status_notifier,
            listeners,
        })
    }
}

/// Serves until `stop` is raised (signal handler or caller). Returns the final status.
pub fn serve<E: ChunkExecutor>(
    ports: ServePorts,
    planner: &mut Planner<E>,
    observer: &mut dyn IoObserver,
    status_period_ns: u64,
    stop: &AtomicBool,
) -> Result<Status, IoError> {
    let ServePorts {
        ctx,
        batches,
        mut decisions,
        status_pub,
        status_notifier,
        listeners,
    } = ports;

    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| io_err("waitset", e))?;
    let mut guards = Vec::with_capacity(listeners.len());
    for l in &listeners {
        guards.push(
            waitset
                .attach_notification(l)
                .map_err(|e| io_err("attach", e))?,
        );
    }
    // Ports exist: take SIGINT/SIGTERM back from iceoryx2's capture handler, and release a stop
    // held since the daemon began creating them (`app::run`).
    signals::install_and_release();
    // Publish a first status so peers see the daemon.
    let mut next_status_ns = monotonic_ns();
    let mut status_failures = 0u64;
    let mut inbox = Inbox::new();
    let mut batch = CandidateBatch::boxed_zeroed();
    // A drain stopped at its cap last round: samples are still queued, so do not wait.
    let mut backlog = false;
    let mut fault_exit = None;

    while !stop.load(Ordering::Relaxed) && !signals::requested() {
        let now = monotonic_ns();
        let wake_ns = planner
            .next_wake_ns(now)
            .min(next_status_ns.saturating_sub(now))
            .min(100_000_000);
        if wake_ns > 0 && !backlog {
            match split_wait(wake_ns) {
                // Readiness only; everything is drained below regardless of which listener
                // fired.
                Wait::Ready(timeout) => {
                    let _ = waitset.wait_and_process_once_with_timeout(
                        |_| CallbackProgression::Continue,
                        timeout,
                    );
                }
                Wait::Sleep(rest) => std::thread::sleep(rest),
            }
        }
        for l in &listeners {
            let _ = l.try_wait(|_| {});
        }
        // Every message is copied out of shared memory before it is validated or used: the
        // publisher's process still maps the sample and could rewrite it between our check and
        // our use. Fixed-size copies into preallocated buffers (no allocation).
        backlog = drain_context(&ctx, planner, &mut decisions, observer, &mut inbox);
        let mut context_backlog = false;
        let drained = receive_each(&batches, &mut batch, |batch, origin| {
            // What the batch's publisher sent before it (its frame, task, robot state) is
            // visible now that the batch is: take it first. Without this, a frame published
            // between the drain above and this batch (the I/O thread preempted there) left the
            // batch without its frame: fallback_no_context.
            context_backlog |= drain_context(&ctx, planner, &mut decisions, observer, &mut inbox);
            let now = monotonic_ns();
            if let Err(e) = planner.on_batch(batch, origin, now, &mut decisions, observer) {
                observer.on_rejection(Stream::Batches, &e);
            }
            // A refused batch runs no planner cycle: a burst of them must not hold back a
            // fallback that came due meanwhile.
            serve_due(planner, &mut decisions, observer);
        });
        backlog |= context_backlog || drained == Drained::Capped;
        if drained == Drained::Failed {
            planner.status_mut().receive_errors += 1;
        }
        planner.pump(monotonic_ns(), &mut decisions, observer);
        let now = monotonic_ns();
        let faults = planner.consecutive_compute_faults();
        let hung = planner.compute_hung();
        if now >= next_status_ns || faults >= MAX_CONSECUTIVE_COMPUTE_FAULTS || hung {
            let status = planner.status_mut();
            status.log_records_dropped = observer.log_records_dropped();
            status.log_state = observer.log_state() as u32;
            status.send_failures = decisions.send_failures + status_failures;
            if !publish_status(&status_pub, &status_notifier, status, now) {
                status_failures += 1;
            }
            observer.on_status(&planner.status());
            next_status_ns = now + status_period_ns;
        }
        if faults >= MAX_CONSECUTIVE_COMPUTE_FAULTS || hung {
            // Every batch of the last few got a fallback, or the compute thread no longer
            // ends its jobs: the compute side is broken, not the input. Answer what is
            // accepted, then exit non-zero so a supervisor restarts us.
            fault_exit = Some(if hung {
                "the compute thread stopped responding to cancels".to_string()
            } else {
                format!("the compute thread panicked on {faults} batches in a row")
            });
            break;
        }
    }
    answer_before_exit(planner, &batches, &mut batch, &mut decisions, observer);
    let now = monotonic_ns();
    planner.status_mut().send_failures = decisions.send_failures + status_failures;
    publish_status(&status_pub, &status_notifier, planner.status_mut(), now);
    observer.on_status(&planner.status());
    drop(guards);
    match fault_exit {
        Some(why) => Err(IoError(format!("{why}; exiting for a restart"))),
        None => Ok(planner.status()),
    }
}

/// Stops the planner so that every batch it accepted, and every batch already waiting in the
/// subscriber's buffer, gets its one decision (`FallbackShutdown`, no setpoints) before the
/// ports close: a policy waiting on an answer is told, not left to its own timeout.
fn answer_before_exit<E: ChunkExecutor>(
    planner: &mut Planner<E>,
    batches: &Subscriber<Svc, CandidateBatch, ()>,
    batch: &mut CandidateBatch,
    decisions: &mut DecisionPort,
    observer: &mut dyn IoObserver,
) {
    planner.shut_down(monotonic_ns(), decisions, observer);
    // One bounded drain: a peer that keeps publishing cannot hold the exit.
    let _ = receive_each(batches, batch, |batch, origin| {
        if let Err(e) = planner.on_batch(batch, origin, monotonic_ns(), decisions, observer) {
            observer.on_rejection(Stream::Batches, &e);
        }
    });
}

/// Returns false when the status could not be loaned or sent (counted by the caller).
fn publish_status(
    publisher: &Publisher<Svc, Status, ()>,
    notifier: &Notifier<Svc>,
    status: &mut Status,
    now_ns: u64,
) -> bool {
    let seq = status.header.seq + 1;
    status.header = MessageHeader::new(MessageKind::Status, seq, now_ns);
    let Ok(sample) = publisher.loan_uninit() else {
        return false;
    };
    let sample = sample.write_payload(*status);
    if sample.send().is_err() {
        return false;
    }
    let _ = notifier.notify();
    true
}

/// How the loop waits for the next input or instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wait {
    /// On the wait set, at most this long (whole milliseconds).
    Ready(Duration),
    /// Less than a millisecond is left: sleep it out (input that arrives meanwhile waits at
    /// most that long).
    Sleep(Duration),
}

/// The wait for an instant `wake_ns` ahead. iceoryx2's wait set rounds its timeout *up* to
/// whole milliseconds (epoll), which would act on a fallback instant up to 1 ms late: the wait
/// set gets the whole milliseconds, rounded down, and the rest is slept.
fn split_wait(wake_ns: u64) -> Wait {
    const MS: u64 = 1_000_000;
    if wake_ns >= MS {
        Wait::Ready(Duration::from_millis(wake_ns / MS))
    } else {
        Wait::Sleep(Duration::from_nanos(wake_ns))
    }
}

/// Compute panics in a row after which the daemon exits non-zero (a supervisor restarts it).
pub const MAX_CONSECUTIVE_COMPUTE_FAULTS: u32 = 3;

/// The context streams a batch refers to.
struct ContextPorts {
    frames: Subscriber<Svc, LatentFrame, ()>,
    tasks: Subscriber<Svc, TaskEmbedding, ()>,
    robot: Subscriber<Svc, RobotState, ()>,
}

/// Runs the planner's cycle when a fallback instant has come, from inside a drain: a drain of
/// up to [`MAX_SAMPLES_PER_DRAIN`] samples per stream (and one more context drain per batch)
/// takes far longer than the deadline margin when a peer bursts (a frame costs ~0.1 ms), and
/// the fallback must not wait for it to end.
fn serve_due<E: ChunkExecutor>(
    planner: &mut Planner<E>,
    decisions: &mut DecisionPort,
    observer: &mut dyn IoObserver,
) {
    let now = monotonic_ns();
    if planner.next_wake_ns(now) == 0 {
        planner.pump(now, decisions, observer);
    }
}

/// Takes the queued frames, tasks and robot states into the planner, at most
/// [`MAX_SAMPLES_PER_DRAIN`] of each, serving any fallback that comes due between two samples;
/// true when a stream had more (the loop comes back without waiting).
fn drain_context<E: ChunkExecutor>(
    ctx: &ContextPorts,
    planner: &mut Planner<E>,
    decisions: &mut DecisionPort,
    observer: &mut dyn IoObserver,
    inbox: &mut Inbox,
) -> bool {
    let drained = [
        receive_each(&ctx.frames, &mut inbox.frame, |frame, origin| {
            match planner.on_frame(frame, origin, monotonic_ns()) {
                Ok(()) => observer.on_frame(frame),
                Err(e) => observer.on_rejection(Stream::Frames, &e),
            }
            serve_due(planner, decisions, observer);
        }),
        receive_each(&ctx.tasks, &mut inbox.task, |task, _| {
            match planner.on_task(task, monotonic_ns()) {
                Ok(()) => observer.on_task(task),
                Err(e) => observer.on_rejection(Stream::Task, &e),
            }
            serve_due(planner, decisions, observer);
        }),
        receive_each(&ctx.robot, &mut inbox.robot, |robot, origin| {
            match planner.on_robot_state(robot, origin, monotonic_ns()) {
                Ok(()) => observer.on_robot_state(robot),
                Err(e) => observer.on_rejection(Stream::RobotState, &e),
            }
            serve_due(planner, decisions, observer);
        }),
    ];
    planner.status_mut().receive_errors +=
        drained.iter().filter(|&&d| d == Drained::Failed).count() as u64;
    drained.contains(&Drained::Capped)
}

/// Most samples one drain takes from one subscriber. A peer publishing faster than the loop
/// copies and validates (a frame costs ~0.1 ms, its publication ~1 µs) would otherwise keep the
/// loop inside the drain, and no deadline fallback would go out.
pub const MAX_SAMPLES_PER_DRAIN: usize = 64;

/// How a drain of one subscriber ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Drained {
    /// The queue is empty.
    Emptied,
    /// [`MAX_SAMPLES_PER_DRAIN`] taken; more may be queued.
    Capped,
    /// A receive error (the caller counts it; the wait set wakes the loop again).
    Failed,
}

/// Takes every queued sample of `sub`: copies it out of shared memory into `dst`, releases the
/// sample, then calls `take(dst, origin of its publisher)`. Stops when the queue is empty, at a
/// receive error, or after [`MAX_SAMPLES_PER_DRAIN`] samples.
fn receive_each<T: WireMessage + IceoryxSend + core::fmt::Debug>(
    sub: &Subscriber<Svc, T, ()>,
    dst: &mut T,
    mut take: impl FnMut(&T, u64),
) -> Drained {
    for _ in 0..MAX_SAMPLES_PER_DRAIN {
        match sub.receive() {
            Ok(Some(sample)) => {
                let origin = origin_of(sample.header().publisher_id().value());
                copy_out(sample.payload(), dst);
                drop(sample);
                take(dst, origin);
            }
            Ok(None) => return Drained::Emptied,
            Err(_) => return Drained::Failed,
        }
    }
    Drained::Capped
}

/// Private copies of the latest input messages, preallocated once (the big ones boxed).
struct Inbox {
    frame: Box<LatentFrame>,
    task: Box<TaskEmbedding>,
    robot: Box<RobotState>,
}

impl Inbox {
    fn new() -> Self {
        Self {
            frame: LatentFrame::boxed_zeroed(),
            task: TaskEmbedding::boxed_zeroed(),
            robot: RobotState::boxed_zeroed(),
        }
    }
}

/// Copies a received payload out of shared memory into `dst`, byte for byte, before anything
/// reads a field of it.
fn copy_out<T: WireMessage>(src: &T, dst: &mut T) {
    // SAFETY: `T` is a plain-old-data wire message (no pointers, every bit pattern valid); the
    // source lives in a mapped sample for the duration of the call and `dst` is our own buffer.
    unsafe { core::ptr::copy_nonoverlapping(src as *const T, dst as *mut T, 1) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whatever the instant, the wait ends by it even though the wait set rounds its timeout
    /// up to whole milliseconds.
    #[test]
    fn no_wait_outlasts_its_instant_under_the_wait_sets_millisecond_rounding() {
        let ms = Duration::from_millis(1);
        for wake_ns in [
            1, 300_000, 999_999, 1_000_000, 1_000_001, 1_700_000, 49_999_999,
        ] {
            let waited = match split_wait(wake_ns) {
                Wait::Ready(t) => {
                    // What the wait set does with `t` (epoll: whole ms, rounded up).
                    assert_eq!(t.as_nanos() % ms.as_nanos(), 0, "{wake_ns}");
                    Duration::from_nanos(t.as_nanos().div_ceil(ms.as_nanos()) as u64 * 1_000_000)
                }
                Wait::Sleep(t) => t,
            };
            assert!(
                waited <= Duration::from_nanos(wake_ns),
                "{wake_ns}: {waited:?}"
            );
            assert!(
                !waited.is_zero(),
                "{wake_ns}: a wait that returns at once spins"
            );
        }
    }
}
