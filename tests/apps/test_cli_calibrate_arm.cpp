// End-to-end tests of `trajcal calibrate arm`: the bundled example (JSON report, the calibrated
// robot usable by `trajcal fk`), a URDF robot (medarm arm, data simulated here with the nominal
// chain), the printed table, and the bad-input contract (exit 2, one error line).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <string>

#include "problems/robot.hpp"
#include "tests/support/cli_process.hpp"
#include "tests/support/test_support.hpp"

namespace fs = std::filesystem;

namespace {

using trajcal::test::CliResult;
using trajcal::test::expect_bad_input_result;

const fs::path& scratch() {
  return trajcal::test::cli_scratch_dir("cli_calib_test");
}

CliResult run(const std::string& args) {
  return trajcal::test::run_cli(TRAJCAL_BINARY, args, scratch());
}

nlohmann::json json_of(const CliResult& r) {
  EXPECT_EQ(r.code, 0) << r.err;
  return nlohmann::json::parse(r.out);
}

std::string example_csv() {
  return trajcal::test::examples_file("calibration/seed_arm_tracker.csv");
}

std::string write(const std::string& name, const std::string& text) {
  const fs::path p = scratch() / name;
  std::ofstream(p) << text;
  return p.string();
}

std::vector<double> fk_position(const std::string& robot, const std::string& chain,
                                const std::string& q) {
  const nlohmann::json fk =
      json_of(run("fk --robot " + robot + " --chain " + chain + " --q \"" + q + "\" --json"));
  return fk["frames"][0]["position"].get<std::vector<double>>();
}

TEST(CliCalibrateArm, BundledExampleEndToEnd) {
  const std::string out = (scratch() / "seed").string();
  const nlohmann::json j = json_of(
      run("calibrate arm --robot seed-arm --data " + example_csv() + " --out " + out + " --json"));
  EXPECT_EQ(j["status"], "converged");
  EXPECT_EQ(j["model"], "dh");
  EXPECT_EQ(j["rows"], 60);
  EXPECT_EQ(j["holdout_rows"], 18);
  EXPECT_EQ(j["markers"], 2);
  const double noise_level = std::sqrt(3.0) * 2e-5;  // the example's tracker noise
  EXPECT_GT(j["errors"]["holdout"]["before"]["rmse_m"].get<double>(), 1e-3);
  EXPECT_LT(j["errors"]["holdout"]["after"]["rmse_m"].get<double>(), 1.5 * noise_level);
  EXPECT_EQ(j["identifiability"]["identified"], 34);
  EXPECT_EQ(j["identifiability"]["removed"], 6);
  EXPECT_GT(j["identifiability"]["O1"].get<double>(), 0.0);
  bool saw_stddev = false;
  for (const auto& p : j["parameters"])
    if (p["status"] == "identified") saw_stddev = p["stddev"].get<double>() > 0;
  EXPECT_TRUE(saw_stddev);
  EXPECT_TRUE(j["export"]["dh_table"].get<bool>());
  EXPECT_TRUE(fs::exists(out + "/robot.yaml"));
  EXPECT_TRUE(fs::exists(out + "/report.json"));
  EXPECT_EQ(nlohmann::json::parse(trajcal::test::read_text_file(out + "/report.json")), j);

  // `trajcal fk` uses the calibrated robot; it differs from the nominal one by millimetres.
  const std::string q = "0.1 -0.4 0.3 0.8 -0.5 0.6 0.7";
  const std::vector<double> cal = fk_position(out + "/robot.yaml", "arm", q);
  const std::vector<double> nom = fk_position("seed-arm", "arm", q);
  const double d = std::hypot(cal[0] - nom[0], cal[1] - nom[1], cal[2] - nom[2]);
  EXPECT_GT(d, 1e-4);
  EXPECT_LT(d, 1e-2);
}

TEST(CliCalibrateArm, PrintsATable) {
  const CliResult r = run("calibrate arm --robot seed-arm --data " + example_csv() + " --out " +
                          (scratch() / "table").string() + " --loss cauchy --holdout 0.25");
  ASSERT_EQ(r.code, 0) << r.err;
  for (const char* needle :
       {"position error [mm]", "held out, after", "identified parameters", "joint3.d",
        "removed (6, held at nominal)", "joint1.d and base.z are redundant", "condition number",
        "O1", "robot.yaml (DH table)", "cauchy loss"})
    EXPECT_NE(r.out.find(needle), std::string::npos) << needle << "\n" << r.out;
}

TEST(CliCalibrateArm, MedarmArmFromUrdfWithMask) {
  // Tracker data of the nominal left arm: marker 5 cm along the tool z axis, data in mm/deg.
  const trajcal::Robot medarm = trajcal::load_robot("medarm");
  const trajcal::Chain chain = medarm.resolve_chain("left_arm");
  Eigen::Isometry3d base = Eigen::Isometry3d::Identity();
  base.linear() = Eigen::AngleAxisd(-0.7, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  base.translation() << 2.5, 0.8, -0.9;
  std::mt19937_64 rng(3);
  std::normal_distribution<double> noise(0.0, 0.02);  // mm
  std::string csv = "# joint_unit: deg\n# length_unit: mm\nid";
  for (const std::string& name : chain.joint_names()) csv += "," + name;
  csv += ",m1_x,m1_y,m1_z\n";
  for (int row = 0; row < 80; ++row) {
    const Eigen::VectorXd q =
        trajcal::test::random_configuration(chain.lower_limits(), chain.upper_limits(), rng) * 0.8;
    const Eigen::Vector3d p = base * (chain.tip_pose(q) * Eigen::Vector3d(0, 0, 0.05)) * 1e3;
    csv += std::to_string(row);
    char cell[64];
    for (int i = 0; i < q.size(); ++i) {
      std::snprintf(cell, sizeof cell, ",%.10f", q[i] * 180.0 / M_PI);
      csv += cell;
    }
    for (int a = 0; a < 3; ++a) {
      std::snprintf(cell, sizeof cell, ",%.6f", p[a] + noise(rng));
      csv += cell;
    }
    csv += "\n";
  }
  const std::string data = write("medarm.csv", csv);
  const std::string out = (scratch() / "medarm").string();
  const nlohmann::json j =
      json_of(run("calibrate arm --robot medarm --chain left_arm --data " + data + " --out " + out +
                  " --mask \"left_joint7.*\" --marker \"0 0 0.04\" --json"));
  EXPECT_EQ(j["model"], "urdf");
  EXPECT_LT(j["errors"]["holdout"]["after"]["rmse_m"].get<double>(), 1.5 * std::sqrt(3.0) * 2e-5);
  EXPECT_EQ(j["identifiability"]["fixed"], 6);
  EXPECT_NEAR(j["markers_m"][0][2].get<double>(), 0.05, 1e-3);
  EXPECT_FALSE(j["export"]["dh_table"].get<bool>());
  EXPECT_TRUE(fs::exists(out + "/robot.urdf"));
  EXPECT_TRUE(fs::exists(out + "/robot.srdf"));
  // The written robot keeps its SRDF states and chains; nominal data give (almost) no change.
  const std::vector<double> cal = fk_position(out + "/robot.yaml", "left_arm", "home");
  const std::vector<double> nom = fk_position("medarm", "left_arm", "home");
  EXPECT_LT(std::hypot(cal[0] - nom[0], cal[1] - nom[1], cal[2] - nom[2]), 2e-4);
}

TEST(CliCalibrateArm, BadInputIsOneLineAndExit2) {
  const std::string ok = " --out " + (scratch() / "bad").string();
  expect_bad_input_result(run("calibrate arm --robot seed-arm --data nothing.csv" + ok),
                          "nothing.csv: cannot open measurement file");
  const std::string nan_csv = write("nan.csv",
                                    "joint1,joint2,joint3,joint4,joint5,joint6,joint7,x,y,z\n"
                                    "0,0,0,0,0,0,0,1,2,3\n0,0,0,0,0,0,0,nan,2,3\n");
  expect_bad_input_result(run("calibrate arm --robot seed-arm --data " + nan_csv + ok),
                          "nan.csv:3: column 'x' is NaN");
  const std::string short_csv =
      write("short.csv", "joint1,joint2,joint3,joint4,joint5,joint6,joint7,x,y,z\n0,0,0\n");
  expect_bad_input_result(run("calibrate arm --robot seed-arm --data " + short_csv + ok),
                          "short.csv:2: row has 3 values");
  const std::string unit_csv = write(
      "unit.csv", "# joint_unit: gon\njoint1,joint2,joint3,joint4,joint5,joint6,joint7,x,y,z\n");
  expect_bad_input_result(run("calibrate arm --robot seed-arm --data " + unit_csv + ok),
                          "unit.csv:1: joint_unit: unknown angle unit 'gon'");
  const std::string data = " --data " + example_csv();
  expect_bad_input_result(run("calibrate arm --robot seed-arm --model xyz" + data + ok),
                          "unknown calibration model 'xyz'");
  expect_bad_input_result(run("calibrate arm --robot medarm" + data + ok),
                          "choose one with --chain");
  expect_bad_input_result(run("calibrate arm --robot seed-arm --holdout 1.5" + data + ok),
                          "--holdout");
  expect_bad_input_result(run("calibrate arm --robot seed-arm --mask \"joint9.*\"" + data + ok),
                          "'joint9.*' matches no parameter");
  expect_bad_input_result(run("calibrate arm --robot seed-arm --loss l1" + data + ok),
                          "unknown robust loss 'l1'");
  expect_bad_input_result(run("calibrate arm --robot seed-arm --markers 1" + data + ok),
                          "expected 1 marker(s) but the file has columns for 2");
  expect_bad_input_result(run("calibrate arm --robot seed-arm --marker \"1 2\"" + data + ok),
                          "--marker");
  expect_bad_input_result(run("calibrate arm --robot seed-arm" + data), "--out");
  const std::string mask = write("mask.yaml", "fixed: [base.x]\nfree: joint1\n");
  expect_bad_input_result(run("calibrate arm --robot seed-arm --mask " + mask + data + ok),
                          "mask.yaml:2: free must be a list");
}

}  // namespace
