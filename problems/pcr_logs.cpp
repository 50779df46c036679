// PCR motor / tracker log files (see pcr_logs.hpp).
#include "problems/pcr_logs.hpp"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>

#include "problems/error.hpp"
#include "problems/text_files.hpp"

namespace trajcal {
namespace {

namespace fs = std::filesystem;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string format_value(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.9g", v);
  return buf;
}

// A CSV file as header + rows, with source lines.
struct Table {
  std::string path;
  int header_line = 0;
  std::vector<std::string> columns;
  std::map<std::string, int> index;  // column name -> position
  std::vector<std::vector<std::string>> rows;
  std::vector<int> lines;

  int find(const std::string& name) const {
    const auto it = index.find(name);
    return it == index.end() ? -1 : it->second;
  }
  std::string where(int line) const { return path + ":" + std::to_string(line); }
  std::string column_list() const {
    std::string s;
    for (size_t c = 0; c < columns.size(); ++c) s += (c ? "," : "") + columns[c];
    return s;
  }
  [[noreturn]] void missing(const std::string& name, const std::string& why) const {
    throw Error(where(header_line) + ": missing column '" + name + "'" + why +
                " (the header has: " + column_list() + ")");
  }
  // Cell (row r, column c) as a finite number; with allow_blank an empty cell or nan is NaN.
  double number(size_t r, int c, bool allow_blank = false) const {
    const std::string& cell = rows[r][c];
    const std::string at =
        where(lines[r]) + ": column " + std::to_string(c + 1) + " '" + columns[c] + "'";
    if (cell.empty()) {
      if (allow_blank) return kNaN;
      throw Error(at + " is empty");
    }
    errno = 0;
    char* end = nullptr;
    const double v = std::strtod(cell.c_str(), &end);
    if (end == cell.c_str() || *end != '\0' || errno == ERANGE)
      throw Error(at + ": '" + cell + "' is not a number");
    if (std::isnan(v)) {
      if (allow_blank) return kNaN;
      throw Error(at + " is NaN");
    }
    if (!std::isfinite(v)) throw Error(at + " is not finite ('" + cell + "')");
    return v;
  }
};

Table read_table(const std::string& path, const char* expected_header) {
  std::ifstream in(path);
  if (!in) throw Error(path + ": cannot open");
  Table table;
  table.path = path;
  std::string line;
  int line_number = 0;
  while (std::getline(in, line)) {
    ++line_number;
    const std::string t = trim_blanks(line);
    if (t.empty() || t[0] == '#') continue;
    std::vector<std::string> cells = split_csv_line(t);
    if (table.header_line == 0) {
      table.header_line = line_number;
      for (size_t c = 0; c < cells.size(); ++c) {
        if (cells[c].empty())
          throw Error(table.where(line_number) + ": column " + std::to_string(c + 1) +
                      " of the header has no name");
        char* end = nullptr;
        std::strtod(cells[c].c_str(), &end);
        if (end != cells[c].c_str() && *end == '\0')
          throw Error(table.where(line_number) + ": the first row must be the header (" +
                      expected_header + "), column " + std::to_string(c + 1) + " is '" + cells[c] +
                      "'");
        if (!table.index.emplace(cells[c], static_cast<int>(c)).second)
          throw Error(table.where(line_number) + ": column '" + cells[c] + "' named twice");
      }
      table.columns = std::move(cells);
      continue;
    }
    if (cells.size() != table.columns.size())
      throw Error(table.where(line_number) + ": " + std::to_string(cells.size()) +
                  " cells, the header has " + std::to_string(table.columns.size()) + " columns");
    table.rows.push_back(std::move(cells));
    table.lines.push_back(line_number);
  }
  if (in.bad()) throw Error(path + ": read error");
  if (table.header_line == 0)
    throw Error(path + ":" + std::to_string(std::max(line_number, 1)) +
                ": empty file: expected a header row (" + expected_header + ")");
  if (table.rows.empty())
    throw Error(table.where(table.header_line) + ": no samples after the header");
  return table;
}

// t_s of every row, strictly increasing.
std::vector<double> read_times(const Table& table) {
  const int c = table.find("t_s");
  if (c < 0) table.missing("t_s", "");
  std::vector<double> t(table.rows.size());
  for (size_t r = 0; r < table.rows.size(); ++r) {
    t[r] = table.number(r, c);
    if (r > 0 && !(t[r] > t[r - 1]))
      throw Error(table.where(table.lines[r]) + ": t_s = " + format_value(t[r]) +
                  " s is not after the previous sample's " + format_value(t[r - 1]) + " s (line " +
                  std::to_string(table.lines[r - 1]) + "): time must increase");
  }
  return t;
}

// Column positions of "<prefix><i><suffix>" for i = 0 .. n-1; empty when motor 0 lacks it
// (an absent optional group); throws when only some motors have it.
std::vector<int> motor_columns(const Table& table, const std::string& prefix,
                               const std::string& suffix, int n) {
  std::vector<int> cols(n, -1);
  int present = -1;
  for (int i = 0; i < n; ++i) {
    cols[i] = table.find(prefix + std::to_string(i) + suffix);
    if (cols[i] >= 0 && present < 0) present = i;
  }
  if (present < 0) return {};
  for (int i = 0; i < n; ++i)
    if (cols[i] < 0)
      table.missing(
          prefix + std::to_string(i) + suffix,
          " (" + prefix + std::to_string(present) + suffix + " is present: every motor needs it)");
  return cols;
}

// The motor index of a column named q<i>_rad, else -1.
int motor_index(const std::string& name) {
  if (name.size() < 6 || name[0] != 'q' || name.compare(name.size() - 4, 4, "_rad") != 0) return -1;
  const std::string digits = name.substr(1, name.size() - 5);
  if (digits.empty() || digits.size() > 3) return -1;
  for (char c : digits)
    if (c < '0' || c > '9') return -1;
  return std::stoi(digits);
}

PcrArmVector row_vector(const Table& table, size_t r, const std::vector<int>& cols) {
  PcrArmVector v(static_cast<int>(cols.size()));
  for (size_t i = 0; i < cols.size(); ++i) v[i] = table.number(r, cols[i]);
  return v;
}

// Writes `text` to path + ".tmp" and renames it to path.

void append_fixed(std::string* out, double v, int decimals) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  // "-0.00000" -> "0.00000": keeps the files tidy and diff-friendly.
  const char* s = buf;
  if (buf[0] == '-') {
    bool zero = true;
    for (const char* c = buf + 1; *c; ++c)
      if (*c != '0' && *c != '.') zero = false;
    if (zero) s = buf + 1;
  }
  *out += ',';
  *out += s;
}

void check_times(const std::vector<double>& t, const std::string& path) {
  for (size_t k = 0; k < t.size(); ++k) {
    if (!std::isfinite(t[k]))
      throw Error(path + ": sample " + std::to_string(k) + " has a non-finite time");
    if (k > 0 && !(t[k] > t[k - 1]))
      throw Error(path + ": sample " + std::to_string(k) + " at t = " + format_value(t[k]) +
                  " s is not after the previous one (" + format_value(t[k - 1]) + " s)");
  }
}

}  // namespace

PcrMotorLog read_pcr_motor_log(const std::string& path) {
  const Table table = read_table(path, "t_s,q0_rad,q1_rad,...");
  PcrMotorLog log;
  int n = 0;
  for (const std::string& name : table.columns) n = std::max(n, motor_index(name) + 1);
  if (n == 0) table.missing("q0_rad", " (motor angles q<i>_rad)");
  if (n > kMaxPcrArms)
    throw Error(table.where(table.header_line) + ": " + std::to_string(n) + " motors (q0_rad .. q" +
                std::to_string(n - 1) + "_rad), at most " + std::to_string(kMaxPcrArms) +
                " are supported");
  for (int i = 0; i < n; ++i)
    if (table.find("q" + std::to_string(i) + "_rad") < 0)
      table.missing("q" + std::to_string(i) + "_rad",
                    " (motors are numbered from 0 without gaps: q" + std::to_string(n - 1) +
                        "_rad is present)");
  log.num_motors = n;
  const std::vector<double> t = read_times(table);
  const std::vector<int> q = motor_columns(table, "q", "_rad", n);
  const std::vector<int> qdot = motor_columns(table, "qdot", "_rad_s", n);
  const std::vector<int> current = motor_columns(table, "current", "_A", n);
  const std::vector<int> sp_q = motor_columns(table, "setpoint_q", "_rad", n);
  const std::vector<int> sp_qdot = motor_columns(table, "setpoint_qdot", "_rad_s", n);
  if (sp_q.empty() != sp_qdot.empty())
    table.missing(sp_q.empty() ? "setpoint_q0_rad" : "setpoint_qdot0_rad_s",
                  " (set points come as position and velocity)");
  log.has_velocity = !qdot.empty();
  log.has_current = !current.empty();
  log.has_setpoints = !sp_q.empty();
  log.samples.resize(table.rows.size());
  for (size_t r = 0; r < table.rows.size(); ++r) {
    PcrMotorSample& s = log.samples[r];
    s.t = t[r];
    s.q = row_vector(table, r, q);
    if (log.has_velocity) s.qdot = row_vector(table, r, qdot);
    if (log.has_current) s.current = row_vector(table, r, current);
    if (log.has_setpoints) {
      s.setpoint_q = row_vector(table, r, sp_q);
      s.setpoint_qdot = row_vector(table, r, sp_qdot);
    }
  }
  log.lines = table.lines;
  return log;
}

PcrTrackerLog read_pcr_tracker_log(const std::string& path) {
  const Table table = read_table(path, "t_s,x_m,y_m,valid");
  int cx = table.find("x_m"), cy = table.find("y_m");
  double scale = 1.0;
  const int cx_mm = table.find("x_mm"), cy_mm = table.find("y_mm");
  if ((cx >= 0 || cy >= 0) && (cx_mm >= 0 || cy_mm >= 0))
    throw Error(table.where(table.header_line) +
                ": both metre (x_m, y_m) and millimetre (x_mm, y_mm) position columns");
  if (cx < 0 && cy < 0 && (cx_mm >= 0 || cy_mm >= 0)) {
    cx = cx_mm;
    cy = cy_mm;
    scale = 1e-3;
    if (cx < 0) table.missing("x_mm", " (y_mm is present)");
    if (cy < 0) table.missing("y_mm", " (x_mm is present)");
  }
  if (cx < 0) table.missing("x_m", " (end-effector position, or x_mm)");
  if (cy < 0) table.missing("y_m", " (end-effector position, or y_mm)");
  const int cv = table.find("valid");
  const std::vector<double> t = read_times(table);
  PcrTrackerLog log;
  log.samples.resize(table.rows.size());
  int valid_count = 0;
  for (size_t r = 0; r < table.rows.size(); ++r) {
    PcrTrackerSample& s = log.samples[r];
    s.t = t[r];
    if (cv >= 0) {
      const std::string& v = table.rows[r][cv];
      if (v == "1" || v == "true")
        s.valid = true;
      else if (v == "0" || v == "false")
        s.valid = false;
      else
        throw Error(table.where(table.lines[r]) + ": column " + std::to_string(cv + 1) +
                    " 'valid': '" + v + "' is not 1 or 0");
    }
    s.p = Eigen::Vector2d(table.number(r, cx, !s.valid), table.number(r, cy, !s.valid)) * scale;
    if (!s.valid) s.p.setConstant(kNaN);
    valid_count += s.valid;
  }
  if (valid_count == 0)
    throw Error(table.where(table.lines.back()) + ": no valid tracker sample (" +
                std::to_string(table.rows.size()) + " rows, all flagged invalid)");
  log.lines = table.lines;
  return log;
}

PcrLog read_pcr_log(const std::string& directory) {
  std::error_code ec;
  if (!fs::is_directory(directory, ec))
    throw Error(directory + ": not a directory (a PCR log is a directory holding " +
                kPcrMotorLogFile + " and " + kPcrTrackerLogFile + ")");
  PcrLog log;
  log.directory = directory;
  const std::string motors = (fs::path(directory) / kPcrMotorLogFile).string();
  const std::string tracker = (fs::path(directory) / kPcrTrackerLogFile).string();
  for (const std::string& f : {motors, tracker})
    if (!fs::is_regular_file(f, ec))
      throw Error(f + ": cannot open (a PCR log directory holds " + kPcrMotorLogFile + " and " +
                  kPcrTrackerLogFile + ")");
  log.motors = read_pcr_motor_log(motors);
  log.tracker = read_pcr_tracker_log(tracker);
  return log;
}

void write_pcr_motor_log(const PcrMotorLog& log, const std::string& path) {
  const int n = log.num_motors;
  if (n < 1 || n > kMaxPcrArms)
    throw Error(path + ": a motor log needs 1 to " + std::to_string(kMaxPcrArms) + " motors");
  std::vector<double> t;
  t.reserve(log.samples.size());
  for (size_t k = 0; k < log.samples.size(); ++k) {
    const PcrMotorSample& s = log.samples[k];
    auto check = [&](const PcrArmVector& v, bool present, const char* what) {
      if (present && v.size() != n)
        throw Error(path + ": sample " + std::to_string(k) + " has " + std::to_string(v.size()) +
                    " " + what + " values, the log has " + std::to_string(n) + " motors");
      if (present && !v.allFinite())
        throw Error(path + ": sample " + std::to_string(k) + ": " + what + " is not finite");
    };
    check(s.q, true, "q");
    check(s.qdot, log.has_velocity, "qdot");
    check(s.current, log.has_current, "current");
    check(s.setpoint_q, log.has_setpoints, "setpoint_q");
    check(s.setpoint_qdot, log.has_setpoints, "setpoint_qdot");
    t.push_back(s.t);
  }
  check_times(t, path);
  std::string text = "t_s";
  for (int i = 0; i < n; ++i) {
    const std::string m = std::to_string(i);
    text += ",q" + m + "_rad";
    if (log.has_velocity) text += ",qdot" + m + "_rad_s";
    if (log.has_current) text += ",current" + m + "_A";
    if (log.has_setpoints) text += ",setpoint_q" + m + "_rad,setpoint_qdot" + m + "_rad_s";
  }
  text += '\n';
  text.reserve(text.size() + log.samples.size() * (12 + n * 60));
  for (const PcrMotorSample& s : log.samples) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.4f", s.t);
    text += buf;
    for (int i = 0; i < n; ++i) {
      append_fixed(&text, s.q[i], 5);
      if (log.has_velocity) append_fixed(&text, s.qdot[i], 4);
      if (log.has_current) append_fixed(&text, s.current[i], 4);
      if (log.has_setpoints) {
        append_fixed(&text, s.setpoint_q[i], 5);
        append_fixed(&text, s.setpoint_qdot[i], 4);
      }
    }
    text += '\n';
  }
  write_file_atomically(path, text);
}

void write_pcr_tracker_log(const PcrTrackerLog& log, const std::string& path) {
  std::vector<double> t;
  t.reserve(log.samples.size());
  for (size_t k = 0; k < log.samples.size(); ++k) {
    if (log.samples[k].valid && !log.samples[k].p.allFinite())
      throw Error(path + ": valid sample " + std::to_string(k) + " has a non-finite position");
    t.push_back(log.samples[k].t);
  }
  check_times(t, path);
  std::string text = "t_s,x_m,y_m,valid\n";
  for (const PcrTrackerSample& s : log.samples) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.4f", s.t);
    text += buf;
    if (s.valid) {
      append_fixed(&text, s.p.x(), 6);
      append_fixed(&text, s.p.y(), 6);
      text += ",1\n";
    } else {
      text += ",,,0\n";
    }
  }
  write_file_atomically(path, text);
}

void write_pcr_log(const PcrLog& log, const std::string& directory) {
  std::error_code ec;
  fs::create_directories(directory, ec);
  if (!fs::is_directory(directory))
    throw Error(directory + ": cannot create the log directory" +
                (ec ? ": " + ec.message() : std::string()));
  write_pcr_motor_log(log.motors, (fs::path(directory) / kPcrMotorLogFile).string());
  write_pcr_tracker_log(log.tracker, (fs::path(directory) / kPcrTrackerLogFile).string());
}

PcrAlignment align_pcr_log(const PcrLog& log, const PcrAlignOptions& options) {
  if (!(options.max_motor_gap > 0) || !std::isfinite(options.tracker_delay))
    throw Error("PCR log alignment: max_motor_gap must be > 0 s and tracker_delay finite");
  const std::vector<PcrMotorSample>& m = log.motors.samples;
  if (m.empty()) throw Error("PCR log alignment: the motor log has no samples");
  PcrAlignment out;
  const int n = log.motors.num_motors;
  for (size_t k = 0; k < log.tracker.samples.size(); ++k) {
    const PcrTrackerSample& s = log.tracker.samples[k];
    if (!s.valid) {
      ++out.invalid;
      continue;
    }
    const double t = s.t - options.tracker_delay;
    if (t < m.front().t || t > m.back().t) {
      ++out.outside;
      continue;
    }
    // First motor sample after t; the bracket is [j - 1, j] (t == last sample: the last pair).
    auto it = std::upper_bound(m.begin(), m.end(), t,
                               [](double v, const PcrMotorSample& ms) { return v < ms.t; });
    size_t j = static_cast<size_t>(it - m.begin());
    if (j == m.size()) j = m.size() - 1;
    if (j == 0) j = 1;
    if (m.size() < 2) {
      // A single motor sample: only an exactly coincident tracker sample aligns.
      PcrAlignedSample a;
      a.t = s.t;
      a.ee = s.p;
      a.q = m[0].q;
      a.qdot = log.motors.has_velocity ? m[0].qdot : PcrArmVector::Zero(n);
      a.tracker_index = static_cast<int>(k);
      out.samples.push_back(a);
      continue;
    }
    const PcrMotorSample& a0 = m[j - 1];
    const PcrMotorSample& a1 = m[j];
    const double dt = a1.t - a0.t;
    if (dt > options.max_motor_gap) {
      ++out.in_gaps;
      continue;
    }
    const double f = (t - a0.t) / dt;
    PcrAlignedSample a;
    a.t = s.t;
    a.ee = s.p;
    a.q = a0.q + f * (a1.q - a0.q);
    a.qdot = log.motors.has_velocity ? PcrArmVector(a0.qdot + f * (a1.qdot - a0.qdot))
                                     : PcrArmVector((a1.q - a0.q) / dt);
    a.tracker_index = static_cast<int>(k);
    out.samples.push_back(a);
  }
  return out;
}

}  // namespace trajcal
