/* weaver control-loop plugin: C ABI of the `adapters` crate (libadapters.so / libadapters.a).
 *
 * A 1 kHz joint-position loop calls weaver_plugin_setpoint() and weaver_plugin_report_state()
 * every cycle; both are wait-free, allocation-free and never do I/O (a background thread started
 * by weaver_plugin_open() owns the iceoryx2 ports). Call both from one thread only.
 * Time is CLOCK_MONOTONIC nanoseconds (weaver_plugin_now_ns()). Hand-written; keep in sync with
 * adapters/plugin/src/{lib,ffi}.rs (the C example test compiles against it).
 */
#ifndef WEAVER_PLUGIN_H
#define WEAVER_PLUGIN_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define WEAVER_PLUGIN_JOINTS 7

/* The C ABI version this header describes; weaver_plugin_abi_version() returns the library's.
 * Raised on an incompatible change only (a function's meaning or signature, a layout other than
 * fields appended to WeaverPluginStats): a loop refuses to run on a library whose value differs.
 * It also names the installed shared library, libweaver_plugin.so.<this> (its SONAME), so the
 * dynamic loader does not start a loop on a library of another ABI in the first place. */
#define WEAVER_PLUGIN_ABI_VERSION 1u

/* Return values of weaver_plugin_setpoint() (PluginStatus). */
#define WEAVER_PLUGIN_NO_TRAJECTORY 0u /* nothing received yet: holding the first reported q */
#define WEAVER_PLUGIN_TRACKING 1u      /* following a trajectory */
#define WEAVER_PLUGIN_HOLDING_END 2u   /* trajectory ran out, holding its last position */
#define WEAVER_PLUGIN_HOLDING_STALE 3u /* holding, and no decision within the stale timeout (1.5
                                        * s): also while holding the first reported q, so a loop
                                        * that never hears a daemon (wrong root or domain, none
                                        * running, one that died) shows it */
#define WEAVER_PLUGIN_NO_STATE 4u      /* nothing reported yet (or only q outside the joint
                                        * range): q_out is NaN, do not send it */

/* Why a decision was refused (weaver_limits::safety::RefusalReason; stable codes, 0 = none).
 * Indices of WeaverPluginStats.refusals_by_reason; RobotState.last_refusal_code. */
#define WEAVER_REFUSAL_NONE 0u
#define WEAVER_REFUSAL_INVALID_MESSAGE 1u         /* header, counts or non-finite values */
#define WEAVER_REFUSAL_EMPTY 2u                   /* no samples (validator; the plugin takes a valid
                                                   * decision without samples as a no-op) */
#define WEAVER_REFUSAL_PERIOD_OUT_OF_RANGE 3u     /* period_ns not the configured (1 ms) */
#define WEAVER_REFUSAL_POSITION_OUTSIDE_LIMITS 4u /* joint beyond limit - margin, gripper not in [0,1] */
#define WEAVER_REFUSAL_VELOCITY 5u                /* finite-difference velocity beyond dq_max, or
                                                   * gripper rate beyond 1.25/s (also the step
                                                   * from the commanded gripper at a switch) */
#define WEAVER_REFUSAL_ACCELERATION 6u            /* finite-difference acceleration beyond ddq_max */
#define WEAVER_REFUSAL_JERK 7u                    /* finite-difference jerk beyond dddq_max */
#define WEAVER_REFUSAL_NOT_AT_JOIN_STATE 8u       /* sample 0 too far from the commanded position */
#define WEAVER_REFUSAL_ENDS_MOVING 9u             /* last sample not at rest (joints or gripper) */
#define WEAVER_REFUSAL_OFF_GRID 10u               /* switch off the running trajectory's grid
                                                   * (or before its first sample) */
#define WEAVER_REFUSAL_LATE 11u                   /* activation already passed on arrival, or
                                                   * over one period past at the first tick
                                                   * after a gap (restart, stall) */
#define WEAVER_REFUSAL_TOO_EARLY 12u              /* activation too far ahead */
#define WEAVER_REFUSAL_STALE_SEQUENCE 13u         /* duplicate or older decision */
#define WEAVER_REFUSAL_NO_MEASURED_STATE 14u      /* nothing reported yet: nothing to join */
#define WEAVER_REFUSAL_CODES 15

typedef struct WeaverPlugin WeaverPlugin;

/* Counters since open (PluginStats, repr(C)). Fields are only ever appended: read them with
 * weaver_plugin_stats_sized(plugin, &s, sizeof s). */
typedef struct WeaverPluginStats {
    uint64_t decisions_received;
    uint64_t decisions_rejected;
    uint64_t trajectories_forwarded;
    uint64_t trajectories_activated;
    uint64_t switches_refused;
    uint64_t trajectories_superseded; /* replaced before activation (pending, or forwarded and not
                                       * taken yet) or dropped by reset: forwarded = activated +
                                       * switches_refused + superseded (+ 1 still pending) */
    uint64_t states_published;
    uint64_t refusals_by_reason[WEAVER_REFUSAL_CODES]; /* index = WEAVER_REFUSAL_* code */
    uint32_t last_refusal_code;                        /* WEAVER_REFUSAL_*, 0 = none */
    uint32_t _pad0;
    uint64_t last_refused_decision_seq; /* 0 = none */
    uint64_t active_decision_seq;       /* decision being executed, 0 = holding */
    /* --- end of the first layout (WEAVER_PLUGIN_STATS_V1_SIZE bytes) --- */
    uint64_t decisions_without_setpoints; /* valid decisions with n_samples == 0 (a no-op, no
                                           * refusal): decisions_received = decisions_rejected +
                                           * trajectories_forwarded + decisions_without_setpoints */
    uint64_t clock_glitches; /* setpoint now_ns readings ignored as implausible (behind the
                              * plugin's time by over half a period, or over 1 s ahead): the
                              * plugin's time ran on by one period instead */
    uint64_t clock_resyncs;  /* restarts of the plugin's time base after the caller's clock
                              * jumped (3 agreeing implausible readings in a row): the active
                              * trajectory goes on, on the new time; the pending one dropped */
    uint64_t cycles_skipped;   /* loop periods no setpoint call fell on (a call n periods after
                                * the previous adds n - 1): lost packets, or a slow loop */
    uint64_t loop_rate_faults; /* times the loop was taken for one slower than its 1 ms period
                                * (3 calls in a row that each skipped, skipping calls more often
                                * than 1 in 9 until a leaky count fills, or one call over 20
                                * periods after the previous: a stall): the latest command held,
                                * every trajectory refused PERIOD_OUT_OF_RANGE until 100 calls in
                                * a row came at the period */
    uint64_t states_refused;   /* reports not published: q or the gripper non-finite (a
                                * measurement the daemon reads; it keeps the previous state) */
    uint64_t states_dq_zeroed; /* reports published with dq zeroed: dq non-finite or beyond
                                * shm_types' bound (the daemon plans from commanded_q, not dq,
                                * and keeps getting the plugin's status and refusals) */
    uint32_t last_state_fault; /* WEAVER_PLUGIN_STATE_FAULT_* of the last of either, 0 = none */
    uint32_t _pad1;
} WeaverPluginStats;

/* WeaverPluginStats.last_state_fault (StateFault): which field of a report kept it from being
 * published as it was. */
#define WEAVER_PLUGIN_STATE_FAULT_NONE 0u
#define WEAVER_PLUGIN_STATE_FAULT_VELOCITY 1u /* dq: published as zeros */
#define WEAVER_PLUGIN_STATE_FAULT_POSITION 2u /* q non-finite: not published */
#define WEAVER_PLUGIN_STATE_FAULT_GRIPPER 3u  /* gripper non-finite: not published */
#define WEAVER_PLUGIN_STATE_FAULT_MESSAGE 4u  /* any other field: not published */

/* Size of WeaverPluginStats before decisions_without_setpoints: what weaver_plugin_stats writes. */
#define WEAVER_PLUGIN_STATS_V1_SIZE 200u

/* Opens the plugin in iceoryx2 domain `domain` ("default" in a deployment). NULL on failure
 * (the reason: weaver_plugin_last_open_error). Blocks until the ports exist: call before the
 * control loop starts. */
WeaverPlugin *weaver_plugin_open(const char *domain);

/* Like weaver_plugin_open, under the iceoryx2 root directory `root` of the deployment (weaverd's
 * [ipc] root, e.g. "/run/weaver/iceoryx2"; NULL = iceoryx2's default /tmp/iceoryx2/). Every peer
 * must use the daemon's root, or it sees no decisions at all. */
WeaverPlugin *weaver_plugin_open_at(const char *domain, const char *root);

/* Why the calling thread's last weaver_plugin_open / weaver_plugin_open_at returned NULL (a NULL
 * or non-UTF-8 argument, a relative root, an invalid domain, an iceoryx2 error such as a service
 * of another version or port limits): copies the message, truncated to n - 1 bytes and
 * NUL-terminated, into buf (nothing for a NULL buf or n == 0) and returns its whole length (0
 * after a successful open). Thread-local: ask from the thread that opened. Not real-time. */
size_t weaver_plugin_last_open_error(char *buf, size_t n);

/* The library's C ABI version; compare with WEAVER_PLUGIN_ABI_VERSION before opening. */
uint32_t weaver_plugin_abi_version(void);

/* Stops the background thread and frees the handle. Not real-time. No other thread may be inside
 * a call on the handle (a diagnostics thread's weaver_plugin_stats_sized included) or call one
 * afterwards. */
void weaver_plugin_close(WeaverPlugin *plugin);

/* The command for this cycle: joint positions into q_out[7] [rad], gripper closedness into
 * *gripper_out (may be NULL). Returns a WEAVER_PLUGIN_* status. Wait-free. With
 * WEAVER_PLUGIN_NO_STATE (before the first report_state) the outputs are NaN: not a command.
 * Call once per robot cycle, at the robot's 1 kHz, with now_ns = weaver_plugin_now_ns() read in
 * the callback: a loop calling slower (a 500 or 100 Hz controller) is detected after 3 calls, one
 * between about 600 and 900 Hz (its calls skip a period every few calls) once its skips outweigh
 * its calls at the period (19-113 calls at 600-830 Hz), and held (loop_rate_faults). The
 * command is taken at the plugin's own time, not at now_ns: it advances by whole 1 ms periods
 * per call (the rounded periods since the previous call: lost cycles are skipped) and follows
 * now_ns only through a slow correction, so the read's jitter does not reach the command, and
 * it never runs backwards (see clock_glitches / clock_resyncs). */
uint32_t weaver_plugin_setpoint(WeaverPlugin *plugin, uint64_t now_ns, double *q_out,
                                double *gripper_out);

/* Reports the measured state: q[7] [rad], dq[7] [rad/s], gripper closedness, stamp. Wait-free.
 * q and the gripper must be finite, dq finite and within +-10 rad/s: the background thread
 * publishes a report with a bad dq with dq zeroed (states_dq_zeroed) and does not publish one
 * with a non-finite q or gripper (states_refused); last_state_fault says which.
 * The first report before any trajectory sets the position held until one arrives; only one with
 * every joint inside its position range (Franka Panda q_min..q_max) and a finite gripper does
 * (until then weaver_plugin_setpoint returns WEAVER_PLUGIN_NO_STATE). */
void weaver_plugin_report_state(WeaverPlugin *plugin, const double *q, const double *dq,
                                double gripper, uint64_t now_ns);

/* Restarts the loop side for a loop that re-enters with the same handle (libfranka's control()
 * after a reflex and automaticErrorRecovery(); the arm may have been moved meanwhile): drops the
 * active and the pending trajectory and latches the hold again at the next report_state, so the
 * first command afterwards is the measured arm position (NO_STATE until that report); the gripper
 * keeps its last command (re-latching its measured closedness would open a grasp). Call it from the
 * control thread while the loop is not running (never concurrently with setpoint/report_state).
 * The plugin's time base starts again at the next setpoint's now_ns. Wait-free, allocation-free.
 * NULL is a no-op. */
void weaver_plugin_reset(WeaverPlugin *plugin);

/* Copies the first min(out_size, library's sizeof(WeaverPluginStats)) bytes of the counters and
 * returns the library's sizeof(WeaverPluginStats) (0 and nothing written for a NULL plugin or out).
 * Pass sizeof *out: a field beyond the returned size was not written by this (older) library.
 * May be called from any thread, also while the control thread is inside setpoint (a
 * diagnostics thread); wait-free. */
size_t weaver_plugin_stats_sized(const WeaverPlugin *plugin, WeaverPluginStats *out,
                                 size_t out_size);

/* The first layout's counters only: writes WEAVER_PLUGIN_STATS_V1_SIZE bytes (up to
 * active_decision_seq), so binaries built against that header keep working. New code calls
 * weaver_plugin_stats_sized. */
void weaver_plugin_stats(const WeaverPlugin *plugin, WeaverPluginStats *out);

/* The last refusal's WEAVER_REFUSAL_* code (0 = none); its decision seq into *seq_out (may be
 * NULL). Wait-free; from any thread, as weaver_plugin_stats_sized. */
uint32_t weaver_plugin_last_refusal(const WeaverPlugin *plugin, uint64_t *seq_out);

/* Stable name of a refusal code ("none", "late", ...); static storage. */
const char *weaver_plugin_refusal_name(uint32_t code);

/* CLOCK_MONOTONIC now [ns]: the now_ns to pass (activation times are on this clock). */
uint64_t weaver_plugin_now_ns(void);

#ifdef __cplusplus
}
#endif

#endif /* WEAVER_PLUGIN_H */
