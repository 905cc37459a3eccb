// weaver control-loop plugin: header-only C++17 RAII wrapper over the C ABI (weaver_plugin.h).
//
// Nothing here throws, allocates or locks: every member is noexcept, and it compiles with
// -fno-exceptions, so it is fit for the 1 kHz real-time thread (open/close are not real-time,
// exactly like the C functions they wrap). A failed open gives an empty Plugin (`!plugin`); the
// real-time calls on an empty Plugin do nothing and report Status::NotOpen. Neither an empty
// Plugin nor Status::NoState (nothing reported yet) ever yields a command: the value overload of
// setpoint() then returns the caller's fallback (NaN by default, never zeros).
//
//   // before the control loop starts; the root is weaverd.toml's [ipc] root:
//   auto plugin = weaver::Plugin::open_at("default", "/run/weaver/iceoryx2");
//   if (!plugin) { /* log and stop: not real-time here */ }
//   // every cycle, from the one RT thread:
//   plugin.report_state(q, dq, gripper, weaver::now_ns());
//   weaver::Setpoint sp = plugin.setpoint(weaver::now_ns(), weaver::Setpoint{q, gripper, {}});
//   // sp.q_rad, sp.gripper, sp.status; the measured q/gripper come back unless the plugin commands
//
// Extending: new C functions are reached through native_handle(); new WeaverPluginStats fields
// appear in weaver::Stats by themselves (it is the C struct); new status codes map to
// Status::Unknown until a member is added here.
#ifndef WEAVER_PLUGIN_HPP
#define WEAVER_PLUGIN_HPP

#include <array>
#include <cstdint>
#include <limits>
#include <memory>

#include "weaver_plugin.h"

namespace weaver {

/// Joints of the arm (7 for the Franka Panda).
inline constexpr std::size_t kJoints = WEAVER_PLUGIN_JOINTS;
/// Joint positions [rad] or velocities [rad/s], one per arm joint.
using JointArray = std::array<double, kJoints>;
/// Counters since open (the C struct: new fields appear here unchanged).
using Stats = WeaverPluginStats;

/// What weaver_plugin_setpoint() returns (PluginStatus), plus wrapper-side states.
enum class Status : std::uint32_t {
  NoTrajectory = WEAVER_PLUGIN_NO_TRAJECTORY,  ///< nothing received yet: holding the first reported q
  Tracking = WEAVER_PLUGIN_TRACKING,           ///< following a trajectory
  HoldingEnd = WEAVER_PLUGIN_HOLDING_END,      ///< trajectory ran out, holding its last position
  HoldingStale = WEAVER_PLUGIN_HOLDING_STALE,  ///< holding, and no decision within the stale timeout
  NoState = WEAVER_PLUGIN_NO_STATE,            ///< nothing (in range) reported yet: no command (do not send)
  Unknown = 0xFFFF'FFFEu,                      ///< a code this wrapper does not know yet
  NotOpen = 0xFFFF'FFFFu,                      ///< the Plugin is empty (open failed or moved from)
};

/// A status from the C value; codes added to the C ABI later map to Status::Unknown.
constexpr Status status_from_c(std::uint32_t code) noexcept {
  switch (code) {
    case WEAVER_PLUGIN_NO_TRAJECTORY:
    case WEAVER_PLUGIN_TRACKING:
    case WEAVER_PLUGIN_HOLDING_END:
    case WEAVER_PLUGIN_HOLDING_STALE:
    case WEAVER_PLUGIN_NO_STATE:
      return static_cast<Status>(code);
    default:
      return Status::Unknown;
  }
}

/// Stable lower-case name of a status (static storage: safe to log from anywhere).
constexpr const char* to_string(Status s) noexcept {
  switch (s) {
    case Status::NoTrajectory: return "no_trajectory";
    case Status::Tracking: return "tracking";
    case Status::HoldingEnd: return "holding_end";
    case Status::HoldingStale: return "holding_stale";
    case Status::NoState: return "no_state";
    case Status::NotOpen: return "not_open";
    case Status::Unknown: break;
  }
  return "unknown";
}

/// CLOCK_MONOTONIC now [ns]: the clock of every weaver process (not ROS or robot time).
inline std::uint64_t now_ns() noexcept { return weaver_plugin_now_ns(); }

/// Seven NaNs: "no command" (never zeros, which lie outside joint 4's range).
inline constexpr JointArray kNoCommand{
    std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::quiet_NaN(),
    std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::quiet_NaN(),
    std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::quiet_NaN(),
    std::numeric_limits<double>::quiet_NaN()};

/// One cycle's command. A default Setpoint is no command (NaN): pass the measured state as the
/// fallback of Plugin::setpoint() to stay where the arm is when the plugin has nothing.
struct Setpoint {
  JointArray q_rad = kNoCommand;                               ///< joint positions [rad]
  double gripper = std::numeric_limits<double>::quiet_NaN();  ///< closedness [0 open, 1 closed]
  Status status = Status::NotOpen;
};

/// The library's C ABI version matches the header this is built against (check before opening).
inline bool abi_matches() noexcept { return weaver_plugin_abi_version() == WEAVER_PLUGIN_ABI_VERSION; }

/// Why this thread's last open failed, into `buf` (NUL-terminated, truncated); returns the
/// message's whole length (0 after a successful open). Not real-time.
inline std::size_t last_open_error(char* buf, std::size_t n) noexcept {
  return weaver_plugin_last_open_error(buf, n);
}

/// Owns one plugin handle (move-only); closes it on destruction.
class Plugin {
 public:
  /// An empty plugin (`!plugin`).
  Plugin() noexcept = default;

  /// Opens the plugin in iceoryx2 domain `domain` ("default" in a deployment). Not real-time:
  /// blocks until the ports exist. Empty on failure (null domain, iceoryx2 error; the reason:
  /// weaver::last_open_error).
  static Plugin open(const char* domain) noexcept { return Plugin(weaver_plugin_open(domain)); }

  /// Opens the plugin in `domain` under the iceoryx2 root directory `root` of the deployment
  /// (weaverd.toml's `[ipc] root`, "/run/weaver/iceoryx2" in tools/systemd/weaverd.toml; null =
  /// iceoryx2's default /tmp/iceoryx2/). Every peer must use the daemon's root, or it sees no
  /// decisions at all. Not real-time. Empty on failure (null domain, relative root, iceoryx2; the
  /// reason: weaver::last_open_error).
  static Plugin open_at(const char* domain, const char* root) noexcept {
    return Plugin(weaver_plugin_open_at(domain, root));
  }

  /// Adopts a handle from weaver_plugin_open() or weaver_plugin_open_at() (may be null).
  explicit Plugin(WeaverPlugin* raw) noexcept : handle_(raw) {}

  Plugin(Plugin&&) noexcept = default;
  Plugin& operator=(Plugin&&) noexcept = default;
  Plugin(const Plugin&) = delete;
  Plugin& operator=(const Plugin&) = delete;
  ~Plugin() = default;  // the deleter closes

  /// Stops the background thread and frees the handle now (not real-time). Idempotent.
  void close() noexcept { handle_.reset(); }

  bool is_open() const noexcept { return handle_ != nullptr; }
  explicit operator bool() const noexcept { return is_open(); }

  /// The command for this cycle into `q_out` [rad] and `gripper_out` (closedness); `now_ns` is
  /// weaver::now_ns() read in the callback (CLOCK_MONOTONIC), once per robot cycle. The command is
  /// taken at the plugin's own time, tick-locked and following `now_ns` only slowly (its jitter
  /// never reaches the command; see weaver_plugin_setpoint). Wait-free. On an empty Plugin the
  /// outputs are left as they are; with Status::NoState the C function wrote NaN into them (not a
  /// command).
  Status setpoint(std::uint64_t now_ns, JointArray& q_out, double& gripper_out) noexcept {
    if (!handle_) return Status::NotOpen;
    return status_from_c(weaver_plugin_setpoint(handle_.get(), now_ns, q_out.data(), &gripper_out));
  }

  /// The command for `now_ns` as a value. Wait-free. Where the plugin has no command, on an
  /// empty Plugin (status NotOpen) or before the first report (NoState), `fallback`'s q and
  /// gripper come back unchanged with that status: pass the measured state to stay where the arm
  /// is. The default fallback is NaN (no command), never zeros.
  Setpoint setpoint(std::uint64_t now_ns, const Setpoint& fallback = Setpoint{}) noexcept {
    Setpoint out;  // the C function writes here; copied over the fallback only if it commands
    out.status = setpoint(now_ns, out.q_rad, out.gripper);
    if (out.status == Status::NotOpen || out.status == Status::NoState) {
      Setpoint kept = fallback;
      kept.status = out.status;
      return kept;
    }
    return out;
  }

  /// Reports the measured state: q [rad], dq [rad/s], gripper closedness, stamp [ns]. Wait-free.
  /// The first report before any trajectory sets the position held until one arrives (only one
  /// with every joint inside its position range and a finite gripper; until then NoState).
  void report_state(const JointArray& q_rad, const JointArray& dq_rad_s, double gripper,
                    std::uint64_t now_ns) noexcept {
    if (handle_) weaver_plugin_report_state(handle_.get(), q_rad.data(), dq_rad_s.data(), gripper, now_ns);
  }

  /// Restarts the loop side (weaver_plugin_reset): drops the active and pending trajectory; the
  /// next report_state latches the hold, so the first command after it is the measured arm
  /// position (the gripper keeps its last command); the time base starts again at the next
  /// setpoint's `now_ns`.
  /// For a loop that re-enters with the same Plugin (libfranka's control() after a reflex). From
  /// the control thread while the loop is not running. Wait-free; a no-op on an empty Plugin.
  void reset() noexcept {
    if (handle_) weaver_plugin_reset(handle_.get());
  }

  /// The counters since open (all zero on an empty Plugin, and fields a library older than this
  /// header does not have).
  Stats stats() const noexcept {
    Stats out{};
    if (handle_) weaver_plugin_stats_sized(handle_.get(), &out, sizeof out);
    return out;
  }

  /// The C handle, for C functions this wrapper does not cover yet (null when empty).
  WeaverPlugin* native_handle() const noexcept { return handle_.get(); }

 private:
  struct Closer {
    void operator()(WeaverPlugin* p) const noexcept { weaver_plugin_close(p); }
  };
  std::unique_ptr<WeaverPlugin, Closer> handle_;
};

}  // namespace weaver

#endif  // WEAVER_PLUGIN_HPP
