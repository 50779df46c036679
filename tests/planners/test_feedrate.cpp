// Feed-rate planning and interpolation (planners/feedrate.cpp): samples at exactly k T from
// rest to rest at the curve's ends, per-axis limits, feed fluctuation, chord error, corner
// slow-down, the chord-error bound on a circle, parameter validation, finite differences of
// the sampled positions vs the reported velocity / acceleration, and an allocation-free
// interpolation step (malloc is counted on glibc, as in tests/problems/test_no_alloc.cpp).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <random>
#include <string>

#include "planners/feedrate.hpp"
#include "planners/nurbs.hpp"
#include "problems/error.hpp"
#include "tests/support/allocation_counter.hpp"

namespace {

using trajcal::FeedrateParams;
using trajcal::NurbsCurve;
using trajcal::TrajectoryResult;
using trajcal::TrajectoryStatus;

constexpr double kRel = 1e-6;

NurbsCurve fit(const Eigen::MatrixXd& waypoints) {
  return trajcal::fit_nurbs(waypoints).curve;
}

// Everything the contract promises for every plan.
void check_trajectory(const NurbsCurve& curve, const FeedrateParams& P, const TrajectoryResult& r) {
  ASSERT_EQ(r.status, TrajectoryStatus::Success) << r.message;
  ASSERT_GE(r.samples.size(), 2u);
  const double T = P.sample_period;
  const int dim = curve.dimension();
  for (std::size_t k = 0; k < r.samples.size(); ++k)
    ASSERT_LE(std::abs(r.samples[k].t - static_cast<double>(k) * T), 1e-12) << k;
  EXPECT_NEAR(r.duration, (r.samples.size() - 1) * T, 1e-12);
  const auto& a = r.samples.front();
  const auto& b = r.samples.back();
  EXPECT_EQ(a.u, curve.u_min());
  EXPECT_EQ(b.u, curve.u_max());
  EXPECT_LE((a.position - curve.point(curve.u_min())).norm(), 1e-12);
  EXPECT_LE((b.position - curve.point(curve.u_max())).norm(), 1e-12);
  EXPECT_EQ(a.feed, 0.0);
  EXPECT_EQ(b.feed, 0.0);
  EXPECT_LE(a.velocity.norm(), 1e-15);
  EXPECT_LE(b.velocity.norm(), 1e-15);
  EXPECT_NEAR(b.s, r.path_length, 1e-9 * r.path_length);
  EXPECT_NEAR(r.path_length, curve.arc_length(), 1e-8 * r.path_length);

  double worst_v = 0, worst_a = 0, worst_j = 0, feed_max = 0;
  for (const auto& x : r.samples) {
    feed_max = std::max(feed_max, x.feed);
    for (int i = 0; i < dim; ++i) {
      if (P.axis_velocity.size())
        worst_v = std::max(worst_v, std::abs(x.velocity[i]) / P.axis_velocity[i]);
      if (P.axis_acceleration.size())
        worst_a = std::max(worst_a, std::abs(x.acceleration[i]) / P.axis_acceleration[i]);
      if (P.axis_jerk.size()) worst_j = std::max(worst_j, std::abs(x.jerk[i]) / P.axis_jerk[i]);
    }
  }
  EXPECT_LE(worst_v, 1 + kRel);
  EXPECT_LE(worst_a, 1 + kRel);
  EXPECT_LE(worst_j, 1 + kRel);
  EXPECT_LE(feed_max, P.max_feed * (1 + kRel));
  EXPECT_LE(r.max_feed_fluctuation, P.feed_fluctuation_tolerance);
  EXPECT_LE(r.max_chord_error, P.chord_tolerance * (1 + kRel));
  for (int i = 0; i < dim; ++i) {
    if (P.axis_velocity.size()) {
      EXPECT_LE(r.max_velocity[i], P.axis_velocity[i] * (1 + kRel));
    }
    if (P.axis_acceleration.size()) {
      EXPECT_LE(r.max_acceleration[i], P.axis_acceleration[i] * (1 + kRel));
    }
    if (P.axis_jerk.size()) {
      EXPECT_LE(r.max_jerk[i], P.axis_jerk[i] * (1 + kRel));
    }
  }

  // Path speed: |ṡ| from the samples' velocity equals the feed; tangential path
  // acceleration / jerk of the profile within the path limits (checked through s).
  for (std::size_t k = 1; k + 1 < r.samples.size(); ++k) {
    const auto& x = r.samples[k];
    ASSERT_NEAR(x.velocity.norm(), x.feed, 1e-9 * P.max_feed + 1e-6 * x.feed) << k;
    const double sdd = (r.samples[k + 1].s - 2 * x.s + r.samples[k - 1].s) / (T * T);
    ASSERT_LE(std::abs(sdd), P.max_path_acceleration * (1 + 1e-3) + 1e-6) << k;
  }
  // Independent check of the fluctuation with the curve's adaptive arc length (cruise steps).
  double fl = 0;
  for (std::size_t k = 0; k + 2 < r.samples.size(); ++k) {
    const auto &x = r.samples[k], &y = r.samples[k + 1];
    const double cmd = y.s - x.s;
    if (cmd <= std::max(1e-9 * P.max_feed * T, 1e-10 * r.path_length)) continue;
    fl = std::max(fl, std::abs(curve.arc_length(x.u, y.u, 1e-13) / cmd - 1));
  }
  EXPECT_LE(fl, P.feed_fluctuation_tolerance);
}

FeedrateParams random_params(int dim, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> U(0.0, 1.0);
  FeedrateParams P;
  P.max_feed = 0.3 + 0.7 * U(rng);
  P.max_path_acceleration = 1.0 + 4.0 * U(rng);
  P.max_path_jerk = 10.0 + 40.0 * U(rng);
  P.chord_tolerance = std::pow(10.0, -6.0 + 2.0 * U(rng));
  P.axis_velocity.resize(dim);
  P.axis_acceleration.resize(dim);
  P.axis_jerk.resize(dim);
  for (int i = 0; i < dim; ++i) {
    P.axis_velocity[i] = 0.2 + 0.8 * U(rng);
    P.axis_acceleration[i] = 0.5 + 2.0 * U(rng);
    P.axis_jerk[i] = 5.0 + 20.0 * U(rng);
  }
  return P;
}

Eigen::MatrixXd random_waypoints(int dim, int count, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> U(-0.5, 0.5);
  Eigen::MatrixXd W(dim, count);
  for (int j = 0; j < count; ++j)
    for (int i = 0; i < dim; ++i) W(i, j) = U(rng);
  return W;
}

// Rational quadratic full circle of radius R in the xy-plane (9 control points).
NurbsCurve circle(double R) {
  const double w = std::sqrt(0.5);
  Eigen::MatrixXd P(3, 9);
  P << R, R, 0, -R, -R, -R, 0, R, R,  //
      0, R, R, R, 0, -R, -R, -R, 0,   //
      0, 0, 0, 0, 0, 0, 0, 0, 0;
  Eigen::VectorXd W(9);
  W << 1, w, 1, w, 1, w, 1, w, 1;
  return NurbsCurve(2, {0, 0, 0, 0.25, 0.25, 0.5, 0.5, 0.75, 0.75, 1, 1, 1}, P, W);
}

template <typename F>
void expect_error(F&& f, const std::string& needle) {
  try {
    f();
    ADD_FAILURE() << "no trajcal::Error, expected one naming " << needle;
  } catch (const trajcal::Error& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

TEST(Feedrate, StraightLineRestToRestAtSamplePeriod) {
  Eigen::MatrixXd W(3, 2);
  W << 0, 0.3, 0, 0.2, 0, 0.1;
  const NurbsCurve c = fit(W);
  FeedrateParams P;
  const TrajectoryResult r = plan_trajectory(c, P);
  check_trajectory(c, P, r);
  EXPECT_EQ(r.corners, 0);
  // A straight line reaches the maximum feed and the profile is nearly time-optimal
  // for the jerk-limited case: at most L/V + V/A + 2A/J + a few periods.
  double vmax = 0;
  for (const auto& x : r.samples) vmax = std::max(vmax, x.feed);
  EXPECT_GT(vmax, 0.999 * P.max_feed);
  const double L = r.path_length;
  EXPECT_LT(r.duration, L / P.max_feed + P.max_feed / P.max_path_acceleration +
                            2 * P.max_path_acceleration / P.max_path_jerk + 0.01);
  EXPECT_GT(r.planning_time_us, 0.0);
}

TEST(Feedrate, RandomWaypoints3D) {
  std::mt19937_64 rng(7);
  for (int trial = 0; trial < 6; ++trial) {
    SCOPED_TRACE(trial);
    const NurbsCurve c = fit(random_waypoints(3, 4 + trial % 3, rng));
    const FeedrateParams P = random_params(3, rng);
    check_trajectory(c, P, plan_trajectory(c, P));
  }
}

TEST(Feedrate, RandomWaypoints7D) {
  std::mt19937_64 rng(11);
  for (int trial = 0; trial < 6; ++trial) {
    SCOPED_TRACE(trial);
    const NurbsCurve c = fit(random_waypoints(7, 3 + trial % 4, rng));
    const FeedrateParams P = random_params(7, rng);
    check_trajectory(c, P, plan_trajectory(c, P));
  }
}

TEST(Feedrate, SharpCornerLowersTheFeed) {
  // 1 m along x, a 90° turn, 1 m along y; waypoints every 0.1 m.
  Eigen::MatrixXd W(3, 21);
  for (int j = 0; j <= 10; ++j) W.col(j) << 0.1 * j, 0, 0;
  for (int j = 1; j <= 10; ++j) W.col(10 + j) << 1.0, 0.1 * j, 0;
  const NurbsCurve c = fit(W);
  FeedrateParams P;
  P.max_feed = 0.1;
  P.axis_acceleration = Eigen::Vector3d::Constant(0.1);
  P.axis_jerk = Eigen::Vector3d::Constant(5.0);
  const TrajectoryResult r = plan_trajectory(c, P);
  check_trajectory(c, P, r);
  EXPECT_GE(r.corners, 1);
  // Feed at the sample closest to the corner waypoint, and on the straight parts.
  double corner_feed = 1e9, best = 1e9, first_half = 0, second_half = 0;
  for (const auto& x : r.samples) {
    const double d = (x.position - W.col(10)).norm();
    if (d < best) best = d, corner_feed = x.feed;
    if (x.position.x() < 0.6 && x.position.y() < 1e-3) first_half = std::max(first_half, x.feed);
    if (x.position.y() > 0.4) second_half = std::max(second_half, x.feed);
  }
  EXPECT_LT(corner_feed, 0.5 * P.max_feed);
  EXPECT_GT(first_half, 0.999 * P.max_feed);
  EXPECT_GT(second_half, 0.999 * P.max_feed);
}

TEST(Feedrate, ChordBoundOnCircle) {
  const double R = 0.01, T = 1e-3, delta = 1e-5;
  const NurbsCurve c = circle(R);
  // Circle sanity: the rational curve is exact.
  for (double u = 0; u <= 1; u += 0.01) ASSERT_NEAR(c.point(u).norm(), R, 1e-15);
  FeedrateParams P;
  P.sample_period = T;
  P.chord_tolerance = delta;
  P.max_feed = 10.0;
  P.max_path_acceleration = 2000.0;
  P.max_path_jerk = 4e6;
  const TrajectoryResult r = plan_trajectory(c, P);
  check_trajectory(c, P, r);
  const double bound = 2.0 / T * std::sqrt(R * R - (R - delta) * (R - delta));
  double vmax = 0;
  for (const auto& x : r.samples) vmax = std::max(vmax, x.feed);
  EXPECT_LE(vmax, bound);
  EXPECT_GT(vmax, 0.99 * bound);
  EXPECT_LE(r.max_chord_error, delta);
  EXPECT_GT(r.max_chord_error, 0.95 * delta);  // the bound is tight
  EXPECT_EQ(r.corners, 0);                     // constant curvature: no corner
}

TEST(Feedrate, VelocityAndAccelerationMatchFiniteDifferences) {
  std::mt19937_64 rng(3);
  const NurbsCurve c = fit(random_waypoints(3, 5, rng));
  const FeedrateParams P = random_params(3, rng);
  const TrajectoryResult r = plan_trajectory(c, P);
  ASSERT_EQ(r.status, TrajectoryStatus::Success) << r.message;
  const double T = P.sample_period;
  const double jmax = r.max_jerk.maxCoeff();
  double ev = 0, ea = 0;
  for (std::size_t k = 1; k + 1 < r.samples.size(); ++k) {
    const auto &p = r.samples[k - 1], &x = r.samples[k], &n = r.samples[k + 1];
    const Eigen::VectorXd v = (n.position - p.position) / (2 * T);
    const Eigen::VectorXd a = (n.position - 2 * x.position + p.position) / (T * T);
    ev = std::max(ev, (v - x.velocity).cwiseAbs().maxCoeff());
    ea = std::max(ea, (a - x.acceleration).cwiseAbs().maxCoeff());
  }
  // Central differences: velocity error <= T² max|x⃛| / 6; acceleration error <= T max|x⃛|
  // (jerk is piecewise continuous), plus rounding.
  EXPECT_LE(ev, T * T * jmax / 6 + 1e-9);
  EXPECT_LE(ea, T * jmax + 1e-5);
  EXPECT_GT(jmax, 0.0);
}

TEST(Feedrate, InvalidParameters) {
  Eigen::MatrixXd W(3, 3);
  W << 0, 0.1, 0.2, 0, 0.1, 0, 0, 0, 0;
  const NurbsCurve c = fit(W);
  auto with = [&](auto change) {
    FeedrateParams P;
    change(P);
    return [P, &c] { plan_trajectory(c, P); };
  };
  expect_error(with([](FeedrateParams& P) { P.sample_period = 0; }), "sample_period");
  expect_error(with([](FeedrateParams& P) { P.sample_period = -1e-3; }), "sample_period");
  expect_error(with([](FeedrateParams& P) { P.max_feed = std::nan(""); }), "max_feed");
  expect_error(with([](FeedrateParams& P) { P.max_feed = -1; }), "max_feed");
  expect_error(with([](FeedrateParams& P) { P.max_path_acceleration = 0; }),
               "max_path_acceleration");
  expect_error(with([](FeedrateParams& P) { P.max_path_jerk = std::nan(""); }), "max_path_jerk");
  expect_error(with([](FeedrateParams& P) { P.chord_tolerance = 0; }), "chord_tolerance");
  expect_error(with([](FeedrateParams& P) { P.feed_fluctuation_tolerance = -1; }),
               "feed_fluctuation_tolerance");
  expect_error(with([](FeedrateParams& P) { P.axis_velocity = Eigen::VectorXd::Ones(2); }),
               "axis_velocity has size 2");
  expect_error(with([](FeedrateParams& P) { P.axis_acceleration = Eigen::Vector3d(1, 0, 1); }),
               "axis_acceleration[1]");
  expect_error(with([](FeedrateParams& P) { P.axis_jerk = Eigen::Vector3d(1, 1, std::nan("")); }),
               "axis_jerk[2]");
  expect_error([] { plan_trajectory(NurbsCurve(), FeedrateParams()); }, "curve");
}

TEST(Feedrate, InterpolatorStepIsAllocationFreeAndReplays) {
  std::mt19937_64 rng(5);
  const NurbsCurve c = fit(random_waypoints(14, 6, rng));
  FeedrateParams P = random_params(14, rng);
  const TrajectoryResult r = plan_trajectory(c, P);
  ASSERT_EQ(r.status, TrajectoryStatus::Success) << r.message;
  // Replaying the returned profile online gives exactly the planned samples, and every
  // step after the first (which sizes the sample) allocates nothing.
  const double T = P.sample_period;
  trajcal::NurbsInterpolator ip(c, r.profile, T);
  ASSERT_EQ(ip.num_samples(), static_cast<long>(r.samples.size()));
  trajcal::TrajectorySample s;
  ASSERT_TRUE(ip.step(s));  // sizes `s`
  const long before = trajcal::test::malloc_calls();
  long n = 1;
  bool same = true;
  while (ip.step(s)) {
    const auto& ref = r.samples[static_cast<std::size_t>(n)];
    same = same && s.t == ref.t && s.u == ref.u && s.position == ref.position &&
           s.velocity == ref.velocity && s.acceleration == ref.acceleration && s.jerk == ref.jerk;
    ++n;
  }
  const long after = trajcal::test::malloc_calls();
  EXPECT_TRUE(same);
  EXPECT_EQ(n, ip.num_samples());
  EXPECT_EQ(s.u, c.u_max());
  EXPECT_FALSE(ip.step(s));
  if (trajcal::test::malloc_counting_enabled()) {
    EXPECT_EQ(after - before, 0) << "NurbsInterpolator::step allocated";
  }
  ip.reset();
  trajcal::TrajectorySample s0;
  ASSERT_TRUE(ip.step(s0));
  EXPECT_EQ(s0.u, c.u_min());
}

}  // namespace
