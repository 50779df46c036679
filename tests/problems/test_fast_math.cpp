// fast_sincos against the C library: within 2 ulp of 1 (4.5e-16 absolute) over the reduced
// range, and identical to std::sin/std::cos where it falls back.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

#include "problems/fast_math.hpp"

using trajcal::fast_sincos;

TEST(FastSincos, MatchesLibraryOnJointRange) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> angle(-20.0, 20.0);
  double worst = 0.0;
  for (int i = 0; i < 2000000; ++i) {
    const double x = angle(rng);
    double s, c;
    fast_sincos(x, s, c);
    worst = std::max({worst, std::fabs(s - std::sin(x)), std::fabs(c - std::cos(x))});
  }
  EXPECT_LE(worst, 4.5e-16);
}

TEST(FastSincos, QuadrantBoundariesAndLargeArguments) {
  for (int k = -64; k <= 64; ++k) {
    for (double eps : {-1e-12, 0.0, 1e-12}) {
      const double x = k * M_PI / 4 + eps;
      double s, c;
      fast_sincos(x, s, c);
      EXPECT_NEAR(s, std::sin(x), 4.5e-16) << x;
      EXPECT_NEAR(c, std::cos(x), 4.5e-16) << x;
    }
  }
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> big(-8.0e5, 8.0e5);
  for (int i = 0; i < 100000; ++i) {
    const double x = big(rng);
    double s, c;
    fast_sincos(x, s, c);
    EXPECT_NEAR(s, std::sin(x), 1e-15) << x;
    EXPECT_NEAR(c, std::cos(x), 1e-15) << x;
  }
}

TEST(FastSincos, FallsBackOutsideReducedRange) {
  for (double x : {1e6, -3.5e7, 1e300}) {
    double s, c;
    fast_sincos(x, s, c);
    EXPECT_EQ(s, std::sin(x));
    EXPECT_EQ(c, std::cos(x));
  }
  double s, c;
  fast_sincos(std::numeric_limits<double>::quiet_NaN(), s, c);
  EXPECT_TRUE(std::isnan(s) && std::isnan(c));
  fast_sincos(std::numeric_limits<double>::infinity(), s, c);
  EXPECT_TRUE(std::isnan(s) && std::isnan(c));
  fast_sincos(0.0, s, c);
  EXPECT_EQ(s, 0.0);
  EXPECT_EQ(c, 1.0);
}
