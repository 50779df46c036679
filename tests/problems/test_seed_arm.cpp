// The bundled seed-arm (examples/robots/seed-arm.yaml, a DH robot loaded through
// problems/robot.cpp + problems/dh.cpp): its wrist centre equals the seed paper's Eq. 5
// (DESIGN.md), and medarm's two arms are the same arm.
#include <gtest/gtest.h>

#include <cmath>
#include <iostream>
#include <random>

#include "problems/chain.hpp"
#include "problems/kinematics.hpp"
#include "problems/robot.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

constexpr int kSamples = 10000;
constexpr double D1 = 0.340, D2 = 0.200, D3 = 0.200, D4 = 0.400;

// DESIGN.md, Eq. 5 (wrist-centre position in the arm's base frame).
Eigen::Vector3d eq5(const Eigen::Ref<const Eigen::VectorXd>& q) {
  const double s1 = std::sin(q[0]), s2 = std::sin(q[1]), s3 = std::sin(q[2]), s4 = std::sin(q[3]);
  const double c1 = std::cos(q[0]), c2 = std::cos(q[1]), c3 = std::cos(q[2]), c4 = std::cos(q[3]);
  const double px =
      D2 * s1 * s2 + D3 * s1 * s2 - D4 * (c4 * (c1 * s3 + s1 * c2 * c3) - s1 * s2 * s4);
  const double py =
      -D4 * (c4 * (s1 * s3 - c1 * c2 * c3) + c1 * s2 * s4) - D2 * c1 * s2 - D3 * c1 * s2;
  const double pz = D1 + D2 * c2 + D3 * c2 + D4 * (c2 * s4 + s2 * c3 * c4);
  return {px, py, pz};
}

double deg(double d) {
  return d * M_PI / 180.0;
}

TEST(SeedArm, LimitsFromDesign) {
  const Robot robot = load_robot("seed-arm");
  const NamedChain* arm = robot.find_chain("arm");
  ASSERT_NE(arm, nullptr) << "seed-arm has no chain 'arm'";
  ASSERT_EQ(arm->chain.dof(), 7);
  EXPECT_EQ(arm->chain.base_frame(), "base");
  EXPECT_EQ(arm->chain.tip_frame(), "link7");
  const double limit[] = {170, 120, 170, 120, 170, 120, 175};
  const double velocity[] = {98, 98, 100, 130, 140, 180, 180};
  for (int i = 0; i < 7; ++i) {
    EXPECT_NEAR(arm->chain.lower_limits()[i], -deg(limit[i]), 1e-12) << "joint " << i + 1;
    EXPECT_NEAR(arm->chain.upper_limits()[i], deg(limit[i]), 1e-12) << "joint " << i + 1;
    EXPECT_NEAR(arm->chain.velocity_limits()[i], deg(velocity[i]), 1e-12) << "joint " << i + 1;
    EXPECT_EQ(arm->chain.joint_types()[i], JointType::Revolute);
  }
}

TEST(SeedArm, WristCentreEqualsEq5) {
  const Robot robot = load_robot("seed-arm");
  const NamedChain* arm = robot.find_chain("arm");
  ASSERT_NE(arm, nullptr);
  const Chain& chain = arm->chain;
  const Model& model = *robot.model;
  ASSERT_EQ(model.nq(), 7);
  KinematicsData data(model);
  const int link7 = model.frame("link7");
  std::mt19937_64 rng(2024);
  double worst = 0;
  for (int s = 0; s < kSamples; ++s) {
    const Eigen::VectorXd q = random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
    const Eigen::Vector3d expected = eq5(q);
    const Eigen::Vector3d p = chain.tip_pose(q).translation();
    worst = std::max(worst, (p - expected).cwiseAbs().maxCoeff());
    ASSERT_LE((p - expected).cwiseAbs().maxCoeff(), 1e-12)
        << "sample " << s << " q = " << q.transpose() << "\nours " << p.transpose() << "\nEq. 5 "
        << expected.transpose();
    forward_kinematics(model, data, q);
    ASSERT_LE((frame_pose(model, data, link7).translation() - expected).cwiseAbs().maxCoeff(),
              1e-12);
  }
  std::cout << "seed-arm: worst |p - Eq. 5| " << worst << " over " << kSamples << " samples\n";
}

TEST(SeedArm, JointsFiveToSevenFormASphericalWrist) {
  const Robot robot = load_robot("seed-arm");
  const Chain& chain = robot.find_chain("arm")->chain;
  std::mt19937_64 rng(9);
  for (int s = 0; s < 1000; ++s) {
    Eigen::VectorXd q = random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
    const Eigen::Isometry3d T = chain.tip_pose(q);
    const Eigen::VectorXd q2 =
        random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
    q.tail(3) = q2.tail(3);
    const Eigen::Isometry3d T2 = chain.tip_pose(q);
    ASSERT_LE(position_error(T, T2), 1e-12) << "wrist joints move the wrist centre";
    if (s % 100 == 0) {
      // ...but they do change the orientation.
      EXPECT_GT(rotation_error(T, T2), 1e-6);
    }
  }
}

// medarm = torso + two seed-arms: each <side>_mount -> <side>_wrist chain is the seed-arm's
// base -> link7 (full pose), so its position equals Eq. 5 too.
TEST(SeedArm, MedarmWristCentresEqualEq5) {
  const Robot seed = load_robot("seed-arm");
  const Chain& seed_chain = seed.find_chain("arm")->chain;
  const Robot medarm = load_robot("medarm");
  const Model& model = *medarm.model;
  KinematicsData data(model);
  for (const std::string side : {"left", "right"}) {
    SCOPED_TRACE(side);
    const std::string mount = side + "_mount", wrist = side + "_wrist";
    ASSERT_GE(model.find_frame(mount), 0) << mount;
    ASSERT_GE(model.find_frame(wrist), 0) << wrist;
    const Chain chain(model, mount, wrist);
    ASSERT_EQ(chain.dof(), 7);
    for (int i = 0; i < 7; ++i)
      EXPECT_EQ(chain.joint_names()[i], side + "_joint" + std::to_string(i + 1));
    std::mt19937_64 rng(77);
    for (int s = 0; s < kSamples; ++s) {
      const Eigen::VectorXd q =
          random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
      const Eigen::Isometry3d T = chain.tip_pose(q);
      ASSERT_LE((T.translation() - eq5(q)).cwiseAbs().maxCoeff(), 1e-12) << "sample " << s;
      const Eigen::Isometry3d T_seed = seed_chain.tip_pose(q);
      ASSERT_LE(position_error(T, T_seed), 1e-12) << "sample " << s;
      ASSERT_LE(rotation_error(T, T_seed), 1e-12) << "sample " << s;
    }
    // The same through the whole-tree FK, with the torso and the other arm moving.
    std::mt19937_64 rng2(78);
    const int mount_f = model.frame(mount), wrist_f = model.frame(wrist);
    Eigen::VectorXd q_arm(7);
    for (int s = 0; s < 1000; ++s) {
      const Eigen::VectorXd q =
          random_configuration(model.lower_limits(), model.upper_limits(), rng2);
      forward_kinematics(model, data, q);
      chain.extract(q, q_arm);
      const Eigen::Vector3d p =
          (frame_pose(model, data, mount_f).inverse() * frame_pose(model, data, wrist_f))
              .translation();
      ASSERT_LE((p - eq5(q_arm)).cwiseAbs().maxCoeff(), 1e-12) << "sample " << s;
    }
  }
}

}  // namespace
}  // namespace trajcal::test
