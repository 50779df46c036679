// URDF loading (problems/urdf_loader.cpp): what it keeps (joint order, limits, mimic joints,
// collision geometry) and its error messages (file:line for malformed XML, the missing link).
#include <gtest/gtest.h>

#include "problems/error.hpp"
#include "problems/urdf_loader.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

const char* kTwoLinkUrdf = R"(<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <link name="upper">
    <inertial><mass value="1.5"/><origin xyz="0 0 0.1"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.03"/></inertial>
    <collision><origin xyz="0 0 0.1"/><geometry><capsule radius="0.05" length="0.2"/></geometry></collision>
    <collision><geometry><box size="0.1 0.2 0.3"/></geometry></collision>
  </link>
  <link name="lower"><collision><geometry><sphere radius="0.04"/></geometry></collision></link>
  <link name="finger"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.2" velocity="2.0" effort="30"/>
  </joint>
  <joint name="elbow" type="continuous">
    <parent link="upper"/><child link="lower"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 0 2"/>
    <limit velocity="3.0" effort="10"/>
  </joint>
  <joint name="finger_joint" type="prismatic">
    <parent link="lower"/><child link="finger"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.02" velocity="0.1" effort="5"/>
    <mimic joint="elbow" multiplier="0.01" offset="0.005"/>
  </joint>
</robot>
)";

TEST(UrdfLoader, KeepsJointsLimitsAndGeometry) {
  const Model model = load_urdf_string(kTwoLinkUrdf, "two_link.urdf");
  EXPECT_EQ(model.name(), "two_link");
  ASSERT_EQ(model.links().size(), 4u);
  EXPECT_EQ(model.links()[0].name, "base");
  ASSERT_EQ(model.nq(), 2) << "the mimic joint has no configuration entry";
  EXPECT_EQ(model.q_names(), std::vector<std::string>({"shoulder", "elbow"}));
  EXPECT_DOUBLE_EQ(model.lower_limits()[0], -1.5);
  EXPECT_DOUBLE_EQ(model.upper_limits()[0], 1.2);
  EXPECT_DOUBLE_EQ(model.velocity_limits()[0], 2.0);
  EXPECT_TRUE(std::isinf(model.lower_limits()[1]) && model.lower_limits()[1] < 0) << "continuous";
  EXPECT_TRUE(std::isinf(model.upper_limits()[1]) && model.upper_limits()[1] > 0) << "continuous";
  const Joint& elbow = model.joints()[model.find_joint("elbow")];
  EXPECT_NEAR(elbow.axis.norm(), 1.0, 1e-15) << "axes are normalised";
  const Joint& finger = model.joints()[model.find_joint("finger_joint")];
  EXPECT_TRUE(finger.is_mimic());
  EXPECT_EQ(finger.mimic_joint, "elbow");
  EXPECT_DOUBLE_EQ(finger.mimic_multiplier, 0.01);
  EXPECT_DOUBLE_EQ(finger.mimic_offset, 0.005);

  const Link& upper = model.links()[model.link("upper")];
  ASSERT_TRUE(upper.has_inertial);
  EXPECT_DOUBLE_EQ(upper.inertial.mass, 1.5);
  EXPECT_DOUBLE_EQ(upper.inertial.inertia(2, 2), 0.03);
  ASSERT_EQ(upper.collisions.size(), 2u);
  EXPECT_EQ(upper.collisions[0].type, GeometryType::Capsule);
  EXPECT_DOUBLE_EQ(upper.collisions[0].radius, 0.05);
  EXPECT_DOUBLE_EQ(upper.collisions[0].length, 0.2);
  EXPECT_DOUBLE_EQ(upper.collisions[0].origin.translation().z(), 0.1);
  EXPECT_EQ(upper.collisions[1].type, GeometryType::Box);
  EXPECT_DOUBLE_EQ(upper.collisions[1].box_size.y(), 0.2);
  const Link& lower = model.links()[model.link("lower")];
  ASSERT_EQ(lower.collisions.size(), 1u);
  EXPECT_EQ(lower.collisions[0].type, GeometryType::Sphere);
}

TEST(UrdfLoader, MalformedXmlNamesFileAndLine) {
  TempDir dir;
  // Line 3 has an unterminated attribute value; nothing before it is wrong.
  const std::string path = dir.write("bad.urdf",
                                     "<?xml version=\"1.0\"?>\n"
                                     "<robot name=\"bad\">\n"
                                     "  <link name=\"base/>\n"
                                     "</robot>\n");
  const std::string msg = error_message_of([&] { load_urdf_file(path); });
  EXPECT_TRUE(has_file_line(msg, "bad.urdf")) << msg;
  EXPECT_NE(msg.find("bad.urdf:3"), std::string::npos) << msg;
}

TEST(UrdfLoader, MismatchedTagNamesFileAndLine) {
  TempDir dir;
  const std::string path = dir.write("mismatch.urdf",
                                     "<?xml version=\"1.0\"?>\n"
                                     "<robot name=\"bad\">\n"
                                     "  <link name=\"base\"/>\n"
                                     "  <link name=\"arm\">\n"
                                     "  </joint>\n"
                                     "</robot>\n");
  const std::string msg = error_message_of([&] { load_urdf_file(path); });
  EXPECT_TRUE(has_file_line(msg, "mismatch.urdf")) << msg;
}

TEST(UrdfLoader, JointWithMissingLinkIsNamed) {
  TempDir dir;
  const std::string path = dir.write("missing_link.urdf", R"(<?xml version="1.0"?>
<robot name="broken">
  <link name="base"/>
  <link name="arm"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="ghost_link"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="1"/>
  </joint>
</robot>
)");
  const std::string msg = error_message_of([&] { load_urdf_file(path); });
  EXPECT_EQ(msg.find("<no exception>"), std::string::npos);
  EXPECT_EQ(msg.find("<not a trajcal::Error"), std::string::npos) << msg;
  EXPECT_NE(msg.find("missing_link.urdf"), std::string::npos) << msg;
  EXPECT_NE(msg.find("ghost_link"), std::string::npos) << msg;
}

TEST(UrdfLoader, MissingFileIsNamed) {
  const std::string msg = error_message_of([] { load_urdf_file("/nonexistent/dir/robot.urdf"); });
  EXPECT_NE(msg.find("/nonexistent/dir/robot.urdf"), std::string::npos) << msg;
}

TEST(UrdfLoader, RevoluteJointWithoutLimitIsRejected) {
  const std::string msg = error_message_of([] {
    load_urdf_string(R"(<robot name="r"><link name="a"/><link name="b"/>
      <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint>
      </robot>)",
                     "nolimit.urdf");
  });
  EXPECT_NE(msg.find("nolimit.urdf"), std::string::npos) << msg;
  EXPECT_EQ(msg.find("<no exception>"), std::string::npos);
}

TEST(UrdfLoader, NotAUrdf) {
  const std::string msg = error_message_of([] { load_urdf_string("<robat/>", "x.urdf"); });
  EXPECT_NE(msg.find("x.urdf"), std::string::npos) << msg;
  EXPECT_EQ(msg.find("<no exception>"), std::string::npos);
}

}  // namespace
}  // namespace trajcal::test
