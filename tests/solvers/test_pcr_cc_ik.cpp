// CC inverse kinematics of the PCR (solvers/pcr_cc_ik.cpp).
#include "solvers/pcr_cc_ik.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "problems/robot.hpp"

namespace trajcal::test {
namespace {

bool contains(const std::string& haystack, const std::string& needle) {
  return haystack.find(needle) != std::string::npos;
}

// Independent reference: bisection on 2 sin(l k / 2) / k = d over (0, kmax], written from
// the thesis's Eq. 3 without the library's chord functions.
double reference_curvature(double l, double kmax, double d) {
  auto chord = [l](double k) { return k == 0.0 ? l : 2.0 * std::sin(0.5 * l * k) / k; };
  double lo = 0.0, hi = kmax;  // chord(lo) >= d >= chord(hi)
  for (int i = 0; i < 200; ++i) {
    const double mid = 0.5 * (lo + hi);
    if (mid == lo || mid == hi) break;
    (chord(mid) > d ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

std::vector<Eigen::Vector2d> workspace_grid() {
  std::vector<Eigen::Vector2d> points;
  for (int i = 0; i <= 13; ++i)
    for (int j = 0; j <= 7; ++j) points.emplace_back(0.05 + 0.03 * i, 0.05 + 0.05 * j);
  return points;
}

PcrArmVector arms(std::initializer_list<double> values) {
  PcrArmVector v(static_cast<int>(values.size()));
  int i = 0;
  for (double x : values) v[i++] = x;
  return v;
}

void expect_solution(const PcrModel& model, const Eigen::Vector2d& target,
                     const PcrIkResult& result, const PcrArmVector& signs) {
  ASSERT_TRUE(result.success()) << to_string(result.status) << ": " << result.message;
  ASSERT_EQ(result.kappa.size(), model.num_arms());
  EXPECT_EQ(result.failing_arm, -1);
  EXPECT_GE(result.time_us, 0.0);
  const double l = model.arm_length(), kmax = model.params().max_curvature;
  for (int i = 0; i < model.num_arms(); ++i) {
    const double d = (target - model.base(i)).norm();
    EXPECT_LE(std::abs(result.residual[i]), 1e-12);
    EXPECT_EQ(result.residual[i], cc_h(l, result.kappa[i], d));
    EXPECT_LE(std::abs(result.kappa[i]), kmax);
    if (result.kappa[i] != 0.0) {
      EXPECT_EQ(std::copysign(1.0, result.kappa[i]), signs[i]);
    }
    EXPECT_NEAR(std::abs(result.kappa[i]), reference_curvature(l, kmax, d), 1e-10);
    EXPECT_DOUBLE_EQ(result.motor_angles[i], model.motor_angle(result.kappa[i]));
  }
  Eigen::Vector2d ee;
  ASSERT_EQ(model.forward(result.kappa, &ee), PcrFkStatus::Ok);
  EXPECT_LT((ee - target).norm(), 1e-10);
}

TEST(PcrCcIk, SolvesTheThesisWorkspace) {
  for (const char* name : {"pcr", "pcr-lab"}) {
    SCOPED_TRACE(name);
    const PcrModel model(load_pcr(name));
    int iterations = 0;
    double time_us = 0;
    for (const Eigen::Vector2d& target : workspace_grid()) {
      SCOPED_TRACE(::testing::Message() << "target " << target.transpose());
      const PcrIkResult result = solve_pcr_cc_ik(model, target);
      expect_solution(model, target, result, model.default_bend_signs());
      EXPECT_GT(result.iterations, 0);
      EXPECT_LE(result.iterations, 20);
      iterations += result.iterations;
      time_us += result.time_us;
    }
    const double count = static_cast<double>(workspace_grid().size());
    RecordProperty(std::string(name) + "_mean_time_us", std::to_string(time_us / count));
    RecordProperty(std::string(name) + "_mean_iterations", std::to_string(iterations / count));
  }
}

TEST(PcrCcIk, AppliesTheBendSigns) {
  const PcrModel model(load_pcr("pcr"));
  for (const PcrArmVector& signs :
       {arms({1.0, -1.0}), arms({1.0, 1.0}), arms({-1.0, -1.0}), arms({2.0, -0.5})}) {
    PcrIkOptions options;
    options.bend_signs = signs;
    const PcrArmVector unit = signs.cwiseSign();
    for (const Eigen::Vector2d& target : workspace_grid()) {
      SCOPED_TRACE(::testing::Message()
                   << "target " << target.transpose() << " signs " << signs.transpose());
      expect_solution(model, target, solve_pcr_cc_ik(model, target, options), unit);
    }
  }
}

TEST(PcrCcIk, ThreeArms) {
  PcrParameters p = load_pcr("pcr");
  p.bases.emplace_back(0.25, -0.2);
  const PcrModel model(p);
  for (const Eigen::Vector2d& target : workspace_grid()) {
    SCOPED_TRACE(::testing::Message() << "target " << target.transpose());
    expect_solution(model, target, solve_pcr_cc_ik(model, target), model.default_bend_signs());
  }
}

TEST(PcrCcIk, WarmStartSavesIterations) {
  for (const char* name : {"pcr", "pcr-lab"}) {
    SCOPED_TRACE(name);
    const PcrModel model(load_pcr(name));
    // The DESIGN.md circle trajectory, 50 points.
    int cold_total = 0, warm_total = 0;
    PcrArmVector previous;
    for (int j = 0; j < 50; ++j) {
      const double phi = -M_PI / 2 + 2 * M_PI * j / 50;
      const Eigen::Vector2d target(0.25 + 0.15 * std::cos(phi), 0.25 + 0.15 * std::sin(phi));
      const PcrIkResult cold = solve_pcr_cc_ik(model, target);
      ASSERT_TRUE(cold.success()) << cold.message;
      PcrIkOptions options;
      options.warm_start = previous;
      const PcrIkResult warm = solve_pcr_cc_ik(model, target, options);
      ASSERT_TRUE(warm.success()) << warm.message;
      for (int i = 0; i < 2; ++i) EXPECT_NEAR(warm.kappa[i], cold.kappa[i], 1e-10);
      cold_total += cold.iterations;
      warm_total += warm.iterations;
      previous = warm.kappa;

      // From the answer itself (either sign): no step.
      options.warm_start = -cold.kappa;
      const PcrIkResult again = solve_pcr_cc_ik(model, target, options);
      ASSERT_TRUE(again.success()) << again.message;
      EXPECT_EQ(again.iterations, 0);
      EXPECT_EQ(again.kappa, cold.kappa);
    }
    EXPECT_LE(warm_total, cold_total);
    RecordProperty(std::string(name) + "_iterations_cold_warm",
                   std::to_string(cold_total) + "/" + std::to_string(warm_total));
  }
}

TEST(PcrCcIk, StraightArmAtExactlyTheArmLength) {
  const PcrModel model(load_pcr("pcr"));
  const double l = model.arm_length();
  // A point exactly l from base 0 (nudged to an exact floating-point distance), within reach
  // of arm 1.
  Eigen::Vector2d target = model.base(0) + l * Eigen::Vector2d(0.5, std::sqrt(0.75));
  for (int i = 0; i < 1000 && (target - model.base(0)).norm() != l; ++i)
    target.y() = std::nextafter(target.y(), (target - model.base(0)).norm() < l ? 10.0 : -10.0);
  ASSERT_EQ((target - model.base(0)).norm(), l);
  for (const PcrArmVector& warm : {PcrArmVector(), arms({3.0, 3.0})}) {
    PcrIkOptions options;
    options.warm_start = warm;
    const PcrIkResult result = solve_pcr_cc_ik(model, target, options);
    expect_solution(model, target, result, model.default_bend_signs());
    EXPECT_EQ(result.kappa[0], 0.0);
    EXPECT_EQ(result.residual[0], 0.0);
    EXPECT_EQ(result.motor_angles[0], 0.0);
  }

  // Home: both arms straight (up to the rounding of the home position).
  const PcrIkResult home = solve_pcr_cc_ik(model, model.home());
  ASSERT_TRUE(home.success()) << home.message;
  EXPECT_LT(home.kappa.cwiseAbs().maxCoeff(), 1e-6);

  // Exactly at the exclusion radius: the maximal curvature.
  const Eigen::Vector2d curled =
      model.base(1) + model.params().exclusion_radius() * Eigen::Vector2d(0.0, 1.0);
  const PcrIkResult result = solve_pcr_cc_ik(model, curled);
  ASSERT_TRUE(result.success()) << result.message;
  EXPECT_NEAR(result.kappa[1], model.params().max_curvature, 1e-12);
}

TEST(PcrCcIk, ReportsUnreachableTargets) {
  const PcrModel model(load_pcr("pcr"));
  PcrIkResult r = solve_pcr_cc_ik(model, Eigen::Vector2d(0.25, 2.0));
  EXPECT_EQ(r.status, PcrIkStatus::Unreachable);
  EXPECT_FALSE(r.success());
  EXPECT_EQ(r.failing_arm, 0);
  EXPECT_TRUE(contains(r.message, "arm 0")) << r.message;
  EXPECT_TRUE(contains(r.message, "0.8 m")) << r.message;   // the limit
  EXPECT_TRUE(contains(r.message, "2.1708")) << r.message;  // the distance

  // Within reach of arm 0 only.
  r = solve_pcr_cc_ik(model, Eigen::Vector2d(-0.3, 0.3));
  EXPECT_EQ(r.status, PcrIkStatus::Unreachable);
  EXPECT_EQ(r.failing_arm, 1);
  EXPECT_TRUE(contains(r.message, "arm 1")) << r.message;

  // 1 cm from base 1.
  r = solve_pcr_cc_ik(model, model.base(1) + Eigen::Vector2d(0.0, 0.01));
  EXPECT_EQ(r.status, PcrIkStatus::TooCloseToBase);
  EXPECT_EQ(r.failing_arm, 1);
  EXPECT_TRUE(contains(r.message, "arm 1")) << r.message;
  EXPECT_TRUE(contains(r.message, "0.01 m")) << r.message;
  EXPECT_TRUE(contains(r.message, "exclusion radius 0.0499")) << r.message;
}

TEST(PcrCcIk, RejectsInvalidInput) {
  const PcrModel model(load_pcr("pcr"));
  const double nan = std::numeric_limits<double>::quiet_NaN();
  PcrIkResult r = solve_pcr_cc_ik(model, Eigen::Vector2d(nan, 0.2));
  EXPECT_EQ(r.status, PcrIkStatus::InvalidInput);
  EXPECT_TRUE(contains(r.message, "not finite")) << r.message;
  r = solve_pcr_cc_ik(model, Eigen::Vector2d(0.2, std::numeric_limits<double>::infinity()));
  EXPECT_EQ(r.status, PcrIkStatus::InvalidInput);

  const Eigen::Vector2d target(0.25, 0.25);
  PcrIkOptions options;
  options.bend_signs = arms({1.0});
  EXPECT_EQ(solve_pcr_cc_ik(model, target, options).status, PcrIkStatus::InvalidInput);
  options.bend_signs = arms({1.0, 0.0});
  EXPECT_EQ(solve_pcr_cc_ik(model, target, options).status, PcrIkStatus::InvalidInput);
  options.bend_signs = arms({1.0, nan});
  EXPECT_EQ(solve_pcr_cc_ik(model, target, options).status, PcrIkStatus::InvalidInput);
  options = {};
  options.warm_start = arms({1.0, 2.0, 3.0});
  EXPECT_EQ(solve_pcr_cc_ik(model, target, options).status, PcrIkStatus::InvalidInput);
  options.warm_start = arms({1.0, nan});
  EXPECT_EQ(solve_pcr_cc_ik(model, target, options).status, PcrIkStatus::InvalidInput);
  options = {};
  options.tolerance = 0.0;
  EXPECT_EQ(solve_pcr_cc_ik(model, target, options).status, PcrIkStatus::InvalidInput);
}

TEST(PcrCcIk, NotConvergedWithoutIterations) {
  const PcrModel model(load_pcr("pcr"));
  PcrIkOptions options;
  options.max_iterations = 0;
  const PcrIkResult r = solve_pcr_cc_ik(model, Eigen::Vector2d(0.1, 0.1), options);
  EXPECT_EQ(r.status, PcrIkStatus::NotConverged);
  EXPECT_GE(r.failing_arm, 0);
  EXPECT_TRUE(contains(r.message, "arm " + std::to_string(r.failing_arm))) << r.message;
  EXPECT_GT(std::abs(r.residual[r.failing_arm]), 1e-12);
}

TEST(PcrCcIk, StatusNames) {
  EXPECT_STREQ(to_string(PcrIkStatus::Success), "success");
  EXPECT_STREQ(to_string(PcrIkStatus::Unreachable), "unreachable");
  EXPECT_STREQ(to_string(PcrIkStatus::TooCloseToBase), "too_close_to_base");
  EXPECT_STREQ(to_string(PcrIkStatus::NotConverged), "not_converged");
  EXPECT_STREQ(to_string(PcrIkStatus::InvalidInput), "invalid_input");
}

}  // namespace
}  // namespace trajcal::test
