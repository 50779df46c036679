#pragma once
// Waypoint files: CSV with a header row of axis names, then one waypoint per row. Blank lines
// and lines starting with '#' are skipped. Every error names file:line and the column.
#include <Eigen/Core>
#include <string>
#include <vector>

namespace trajcal {

struct WaypointTable {
  std::vector<std::string> axis_names;
  Eigen::MatrixXd points;  // axes x waypoints
  std::vector<int> lines;  // file line of each waypoint
};

// Throws trajcal::Error: unreadable file, missing or duplicate header names, ragged rows,
// non-numbers, NaN/inf, fewer than 2 waypoints, a waypoint equal to the previous one.
WaypointTable load_waypoints_csv(const std::string& path);
WaypointTable parse_waypoints_csv(const std::string& text, const std::string& source);

}  // namespace trajcal
