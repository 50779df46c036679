#include "problems/waypoints_csv.hpp"

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <set>
#include <sstream>

#include "problems/error.hpp"
#include "problems/text_files.hpp"

namespace trajcal {
namespace {}  // namespace

WaypointTable parse_waypoints_csv(const std::string& text, const std::string& source) {
  WaypointTable table;
  std::vector<std::vector<double>> rows;
  std::stringstream in(text);
  std::string line;
  int line_number = 0;
  bool have_header = false;
  while (std::getline(in, line)) {
    ++line_number;
    const std::string t = trim_blanks(line);
    if (t.empty() || t[0] == '#') continue;
    const std::string where = source + ":" + std::to_string(line_number);
    const std::vector<std::string> cells = split_csv_line(t);
    if (!have_header) {
      std::set<std::string> seen;
      for (size_t c = 0; c < cells.size(); ++c) {
        char* end = nullptr;
        std::strtod(cells[c].c_str(), &end);
        if (cells[c].empty() || (end != cells[c].c_str() && *end == '\0'))
          throw Error(where + ": the first row must name the axes (column " +
                      std::to_string(c + 1) + " is '" + cells[c] + "')");
        if (!seen.insert(cells[c]).second)
          throw Error(where + ": axis '" + cells[c] + "' named twice");
      }
      table.axis_names = cells;
      have_header = true;
      continue;
    }
    if (cells.size() != table.axis_names.size())
      throw Error(where + ": row has " + std::to_string(cells.size()) + " values, the header has " +
                  std::to_string(table.axis_names.size()));
    std::vector<double> values(cells.size());
    for (size_t c = 0; c < cells.size(); ++c) {
      errno = 0;
      char* end = nullptr;
      const double v = std::strtod(cells[c].c_str(), &end);
      if (cells[c].empty() || end == cells[c].c_str() || *end != '\0' || errno == ERANGE)
        throw Error(where + ": column '" + table.axis_names[c] + "': '" + cells[c] +
                    "' is not a number");
      if (!std::isfinite(v))
        throw Error(where + ": column '" + table.axis_names[c] + "' is not finite");
      values[c] = v;
    }
    if (!rows.empty() && values == rows.back())
      throw Error(where + ": waypoint repeats the previous one (line " +
                  std::to_string(table.lines.back()) + ")");
    rows.push_back(values);
    table.lines.push_back(line_number);
  }
  if (!have_header)
    throw Error(source + ": empty waypoint file (expected a header row of axis names)");
  if (rows.size() < 2)
    throw Error(source + ": needs at least 2 waypoints, found " + std::to_string(rows.size()));
  table.points.resize(static_cast<Eigen::Index>(table.axis_names.size()),
                      static_cast<Eigen::Index>(rows.size()));
  for (size_t r = 0; r < rows.size(); ++r)
    for (size_t c = 0; c < rows[r].size(); ++c) table.points(c, r) = rows[r][c];
  return table;
}

WaypointTable load_waypoints_csv(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open waypoint file");
  std::ostringstream text;
  text << in.rdbuf();
  return parse_waypoints_csv(text.str(), path);
}

}  // namespace trajcal
