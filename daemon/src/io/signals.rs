//! SIGINT/SIGTERM → a stop flag. Installed after the iceoryx2 ports exist, replacing the capture
//! handler iceoryx2 installs on its first shared-memory creation (which would swallow them).

use core::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // Async-signal-safe: a single atomic store.
    STOP.store(true, Ordering::SeqCst);
}

/// Installs the handlers (without SA_RESTART, so a blocking wait returns with EINTR).
pub fn install() {
    // SAFETY: plain sigaction with a handler that only stores an atomic.
    unsafe {
        let mut action: libc::sigaction = core::mem::zeroed();
        action.sa_sigaction = on_signal as *const () as usize;
        libc::sigemptyset(&mut action.sa_mask);
        action.sa_flags = 0;
        libc::sigaction(libc::SIGINT, &action, core::ptr::null_mut());
        libc::sigaction(libc::SIGTERM, &action, core::ptr::null_mut());
    }
}

/// True once SIGINT or SIGTERM arrived.
pub fn requested() -> bool {
    STOP.load(Ordering::SeqCst)
}
