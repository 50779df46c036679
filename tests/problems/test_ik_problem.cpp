// IkProblem / IkEvaluator: every residual's analytic Jacobian against central finite
// differences of the residual itself, the SO(3) helpers, validation errors, factories.
#include <gtest/gtest.h>

#include <random>

#include "problems/error.hpp"
#include "problems/ik_problem.hpp"
#include "problems/robot.hpp"
#include "tests/support/test_support.hpp"

using namespace trajcal;

namespace {

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

Eigen::Isometry3d random_pose(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized().toRotationMatrix();
  T.translation() << n(rng) * 0.3, n(rng) * 0.3, n(rng) * 0.3;
  return T;
}

// Central differences of f: R^n -> R^m.
template <typename F>
RowMatrix numeric_jacobian(F f, const Eigen::VectorXd& x, int m, double h = 1e-6) {
  RowMatrix J(m, x.size());
  Eigen::VectorXd rp(m), rm(m);
  for (Eigen::Index i = 0; i < x.size(); ++i) {
    Eigen::VectorXd xp = x, xm = x;
    xp[i] += h;
    xm[i] -= h;
    f(xp, rp.data());
    f(xm, rm.data());
    J.col(i) = (rp - rm) / (2 * h);
  }
  return J;
}

}  // namespace

TEST(So3, LogInvertsExpIncludingSmallAndLargeAngles) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> n(0.0, 1.0);
  for (double scale : {1e-9, 1e-5, 0.1, 1.0, 3.0}) {
    for (int k = 0; k < 200; ++k) {
      Eigen::Vector3d phi(n(rng), n(rng), n(rng));
      phi = phi.normalized() * std::min(scale * std::abs(n(rng)) + 1e-12, 3.1);
      const Eigen::Matrix3d R = Eigen::AngleAxisd(phi.norm(), phi.normalized()).toRotationMatrix();
      EXPECT_LT((rotation_log(R) - phi).norm(), 1e-12 * std::max(1.0, phi.norm()))
          << phi.transpose();
    }
  }
}

TEST(So3, LeftJacobianInverseMatchesFiniteDifferences) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int k = 0; k < 100; ++k) {
    Eigen::Vector3d phi(n(rng), n(rng), n(rng));
    // Inside the ball |phi| < pi where log is smooth.
    phi = phi.normalized() * (k < 10 ? 1e-6 * (k + 1) : 3.0 * (k - 9) / 91.0);
    const Eigen::Matrix3d R = Eigen::AngleAxisd(phi.norm(), phi.normalized()).toRotationMatrix();
    Eigen::Matrix3d numeric;
    const double h = 1e-6;
    for (int i = 0; i < 3; ++i) {
      const Eigen::Vector3d w = Eigen::Vector3d::Unit(i) * h;
      numeric.col(i) =
          (rotation_log(Eigen::AngleAxisd(h, w.normalized()).toRotationMatrix() * R) -
           rotation_log(Eigen::AngleAxisd(-h, w.normalized()).toRotationMatrix() * R)) /
          (2 * h);
    }
    EXPECT_LT((numeric - so3_left_jacobian_inverse(phi)).norm(), 1e-7) << phi.transpose();
  }
}

TEST(IkEvaluator, TargetResidualJacobianMatchesFiniteDifferences) {
  const Robot robot = load_robot("seed-arm");
  const Chain chain = robot.resolve_chain("arm");
  std::mt19937_64 rng(9);
  for (int k = 0; k < 50; ++k) {
    IkProblem p = IkProblem::single("arm", chain, random_pose(rng));
    IkTarget position_only;
    position_only.kind = IkTargetKind::Position;
    position_only.pose = random_pose(rng);
    position_only.position_weight = 2.0;
    p.targets.push_back(position_only);
    p.targets[0].orientation_weight = 0.5;
    IkEvaluator eval(p);
    const Eigen::VectorXd x = test::random_configuration(p.lower, p.upper, rng);
    const int m = eval.num_target_residuals();
    ASSERT_EQ(m, 9);
    Eigen::VectorXd r(m);
    RowMatrix J(m, eval.num_variables());
    eval.target_residuals(x, r.data(), J.data());
    IkEvaluator fd_eval(p);
    const RowMatrix numeric = numeric_jacobian(
        [&](const Eigen::VectorXd& xx, double* out) { fd_eval.target_residuals(xx, out, nullptr); },
        x, m);
    EXPECT_LT((numeric - J).cwiseAbs().maxCoeff(), 1e-6);
  }
}

TEST(IkEvaluator, RelativeAndPostureResidualsOnDualArm) {
  const Robot robot = load_robot("medarm");
  ASSERT_TRUE(robot.dual_arm.has_value());
  std::mt19937_64 rng(11);
  for (int k = 0; k < 30; ++k) {
    IkProblem p = IkProblem::held_object(*robot.dual_arm, robot.model->q_names(), random_pose(rng),
                                         random_pose(rng), random_pose(rng));
    ASSERT_EQ(p.num_variables(), 15);  // torso once + two arms
    p.posture = IkPosture{test::random_configuration(p.lower, p.upper, rng), 0.1};
    IkEvaluator eval(p);
    const Eigen::VectorXd x = test::random_configuration(p.lower, p.upper, rng);
    const int n = eval.num_variables();
    Eigen::VectorXd r(6);
    RowMatrix J(6, n);
    eval.relative_residuals(x, r.data(), J.data());
    IkEvaluator fd_eval(p);
    RowMatrix numeric =
        numeric_jacobian([&](const Eigen::VectorXd& xx,
                             double* out) { fd_eval.relative_residuals(xx, out, nullptr); },
                         x, 6);
    EXPECT_LT((numeric - J).cwiseAbs().maxCoeff(), 1e-6);

    Eigen::VectorXd rp(n);
    RowMatrix Jp(n, n);
    eval.posture_residuals(x, rp.data(), Jp.data());
    EXPECT_LT((rp - 0.1 * (x - p.posture->preferred)).norm(), 1e-15);
    EXPECT_LT((Jp - 0.1 * RowMatrix::Identity(n, n)).norm(), 1e-15);
  }
}

TEST(IkEvaluator, ZeroErrorAtFkOfTheSolutionAndRelativeOfHeldObject) {
  const Robot robot = load_robot("medarm");
  const DualArm& arms = *robot.dual_arm;
  std::mt19937_64 rng(13);
  const Eigen::VectorXd q =
      test::random_configuration(robot.model->lower_limits(), robot.model->upper_limits(), rng);
  const Eigen::Isometry3d object = arms.left_pose(q) * random_pose(rng);
  const Eigen::Isometry3d grasp_left = arms.left_pose(q).inverse() * object;
  const Eigen::Isometry3d grasp_right = arms.right_pose(q).inverse() * object;
  IkProblem p =
      IkProblem::held_object(arms, robot.model->q_names(), object, grasp_left, grasp_right);
  IkEvaluator eval(p);
  // Variables are the model configuration here (every model joint belongs to an arm).
  const IkErrors e = eval.errors(q);
  EXPECT_LT(e.position, 1e-12);
  EXPECT_LT(e.orientation, 1e-12);
  EXPECT_LT(e.relative_position, 1e-12);
  EXPECT_LT(e.relative_orientation, 1e-12);
  EXPECT_TRUE(e.within_limits);
  EXPECT_TRUE(e.converged(p));
}

TEST(IkProblem, ValidationNamesTheProblem) {
  const Robot robot = load_robot("seed-arm");
  const Chain chain = robot.resolve_chain("arm");
  Eigen::Isometry3d bad = Eigen::Isometry3d::Identity();
  bad.linear() *= 1.5;  // not a rotation
  EXPECT_THROW(
      {
        try {
          IkProblem::single("arm", chain, bad).validate();
        } catch (const Error& e) {
          EXPECT_NE(std::string(e.what()).find("not a finite rigid transform"), std::string::npos);
          throw;
        }
      },
      Error);
  Eigen::Isometry3d nan = Eigen::Isometry3d::Identity();
  nan.translation().x() = std::nan("");
  EXPECT_THROW(IkProblem::single("arm", chain, nan).validate(), Error);
  IkProblem p = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  p.posture = IkPosture{Eigen::VectorXd::Zero(3), 1.0};
  EXPECT_THROW(p.validate(), Error);
  p = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  p.targets[0].chain = 4;
  EXPECT_THROW(IkEvaluator{p}, Error);
}
