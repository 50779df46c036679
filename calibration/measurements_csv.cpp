#include "calibration/measurements_csv.hpp"

#include <unistd.h>

#include <array>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include "problems/error.hpp"
#include "problems/text_files.hpp"

namespace trajcal {

const char* to_string(AngleUnit unit) {
  return unit == AngleUnit::Deg ? "deg" : "rad";
}
const char* to_string(LengthUnit unit) {
  return unit == LengthUnit::Mm ? "mm" : "m";
}

AngleUnit parse_angle_unit(const std::string& text, const std::string& what) {
  if (text == "rad") return AngleUnit::Rad;
  if (text == "deg") return AngleUnit::Deg;
  throw Error(what + ": unknown angle unit '" + text + "' (expected rad or deg)");
}

LengthUnit parse_length_unit(const std::string& text, const std::string& what) {
  if (text == "m") return LengthUnit::M;
  if (text == "mm") return LengthUnit::Mm;
  throw Error(what + ": unknown length unit '" + text + "' (expected m or mm)");
}

namespace {
constexpr double kDegToRad = M_PI / 180.0;
constexpr double kMmToM = 1e-3;
}  // namespace

double angle_to_rad(double value, AngleUnit unit) {
  return unit == AngleUnit::Deg ? value * kDegToRad : value;
}
double rad_to_angle(double rad, AngleUnit unit) {
  return unit == AngleUnit::Deg ? rad / kDegToRad : rad;
}
double length_to_m(double value, LengthUnit unit) {
  return unit == LengthUnit::Mm ? value * kMmToM : value;
}
double m_to_length(double m, LengthUnit unit) {
  return unit == LengthUnit::Mm ? m / kMmToM : m;
}

namespace {

const std::set<std::string>& label_columns() {
  static const std::set<std::string> names{"id", "pose", "sample", "index", "time", "t", "label"};
  return names;
}

// What one header cell refers to.
struct Column {
  enum class Kind { Joint, Marker, Ignored } kind = Kind::Ignored;
  std::string name;
  int joint = -1;
  int marker = -1, axis = -1;
  std::optional<AngleUnit> angle_suffix;
  std::optional<LengthUnit> length_suffix;
};

// `name` without a unit suffix -> joint index, or -1.
int joint_index(const std::string& name, const MeasurementColumns& columns) {
  for (size_t i = 0; i < columns.joint_names.size(); ++i)
    if (columns.joint_names[i] == name) return static_cast<int>(i);
  if (name.size() >= 2 && name[0] == 'q' &&
      name.find_first_not_of("0123456789", 1) == std::string::npos) {
    const int k = std::atoi(name.c_str() + 1);
    if (k >= 1 && k <= static_cast<int>(columns.joint_names.size())) return k - 1;
  }
  return -1;
}

// mk_x / markerk_x / x -> (marker, axis), or false.
bool marker_column(const std::string& name, int& marker, int& axis) {
  auto axis_of = [](const std::string& s) {
    return s == "x" ? 0 : s == "y" ? 1 : s == "z" ? 2 : -1;
  };
  if ((axis = axis_of(name)) >= 0) {
    marker = 0;
    return true;
  }
  for (const char* prefix : {"marker", "m"}) {
    const std::string p(prefix);
    if (name.compare(0, p.size(), p) != 0) continue;
    const size_t us = name.find('_', p.size());
    if (us == std::string::npos || us == p.size()) continue;
    const std::string digits = name.substr(p.size(), us - p.size());
    if (digits.find_first_not_of("0123456789") != std::string::npos) continue;
    axis = axis_of(name.substr(us + 1));
    if (axis < 0) continue;
    marker = std::atoi(digits.c_str()) - 1;
    return true;
  }
  return false;
}

bool is_prismatic(const MeasurementColumns& columns, int joint) {
  return !columns.prismatic.empty() && columns.prismatic[joint];
}

std::string expected_columns(const MeasurementColumns& columns) {
  const size_t n = columns.joint_names.size();
  std::string s = "expected joint columns ";
  if (n > 0) s += columns.joint_names.front() + ".." + columns.joint_names.back();
  s += " or q1..q" + std::to_string(n) +
       ", marker columns m1_x, m1_y, m1_z (up to m3_*), or a label column id/pose/time";
  return s;
}

Column classify(const std::string& cell, const MeasurementColumns& columns,
                const std::string& where) {
  Column c;
  c.name = cell;
  if (label_columns().count(cell)) return c;
  for (const std::string& other : columns.ignored_joint_names)
    if (other == cell) return c;
  int marker = -1, axis = -1;
  if (const int j = joint_index(cell, columns); j >= 0) {
    c.kind = Column::Kind::Joint;
    c.joint = j;
    return c;
  }
  if (marker_column(cell, marker, axis)) {
    c.kind = Column::Kind::Marker;
    c.marker = marker;
    c.axis = axis;
    return c;
  }
  // A unit suffix: the last '_' splits the name from the unit.
  const size_t us = cell.rfind('_');
  if (us != std::string::npos && us > 0) {
    const std::string base = cell.substr(0, us), unit = cell.substr(us + 1);
    const int j = joint_index(base, columns);
    const bool is_marker = marker_column(base, marker, axis);
    if (j >= 0 || is_marker) {
      const bool takes_length = is_marker || is_prismatic(columns, j);
      const char* expected = takes_length ? "_m or _mm" : "_rad or _deg";
      const std::string what = is_marker      ? "a marker column"
                               : takes_length ? "a prismatic joint"
                                              : "a revolute joint";
      if (takes_length && (unit == "m" || unit == "mm")) {
        c.length_suffix = unit == "mm" ? LengthUnit::Mm : LengthUnit::M;
      } else if (!takes_length && (unit == "rad" || unit == "deg")) {
        c.angle_suffix = unit == "deg" ? AngleUnit::Deg : AngleUnit::Rad;
      } else {
        throw Error(where + ": column '" + cell + "': unknown unit suffix '_" + unit + "' (" +
                    what + " takes " + expected + ")");
      }
      c.kind = is_marker ? Column::Kind::Marker : Column::Kind::Joint;
      c.joint = j;
      c.marker = marker;
      c.axis = axis;
      return c;
    }
  }
  throw Error(where + ": unknown column '" + cell + "' (" + expected_columns(columns) + ")");
}

// "# key: value" -> (key, value) when the comment has that shape.
bool directive(const std::string& comment, std::string& key, std::string& value) {
  const std::string body = trim_blanks(comment.substr(1));
  const size_t colon = body.find(':');
  if (colon == std::string::npos) return false;
  key = trim_blanks(body.substr(0, colon));
  value = trim_blanks(body.substr(colon + 1));
  return key == "joint_unit" || key == "length_unit" || key == "angle_unit" || key == "marker_unit";
}

}  // namespace

MeasurementTable parse_measurements_csv(const std::string& text, const std::string& source,
                                        const MeasurementColumns& columns,
                                        const MeasurementCsvOptions& options) {
  if (columns.joint_names.empty()) throw Error(source + ": no chain joints to read");
  MeasurementTable table;
  table.source = source;
  table.joint_names = columns.joint_names;
  const int n = static_cast<int>(columns.joint_names.size());

  std::optional<AngleUnit> file_angle;
  std::optional<LengthUnit> file_length;
  std::vector<Column> header;
  std::vector<AngleUnit> joint_angle_unit(n, AngleUnit::Rad);
  std::vector<LengthUnit> joint_length_unit(n, LengthUnit::M);
  std::vector<LengthUnit> marker_unit;
  std::vector<std::array<int, 3>> marker_cells;  // header cell of each marker axis
  std::vector<int> joint_cell(n, -1);
  int header_line = 0;

  std::stringstream in(text);
  std::string line;
  int line_number = 0;
  while (std::getline(in, line)) {
    ++line_number;
    const std::string t = trim_blanks(line);
    if (t.empty()) continue;
    const std::string where = source + ":" + std::to_string(line_number);
    if (t[0] == '#') {
      std::string key, value;
      if (!directive(t, key, value)) continue;
      if (header_line > 0)
        throw Error(where + ": the directive '" + key + "' must come before the header row");
      if (key == "joint_unit" || key == "angle_unit") {
        file_angle = parse_angle_unit(value, where + ": " + key);
        if (options.joint_unit && *options.joint_unit != *file_angle)
          throw Error(where + ": the file declares " + key + " " + to_string(*file_angle) +
                      " but the joint unit option says " + to_string(*options.joint_unit));
      } else {
        file_length = parse_length_unit(value, where + ": " + key);
        if (options.length_unit && *options.length_unit != *file_length)
          throw Error(where + ": the file declares " + key + " " + to_string(*file_length) +
                      " but the length unit option says " + to_string(*options.length_unit));
      }
      continue;
    }
    const std::vector<std::string> cells = split_csv_line(t);
    if (header_line == 0) {
      header_line = line_number;
      const AngleUnit angle =
          file_angle ? *file_angle : options.joint_unit.value_or(AngleUnit::Rad);
      const LengthUnit length =
          file_length ? *file_length : options.length_unit.value_or(LengthUnit::M);
      std::set<std::string> seen;
      for (size_t c = 0; c < cells.size(); ++c) {
        if (cells[c].empty())
          throw Error(where + ": header column " + std::to_string(c + 1) + " has no name");
        if (!seen.insert(cells[c]).second)
          throw Error(where + ": column '" + cells[c] + "' appears twice");
        Column col = classify(cells[c], columns, where);
        if (col.kind == Column::Kind::Joint) {
          if (joint_cell[col.joint] >= 0)
            throw Error(where + ": columns '" + header[joint_cell[col.joint]].name + "' and '" +
                        cells[c] + "' both give joint " + columns.joint_names[col.joint]);
          joint_cell[col.joint] = static_cast<int>(c);
          if (col.angle_suffix && file_angle && *col.angle_suffix != *file_angle)
            throw Error(where + ": column '" + cells[c] + "' says " + to_string(*col.angle_suffix) +
                        " but the file declares joint_unit " + to_string(*file_angle));
          if (col.length_suffix && file_length && *col.length_suffix != *file_length)
            throw Error(where + ": column '" + cells[c] + "' says " +
                        to_string(*col.length_suffix) + " but the file declares length_unit " +
                        to_string(*file_length));
          joint_angle_unit[col.joint] = col.angle_suffix.value_or(angle);
          joint_length_unit[col.joint] = col.length_suffix.value_or(length);
        } else if (col.kind == Column::Kind::Marker) {
          if (col.marker < 0 || col.marker >= 3)
            throw Error(where + ": column '" + cells[c] + "': markers are numbered 1 to 3");
          if (static_cast<int>(marker_cells.size()) <= col.marker) {
            marker_cells.resize(col.marker + 1, {-1, -1, -1});
            marker_unit.resize(col.marker + 1, length);
          }
          if (marker_cells[col.marker][col.axis] >= 0)
            throw Error(where + ": columns '" + header[marker_cells[col.marker][col.axis]].name +
                        "' and '" + cells[c] + "' both give marker " +
                        std::to_string(col.marker + 1) + " " + "xyz"[col.axis]);
          if (col.length_suffix && file_length && *col.length_suffix != *file_length)
            throw Error(where + ": column '" + cells[c] + "' says " +
                        to_string(*col.length_suffix) + " but the file declares length_unit " +
                        to_string(*file_length));
          marker_cells[col.marker][col.axis] = static_cast<int>(c);
          if (col.length_suffix) marker_unit[col.marker] = *col.length_suffix;
        }
        header.push_back(col);
      }
      for (int j = 0; j < n; ++j)
        if (joint_cell[j] < 0)
          throw Error(where + ": no column for joint '" + columns.joint_names[j] + "' (name it " +
                      columns.joint_names[j] + " or q" + std::to_string(j + 1) + ")");
      if (marker_cells.empty())
        throw Error(where + ": no marker columns (expected m1_x, m1_y, m1_z, ...)");
      for (size_t k = 0; k < marker_cells.size(); ++k)
        for (int a = 0; a < 3; ++a)
          if (marker_cells[k][a] < 0)
            throw Error(where + ": no column for marker " + std::to_string(k + 1) + " " + "xyz"[a] +
                        " (expected m" + std::to_string(k + 1) + "_" + "xyz"[a] + ")");
      // Mixed unit suffixes within one marker would be legal but are almost surely a mistake.
      for (size_t k = 0; k < marker_cells.size(); ++k) {
        std::set<int> units;
        for (int a = 0; a < 3; ++a) {
          const Column& col = header[marker_cells[k][a]];
          units.insert(static_cast<int>(col.length_suffix.value_or(length)));
        }
        if (units.size() > 1)
          throw Error(where + ": the columns of marker " + std::to_string(k + 1) +
                      " have different units");
      }
      table.num_markers = static_cast<int>(marker_cells.size());
      if (options.expected_markers > 0 && options.expected_markers != table.num_markers)
        throw Error(where + ": expected " + std::to_string(options.expected_markers) +
                    " marker(s) but the file has columns for " + std::to_string(table.num_markers));
      continue;
    }
    if (cells.size() != header.size())
      throw Error(where + ": row has " + std::to_string(cells.size()) +
                  " values, the header (line " + std::to_string(header_line) + ") has " +
                  std::to_string(header.size()));
    auto number = [&](int c) {
      const std::string& cell = cells[c];
      const std::string& name = header[c].name;
      if (cell.empty()) throw Error(where + ": column '" + name + "' is empty (missing value)");
      errno = 0;
      char* end = nullptr;
      const double v = std::strtod(cell.c_str(), &end);
      if (end == cell.c_str() || *end != '\0' || errno == ERANGE)
        throw Error(where + ": column '" + name + "': '" + cell + "' is not a number");
      if (std::isnan(v)) throw Error(where + ": column '" + name + "' is NaN");
      if (!std::isfinite(v)) throw Error(where + ": column '" + name + "' is not finite");
      return v;
    };
    ArmMeasurement row;
    row.line = line_number;
    row.q.resize(n);
    for (int j = 0; j < n; ++j) {
      const double v = number(joint_cell[j]);
      row.q[j] = is_prismatic(columns, j) ? length_to_m(v, joint_length_unit[j])
                                          : angle_to_rad(v, joint_angle_unit[j]);
    }
    row.markers.resize(3, table.num_markers);
    for (int k = 0; k < table.num_markers; ++k)
      for (int a = 0; a < 3; ++a)
        row.markers(a, k) = length_to_m(number(marker_cells[k][a]), marker_unit[k]);
    table.rows.push_back(std::move(row));
  }
  if (header_line == 0)
    throw Error(source + ": empty measurement file (expected a header row naming the columns)");
  if (table.rows.empty()) throw Error(source + ": no measurement rows after the header");
  return table;
}

MeasurementTable load_measurements_csv(const std::string& path, const MeasurementColumns& columns,
                                       const MeasurementCsvOptions& options) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open measurement file");
  std::ostringstream text;
  text << in.rdbuf();
  return parse_measurements_csv(text.str(), path, columns, options);
}

std::string format_measurements_csv(const MeasurementTable& table, AngleUnit joint_unit,
                                    LengthUnit length_unit,
                                    const std::vector<std::string>& comment_lines,
                                    const std::vector<bool>& prismatic) {
  std::ostringstream out;
  for (const std::string& c : comment_lines) out << "# " << c << "\n";
  out << "# joint_unit: " << to_string(joint_unit) << "\n";
  out << "# length_unit: " << to_string(length_unit) << "\n";
  out << "id";
  for (const std::string& j : table.joint_names) out << "," << j;
  for (int k = 0; k < table.num_markers; ++k)
    for (const char* a : {"x", "y", "z"}) out << ",m" << k + 1 << "_" << a;
  out << "\n";
  char buffer[64];
  auto put = [&](double v) {
    std::snprintf(buffer, sizeof buffer, ",%.12g", v);
    out << buffer;
  };
  for (size_t r = 0; r < table.rows.size(); ++r) {
    const ArmMeasurement& row = table.rows[r];
    out << r + 1;
    for (Eigen::Index j = 0; j < row.q.size(); ++j) {
      const bool p = !prismatic.empty() && prismatic[j];
      put(p ? m_to_length(row.q[j], length_unit) : rad_to_angle(row.q[j], joint_unit));
    }
    for (Eigen::Index k = 0; k < row.markers.cols(); ++k)
      for (int a = 0; a < 3; ++a) put(m_to_length(row.markers(a, k), length_unit));
    out << "\n";
  }
  return out.str();
}

}  // namespace trajcal
