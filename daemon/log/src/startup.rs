//! Start-up recovery of crashed files, on a thread of its own at a lowered priority.
//!
//! A crash leaves a `.partial` of up to `rotate_bytes` (512 MiB by the daemon's default), and
//! recovering one decompresses and rewrites all of it: 1.15 s for a 473 MiB file of latents on
//! the 2-core reference machine with the file in the page cache (a cold disk reads slower), and
//! a crash loop leaves one per restart. Done before the first file, that time would be added to
//! every restart while the arm waits for the daemon. So the logger serves at once, and the
//! partials found at start are recovered beside it at nice [`RECOVERY_NICE`], so the planner's
//! and the logger's threads keep their cores.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::recover::{recover_partial, RecoverError, RecoverReport};
use super::LogError;

/// Nice value of the recovery thread. Under CFS a nice-10 thread gets about a tenth of the CPU
/// a nice-0 thread does when both want it, and all of an idle one.
pub const RECOVERY_NICE: i32 = 10;

/// Name of the recovery thread, as `/proc/<pid>/task/<tid>/comm` shows it (at most 15 bytes).
pub const RECOVERY_THREAD_NAME: &str = "weaver-log-rcv";

/// One crashed partial found at start and what its recovery kept (or why it failed).
pub type RecoveryOutcome = (PathBuf, Result<RecoverReport, String>);

/// Where the start-up recovery stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RecoveryState<'a> {
    /// `recover_on_start` is off.
    Off,
    /// The recovery thread is still at work.
    Running,
    /// Every partial found at start was dealt with: what each recovery kept, or why it failed.
    /// Live files of other loggers in the directory are not listed (they are left alone).
    Finished(&'a [RecoveryOutcome]),
    /// The recovery did not get through its list: the logger was stopped first (seen only from
    /// inside its shutdown) or the recovery thread panicked (a bug). The partials not reached
    /// stay for the next start; those done are listed.
    Stopped(&'a [RecoveryOutcome]),
}

/// What the recovery thread hands back.
struct Outcome {
    outcomes: Vec<RecoveryOutcome>,
    complete: bool,
}

/// Handle of the recovery thread.
pub(crate) struct StartupRecovery {
    outcome: Arc<OnceLock<Outcome>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    enabled: bool,
}

impl StartupRecovery {
    /// No recovery (`recover_on_start` off).
    pub(crate) fn off() -> Self {
        Self {
            outcome: Arc::new(OnceLock::new()),
            stop: Arc::new(AtomicBool::new(false)),
            thread: None,
            enabled: false,
        }
    }

    /// Recovers `partials` (listed before the new logger opened its own file) on a new thread,
    /// after `delay` (fault injection: a slow disk), then calls `done` if it wrote a recovered
    /// file (the logger applies its retention to it).
    pub(crate) fn spawn(
        partials: Vec<PathBuf>,
        delay: Duration,
        done: impl FnOnce() + Send + 'static,
    ) -> Result<Self, LogError> {
        let outcome = Arc::new(OnceLock::new());
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (outcome, stop) = (outcome.clone(), stop.clone());
            std::thread::Builder::new()
                .name(RECOVERY_THREAD_NAME.into())
                .spawn(move || {
                    lower_own_priority();
                    let result = recover_all(&partials, delay, &stop);
                    let wrote = result.outcomes.iter().any(|(_, r)| r.is_ok());
                    let _ = outcome.set(result);
                    if wrote {
                        done();
                    }
                })
                .map_err(LogError::Spawn)?
        };
        Ok(Self {
            outcome,
            stop,
            thread: Some(thread),
            enabled: true,
        })
    }

    pub(crate) fn state(&self) -> RecoveryState<'_> {
        match self.outcome.get() {
            _ if !self.enabled => RecoveryState::Off,
            None => RecoveryState::Running,
            Some(o) if o.complete => RecoveryState::Finished(&o.outcomes),
            Some(o) => RecoveryState::Stopped(&o.outcomes),
        }
    }

    /// Blocks until the recovery thread is done.
    pub(crate) fn wait(&mut self) -> RecoveryState<'_> {
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                // A bug (no input is known to cause one): the partials not done stay for the
                // next start, as after a stop.
                tracing::error!("the decision log recovery thread panicked");
                let _ = self.outcome.set(Outcome {
                    outcomes: Vec::new(),
                    complete: false,
                });
            }
        }
        self.state()
    }

    /// Asks the thread to stop after the partial it is recovering (no file is left half done);
    /// [`Self::wait`] then waits for that one.
    pub(crate) fn request_stop(&self) {
        self.stop.store(true, Ordering::Release);
        if let Some(thread) = &self.thread {
            thread.thread().unpark();
        }
    }
}

/// The recovery thread's body: each partial in turn, until `stop`.
fn recover_all(partials: &[PathBuf], delay: Duration, stop: &AtomicBool) -> Outcome {
    let until = Instant::now() + delay;
    while !stop.load(Ordering::Acquire) {
        let now = Instant::now();
        if now >= until {
            break;
        }
        std::thread::park_timeout(until - now);
    }
    let mut outcomes = Vec::with_capacity(partials.len());
    for partial in partials {
        if stop.load(Ordering::Acquire) {
            tracing::info!(
                left = partials.len() - outcomes.len(),
                "decision log recovery stopped by the shutdown: the rest waits for the next start"
            );
            return Outcome {
                outcomes,
                complete: false,
            };
        }
        match recover_partial(partial) {
            None => {}
            Some(Err(RecoverError::InUse(_))) => {
                tracing::info!(file = %partial.display(), "left alone: a running logger writes it")
            }
            Some(result) => {
                let result = result.map_err(|e| e.to_string());
                report(partial, &result);
                outcomes.push((partial.clone(), result));
            }
        }
    }
    Outcome {
        outcomes,
        complete: true,
    }
}

fn report(path: &std::path::Path, result: &Result<RecoverReport, String>) {
    match result {
        Ok(r) if r.lost_data() => {
            let kept = r.kept_input.as_deref().unwrap_or(path);
            tracing::error!(
                file = %path.display(),
                kept = %kept.display(),
                messages = r.messages,
                read_bytes = r.read_bytes,
                input_bytes = r.input_bytes,
                skipped_records = r.skipped_records,
                orphan_messages = r.orphan_messages,
                "recovered part of a damaged crashed decision log, the input is kept: {}",
                r.stopped_by.as_deref().or(r.skipped_by.as_deref()).unwrap_or("")
            )
        }
        Ok(r) => {
            tracing::info!(
                file = %path.display(),
                messages = r.messages,
                read_bytes = r.read_bytes,
                input_bytes = r.input_bytes,
                "recovered a crashed decision log: {}",
                r.stopped_by.as_deref().unwrap_or("complete")
            )
        }
        Err(e) => {
            tracing::error!(file = %path.display(), "could not recover a crashed decision log: {e}")
        }
    }
}

/// Lowers the calling thread's priority to [`RECOVERY_NICE`] (Linux: `setpriority` with a
/// thread id acts on that thread only). Raising a nice value needs no privilege; should it be
/// refused anyway, recovery runs at the inherited priority and says so.
fn lower_own_priority() {
    // SAFETY: gettid has no preconditions; setpriority on the calling thread's own id.
    let refused = unsafe {
        let tid = libc::gettid();
        libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, RECOVERY_NICE) != 0
    };
    if refused {
        tracing::warn!(
            "decision log recovery runs at normal priority: setpriority refused: {}",
            std::io::Error::last_os_error()
        );
    }
}
