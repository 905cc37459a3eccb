/* weaver control-loop plugin: C ABI of the `adapters` crate (libadapters.so / libadapters.a).
 *
 * A 1 kHz joint-position loop calls weaver_plugin_setpoint() and weaver_plugin_report_state()
 * every cycle; both are wait-free, allocation-free and never do I/O (a background thread started
 * by weaver_plugin_open() owns the iceoryx2 ports). Call both from one thread only.
 * Time is CLOCK_MONOTONIC nanoseconds (weaver_plugin_now_ns()). Hand-written; keep in sync with
 * adapters/src/plugin/{mod,ffi}.rs (the C example test compiles against it).
 */
#ifndef WEAVER_PLUGIN_H
#define WEAVER_PLUGIN_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define WEAVER_PLUGIN_JOINTS 7

/* Return values of weaver_plugin_setpoint() (PluginStatus). */
#define WEAVER_PLUGIN_NO_TRAJECTORY 0u /* nothing received yet: holding the first reported q */
#define WEAVER_PLUGIN_TRACKING 1u      /* following a trajectory */
#define WEAVER_PLUGIN_HOLDING_END 2u   /* trajectory ran out, holding its last position */
#define WEAVER_PLUGIN_HOLDING_STALE 3u /* holding, and no decision within the stale timeout */

typedef struct WeaverPlugin WeaverPlugin;

/* Counters since open (PluginStats, repr(C)). */
typedef struct WeaverPluginStats {
    uint64_t decisions_received;
    uint64_t decisions_rejected;
    uint64_t trajectories_forwarded;
    uint64_t trajectories_activated;
    uint64_t switches_refused;
    uint64_t trajectories_superseded;
    uint64_t states_published;
} WeaverPluginStats;

/* Opens the plugin in iceoryx2 domain `domain` ("default" in a deployment). NULL on failure.
 * Blocks until the ports exist: call before the control loop starts. */
WeaverPlugin *weaver_plugin_open(const char *domain);

/* Stops the background thread and frees the handle. Not real-time. */
void weaver_plugin_close(WeaverPlugin *plugin);

/* The command for now_ns: joint positions into q_out[7] [rad], gripper closedness into
 * *gripper_out (may be NULL). Returns a WEAVER_PLUGIN_* status. Wait-free. */
uint32_t weaver_plugin_setpoint(WeaverPlugin *plugin, uint64_t now_ns, double *q_out,
                                double *gripper_out);

/* Reports the measured state: q[7] [rad], dq[7] [rad/s], gripper closedness, stamp. Wait-free.
 * The first report before any trajectory sets the position held until one arrives. */
void weaver_plugin_report_state(WeaverPlugin *plugin, const double *q, const double *dq,
                                double gripper, uint64_t now_ns);

/* Copies the counters. */
void weaver_plugin_stats(const WeaverPlugin *plugin, WeaverPluginStats *out);

/* CLOCK_MONOTONIC now [ns]. */
uint64_t weaver_plugin_now_ns(void);

#ifdef __cplusplus
}
#endif

#endif /* WEAVER_PLUGIN_H */
