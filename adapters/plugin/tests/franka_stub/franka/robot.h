// Test stub of the part of libfranka's <franka/robot.h> the README's libfranka snippet uses (same
// names and signatures, no robot): plugin_readme_libfranka compiles the snippet against it. The
// "arm" is ideal (the next measured q is the last command) and follows a script of control()
// calls, each at a start position and ending normally or in a reflex (ControlException).
#ifndef WEAVER_TEST_FRANKA_ROBOT_H
#define WEAVER_TEST_FRANKA_ROBOT_H

#include <array>
#include <cmath>
#include <cstddef>
#include <functional>
#include <vector>

#include "franka/exception.h"

namespace franka {

struct Duration {};

struct RobotState {
  std::array<double, 7> q{};
  std::array<double, 7> dq{};
};

class JointPositions {
 public:
  JointPositions(const std::array<double, 7>& joint_positions) noexcept : q(joint_positions) {}
  std::array<double, 7> q;
};

class Robot {
 public:
  /// One control() call of the script: the arm is at `q_start` (moved there by hand since the
  /// last call), runs `cycles` cycles, then returns or throws a reflex.
  struct Run {
    std::array<double, 7> q_start;
    int cycles;
    bool reflex;
  };
  explicit Robot(std::vector<Run> script) : script_(std::move(script)) {}

  void control(std::function<JointPositions(const RobotState&, Duration)> callback) {
    if (next_ >= script_.size()) throw ControlException("stub: control() beyond the script");
    const Run run = script_[next_++];
    RobotState s;
    s.q = run.q_start;
    for (int k = 0; k < run.cycles; ++k) {
      const JointPositions cmd = callback(s, Duration{});
      if (k == 0) first_commands.push_back(cmd.q);
      for (double v : cmd.q) non_finite_commands += std::isfinite(v) ? 0 : 1;
      s.q = cmd.q;
    }
    if (run.reflex) throw ControlException("stub: cartesian_reflex");
  }

  void automaticErrorRecovery() { ++recoveries; }

  /// The first command of each control() call, in order.
  std::vector<std::array<double, 7>> first_commands;
  int non_finite_commands = 0;
  int recoveries = 0;

 private:
  std::vector<Run> script_;
  std::size_t next_ = 0;
};

}  // namespace franka

#endif
