#pragma once
// The URDF robots the kinematics tests run on: the bundled medarm and, when ../shared is
// present, Baxter and YuMi. Each names the serial chains checked against KDL.
#include <optional>
#include <ostream>
#include <string>
#include <utility>
#include <vector>

#include "tests/support/test_support.hpp"

namespace trajcal::test {

struct UrdfRobotCase {
  std::string label;
  std::string relative_path;  // inside examples/ (bundled) or ../shared (external)
  bool bundled = false;
  std::vector<std::pair<std::string, std::string>> chains;  // (base link, tip link)

  // nullopt when an external robot's file is missing (the caller skips).
  std::optional<std::string> path() const {
    if (bundled) return examples_file(relative_path);
    return shared_file(relative_path);
  }
  std::string where() const {
    return (bundled ? examples_dir() : shared_dir()) + "/" + relative_path;
  }
};

// Short names in test listings instead of a byte dump.
inline void PrintTo(const UrdfRobotCase& c, std::ostream* os) {
  *os << c.label;
}

inline std::vector<UrdfRobotCase> urdf_robot_cases() {
  return {
      {"medarm",
       "robots/medarm/medarm.urdf",
       true,
       {{"base", "left_tool"}, {"base", "right_tool"}}},
      {"baxter",
       "robots/baxter/baxter.urdf",
       false,
       {{"base", "left_gripper"}, {"base", "right_gripper"}}},
      {"yumi",
       "robots/yumi/yumi.urdf",
       false,
       {{"yumi_body", "gripper_l_base"}, {"yumi_body", "gripper_r_base"}}},
  };
}

}  // namespace trajcal::test
