//! SIGINT/SIGTERM/SIGHUP → a stop flag (a hang-up, a closed terminal or a dropped SSH session,
//! stops the daemon cleanly instead of killing it with its log unfinished). Installed when the daemon starts (so a stop during the warm-up
//! ends it cleanly instead of killing it with its log unfinished) and again after the iceoryx2
//! ports exist, replacing the capture handler iceoryx2 installs while it creates them (which would
//! swallow a stop). Between the two, the signals are held ([`hold`]): one that arrives while
//! iceoryx2's handler is in place stays pending and reaches ours when [`install_and_release`]
//! releases them. (The model's pool workers hold them too, for the same reason.)
//!
//! A second SIGINT or SIGTERM at least [`INSIST_AFTER_NS`] after the first stop signal ends the
//! process at once (`_exit(128 + signal)`, the shell's convention): an operator whose first
//! Ctrl-C waits on a slow final flush is not left with SIGKILL as the only way out. What that
//! skips is what a crash skips: the log's open file stays `.partial` for the next start's
//! recovery, and the plugin holds when decisions stop. Signals that arrive together are one
//! stop, not an insistence: a dropped SSH session delivers SIGHUP twice (bash's forward, then
//! the kernel's to the foreground group when bash exits), and a Ctrl-C reaches a wrapper and its
//! weaverd child both, the wrapper then stopping the child with SIGTERM; a hang-up never counts
//! as the second signal.

use core::sync::atomic::{AtomicBool, AtomicU64, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
/// CLOCK_MONOTONIC of the first stop signal [ns] (0: none yet).
static FIRST_NS: AtomicU64 = AtomicU64::new(0);

/// How long after the first stop signal a second SIGINT or SIGTERM means "stop now" [ns].
pub const INSIST_AFTER_NS: u64 = 1_000_000_000;

/// CLOCK_MONOTONIC [ns], async-signal-safe (`clock_gettime` is on POSIX's list).
fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the local timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64).saturating_mul(1_000_000_000) + ts.tv_nsec as u64
}

/// The signals that stop the daemon cleanly.
pub const STOP_SIGNALS: [libc::c_int; 3] = [libc::SIGINT, libc::SIGTERM, libc::SIGHUP];

extern "C" fn on_signal(signal: libc::c_int) {
    // Async-signal-safe: atomics, clock_gettime and `_exit`.
    let now = now_ns().max(1);
    let stopping = STOP.swap(true, Ordering::SeqCst);
    let first = match FIRST_NS.compare_exchange(0, now, Ordering::SeqCst, Ordering::SeqCst) {
        Ok(_) => now,
        Err(first) => first,
    };
    if stopping && signal != libc::SIGHUP && now.saturating_sub(first) >= INSIST_AFTER_NS {
        // SAFETY: `_exit` is async-signal-safe; it runs no destructors and no atexit handlers.
        unsafe { libc::_exit(128 + signal) };
    }
}

/// Installs the handlers (without SA_RESTART, so a blocking wait returns with EINTR).
pub fn install() {
    // SAFETY: plain sigaction with a handler that only stores an atomic.
    unsafe {
        let mut action: libc::sigaction = core::mem::zeroed();
        action.sa_sigaction = on_signal as *const () as usize;
        libc::sigemptyset(&mut action.sa_mask);
        action.sa_flags = 0;
        for signal in STOP_SIGNALS {
            libc::sigaction(signal, &action, core::ptr::null_mut());
        }
    }
}

fn mask(how: libc::c_int) {
    // SAFETY: sigset operations on a local set, then pthread_sigmask on the calling thread.
    unsafe {
        let mut set: libc::sigset_t = core::mem::zeroed();
        libc::sigemptyset(&mut set);
        for signal in STOP_SIGNALS {
            libc::sigaddset(&mut set, signal);
        }
        libc::pthread_sigmask(how, &set, core::ptr::null_mut());
    }
}

/// Holds the stop signals on the calling thread until [`install_and_release`] (threads it spawns meanwhile
/// keep them held, so the process's stop signals are then delivered to this thread only).
pub fn hold() {
    mask(libc::SIG_BLOCK);
}

/// Installs our handlers and releases the signals held by [`hold`]; a pending one is delivered
/// to our handler now.
pub fn install_and_release() {
    install();
    mask(libc::SIG_UNBLOCK);
}

/// True once a stop signal ([`STOP_SIGNALS`]) arrived.
pub fn requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

#[cfg(test)]
mod tests {
    use super::*;

    // A stop signal arriving while held (iceoryx2's capture handler in place) is not lost: it
    // stays pending and sets our flag once the handlers are installed and the signals released.
    #[test]
    fn a_stop_signal_during_the_hold_reaches_our_handler_on_release() {
        // Thread-directed, so no other thread of the test binary can take it.
        let ignore_until_ours = || unsafe {
            let mut action: libc::sigaction = core::mem::zeroed();
            action.sa_sigaction = libc::SIG_IGN;
            libc::sigaction(libc::SIGTERM, &action, core::ptr::null_mut());
        };
        hold();
        // Whatever handler is in place while held (here: ignore) does not see the signal.
        ignore_until_ours();
        // SAFETY: pthread_kill on the calling thread with a held signal.
        unsafe { libc::pthread_kill(libc::pthread_self(), libc::SIGTERM) };
        assert!(!requested(), "held, not delivered");
        install_and_release();
        assert!(requested(), "delivered to our handler on release");
    }

    // The first stop signal sets the flag. Signals arriving together are one stop: a hang-up
    // delivered twice, then a SIGTERM at once (a wrapper stopping its child after a Ctrl-C).
    // A SIGINT a second after the first signal exits at once with 128 + the signal. In a forked
    // child, which calls only async-signal-safe functions.
    #[test]
    fn only_an_insisting_second_signal_exits_at_once() {
        // SAFETY: the child only stores atomics, installs handlers, raises, sleeps and exits.
        let pid = unsafe { libc::fork() };
        assert!(pid >= 0, "fork failed");
        if pid == 0 {
            STOP.store(false, Ordering::SeqCst);
            FIRST_NS.store(0, Ordering::SeqCst);
            install();
            // SAFETY: raise, nanosleep and _exit in the forked child.
            unsafe {
                libc::raise(libc::SIGHUP);
                libc::raise(libc::SIGHUP);
                libc::raise(libc::SIGTERM);
                if !requested() {
                    libc::_exit(3);
                }
                let pause = libc::timespec {
                    tv_sec: 1,
                    tv_nsec: 100_000_000,
                };
                libc::nanosleep(&pause, core::ptr::null_mut());
                libc::raise(libc::SIGINT);
                libc::_exit(4);
            }
        }
        let mut status = 0;
        // SAFETY: waiting for our own child.
        assert_eq!(unsafe { libc::waitpid(pid, &mut status, 0) }, pid);
        assert!(libc::WIFEXITED(status), "status {status}");
        assert_eq!(libc::WEXITSTATUS(status), 128 + libc::SIGINT);
    }
}
