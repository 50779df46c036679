// Joint vectors at the CLI/file boundary (problems/configuration.cpp).
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "problems/configuration.hpp"
#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal::test {
namespace {

bool contains(const std::string& haystack, const std::string& needle) {
  return haystack.find(needle) != std::string::npos;
}

const std::vector<std::string> kNames = {"j1", "j2", "j3"};
const Eigen::Vector3d kLower(-1, -1, -1), kUpper(1, 1, 1);

TEST(ParseVector, SpacesAndCommas) {
  const Eigen::VectorXd v = parse_vector(" 0.5, -1e-3 2 ,3\t4 ", "q");
  ASSERT_EQ(v.size(), 5);
  EXPECT_EQ(v[0], 0.5);
  EXPECT_EQ(v[1], -1e-3);
  EXPECT_EQ(v[4], 4.0);
  EXPECT_EQ(parse_vector("", "q").size(), 0);
}

TEST(ParseVector, BadTokenIsNamed) {
  const std::string msg = error_message_of([] { parse_vector("0.1 0.2x 0.3", "--start"); });
  EXPECT_TRUE(contains(msg, "0.2x")) << msg;
  EXPECT_TRUE(contains(msg, "--start")) << msg;
  const std::string msg2 = error_message_of([] { parse_vector("0.1, abc", "q"); });
  EXPECT_TRUE(contains(msg2, "abc")) << msg2;
}

TEST(CheckConfiguration, WrongCount) {
  const std::string msg = error_message_of(
      [] { check_configuration(Eigen::Vector2d(0, 0), kNames, kLower, kUpper, "--goal"); });
  EXPECT_TRUE(contains(msg, "--goal")) << msg;
  EXPECT_TRUE(contains(msg, "3")) << msg;
  EXPECT_TRUE(contains(msg, "2")) << msg;
}

TEST(CheckConfiguration, NanAndInfNameTheJoint) {
  for (double bad :
       {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity(),
        -std::numeric_limits<double>::infinity()}) {
    const Eigen::Vector3d q(0.0, bad, 0.0);
    const std::string msg =
        error_message_of([&] { check_configuration(q, kNames, kLower, kUpper, "--start"); });
    EXPECT_TRUE(contains(msg, "j2")) << msg;
    EXPECT_TRUE(contains(msg, "--start")) << msg;
    EXPECT_FALSE(contains(msg, "<no exception>")) << bad;
  }
}

TEST(CheckConfiguration, ReportsLimitViolations) {
  const auto v = check_configuration(Eigen::Vector3d(0.0, 1.5, -1.0), kNames, kLower, kUpper, "q");
  ASSERT_EQ(v.size(), 1u);
  EXPECT_EQ(v[0].index, 1);
  EXPECT_EQ(v[0].joint, "j2");
  EXPECT_EQ(v[0].value, 1.5);
  EXPECT_EQ(v[0].upper, 1.0);
  EXPECT_TRUE(check_configuration(Eigen::Vector3d(1, -1, 0), kNames, kLower, kUpper, "q").empty())
      << "limits are inclusive";
}

}  // namespace
}  // namespace trajcal::test
