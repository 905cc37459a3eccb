//! SIGINT/SIGTERM/SIGHUP → a stop flag (a hang-up, a closed terminal or a dropped SSH session,
//! stops the daemon cleanly instead of killing it with its log unfinished). Installed when the daemon starts (so a stop during the warm-up
//! ends it cleanly instead of killing it with its log unfinished) and again after the iceoryx2
//! ports exist, replacing the capture handler iceoryx2 installs while it creates them (which would
//! swallow a stop). Between the two, the signals are held ([`hold`]): one that arrives while
//! iceoryx2's handler is in place stays pending and reaches ours when [`install_and_release`]
//! releases them. (The model's pool workers hold them too, for the same reason.)
//!
//! A second stop signal while stopping ends the process at once (`_exit(128 + signal)`, the
//! shell's convention): an operator whose first Ctrl-C waits on a slow final flush is not left
//! with SIGKILL as the only way out. What that skips is what a crash skips: the log's open file
//! stays `.partial` for the next start's recovery, and the plugin holds when decisions stop.

use core::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

/// The signals that stop the daemon cleanly.
pub const STOP_SIGNALS: [libc::c_int; 3] = [libc::SIGINT, libc::SIGTERM, libc::SIGHUP];

extern "C" fn on_signal(signal: libc::c_int) {
    // Async-signal-safe: one atomic swap, and `_exit`.
    if STOP.swap(true, Ordering::SeqCst) {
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

    // The first stop signal sets the flag; a second one while stopping exits at once with
    // 128 + the signal. In a forked child, which calls only async-signal-safe functions.
    #[test]
    fn a_second_stop_signal_exits_at_once() {
        // SAFETY: the child only stores an atomic, installs handlers, raises and exits.
        let pid = unsafe { libc::fork() };
        assert!(pid >= 0, "fork failed");
        if pid == 0 {
            STOP.store(false, Ordering::SeqCst);
            install();
            // SAFETY: raise and _exit in the forked child.
            unsafe {
                libc::raise(libc::SIGTERM);
                if !requested() {
                    libc::_exit(3);
                }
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
