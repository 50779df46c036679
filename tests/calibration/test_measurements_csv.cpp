// Measurement CSV: units from directives, suffixes and options; column names; the error cases
// (each naming file:line and the column); the writer round trip.
#include "calibration/measurements_csv.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "problems/error.hpp"
#include "problems/text_files.hpp"
#include "tests/support/temp_dir.hpp"

namespace trajcal {
namespace {

using test::error_message_of;
using test::has_file_line;

MeasurementColumns three_joints() {
  MeasurementColumns c;
  c.joint_names = {"shoulder", "elbow", "slide"};
  c.prismatic = {false, false, true};
  c.ignored_joint_names = {"torso"};
  return c;
}

std::string parse_error(const std::string& text, const MeasurementCsvOptions& o = {}) {
  return error_message_of([&] { parse_measurements_csv(text, "data.csv", three_joints(), o); });
}

TEST(MeasurementsCsv, ReadsDirectivesSuffixesAndNames) {
  const MeasurementTable t = parse_measurements_csv(
      "# a tracker export\n"
      "# joint_unit: deg\n"
      "\n"
      "id,torso,q1,elbow_deg,slide_mm,m1_x_mm,m1_y_mm,m1_z_mm,m2_x,m2_y,m2_z\n"
      "7, 99, 90, 0.5, 20, 1000, -2000, 3.5, 1, 2, 3\n"
      "# a comment between rows\n"
      "8, 99, -45, -0.25, 0, 0, 0, 0, 0.1, 0.2, 0.3\n",
      "data.csv", three_joints());
  ASSERT_EQ(t.rows.size(), 2u);
  EXPECT_EQ(t.num_markers, 2);
  EXPECT_EQ(t.rows[0].line, 5);
  EXPECT_EQ(t.rows[1].line, 7);
  EXPECT_NEAR(t.rows[0].q[0], M_PI / 2, 1e-15);          // deg from the directive
  EXPECT_NEAR(t.rows[0].q[1], 0.5 * M_PI / 180, 1e-15);  // suffix agreeing with the directive
  EXPECT_NEAR(t.rows[0].q[2], 0.02, 1e-15);              // prismatic: mm from the suffix
  EXPECT_NEAR(t.rows[0].markers(0, 0), 1.0, 1e-15);
  EXPECT_NEAR(t.rows[0].markers(1, 0), -2.0, 1e-15);
  EXPECT_NEAR(t.rows[0].markers(2, 1), 3.0, 1e-15);  // m: the default
  EXPECT_NEAR(t.rows[1].q[0], -M_PI / 4, 1e-15);
}

TEST(MeasurementsCsv, OptionsAndDefaults) {
  const std::string text = "shoulder,elbow,slide,x,y,z\n1,2,3,4,5,6\n";
  const MeasurementTable si = parse_measurements_csv(text, "a.csv", three_joints());
  EXPECT_EQ(si.num_markers, 1);
  EXPECT_DOUBLE_EQ(si.rows[0].q[0], 1.0);
  EXPECT_DOUBLE_EQ(si.rows[0].markers(2, 0), 6.0);
  MeasurementCsvOptions o;
  o.joint_unit = AngleUnit::Deg;
  o.length_unit = LengthUnit::Mm;
  const MeasurementTable opt = parse_measurements_csv(text, "a.csv", three_joints(), o);
  EXPECT_NEAR(opt.rows[0].q[0], M_PI / 180, 1e-15);
  EXPECT_NEAR(opt.rows[0].q[2], 0.003, 1e-15);
  EXPECT_NEAR(opt.rows[0].markers(0, 0), 0.004, 1e-15);
  // Agreeing directives are fine.
  EXPECT_NO_THROW(parse_measurements_csv("# joint_unit: deg\n" + text, "a.csv", three_joints(), o));
}

struct ErrorCase {
  const char* text;
  const char* needle;
  int line;  // 0: no line expected
};

TEST(MeasurementsCsv, ErrorsNameFileLineAndColumn) {
  const std::vector<ErrorCase> cases = {
      {"shoulder,elbow,slide,m1_x,m1_y,m1_z\n1,2,3,4,5\n",
       "row has 5 values, the header (line 1) has 6", 2},
      {"shoulder,elbow,slide,m1_x,m1_y,m1_z\n1,2,3,4,5,6,7\n", "row has 7 values", 2},
      {"shoulder,elbow,slide,m1_x,m1_y,m1_z\n1,2,3,nan,5,6\n", "column 'm1_x' is NaN", 2},
      {"shoulder,elbow,slide,m1_x,m1_y,m1_z\n1,2,3,4,inf,6\n", "column 'm1_y' is not finite", 2},
      {"shoulder,elbow,slide,m1_x,m1_y,m1_z\n1,2,abc,4,5,6\n",
       "column 'slide': 'abc' is not a number", 2},
      {"shoulder,elbow,slide,m1_x,m1_y,m1_z\n1,,3,4,5,6\n", "column 'elbow' is empty", 2},
      {"# joint_unit: grad\nshoulder,elbow,slide,m1_x,m1_y,m1_z\n", "unknown angle unit 'grad'", 1},
      {"# length_unit: inch\nshoulder,elbow,slide,m1_x,m1_y,m1_z\n", "unknown length unit 'inch'",
       1},
      {"shoulder_grad,elbow,slide,m1_x,m1_y,m1_z\n",
       "column 'shoulder_grad': unknown unit suffix '_grad'", 1},
      {"shoulder_mm,elbow,slide,m1_x,m1_y,m1_z\n", "a revolute joint takes _rad or _deg", 1},
      {"shoulder,elbow,slide_deg,m1_x,m1_y,m1_z\n", "a prismatic joint takes _m or _mm", 1},
      {"shoulder,elbow,slide,m1_x_deg,m1_y,m1_z\n", "a marker column takes _m or _mm", 1},
      {"shoulder,elbow,m1_x,m1_y,m1_z\n1,2,3,4,5\n", "no column for joint 'slide'", 1},
      {"shoulder,elbow,slide,m1_x,m1_z\n", "no column for marker 1 y", 1},
      {"shoulder,elbow,slide\n", "no marker columns", 1},
      {"shoulder,elbow,slide,m1_x,m1_y,m1_z,wrist\n", "unknown column 'wrist'", 1},
      {"shoulder,elbow,slide,q2,m1_x,m1_y,m1_z\n", "columns 'elbow' and 'q2' both give joint elbow",
       1},
      {"shoulder,elbow,slide,m1_x,m1_y,m1_z,m1_x\n", "column 'm1_x' appears twice", 1},
      {"shoulder,elbow,slide,m4_x,m4_y,m4_z\n", "markers are numbered 1 to 3", 1},
      {"shoulder,elbow,slide,m1_x,m1_y,m1_z\n# joint_unit: deg\n1,2,3,4,5,6\n",
       "must come before the header", 2},
      {"# length_unit: mm\nshoulder,elbow,slide,m1_x_m,m1_y,m1_z\n",
       "says m but the file declares length_unit mm", 2},
      {"shoulder,elbow,slide,m1_x_mm,m1_y,m1_z\n", "different units", 1},
      {"shoulder,elbow,slide,m1_x,m1_y,m1_z\n", "no measurement rows", 0},
      {"# only comments\n", "empty measurement file", 0},
  };
  for (const ErrorCase& c : cases) {
    SCOPED_TRACE(c.text);
    const std::string msg = parse_error(c.text);
    EXPECT_NE(msg.find(c.needle), std::string::npos) << msg;
    if (c.line > 0)
      EXPECT_NE(msg.find("data.csv:" + std::to_string(c.line) + ":"), std::string::npos) << msg;
    else
      EXPECT_EQ(msg.rfind("data.csv:", 0), 0u) << msg;
  }
}

TEST(MeasurementsCsv, OptionConflictsAndMarkerCount) {
  MeasurementCsvOptions o;
  o.joint_unit = AngleUnit::Rad;
  EXPECT_NE(parse_error("# joint_unit: deg\nshoulder,elbow,slide,x,y,z\n1,2,3,4,5,6\n", o)
                .find("data.csv:1: the file declares joint_unit deg but the joint unit option "
                      "says rad"),
            std::string::npos);
  o = {};
  o.length_unit = LengthUnit::M;
  EXPECT_NE(parse_error("# length_unit: mm\nshoulder,elbow,slide,x,y,z\n1,2,3,4,5,6\n", o)
                .find("length unit option says m"),
            std::string::npos);
  o = {};
  o.expected_markers = 2;
  EXPECT_NE(parse_error("shoulder,elbow,slide,x,y,z\n1,2,3,4,5,6\n", o)
                .find("expected 2 marker(s) but the file has columns for 1"),
            std::string::npos);
  test::TempDir dir;
  const std::string missing = (dir.path() / "missing.csv").string();
  EXPECT_NE(
      error_message_of([&] { load_measurements_csv(missing, three_joints()); }).find("cannot open"),
      std::string::npos);
}

TEST(MeasurementsCsv, WriterRoundTrips) {
  MeasurementTable t;
  t.joint_names = three_joints().joint_names;
  t.num_markers = 2;
  for (int r = 0; r < 3; ++r) {
    ArmMeasurement m;
    m.q = Eigen::Vector3d(0.1 * r, -0.7, 0.012 + r * 1e-3);
    m.markers = Eigen::Matrix3Xd::Random(3, 2);
    t.rows.push_back(m);
  }
  test::TempDir dir;
  const std::string path = (dir.path() / "out.csv").string();
  write_file_atomically(path, format_measurements_csv(t, AngleUnit::Deg, LengthUnit::Mm, {"hello"},
                                                      {false, false, true}));
  const MeasurementTable back = load_measurements_csv(path, three_joints());
  ASSERT_EQ(back.rows.size(), 3u);
  for (int r = 0; r < 3; ++r) {
    EXPECT_LT((back.rows[r].q - t.rows[r].q).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LT((back.rows[r].markers - t.rows[r].markers).cwiseAbs().maxCoeff(), 1e-12);
  }
}

TEST(MeasurementsCsv, UnitHelpers) {
  EXPECT_EQ(parse_angle_unit("deg", "x"), AngleUnit::Deg);
  EXPECT_EQ(parse_length_unit("mm", "x"), LengthUnit::Mm);
  EXPECT_NE(error_message_of([] {
              parse_length_unit("cm", "--length-unit");
            }).find("--length-unit: unknown length unit 'cm'"),
            std::string::npos);
  EXPECT_DOUBLE_EQ(angle_to_rad(180, AngleUnit::Deg), M_PI);
  EXPECT_DOUBLE_EQ(length_to_m(1500, LengthUnit::Mm), 1.5);
  EXPECT_DOUBLE_EQ(m_to_length(length_to_m(3.25, LengthUnit::Mm), LengthUnit::Mm), 3.25);
}

}  // namespace
}  // namespace trajcal
