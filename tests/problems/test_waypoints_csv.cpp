// Waypoint CSV parsing and its error messages (file:line, column).
#include <gtest/gtest.h>

#include "problems/error.hpp"
#include "problems/waypoints_csv.hpp"

using namespace trajcal;

namespace {
std::string error_of(const std::string& text) {
  try {
    parse_waypoints_csv(text, "w.csv");
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}
}  // namespace

TEST(WaypointsCsv, ParsesHeaderAndRows) {
  const WaypointTable t =
      parse_waypoints_csv("# comment\nx, y ,z\n0,0,0\n\n1,2,3.5\n-1e-3,4,5\n", "w.csv");
  ASSERT_EQ(t.axis_names, (std::vector<std::string>{"x", "y", "z"}));
  ASSERT_EQ(t.points.cols(), 3);
  EXPECT_DOUBLE_EQ(t.points(2, 1), 3.5);
  EXPECT_DOUBLE_EQ(t.points(0, 2), -1e-3);
  EXPECT_EQ(t.lines, (std::vector<int>{3, 5, 6}));
}

TEST(WaypointsCsv, ErrorsNameLineAndColumn) {
  EXPECT_NE(error_of("x,y\n0,0\n1\n").find("w.csv:3: row has 1 values, the header has 2"),
            std::string::npos);
  EXPECT_NE(error_of("x,y\n0,0\n1,abc\n").find("w.csv:3: column 'y': 'abc' is not a number"),
            std::string::npos);
  EXPECT_NE(error_of("x,y\n0,0\n1,nan\n").find("w.csv:3: column 'y' is not finite"),
            std::string::npos);
  EXPECT_NE(error_of("x,y\n0,0\n").find("needs at least 2 waypoints, found 1"), std::string::npos);
  EXPECT_NE(error_of("x,y\n0,0\n0,0\n").find("w.csv:3: waypoint repeats the previous one (line 2)"),
            std::string::npos);
  EXPECT_NE(error_of("0,1\n0,0\n").find("the first row must name the axes"), std::string::npos);
  EXPECT_NE(error_of("x,x\n0,0\n1,1\n").find("axis 'x' named twice"), std::string::npos);
  EXPECT_NE(error_of("").find("empty waypoint file"), std::string::npos);
  EXPECT_NE(error_of("x,y\n0,0\n1,\n").find("'' is not a number"), std::string::npos);
  EXPECT_THROW(load_waypoints_csv("/nonexistent/w.csv"), Error);
}
