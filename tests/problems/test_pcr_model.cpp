// Constant-curvature model of the planar parallel continuum robot (problems/pcr_model.cpp).
#include "problems/pcr_model.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "tests/support/allocation_counter.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal::test {
namespace {

constexpr double kEps = std::numeric_limits<double>::epsilon();

bool contains(const std::string& haystack, const std::string& needle) {
  return haystack.find(needle) != std::string::npos;
}

double cross(const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
  return a.x() * b.y() - a.y() * b.x();
}

PcrArmVector arms(std::initializer_list<double> values) {
  PcrArmVector v(static_cast<int>(values.size()));
  int i = 0;
  for (double x : values) v[i++] = x;
  return v;
}

// Reference chord and derivative in long double: the closed forms where they do not cancel
// (|u| >= 0.05), the Taylor series to u^10 below (truncation < 1e-20 relative there).
long double ref_chord(long double l, long double k) {
  const long double u = 0.5L * l * k;
  if (std::fabs(u) < 0.05L) {
    const long double u2 = u * u;
    return l * (1 - u2 / 6 + u2 * u2 / 120 - u2 * u2 * u2 / 5040 + u2 * u2 * u2 * u2 / 362880);
  }
  return 2.0L * std::sin(u) / k;
}
long double ref_chord_derivative(long double l, long double k) {
  const long double u = 0.5L * l * k;
  if (std::fabs(u) < 0.05L) {
    const long double u2 = u * u;
    const long double g =
        1.0L / 3 - u2 / 30 + u2 * u2 / 840 - u2 * u2 * u2 / 45360 + u2 * u2 * u2 * u2 / 3991680;
    return -l * l * l * k / 4 * g;
  }
  return l * std::cos(u) / k - 2.0L * std::sin(u) / (k * k);
}

std::vector<double> curvature_samples(double kmax) {
  std::vector<double> ks = {0.0,    1e-300, 1e-12, 1e-9, 1e-5, 1e-4, 1e-3, 2.4e-3,
                            2.6e-3, 0.01,   0.1,   1.0,  2.4,  2.6,  kmax};
  for (int i = 0; i <= 200; ++i) ks.push_back(kmax * i / 200.0);
  const size_t n = ks.size();
  for (size_t i = 0; i < n; ++i) ks.push_back(-ks[i]);
  return ks;
}

// The thesis's test-trajectory workspace.
std::vector<Eigen::Vector2d> workspace_grid() {
  std::vector<Eigen::Vector2d> points;
  for (int i = 0; i <= 13; ++i)
    for (int j = 0; j <= 7; ++j) points.emplace_back(0.05 + 0.03 * i, 0.05 + 0.05 * j);
  return points;
}

PcrArmVector curvatures_for(const PcrModel& model, const Eigen::Vector2d& target,
                            const PcrArmVector& signs) {
  PcrArmVector kappa(model.num_arms());
  for (int i = 0; i < model.num_arms(); ++i)
    kappa[i] = signs[i] * model.curvature_for_distance((target - model.base(i)).norm());
  return kappa;
}

PcrModel three_arm_model() {
  PcrParameters p = load_pcr("pcr");
  p.name = "pcr3";
  const Eigen::Vector2d home = PcrModel(p).home();
  p.bases.push_back(home - Eigen::Vector2d(0.0, p.arm_length));  // straight arms meet at home
  return PcrModel(p);
}

TEST(PcrChord, MatchesReferenceToRoundoff) {
  for (double l : {0.8, 0.85, 1.0}) {
    for (double k : curvature_samples(7.39)) {
      SCOPED_TRACE("l = " + std::to_string(l) + ", kappa = " + std::to_string(k));
      const double c = static_cast<double>(ref_chord(l, k));
      EXPECT_NEAR(cc_chord(l, k), c, 2e-15 * std::abs(c));
      const double dc = static_cast<double>(ref_chord_derivative(l, k));
      EXPECT_NEAR(cc_chord_derivative(l, k), dc, 2e-15 * std::abs(dc) + 1e-300);
    }
  }
}

TEST(PcrChord, LimitsAndParity) {
  const double l = 0.8;
  EXPECT_EQ(cc_chord(l, 0.0), l);
  EXPECT_EQ(cc_chord_derivative(l, 0.0), 0.0);
  EXPECT_EQ(cc_dh_dkappa(l, 0.0), 0.0);
  EXPECT_EQ(cc_h(l, 0.0, l), 0.0);
  for (double k : curvature_samples(7.39)) {
    EXPECT_EQ(cc_chord(l, k), cc_chord(l, -k));
    EXPECT_EQ(cc_chord_derivative(l, k), -cc_chord_derivative(l, -k));
    if (k > 0) {
      EXPECT_LT(cc_chord_derivative(l, k), 0.0) << k;
    }
  }
  // Strictly decreasing in |kappa| over [0, kmax], also across the series switches.
  double previous = cc_chord(l, 0.0);
  for (int i = 1; i <= 100000; ++i) {
    const double c = cc_chord(l, 7.39 * i / 100000.0);
    EXPECT_LT(c, previous);
    previous = c;
  }
  // The chord at max curvature is the exclusion radius of pcr.yaml.
  EXPECT_NEAR(cc_chord(l, 7.39), 2.0 * std::sin(0.5 * l * 7.39) / 7.39, 1e-16);
}

TEST(PcrChord, DerivativeMatchesFiniteDifferences) {
  for (double l : {0.8, 0.85}) {
    for (double k : curvature_samples(7.39)) {
      const double step = 1e-5;
      const double fd = (cc_chord(l, k + step) - cc_chord(l, k - step)) / (2 * step);
      EXPECT_NEAR(cc_chord_derivative(l, k), fd, 1e-10) << "l " << l << " kappa " << k;
      const double fd_h = (cc_h(l, k + step, 0.3) - cc_h(l, k - step, 0.3)) / (2 * step);
      EXPECT_NEAR(cc_dh_dkappa(l, k), fd_h, 1e-10) << "l " << l << " kappa " << k;
    }
  }
}

TEST(PcrChord, DhDkappaIsTheDesignFormula) {
  for (double l : {0.8, 0.85}) {
    for (double k : curvature_samples(7.39)) {
      EXPECT_EQ(cc_dh_dkappa(l, k), cc_chord_derivative(l, k) / l);
      EXPECT_NEAR(cc_h(l, k, 0.3), cc_chord(l, k) / l - 0.3 / l, 4e-16);
      if (std::abs(k) < 0.01) continue;
      // DESIGN.md: dh/dkappa = cos(kappa l / 2) / kappa - 2 sin(kappa l / 2) / (l kappa^2),
      // within the rounding of its two (cancelling) terms.
      const double t1 = std::cos(k * l / 2) / k, t2 = 2.0 * std::sin(k * l / 2) / (l * k * k);
      EXPECT_NEAR(cc_dh_dkappa(l, k), t1 - t2, 4 * kEps * (std::abs(t1) + std::abs(t2))) << k;
    }
    // -> -l^2 kappa / 12 (1 - (l kappa)^2 / 40) -> 0 at straight arms.
    for (double k : {1e-9, 1e-7, 1e-5, 1e-3}) {
      const double leading = l * l * k / 12.0 * (1.0 - l * l * k * k / 40.0);
      EXPECT_NEAR(cc_dh_dkappa(l, k), -leading, 1e-15 * leading) << k;
      EXPECT_NEAR(cc_dh_dkappa(l, -k), leading, 1e-15 * leading) << k;
    }
  }
}

TEST(PcrModel, CurvatureForDistanceInvertsTheChord) {
  for (const char* name : {"pcr", "pcr-lab"}) {
    SCOPED_TRACE(name);
    const PcrModel model(load_pcr(name));
    const double l = model.arm_length(), kmax = model.params().max_curvature;
    for (int i = 0; i <= 2000; ++i) {
      const double k = kmax * i / 2000.0;
      const double d = cc_chord(l, k);
      const double found = model.curvature_for_distance(d);
      ASSERT_TRUE(std::isfinite(found)) << k;
      EXPECT_GE(found, 0.0);
      EXPECT_LE(found, kmax);
      EXPECT_NEAR(cc_chord(l, found), d, 4 * kEps * l) << k;
      // Within the conditioning of the inverse: dk = dc / c'(k).
      const double slope = std::abs(cc_chord_derivative(l, k));
      const double tol = 1e-14 * k + (slope > 0 ? 4 * kEps * l / slope : 1e-7);
      EXPECT_NEAR(found, k, tol) << k;
    }
    for (double k : {1e-6, 1e-3, 0.01, 0.5, 3.0, 7.0}) {
      const double found = model.curvature_for_distance(cc_chord(l, k));
      EXPECT_NEAR(found, k, 1e-14 * k + 4 * kEps * l / std::abs(cc_chord_derivative(l, k)));
    }
    EXPECT_EQ(model.curvature_for_distance(l), 0.0);
    EXPECT_EQ(model.curvature_for_distance(l * (1 + 1e-13)), 0.0);
    EXPECT_EQ(model.curvature_for_distance(model.params().exclusion_radius()), kmax);
    EXPECT_TRUE(std::isnan(model.curvature_for_distance(l * (1 + 1e-9))));
    EXPECT_TRUE(std::isnan(model.curvature_for_distance(model.params().exclusion_radius() - 1e-9)));
    EXPECT_TRUE(std::isnan(model.curvature_for_distance(std::nan(""))));
    EXPECT_TRUE(std::isnan(model.curvature_for_distance(std::numeric_limits<double>::infinity())));
  }
}

TEST(PcrModel, MotorAndTendonModel) {
  const PcrModel model(load_pcr("pcr"));
  // q = kappa G l l_t / r_m = kappa 64 * 0.8 * 0.011 / 0.011.
  EXPECT_NEAR(model.motor_angle(1.0), 51.2, 1e-12);
  EXPECT_NEAR(model.max_motor_angle(), 51.2 * 7.39, 1e-10);
  EXPECT_NEAR(model.tendon_displacement(2.0), 0.8 * 0.011 * 2.0, 1e-16);
  EXPECT_NEAR(model.bending_stiffness(), 200e9 * 0.01905 * std::pow(0.000508, 3) / 12.0, 1e-15);
  for (double k : curvature_samples(7.39))
    EXPECT_NEAR(model.curvature(model.motor_angle(k)), k, 1e-15 * (1 + std::abs(k)));
  const PcrModel lab(load_pcr("pcr-lab"));
  EXPECT_NEAR(lab.motor_angle(1.0), 64.0 * 0.85 * 0.011 / 0.01108, 1e-12);

  PcrArmVector q = arms({model.motor_angle(-2.0), model.motor_angle(3.0)});
  Eigen::Vector2d from_motor, from_kappa;
  ASSERT_EQ(model.forward_from_motor(q, &from_motor), PcrFkStatus::Ok);
  ASSERT_EQ(model.forward(arms({-2.0, 3.0}), &from_kappa), PcrFkStatus::Ok);
  EXPECT_LT((from_motor - from_kappa).norm(), 1e-14);
}

TEST(PcrModel, PresetGeometry) {
  const PcrModel pcr(load_pcr("pcr"));
  EXPECT_NEAR(pcr.params().exclusion_radius(), 0.0499, 1e-4);
  const Eigen::Vector2d home = pcr.home();
  EXPECT_NEAR(home.x(), 0.25, 1e-14);
  EXPECT_NEAR(home.y(), -0.15 + std::sqrt(0.8 * 0.8 - 0.3 * 0.3), 1e-14);
  EXPECT_NEAR(home.y(), 0.5916, 1e-4);
  EXPECT_EQ(pcr.reach_all(home), PcrReach::Ok);
  EXPECT_EQ(pcr.default_bend_signs(), arms({-1.0, 1.0}));

  const PcrModel lab(load_pcr("pcr-lab"));
  EXPECT_NEAR(lab.home().x(), 0.2455, 1e-12);
  EXPECT_NEAR(lab.home().y(), 0.554, 1e-3);
  EXPECT_NEAR(lab.params().exclusion_radius(), 0.00023, 1e-5);
  EXPECT_EQ(lab.default_bend_signs(), arms({-1.0, 1.0}));
  EXPECT_EQ(lab.num_arms(), 2);
  EXPECT_EQ(lab.base(1), Eigen::Vector2d(0.662, -0.187));
}

TEST(PcrModel, ForwardMeetsEveryChordOnTheWorkspaceSide) {
  std::mt19937_64 rng(7);
  for (const char* name : {"pcr", "pcr-lab"}) {
    SCOPED_TRACE(name);
    const PcrModel model(load_pcr(name));
    const double l = model.arm_length(), kmax = model.params().max_curvature;
    std::uniform_real_distribution<double> uniform(-kmax, kmax);
    const Eigen::Vector2d o0 = model.base(0), o1 = model.base(1);
    int ok = 0, none = 0;
    for (int trial = 0; trial < 2000; ++trial) {
      const PcrArmVector kappa = arms({uniform(rng), uniform(rng)});
      Eigen::Vector2d ee;
      const PcrFkStatus status = model.forward(kappa, &ee);
      if (status == PcrFkStatus::NoIntersection) {
        // Then the chords really cannot meet.
        const double c0 = cc_chord(l, kappa[0]), c1 = cc_chord(l, kappa[1]);
        const double D = (o1 - o0).norm();
        EXPECT_TRUE(c0 + c1 < D || std::abs(c0 - c1) > D) << kappa.transpose();
        ++none;
        continue;
      }
      ASSERT_EQ(status, PcrFkStatus::Ok);
      ++ok;
      for (int i = 0; i < 2; ++i)
        EXPECT_NEAR((ee - model.base(i)).norm(), cc_chord(l, kappa[i]), 1e-12);
      EXPECT_GE(cross(o1 - o0, ee - o0), 0.0) << "below the bases: " << ee.transpose();
      EXPECT_EQ(model.reach_all(ee), PcrReach::Ok);
    }
    EXPECT_GT(ok, 200);
    EXPECT_GT(none, 0);
  }
}

TEST(PcrModel, ForwardStatus) {
  const PcrModel model(load_pcr("pcr"));
  const double kmax = model.params().max_curvature;
  Eigen::Vector2d ee;
  EXPECT_EQ(model.forward(arms({1.0, kmax * 1.001}), &ee), PcrFkStatus::CurvatureOutOfRange);
  EXPECT_EQ(model.forward(arms({-kmax * 1.001, 1.0}), &ee), PcrFkStatus::CurvatureOutOfRange);
  EXPECT_EQ(model.forward(arms({std::nan(""), 1.0}), &ee), PcrFkStatus::CurvatureOutOfRange);
  EXPECT_EQ(model.forward(arms({1.0, std::numeric_limits<double>::infinity()}), &ee),
            PcrFkStatus::CurvatureOutOfRange);
  EXPECT_EQ(model.forward(arms({1.0}), &ee), PcrFkStatus::CurvatureOutOfRange);
  EXPECT_EQ(model.forward(arms({1.0, 1.0, 1.0}), &ee), PcrFkStatus::CurvatureOutOfRange);
  // Both arms curled up: 0.05 m chords, 0.6 m apart.
  EXPECT_EQ(model.forward(arms({kmax, -kmax}), &ee), PcrFkStatus::NoIntersection);
  EXPECT_EQ(model.forward(arms({kmax * (1 + 1e-13), 0.0}), &ee), PcrFkStatus::NoIntersection);
  EXPECT_EQ(model.forward(arms({0.0, 0.0}), nullptr), PcrFkStatus::Ok);
  EXPECT_STREQ(to_string(PcrFkStatus::Ok), "ok");
  EXPECT_STREQ(to_string(PcrFkStatus::CurvatureOutOfRange), "curvature_out_of_range");
  EXPECT_STREQ(to_string(PcrFkStatus::NoIntersection), "no_intersection");
  EXPECT_STREQ(to_string(PcrFkStatus::Inconsistent), "inconsistent");
}

TEST(PcrModel, ForwardOfTheCcSolutionReturnsTheTarget) {
  for (const char* name : {"pcr", "pcr-lab"}) {
    SCOPED_TRACE(name);
    const PcrModel model(load_pcr(name));
    for (const PcrArmVector& signs : {model.default_bend_signs(), arms({1.0, -1.0})}) {
      for (const Eigen::Vector2d& target : workspace_grid()) {
        ASSERT_EQ(model.reach_all(target), PcrReach::Ok) << target.transpose();
        const PcrArmVector kappa = curvatures_for(model, target, signs);
        Eigen::Vector2d ee;
        ASSERT_EQ(model.forward(kappa, &ee), PcrFkStatus::Ok) << target.transpose();
        EXPECT_LT((ee - target).norm(), 1e-10) << target.transpose();
      }
    }
  }
}

TEST(PcrModel, EeJacobianMatchesFiniteDifferences) {
  std::mt19937_64 rng(11);
  for (const char* name : {"pcr", "pcr-lab"}) {
    SCOPED_TRACE(name);
    const PcrModel model(load_pcr(name));
    const double kmax = model.params().max_curvature;
    std::uniform_real_distribution<double> uniform(-kmax, kmax);
    int checked = 0;
    for (int trial = 0; trial < 1000; ++trial) {
      PcrArmVector kappa = arms({uniform(rng), uniform(rng)});
      if (trial % 10 == 0) kappa[trial % 20 == 0 ? 0 : 1] = 1e-7;  // near straight
      PcrEeJacobian J;
      Eigen::Vector2d ee;
      if (model.forward(kappa, &ee) != PcrFkStatus::Ok) {
        EXPECT_FALSE(model.ee_jacobian(kappa, &J));
        continue;
      }
      // Skip nearly tangent chord circles (ill-conditioned finite differences) and the
      // range limits.
      const Eigen::Vector2d g0 = (ee - model.base(0)).normalized();
      const Eigen::Vector2d g1 = (ee - model.base(1)).normalized();
      const double h = 1e-6;
      if (std::abs(cross(g0, g1)) < 0.05 || kappa.cwiseAbs().maxCoeff() > kmax - 2 * h) continue;
      ASSERT_TRUE(model.ee_jacobian(kappa, &J));
      ASSERT_EQ(J.cols(), 2);
      PcrEeJacobian fd(2, 2);
      bool ok = true;
      for (int i = 0; i < 2; ++i) {
        PcrArmVector plus = kappa, minus = kappa;
        plus[i] += h;
        minus[i] -= h;
        Eigen::Vector2d ep, em;
        ok = ok && model.forward(plus, &ep) == PcrFkStatus::Ok &&
             model.forward(minus, &em) == PcrFkStatus::Ok;
        fd.col(i) = (ep - em) / (2 * h);
      }
      if (!ok) continue;
      EXPECT_LE((J - fd).norm(), 1e-6 * J.norm() + 1e-9) << kappa.transpose() << "\n"
                                                         << J << "\n"
                                                         << fd;
      ++checked;
    }
    EXPECT_GT(checked, 200);
  }
}

TEST(PcrModel, EeJacobianRejectsTangentCircles) {
  const PcrModel model(load_pcr("pcr"));
  // Chords of 0.3 m from bases 0.6 m apart touch at one point.
  const double k = model.curvature_for_distance(0.3);
  PcrEeJacobian J;
  EXPECT_FALSE(model.ee_jacobian(arms({k, -k}), &J));
  EXPECT_FALSE(model.ee_jacobian(arms({7.39 * 1.01, 0.0}), &J));
  EXPECT_TRUE(model.ee_jacobian(arms({-1.0, 1.0}), &J));
}

TEST(PcrModel, ArmShapeIsTheCcArcEndingAtTheEndEffector) {
  std::mt19937_64 rng(5);
  for (const char* name : {"pcr", "pcr-lab"}) {
    SCOPED_TRACE(name);
    const PcrModel model(load_pcr(name));
    const double l = model.arm_length(), kmax = model.params().max_curvature;
    std::uniform_real_distribution<double> uniform(-kmax, kmax);
    int checked = 0;
    for (int trial = 0; trial < 500; ++trial) {
      PcrArmVector kappa = arms({uniform(rng), uniform(rng)});
      if (trial < 4) kappa[trial % 2] = trial < 2 ? 0.0 : 1e-9;
      Eigen::Vector2d ee;
      if (model.forward(kappa, &ee) != PcrFkStatus::Ok) continue;
      ++checked;
      for (int i = 0; i < 2; ++i) {
        const double k = kappa[i];
        const double th0 = model.base_angle(i, k, ee);
        EXPECT_LT((model.arm_point(i, k, th0, l) - ee).norm(), 1e-12) << k;
        EXPECT_LT((model.arm_point(i, k, th0, 0.0) - model.base(i)).norm(), 1e-15);
        // The tangent at the base is th0 and the curve turns counter-clockwise for k > 0.
        const double ds = 1e-6;
        const Eigen::Vector2d t0 = (model.arm_point(i, k, th0, ds) - model.base(i)) / ds;
        EXPECT_NEAR(t0.x(), std::cos(th0), 1e-5);
        EXPECT_NEAR(t0.y(), std::sin(th0), 1e-5);
        const Eigen::Vector2d t1 = (ee - model.arm_point(i, k, th0, l - ds)).normalized();
        EXPECT_NEAR(t1.x(), std::cos(th0 + k * l), 1e-5);
        EXPECT_NEAR(t1.y(), std::sin(th0 + k * l), 1e-5);
        // Constant curvature: every point is 1/|k| from the centre of the arc.
        if (std::abs(k) > 0.1) {
          const Eigen::Vector2d centre =
              model.base(i) + Eigen::Vector2d(-std::sin(th0), std::cos(th0)) / k;
          for (double s : {0.1 * l, 0.5 * l, 0.9 * l})
            EXPECT_NEAR((model.arm_point(i, k, th0, s) - centre).norm(), 1.0 / std::abs(k), 1e-12);
        }
        // The sampled shape: unit-speed (arc length l), from base to tip.
        const std::vector<Eigen::Vector2d> shape = model.arm_shape(i, k, ee, 401);
        ASSERT_EQ(shape.size(), 401u);
        EXPECT_LT((shape.front() - model.base(i)).norm(), 1e-15);
        EXPECT_LT((shape.back() - ee).norm(), 1e-12);
        double length = 0;
        for (size_t j = 1; j < shape.size(); ++j) length += (shape[j] - shape[j - 1]).norm();
        EXPECT_NEAR(length, l, 1e-5 * l);
      }
    }
    EXPECT_GT(checked, 100);
  }
}

TEST(PcrModel, MirrorSymmetryOfTheSymmetricPreset) {
  const PcrModel model(load_pcr("pcr"));
  auto mirror = [](const Eigen::Vector2d& p) { return Eigen::Vector2d(0.5 - p.x(), p.y()); };
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> uniform(-7.39, 7.39);
  int checked = 0;
  for (int trial = 0; trial < 500; ++trial) {
    const double a = uniform(rng), b = uniform(rng);
    Eigen::Vector2d ee, ee_m;
    const PcrFkStatus s = model.forward(arms({a, b}), &ee);
    ASSERT_EQ(model.forward(arms({-b, -a}), &ee_m), s);
    if (s != PcrFkStatus::Ok) continue;
    ++checked;
    EXPECT_LT((mirror(ee) - ee_m).norm(), 1e-12);
    // Arm 0 with -b is the mirror image of arm 1 with b.
    const double th1 = model.base_angle(1, b, ee), th0m = model.base_angle(0, -b, ee_m);
    for (double s : {0.0, 0.2, 0.5, 0.8})
      EXPECT_LT((mirror(model.arm_point(1, b, th1, s)) - model.arm_point(0, -b, th0m, s)).norm(),
                1e-12);
  }
  EXPECT_GT(checked, 50);
}

TEST(PcrModel, DefaultBendSignsBulgeOutward) {
  for (const char* name : {"pcr", "pcr-lab"}) {
    SCOPED_TRACE(name);
    const PcrModel model(load_pcr(name));
    const PcrArmVector signs = model.default_bend_signs();
    for (const Eigen::Vector2d& target : workspace_grid()) {
      const PcrArmVector kappa = curvatures_for(model, target, signs);
      for (int i = 0; i < 2; ++i) {
        const double k = kappa[i];
        const Eigen::Vector2d mid =
            model.arm_point(i, k, model.base_angle(i, k, target), 0.5 * model.arm_length());
        const Eigen::Vector2d chord_mid = 0.5 * (model.base(i) + target);
        // Arm 0 bulges to the left (away from arm 1), arm 1 to the right.
        if (i == 0) {
          EXPECT_LT(mid.x(), chord_mid.x()) << target.transpose();
        } else {
          EXPECT_GT(mid.x(), chord_mid.x()) << target.transpose();
        }
      }
    }
  }
}

TEST(PcrModel, ThreeArmsAreConsistentOnlyWhereTheChordsMeet) {
  const PcrModel model = three_arm_model();
  ASSERT_EQ(model.num_arms(), 3);
  const double l = model.arm_length();
  Eigen::Vector2d ee;
  EXPECT_EQ(model.forward(PcrArmVector::Zero(3), &ee), PcrFkStatus::Ok);
  EXPECT_LT((ee - PcrModel(load_pcr("pcr")).home()).norm(), 1e-12);
  EXPECT_EQ(model.default_bend_signs(), arms({-1.0, 1.0, 1.0}));

  int checked = 0;
  for (const Eigen::Vector2d& target : workspace_grid()) {
    ASSERT_EQ(model.reach_all(target), PcrReach::Ok);
    const PcrArmVector kappa = curvatures_for(model, target, model.default_bend_signs());
    ASSERT_EQ(model.forward(kappa, &ee), PcrFkStatus::Ok) << target.transpose();
    EXPECT_LT((ee - target).norm(), 1e-10);
    for (int i = 0; i < 3; ++i)
      EXPECT_NEAR((ee - model.base(i)).norm(), cc_chord(l, kappa[i]), 1e-10);

    // The Jacobian is the derivative of the least-squares point.
    PcrEeJacobian J;
    ASSERT_TRUE(model.ee_jacobian(kappa, &J));
    ASSERT_EQ(J.cols(), 3);
    const double h = 1e-6;
    for (int i = 0; i < 3; ++i) {
      if (std::abs(kappa[i]) > 7.39 - 2 * h) continue;
      PcrArmVector plus = kappa, minus = kappa;
      plus[i] += h;
      minus[i] -= h;
      Eigen::Vector2d ep, em;
      model.forward(plus, &ep);  // Inconsistent (by ~1e-7 m): ep is the least-squares point
      model.forward(minus, &em);
      const Eigen::Vector2d fd = (ep - em) / (2 * h);
      EXPECT_LE((J.col(i) - fd).norm(), 1e-6 * J.norm() + 1e-9) << target.transpose();
    }
    ++checked;
  }
  EXPECT_GT(checked, 100);

  // One arm bent differently: the three chords do not share a point.
  PcrArmVector kappa =
      curvatures_for(model, Eigen::Vector2d(0.25, 0.25), model.default_bend_signs());
  kappa[2] *= 1.2;
  EXPECT_EQ(model.forward(kappa, &ee), PcrFkStatus::Inconsistent);
  PcrEeJacobian J;
  EXPECT_FALSE(model.ee_jacobian(kappa, &J));
}

TEST(PcrModel, ReachClassifiesPoints) {
  const PcrModel model(load_pcr("pcr"));
  const double l = model.arm_length(), r = model.params().exclusion_radius();
  int arm = -2;
  EXPECT_EQ(model.reach_all(Eigen::Vector2d(0.25, 0.25), &arm), PcrReach::Ok);
  EXPECT_EQ(arm, -1);
  EXPECT_EQ(model.reach_all(Eigen::Vector2d(0.25, 2.0), &arm), PcrReach::BeyondArmLength);
  EXPECT_EQ(arm, 0);
  // Reachable from arm 0, 0.96 m from arm 1.
  EXPECT_EQ(model.reach_all(Eigen::Vector2d(-0.3, 0.3), &arm), PcrReach::BeyondArmLength);
  EXPECT_EQ(arm, 1);
  EXPECT_EQ(model.reach(0, Eigen::Vector2d(-0.3, 0.3)), PcrReach::Ok);
  // 1 cm above base 1.
  const Eigen::Vector2d near_base = model.base(1) + Eigen::Vector2d(0.0, 0.01);
  EXPECT_EQ(model.reach(1, near_base), PcrReach::InsideExclusion);
  EXPECT_EQ(model.reach_all(near_base, &arm), PcrReach::InsideExclusion);
  EXPECT_EQ(arm, 1);
  EXPECT_EQ(model.reach(0, Eigen::Vector2d(std::nan(""), 0.0)), PcrReach::NotFinite);
  EXPECT_EQ(model.reach_all(Eigen::Vector2d(0.0, std::numeric_limits<double>::infinity()), &arm),
            PcrReach::NotFinite);
  // The interval ends.
  const Eigen::Vector2d up(0.0, 1.0);
  EXPECT_EQ(model.reach(0, model.base(0) + l * up), PcrReach::Ok);
  EXPECT_EQ(model.reach(0, model.base(0) + l * (1 + 1e-9) * up), PcrReach::BeyondArmLength);
  EXPECT_EQ(model.reach(0, model.base(0) + r * up), PcrReach::Ok);
  EXPECT_EQ(model.reach(0, model.base(0) + (r - 1e-9) * up), PcrReach::InsideExclusion);

  // pcr-lab: the exclusion radius is 0.23 mm.
  const PcrModel lab(load_pcr("pcr-lab"));
  EXPECT_EQ(lab.reach(1, lab.base(1) + Eigen::Vector2d(0.0, 0.01)), PcrReach::Ok);
  EXPECT_EQ(lab.reach(1, lab.base(1) + Eigen::Vector2d(0.0, 0.0002)), PcrReach::InsideExclusion);
  EXPECT_STREQ(to_string(PcrReach::Ok), "ok");
  EXPECT_STREQ(to_string(PcrReach::BeyondArmLength), "beyond_arm_length");
  EXPECT_STREQ(to_string(PcrReach::InsideExclusion), "inside_exclusion");
  EXPECT_STREQ(to_string(PcrReach::NotFinite), "not_finite");
}

TEST(PcrModel, ConstructorRejectsBadParameters) {
  const PcrParameters good = load_pcr("pcr");
  EXPECT_NO_THROW(PcrModel{good});

  PcrParameters five = good;
  five.name = "five";
  for (int i = 0; i < 3; ++i) five.bases.emplace_back(0.1 * i, -0.3);
  std::string msg = error_message_of([&] { PcrModel{five}; });
  EXPECT_TRUE(contains(msg, "5 arms")) << msg;
  EXPECT_TRUE(contains(msg, "at most 4")) << msg;
  EXPECT_TRUE(contains(msg, "five")) << msg;

  PcrParameters bad = good;
  bad.arm_length = -0.8;
  msg = error_message_of([&] { PcrModel{bad}; });
  EXPECT_TRUE(contains(msg, "arm_length")) << msg;

  bad = good;
  bad.max_curvature = std::nan("");
  msg = error_message_of([&] { PcrModel{bad}; });
  EXPECT_TRUE(contains(msg, "max_curvature")) << msg;

  bad = good;
  bad.bases.resize(1);
  msg = error_message_of([&] { PcrModel{bad}; });
  EXPECT_TRUE(contains(msg, "bases")) << msg;

  bad = good;
  bad.bases[1] = bad.bases[0];
  msg = error_message_of([&] { PcrModel{bad}; });
  EXPECT_TRUE(contains(msg, "coincide")) << msg;

  bad = good;
  bad.bases[1] = Eigen::Vector2d(2.0, -0.15);
  msg = error_message_of([&] { PcrModel{bad}; });
  EXPECT_TRUE(contains(msg, "cannot meet")) << msg;
}

using PcrNoAllocation = NoAllocationTest;

TEST_F(PcrNoAllocation, HotLoopsAllocateNothing) {
  expect_counters_work();
  const PcrModel model(load_pcr("pcr"));
  const PcrModel three = three_arm_model();
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> uniform(-7.39, 7.39);
  std::vector<PcrArmVector> configs, configs3;
  for (int i = 0; i < 64; ++i) {
    configs.push_back(arms({uniform(rng), uniform(rng)}));
    configs3.push_back(arms({uniform(rng), uniform(rng), uniform(rng)}));
  }
  const std::vector<Eigen::Vector2d> targets = workspace_grid();
  double sink = 0;
  Eigen::Vector2d ee;
  PcrEeJacobian J;
  expect_no_allocation("cc_*", [&](int i) {
    const double k = configs[i % 64][0];
    sink +=
        cc_chord(0.8, k) + cc_chord_derivative(0.8, k) + cc_h(0.8, k, 0.3) + cc_dh_dkappa(0.8, k);
  });
  expect_no_allocation("forward", [&](int i) {
    sink += static_cast<int>(model.forward(configs[i % 64], &ee)) + ee.x();
  });
  expect_no_allocation("forward (3 arms)", [&](int i) {
    sink += static_cast<int>(three.forward(configs3[i % 64], &ee)) + ee.x();
  });
  expect_no_allocation("forward_from_motor", [&](int i) {
    sink += static_cast<int>(model.forward_from_motor(configs[i % 64] * 51.2, &ee)) + ee.x();
  });
  expect_no_allocation("ee_jacobian", [&](int i) {
    sink += model.ee_jacobian(configs[i % 64], &J) ? J(0, 0) : 0.0;
  });
  expect_no_allocation("ee_jacobian (3 arms)", [&](int i) {
    sink += three.ee_jacobian(configs3[i % 64], &J) ? J(0, 0) : 0.0;
  });
  expect_no_allocation("curvature_for_distance", [&](int i) {
    sink += model.curvature_for_distance(0.05 + 0.75 * (i % 97) / 96.0);
  });
  int arm = 0;
  expect_no_allocation("reach", [&](int i) {
    const Eigen::Vector2d& p = targets[i % targets.size()];
    sink += static_cast<int>(model.reach(i % 2, p)) + static_cast<int>(model.reach_all(p, &arm));
  });
  expect_no_allocation("base_angle / arm_point", [&](int i) {
    const Eigen::Vector2d& p = targets[i % targets.size()];
    const double th = model.base_angle(0, 2.0, p);
    sink += model.arm_point(0, 2.0, th, 0.4).x();
  });
  expect_no_allocation("home / default_bend_signs",
                       [&](int) { sink += model.home().y() + model.default_bend_signs()[0]; });
  EXPECT_TRUE(std::isfinite(sink));
}

}  // namespace
}  // namespace trajcal::test
