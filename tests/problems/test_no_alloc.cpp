// The hot loops allocate nothing (Model/Data split, DESIGN.md): FK, frame poses and
// Jacobians, Chain::tip_pose / frames / jacobian / extract, DualArm poses.
//
// This binary replaces every global operator new / delete (plain, array, sized, aligned,
// nothrow) with counting versions. Eigen's dynamic matrices allocate through std::malloc,
// not operator new, so on glibc malloc / calloc / realloc / aligned variants are counted too.
// Under AddressSanitizer (which owns the allocator) the counters are off and the tests skip.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <new>
#include <random>

#include "problems/chain.hpp"
#include "problems/kinematics.hpp"
#include "problems/robot.hpp"
#include "tests/support/allocation_counter.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

using NoAllocation = NoAllocationTest;

TEST_F(NoAllocation, CountersWork) {
  expect_counters_work();
}

TEST_F(NoAllocation, TreeKinematics) {
  const Robot robot = load_robot("medarm");
  const Model& model = *robot.model;
  KinematicsData data(model);
  std::mt19937_64 rng(1);
  std::vector<Eigen::VectorXd> qs;
  for (int i = 0; i < 16; ++i)
    qs.push_back(random_configuration(model.lower_limits(), model.upper_limits(), rng));
  Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, model.nq());
  const int tool = model.frame(robot.chains.front().chain.tip_frame());
  const int nframes = static_cast<int>(model.frames().size());
  double sink = 0;
  expect_no_allocation("forward_kinematics", [&](int i) {
    forward_kinematics(model, data, qs[i % qs.size()]);
    sink += data.link_pose.back().translation().x();
  });
  expect_no_allocation(
      "frame_pose", [&](int i) { sink += frame_pose(model, data, i % nframes).translation().y(); });
  expect_no_allocation("frame_jacobian", [&](int i) {
    frame_jacobian(model, data, (i % 2) ? tool : i % nframes, J);
    sink += J(0, 0);
  });
  EXPECT_TRUE(std::isfinite(sink));
}

TEST_F(NoAllocation, ChainKinematics) {
  for (const std::string name : {"seed-arm", "medarm"}) {
    SCOPED_TRACE(name);
    const Robot robot = load_robot(name);
    for (const NamedChain& named : robot.chains) {
      SCOPED_TRACE(named.name);
      const Chain& chain = named.chain;
      ChainData data(chain);
      std::mt19937_64 rng(2);
      std::vector<Eigen::VectorXd> qs;
      for (int i = 0; i < 16; ++i)
        qs.push_back(random_configuration(chain.lower_limits(), chain.upper_limits(), rng));
      const Eigen::VectorXd q_full = robot.model->neutral_configuration();
      Eigen::VectorXd q_chain(chain.dof());
      Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, chain.dof());
      double sink = 0;
      expect_no_allocation("Chain::tip_pose", [&](int i) {
        sink += chain.tip_pose(qs[i % qs.size()]).translation().z();
      });
      expect_no_allocation("Chain::frames", [&](int i) {
        sink += chain.frames(data, qs[i % qs.size()]).translation().z();
      });
      expect_no_allocation("Chain::jacobian", [&](int i) {
        sink += chain.jacobian(data, qs[i % qs.size()], J).translation().z() + J(2, 0);
      });
      expect_no_allocation("Chain::extract", [&](int) {
        chain.extract(q_full, q_chain);
        sink += q_chain[0];
      });
      expect_no_allocation("Chain::tip_pose on a segment", [&](int) {
        sink += chain.tip_pose(q_full.head(chain.dof())).translation().x();
      });
      EXPECT_TRUE(std::isfinite(sink));
    }
  }
}

TEST_F(NoAllocation, DualArmPoses) {
  const Robot robot = load_robot("medarm");
  ASSERT_TRUE(robot.dual_arm.has_value());
  const DualArm& dual = *robot.dual_arm;
  std::mt19937_64 rng(3);
  std::vector<Eigen::VectorXd> qs;
  for (int i = 0; i < 16; ++i)
    qs.push_back(
        random_configuration(robot.model->lower_limits(), robot.model->upper_limits(), rng));
  Eigen::Isometry3d left, right;
  double sink = 0;
  expect_no_allocation("DualArm::poses", [&](int i) {
    dual.poses(qs[i % qs.size()], left, right);
    sink += left.translation().x() + right.translation().x();
  });
  expect_no_allocation("DualArm::left_pose/right_pose", [&](int i) {
    sink += dual.left_pose(qs[i % qs.size()]).translation().y() +
            dual.right_pose(qs[i % qs.size()]).translation().y();
  });
  EXPECT_TRUE(std::isfinite(sink));
}

}  // namespace
}  // namespace trajcal::test
