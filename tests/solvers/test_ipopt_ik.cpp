// The Ipopt IK backend (solvers/ipopt_ik.cpp): round trips on reachable poses (seed-arm,
// medarm's left arm, both medarm arms, a held object), joint limits, position-only targets,
// the posture objective, unreachable targets within the time budget, Distance vs Speed search,
// invalid seeds, the tolerance-band mode, a clearance constraint, and the exact Hessian
// against finite differences. Budgets are attempt counts with generous timeouts so that the
// outcomes do not depend on the machine's speed; the one timing assertion is a no-hang bound.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "problems/chain.hpp"
#include "problems/error.hpp"
#include "problems/ik_problem.hpp"
#include "problems/robot.hpp"
#include "solvers/ik_solver.hpp"
#include "solvers/ipopt_ik.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

IkOptions attempts(int max_attempts, IkSearch search = IkSearch::Speed) {
  IkOptions o;
  o.timeout_s = 5.0;  // never the binding limit: outcomes are reproducible
  o.max_attempts = max_attempts;
  o.search = search;
  return o;
}

Eigen::VectorXd midpoint(const IkProblem& p) {
  Eigen::VectorXd q(p.num_variables());
  for (int i = 0; i < q.size(); ++i)
    q[i] = std::isfinite(p.lower[i]) && std::isfinite(p.upper[i]) ? 0.5 * (p.lower[i] + p.upper[i])
                                                                  : 0.0;
  return q;
}

void expect_within_limits(const IkProblem& p, const Eigen::VectorXd& q) {
  ASSERT_EQ(q.size(), p.num_variables());
  for (int i = 0; i < q.size(); ++i) {
    EXPECT_GE(q[i], p.lower[i]) << p.variable_names[i];
    EXPECT_LE(q[i], p.upper[i]) << p.variable_names[i];
  }
}

// Pose errors of chain c at q against a target, computed from the chain directly.
void expect_pose(const IkProblem& p, int c, const Eigen::VectorXd& q,
                 const Eigen::Isometry3d& target) {
  const IkChain& ic = p.chains[c];
  Eigen::VectorXd qc(ic.chain.dof());
  for (int i = 0; i < ic.chain.dof(); ++i) qc[i] = q[ic.variable[i]];
  const Eigen::Isometry3d T = ic.chain.tip_pose(qc);
  EXPECT_LE((T.translation() - target.translation()).norm(), p.position_tolerance) << ic.name;
  EXPECT_LE(rotation_log(T.linear() * target.linear().transpose()).norm(), p.orientation_tolerance)
      << ic.name;
}

Eigen::Isometry3d chain_pose(const IkProblem& p, int c, const Eigen::VectorXd& q) {
  const IkChain& ic = p.chains[c];
  Eigen::VectorXd qc(ic.chain.dof());
  for (int i = 0; i < ic.chain.dof(); ++i) qc[i] = q[ic.variable[i]];
  return ic.chain.tip_pose(qc);
}

class IpoptIk : public ::testing::Test {
 protected:
  void SetUp() override {
    seed_arm_ = load_robot("seed-arm");
    arm_ = seed_arm_.resolve_chain("arm");
    medarm_ = load_robot("medarm");
    ASSERT_TRUE(medarm_.dual_arm.has_value());
  }
  IkProblem arm_problem(const Eigen::Isometry3d& target = Eigen::Isometry3d::Identity()) const {
    return IkProblem::single("arm", arm_, target);
  }
  Robot seed_arm_, medarm_;
  Chain arm_;
};

TEST_F(IpoptIk, RoundTripsSeedArm) {
  std::mt19937_64 rng(11);
  IkProblem p = arm_problem();
  auto solver = make_ipopt_ik(p);
  EXPECT_STREQ(solver->name(), "ipopt");
  const Eigen::VectorXd seed = midpoint(p);
  for (int k = 0; k < 12; ++k) {
    const Eigen::Isometry3d target = arm_.tip_pose(random_configuration(p.lower, p.upper, rng));
    solver->set_target(0, target);
    IkOptions o = attempts(60);
    o.rng_seed = k + 1;
    const IkResult r = solver->solve(seed, o);
    ASSERT_TRUE(r.success()) << "sample " << k << ": " << r.message;
    EXPECT_EQ(r.solutions_found, 1);
    EXPECT_GE(r.restarts, 0);
    EXPECT_GT(r.iterations, 0);
    EXPECT_GT(r.time_us, 0.0);
    EXPECT_LE(r.errors.position, p.position_tolerance);
    EXPECT_LE(r.errors.orientation, p.orientation_tolerance);
    expect_pose(p, 0, r.q, target);
    expect_within_limits(p, r.q);
  }
}

TEST_F(IpoptIk, RoundTripsMedarmLeftArm) {
  std::mt19937_64 rng(12);
  const Chain& left = medarm_.dual_arm->left();
  IkProblem p = IkProblem::single("left", left, Eigen::Isometry3d::Identity());
  auto solver = make_ipopt_ik(p);
  for (int k = 0; k < 8; ++k) {
    const Eigen::Isometry3d target = left.tip_pose(random_configuration(p.lower, p.upper, rng));
    solver->set_target(0, target);
    IkOptions o = attempts(60);
    o.rng_seed = 100 + k;
    const IkResult r = solver->solve(midpoint(p), o);
    ASSERT_TRUE(r.success()) << "sample " << k << ": " << r.message;
    expect_pose(p, 0, r.q, target);
    expect_within_limits(p, r.q);
  }
}

TEST_F(IpoptIk, SeedThatSolvesNeedsNoIteration) {
  const Eigen::VectorXd q = (Eigen::VectorXd(7) << 0.3, -0.4, 0.5, 0.7, -0.2, 0.1, 0.9).finished();
  auto solver = make_ipopt_ik(arm_problem(arm_.tip_pose(q)));
  const IkResult r = solver->solve(q, attempts(1));
  ASSERT_TRUE(r.success()) << r.message;
  EXPECT_EQ(r.iterations, 0);
  EXPECT_EQ(r.restarts, 0);
  EXPECT_LT((r.q - q).norm(), 1e-12);
}

TEST_F(IpoptIk, JointLimitsNeverViolated) {
  // Narrow limits around a reference configuration make the bounds active; solutions and
  // best-effort results alike stay inside.
  std::mt19937_64 rng(13);
  IkProblem p = arm_problem();
  const Eigen::VectorXd centre =
      (Eigen::VectorXd(7) << 0.4, 0.6, -0.3, 1.0, 0.2, -0.5, 0.1).finished();
  p.lower = centre.array() - 0.25;
  p.upper = centre.array() + 0.25;
  auto solver = make_ipopt_ik(p);
  int solved = 0;
  for (int k = 0; k < 10; ++k) {
    // Half the targets are reachable within the narrow limits, half come from the full range.
    const Eigen::VectorXd q =
        k % 2 == 0 ? random_configuration(p.lower, p.upper, rng)
                   : random_configuration(arm_.lower_limits(), arm_.upper_limits(), rng);
    solver->set_target(0, arm_.tip_pose(q));
    IkOptions o = attempts(6);
    o.rng_seed = k + 1;
    const IkResult r =
        solver->solve(random_configuration(arm_.lower_limits(), arm_.upper_limits(), rng), o);
    expect_within_limits(p, r.q);
    EXPECT_TRUE(r.errors.within_limits);
    solved += r.success();
    if (k % 2 == 0) {
      EXPECT_TRUE(r.success()) << "reachable sample " << k << ": " << r.message;
    }
  }
  EXPECT_GE(solved, 5);
}

TEST_F(IpoptIk, PositionOnlyTarget) {
  std::mt19937_64 rng(14);
  IkProblem p = arm_problem();
  p.targets[0].kind = IkTargetKind::Position;
  auto solver = make_ipopt_ik(p);
  for (int k = 0; k < 6; ++k) {
    const Eigen::Isometry3d target = arm_.tip_pose(random_configuration(p.lower, p.upper, rng));
    solver->set_target(0, target);
    const IkResult r = solver->solve(midpoint(p), attempts(30));
    ASSERT_TRUE(r.success()) << r.message;
    EXPECT_LE((chain_pose(p, 0, r.q).translation() - target.translation()).norm(),
              p.position_tolerance);
    EXPECT_EQ(r.errors.orientation, 0.0);
  }
}

TEST_F(IpoptIk, PosturePreferenceHonoured) {
  // Position-only on a 7-DOF arm leaves 4 redundant degrees of freedom: with a posture the
  // solution is pulled to the preferred configuration, without one to the seed.
  std::mt19937_64 rng(15);
  IkProblem base = arm_problem();
  base.targets[0].kind = IkTargetKind::Position;
  int better = 0;
  const int samples = 5;
  for (int k = 0; k < samples; ++k) {
    const Eigen::VectorXd q_target = random_configuration(base.lower * 0.6, base.upper * 0.6, rng);
    const Eigen::VectorXd preferred =
        (q_target + 0.3 * (random_configuration(base.lower, base.upper, rng) - q_target) * 0.5)
            .cwiseMax(base.lower)
            .cwiseMin(base.upper);
    base.targets[0].pose = arm_.tip_pose(q_target);
    IkProblem with = base;
    with.posture = IkPosture{preferred, 1e-2};
    const Eigen::VectorXd seed = midpoint(base);
    const IkResult a = make_ipopt_ik(base)->solve(seed, attempts(30));
    const IkResult b = make_ipopt_ik(with)->solve(seed, attempts(30));
    ASSERT_TRUE(a.success()) << a.message;
    ASSERT_TRUE(b.success()) << b.message;
    const double d_without = (a.q - preferred).norm(), d_with = (b.q - preferred).norm();
    EXPECT_LE(d_with, d_without + 1e-6) << "sample " << k;
    better += d_with < d_without - 1e-3;
  }
  EXPECT_GE(better, samples - 1);
}

TEST_F(IpoptIk, UnreachableTargetWithinBudget) {
  Eigen::Isometry3d target = Eigen::Isometry3d::Identity();
  target.translation() << 2.0, 0.5, 1.0;  // ~2 m away; the arm reaches 1.14 m from its base
  auto solver = make_ipopt_ik(arm_problem(target));
  IkOptions o;
  o.timeout_s = 0.02;
  IkResult r;
  EXPECT_NO_THROW(r = solver->solve(midpoint(solver->problem()), o));
  EXPECT_EQ(r.status, IkStatus::NotConverged);
  EXPECT_FALSE(r.message.empty());
  EXPECT_TRUE(std::isfinite(r.errors.position));
  EXPECT_TRUE(std::isfinite(r.errors.orientation));
  EXPECT_GT(r.errors.position, 0.5);
  EXPECT_LT(r.errors.position, 2.5);  // best effort points at the target
  EXPECT_EQ(r.q.size(), 7);
  expect_within_limits(solver->problem(), r.q);
  EXPECT_LE(r.time_us, o.timeout_s * 1e6 + 50000.0) << "no-hang bound, not a speed test";
  EXPECT_EQ(r.solutions_found, 0);
  EXPECT_GE(r.restarts, 0);
}

TEST_F(IpoptIk, DistanceSearchAtLeastAsCloseAsSpeed) {
  std::mt19937_64 rng(16);
  IkProblem p = arm_problem();
  auto solver = make_ipopt_ik(p);
  for (int k = 0; k < 4; ++k) {
    solver->set_target(0, arm_.tip_pose(random_configuration(p.lower, p.upper, rng)));
    const Eigen::VectorXd seed = random_configuration(p.lower, p.upper, rng);
    IkOptions speed = attempts(40);
    speed.rng_seed = 7;
    IkOptions distance = speed;
    distance.search = IkSearch::Distance;
    distance.max_attempts = 12;
    const IkResult s = solver->solve(seed, speed);
    const IkResult d = solver->solve(seed, distance);
    ASSERT_TRUE(s.success()) << s.message;
    ASSERT_TRUE(d.success()) << d.message;
    EXPECT_GE(d.solutions_found, 1);
    EXPECT_LE((d.q - seed).norm(), (s.q - seed).norm() + 1e-9) << "sample " << k;
  }
}

TEST_F(IpoptIk, InvalidSeedIsInvalidInput) {
  auto solver = make_ipopt_ik(arm_problem(arm_.tip_pose(Eigen::VectorXd::Constant(7, 0.2))));
  IkResult r;
  EXPECT_NO_THROW(r = solver->solve(Eigen::VectorXd::Zero(6), attempts(1)));
  EXPECT_EQ(r.status, IkStatus::InvalidInput);
  EXPECT_NE(r.message.find("6 values"), std::string::npos) << r.message;
  Eigen::VectorXd seed = Eigen::VectorXd::Zero(7);
  seed[2] = std::nan("");
  EXPECT_NO_THROW(r = solver->solve(seed, attempts(1)));
  EXPECT_EQ(r.status, IkStatus::InvalidInput);
  EXPECT_NE(r.message.find("joint3"), std::string::npos) << r.message;
  seed[2] = std::numeric_limits<double>::infinity();
  EXPECT_EQ(solver->solve(seed, attempts(1)).status, IkStatus::InvalidInput);
  IkOptions bad;
  bad.timeout_s = 0.0;
  r = solver->solve(Eigen::VectorXd::Zero(7), bad);
  EXPECT_EQ(r.status, IkStatus::InvalidInput);
  EXPECT_FALSE(r.message.empty());
  EXPECT_THROW(solver->set_target(3, Eigen::Isometry3d::Identity()), Error);
  EXPECT_THROW(solver->set_relative(Eigen::Isometry3d::Identity()), Error);
}

TEST_F(IpoptIk, NothingPrinted) {
  auto solver = make_ipopt_ik(arm_problem(arm_.tip_pose(Eigen::VectorXd::Constant(7, 0.3))));
  ::testing::internal::CaptureStdout();
  ::testing::internal::CaptureStderr();
  const IkResult r = solver->solve(Eigen::VectorXd::Zero(7), attempts(5));
  const std::string out = ::testing::internal::GetCapturedStdout();
  const std::string err = ::testing::internal::GetCapturedStderr();
  EXPECT_TRUE(r.success()) << r.message;
  EXPECT_EQ(out, "");
  EXPECT_EQ(err, "");
}

TEST_F(IpoptIk, ToleranceBandModeSucceeds) {
  std::mt19937_64 rng(17);
  IkProblem p = arm_problem();
  IpoptIkSettings settings;
  settings.pose_as_tolerance_band = true;
  auto solver = make_ipopt_ik(p, settings);
  for (int k = 0; k < 6; ++k) {
    const Eigen::Isometry3d target = arm_.tip_pose(random_configuration(p.lower, p.upper, rng));
    solver->set_target(0, target);
    IkOptions o = attempts(60);
    o.rng_seed = k + 3;
    const IkResult r = solver->solve(midpoint(p), o);
    ASSERT_TRUE(r.success()) << r.message;
    expect_pose(p, 0, r.q, target);
  }
  // The band bounds are 0.7 tol / sqrt(3) per component.
  const auto v = detail::evaluate_ipopt_ik_nlp(p, settings, midpoint(p), midpoint(p), 1.0,
                                               Eigen::VectorXd::Zero(6));
  EXPECT_NEAR(v.g_upper[0], 0.7 * p.position_tolerance / std::sqrt(3.0), 1e-18);
  EXPECT_NEAR(v.g_lower[5], -0.7 * p.orientation_tolerance / std::sqrt(3.0), 1e-18);
}

// Height of seed-arm's elbow (link4 origin) above a plane: d(q) = z_elbow(q) >= h, with the
// analytic Jacobian row from the base -> link4 chain.
class ElbowAbovePlane final : public IkClearance {
 public:
  ElbowAbovePlane(Chain elbow, double height) : elbow_(std::move(elbow)), height_(height) {}
  int num_constraints() const override { return 1; }
  double min_distance() const override { return height_; }
  void evaluate(const Eigen::Ref<const Eigen::VectorXd>& q, double* distances,
                double* jacobian) const override {
    const Eigen::VectorXd qe = q.head(elbow_.dof());
    if (jacobian == nullptr) {
      distances[0] = elbow_.tip_pose(qe).translation().z();
      return;
    }
    ChainData data(elbow_);
    Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, elbow_.dof());
    distances[0] = elbow_.jacobian(data, qe, J).translation().z();
    for (int i = 0; i < q.size(); ++i) jacobian[i] = i < elbow_.dof() ? J(2, i) : 0.0;
  }
  double height(const Eigen::VectorXd& q) const {
    return elbow_.tip_pose(q.head(elbow_.dof())).translation().z();
  }

 private:
  Chain elbow_;
  double height_;
};

TEST_F(IpoptIk, ClearanceIsAHardConstraint) {
  // Position targets whose source configuration has the elbow lower than the tip; the clearance
  // demands the elbow 3 cm higher than there, which the redundancy allows. The seed is the
  // source configuration itself: it meets the target and violates only the clearance, so
  // every solution shows the constraint at work.
  const Chain elbow = seed_arm_.resolve_chain("base:link4");
  std::mt19937_64 rng(18);
  int solved = 0, tried = 0;
  for (int k = 0; k < 400 && tried < 6; ++k) {
    const Eigen::VectorXd q = random_configuration(arm_.lower_limits(), arm_.upper_limits(), rng);
    const double z_elbow = elbow.tip_pose(q.head(4)).translation().z();
    const Eigen::Isometry3d T = arm_.tip_pose(q);
    if (z_elbow > 0.6 || T.translation().z() < z_elbow + 0.1) continue;
    ++tried;
    IkProblem p = arm_problem(T);
    p.targets[0].kind = IkTargetKind::Position;
    auto clearance = std::make_shared<ElbowAbovePlane>(elbow, z_elbow + 0.03);
    p.clearances.push_back(clearance);
    auto solver = make_ipopt_ik(p);
    const IkResult r = solver->solve(q, attempts(30));
    expect_within_limits(p, r.q);
    if (!r.success()) continue;
    ++solved;
    EXPECT_GE(clearance->height(r.q), z_elbow + 0.03) << "sample " << k;
    EXPECT_GE(r.errors.min_clearance_margin, 0.0);
    EXPECT_LE((chain_pose(p, 0, r.q).translation() - T.translation()).norm(), p.position_tolerance);
  }
  EXPECT_EQ(tried, 6);
  EXPECT_GE(solved, 5);
}

TEST_F(IpoptIk, OverDeterminedPoseBecomesABand) {
  // A 5-DOF sub-chain cannot take 6 equalities (Ipopt refuses more equalities than free
  // variables); the backend poses the target as a tolerance band instead.
  const Chain five = seed_arm_.resolve_chain("base:link5");
  ASSERT_EQ(five.dof(), 5);
  std::mt19937_64 rng(19);
  IkProblem p = IkProblem::single("five", five, Eigen::Isometry3d::Identity());
  auto solver = make_ipopt_ik(p);
  for (int k = 0; k < 2; ++k) {  // slow path (restoration phase allowed): two samples
    const Eigen::Isometry3d target = five.tip_pose(random_configuration(p.lower, p.upper, rng));
    solver->set_target(0, target);
    const IkResult r = solver->solve(midpoint(p), attempts(60));
    ASSERT_TRUE(r.success()) << r.message;
    expect_pose(p, 0, r.q, target);
  }
}

TEST_F(IpoptIk, ExactHessianWithClearanceIsRejected) {
  IkProblem p = arm_problem();
  p.clearances.push_back(
      std::make_shared<ElbowAbovePlane>(seed_arm_.resolve_chain("base:link4"), 0.1));
  IpoptIkSettings settings;
  settings.exact_hessian = true;
  EXPECT_THROW(make_ipopt_ik(p, settings), Error);
}

// ---- dual arm (medarm: torso_yaw shared by both chains) ----

class IpoptIkDual : public IpoptIk {
 protected:
  // Both tool poses at a random configuration of the problem's variables.
  void random_poses(const IkProblem& p, std::mt19937_64& rng, Eigen::Isometry3d& left,
                    Eigen::Isometry3d& right) {
    const Eigen::VectorXd q = random_configuration(p.lower, p.upper, rng);
    left = chain_pose(p, 0, q);
    right = chain_pose(p, 1, q);
  }
};

TEST_F(IpoptIkDual, BothToolPoses) {
  const DualArm& dual = *medarm_.dual_arm;
  IkProblem p = IkProblem::dual_poses(dual, medarm_.model->q_names(), Eigen::Isometry3d::Identity(),
                                      Eigen::Isometry3d::Identity());
  ASSERT_EQ(p.num_variables(), 15);
  auto solver = make_ipopt_ik(p);
  std::mt19937_64 rng(21);
  for (int k = 0; k < 4; ++k) {
    Eigen::Isometry3d L, R;
    random_poses(p, rng, L, R);
    solver->set_target(0, L);
    solver->set_target(1, R);
    IkOptions o = attempts(60);
    o.rng_seed = k + 1;
    const IkResult r = solver->solve(midpoint(p), o);
    ASSERT_TRUE(r.success()) << "sample " << k << ": " << r.message;
    expect_pose(p, 0, r.q, L);
    expect_pose(p, 1, r.q, R);
    expect_within_limits(p, r.q);
    // Cross-check against the robot's own dual-arm FK (one shared torso value).
    Eigen::VectorXd q_model = Eigen::VectorXd::Zero(dual.nq());
    const auto& names = medarm_.model->q_names();
    for (int v = 0; v < p.num_variables(); ++v)
      q_model[std::find(names.begin(), names.end(), p.variable_names[v]) - names.begin()] = r.q[v];
    Eigen::Isometry3d L2, R2;
    dual.poses(q_model, L2, R2);
    EXPECT_LE((L2.translation() - L.translation()).norm(), p.position_tolerance);
    EXPECT_LE((R2.translation() - R.translation()).norm(), p.position_tolerance);
  }
}

TEST_F(IpoptIkDual, HeldObject) {
  const DualArm& dual = *medarm_.dual_arm;
  std::mt19937_64 rng(22);
  IkProblem probe = IkProblem::dual(dual, medarm_.model->q_names());
  int solved = 0;
  for (int k = 0; k < 4; ++k) {
    Eigen::Isometry3d L, R;
    random_poses(probe, rng, L, R);
    Eigen::Isometry3d object = L;
    object.translation() = 0.5 * (L.translation() + R.translation());
    const Eigen::Isometry3d grasp_left = L.inverse() * object, grasp_right = R.inverse() * object;
    IkProblem p =
        IkProblem::held_object(dual, medarm_.model->q_names(), object, grasp_left, grasp_right);
    // Equalities leave the implied relative-pose rows out; the band mode keeps them (and
    // leaves the right target out): both must meet every tolerance.
    IpoptIkSettings settings;
    settings.pose_as_tolerance_band = k % 2 == 1;
    auto solver = make_ipopt_ik(p, settings);
    IkOptions o = attempts(80);
    o.rng_seed = k + 1;
    const IkResult r = solver->solve(midpoint(p), o);
    ASSERT_TRUE(r.success()) << "sample " << k << (settings.pose_as_tolerance_band ? " (band)" : "")
                             << ": " << r.message;
    expect_pose(p, 0, r.q, L);
    expect_pose(p, 1, r.q, R);
    EXPECT_LE(r.errors.relative_position, p.position_tolerance);
    EXPECT_LE(r.errors.relative_orientation, p.orientation_tolerance);
    const Eigen::Isometry3d rel = chain_pose(p, 0, r.q).inverse() * chain_pose(p, 1, r.q);
    EXPECT_LE((rel.translation() - p.relative->a_T_b.translation()).norm(), p.position_tolerance);
    ++solved;
  }
  EXPECT_EQ(solved, 4);
}

TEST_F(IpoptIkDual, TargetsContradictingTheRelativePose) {
  const DualArm& dual = *medarm_.dual_arm;
  std::mt19937_64 rng(23);
  IkProblem probe = IkProblem::dual(dual, medarm_.model->q_names());
  Eigen::Isometry3d L, R;
  random_poses(probe, rng, L, R);
  IkProblem p = IkProblem::held_object(dual, medarm_.model->q_names(), L,
                                       Eigen::Isometry3d::Identity(), R.inverse() * L);
  auto solver = make_ipopt_ik(p);
  Eigen::Isometry3d moved = R;
  moved.translation().x() += 0.05;  // right target 5 cm off what the relative pose implies
  solver->set_target(1, moved);
  IkOptions o = attempts(4);
  const IkResult r = solver->solve(midpoint(p), o);
  EXPECT_EQ(r.status, IkStatus::NotConverged);
  EXPECT_NE(r.message.find("contradict"), std::string::npos) << r.message;
}

// ---- the exact Hessian against finite differences of the Lagrangian gradient ----

TEST_F(IpoptIk, ExactHessianMatchesFiniteDifferences) {
  // Random points (large rotation errors) and points near the configuration the targets came
  // from (rotation errors below 0.1 rad, where the series of the log-map terms are used).
  std::mt19937_64 rng(31);
  IpoptIkSettings settings;
  settings.exact_hessian = true;
  std::vector<std::pair<IkProblem, Eigen::VectorXd>> problems;
  std::vector<bool> band;  // tolerance-band mode keeps the relative-pose rows
  {
    const Eigen::VectorXd q = random_configuration(arm_.lower_limits(), arm_.upper_limits(), rng);
    IkProblem p = arm_problem(arm_.tip_pose(q));
    problems.emplace_back(p, q);
    band.push_back(false);
    p.targets[0].kind = IkTargetKind::Position;
    problems.emplace_back(p, q);
    band.push_back(false);
  }
  {
    const DualArm& dual = *medarm_.dual_arm;
    IkProblem probe = IkProblem::dual(dual, medarm_.model->q_names());
    const Eigen::VectorXd q = random_configuration(probe.lower, probe.upper, rng);
    const Eigen::Isometry3d L = chain_pose(probe, 0, q), R = chain_pose(probe, 1, q);
    Eigen::Isometry3d grasp = Eigen::Isometry3d::Identity();
    grasp.translation() << 0.05, -0.02, 0.1;
    const IkProblem held = IkProblem::held_object(dual, medarm_.model->q_names(), L * grasp, grasp,
                                                  R.inverse() * L * grasp);
    problems.emplace_back(held, q);
    band.push_back(false);
    problems.emplace_back(held, q);
    band.push_back(true);
    problems.emplace_back(IkProblem::dual_poses(dual, medarm_.model->q_names(), L, R), q);
    band.push_back(false);
  }
  std::normal_distribution<double> noise(0.0, 0.01);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (size_t k = 0; k < problems.size(); ++k) {
    const IkProblem& p = problems[k].first;
    const int n = p.num_variables();
    settings.pose_as_tolerance_band = band[k];
    for (int trial = 0; trial < 4; ++trial) {
      Eigen::VectorXd x = random_configuration(p.lower, p.upper, rng);
      if (trial >= 2)
        for (int i = 0; i < n; ++i) x[i] = problems[k].second[i] + noise(rng);
      const Eigen::VectorXd ref = random_configuration(p.lower, p.upper, rng);
      const int m =
          static_cast<int>(detail::evaluate_ipopt_ik_nlp(p, settings, x, ref, 1.0, {}).g.size());
      Eigen::VectorXd lambda(m);
      for (int i = 0; i < m; ++i) lambda[i] = u(rng);
      const double sigma = 0.7;
      const auto v = detail::evaluate_ipopt_ik_nlp(p, settings, x, ref, sigma, lambda);
      ASSERT_EQ(v.hessian.rows(), n);
      EXPECT_LT((v.hessian - v.hessian.transpose()).norm(), 1e-12);
      // grad L = sigma grad f + J^T lambda; central differences column by column.
      const auto grad_lagrangian = [&](const Eigen::VectorXd& xx) {
        const auto w = detail::evaluate_ipopt_ik_nlp(p, settings, xx, ref, sigma, lambda);
        return Eigen::VectorXd(sigma * w.grad_f + w.jacobian.transpose() * lambda);
      };
      Eigen::MatrixXd fd(n, n);
      const double h = 1e-6;
      for (int j = 0; j < n; ++j) {
        Eigen::VectorXd xp = x, xm = x;
        xp[j] += h;
        xm[j] -= h;
        fd.col(j) = (grad_lagrangian(xp) - grad_lagrangian(xm)) / (2 * h);
      }
      EXPECT_LT((fd - v.hessian).cwiseAbs().maxCoeff(), 1e-6)
          << "problem " << k << " trial " << trial << "\nexact\n"
          << v.hessian << "\nfd\n"
          << fd;
    }
  }
}

TEST_F(IpoptIk, ExactHessianSolves) {
  std::mt19937_64 rng(32);
  IkProblem p = arm_problem();
  IpoptIkSettings settings;
  settings.exact_hessian = true;
  auto solver = make_ipopt_ik(p, settings);
  for (int k = 0; k < 5; ++k) {
    const Eigen::Isometry3d target = arm_.tip_pose(random_configuration(p.lower, p.upper, rng));
    solver->set_target(0, target);
    IkOptions o = attempts(60);
    o.rng_seed = k + 1;
    const IkResult r = solver->solve(midpoint(p), o);
    ASSERT_TRUE(r.success()) << r.message;
    expect_pose(p, 0, r.q, target);
  }
}

}  // namespace
}  // namespace trajcal::test
