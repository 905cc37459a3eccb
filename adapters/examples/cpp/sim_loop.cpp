// Simulated 1 kHz control loop in C++ over weaver_plugin.hpp (same contract as ../sim_loop.c).
//
// usage: [WEAVER_IPC_ROOT=<dir>] sim_loop_cpp <domain> <duration_ms> [start_q0 ... start_q6]
//
// WEAVER_IPC_ROOT is the daemon's iceoryx2 root (weaverd.toml [ipc] root, /run/weaver/iceoryx2 in
// the shipped deployment); unset = iceoryx2's default root.
//
// The "robot" is ideal: the measured position is the last command. Prints one line per status
// change, `stats received=N rejected=N activated=N refused=N published=N no_setpoints=N` and
// `summary cycles=N tracking=N holding_end=N holding_stale=N no_trajectory=N no_state=N final_q=...
// gripper=X`. A cycle without a command (Status::NoState: the reported position is outside the
// joint range) sends none: the robot stays where it is.
// Exit 0 on success, 2 on a limit violation (a command, or a reported state the plugin could not
// command from), 1 on a setup error.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>

#include "weaver_plugin.hpp"

// The C status codes map one to one (a code the wrapper does not know would be Unknown).
static_assert(weaver::status_from_c(WEAVER_PLUGIN_NO_STATE) == weaver::Status::NoState);
static_assert(weaver::status_from_c(WEAVER_PLUGIN_HOLDING_STALE) == weaver::Status::HoldingStale);
static_assert(weaver::status_from_c(WEAVER_PLUGIN_NO_STATE + 1) == weaver::Status::Unknown);

namespace {

constexpr weaver::JointArray kQMin{-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973};
constexpr weaver::JointArray kQMax{2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973};
constexpr weaver::JointArray kDqMax{2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61};

void sleep_until(std::uint64_t t_ns) {
  timespec ts{static_cast<time_t>(t_ns / 1000000000ull), static_cast<long>(t_ns % 1000000000ull)};
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) != 0) {
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s <domain> <duration_ms> [q0..q6]\n", argv[0]);
    return 1;
  }
  const long duration_ms = std::strtol(argv[2], nullptr, 10);
  weaver::JointArray q{0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8};
  for (int j = 0; j < 7 && 3 + j < argc; ++j) q[j] = std::strtod(argv[3 + j], nullptr);
  weaver::JointArray dq{};
  double gripper = 0.0;

  // Not real-time: before the loop. On the daemon's root, or it sees no decisions.
  const char* root = std::getenv("WEAVER_IPC_ROOT");
  if (!weaver::abi_matches()) {
    std::fprintf(stderr, "libweaver_plugin has C ABI %u, weaver_plugin.h %u\n",
                 weaver_plugin_abi_version(), WEAVER_PLUGIN_ABI_VERSION);
    return 1;
  }
  weaver::Plugin plugin = weaver::Plugin::open_at(argv[1], root);
  if (!plugin) {
    char why[256];
    weaver::last_open_error(why, sizeof why);
    std::fprintf(stderr, "weaver::Plugin::open_at(%s, %s) failed: %s\n", argv[1],
                 root ? root : "(default)", why);
    return 1;
  }
  // Before the first report the plugin has no command: NoState, and the fallback (here the
  // measured state) comes back unchanged, never NaN or zeros.
  const weaver::Setpoint probe = plugin.setpoint(weaver::now_ns(), weaver::Setpoint{q, 0.3, {}});
  if (probe.status != weaver::Status::NoState || probe.q_rad != q || probe.gripper != 0.3) {
    std::fprintf(stderr, "setpoint before report_state: status %s q0 %f gripper %f\n",
                 weaver::to_string(probe.status), probe.q_rad[0], probe.gripper);
    return 1;
  }
  std::printf("before report: status %s, fallback kept\n", weaver::to_string(probe.status));
  long counts[5] = {0, 0, 0, 0, 0};
  weaver::Status last = weaver::Status::Unknown;
  bool violation = false;
  constexpr std::uint64_t kPeriodNs = 1000000ull;
  std::uint64_t next = weaver::now_ns();
  for (long cycle = 0; cycle < duration_ms; ++cycle) {
    next += kPeriodNs;
    sleep_until(next);
    const std::uint64_t now = weaver::now_ns();
    plugin.report_state(q, dq, gripper, now);
    const weaver::Setpoint sp = plugin.setpoint(now);
    const auto code = static_cast<std::uint32_t>(sp.status);
    if (code <= WEAVER_PLUGIN_NO_STATE) counts[code] += 1;
    if (sp.status != last) {
      std::printf("cycle %ld status %s\n", cycle, weaver::to_string(sp.status));
      last = sp.status;
    }
    if (sp.status == weaver::Status::NoState || code > WEAVER_PLUGIN_NO_STATE) {
      // No command: send nothing, the robot stays. It reported every cycle, so its position is
      // outside the joint range.
      if (counts[WEAVER_PLUGIN_NO_STATE] == 1) {
        std::fprintf(stderr, "cycle %ld: no command (%s): the reported q violates the joint range\n",
                     cycle, weaver::to_string(sp.status));
      }
      violation = true;
      continue;
    }
    for (std::size_t j = 0; j < weaver::kJoints; ++j) {
      const double step = std::fabs(sp.q_rad[j] - q[j]);
      // One cycle may be late by a few ms on a loaded machine: allow 5 periods of motion.
      // Written so that NaN fails it (every comparison with NaN is false).
      if (!(sp.q_rad[j] > kQMin[j] && sp.q_rad[j] < kQMax[j] && step <= kDqMax[j] * 5e-3)) {
        std::fprintf(stderr, "cycle %ld joint %zu command %.9f violates limits\n", cycle, j, sp.q_rad[j]);
        violation = true;
      }
      dq[j] = (sp.q_rad[j] - q[j]) / 1e-3;
      q[j] = sp.q_rad[j];
    }
    gripper = sp.gripper;
  }
  // A restart (libfranka's control() after a reflex, the arm moved meanwhile): after reset() the
  // plugin has no command until the next report, then commands exactly the reported position.
  plugin.reset();
  const weaver::Setpoint after = plugin.setpoint(weaver::now_ns(), weaver::Setpoint{q, gripper, {}});
  weaver::JointArray moved = q;
  moved[0] += 0.05;
  plugin.report_state(moved, dq, gripper, weaver::now_ns());
  const weaver::Setpoint held = plugin.setpoint(weaver::now_ns());
  std::printf("after reset: %s then %s%s\n", weaver::to_string(after.status),
              weaver::to_string(held.status), held.q_rad == moved ? " at the reported q" : "");
  if (held.q_rad != moved && !violation) {
    std::fprintf(stderr, "after reset the command is not the reported position\n");
    return 1;
  }
  const weaver::Stats s = plugin.stats();
  std::printf("stats received=%llu rejected=%llu activated=%llu refused=%llu published=%llu "
              "no_setpoints=%llu\n",
              static_cast<unsigned long long>(s.decisions_received),
              static_cast<unsigned long long>(s.decisions_rejected),
              static_cast<unsigned long long>(s.trajectories_activated),
              static_cast<unsigned long long>(s.switches_refused),
              static_cast<unsigned long long>(s.states_published),
              static_cast<unsigned long long>(s.decisions_without_setpoints));
  std::printf("summary cycles=%ld tracking=%ld holding_end=%ld holding_stale=%ld no_trajectory=%ld "
              "no_state=%ld final_q=",
              duration_ms, counts[1], counts[2], counts[3], counts[0], counts[4]);
  for (std::size_t j = 0; j < weaver::kJoints; ++j) std::printf("%s%.9f", j ? "," : "", q[j]);
  std::printf(" gripper=%.6f\n", gripper);
  std::fflush(stdout);
  plugin.close();
  // Calls on a closed Plugin are harmless no-ops, and give no command: NaN by default, never zeros.
  const weaver::Setpoint closed = plugin.setpoint(weaver::now_ns());
  if (closed.status != weaver::Status::NotOpen || !std::isnan(closed.q_rad[3]) ||
      !std::isnan(closed.gripper)) {
    std::fprintf(stderr, "closed plugin: status %s q3 %f\n", weaver::to_string(closed.status),
                 closed.q_rad[3]);
    return 1;
  }
  std::printf("closed: status %s, no command\n", weaver::to_string(closed.status));
  return violation ? 2 : 0;
}
