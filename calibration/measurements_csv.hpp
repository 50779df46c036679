#pragma once
// Link-calibration measurement files: one row per measurement pose with the joint readings and
// the measured positions of 1-3 markers (laser-tracker reflectors) fixed to the tool.
//
//   # joint_unit: deg          directives (before the header): joint_unit rad|deg,
//   # length_unit: mm          length_unit m|mm (markers and prismatic joints)
//   id,joint1,...,joint7,m1_x,m1_y,m1_z,m2_x,m2_y,m2_z
//   1,10.5,-20.25,...
//
// Columns (any order): one per chain joint, named as in the chain or q1..qn (chain order);
// marker k (1-3) as mk_x, mk_y, mk_z (or markerk_x ...; plain x, y, z for a single marker);
// optional label columns id, pose, sample, index, time, t, label (ignored, any text) and
// columns naming other joints of the robot (ignored). A column may carry its unit as a suffix:
// _rad / _deg on revolute joints, _m / _mm on markers and prismatic joints. Precedence: column
// suffix, then the file's directive, then MeasurementCsvOptions, then rad and m; a directive
// that contradicts the options or a suffix that contradicts the directive is an error. Blank
// lines and other '#' lines are skipped. Every error is a trajcal::Error naming file:line and
// the column. Values are converted to SI (rad, m) on load; nothing else sees file units.
#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

namespace trajcal {

enum class AngleUnit { Rad, Deg };
enum class LengthUnit { M, Mm };
const char* to_string(AngleUnit unit);
const char* to_string(LengthUnit unit);
// Throw trajcal::Error naming `what` for anything but rad|deg / m|mm.
AngleUnit parse_angle_unit(const std::string& text, const std::string& what);
LengthUnit parse_length_unit(const std::string& text, const std::string& what);

// Named conversions at the file boundary.
double angle_to_rad(double value, AngleUnit unit);
double rad_to_angle(double rad, AngleUnit unit);
double length_to_m(double value, LengthUnit unit);
double m_to_length(double m, LengthUnit unit);

// One measurement pose, SI: joint values in chain order (rad, m for prismatic joints) and the
// marker positions in the measurement (tracker) frame, one column per marker.
struct ArmMeasurement {
  Eigen::VectorXd q;
  Eigen::Matrix3Xd markers;
  int line = 0;  // file line (0 for simulated rows)
};

struct MeasurementTable {
  std::string source;
  std::vector<std::string> joint_names;  // chain order
  int num_markers = 0;
  std::vector<ArmMeasurement> rows;
};

// What the file must contain: the chain's joints (prismatic ones take lengths) and, optionally,
// the other joint names of the robot that may appear as ignored columns.
struct MeasurementColumns {
  std::vector<std::string> joint_names;
  std::vector<bool> prismatic;  // empty: all revolute
  std::vector<std::string> ignored_joint_names;
};

struct MeasurementCsvOptions {
  std::optional<AngleUnit> joint_unit;    // e.g. from --joint-unit
  std::optional<LengthUnit> length_unit;  // e.g. from --length-unit
  int expected_markers = 0;               // > 0: the file must have exactly this many
};

// Throws trajcal::Error: unreadable file, missing/duplicate/unknown columns, unknown units,
// contradicting units, ragged rows, non-numbers, NaN/inf, no data rows.
MeasurementTable load_measurements_csv(const std::string& path, const MeasurementColumns& columns,
                                       const MeasurementCsvOptions& options = {});
MeasurementTable parse_measurements_csv(const std::string& text, const std::string& source,
                                        const MeasurementColumns& columns,
                                        const MeasurementCsvOptions& options = {});

// The inverse, for simulated data and tests: directives, header `id,<joints>,m1_x..`, one row
// per measurement (values with 10 significant digits after the unit conversion). Write it with
// write_file_atomically (problems/text_files.hpp).
std::string format_measurements_csv(const MeasurementTable& table, AngleUnit joint_unit,
                                    LengthUnit length_unit,
                                    const std::vector<std::string>& comment_lines = {},
                                    const std::vector<bool>& prismatic = {});

}  // namespace trajcal
