// Drives the README's libfranka snippet (extracted by plugin_readme_libfranka into snippet.cpp)
// through the franka stub: control() at q_a ends in a reflex, the arm is moved to q_b, control()
// is entered again. Prints what the stub recorded.
//
// usage: readme_harness <domain> <root or "-" for NULL> <measured gripper or "nan">
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include <franka/robot.h>

int run_arm(franka::Robot& robot, const char* domain, const char* root,
            std::atomic<double>& gripper_measured, std::atomic<double>& gripper_cmd);

int main(int argc, char** argv) {
  if (argc < 4) return 64;
  const std::array<double, 7> q_a{0.1, -0.3, 0.2, -2.0, 0.1, 1.8, 0.8};
  const std::array<double, 7> q_b{0.15, -0.35, 0.25, -2.1, 0.05, 1.7, 0.9};
  franka::Robot robot({{q_a, 20, true}, {q_b, 20, false}});
  std::atomic<double> gripper_measured{std::strtod(argv[3], nullptr)};
  std::atomic<double> gripper_cmd{-1.0};
  const char* root = std::strcmp(argv[2], "-") == 0 ? nullptr : argv[2];
  const int rc = run_arm(robot, argv[1], root, gripper_measured, gripper_cmd);
  std::printf("rc=%d runs=%zu recoveries=%d non_finite=%d gripper_cmd=%.3f\n", rc,
              robot.first_commands.size(), robot.recoveries, robot.non_finite_commands,
              gripper_cmd.load());
  for (std::size_t r = 0; r < robot.first_commands.size(); ++r) {
    const auto& want = r == 0 ? q_a : q_b;
    std::printf("run%zu first_command=%s\n", r, robot.first_commands[r] == want ? "measured" : "other");
  }
  return 0;
}
