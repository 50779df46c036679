// The Ceres IK backend (solvers/ceres_ik.cpp): round trips on random reachable poses, joint
// limits, dual-arm held objects with the relative-pose constraint, position-only targets, the
// posture objective, clearance penalties, unreachable targets within the time budget, the
// Distance search, and every bad-input path. Sample sizes are small: this file is a
// correctness test, not a benchmark (the lead's ik-bench measures speed).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "problems/chain.hpp"
#include "problems/error.hpp"
#include "problems/ik_problem.hpp"
#include "problems/robot.hpp"
#include "solvers/ik_solver.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

constexpr double kTol = 1e-5;

Eigen::VectorXd midpoint(const IkProblem& p) {
  Eigen::VectorXd q(p.num_variables());
  for (int i = 0; i < q.size(); ++i)
    q[i] = std::isfinite(p.lower[i]) && std::isfinite(p.upper[i]) ? 0.5 * (p.lower[i] + p.upper[i])
                                                                  : 0.0;
  return q;
}

bool within_limits(const IkProblem& p, const Eigen::VectorXd& q) {
  if (q.size() != p.num_variables()) return false;
  for (int i = 0; i < q.size(); ++i)
    if (!(q[i] >= p.lower[i] && q[i] <= p.upper[i])) return false;
  return true;
}

IkOptions generous(std::uint64_t rng_seed = 1) {
  IkOptions o;
  o.timeout_s = 2.0;  // correctness, not speed: robust on loaded machines and sanitizer builds
  o.rng_seed = rng_seed;
  return o;
}

// Tip pose of chain c of the problem at the variables q (independent of the solver).
Eigen::Isometry3d chain_pose(const IkProblem& p, int c, const Eigen::VectorXd& q) {
  const IkChain& ic = p.chains[c];
  Eigen::VectorXd qc(ic.chain.dof());
  for (int i = 0; i < ic.chain.dof(); ++i) qc[i] = q[ic.variable[i]];
  return ic.chain.tip_pose(qc);
}

double angle_between(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
  return rotation_log(a.linear() * b.linear().transpose()).norm();
}

class SingleArm : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    seed_arm_ = new Robot(load_robot("seed-arm"));
    medarm_ = new Robot(load_robot("medarm"));
  }
  static void TearDownTestSuite() {
    delete seed_arm_;
    delete medarm_;
    seed_arm_ = medarm_ = nullptr;
  }
  static Chain seed_arm() { return seed_arm_->resolve_chain("arm"); }

  // Random reachable targets (FK of random configurations), solved from the midpoint.
  static void round_trips(const std::string& name, const Chain& chain, int samples,
                          std::uint64_t rng_seed) {
    IkProblem problem =
        IkProblem::single(name, chain, chain.tip_pose(Eigen::VectorXd::Zero(chain.dof())));
    auto solver = make_ceres_ik(problem);
    EXPECT_STREQ(solver->name(), "ceres");
    const Eigen::VectorXd mid = midpoint(problem);
    std::mt19937_64 rng(rng_seed);
    for (int s = 0; s < samples; ++s) {
      const Eigen::VectorXd q_true =
          random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
      const Eigen::Isometry3d target = chain.tip_pose(q_true);
      solver->set_target(0, target);
      const IkResult r = solver->solve(mid, generous(s + 1));
      ASSERT_TRUE(r.success()) << name << " sample " << s << ": " << r.message;
      EXPECT_LE(r.errors.position, kTol);
      EXPECT_LE(r.errors.orientation, kTol);
      EXPECT_TRUE(r.errors.within_limits);
      EXPECT_TRUE(within_limits(problem, r.q)) << name << " sample " << s;
      EXPECT_GE(r.solutions_found, 1);
      EXPECT_GE(r.iterations, 0);
      EXPECT_GT(r.time_us, 0.0);
      // FK of the returned q, computed here, reproduces the target.
      const Eigen::Isometry3d reached = chain.tip_pose(r.q);
      EXPECT_LE((reached.translation() - target.translation()).norm(), kTol * (1 + 1e-9));
      EXPECT_LE(angle_between(reached, target), kTol * (1 + 1e-9));
    }
  }

  static Robot* seed_arm_;
  static Robot* medarm_;
};
Robot* SingleArm::seed_arm_ = nullptr;
Robot* SingleArm::medarm_ = nullptr;

TEST_F(SingleArm, RoundTripsSeedArm) {
  round_trips("arm", seed_arm(), 40, 11);
}

TEST_F(SingleArm, RoundTripsMedarmLeftArm) {
  const NamedChain* left = medarm_->find_chain("left_arm");
  ASSERT_NE(left, nullptr);
  ASSERT_EQ(left->chain.dof(), 8) << "torso yaw + 7 arm joints";
  round_trips("left_arm", left->chain, 40, 12);
}

TEST_F(SingleArm, RandomSeedsAndSeedsOutsideTheLimits) {
  const Chain chain = seed_arm();
  IkProblem problem = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  problem.targets[0].pose = chain.tip_pose(Eigen::VectorXd::Constant(7, 0.3));
  auto solver = make_ceres_ik(problem);
  std::mt19937_64 rng(3);
  for (int s = 0; s < 15; ++s) {
    solver->set_target(
        0, chain.tip_pose(random_configuration(chain.lower_limits(), chain.upper_limits(), rng)));
    // Seeds up to 3x the limits: clamped into the bounds, never returned outside them.
    Eigen::VectorXd seed =
        3.0 * random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
    const IkResult r = solver->solve(seed, generous(s + 7));
    ASSERT_TRUE(r.success()) << "sample " << s << ": " << r.message;
    EXPECT_TRUE(within_limits(problem, r.q)) << "sample " << s;
  }
}

TEST_F(SingleArm, LimitsNeverViolatedEvenWithoutConvergence) {
  // Tiny iteration and attempt budgets: most solves fail, none may leave the limits.
  const Chain chain = seed_arm();
  IkProblem problem = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  auto solver = make_ceres_ik(problem);
  std::mt19937_64 rng(5);
  int failures = 0;
  for (int s = 0; s < 40; ++s) {
    solver->set_target(
        0, chain.tip_pose(random_configuration(chain.lower_limits(), chain.upper_limits(), rng)));
    IkOptions o = generous(s + 1);
    o.max_iterations = 3;
    o.max_attempts = 2;
    const IkResult r = solver->solve(
        3.0 * random_configuration(chain.lower_limits(), chain.upper_limits(), rng), o);
    EXPECT_NE(r.status, IkStatus::InvalidInput) << r.message;
    EXPECT_TRUE(within_limits(problem, r.q)) << "sample " << s;
    EXPECT_TRUE(r.errors.within_limits);
    EXPECT_LE(r.restarts, 1);
    if (!r.success()) {
      ++failures;
      EXPECT_NE(r.message.find("attempt limit"), std::string::npos) << r.message;
    }
  }
  EXPECT_GT(failures, 0) << "3 iterations should not be enough for most targets";
}

TEST_F(SingleArm, PositionOnlyTarget) {
  const Chain chain = seed_arm();
  IkProblem problem = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  problem.targets[0].kind = IkTargetKind::Position;
  auto solver = make_ceres_ik(problem);
  std::mt19937_64 rng(8);
  for (int s = 0; s < 20; ++s) {
    const Eigen::Isometry3d target =
        chain.tip_pose(random_configuration(chain.lower_limits(), chain.upper_limits(), rng));
    // Any orientation: only the position counts.
    Eigen::Isometry3d wrong_rotation = target;
    wrong_rotation.linear() =
        Eigen::AngleAxisd(2.0, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
    solver->set_target(0, wrong_rotation);
    const IkResult r = solver->solve(midpoint(problem), generous(s + 1));
    ASSERT_TRUE(r.success()) << r.message;
    EXPECT_LE((chain.tip_pose(r.q).translation() - target.translation()).norm(), kTol * (1 + 1e-9));
    EXPECT_EQ(r.errors.orientation, 0.0) << "position targets report no orientation error";
  }
}

TEST_F(SingleArm, PostureObjectivePullsTowardThePreferredConfiguration) {
  // Position-only target on a 7-joint arm: 4 redundant degrees of freedom. The posture
  // objective must pick a solution closer to the preferred configuration than the plain solve.
  const Chain chain = seed_arm();
  IkProblem plain = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  plain.targets[0].kind = IkTargetKind::Position;
  std::mt19937_64 rng(21);
  double sum_plain = 0, sum_posture = 0;
  int closer = 0;
  const int samples = 10;
  for (int s = 0; s < samples; ++s) {
    const Eigen::VectorXd preferred =
        random_configuration(0.6 * chain.lower_limits(), 0.6 * chain.upper_limits(), rng);
    Eigen::VectorXd q_target = preferred;
    for (int i = 0; i < 7; ++i)
      q_target[i] += std::uniform_real_distribution<double>(-0.3, 0.3)(rng);
    plain.targets[0].pose = chain.tip_pose(q_target);
    IkProblem with_posture = plain;
    with_posture.posture = IkPosture{preferred, 1e-2};
    auto a = make_ceres_ik(plain);
    auto b = make_ceres_ik(with_posture);
    const Eigen::VectorXd seed = midpoint(plain);
    const IkResult ra = a->solve(seed, generous(s + 1));
    const IkResult rb = b->solve(seed, generous(s + 1));
    ASSERT_TRUE(ra.success()) << ra.message;
    ASSERT_TRUE(rb.success()) << rb.message;
    EXPECT_LE(rb.errors.position, kTol);
    const double da = (ra.q - preferred).norm(), db = (rb.q - preferred).norm();
    sum_plain += da;
    sum_posture += db;
    closer += db < da;
  }
  EXPECT_LT(sum_posture, 0.5 * sum_plain)
      << "mean distance to the preferred configuration: " << sum_posture / samples
      << " with posture, " << sum_plain / samples << " without";
  EXPECT_GE(closer, samples - 1);
}

TEST_F(SingleArm, UnreachableTargetReturnsBestEffortWithinTheBudget) {
  const Chain chain = seed_arm();
  Eigen::Isometry3d far = chain.tip_pose(Eigen::VectorXd::Zero(7));
  far.translation() += Eigen::Vector3d(2.0, 0.0, 0.0);  // 2 m beyond the reach (~1.0 m)
  auto solver = make_ceres_ik(IkProblem::single("arm", chain, far));
  for (const double timeout : {0.002, 0.02}) {
    for (const IkSearch search : {IkSearch::Speed, IkSearch::Distance}) {
      IkOptions o;
      o.timeout_s = timeout;
      o.search = search;
      // No-hang bound: the budget plus one iteration and bookkeeping, within 20 ms (generous so
      // a loaded CI machine cannot trip it). Not a speed test; it must hold for one of three
      // tries, and every try must end within 50 ms (a hang fails all three).
      IkResult r;
      double best_time = std::numeric_limits<double>::infinity();
      for (int attempt = 0; attempt < 3 && best_time > timeout * 1e6 + 20000.0; ++attempt) {
        ASSERT_NO_THROW(r = solver->solve(Eigen::VectorXd::Zero(7), o));
        EXPECT_LE(r.time_us, timeout * 1e6 + 50000.0);
        best_time = std::min(best_time, r.time_us);
      }
      EXPECT_LE(best_time, timeout * 1e6 + 20000.0);
      EXPECT_EQ(r.status, IkStatus::NotConverged) << r.message;
      EXPECT_FALSE(r.success());
      EXPECT_EQ(r.solutions_found, 0);
      ASSERT_EQ(r.q.size(), 7);
      EXPECT_TRUE(r.q.allFinite());
      EXPECT_TRUE(within_limits(solver->problem(), r.q));
      EXPECT_TRUE(std::isfinite(r.errors.position));
      EXPECT_TRUE(std::isfinite(r.errors.orientation));
      EXPECT_GT(r.errors.position, 1.0);
      EXPECT_LT(r.errors.position, 2.1) << "the best effort reaches towards the target";
      EXPECT_GE(r.restarts, 0);
      EXPECT_NE(r.message.find("no solution"), std::string::npos) << r.message;
      EXPECT_NE(r.message.find("time budget"), std::string::npos) << r.message;
    }
  }
}

TEST_F(SingleArm, DistanceSearchIsAtLeastAsCloseAsSpeed) {
  const Chain chain = seed_arm();
  IkProblem problem = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  auto solver = make_ceres_ik(problem);
  std::mt19937_64 rng(13);
  int more_solutions = 0;
  for (int s = 0; s < 5; ++s) {
    solver->set_target(
        0, chain.tip_pose(random_configuration(chain.lower_limits(), chain.upper_limits(), rng)));
    const Eigen::VectorXd seed =
        random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
    IkOptions o;
    o.timeout_s = 0.01;
    o.rng_seed = 100 + s;
    o.search = IkSearch::Speed;
    const IkResult speed = solver->solve(seed, o);
    o.search = IkSearch::Distance;
    const IkResult distance = solver->solve(seed, o);
    ASSERT_TRUE(speed.success()) << speed.message;
    ASSERT_TRUE(distance.success()) << distance.message;
    EXPECT_EQ(speed.solutions_found, 1);
    EXPECT_GE(distance.solutions_found, 1);
    more_solutions += distance.solutions_found > 1;
    EXPECT_LE((distance.q - seed).norm(), (speed.q - seed).norm() + 1e-12) << "sample " << s;
    EXPECT_LE(distance.errors.position, kTol);
    EXPECT_LE(distance.errors.orientation, kTol);
  }
  EXPECT_GT(more_solutions, 0) << "Distance keeps restarting after the first solution";
}

TEST_F(SingleArm, ReuseAcrossSolvesAndOwnCopyOfTheProblem) {
  const Chain chain = seed_arm();
  const Eigen::VectorXd q_true = Eigen::VectorXd::Constant(7, 0.4);
  std::unique_ptr<IkSolver> solver;
  {
    IkProblem temporary = IkProblem::single("arm", chain, chain.tip_pose(q_true));
    solver = make_ceres_ik(temporary);
    temporary.targets[0].pose.translation().x() += 5.0;  // must not reach the solver
  }                                                      // the caller's problem is gone
  EXPECT_LE((solver->problem().targets[0].pose.translation() - chain.tip_pose(q_true).translation())
                .norm(),
            0.0);
  const IkResult first = solver->solve(Eigen::VectorXd::Zero(7), generous());
  ASSERT_TRUE(first.success()) << first.message;
  // Same inputs, same answer: nothing of the previous solve leaks into the next one.
  const IkResult again = solver->solve(Eigen::VectorXd::Zero(7), generous());
  ASSERT_TRUE(again.success());
  EXPECT_EQ(first.q, again.q);
  EXPECT_EQ(first.iterations, again.iterations);
  // A moved solver keeps working (the evaluator points into the solver object, not the handle).
  std::unique_ptr<IkSolver> moved = std::move(solver);
  moved->set_target(0, chain.tip_pose(Eigen::VectorXd::Constant(7, -0.2)));
  const IkResult other = moved->solve(Eigen::VectorXd::Zero(7), generous());
  ASSERT_TRUE(other.success()) << other.message;
  EXPECT_LE((chain.tip_pose(other.q).translation() -
             chain.tip_pose(Eigen::VectorXd::Constant(7, -0.2)).translation())
                .norm(),
            kTol);
}

TEST_F(SingleArm, UnboundedAndFixedJoints) {
  const Chain chain = seed_arm();
  IkProblem problem = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  const double inf = std::numeric_limits<double>::infinity();
  problem.lower[0] = -inf;  // continuous base joint
  problem.upper[0] = inf;
  problem.upper[6] = inf;                      // half-bounded
  problem.lower[2] = problem.upper[2] = 0.25;  // joint 3 locked
  Eigen::VectorXd q_true = Eigen::VectorXd::Constant(7, -0.5);
  q_true[0] = 4.0;  // beyond the original +-170 deg
  q_true[2] = 0.25;
  problem.targets[0].pose = chain.tip_pose(q_true);
  auto solver = make_ceres_ik(problem);
  const IkResult r = solver->solve(Eigen::VectorXd::Zero(7), generous());
  ASSERT_TRUE(r.success()) << r.message;
  EXPECT_EQ(r.q[2], 0.25) << "a joint with lower == upper stays put";
  EXPECT_TRUE(r.q.allFinite());
  EXPECT_GE(r.q[6], problem.lower[6]);
  EXPECT_LE(r.errors.position, kTol);
}

TEST_F(SingleArm, InvalidSeedsAreRejectedWithAMessage) {
  const Chain chain = seed_arm();
  auto solver =
      make_ceres_ik(IkProblem::single("arm", chain, chain.tip_pose(Eigen::VectorXd::Zero(7))));
  IkResult r;
  ASSERT_NO_THROW(r = solver->solve(Eigen::VectorXd::Zero(6), IkOptions{}));
  EXPECT_EQ(r.status, IkStatus::InvalidInput);
  EXPECT_NE(r.message.find("seed has 6 values"), std::string::npos) << r.message;
  EXPECT_NE(r.message.find("7 variables"), std::string::npos) << r.message;

  Eigen::VectorXd nan_seed = Eigen::VectorXd::Zero(7);
  nan_seed[3] = std::nan("");
  ASSERT_NO_THROW(r = solver->solve(nan_seed, IkOptions{}));
  EXPECT_EQ(r.status, IkStatus::InvalidInput);
  EXPECT_NE(r.message.find("seed value 4"), std::string::npos) << r.message;
  EXPECT_NE(r.message.find("joint4"), std::string::npos) << r.message;
  EXPECT_NE(r.message.find("not finite"), std::string::npos) << r.message;

  Eigen::VectorXd inf_seed = Eigen::VectorXd::Zero(7);
  inf_seed[0] = -std::numeric_limits<double>::infinity();
  r = solver->solve(inf_seed, IkOptions{});
  EXPECT_EQ(r.status, IkStatus::InvalidInput);
  EXPECT_NE(r.message.find("joint1"), std::string::npos) << r.message;

  IkOptions bad;
  bad.timeout_s = 0.0;
  r = solver->solve(Eigen::VectorXd::Zero(7), bad);
  EXPECT_EQ(r.status, IkStatus::InvalidInput);
  EXPECT_NE(r.message.find("timeout_s"), std::string::npos) << r.message;
  bad.timeout_s = std::numeric_limits<double>::infinity();
  r = solver->solve(Eigen::VectorXd::Zero(7), bad);
  EXPECT_EQ(r.status, IkStatus::InvalidInput) << "an unbounded solve needs an attempt limit";
  bad.max_attempts = 2;
  r = solver->solve(Eigen::VectorXd::Zero(7), bad);
  EXPECT_TRUE(r.success()) << r.message;
  EXPECT_STREQ(to_string(IkStatus::InvalidInput), "invalid_input");
}

TEST_F(SingleArm, InvalidProblemsThrowClearErrors) {
  const Chain chain = seed_arm();
  // A non-unit quaternion gives a scaled rotation matrix: not a rigid transform.
  Eigen::Isometry3d scaled = Eigen::Isometry3d::Identity();
  scaled.linear() = Eigen::Quaterniond(1.0, 0.5, 0.0, 0.0).toRotationMatrix();  // |q| != 1
  try {
    make_ceres_ik(IkProblem::single("arm", chain, scaled));
    FAIL() << "a non-rigid target must be rejected";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("IK target 1"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("rigid"), std::string::npos) << e.what();
  }
  Eigen::Isometry3d sheared = Eigen::Isometry3d::Identity();
  sheared.linear()(0, 1) = 0.3;
  EXPECT_THROW(make_ceres_ik(IkProblem::single("arm", chain, sheared)), Error);

  IkProblem no_targets = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  no_targets.targets.clear();
  EXPECT_THROW(make_ceres_ik(no_targets), Error);
  IkProblem bad_bounds = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  bad_bounds.lower[1] = 1.0;
  bad_bounds.upper[1] = -1.0;
  try {
    make_ceres_ik(bad_bounds);
    FAIL() << "crossed bounds must be rejected";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("joint2"), std::string::npos) << e.what();
  }

  // set_target validates too and leaves the solver unchanged on error.
  auto solver =
      make_ceres_ik(IkProblem::single("arm", chain, chain.tip_pose(Eigen::VectorXd::Zero(7))));
  const Eigen::Isometry3d before = solver->problem().targets[0].pose;
  EXPECT_THROW(solver->set_target(0, scaled), Error);
  EXPECT_TRUE(solver->problem().targets[0].pose.matrix() == before.matrix());
  EXPECT_THROW(solver->set_target(1, before), Error);
  EXPECT_THROW(solver->set_target(-1, before), Error);
  EXPECT_THROW(solver->set_relative(Eigen::Isometry3d::Identity()), Error)
      << "no relative-pose constraint";
  EXPECT_TRUE(solver->solve(Eigen::VectorXd::Zero(7), generous()).success());
}

// A fake clearance: height of the seed-arm elbow (DH frame 4) above a horizontal plane,
// d(q) = z_elbow(q) - plane_z >= min_distance. Allocation-free evaluate().
class ElbowAbovePlane : public IkClearance {
 public:
  ElbowAbovePlane(const Chain& elbow_chain, int num_variables, double plane_z, double min_distance)
      : chain_(elbow_chain),
        data_(chain_),
        J_(6, chain_.dof()),
        q_(chain_.dof()),
        n_(num_variables),
        plane_z_(plane_z),
        min_distance_(min_distance) {}
  int num_constraints() const override { return 1; }
  double min_distance() const override { return min_distance_; }
  void evaluate(const Eigen::Ref<const Eigen::VectorXd>& q, double* distances,
                double* jacobian) const override {
    q_ = q.head(chain_.dof());  // the elbow chain's joints are the first variables
    const Eigen::Isometry3d T = chain_.jacobian(data_, q_, J_);
    distances[0] = T.translation().z() - plane_z_;
    if (jacobian) {
      for (int j = 0; j < n_; ++j) jacobian[j] = j < chain_.dof() ? J_(2, j) : 0.0;
    }
  }
  double height(const Eigen::VectorXd& q) const {
    return chain_.tip_pose(q.head(chain_.dof())).translation().z();
  }

 private:
  Chain chain_;
  mutable ChainData data_;
  mutable Eigen::Matrix<double, 6, Eigen::Dynamic> J_;
  mutable Eigen::VectorXd q_;
  int n_;
  double plane_z_, min_distance_;
};

TEST_F(SingleArm, ClearancePenaltyIsRespected) {
  const Chain chain = seed_arm();
  const Chain elbow = seed_arm_->resolve_chain("base:link4");
  ASSERT_EQ(elbow.dof(), 4);
  IkProblem plain = IkProblem::single("arm", chain, Eigen::Isometry3d::Identity());
  auto plain_solver = make_ceres_ik(plain);
  std::mt19937_64 rng(17);
  int tested = 0;
  for (int s = 0; s < 200 && tested < 5; ++s) {
    const Eigen::VectorXd q_true =
        random_configuration(chain.lower_limits(), chain.upper_limits(), rng);
    plain_solver->set_target(0, chain.tip_pose(q_true));
    const IkResult free = plain_solver->solve(midpoint(plain), generous(s + 1));
    ASSERT_TRUE(free.success()) << free.message;
    // Keep the elbow at least 2 cm above q_true's elbow height minus 1 cm: q_true satisfies it
    // with a 1 cm margin. Only tasks where the unconstrained answer violates it are useful.
    const auto probe = std::make_shared<ElbowAbovePlane>(elbow, 7, 0.0, 0.0);
    const double h_true = probe->height(q_true), h_free = probe->height(free.q);
    const double plane = h_true - 0.03, d_min = 0.02;
    if (h_free - plane >= d_min - 0.01) continue;  // the plain solution is (nearly) fine already
    ++tested;
    IkProblem constrained = plain;
    constrained.targets[0].pose = chain.tip_pose(q_true);
    const auto clearance = std::make_shared<ElbowAbovePlane>(elbow, 7, plane, d_min);
    constrained.clearances.push_back(clearance);
    auto solver = make_ceres_ik(constrained);
    const IkResult r = solver->solve(midpoint(plain), generous(s + 1));
    ASSERT_TRUE(r.success()) << "task " << s << ": " << r.message;
    EXPECT_GE(r.errors.min_clearance_margin, 0.0);
    EXPECT_GE(clearance->height(r.q) - plane, d_min) << "elbow height " << clearance->height(r.q);
    EXPECT_LE(r.errors.position, kTol);
    EXPECT_LE(r.errors.orientation, kTol);
    // The plain solution reports its violation through the same evaluator.
    IkEvaluator check(constrained);
    EXPECT_LT(check.errors(free.q).min_clearance_margin, 0.0);
    EXPECT_FALSE(check.errors(free.q).converged(constrained));
  }
  EXPECT_GE(tested, 3) << "too few tasks where the clearance matters";
}

TEST_F(SingleArm, UnsatisfiableClearanceIsNotConverged) {
  const Chain chain = seed_arm();
  const Chain elbow = seed_arm_->resolve_chain("base:link4");
  const Eigen::VectorXd q_true = Eigen::VectorXd::Constant(7, 0.3);
  IkProblem problem = IkProblem::single("arm", chain, chain.tip_pose(q_true));
  // The elbow can never be 2 m above the floor of the base frame.
  problem.clearances.push_back(std::make_shared<ElbowAbovePlane>(elbow, 7, 2.0, 0.0));
  auto solver = make_ceres_ik(problem);
  IkOptions o;
  o.timeout_s = 0.005;
  const IkResult r = solver->solve(Eigen::VectorXd::Zero(7), o);
  EXPECT_EQ(r.status, IkStatus::NotConverged) << r.message;
  EXPECT_LT(r.errors.min_clearance_margin, 0.0);
  EXPECT_NE(r.message.find("clearance margin"), std::string::npos) << r.message;
  EXPECT_LE(r.time_us, o.timeout_s * 1e6 + 50000.0) << "no hang";
}

// --- dual arm -------------------------------------------------------------------------------

class DualArmIk : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { medarm_ = new Robot(load_robot("medarm")); }
  static void TearDownTestSuite() {
    delete medarm_;
    medarm_ = nullptr;
  }
  static Robot* medarm_;
};
Robot* DualArmIk::medarm_ = nullptr;

TEST_F(DualArmIk, HeldObjectSolutionsMeetTheRelativePose) {
  ASSERT_TRUE(medarm_->dual_arm.has_value());
  const DualArm& dual = *medarm_->dual_arm;
  const Model& model = *medarm_->model;
  // Targets and grasp are replaced per task below.
  const IkProblem problem =
      IkProblem::held_object(dual, model.q_names(), Eigen::Isometry3d::Identity(),
                             Eigen::Isometry3d::Identity(), Eigen::Isometry3d::Identity());
  auto solver = make_ceres_ik(problem);
  const IkProblem& p = solver->problem();

  // The shared torso joint is one variable, used by both chains.
  ASSERT_EQ(p.num_variables(), 15);
  ASSERT_EQ(std::count(p.variable_names.begin(), p.variable_names.end(), "torso_yaw"), 1);
  const int torso =
      static_cast<int>(std::find(p.variable_names.begin(), p.variable_names.end(), "torso_yaw") -
                       p.variable_names.begin());
  ASSERT_EQ(p.chains.size(), 2u);
  EXPECT_EQ(std::count(p.chains[0].variable.begin(), p.chains[0].variable.end(), torso), 1);
  EXPECT_EQ(std::count(p.chains[1].variable.begin(), p.chains[1].variable.end(), torso), 1);
  ASSERT_TRUE(p.relative.has_value());

  std::mt19937_64 rng(23);
  const Eigen::VectorXd mid = midpoint(p);
  for (int s = 0; s < 12; ++s) {
    // A reachable task: the object where random configurations put it.
    const Eigen::VectorXd q_model =
        random_configuration(model.lower_limits(), model.upper_limits(), rng);
    Eigen::Isometry3d L, R;
    dual.poses(q_model, L, R);
    // Both tool poses and the grasp between them (tool_left^-1 tool_right) from that FK.
    solver->set_target(0, L);
    solver->set_target(1, R);
    solver->set_relative(L.inverse() * R);
    const IkResult r = solver->solve(mid, generous(s + 1));
    ASSERT_TRUE(r.success()) << "task " << s << ": " << r.message;
    EXPECT_TRUE(within_limits(p, r.q));
    EXPECT_LE(r.errors.position, kTol);
    EXPECT_LE(r.errors.orientation, kTol);
    EXPECT_LE(r.errors.relative_position, kTol);
    EXPECT_LE(r.errors.relative_orientation, kTol);
    // Independent check with the chains: both tool poses and their relative pose.
    const Eigen::Isometry3d Ls = chain_pose(p, 0, r.q), Rs = chain_pose(p, 1, r.q);
    EXPECT_LE((Ls.translation() - L.translation()).norm(), kTol * (1 + 1e-9));
    EXPECT_LE((Rs.translation() - R.translation()).norm(), kTol * (1 + 1e-9));
    EXPECT_LE(angle_between(Ls, L), kTol * (1 + 1e-9));
    EXPECT_LE(angle_between(Rs, R), kTol * (1 + 1e-9));
    const Eigen::Isometry3d rel = Ls.inverse() * Rs, rel_target = L.inverse() * R;
    EXPECT_LE((rel.translation() - rel_target.translation()).norm(), kTol * (1 + 1e-9));
    EXPECT_LE(angle_between(rel, rel_target), kTol * (1 + 1e-9));
  }
}

TEST_F(DualArmIk, HeldObjectFromObjectAndGrasps) {
  // The object pose comes from FK of the left arm; the right grasp is what the right arm holds
  // in that configuration, so the task is reachable; targets come from held_object itself.
  const DualArm& dual = *medarm_->dual_arm;
  const Model& model = *medarm_->model;
  std::mt19937_64 rng(29);
  int solved = 0;
  for (int s = 0; s < 6; ++s) {
    const Eigen::VectorXd q_model =
        random_configuration(model.lower_limits(), model.upper_limits(), rng);
    Eigen::Isometry3d L, R;
    dual.poses(q_model, L, R);
    Eigen::Isometry3d grasp_left = Eigen::Isometry3d::Identity();
    grasp_left.translation() = Eigen::Vector3d(0.0, 0.0, 0.1);
    const Eigen::Isometry3d object = L * grasp_left;
    const Eigen::Isometry3d grasp_right = R.inverse() * object;
    auto solver = make_ceres_ik(
        IkProblem::held_object(dual, model.q_names(), object, grasp_left, grasp_right));
    const IkResult r = solver->solve(midpoint(solver->problem()), generous(s + 1));
    ASSERT_TRUE(r.success()) << "task " << s << ": " << r.message;
    EXPECT_LE(r.errors.relative_position, kTol);
    EXPECT_LE(r.errors.relative_orientation, kTol);
    const Eigen::Isometry3d object_left = chain_pose(solver->problem(), 0, r.q) * grasp_left;
    const Eigen::Isometry3d object_right = chain_pose(solver->problem(), 1, r.q) * grasp_right;
    EXPECT_LE((object_left.translation() - object.translation()).norm(), 2 * kTol);
    EXPECT_LE((object_right.translation() - object.translation()).norm(), 2 * kTol);
    solved += r.success();
  }
  EXPECT_EQ(solved, 6);
}

TEST_F(DualArmIk, UnreachableHeldObjectKeepsTheGrasp) {
  // The object 2 m in front of the robot: infeasible. The best effort gives up the targets
  // but keeps the relative pose of the hands (the object stays held).
  const DualArm& dual = *medarm_->dual_arm;
  const Model& model = *medarm_->model;
  Eigen::Isometry3d L, R;
  dual.poses(Eigen::VectorXd::Zero(model.nq()), L, R);
  Eigen::Isometry3d grasp_left = Eigen::Isometry3d::Identity();
  grasp_left.translation() = Eigen::Vector3d(0.0, 0.0, 0.1);
  Eigen::Isometry3d object = L * grasp_left;
  const Eigen::Isometry3d grasp_right = R.inverse() * object;
  object.translation() += Eigen::Vector3d(2.0, 0.0, 0.0);
  auto solver =
      make_ceres_ik(IkProblem::held_object(dual, model.q_names(), object, grasp_left, grasp_right));
  IkOptions o;
  o.timeout_s = 0.1;  // the grasp-keeping refinement gets 10 % of it, even on a loaded machine
  IkResult r;
  double best_time = std::numeric_limits<double>::infinity();  // see UnreachableTarget...
  for (int attempt = 0; attempt < 3 && best_time > o.timeout_s * 1e6 + 20000.0; ++attempt) {
    ASSERT_NO_THROW(r = solver->solve(midpoint(solver->problem()), o));
    EXPECT_LE(r.time_us, o.timeout_s * 1e6 + 50000.0);
    best_time = std::min(best_time, r.time_us);
  }
  EXPECT_LE(best_time, o.timeout_s * 1e6 + 20000.0);
  EXPECT_EQ(r.status, IkStatus::NotConverged) << r.message;
  EXPECT_TRUE(r.q.allFinite());
  EXPECT_TRUE(within_limits(solver->problem(), r.q));
  EXPECT_GT(r.errors.position, 1.0);
  EXPECT_LT(r.errors.relative_position, 1e-3) << r.message;
  EXPECT_LT(r.errors.relative_orientation, 1e-3) << r.message;
}

}  // namespace
}  // namespace trajcal::test
