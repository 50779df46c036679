// Serial chains (problems/chain.cpp): tip pose, per-joint frames and the tip Jacobian against
// KDL (ChainFkSolverPos_recursive, ChainJntToJacSolver on chains from our own URDF
// conversion) and against central finite differences; chain construction errors.
#include <gtest/gtest.h>

#include <functional>
#include <iostream>
#include <kdl/chainfksolverpos_recursive.hpp>
#include <kdl/chainjnttojacsolver.hpp>
#include <random>

#include "problems/chain.hpp"
#include "problems/error.hpp"
#include "problems/kinematics.hpp"
#include "problems/robot.hpp"
#include "problems/urdf_loader.hpp"
#include "tests/support/kdl_from_urdf.hpp"
#include "tests/support/robot_cases.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

constexpr int kFkSamples = 10000;
constexpr int kKdlJacobianSamples = 2000;
constexpr int kFdSamples = 300;

class ChainVsKdl : public ::testing::TestWithParam<UrdfRobotCase> {
 protected:
  void SetUp() override {
    const auto path = GetParam().path();
    if (!path) GTEST_SKIP() << "../shared not found at " << GetParam().where() << "; skipping";
    path_ = *path;
    model_ = load_urdf_file(path_);
    tree_ = kdl_tree_from_urdf_file(path_);
  }
  std::string path_;
  Model model_;
  KDL::Tree tree_;
};

TEST_P(ChainVsKdl, TipPoseAndFramesMatchKdl) {
  for (const auto& [base, tip] : GetParam().chains) {
    SCOPED_TRACE(base + " -> " + tip);
    const Chain chain(model_, base, tip);
    const KDL::Chain kdl = kdl_chain(tree_, base, tip);
    const KDL::Chain kdl_compact = compact_chain(kdl);
    ASSERT_EQ(chain.joint_names(), kdl_joint_names(kdl));
    ASSERT_EQ(static_cast<unsigned>(chain.dof()), kdl.getNrOfJoints());
    ASSERT_EQ(kdl_compact.getNrOfSegments(), kdl.getNrOfJoints());
    KDL::ChainFkSolverPos_recursive fk(kdl), fk_compact(kdl_compact);
    ChainData data(chain);
    KDL::JntArray q_kdl(kdl.getNrOfJoints());
    std::vector<KDL::Frame> kdl_frames(kdl.getNrOfSegments());
    KDL::Frame F, F_compact;
    std::mt19937_64 rng(11);
    double worst = 0;
    for (int s = 0; s < kFkSamples; ++s) {
      const Eigen::VectorXd q =
          random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
      for (int i = 0; i < chain.dof(); ++i) q_kdl(i) = q[i];
      ASSERT_GE(fk.JntToCart(q_kdl, F), 0);
      ASSERT_GE(fk_compact.JntToCart(q_kdl, F_compact), 0);
      const Eigen::Isometry3d kdl_tip = to_eigen(F);
      // The compacted KDL chain (the benchmark baseline) is the same kinematics.
      ASSERT_LE(position_error(to_eigen(F_compact), kdl_tip), 1e-12);
      ASSERT_LE(rotation_error(to_eigen(F_compact), kdl_tip), 1e-12);

      const Eigen::Isometry3d ours = chain.tip_pose(q);
      worst = std::max({worst, position_error(ours, kdl_tip), rotation_error(ours, kdl_tip)});
      ASSERT_LE(position_error(ours, kdl_tip), 1e-12) << "sample " << s;
      ASSERT_LE(rotation_error(ours, kdl_tip), 1e-12) << "sample " << s;

      const Eigen::Isometry3d via_frames = chain.frames(data, q);
      ASSERT_LE(position_error(via_frames, kdl_tip), 1e-12);
      ASSERT_LE(rotation_error(via_frames, kdl_tip), 1e-12);
      if (s % 10 == 0) {
        ASSERT_GE(fk.JntToCart(q_kdl, kdl_frames), 0);
        int moving = 0;
        for (unsigned seg = 0; seg < kdl.getNrOfSegments(); ++seg) {
          if (kdl.getSegment(seg).getJoint().getType() == KDL::Joint::Fixed) continue;
          const Eigen::Isometry3d expected = to_eigen(kdl_frames[seg]);
          ASSERT_LE(position_error(data.joint_frame[moving], expected), 1e-12)
              << "joint " << moving;
          ASSERT_LE(rotation_error(data.joint_frame[moving], expected), 1e-12)
              << "joint " << moving;
          ++moving;
        }
        ASSERT_EQ(moving, chain.dof());
      }
    }
    std::cout << GetParam().label << " " << base << " -> " << tip << " (" << chain.dof()
              << " DOF): worst tip error vs KDL " << worst << "\n";
  }
}

TEST_P(ChainVsKdl, JacobianMatchesKdl) {
  for (const auto& [base, tip] : GetParam().chains) {
    SCOPED_TRACE(base + " -> " + tip);
    const Chain chain(model_, base, tip);
    const KDL::Chain kdl = kdl_chain(tree_, base, tip);
    KDL::ChainJntToJacSolver jac_solver(kdl);
    ChainData data(chain);
    KDL::JntArray q_kdl(kdl.getNrOfJoints());
    KDL::Jacobian J_kdl(kdl.getNrOfJoints());
    Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, chain.dof());
    std::mt19937_64 rng(12);
    for (int s = 0; s < kKdlJacobianSamples; ++s) {
      const Eigen::VectorXd q =
          random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
      for (int i = 0; i < chain.dof(); ++i) q_kdl(i) = q[i];
      ASSERT_GE(jac_solver.JntToJac(q_kdl, J_kdl), 0);
      const Eigen::Isometry3d T = chain.jacobian(data, q, J);
      ASSERT_LE((J - to_eigen(J_kdl)).cwiseAbs().maxCoeff(), 1e-12)
          << "sample " << s << "\nours =\n"
          << J << "\nKDL =\n"
          << to_eigen(J_kdl);
      ASSERT_LE(position_error(T, chain.tip_pose(q)), 1e-12);
    }
  }
}

TEST_P(ChainVsKdl, JacobianMatchesFiniteDifferences) {
  for (const auto& [base, tip] : GetParam().chains) {
    SCOPED_TRACE(base + " -> " + tip);
    const Chain chain(model_, base, tip);
    ChainData data(chain);
    Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, chain.dof());
    std::mt19937_64 rng(13);
    for (int s = 0; s < kFdSamples; ++s) {
      const Eigen::VectorXd q =
          random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
      chain.jacobian(data, q, J);
      const auto Jfd = finite_difference_jacobian(
          [&](const Eigen::VectorXd& qq) { return chain.tip_pose(qq); }, q);
      ASSERT_LE((J - Jfd).cwiseAbs().maxCoeff(), 1e-7) << "sample " << s << "\nours =\n"
                                                       << J << "\nfinite differences =\n"
                                                       << Jfd;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Robots, ChainVsKdl, ::testing::ValuesIn(urdf_robot_cases()),
                         [](const auto& info) { return info.param.label; });

// Every named chain of the bundled robots (seed-arm is a DH robot, medarm has tool frames
// from its YAML): Jacobian vs finite differences of tip_pose.
TEST(ChainFiniteDifferences, BundledRobotChains) {
  for (const std::string name : {"seed-arm", "medarm"}) {
    const Robot robot = load_robot(name);
    ASSERT_FALSE(robot.chains.empty()) << name;
    for (const NamedChain& named : robot.chains) {
      SCOPED_TRACE(name + ": " + named.name);
      const Chain& chain = named.chain;
      ChainData data(chain);
      Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, chain.dof());
      std::mt19937_64 rng(14);
      for (int s = 0; s < kFdSamples; ++s) {
        const Eigen::VectorXd q =
            random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
        chain.jacobian(data, q, J);
        const auto Jfd = finite_difference_jacobian(
            [&](const Eigen::VectorXd& qq) { return chain.tip_pose(qq); }, q);
        ASSERT_LE((J - Jfd).cwiseAbs().maxCoeff(), 1e-7) << "sample " << s;
      }
    }
  }
}

// A chain over a sub-range of the tree equals the whole-tree FK expressed in the base frame,
// and extract() gathers the right entries.
TEST(ChainConstruction, SubChainEqualsRelativeTreePose) {
  const Robot robot = load_robot("medarm");
  const Model& model = *robot.model;
  for (const NamedChain& named : robot.chains) {
    const Chain& chain = named.chain;
    SCOPED_TRACE(named.name);
    const int base = model.frame(chain.base_frame()), tip = model.frame(chain.tip_frame());
    KinematicsData data(model);
    Eigen::VectorXd q_chain(chain.dof());
    std::mt19937_64 rng(15);
    for (int s = 0; s < 500; ++s) {
      const Eigen::VectorXd q =
          random_configuration(model.lower_limits(), model.upper_limits(), rng);
      forward_kinematics(model, data, q);
      chain.extract(q, q_chain);
      for (int i = 0; i < chain.dof(); ++i) ASSERT_EQ(q_chain[i], q[chain.q_indices()[i]]);
      const Eigen::Isometry3d expected =
          frame_pose(model, data, base).inverse() * frame_pose(model, data, tip);
      const Eigen::Isometry3d ours = chain.tip_pose(q_chain);
      ASSERT_LE(position_error(ours, expected), 1e-12);
      ASSERT_LE(rotation_error(ours, expected), 1e-12);
    }
  }
}

TEST(ChainConstruction, UnknownFrameIsNamed) {
  const Robot robot = load_robot("medarm");
  const std::string msg = error_message_of([&] { Chain(*robot.model, "base", "no_such_frame"); });
  EXPECT_NE(msg.find("no_such_frame"), std::string::npos) << msg;
  EXPECT_EQ(msg.find("<not a trajcal::Error"), std::string::npos) << msg;
  const std::string msg2 = error_message_of([&] { robot.resolve_chain("nowhere:base"); });
  EXPECT_NE(msg2.find("nowhere"), std::string::npos) << msg2;
  const std::string msg3 = error_message_of([&] { robot.resolve_chain("no_such_chain"); });
  EXPECT_NE(msg3.find("no_such_chain"), std::string::npos) << msg3;
}

TEST(ChainConstruction, BaseMustBeAnAncestorOfTip) {
  const Robot robot = load_robot("medarm");
  const Model& model = *robot.model;
  ASSERT_GE(model.find_frame("left_tool"), 0);
  ASSERT_GE(model.find_frame("right_tool"), 0);
  for (const auto& [base, tip] : std::vector<std::pair<std::string, std::string>>{
           {"left_tool", "right_tool"}, {"left_tool", model.links()[0].name}}) {
    const std::string msg = error_message_of([&] { Chain(model, base, tip); });
    EXPECT_NE(msg.find(base), std::string::npos) << msg;
    EXPECT_NE(msg.find(tip), std::string::npos) << msg;
    EXPECT_EQ(msg.find("<not a trajcal::Error"), std::string::npos) << msg;
    EXPECT_EQ(msg.find("<no exception>"), std::string::npos) << base << " -> " << tip;
  }
  // BASE:TIP through the robot gives the same error.
  const std::string msg = error_message_of([&] { robot.resolve_chain("left_tool:right_tool"); });
  EXPECT_NE(msg.find("left_tool"), std::string::npos) << msg;
}

TEST(ChainConstruction, EmptyChainIsIdentityAndFixedOffsetOnly) {
  const Robot robot = load_robot("medarm");
  const Model& model = *robot.model;
  const std::string root = model.links()[0].name;
  const Chain chain(model, root, root);
  EXPECT_EQ(chain.dof(), 0);
  const Eigen::VectorXd q(0);
  EXPECT_LE(position_error(chain.tip_pose(q), Eigen::Isometry3d::Identity()), 0.0);
  EXPECT_LE(rotation_error(chain.tip_pose(q), Eigen::Isometry3d::Identity()), 0.0);
}

}  // namespace
}  // namespace trajcal::test
