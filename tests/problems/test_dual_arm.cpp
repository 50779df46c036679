// medarm's DualArm (problems/robot.cpp): one configuration vector for both arms, the torso
// joint shared, per-arm poses equal to the chains and to the whole-tree FK.
#include <gtest/gtest.h>

#include <random>

#include "problems/chain.hpp"
#include "problems/error.hpp"
#include "problems/kinematics.hpp"
#include "problems/robot.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

class MedarmDualArm : public ::testing::Test {
 protected:
  void SetUp() override {
    robot_ = load_robot("medarm");
    ASSERT_TRUE(robot_.dual_arm.has_value()) << "medarm has no dual_arm";
  }
  Robot robot_;
};

TEST_F(MedarmDualArm, SizesAndSharedTorso) {
  const Model& model = *robot_.model;
  const DualArm& dual = *robot_.dual_arm;
  EXPECT_EQ(dual.nq(), model.nq());
  EXPECT_EQ(model.nq(), 15) << "torso yaw + 2 x 7";
  const int torso = model.joints()[model.find_joint("torso_yaw")].q_index;
  ASSERT_GE(torso, 0) << "medarm has no torso_yaw joint";
  EXPECT_EQ(dual.shared_q(), std::vector<int>({torso}));
  EXPECT_EQ(dual.left().dof(), 8);
  EXPECT_EQ(dual.right().dof(), 8);
  EXPECT_EQ(dual.left().base_frame(), dual.right().base_frame());
  ASSERT_NE(robot_.find_chain(dual.left_name()), nullptr);
  ASSERT_NE(robot_.find_chain(dual.right_name()), nullptr);
  // Together the two arms cover every configuration entry exactly once (torso twice).
  std::vector<int> seen(model.nq(), 0);
  for (int i : dual.left().q_indices()) ++seen[i];
  for (int i : dual.right().q_indices()) ++seen[i];
  for (int i = 0; i < model.nq(); ++i) EXPECT_EQ(seen[i], i == torso ? 2 : 1) << model.q_names()[i];
}

TEST_F(MedarmDualArm, PosesEqualChainsAndTreeFk) {
  const Model& model = *robot_.model;
  const DualArm& dual = *robot_.dual_arm;
  KinematicsData data(model);
  const int base = model.frame(dual.left().base_frame());
  const int left_tip = model.frame(dual.left().tip_frame());
  const int right_tip = model.frame(dual.right().tip_frame());
  EXPECT_EQ(dual.left().tip_frame(), "left_tool");
  EXPECT_EQ(dual.right().tip_frame(), "right_tool");
  Eigen::VectorXd ql(dual.left().dof()), qr(dual.right().dof());
  std::mt19937_64 rng(31);
  for (int s = 0; s < 2000; ++s) {
    const Eigen::VectorXd q = random_configuration(model.lower_limits(), model.upper_limits(), rng);
    dual.left().extract(q, ql);
    dual.right().extract(q, qr);
    Eigen::Isometry3d L, R;
    dual.poses(q, L, R);
    const Eigen::Isometry3d L1 = dual.left_pose(q), R1 = dual.right_pose(q);
    ASSERT_LE(position_error(L, L1) + rotation_error(L, L1), 0.0) << "poses() vs left_pose()";
    ASSERT_LE(position_error(R, R1) + rotation_error(R, R1), 0.0) << "poses() vs right_pose()";
    const Eigen::Isometry3d Lc = dual.left().tip_pose(ql), Rc = dual.right().tip_pose(qr);
    ASSERT_LE(position_error(L, Lc), 1e-15);
    ASSERT_LE(rotation_error(L, Lc), 1e-15);
    ASSERT_LE(position_error(R, Rc), 1e-15);
    ASSERT_LE(rotation_error(R, Rc), 1e-15);
    forward_kinematics(model, data, q);
    const Eigen::Isometry3d B = frame_pose(model, data, base);
    const Eigen::Isometry3d Lt = B.inverse() * frame_pose(model, data, left_tip);
    const Eigen::Isometry3d Rt = B.inverse() * frame_pose(model, data, right_tip);
    ASSERT_LE(position_error(L, Lt), 1e-12) << "sample " << s;
    ASSERT_LE(rotation_error(L, Lt), 1e-12) << "sample " << s;
    ASSERT_LE(position_error(R, Rt), 1e-12) << "sample " << s;
    ASSERT_LE(rotation_error(R, Rt), 1e-12) << "sample " << s;
  }
}

TEST_F(MedarmDualArm, TorsoMovesBothArmsOtherArmJointsDoNot) {
  const Model& model = *robot_.model;
  const DualArm& dual = *robot_.dual_arm;
  const int torso = dual.shared_q().front();
  std::mt19937_64 rng(32);
  const Eigen::VectorXd q = random_configuration(model.lower_limits(), model.upper_limits(), rng);
  Eigen::VectorXd q2 = q;
  q2[torso] += 0.3;
  EXPECT_GT(position_error(dual.left_pose(q), dual.left_pose(q2)), 1e-3);
  EXPECT_GT(position_error(dual.right_pose(q), dual.right_pose(q2)), 1e-3);
  // Moving only right-arm joints leaves the left pose untouched.
  Eigen::VectorXd q3 = q;
  for (int i : dual.right().q_indices())
    if (i != torso) q3[i] += 0.2;
  EXPECT_EQ(position_error(dual.left_pose(q), dual.left_pose(q3)), 0.0);
  EXPECT_GT(position_error(dual.right_pose(q), dual.right_pose(q3)), 1e-3);
}

TEST_F(MedarmDualArm, MismatchedBasesAreRejected) {
  const Model& model = *robot_.model;
  const Chain a(model, "base", "left_tool"), b(model, "torso", "right_tool");
  EXPECT_THROW(DualArm(model, "a", a, "b", b), Error);
}

}  // namespace
}  // namespace trajcal::test
