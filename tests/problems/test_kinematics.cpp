// Whole-tree forward kinematics and frame Jacobians (problems/kinematics.cpp) against KDL's
// TreeFkSolverPos_recursive (our own URDF -> KDL conversion) and central finite differences.
#include <gtest/gtest.h>

#include <algorithm>
#include <iostream>
#include <kdl/treefksolverpos_recursive.hpp>
#include <random>

#include "problems/kinematics.hpp"
#include "problems/robot.hpp"
#include "problems/urdf_loader.hpp"
#include "tests/support/kdl_from_urdf.hpp"
#include "tests/support/robot_cases.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

constexpr int kFkSamples = 10000;
constexpr int kJacobianSamples = 200;

class TreeKinematics : public ::testing::TestWithParam<UrdfRobotCase> {
 protected:
  void SetUp() override {
    const auto path = GetParam().path();
    if (!path) GTEST_SKIP() << "../shared not found at " << GetParam().where() << "; skipping";
    path_ = *path;
  }
  std::string path_;
};

TEST_P(TreeKinematics, EveryLinkMatchesKdlTreeFk) {
  const Model model = load_urdf_file(path_);
  const KDL::Tree tree = kdl_tree_from_urdf_file(path_);
  ASSERT_EQ(model.links().size(), tree.getNrOfSegments() + 1) << "KDL's root has no segment";
  const JointValueMap values(model.q_names(), urdf_mimic_joints(path_));
  KDL::TreeFkSolverPos_recursive kdl_fk(tree);
  KinematicsData data(model);
  KDL::JntArray q_kdl(tree.getNrOfJoints());
  KDL::Frame F;
  std::mt19937_64 rng(42);
  double worst_p = 0, worst_R = 0;
  std::string worst_link;
  for (int s = 0; s < kFkSamples; ++s) {
    const Eigen::VectorXd q = random_configuration(model.lower_limits(), model.upper_limits(), rng);
    values.tree_q(tree, q, q_kdl);
    forward_kinematics(model, data, q);
    for (size_t f = 0; f < model.frames().size(); ++f) {
      const Frame& frame = model.frames()[f];
      if (!frame.is_link) continue;
      ASSERT_GE(kdl_fk.JntToCart(q_kdl, F, frame.name), 0) << frame.name;
      const Eigen::Isometry3d ours = frame_pose(model, data, static_cast<int>(f));
      const Eigen::Isometry3d kdl = to_eigen(F);
      const double ep = position_error(ours, kdl), eR = rotation_error(ours, kdl);
      if (ep > worst_p || eR > worst_R) worst_link = frame.name;
      worst_p = std::max(worst_p, ep);
      worst_R = std::max(worst_R, eR);
      ASSERT_LE(ep, 1e-12) << "link " << frame.name << " sample " << s;
      ASSERT_LE(eR, 1e-12) << "link " << frame.name << " sample " << s;
    }
  }
  RecordProperty("worst_position_error", std::to_string(worst_p));
  RecordProperty("worst_rotation_error", std::to_string(worst_R));
  std::cout << GetParam().label << ": " << model.links().size() << " links, worst |dp| " << worst_p
            << ", worst |dR| " << worst_R << " (" << worst_link << ")\n";
}

TEST_P(TreeKinematics, FrameJacobianMatchesFiniteDifferences) {
  const Model model = load_urdf_file(path_);
  KinematicsData data(model), fd_data(model);
  Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, model.nq());
  std::mt19937_64 rng(7);
  double worst = 0;
  for (int s = 0; s < kJacobianSamples; ++s) {
    const Eigen::VectorXd q = random_configuration(model.lower_limits(), model.upper_limits(), rng);
    forward_kinematics(model, data, q);
    for (int f = 0; f < static_cast<int>(model.frames().size()); ++f) {
      frame_jacobian(model, data, f, J);
      const auto Jfd = finite_difference_jacobian(
          [&](const Eigen::VectorXd& qq) {
            forward_kinematics(model, fd_data, qq);
            return frame_pose(model, fd_data, f);
          },
          q);
      const double err = (J - Jfd).cwiseAbs().maxCoeff();
      worst = std::max(worst, err);
      ASSERT_LE(err, 1e-7) << "frame " << model.frames()[f].name << " sample " << s << "\nJ =\n"
                           << J << "\nfinite differences =\n"
                           << Jfd;
    }
  }
  std::cout << GetParam().label << ": worst |J - J_fd| " << worst << "\n";
}

TEST_P(TreeKinematics, FrameJacobianColumnsOffThePathAreZero) {
  const Model model = load_urdf_file(path_);
  KinematicsData data(model);
  Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, model.nq());
  std::mt19937_64 rng(3);
  const Eigen::VectorXd q = random_configuration(model.lower_limits(), model.upper_limits(), rng);
  forward_kinematics(model, data, q);
  for (int f = 0; f < static_cast<int>(model.frames().size()); ++f) {
    const int link = model.frames()[f].link;
    J.setConstant(123.0);  // frame_jacobian must overwrite everything
    frame_jacobian(model, data, f, J);
    for (int i = 0; i < model.nq(); ++i) {
      const Joint& joint = model.joints()[model.q_joints()[i]];
      if (!model.is_ancestor(joint.child_link, link) &&
          std::none_of(model.joints().begin(), model.joints().end(), [&](const Joint& j) {
            return j.is_mimic() && j.mimic_joint == joint.name &&
                   model.is_ancestor(j.child_link, link);
          })) {
        EXPECT_EQ(J.col(i).cwiseAbs().maxCoeff(), 0.0)
            << "frame " << model.frames()[f].name << " column " << joint.name;
      }
    }
  }
}

// Bundled robots as loaded from their YAML (seed-arm is DH with "<joint>_axis" frames, medarm
// has tool frames), plus an extra frame with a non-trivial offset on every robot.
TEST(TreeKinematicsBundled, FrameJacobianMatchesFiniteDifferences) {
  for (const std::string name : {"seed-arm", "medarm"}) {
    SCOPED_TRACE(name);
    Model model = *load_robot(name).model;
    const int last_link = static_cast<int>(model.links().size()) - 1;
    model.add_frame("offset_marker", last_link,
                    make_pose(Eigen::Vector3d(0.03, -0.05, 0.12), Eigen::Vector3d(0.3, -0.7, 1.1)));
    KinematicsData data(model), fd_data(model);
    Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, model.nq());
    std::mt19937_64 rng(8);
    for (int s = 0; s < kJacobianSamples; ++s) {
      const Eigen::VectorXd q =
          random_configuration(model.lower_limits(), model.upper_limits(), rng);
      forward_kinematics(model, data, q);
      for (int f = 0; f < static_cast<int>(model.frames().size()); ++f) {
        frame_jacobian(model, data, f, J);
        const auto Jfd = finite_difference_jacobian(
            [&](const Eigen::VectorXd& qq) {
              forward_kinematics(model, fd_data, qq);
              return frame_pose(model, fd_data, f);
            },
            q);
        ASSERT_LE((J - Jfd).cwiseAbs().maxCoeff(), 1e-7)
            << "frame " << model.frames()[f].name << " sample " << s;
      }
    }
    // The marker is its link's pose times the offset.
    const int marker = model.frame("offset_marker");
    const Eigen::Isometry3d expected = data.link_pose[last_link] * model.frames()[marker].offset;
    EXPECT_LE(position_error(frame_pose(model, data, marker), expected), 1e-15);
  }
}

INSTANTIATE_TEST_SUITE_P(Robots, TreeKinematics, ::testing::ValuesIn(urdf_robot_cases()),
                         [](const auto& info) { return info.param.label; });

}  // namespace
}  // namespace trajcal::test
