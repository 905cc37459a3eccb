//! C ABI of the plugin (header: `adapters/include/weaver_plugin.h`). Every function tolerates a
//! NULL handle; none panics across the boundary.

use std::cell::RefCell;
use std::ffi::{c_char, CStr};

use shm_types::limits::ARM_JOINTS;

use super::{Plugin, PluginConfig, PluginStats, PluginStatus};
use weaver_limits::safety::RefusalReason;

/// Opaque handle. The counters are read through a handle of their own (`counters`), so a
/// diagnostics thread reading them never borrows the `inner` the control thread holds mutably
/// in `setpoint` (each function borrows only the field it uses, from the raw pointer).
pub struct WeaverPlugin {
    inner: Plugin,
    counters: std::sync::Arc<super::shared::Shared>,
}

/// `WEAVER_PLUGIN_ABI_VERSION`: raised on an incompatible change of the C ABI (a function's
/// meaning or signature, a struct layout other than fields appended to `WeaverPluginStats`).
pub const ABI_VERSION: u32 = 1;

thread_local! {
    /// Why the calling thread's last `weaver_plugin_open{,_at}` failed; empty after a success.
    static LAST_OPEN_ERROR: RefCell<String> = const { RefCell::new(String::new()) };
}

/// Records the outcome of an open on this thread and returns the handle (NULL on failure).
fn opened(result: Result<Plugin, String>) -> *mut WeaverPlugin {
    let (handle, error) = match result {
        Ok(inner) => {
            let counters = inner.shared_handle();
            (
                Box::into_raw(Box::new(WeaverPlugin { inner, counters })),
                String::new(),
            )
        }
        Err(e) => (std::ptr::null_mut(), e),
    };
    LAST_OPEN_ERROR.with(|last| *last.borrow_mut() = error);
    handle
}

/// `ptr` as UTF-8, or why not (`what` names the argument).
unsafe fn c_str<'a>(ptr: *const c_char, what: &str) -> Result<&'a str, String> {
    if ptr.is_null() {
        return Err(format!("{what} is NULL"));
    }
    CStr::from_ptr(ptr)
        .to_str()
        .map_err(|_| format!("{what} is not UTF-8"))
}

/// Runs an open, a panic included, as a message.
fn open_caught(
    open: impl FnOnce() -> Result<Plugin, super::PluginError>,
) -> Result<Plugin, String> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(open)) {
        Ok(r) => r.map_err(|e| e.to_string()),
        Err(_) => Err("the plugin panicked while opening".into()),
    }
}

/// The C ABI's version, [`ABI_VERSION`]: a loop compares it with the
/// `WEAVER_PLUGIN_ABI_VERSION` it was built against before it opens.
#[no_mangle]
pub extern "C" fn weaver_plugin_abi_version() -> u32 {
    ABI_VERSION
}

/// Why the calling thread's last `weaver_plugin_open{,_at}` returned NULL: copies the message,
/// truncated to `n - 1` bytes and NUL-terminated, into `buf` (nothing for a NULL `buf` or `n`
/// 0) and returns its whole length in bytes (0 after a successful open, or before any). Not
/// real-time.
///
/// # Safety
/// `buf` must be NULL or valid for `n` bytes of writes.
#[no_mangle]
pub unsafe extern "C" fn weaver_plugin_last_open_error(buf: *mut c_char, n: usize) -> usize {
    LAST_OPEN_ERROR.with(|last| {
        let msg = last.borrow();
        if !buf.is_null() && n > 0 {
            let len = msg.len().min(n - 1);
            std::ptr::copy_nonoverlapping(msg.as_ptr(), buf.cast::<u8>(), len);
            *buf.add(len) = 0;
        }
        msg.len()
    })
}

/// Opens the plugin in `domain` (NUL-terminated); NULL on failure, the reason then in
/// [`weaver_plugin_last_open_error`]. Not real-time.
///
/// # Safety
/// `domain` must be NULL or a valid NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn weaver_plugin_open(domain: *const c_char) -> *mut WeaverPlugin {
    let open = || -> Result<Plugin, String> {
        let domain = c_str(domain, "domain")?;
        open_caught(|| Plugin::open(domain))
    };
    opened(open())
}

/// Opens the plugin in `domain` under the iceoryx2 root directory `root` (weaverd's
/// `[ipc] root`; NULL = iceoryx2's default); NULL on failure, the reason then in
/// [`weaver_plugin_last_open_error`]. Not real-time.
///
/// # Safety
/// `domain` must be NULL or a valid NUL-terminated string; `root` NULL or one.
#[no_mangle]
pub unsafe extern "C" fn weaver_plugin_open_at(
    domain: *const c_char,
    root: *const c_char,
) -> *mut WeaverPlugin {
    let open = || -> Result<Plugin, String> {
        let domain = c_str(domain, "domain")?;
        let root = if root.is_null() {
            None
        } else {
            Some(std::path::PathBuf::from(c_str(root, "root")?))
        };
        open_caught(|| Plugin::open_at(domain, root.as_deref(), PluginConfig::default()))
    };
    opened(open())
}

/// Stops the I/O thread and frees the handle. Not real-time.
///
/// # Safety
/// `plugin` must be NULL or a handle from `weaver_plugin_open`, not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn weaver_plugin_close(plugin: *mut WeaverPlugin) {
    if !plugin.is_null() {
        let boxed = Box::from_raw(plugin);
        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| boxed.inner.close()));
    }
}

/// Writes the command for `now_ns` into `q_out[7]` and `*gripper_out`; returns the status
/// (`WEAVER_PLUGIN_*`). With `WEAVER_PLUGIN_NO_STATE` (nothing reported yet, or a NULL handle)
/// the outputs are NaN: not a command. Wait-free. Call from one thread only.
///
/// # Safety
/// `plugin` must be a live handle; `q_out` must point to 7 doubles; `gripper_out` may be NULL.
#[no_mangle]
pub unsafe extern "C" fn weaver_plugin_setpoint(
    plugin: *mut WeaverPlugin,
    now_ns: u64,
    q_out: *mut f64,
    gripper_out: *mut f64,
) -> u32 {
    let s = match plugin.is_null() {
        // Only the `inner` field is borrowed (see `WeaverPlugin`).
        false => (*plugin).inner.setpoint(now_ns),
        true => super::Setpoint {
            q_rad: [f64::NAN; ARM_JOINTS],
            gripper: f64::NAN,
            status: PluginStatus::NoState,
        },
    };
    if !q_out.is_null() {
        std::ptr::copy_nonoverlapping(s.q_rad.as_ptr(), q_out, ARM_JOINTS);
    }
    if !gripper_out.is_null() {
        *gripper_out = s.gripper;
    }
    s.status as u32
}

/// Reports the measured state (`q[7]` rad, `dq[7]` rad/s, gripper closedness). Wait-free. Call
/// from the same thread as `weaver_plugin_setpoint`.
///
/// # Safety
/// `plugin` must be a live handle; `q` and `dq` must point to 7 doubles each.
#[no_mangle]
pub unsafe extern "C" fn weaver_plugin_report_state(
    plugin: *mut WeaverPlugin,
    q: *const f64,
    dq: *const f64,
    gripper: f64,
    now_ns: u64,
) {
    if plugin.is_null() || q.is_null() || dq.is_null() {
        return;
    }
    let mut qa = [0.0; ARM_JOINTS];
    let mut dqa = [0.0; ARM_JOINTS];
    std::ptr::copy_nonoverlapping(q, qa.as_mut_ptr(), ARM_JOINTS);
    std::ptr::copy_nonoverlapping(dq, dqa.as_mut_ptr(), ARM_JOINTS);
    (*plugin).inner.report_state(&qa, &dqa, gripper, now_ns);
}

/// Drops the active and pending trajectory and latches the hold again at the next
/// `weaver_plugin_report_state`, so the first command after it is the measured position (for a
/// loop that restarts with the same handle, e.g. libfranka's `control()` after a reflex). Call from
/// the control thread while the loop is not running. Wait-free. A NULL handle is a no-op.
///
/// # Safety
/// `plugin` must be NULL or a live handle.
#[no_mangle]
pub unsafe extern "C" fn weaver_plugin_reset(plugin: *mut WeaverPlugin) {
    if !plugin.is_null() {
        (*plugin).inner.reset();
    }
}

/// Copies the counters of the first layout into `*out`: its first [`PluginStats::V1_SIZE`] bytes
/// (up to `active_decision_seq`), so a binary built against the header of that layout, which
/// passes a struct of that size, is not written past its end. Newer callers use
/// [`weaver_plugin_stats_sized`].
///
/// # Safety
/// `plugin` must be a live handle; `out` must point to at least `V1_SIZE` writable bytes.
#[no_mangle]
pub unsafe extern "C" fn weaver_plugin_stats(plugin: *const WeaverPlugin, out: *mut PluginStats) {
    weaver_plugin_stats_sized(plugin, out, PluginStats::V1_SIZE);
}

/// Copies the first `min(out_size, sizeof(WeaverPluginStats))` bytes of the counters into `*out`
/// and returns the library's `sizeof(WeaverPluginStats)` (0 for a NULL handle or `out`, and then
/// nothing is written). Pass `sizeof *out`: fields are only ever appended, so a caller built
/// against an older header gets the fields it knows, and one built against a newer header sees
/// from the return value which fields this library did not write.
///
/// # Safety
/// `plugin` must be NULL or a live handle; `out` NULL or pointing to `out_size` writable bytes.
#[no_mangle]
pub unsafe extern "C" fn weaver_plugin_stats_sized(
    plugin: *const WeaverPlugin,
    out: *mut PluginStats,
    out_size: usize,
) -> usize {
    if plugin.is_null() || out.is_null() {
        return 0;
    }
    // Only the `counters` field is borrowed: safe beside a `setpoint` on another thread.
    let stats = (*plugin).counters.stats();
    let size = std::mem::size_of::<PluginStats>();
    // SAFETY: `stats` is `size` bytes of plain integers; the caller guarantees `out_size`
    // writable bytes at `out`; byte copies need no alignment.
    std::ptr::copy_nonoverlapping(
        (&stats as *const PluginStats).cast::<u8>(),
        out.cast::<u8>(),
        out_size.min(size),
    );
    size
}

/// The last refusal's reason code (`WEAVER_REFUSAL_*`, 0 = none yet); its decision sequence into
/// `*seq_out` (may be NULL). Wait-free.
///
/// # Safety
/// `plugin` must be NULL or a live handle; `seq_out` NULL or valid.
#[no_mangle]
pub unsafe extern "C" fn weaver_plugin_last_refusal(
    plugin: *const WeaverPlugin,
    seq_out: *mut u64,
) -> u32 {
    let last = match plugin.is_null() {
        true => None,
        // Only the `counters` field is borrowed: safe beside a `setpoint` on another thread.
        false => (*plugin).counters.feedback().last_refusal,
    };
    let (code, seq) = last.map_or((0, 0), |(r, seq)| (r.code(), seq));
    if !seq_out.is_null() {
        *seq_out = seq;
    }
    code
}

/// Stable name of a refusal code (`"none"` for 0, `"unknown"` otherwise); static, NUL-terminated.
#[no_mangle]
pub extern "C" fn weaver_plugin_refusal_name(code: u32) -> *const c_char {
    let name: &'static CStr = match RefusalReason::from_code(code) {
        None if code == 0 => c"none",
        None => c"unknown",
        Some(RefusalReason::InvalidMessage) => c"invalid_message",
        Some(RefusalReason::Empty) => c"empty",
        Some(RefusalReason::PeriodOutOfRange) => c"period_out_of_range",
        Some(RefusalReason::PositionOutsideLimits) => c"position_outside_limits",
        Some(RefusalReason::Velocity) => c"velocity",
        Some(RefusalReason::Acceleration) => c"acceleration",
        Some(RefusalReason::Jerk) => c"jerk",
        Some(RefusalReason::NotAtJoinState) => c"not_at_join_state",
        Some(RefusalReason::EndsMoving) => c"ends_moving",
        Some(RefusalReason::OffGrid) => c"off_grid",
        Some(RefusalReason::Late) => c"late",
        Some(RefusalReason::TooEarly) => c"too_early",
        Some(RefusalReason::StaleSequence) => c"stale_sequence",
        Some(RefusalReason::NoMeasuredState) => c"no_measured_state",
    };
    name.as_ptr()
}

/// CLOCK_MONOTONIC now [ns], the clock every `now_ns` argument uses.
#[no_mangle]
pub extern "C" fn weaver_plugin_now_ns() -> u64 {
    shm_types::services::monotonic_ns()
}
