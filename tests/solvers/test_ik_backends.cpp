// Both IK backends on the same well-posed problems: a square (6 joints, full pose) chain
// started near a solution has one nearby solution, so Ceres and Ipopt must return the same q.
// Also the backend factory by name.
#include <gtest/gtest.h>

#include <random>

#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "solvers/ik_solver.hpp"
#include "tests/support/test_support.hpp"

using namespace trajcal;

TEST(IkBackends, AgreeOnWellPosedProblems) {
  const Robot robot = load_robot("seed-arm");
  const Chain chain = robot.resolve_chain("base:link6");  // 6 joints, full pose: square
  ASSERT_EQ(chain.dof(), 6);
  std::mt19937_64 rng(21);
  IkProblem problem = IkProblem::single("six", chain, Eigen::Isometry3d::Identity());
  // Tight tolerances: Ceres stops at the first iterate within them, and near-singular
  // directions turn a 1e-5 pose error into a visibly different q.
  problem.position_tolerance = problem.orientation_tolerance = 1e-10;
  auto ceres = make_ik_solver("ceres", problem);
  auto ipopt = make_ik_solver("ipopt", problem);
  IkOptions options;
  options.timeout_s = 1.0;
  options.max_attempts = 1;  // from the seed only: the nearby solution
  options.max_iterations = 200;
  int compared = 0;
  for (int k = 0; k < 25; ++k) {
    // Away from the limits and from the wrist singularity (joint 6 = 0).
    Eigen::VectorXd q_true = 0.6 * test::random_configuration(problem.lower, problem.upper, rng);
    if (std::abs(q_true[4]) < 0.3) q_true[4] = 0.5;
    const Eigen::Isometry3d target = chain.tip_pose(q_true);
    Eigen::VectorXd seed = q_true;
    for (int i = 0; i < seed.size(); ++i)
      seed[i] += std::uniform_real_distribution<double>(-0.05, 0.05)(rng);
    ceres->set_target(0, target);
    ipopt->set_target(0, target);
    const IkResult a = ceres->solve(seed, options);
    const IkResult b = ipopt->solve(seed, options);
    ASSERT_TRUE(a.success()) << a.message;
    ASSERT_TRUE(b.success()) << b.message;
    EXPECT_LT((a.q - q_true).norm(), 1e-5) << k;
    EXPECT_LT((a.q - b.q).norm(), 1e-5) << k;
    ++compared;
  }
  EXPECT_EQ(compared, 25);
}

TEST(IkBackends, FactoryByName) {
  const Robot robot = load_robot("seed-arm");
  const IkProblem p =
      IkProblem::single("arm", robot.resolve_chain("arm"), Eigen::Isometry3d::Identity());
  EXPECT_STREQ(make_ik_solver("ceres", p)->name(), "ceres");
  EXPECT_STREQ(make_ik_solver("ipopt", p)->name(), "ipopt");
  try {
    make_ik_solver("snopt", p);
    FAIL() << "expected trajcal::Error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("unknown IK solver 'snopt'"), std::string::npos);
  }
}
