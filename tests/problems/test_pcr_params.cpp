// PCR parameter sets (problems/pcr_params.cpp) and their YAML presets.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <sstream>

#include "problems/error.hpp"
#include "problems/pcr_params.hpp"
#include "problems/robot.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

bool contains(const std::string& haystack, const std::string& needle) {
  return haystack.find(needle) != std::string::npos;
}

TEST(PcrParameters, BundledPresetsMatchDesign) {
  const PcrParameters pcr = load_pcr("pcr");
  EXPECT_DOUBLE_EQ(pcr.arm_length, 0.80);
  ASSERT_EQ(pcr.num_arms(), 2);
  EXPECT_NEAR((pcr.bases[1] - pcr.bases[0]).norm(), 0.60, 1e-12);
  EXPECT_DOUBLE_EQ(pcr.tendon_offset, 0.011);
  EXPECT_DOUBLE_EQ(pcr.gear_ratio, 64.0);
  EXPECT_DOUBLE_EQ(pcr.spindle_radius, 0.011);
  EXPECT_DOUBLE_EQ(pcr.max_curvature, 7.39);
  EXPECT_NEAR(pcr.beam.thickness, 0.020 * 0.0254, 1e-12);
  EXPECT_NEAR(pcr.beam.width, 0.75 * 0.0254, 1e-12);
  // q = kappa G l l_t / r_m
  EXPECT_NEAR(pcr.motor_angle_per_curvature(), 64.0 * 0.80 * 0.011 / 0.011, 1e-12);
  // chord at maximal curvature: 2 sin(l kappa / 2) / kappa
  EXPECT_NEAR(pcr.exclusion_radius(), 2.0 * std::sin(0.80 * 7.39 / 2) / 7.39, 1e-12);

  const PcrParameters lab = load_pcr("pcr-lab");
  EXPECT_DOUBLE_EQ(lab.arm_length, 0.85);
  EXPECT_DOUBLE_EQ(lab.spindle_radius, 0.01108);
  ASSERT_EQ(lab.num_arms(), 2);
  EXPECT_NEAR(lab.bases[0].x(), -0.171, 1e-12);
  EXPECT_NEAR(lab.bases[0].y(), -0.187, 1e-12);
  EXPECT_NEAR(lab.bases[1].x(), 0.662, 1e-12);
  EXPECT_NEAR(lab.bases[1].y(), -0.187, 1e-12);
}

TEST(PcrParameters, ValidateNamesTheField) {
  PcrParameters p;
  p.bases = {Eigen::Vector2d(0, 0), Eigen::Vector2d(0.6, 0)};
  EXPECT_NO_THROW(p.validate("test"));
  p.arm_length = -0.8;
  const std::string msg = error_message_of([&] { p.validate("preset.yaml"); });
  EXPECT_TRUE(contains(msg, "arm_length")) << msg;
  EXPECT_TRUE(contains(msg, "preset.yaml")) << msg;
}

TEST(PcrParameters, NegativeArmLengthInYaml) {
  // The bundled preset with the arm length made negative.
  const std::string preset = resolve_robot_path("pcr");
  std::ifstream in(preset);
  ASSERT_TRUE(in) << preset;
  std::stringstream text;
  text << in.rdbuf();
  std::string bad = text.str();
  const size_t key = bad.find("arm_length:");
  ASSERT_NE(key, std::string::npos) << bad;
  const size_t end = bad.find_first_of("#\n", key);
  bad.replace(key, (end == std::string::npos ? bad.size() : end) - key, "arm_length: -0.8 ");
  TempDir dir;
  const std::string path = dir.write("negative_arm.yaml", bad);
  const std::string msg = error_message_of([&] { load_pcr(path); });
  EXPECT_TRUE(contains(msg, "arm_length")) << msg;
  EXPECT_TRUE(contains(msg, "negative_arm.yaml")) << msg;
}

TEST(PcrParameters, MinimalYamlAndBadBase) {
  TempDir dir;
  const std::string ok = dir.write("ok.yaml",
                                   "name: tiny\n"
                                   "pcr:\n"
                                   "  arm_length: 0.5\n"
                                   "  bases: [[0, 0], [0.4, 0]]\n");
  const PcrParameters p = load_pcr(ok);
  EXPECT_EQ(p.name, "tiny");
  EXPECT_DOUBLE_EQ(p.arm_length, 0.5);
  const std::string bad = dir.write("bad_base.yaml",
                                    "name: tiny\n"
                                    "pcr:\n"
                                    "  arm_length: 0.5\n"
                                    "  bases: [[0, 0], [0.4]]\n");
  const std::string msg = error_message_of([&] { load_pcr(bad); });
  EXPECT_TRUE(contains(msg, "bad_base.yaml:4")) << msg;
}

TEST(PcrParameters, TendonCalibrationLoadsAndBadValuesNameTheLine) {
  TempDir dir;
  const std::string head =
      "name: tiny\n"
      "pcr:\n"
      "  arm_length: 0.5\n"
      "  bases: [[0, 0], [0.4, 0]]\n"
      "  tendon_calibration:\n";
  const PcrParameters p = load_pcr(dir.write("ok.yaml", head + "    ratio: [1.02, 0.97]\n"
                                                               "    zero_offset: [0.5, -0.25]\n"
                                                               "    deadband: [0.001, 0.0005]\n"));
  ASSERT_EQ(p.tendon_calibration.ratio.size(), 2u);
  EXPECT_DOUBLE_EQ(p.tendon_calibration.ratio[1], 0.97);
  EXPECT_DOUBLE_EQ(p.tendon_calibration.zero_offset[0], 0.5);
  EXPECT_DOUBLE_EQ(p.tendon_calibration.deadband[1], 0.0005);
  struct Case {
    const char* body;
    const char* needle;
  };
  for (const Case& c :
       {Case{"    ratio: [1.0]\n", "ratio has 1 values for 2 arms"},
        Case{"    ratio: [1.0, -1.0]\n", "ratio[1] must be > 0"},
        Case{"    deadband: [0.001, -0.001]\n", "deadband[1] must be >= 0"},
        Case{"    zero_offset: [0, .nan]\n", "zero_offset"}, Case{"    gain: [1, 1]\n", "gain"},
        Case{"    ratio: 1.0\n", "one value per arm"}}) {
    SCOPED_TRACE(c.body);
    const std::string path = dir.write("bad.yaml", head + c.body);
    const std::string msg = error_message_of([&] { load_pcr(path); });
    EXPECT_TRUE(contains(msg, c.needle)) << msg;
    EXPECT_TRUE(contains(msg, "bad.yaml:")) << msg;
  }
}

}  // namespace
}  // namespace trajcal::test
