// Robot files and lookup (problems/robot.cpp): bundled robots, robot YAML with URDF or DH,
// tool frames, chains, and the error messages of the loader.
#include <gtest/gtest.h>

#include <algorithm>

#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

bool contains(const std::string& haystack, const std::string& needle) {
  return haystack.find(needle) != std::string::npos;
}

const char* kSmallUrdf = R"(<?xml version="1.0"?>
<robot name="small">
  <link name="base"/>
  <link name="l1"/>
  <link name="l2"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1" velocity="1" effort="1"/>
  </joint>
</robot>
)";

TEST(RobotLookup, BundledRobotsAreListed) {
  const std::vector<std::string> names = bundled_robot_names();
  for (const char* expected : {"seed-arm", "medarm", "pcr", "pcr-lab"})
    EXPECT_NE(std::find(names.begin(), names.end(), expected), names.end()) << expected;
}

TEST(RobotLookup, UnknownRobotListsBundledRobots) {
  const std::string msg = error_message_of([] { load_robot("no-such-robot-xyz"); });
  EXPECT_TRUE(contains(msg, "no-such-robot-xyz")) << msg;
  EXPECT_TRUE(contains(msg, "seed-arm")) << msg;
  EXPECT_TRUE(contains(msg, "medarm")) << msg;
}

TEST(RobotLookup, MissingRobotFileIsNamed) {
  const std::string msg = error_message_of([] { load_robot("/nonexistent/robot.yaml"); });
  EXPECT_TRUE(contains(msg, "/nonexistent/robot.yaml")) << msg;
}

TEST(RobotLookup, PcrIsNotAKinematicRobot) {
  const std::string msg = error_message_of([] { load_robot("pcr"); });
  EXPECT_TRUE(contains(msg, "pcr")) << msg;
  EXPECT_FALSE(contains(msg, "<no exception>"));
  EXPECT_NO_THROW(load_pcr("pcr"));
  const std::string msg2 = error_message_of([] { load_pcr("seed-arm"); });
  EXPECT_FALSE(contains(msg2, "<no exception>"));
}

TEST(RobotYaml, SyntaxErrorNamesFileAndLine) {
  TempDir dir;
  const std::string path = dir.write("bad.yaml",
                                     "name: bad\n"
                                     "urdf: small.urdf\n"
                                     "chains:\n"
                                     "  arm: [base -> l2\n");
  const std::string msg = error_message_of([&] { load_robot(path); });
  EXPECT_TRUE(has_file_line(msg, "bad.yaml")) << msg;
  EXPECT_FALSE(contains(msg, "<not a trajcal::Error")) << msg;
}

TEST(RobotYaml, MissingUrdfIsNamed) {
  TempDir dir;
  const std::string path = dir.write("robot.yaml", "name: r\nurdf: does_not_exist.urdf\n");
  const std::string msg = error_message_of([&] { load_robot(path); });
  EXPECT_TRUE(contains(msg, "does_not_exist.urdf")) << msg;
  EXPECT_FALSE(contains(msg, "<not a trajcal::Error")) << msg;
}

TEST(RobotYaml, UnknownKeyIsNamedWithLine) {
  TempDir dir;
  dir.write("small.urdf", kSmallUrdf);
  const std::string path =
      dir.write("typo.yaml", "name: r\nurdf: small.urdf\nchians:\n  arm: base -> l2\n");
  const std::string msg = error_message_of([&] { load_robot(path); });
  EXPECT_TRUE(contains(msg, "typo.yaml:3")) << msg;
  EXPECT_TRUE(contains(msg, "chians")) << msg;
}

TEST(RobotYaml, ChainWithUnknownFrameNamesIt) {
  TempDir dir;
  dir.write("small.urdf", kSmallUrdf);
  const std::string path =
      dir.write("robot.yaml", "name: r\nurdf: small.urdf\nchains:\n  arm: base -> nowhere\n");
  const std::string msg = error_message_of([&] { load_robot(path); });
  EXPECT_TRUE(contains(msg, "nowhere")) << msg;
  EXPECT_TRUE(contains(msg, "robot.yaml")) << msg;
}

TEST(RobotYaml, ChainWhoseBaseIsNotAnAncestor) {
  TempDir dir;
  dir.write("small.urdf", kSmallUrdf);
  const std::string path =
      dir.write("robot.yaml", "name: r\nurdf: small.urdf\nchains:\n  arm: l2 -> base\n");
  const std::string msg = error_message_of([&] { load_robot(path); });
  EXPECT_TRUE(contains(msg, "l2")) << msg;
  EXPECT_TRUE(contains(msg, "robot.yaml:4")) << msg;
}

TEST(RobotYaml, UrdfToolFramesAndChains) {
  TempDir dir;
  dir.write("small.urdf", kSmallUrdf);
  const std::string path =
      dir.write("robot.yaml",
                "name: small_robot\n"
                "urdf: small.urdf\n"
                "tool_frames:\n"
                "  tool: {parent: l2, xyz: [0, 0, 0.1], rpy: [0, 0, 1.5707963267948966]}\n"
                "chains:\n"
                "  arm: base -> tool\n"
                "  upper: l1 -> l2\n");
  const Robot robot = load_robot(path);
  EXPECT_EQ(robot.name, "small_robot");
  ASSERT_NE(robot.find_chain("arm"), nullptr);
  ASSERT_NE(robot.find_chain("upper"), nullptr);
  const Chain& arm = robot.find_chain("arm")->chain;
  EXPECT_EQ(arm.dof(), 2);
  const Eigen::Vector2d q(0.0, 0.0);
  EXPECT_NEAR(arm.tip_pose(q).translation().z(), 0.4, 1e-15);
  // Rotating j2 (about y) by 90 degrees swings the 0.1 tool offset onto +x.
  const Eigen::Vector2d q2(0.0, M_PI / 2);
  EXPECT_NEAR(arm.tip_pose(q2).translation().x(), 0.1, 1e-15);
  EXPECT_NEAR(arm.tip_pose(q2).translation().z(), 0.3, 1e-15);
  EXPECT_EQ(robot.find_chain("upper")->chain.dof(), 1);
  const Chain any = robot.resolve_chain("l1:tool");
  EXPECT_EQ(any.dof(), 1);
}

TEST(RobotYaml, BareUrdfGetsOneChainPerLeaf) {
  TempDir dir;
  const std::string path = dir.write("small.urdf", kSmallUrdf);
  const Robot robot = load_robot(path);
  ASSERT_EQ(robot.chains.size(), 1u);
  EXPECT_EQ(robot.chains[0].chain.tip_frame(), "l2");
  EXPECT_EQ(robot.chains[0].chain.dof(), 2);
}

TEST(RobotYaml, DhRobotInDegrees) {
  TempDir dir;
  const std::string path = dir.write("dh.yaml",
                                     "name: planar\n"
                                     "dh:\n"
                                     "  convention: standard\n"
                                     "  angle_unit: deg\n"
                                     "  joints:\n"
                                     "    - {name: j1, link: l1, a: 0.5, lower: -90, upper: 90}\n"
                                     "    - {name: j2, link: l2, a: 0.25, lower: -90, upper: 90}\n"
                                     "chains:\n"
                                     "  arm: base -> l2\n");
  const Robot robot = load_robot(path);
  const Chain& arm = robot.find_chain("arm")->chain;
  EXPECT_NEAR(arm.upper_limits()[0], M_PI / 2, 1e-15);
  const Eigen::Vector2d q(M_PI / 2, -M_PI / 2);
  const Eigen::Vector3d p = arm.tip_pose(q).translation();
  EXPECT_NEAR(p.x(), 0.25, 1e-15);
  EXPECT_NEAR(p.y(), 0.5, 1e-15);
}

TEST(RobotYaml, BundledRobotsLoad) {
  for (const std::string name : {"seed-arm", "medarm"}) {
    const Robot robot = load_robot(name);
    EXPECT_FALSE(robot.chains.empty()) << name;
    EXPECT_GT(robot.model->nq(), 0) << name;
  }
  const Robot medarm = load_robot("medarm");
  EXPECT_TRUE(medarm.dual_arm.has_value());
  EXPECT_TRUE(medarm.srdf.has_value());
}

}  // namespace
}  // namespace trajcal::test
