// End-to-end tests of `trajcal calibrate tendons` on the bundled example log
// (examples/pcr_logs, see its README.md for the true parameters): the report, the calibrated
// robot file used by `trajcal pcr`, and the bad-input contract (exit 2, one error line naming
// the file and line).
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "tests/support/cli_process.hpp"

namespace fs = std::filesystem;

namespace {

using trajcal::test::CliResult;
using trajcal::test::expect_bad_input_result;

const fs::path& scratch() {
  return trajcal::test::cli_scratch_dir("cli_tendons_test");
}

const std::string kExample = std::string(TRAJCAL_EXAMPLES_DIR) + "/pcr_logs";

CliResult run(const std::string& args) {
  return trajcal::test::run_cli(TRAJCAL_BINARY, args, scratch());
}

nlohmann::json json_of(const CliResult& r) {
  EXPECT_EQ(r.code, 0) << r.err;
  return nlohmann::json::parse(r.out);
}

double value_of(const nlohmann::json& report, const std::string& name, double* sigma = nullptr) {
  for (const nlohmann::json& p : report["parameters"])
    if (p["name"] == name) {
      if (sigma) *sigma = p["sigma"].get<double>();
      return p["value"].get<double>();
    }
  ADD_FAILURE() << "no parameter " << name;
  return NAN;
}

std::string copy_example(const std::string& name) {
  const fs::path dir = scratch() / name;
  fs::create_directories(dir);
  for (const char* f : {"motors.csv", "tracker.csv"})
    fs::copy_file(fs::path(kExample) / f, dir / f, fs::copy_options::overwrite_existing);
  return dir.string();
}

// Replaces line `line` (1-based) of `path` with `text`.
void replace_line(const std::string& path, int line, const std::string& text) {
  std::ifstream in(path);
  std::string all, l;
  for (int k = 1; std::getline(in, l); ++k) all += (k == line ? text : l) + "\n";
  std::ofstream(path) << all;
}

TEST(CliCalibrateTendons, CcModelOnTheExampleWritesARobotFileTrajcalPcrUses) {
  const std::string out = (scratch() / "cc").string();
  const CliResult r =
      run("calibrate tendons --robot pcr --logs " + kExample + " --out " + out + " --json");
  const nlohmann::json j = json_of(r);
  EXPECT_EQ(j["status"], "converged");
  EXPECT_EQ(j["model"], "cc");
  EXPECT_EQ(j["log"]["motor_samples"], 2969);
  EXPECT_EQ(j["log"]["invalid"], 3);
  const double before = j["errors"]["holdout_before"]["rmse_m"];
  const double after = j["errors"]["holdout_after"]["rmse_m"];
  EXPECT_GT(before, 0.02);
  EXPECT_LT(after, 0.25 * before);
  // The example drags on the table: the CC fit says so (stderr warning, and in the report).
  EXPECT_NE(r.err.find("signature of friction"), std::string::npos) << r.err;
  bool in_report = false;
  for (const auto& w : j["warnings"])
    in_report = in_report || w.get<std::string>().find("rod model") != std::string::npos;
  EXPECT_TRUE(in_report);
  // The report on disk is the one printed; the robot file loads in `trajcal pcr`.
  std::ifstream report(out + "/report.json");
  ASSERT_TRUE(report.good());
  EXPECT_EQ(nlohmann::json::parse(report)["errors"], j["errors"]);
  EXPECT_FALSE(fs::exists(out + "/robot.yaml.tmp"));
  const nlohmann::json fk =
      json_of(run("pcr fk --robot " + out + "/robot.yaml --q \"-100 120\" --json"));
  EXPECT_EQ(fk["robot"], "pcr-calibrated");
  const nlohmann::json nominal = json_of(run("pcr fk --robot pcr --q \"-100 120\" --json"));
  EXPECT_GT(std::hypot(fk["ee_m"][0].get<double>() - nominal["ee_m"][0].get<double>(),
                       fk["ee_m"][1].get<double>() - nominal["ee_m"][1].get<double>()),
            0.002);
}

TEST(CliCalibrateTendons, RodModelOnTheExampleRecoversTheDocumentedTruth) {
  const std::string out = (scratch() / "rod").string();
  const nlohmann::json j = json_of(run("calibrate tendons --robot pcr --logs " + kExample +
                                       " --out " + out + " --model rod --json"));
  EXPECT_EQ(j["status"], "converged");
  EXPECT_TRUE(j["replayed"].get<bool>());
  EXPECT_LT(j["errors"]["holdout_after"]["rmse_m"].get<double>(), 0.0009);  // noise: 0.71 mm
  // examples/pcr_logs/README.md: the true parameters.
  const std::pair<const char*, double> truth[] = {
      {"base[0].x", -0.047}, {"base[0].y", -0.152},   {"base[1].x", 0.548},
      {"base[1].y", -0.146}, {"arm_length", 0.805},   {"ratio[0]", 1.03},
      {"ratio[1]", 0.97},    {"zero_offset[0]", 2.0}, {"zero_offset[1]", -2.0},
      {"deadband", 0.001},   {"friction", 0.05}};
  for (const auto& [name, value] : truth) {
    SCOPED_TRACE(name);
    double sigma = 0.0;
    const double fitted = value_of(j, name, &sigma);
    EXPECT_GT(sigma, 0.0);
    EXPECT_LE(std::abs(fitted - value), 3.0 * sigma) << fitted << " +- " << sigma;
  }
}

TEST(CliCalibrateTendons, TablePrintsBeforeAfterAndTheParameters) {
  const std::string out = (scratch() / "table").string();
  const CliResult r = run("calibrate tendons --logs " + kExample + " --out " + out +
                          " --holdout 0 --fix \"base[0]\"");
  EXPECT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("RMSE before"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("zero_offset[1]"), std::string::npos);
  EXPECT_NE(r.out.find("(not fitted)"), std::string::npos);  // base[0]
  EXPECT_NE(r.out.find("0 held-out samples"), std::string::npos);
  EXPECT_EQ(r.out.find("\n  held-out "), std::string::npos);  // no held-out row
  EXPECT_TRUE(fs::exists(out + "/robot.yaml"));
}

TEST(CliCalibrateTendons, BadLogsNameTheFileAndLine) {
  const std::string nan = copy_example("nan");
  replace_line(nan + "/motors.csv", 12, "0.1000,nan,0,0,1,0,0");
  expect_bad_input_result(run("calibrate tendons --logs " + nan + " --out " + nan + "/out"),
                          nan + "/motors.csv:12: column 2 'q0_rad' is NaN");
  const std::string back = copy_example("backwards");
  replace_line(back + "/tracker.csv", 6, "0.5000,0.2,0.3,1");
  expect_bad_input_result(run("calibrate tendons --logs " + back + " --out " + back + "/out"),
                          back + "/tracker.csv:6:");
  const std::string column = copy_example("column");
  replace_line(column + "/tracker.csv", 1, "t_s,x_m,z_m,valid");
  expect_bad_input_result(run("calibrate tendons --logs " + column + " --out " + column + "/o"),
                          "missing column 'y_m'");
  const std::string empty = copy_example("empty");
  std::ofstream(empty + "/tracker.csv").close();
  expect_bad_input_result(run("calibrate tendons --logs " + empty + " --out " + empty + "/o"),
                          empty + "/tracker.csv:1: empty file");
  expect_bad_input_result(run("calibrate tendons --logs /no/such/dir --out x"), "/no/such/dir");
}

TEST(CliCalibrateTendons, BadOptions) {
  const std::string out = (scratch() / "bad").string();
  const std::string base = "calibrate tendons --logs " + kExample + " --out " + out;
  expect_bad_input_result(run(base + " --model spline"), "expected cc or rod");
  expect_bad_input_result(run(base + " --holdout 1.5"), "--holdout");
  expect_bad_input_result(run(base + " --fix nosuch"), "unknown parameter 'nosuch'");
  expect_bad_input_result(run(base + " --loss l1"), "--loss");
  expect_bad_input_result(run(base + " --robot medarm"), "not a continuum robot");
  expect_bad_input_result(run("calibrate tendons --logs " + kExample), "--out");
}

}  // namespace
