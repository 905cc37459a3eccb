//! Single-job handoff between the I/O thread and the compute thread.
//!
//! One preallocated job and one result live in a slot whose ownership moves with an atomic state:
//! `Idle` (I/O thread owns both) → `Submitted` (compute owns) → `Done` (I/O owns) → `Idle`.
//! No lock, no allocation; the compute thread sleeps in `park()` (futex), the I/O thread is woken
//! through its event wait set by the `on_done` callback.

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::Arc;
use std::thread::{JoinHandle, Thread};

use super::backend::{BackendError, PlanBackend, PlanJob, PlanResult};

const IDLE: u8 = 0;
const SUBMITTED: u8 = 1;
const DONE: u8 = 2;

struct Slot {
    state: AtomicU8,
    cancel: AtomicBool,
    shutdown: AtomicBool,
    job: UnsafeCell<PlanJob>,
    result: UnsafeCell<PlanResult>,
    outcome: UnsafeCell<Result<(), BackendError>>,
}

// SAFETY: `job`, `result` and `outcome` are only accessed by the side that owns the slot according
// to `state` (Acquire/Release transitions), so there is never concurrent access.
unsafe impl Sync for Slot {}
unsafe impl Send for Slot {}

/// The I/O thread's end of the handoff.
pub struct ComputeHandle {
    slot: Arc<Slot>,
    worker: Thread,
    join: Option<JoinHandle<()>>,
}

/// What [`ComputeHandle::poll`] found.
pub enum Poll<'a> {
    /// No job in flight: the job buffer may be filled and submitted.
    Idle,
    /// The compute thread is working.
    Busy,
    /// Finished: the outcome and result, valid until [`ComputeHandle::release`].
    Done(&'a Result<(), BackendError>, &'a PlanResult),
}

impl ComputeHandle {
    /// Starts the compute thread owning `backend`. `on_done` runs on the compute thread after
    /// each job (typically an event notification waking the I/O thread); `on_start` runs once
    /// on the compute thread before the first job (CPU affinity, priority, its own IPC ports).
    pub fn spawn<B: PlanBackend + 'static>(
        mut backend: B,
        job: PlanJob,
        on_start: impl FnOnce() -> Box<dyn FnMut() + 'static> + Send + 'static,
    ) -> std::io::Result<Self> {
        let slot = Arc::new(Slot {
            state: AtomicU8::new(IDLE),
            cancel: AtomicBool::new(false),
            shutdown: AtomicBool::new(false),
            job: UnsafeCell::new(job),
            result: UnsafeCell::new(PlanResult::default()),
            outcome: UnsafeCell::new(Ok(())),
        });
        let worker_slot = slot.clone();
        let join = std::thread::Builder::new()
            .name("weaver-compute".into())
            .spawn(move || {
                // A panic while the thread sets itself up (e.g. the model pool failing to spawn
                // its workers) must not leave a dead thread behind a SUBMITTED state: every job
                // then fails as a counted compute fault, so the planner answers with fallbacks
                // and, after three in a row, the daemon exits for its supervisor.
                let setup = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    let on_done = on_start();
                    backend.on_compute_thread();
                    on_done
                }));
                let (mut on_done, setup_fault): (Box<dyn FnMut()>, _) = match setup {
                    Ok(on_done) => (on_done, None),
                    Err(payload) => (
                        Box::new(|| {}),
                        Some(format!(
                            "compute thread start-up: {}",
                            panic_message(payload.as_ref())
                        )),
                    ),
                };
                loop {
                    if worker_slot.shutdown.load(Ordering::Acquire) {
                        return;
                    }
                    if worker_slot.state.load(Ordering::Acquire) != SUBMITTED {
                        std::thread::park();
                        continue;
                    }
                    // SAFETY: state == SUBMITTED, so the compute thread owns job/result/outcome.
                    let (job, result, outcome) = unsafe {
                        (
                            &*worker_slot.job.get(),
                            &mut *worker_slot.result.get(),
                            &mut *worker_slot.outcome.get(),
                        )
                    };
                    // A panic in the backend must not kill the thread silently (every later batch
                    // would wait for a result that never comes): it becomes this job's outcome,
                    // the batch gets a fallback and the planner counts the fault.
                    let planned = match &setup_fault {
                        Some(fault) => Ok(Err(BackendError::Panicked(fault.clone()))),
                        None => std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                            backend.plan(job, &worker_slot.cancel, result)
                        })),
                    };
                    *outcome = planned.unwrap_or_else(|payload| {
                        Err(BackendError::Panicked(panic_message(payload.as_ref())))
                    });
                    worker_slot.state.store(DONE, Ordering::Release);
                    on_done();
                }
            })?;
        let worker = join.thread().clone();
        Ok(Self {
            slot,
            worker,
            join: Some(join),
        })
    }

    /// The job buffer, only while idle.
    pub fn job_mut(&mut self) -> Option<&mut PlanJob> {
        if self.slot.state.load(Ordering::Acquire) != IDLE {
            return None;
        }
        // SAFETY: state == IDLE, so the I/O thread owns the job; `&mut self` prevents aliasing.
        Some(unsafe { &mut *self.slot.job.get() })
    }

    /// Hands the filled job to the compute thread. Returns false if not idle.
    pub fn submit(&mut self) -> bool {
        if self.slot.state.load(Ordering::Acquire) != IDLE {
            return false;
        }
        self.slot.cancel.store(false, Ordering::Relaxed);
        self.slot.state.store(SUBMITTED, Ordering::Release);
        self.worker.unpark();
        true
    }

    /// Asks the running job to stop at the next block boundary.
    pub fn cancel(&self) {
        self.slot.cancel.store(true, Ordering::Release);
    }

    /// Current state; on `Done` the result stays valid until `release`.
    pub fn poll(&self) -> Poll<'_> {
        match self.slot.state.load(Ordering::Acquire) {
            IDLE => Poll::Idle,
            SUBMITTED => Poll::Busy,
            // SAFETY: state == DONE, so the I/O thread owns result/outcome until `release`.
            _ => unsafe { Poll::Done(&*self.slot.outcome.get(), &*self.slot.result.get()) },
        }
    }

    /// Returns a finished slot to idle.
    pub fn release(&mut self) {
        let _ = self
            .slot
            .state
            .compare_exchange(DONE, IDLE, Ordering::AcqRel, Ordering::Acquire);
    }

    /// The job last submitted (for logging after completion), only while not busy.
    pub fn job(&self) -> Option<&PlanJob> {
        if self.slot.state.load(Ordering::Acquire) == SUBMITTED {
            return None;
        }
        // SAFETY: not SUBMITTED, so the compute thread does not touch the job.
        Some(unsafe { &*self.slot.job.get() })
    }
}

/// The text of a caught panic (`&str` or `String` payloads; anything else is named as such).
fn panic_message(payload: &(dyn core::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_string()
    }
}

/// How long dropping the handle waits for the compute thread to end its job and exit.
pub const JOIN_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

impl Drop for ComputeHandle {
    fn drop(&mut self) {
        self.slot.cancel.store(true, Ordering::Release);
        self.slot.shutdown.store(true, Ordering::Release);
        self.worker.unpark();
        let Some(join) = self.join.take() else { return };
        // A hung job (a backend call that ignores its cancel) would hold the daemon's exit
        // forever, and the exit is what lets a supervisor restart it: wait a bounded time, then
        // leave the thread to the process's end.
        let start = std::time::Instant::now();
        while !join.is_finished() && start.elapsed() < JOIN_TIMEOUT {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        if join.is_finished() {
            let _ = join.join();
        } else {
            tracing::error!(
                "the compute thread did not end within {JOIN_TIMEOUT:?} of its stop; left behind"
            );
        }
    }
}

impl ComputeHandle {
    /// The batch of the job in flight. The compute thread only ever reads the job, so shared
    /// reads from the I/O thread are sound while it runs.
    pub fn batch_in_flight(&self) -> &shm_types::CandidateBatch {
        // SAFETY: the job is written only by the I/O thread while Idle; during Submitted both
        // threads only read it.
        unsafe { &(*self.slot.job.get()).batch }
    }
}
