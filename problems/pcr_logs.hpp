#pragma once
// Log files of a parallel continuum robot (PCR) session, one CSV file per stream like the
// thesis's logs (seeds/001 Table 4: motor data at 100 Hz, NDI Aurora end-effector positions at
// 5 Hz, both stamped by one recording clock). A log is a directory holding two files:
//
// DIR/motors.csv — one row per motor sample (~100 Hz). Columns, named by the header row, in any
// order (unknown columns, e.g. a controller or state name, are ignored):
//   t_s                     recording time [s], strictly increasing
//   q<i>_rad                motor angle of motor i (shaft side, before the gearbox) [rad];
//                           required for i = 0 .. n-1 (1 <= n <= kMaxPcrArms, no gaps)
//   qdot<i>_rad_s           motor velocity [rad/s]              \  optional; when one motor has
//   current<i>_A            measured current [A]                 | the column, every motor
//   setpoint_q<i>_rad       position set point [rad]             | must have it
//   setpoint_qdot<i>_rad_s  velocity set point [rad/s]          /
// DIR/tracker.csv — one row per tracker sample (~5 Hz):
//   t_s                     recording time [s] (same clock as motors.csv), strictly increasing
//   x_m, y_m  (or x_mm, y_mm)  end-effector position in the robot (workspace) frame
//   valid                   optional, 1 or 0: 0 = the tracker reported an error (the position
//                           cells may then be empty or nan)
// Lines starting with '#' and blank lines are skipped. Every value of a recognised column must
// be a finite number (except the positions of invalid tracker rows); errors name file:line and
// the column.
//
// Alignment: each valid tracker sample is paired with the motor angles linearly interpolated at
// its time (minus an optional tracker latency), provided the two motor samples around it are at
// most max_motor_gap apart (a log may hold several runs with pauses between them).
#include <Eigen/Core>
#include <string>
#include <vector>

#include "problems/pcr_model.hpp"

namespace trajcal {

struct PcrMotorSample {
  double t = 0.0;              // [s]
  PcrArmVector q;              // [rad]
  PcrArmVector qdot;           // [rad/s]  (empty unless PcrMotorLog::has_velocity)
  PcrArmVector current;        // [A]      (empty unless has_current)
  PcrArmVector setpoint_q;     // [rad]    (empty unless has_setpoints)
  PcrArmVector setpoint_qdot;  // [rad/s]  (empty unless has_setpoints)
};

struct PcrMotorLog {
  int num_motors = 0;
  bool has_velocity = false, has_current = false, has_setpoints = false;
  std::vector<PcrMotorSample> samples;
  std::vector<int> lines;  // source line of each sample (reader only; may be empty)
};

struct PcrTrackerSample {
  double t = 0.0;                               // [s]
  Eigen::Vector2d p = Eigen::Vector2d::Zero();  // [m], robot frame (NaN when !valid)
  bool valid = true;
};

struct PcrTrackerLog {
  std::vector<PcrTrackerSample> samples;
  std::vector<int> lines;  // source line of each sample (reader only; may be empty)
};

struct PcrLog {
  std::string directory;  // where it was read from (reader only)
  PcrMotorLog motors;
  PcrTrackerLog tracker;
};

inline constexpr const char* kPcrMotorLogFile = "motors.csv";
inline constexpr const char* kPcrTrackerLogFile = "tracker.csv";

// Readers: throw trajcal::Error naming path:line (and the column) for a missing file or
// header, a missing column, a row with the wrong number of cells, a cell that is not a finite
// number, time not increasing, or a file without samples. The tracker file needs at least one
// valid sample.
PcrMotorLog read_pcr_motor_log(const std::string& path);
PcrTrackerLog read_pcr_tracker_log(const std::string& path);
// DIR/motors.csv + DIR/tracker.csv.
PcrLog read_pcr_log(const std::string& directory);

// Writers: each file is written to a temporary name and renamed (a reader never sees half a
// file). write_pcr_log creates the directory (and its parents) when needed. Throws
// trajcal::Error when the samples are inconsistent (sizes, non-increasing time) or on I/O
// failure.
void write_pcr_motor_log(const PcrMotorLog& log, const std::string& path);
void write_pcr_tracker_log(const PcrTrackerLog& log, const std::string& path);
void write_pcr_log(const PcrLog& log, const std::string& directory);

struct PcrAlignOptions {
  // A tracker sample stamped t shows the robot as it was at t - tracker_delay [s].
  double tracker_delay = 0.0;
  // The motor samples bracketing a tracker sample must be at most this far apart [s].
  double max_motor_gap = 0.05;
};

struct PcrAlignedSample {
  double t = 0.0;                                // tracker time [s]
  Eigen::Vector2d ee = Eigen::Vector2d::Zero();  // measured end effector [m]
  PcrArmVector q;                                // interpolated motor angles [rad]
  // Motor velocities [rad/s]: interpolated from the log's qdot columns, else the slope of q
  // between the bracketing samples.
  PcrArmVector qdot;
  int tracker_index = -1;  // index into PcrTrackerLog::samples
};

struct PcrAlignment {
  std::vector<PcrAlignedSample> samples;  // in time order
  int invalid = 0;                        // tracker samples flagged invalid
  int outside = 0;                        // before the first or after the last motor sample
  int in_gaps = 0;                        // between motor samples more than max_motor_gap apart
};

// Throws trajcal::Error for bad options (negative gap) or an empty motor log.
PcrAlignment align_pcr_log(const PcrLog& log, const PcrAlignOptions& options = {});

}  // namespace trajcal
