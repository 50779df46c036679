// The thesis's PCR references and the metrics of its results table (planners/pcr_reference).
#include "planners/pcr_reference.hpp"

#include <gtest/gtest.h>

#include <functional>
#include <map>
#include <random>

#include "problems/error.hpp"

namespace trajcal {
namespace {

TEST(PcrReference, WaypointCountsLengthsAndDurationsMatchTheThesis) {
  struct Expected {
    PcrReferenceKind kind;
    size_t waypoints;
    double length;     // DESIGN.md
    double tolerance;  // relative; the thesis does not say how corners were sampled
  };
  const Expected expected[] = {
      {PcrReferenceKind::Circle, 50, 0.923, 1e-3},
      {PcrReferenceKind::Square, 54, 1.178, 0.02},
      {PcrReferenceKind::Zigzag, 52, 1.241, 0.02},
      {PcrReferenceKind::HorizontalLine, 51, 0.300, 1e-9},
      {PcrReferenceKind::VerticalLine, 51, 0.300, 1e-9},
  };
  for (const Expected& e : expected) {
    const PcrReference ref = make_pcr_reference(e.kind);
    SCOPED_TRACE(ref.name);
    EXPECT_EQ(ref.waypoints.size(), e.waypoints);
    EXPECT_NEAR(ref.path_length(), e.length, e.tolerance * e.length);
    EXPECT_NEAR(ref.duration(), 0.2 * (e.waypoints - 1), 1e-12);  // ~10 s each
    for (const Eigen::Vector2d& p : ref.waypoints) {              // the thesis's workspace box
      EXPECT_GE(p.x(), 0.05 - 1e-12);
      EXPECT_LE(p.x(), 0.44 + 1e-12);
      EXPECT_GE(p.y(), 0.05 - 1e-12);
      EXPECT_LE(p.y(), 0.40 + 1e-12);
    }
  }
}

TEST(PcrReference, ShapesStartWhereTheThesisSaysAndGoCounterClockwise) {
  const PcrReference circle = make_pcr_reference(PcrReferenceKind::Circle);
  EXPECT_NEAR((circle.waypoints.front() - Eigen::Vector2d(0.25, 0.10)).norm(), 0.0, 1e-12);
  for (const Eigen::Vector2d& p : circle.waypoints)
    EXPECT_NEAR((p - Eigen::Vector2d(0.25, 0.25)).norm(), 0.15, 1e-12);
  // Counter-clockwise: the signed area (shoelace) is positive.
  auto signed_area = [](const std::vector<Eigen::Vector2d>& p) {
    double a = 0;
    for (size_t i = 0; i < p.size(); ++i) {
      const Eigen::Vector2d& u = p[i];
      const Eigen::Vector2d& v = p[(i + 1) % p.size()];
      a += u.x() * v.y() - v.x() * u.y();
    }
    return 0.5 * a;
  };
  EXPECT_GT(signed_area(circle.waypoints), 0.0);
  const PcrReference square = make_pcr_reference(PcrReferenceKind::Square);
  EXPECT_NEAR((square.waypoints.front() - Eigen::Vector2d(0.10, 0.05)).norm(), 0.0, 1e-12);
  EXPECT_GT(signed_area(square.waypoints), 0.0);
  const PcrReference zigzag = make_pcr_reference(PcrReferenceKind::Zigzag);
  EXPECT_NEAR(zigzag.waypoints.front().x(), 0.05, 1e-12);
  EXPECT_NEAR(zigzag.waypoints.back().x(), 0.44, 1e-12);
  int direction_changes = 0;
  for (size_t i = 2; i < zigzag.waypoints.size(); ++i) {
    const double d0 = zigzag.waypoints[i - 1].y() - zigzag.waypoints[i - 2].y();
    const double d1 = zigzag.waypoints[i].y() - zigzag.waypoints[i - 1].y();
    if (d0 * d1 < 0) ++direction_changes;
  }
  EXPECT_EQ(direction_changes, 3);  // two cycles: up, down, up, down
}

TEST(PcrReference, GoalMovesLinearlyBetweenWaypointsInTime) {
  const PcrReference ref = make_pcr_reference(PcrReferenceKind::HorizontalLine);
  EXPECT_EQ(ref.at(-1.0), ref.waypoints.front());
  EXPECT_EQ(ref.at(0.0), ref.waypoints.front());
  EXPECT_EQ(ref.at(100.0), ref.waypoints.back());
  EXPECT_NEAR((ref.at(0.3) - 0.5 * (ref.waypoints[1] + ref.waypoints[2])).norm(), 0.0, 1e-15);
  // Constant speed along a straight line: 0.3 m in 10 s.
  EXPECT_NEAR((ref.at(5.0) - ref.at(4.0)).norm(), 0.03, 1e-12);
}

TEST(PcrReference, NamesRoundTripAndUnknownNamesAreRejected) {
  for (const char* name : {"circle", "square", "zigzag", "hline", "vline", "repeat"})
    EXPECT_STREQ(to_string(parse_pcr_reference(name)), name);
  try {
    parse_pcr_reference("spiral");
    FAIL() << "expected an error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("spiral"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("zigzag"), std::string::npos);
  }
  EXPECT_THROW(make_pcr_reference(PcrReferenceKind::Repeat), Error);
}

TEST(PcrMetrics, RmseAndLength) {
  const std::vector<Eigen::Vector2d> a = {{0, 0}, {1, 0}, {2, 0}};
  const std::vector<Eigen::Vector2d> b = {{0, 0.3}, {1, -0.4}, {2, 0}};
  EXPECT_NEAR(tracking_rmse(a, b), std::sqrt((0.09 + 0.16) / 3.0), 1e-15);
  EXPECT_DOUBLE_EQ(tracking_rmse(a, a), 0.0);
  EXPECT_DOUBLE_EQ(polyline_length(a), 2.0);
  EXPECT_THROW(tracking_rmse(a, {{0, 0}}), Error);
  EXPECT_THROW(tracking_rmse({}, {}), Error);
}

// Reference: the textbook recursive definition with memoisation.
double frechet_reference(const std::vector<Eigen::Vector2d>& a,
                         const std::vector<Eigen::Vector2d>& b) {
  std::map<std::pair<int, int>, double> memo;
  std::function<double(int, int)> c = [&](int i, int j) -> double {
    auto it = memo.find({i, j});
    if (it != memo.end()) return it->second;
    const double d = (a[i] - b[j]).norm();
    double v;
    if (i == 0 && j == 0)
      v = d;
    else if (i == 0)
      v = std::max(c(0, j - 1), d);
    else if (j == 0)
      v = std::max(c(i - 1, 0), d);
    else
      v = std::max(std::min({c(i - 1, j), c(i - 1, j - 1), c(i, j - 1)}), d);
    return memo[{i, j}] = v;
  };
  return c(static_cast<int>(a.size()) - 1, static_cast<int>(b.size()) - 1);
}

TEST(PcrMetrics, FrechetMatchesTheRecursiveDefinitionAndIsAMetric) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-1, 1);
  std::uniform_int_distribution<int> n(1, 25);
  auto random_path = [&]() {
    std::vector<Eigen::Vector2d> p(n(rng));
    for (auto& x : p) x = Eigen::Vector2d(u(rng), u(rng));
    return p;
  };
  for (int trial = 0; trial < 200; ++trial) {
    const auto a = random_path(), b = random_path(), c = random_path();
    const double ab = discrete_frechet(a, b);
    EXPECT_NEAR(ab, frechet_reference(a, b), 1e-15);
    EXPECT_DOUBLE_EQ(ab, discrete_frechet(b, a));
    EXPECT_DOUBLE_EQ(discrete_frechet(a, a), 0.0);
    EXPECT_LE(discrete_frechet(a, c), ab + discrete_frechet(b, c) + 1e-15);
    EXPECT_GE(ab, (a.front() - b.front()).norm() - 1e-15);
    EXPECT_GE(ab, (a.back() - b.back()).norm() - 1e-15);
  }
  // Two parallel lines 0.1 apart, sampled alike: exactly the offset.
  std::vector<Eigen::Vector2d> l0, l1;
  for (int k = 0; k <= 10; ++k) {
    l0.emplace_back(0.1 * k, 0.0);
    l1.emplace_back(0.1 * k, 0.1);
  }
  EXPECT_NEAR(discrete_frechet(l0, l1), 0.1, 1e-15);
  EXPECT_NEAR(max_pairwise_frechet({l0, l1, l0}), 0.1, 1e-15);
  EXPECT_DOUBLE_EQ(max_pairwise_frechet({l0}), 0.0);
  EXPECT_THROW(discrete_frechet({}, l0), Error);
}

}  // namespace
}  // namespace trajcal
