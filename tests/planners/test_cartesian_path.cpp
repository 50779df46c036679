// The seed paper's §4.2 Cartesian tests on the seed arm: a sinusoid and a spatial circular arc
// are fitted, feed-rate planned at 1 kHz and every sample solved by IK warm-started from the
// previous one; the IK -> FK overlap error must stay <= 1e-6 m, within joint and velocity limits.
#include <gtest/gtest.h>

#include <cmath>

#include "planners/cartesian_path.hpp"
#include "planners/feedrate.hpp"
#include "planners/nurbs.hpp"
#include "problems/error.hpp"
#include "problems/robot.hpp"

using namespace trajcal;

namespace {

struct ArmSetup {
  Robot robot = load_robot("seed-arm");
  Chain chain = robot.resolve_chain("arm");
  Eigen::VectorXd q_start = (Eigen::VectorXd(7) << 0.2, 0.5, 0.1, 0.9, 0.1, 0.6, 0.0).finished();
  Eigen::Vector3d p0 = chain.tip_pose(q_start).translation();
};

TrajectoryResult plan(const Eigen::MatrixXd& waypoints) {
  FeedrateParams p;
  p.max_feed = 0.05;  // m/s
  p.max_path_acceleration = 0.5;
  p.max_path_jerk = 5.0;
  p.chord_tolerance = 1e-6;
  p.axis_velocity = Eigen::Vector3d::Constant(0.05);
  p.axis_acceleration = Eigen::Vector3d::Constant(0.5);
  p.axis_jerk = Eigen::Vector3d::Constant(5.0);
  TrajectoryResult r = plan_trajectory(fit_nurbs(waypoints).curve, p);
  EXPECT_EQ(r.status, TrajectoryStatus::Success) << r.message;
  return r;
}

// Per-sample IK budget far above the microseconds a warm-started sample takes, so a loaded
// CI machine cannot turn scheduling delays into failures.
CartesianIkParams untimed() {
  CartesianIkParams p;
  p.timeout_s = 1.0;
  return p;
}

void expect_feasible(const CartesianIkResult& r) {
  EXPECT_TRUE(r.success) << r.message;
  EXPECT_EQ(r.failed_samples, 0);
  EXPECT_LE(r.max_position_error, 1e-6);
  EXPECT_LE(r.max_orientation_error, 1e-6);
  EXPECT_TRUE(r.within_limits);
  EXPECT_TRUE(r.velocity_feasible);
}

}  // namespace

TEST(CartesianPath, SeedPaperSinusoid) {
  ArmSetup s;
  const int m = 21;
  Eigen::MatrixXd w(3, m);
  for (int i = 0; i < m; ++i) {
    const double x = 0.1 * i / (m - 1);
    w.col(i) = s.p0 + Eigen::Vector3d(x, 0.02 * std::sin(2 * M_PI * x / 0.1), 0.0);
  }
  const TrajectoryResult traj = plan(w);
  const CartesianIkResult r = solve_cartesian_path(s.chain, s.q_start, traj, untimed());
  ASSERT_EQ(r.q.size(), traj.samples.size());
  expect_feasible(r);
}

TEST(CartesianPath, SeedPaperSpatialCircularArc) {
  ArmSetup s;
  const int m = 15;
  const double radius = 0.05;
  const Eigen::Vector3d u = Eigen::Vector3d(1, 0, 1).normalized(), v = Eigen::Vector3d(0, 1, 0);
  const Eigen::Vector3d centre = s.p0 - radius * u;  // the arc starts at p0
  Eigen::MatrixXd w(3, m);
  for (int i = 0; i < m; ++i) {
    const double a = (2 * M_PI / 3) * i / (m - 1);  // 120 degrees
    w.col(i) = centre + radius * (std::cos(a) * u + std::sin(a) * v);
  }
  const CartesianIkResult r = solve_cartesian_path(s.chain, s.q_start, plan(w), untimed());
  expect_feasible(r);
}

TEST(CartesianPath, PositionOnlyAndErrors) {
  ArmSetup s;
  Eigen::MatrixXd w(3, 2);
  w.col(0) = s.p0;
  w.col(1) = s.p0 + Eigen::Vector3d(0.03, -0.02, 0.01);
  CartesianIkParams params = untimed();
  params.hold_orientation = false;
  expect_feasible(solve_cartesian_path(s.chain, s.q_start, plan(w), params));
  EXPECT_THROW(solve_cartesian_path(s.chain, Eigen::VectorXd::Zero(3), plan(w)), Error);
  TrajectoryResult empty;
  EXPECT_THROW(solve_cartesian_path(s.chain, s.q_start, empty), Error);
}

TEST(CartesianPath, UnreachablePathIsReported) {
  ArmSetup s;
  Eigen::MatrixXd w(3, 2);
  w.col(0) = s.p0;
  w.col(1) = Eigen::Vector3d(1.5, 0, 0.34);  // beyond the 0.8 m reach
  FeedrateParams p;
  p.max_feed = 1.0;
  p.max_path_acceleration = 5;
  p.max_path_jerk = 50;
  p.axis_velocity = Eigen::Vector3d::Constant(1.0);
  p.axis_acceleration = Eigen::Vector3d::Constant(5.0);
  p.axis_jerk = Eigen::Vector3d::Constant(50.0);
  const TrajectoryResult traj = plan_trajectory(fit_nurbs(w).curve, p);
  CartesianIkParams params = untimed();
  params.timeout_s = 0.001;
  const CartesianIkResult r = solve_cartesian_path(s.chain, s.q_start, traj, params);
  EXPECT_FALSE(r.success);
  EXPECT_GT(r.failed_samples, 0);
  EXPECT_NE(r.message.find("no IK solution"), std::string::npos);
}
