// Test stub of libfranka's <franka/exception.h> (see robot.h beside it).
#ifndef WEAVER_TEST_FRANKA_EXCEPTION_H
#define WEAVER_TEST_FRANKA_EXCEPTION_H

#include <stdexcept>

namespace franka {

struct Exception : public std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct ControlException : public Exception {
  using Exception::Exception;
};

}  // namespace franka

#endif
