// PCR motor / tracker log files (problems/pcr_logs.hpp): round trips, the column rules, every
// bad-input path naming file:line (and the column), and the time alignment of the tracker
// samples to interpolated motor angles.
#include "problems/pcr_logs.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <string>

#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal {
namespace {

using test::error_message_of;
using test::has_file_line;
using test::TempDir;

PcrArmVector arms(double a, double b) {
  PcrArmVector v(2);
  v << a, b;
  return v;
}

// Motor angles q_i(t) = a_i + b_i t at 100 Hz for `seconds`, tracker at 5 Hz from t0.
PcrLog linear_log(double seconds, double tracker_t0 = 0.013) {
  PcrLog log;
  log.motors.num_motors = 2;
  log.motors.has_velocity = log.motors.has_current = log.motors.has_setpoints = true;
  for (int k = 0; k * 0.01 <= seconds + 1e-12; ++k) {
    PcrMotorSample s;
    s.t = 0.01 * k;
    s.q = arms(1.0 + 20.0 * s.t, -3.0 - 10.0 * s.t);
    s.qdot = arms(20.0, -10.0);
    s.current = arms(0.25, -0.5);
    s.setpoint_q = s.q + arms(0.1, -0.1);
    s.setpoint_qdot = s.qdot;
    log.motors.samples.push_back(s);
  }
  for (int k = 0; tracker_t0 + 0.2 * k <= seconds; ++k) {
    PcrTrackerSample s;
    s.t = tracker_t0 + 0.2 * k;
    s.p = Eigen::Vector2d(0.1 + 0.01 * k, 0.3 - 0.002 * k);
    s.valid = k % 7 != 3;
    if (!s.valid) s.p.setConstant(std::nan(""));
    log.tracker.samples.push_back(s);
  }
  return log;
}

TEST(PcrLogs, WriteThenReadRoundTripsEveryColumn) {
  TempDir dir;
  const PcrLog log = linear_log(2.0);
  const std::string where = (dir.path() / "session" / "a").string();
  write_pcr_log(log, where);  // creates the directories
  for (const char* leftover : {"motors.csv.tmp", "tracker.csv.tmp"})
    EXPECT_FALSE(std::filesystem::exists(std::filesystem::path(where) / leftover));
  const PcrLog back = read_pcr_log(where);
  EXPECT_EQ(back.directory, where);
  ASSERT_EQ(back.motors.num_motors, 2);
  EXPECT_TRUE(back.motors.has_velocity && back.motors.has_current && back.motors.has_setpoints);
  ASSERT_EQ(back.motors.samples.size(), log.motors.samples.size());
  for (size_t k = 0; k < log.motors.samples.size(); ++k) {
    const PcrMotorSample &a = log.motors.samples[k], &b = back.motors.samples[k];
    EXPECT_NEAR(a.t, b.t, 1e-9);
    for (int i = 0; i < 2; ++i) {
      EXPECT_NEAR(a.q[i], b.q[i], 6e-6);
      EXPECT_NEAR(a.qdot[i], b.qdot[i], 6e-5);
      EXPECT_NEAR(a.current[i], b.current[i], 6e-5);
      EXPECT_NEAR(a.setpoint_q[i], b.setpoint_q[i], 6e-6);
      EXPECT_NEAR(a.setpoint_qdot[i], b.setpoint_qdot[i], 6e-5);
    }
  }
  EXPECT_EQ(back.motors.lines.front(), 2);  // the header is line 1
  ASSERT_EQ(back.tracker.samples.size(), log.tracker.samples.size());
  for (size_t k = 0; k < log.tracker.samples.size(); ++k) {
    const PcrTrackerSample &a = log.tracker.samples[k], &b = back.tracker.samples[k];
    EXPECT_EQ(a.valid, b.valid);
    EXPECT_NEAR(a.t, b.t, 1e-9);
    if (a.valid) {
      EXPECT_NEAR((a.p - b.p).norm(), 0.0, 1e-6);
    } else {
      EXPECT_TRUE(std::isnan(b.p.x()) && std::isnan(b.p.y()));
    }
  }
}

TEST(PcrLogs, ColumnsInAnyOrderOptionalGroupsCommentsAndMillimetres) {
  TempDir dir;
  const std::string motors = dir.write("m.csv",
                                       "# exported by hand\n"
                                       "controller,q1_rad,t_s,q0_rad\n"
                                       "pid,5,0.0,1\n"
                                       "\n"
                                       "pid,6,0.1,2\n");
  const PcrMotorLog m = read_pcr_motor_log(motors);
  EXPECT_EQ(m.num_motors, 2);
  EXPECT_FALSE(m.has_velocity || m.has_current || m.has_setpoints);
  ASSERT_EQ(m.samples.size(), 2u);
  EXPECT_DOUBLE_EQ(m.samples[1].q[0], 2.0);
  EXPECT_DOUBLE_EQ(m.samples[1].q[1], 6.0);
  EXPECT_EQ(m.lines, (std::vector<int>{3, 5}));
  const std::string tracker = dir.write("t.csv",
                                        "t_s,x_mm,y_mm\r\n"
                                        "0.05,250.0,-120.5\r\n");
  const PcrTrackerLog t = read_pcr_tracker_log(tracker);
  ASSERT_EQ(t.samples.size(), 1u);
  EXPECT_TRUE(t.samples[0].valid);  // no valid column: every row is valid
  EXPECT_NEAR(t.samples[0].p.x(), 0.25, 1e-15);
  EXPECT_NEAR(t.samples[0].p.y(), -0.1205, 1e-15);
  // Invalid rows may leave the position blank or nan.
  const PcrTrackerLog blank = read_pcr_tracker_log(
      dir.write("b.csv", "t_s,x_m,y_m,valid\n0,,,0\n0.2,nan,nan,false\n0.4,0.1,0.2,1\n"));
  EXPECT_FALSE(blank.samples[0].valid);
  EXPECT_FALSE(blank.samples[1].valid);
  EXPECT_TRUE(blank.samples[2].valid);
}

struct BadCase {
  const char* name;
  const char* text;
  const char* needle;
  int line;  // expected file:line, 0 = only the file
};

TEST(PcrLogs, BadMotorFilesNameFileLineAndColumn) {
  const BadCase cases[] = {
      {"empty", "", "empty file", 1},
      {"comments only", "# nothing\n\n", "empty file", 2},
      {"header only", "t_s,q0_rad,q1_rad\n", "no samples after the header", 1},
      {"no time", "q0_rad,q1_rad\n1,2\n", "missing column 't_s'", 1},
      {"no motors", "t_s,x\n0,1\n", "missing column 'q0_rad'", 1},
      {"motor gap", "t_s,q0_rad,q2_rad\n0,1,2\n", "missing column 'q1_rad'", 1},
      {"partial group", "t_s,q0_rad,q1_rad,qdot0_rad_s\n0,1,2,3\n",
       "missing column 'qdot1_rad_s' (qdot0_rad_s is present", 1},
      {"set point half", "t_s,q0_rad,setpoint_q0_rad\n0,1,2\n", "setpoint_qdot0_rad_s", 1},
      {"too many motors", "t_s,q0_rad,q1_rad,q2_rad,q3_rad,q4_rad\n0,1,2,3,4,5\n", "at most 4", 1},
      {"duplicate", "t_s,q0_rad,q0_rad\n0,1,2\n", "named twice", 1},
      {"numeric header", "0,1,2\n0,1,2\n", "header", 1},
      {"nan", "t_s,q0_rad,q1_rad\n0,1,2\n0.01,nan,2\n", "column 2 'q0_rad' is NaN", 3},
      {"not a number", "t_s,q0_rad,q1_rad\n0,1,2\n0.01,1,abc\n",
       "column 3 'q1_rad': 'abc' is not a number", 3},
      {"infinite", "t_s,q0_rad\n0,inf\n", "not finite", 2},
      {"empty cell", "t_s,q0_rad,q1_rad\n0,,2\n", "'q0_rad' is empty", 2},
      {"short row", "t_s,q0_rad,q1_rad\n0,1,2\n0.01,1\n", "2 cells, the header has 3", 3},
      {"backwards", "t_s,q0_rad\n0,1\n0.02,1\n0.01,1\n", "is not after the previous", 4},
      {"repeated time", "t_s,q0_rad\n0,1\n0,1\n", "time must increase", 3},
  };
  TempDir dir;
  for (const BadCase& c : cases) {
    SCOPED_TRACE(c.name);
    const std::string path = dir.write("motors.csv", c.text);
    const std::string msg = error_message_of([&] { read_pcr_motor_log(path); });
    EXPECT_NE(msg.find(c.needle), std::string::npos) << msg;
    EXPECT_NE(msg.find(path + ":" + std::to_string(c.line) + ":"), std::string::npos) << msg;
  }
  const std::string missing = (dir.path() / "nope.csv").string();
  EXPECT_NE(error_message_of([&] { read_pcr_motor_log(missing); }).find(missing + ": cannot open"),
            std::string::npos);
}

TEST(PcrLogs, BadTrackerFilesNameFileLine) {
  const BadCase cases[] = {
      {"empty", "", "empty file", 1},
      {"header only", "t_s,x_m,y_m,valid\n", "no samples after the header", 1},
      {"no y", "t_s,x_m\n0,1\n", "missing column 'y_m'", 1},
      {"no position", "t_s,valid\n0,1\n", "missing column 'x_m'", 1},
      {"mixed units", "t_s,x_m,y_mm\n0,1,2\n", "both metre", 1},
      {"nan when valid", "t_s,x_m,y_m,valid\n0,0.1,0.2,1\n0.2,nan,0.2,1\n", "column 2 'x_m' is NaN",
       3},
      {"blank when valid", "t_s,x_m,y_m,valid\n0,0.1,,1\n", "'y_m' is empty", 2},
      {"bad flag", "t_s,x_m,y_m,valid\n0,0.1,0.2,yes\n", "'valid': 'yes' is not 1 or 0", 2},
      {"all invalid", "t_s,x_m,y_m,valid\n0,,,0\n0.2,,,0\n", "no valid tracker sample", 3},
      {"backwards", "t_s,x_m,y_m\n0.4,0.1,0.2\n0.2,0.1,0.2\n", "time must increase", 3},
  };
  TempDir dir;
  for (const BadCase& c : cases) {
    SCOPED_TRACE(c.name);
    const std::string path = dir.write("tracker.csv", c.text);
    const std::string msg = error_message_of([&] { read_pcr_tracker_log(path); });
    EXPECT_NE(msg.find(c.needle), std::string::npos) << msg;
    EXPECT_NE(msg.find(path + ":" + std::to_string(c.line) + ":"), std::string::npos) << msg;
  }
}

TEST(PcrLogs, ReadingADirectoryNamesTheMissingFile) {
  TempDir dir;
  EXPECT_NE(error_message_of([&] {
              read_pcr_log((dir.path() / "none").string());
            }).find("not a directory"),
            std::string::npos);
  dir.write("d/motors.csv", "t_s,q0_rad,q1_rad\n0,1,2\n");
  const std::string msg = error_message_of([&] { read_pcr_log((dir.path() / "d").string()); });
  EXPECT_NE(msg.find("tracker.csv: cannot open"), std::string::npos) << msg;
  // An empty tracker file next to a good motor file: the tracker file is named, with a line.
  dir.write("d/tracker.csv", "");
  const std::string empty = error_message_of([&] { read_pcr_log((dir.path() / "d").string()); });
  EXPECT_TRUE(has_file_line(empty, (dir.path() / "d" / "tracker.csv").string())) << empty;
  EXPECT_NE(empty.find("empty file"), std::string::npos) << empty;
}

TEST(PcrLogs, WritersRejectInconsistentSamples) {
  TempDir dir;
  PcrLog log = linear_log(0.5);
  log.motors.samples[3].t = log.motors.samples[2].t;
  EXPECT_NE(error_message_of([&] {
              write_pcr_log(log, dir.path().string());
            }).find("is not after the previous"),
            std::string::npos);
  log = linear_log(0.5);
  log.motors.samples[1].qdot = PcrArmVector::Zero(3);
  EXPECT_NE(
      error_message_of([&] { write_pcr_log(log, dir.path().string()); }).find("3 qdot values"),
      std::string::npos);
  log = linear_log(0.5);
  log.tracker.samples[0].valid = true;
  log.tracker.samples[0].p.x() = std::nan("");
  EXPECT_NE(error_message_of([&] {
              write_pcr_log(log, dir.path().string());
            }).find("non-finite position"),
            std::string::npos);
}

TEST(PcrLogs, AlignmentInterpolatesMotorAnglesAtTrackerTimes) {
  const PcrLog log = linear_log(3.0);
  const PcrAlignment a = align_pcr_log(log);
  int valid = 0;
  for (const PcrTrackerSample& s : log.tracker.samples) valid += s.valid;
  EXPECT_EQ(static_cast<int>(a.samples.size()), valid);
  EXPECT_EQ(a.invalid, static_cast<int>(log.tracker.samples.size()) - valid);
  EXPECT_EQ(a.outside, 0);
  for (const PcrAlignedSample& s : a.samples) {
    EXPECT_NEAR(s.q[0], 1.0 + 20.0 * s.t, 1e-12);
    EXPECT_NEAR(s.q[1], -3.0 - 10.0 * s.t, 1e-12);
    EXPECT_NEAR(s.qdot[0], 20.0, 1e-12);
    EXPECT_EQ(s.ee, log.tracker.samples[s.tracker_index].p);
  }
  // A tracker latency shifts the motor time; samples before the motor log are counted.
  PcrAlignOptions delayed;
  delayed.tracker_delay = 0.05;
  const PcrAlignment d = align_pcr_log(log, delayed);
  EXPECT_EQ(d.outside, 1);  // the first (t = 0.013 s) now maps before t = 0
  for (const PcrAlignedSample& s : d.samples) EXPECT_NEAR(s.q[0], 1.0 + 20.0 * (s.t - 0.05), 1e-12);
}

TEST(PcrLogs, AlignmentSkipsGapsAndUsesSlopesWithoutVelocities) {
  PcrLog log = linear_log(3.0);
  log.motors.has_velocity = false;
  for (PcrMotorSample& s : log.motors.samples) s.qdot.resize(0);
  // Remove the motor samples between 1.0 and 1.6 s: a pause between two runs.
  std::vector<PcrMotorSample> kept;
  for (const PcrMotorSample& s : log.motors.samples)
    if (s.t < 1.0 - 1e-9 || s.t > 1.6 + 1e-9) kept.push_back(s);
  log.motors.samples = kept;
  PcrTrackerSample late;
  late.t = 10.0;
  late.p = Eigen::Vector2d(0.1, 0.1);
  log.tracker.samples.push_back(late);
  const PcrAlignment a = align_pcr_log(log);
  EXPECT_EQ(a.in_gaps, 3);  // 1.013, 1.213, 1.413 s
  EXPECT_EQ(a.outside, 1);  // 10 s
  for (const PcrAlignedSample& s : a.samples) {
    EXPECT_TRUE(s.t < 1.0 || s.t > 1.6) << s.t;
    EXPECT_NEAR(s.qdot[0], 20.0, 1e-9);  // the slope between the bracketing samples
    EXPECT_NEAR(s.qdot[1], -10.0, 1e-9);
  }
  PcrAlignOptions bad;
  bad.max_motor_gap = 0.0;
  EXPECT_NE(error_message_of([&] { align_pcr_log(log, bad); }).find("max_motor_gap"),
            std::string::npos);
}

}  // namespace
}  // namespace trajcal
