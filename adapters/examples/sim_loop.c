/* Simulated 1 kHz control loop against the weaver plugin.
 *
 * usage: sim_loop <domain> <duration_ms> [start_q0 ... start_q6]
 *
 * The "robot" is ideal: the measured position is the last command. Every cycle it reports the state,
 * asks for the setpoint and checks the command stays inside the Franka Panda position and velocity
 * limits. Prints one summary line per status change and a final line
 * `summary cycles=N tracking=N holding_end=N holding_stale=N no_trajectory=N no_state=N max_step=X
 * final_q=...`. A cycle with WEAVER_PLUGIN_NO_STATE (the reported position is outside the joint
 * range, so the plugin has nothing to hold) sends no command: the robot stays where it is.
 * Exit code 0 on success, 2 on a limit violation (a command, or a reported state the plugin could
 * not command from), 1 on a setup error.
 */
#define _POSIX_C_SOURCE 200112L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "weaver_plugin.h"

static const double Q_MIN[7] = {-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973};
static const double Q_MAX[7] = {2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973};
static const double DQ_MAX[7] = {2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61};

static void sleep_until(uint64_t t_ns) {
    struct timespec ts = {(time_t)(t_ns / 1000000000ull), (long)(t_ns % 1000000000ull)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) != 0) {
    }
}

int main(int argc, char **argv) {
    if (argc < 3) {
        fprintf(stderr, "usage: %s <domain> <duration_ms> [q0..q6]\n", argv[0]);
        return 1;
    }
    const char *domain = argv[1];
    long duration_ms = strtol(argv[2], NULL, 10);
    double q[7] = {0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8};
    for (int j = 0; j < 7 && 3 + j < argc; ++j) {
        q[j] = strtod(argv[3 + j], NULL);
    }
    double dq[7] = {0};
    double gripper = 0.0;

    if (weaver_plugin_abi_version() != WEAVER_PLUGIN_ABI_VERSION) {
        fprintf(stderr, "libadapters has C ABI %u, weaver_plugin.h %u\n",
                weaver_plugin_abi_version(), WEAVER_PLUGIN_ABI_VERSION);
        return 1;
    }
    WeaverPlugin *plugin = weaver_plugin_open(domain);
    if (!plugin) {
        char why[256];
        weaver_plugin_last_open_error(why, sizeof why);
        fprintf(stderr, "weaver_plugin_open(%s) failed: %s\n", domain, why);
        return 1;
    }
    /* Before the first report the plugin has nothing to hold: NO_STATE and NaN, never zeros. */
    double probe[7];
    uint32_t first = weaver_plugin_setpoint(plugin, weaver_plugin_now_ns(), probe, NULL);
    if (first != WEAVER_PLUGIN_NO_STATE || !isnan(probe[0])) {
        fprintf(stderr, "setpoint before report_state: status %u q0 %f\n", first, probe[0]);
        return 1;
    }
    printf("before report: status %u (no state)\n", first);
    long counts[5] = {0, 0, 0, 0, 0};
    uint32_t last_status = 99;
    double max_step = 0.0;
    int violation = 0;
    const uint64_t period = 1000000ull;
    uint64_t next = weaver_plugin_now_ns();
    for (long cycle = 0; cycle < duration_ms; ++cycle) {
        next += period;
        sleep_until(next);
        uint64_t now = weaver_plugin_now_ns();
        weaver_plugin_report_state(plugin, q, dq, gripper, now);
        double cmd[7];
        double g = 0.0;
        uint32_t status = weaver_plugin_setpoint(plugin, now, cmd, &g);
        if (status <= WEAVER_PLUGIN_NO_STATE) {
            counts[status] += 1;
        }
        if (status != last_status) {
            printf("cycle %ld status %u q3=%.6f\n", cycle, status, cmd[3]);
            last_status = status;
        }
        if (status == WEAVER_PLUGIN_NO_STATE) {
            /* No command (the outputs are NaN): send nothing, the robot stays where it is. The
             * robot reported every cycle, so its position is outside the joint range. */
            if (counts[WEAVER_PLUGIN_NO_STATE] == 1) {
                fprintf(stderr, "cycle %ld: no command (NO_STATE): the reported q violates the "
                                "joint range\n", cycle);
            }
            violation = 1;
            continue;
        }
        for (int j = 0; j < 7; ++j) {
            double step = fabs(cmd[j] - q[j]);
            if (step > max_step) {
                max_step = step;
            }
            /* One cycle may be late by up to a few ms on a loaded machine: allow 5 periods.
             * Written so that NaN fails it (every comparison with NaN is false). */
            if (!(cmd[j] > Q_MIN[j] && cmd[j] < Q_MAX[j] && step <= DQ_MAX[j] * 5e-3)) {
                fprintf(stderr, "cycle %ld joint %d command %.9f (step %.9f) violates limits\n",
                        cycle, j, cmd[j], step);
                violation = 1;
            }
            dq[j] = (cmd[j] - q[j]) / 1e-3;
            q[j] = cmd[j];
        }
        gripper = g;
    }
    /* A restart (libfranka's control() after a reflex, the arm moved meanwhile): after
     * weaver_plugin_reset the first command is the newly reported position, not the old hold. */
    weaver_plugin_reset(NULL); /* a no-op */
    weaver_plugin_reset(plugin);
    uint32_t reset_status = weaver_plugin_setpoint(plugin, weaver_plugin_now_ns(), probe, NULL);
    if (reset_status != WEAVER_PLUGIN_NO_STATE || !isnan(probe[0])) {
        fprintf(stderr, "setpoint after reset: status %u q0 %f\n", reset_status, probe[0]);
        return 1;
    }
    double moved[7];
    for (int j = 0; j < 7; ++j) {
        moved[j] = q[j] + (j % 2 ? -0.05 : 0.05);
    }
    weaver_plugin_report_state(plugin, moved, dq, gripper, weaver_plugin_now_ns());
    double g_after = -1.0;
    reset_status = weaver_plugin_setpoint(plugin, weaver_plugin_now_ns(), probe, &g_after);
    int at_moved = reset_status == WEAVER_PLUGIN_NO_TRAJECTORY && g_after == gripper;
    for (int j = 0; j < 7; ++j) {
        at_moved = at_moved && probe[j] == moved[j];
    }
    printf("after reset: status %u, %s\n", reset_status,
           at_moved ? "commands the reported position" : "commands something else");
    if (!at_moved && !violation) {
        fprintf(stderr, "after reset the command is not the reported position\n");
        return 1;
    }
    WeaverPluginStats stats = {0};
    if (weaver_plugin_stats_sized(plugin, &stats, sizeof stats) < sizeof stats) {
        fprintf(stderr, "libadapters is older than weaver_plugin.h\n");
        return 1;
    }
    printf("stats received=%llu rejected=%llu activated=%llu refused=%llu published=%llu "
           "no_setpoints=%llu\n",
           (unsigned long long)stats.decisions_received, (unsigned long long)stats.decisions_rejected,
           (unsigned long long)stats.trajectories_activated,
           (unsigned long long)stats.switches_refused, (unsigned long long)stats.states_published,
           (unsigned long long)stats.decisions_without_setpoints);
    uint64_t refused_seq = 0;
    uint32_t last_code = weaver_plugin_last_refusal(plugin, &refused_seq);
    printf("refusals last=%s seq=%llu", weaver_plugin_refusal_name(last_code),
           (unsigned long long)refused_seq);
    for (uint32_t code = 1; code < WEAVER_REFUSAL_CODES; ++code) {
        if (stats.refusals_by_reason[code] != 0) {
            printf(" %s=%llu", weaver_plugin_refusal_name(code),
                   (unsigned long long)stats.refusals_by_reason[code]);
        }
    }
    printf("\n");
    printf("summary cycles=%ld tracking=%ld holding_end=%ld holding_stale=%ld no_trajectory=%ld "
           "no_state=%ld max_step=%.9f final_q=",
           duration_ms, counts[1], counts[2], counts[3], counts[0], counts[4], max_step);
    for (int j = 0; j < 7; ++j) {
        printf("%s%.9f", j ? "," : "", q[j]);
    }
    printf(" gripper=%.6f\n", gripper);
    fflush(stdout);
    weaver_plugin_close(plugin);
    return violation ? 2 : 0;
}
