// End-to-end tests of `trajcal execute` against the simulated CiA 402 drives: dry run, a run to
// the end with its JSON and log, and the bad-input contract (exit 2, one error line, nothing
// enabled).
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "tests/support/cli_process.hpp"
#include "tests/support/executor_log.hpp"

namespace fs = std::filesystem;

namespace {

using trajcal::test::CliResult;
using trajcal::test::expect_bad_input_result;

const fs::path& scratch() {
  return trajcal::test::cli_scratch_dir("cli_execute_test");
}

CliResult run(const std::string& args) {
  return trajcal::test::run_cli(TRAJCAL_BINARY, args + " --no-realtime", scratch());
}

// seed-arm (7 joints, chain `arm`): a quintic rest-to-rest move from 0 over `duration` s; the
// value of joint `bad_joint` at sample `bad_sample` replaced by `bad_value`.
fs::path write_plan(const std::string& name, double duration = 0.5, int bad_sample = -1,
                    int bad_joint = 0, const std::string& bad_value = "") {
  const fs::path p = scratch() / name;
  std::ofstream out(p);
  out << "t,joint1,joint2,joint3,joint4,joint5,joint6,joint7\n";
  const int n = static_cast<int>(std::lround(duration / 1e-3));
  for (int k = 0; k <= n; ++k) {
    const double s = static_cast<double>(k) / n;
    const double blend = s * s * s * (10 - 15 * s + 6 * s * s);
    out << k * 1e-3;
    for (int j = 0; j < 7; ++j) {
      out << ",";
      if (k == bad_sample && j == bad_joint)
        out << bad_value;
      else
        out << 0.1 * (1 + 0.1 * j) * blend;
    }
    out << "\n";
  }
  return p;
}

TEST(CliExecute, DryRunValidatesAndEnablesNothing) {
  const fs::path plan = write_plan("dry.csv");
  const CliResult r = run("execute --robot seed-arm --plan " + plan.string() + " --dry-run");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("valid"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("bus load"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("nothing was enabled"), std::string::npos) << r.out;
}

TEST(CliExecute, SimulatedDrivesRunThePlanToTheEndWithACompleteLog) {
  const fs::path plan = write_plan("ok.csv");
  const fs::path log = scratch() / "log";
  const CliResult r = run("execute --robot seed-arm --plan " + plan.string() + " --bus sim --log " +
                          log.string() + " --json");
  ASSERT_EQ(r.code, 0) << r.err << r.out;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  EXPECT_TRUE(j["finished"].get<bool>());
  EXPECT_EQ(j["result"], "finished");
  EXPECT_LT(j["max_following_error"].get<double>(), 0.01);
  const long cycles = j["cycles"].get<long>();
  EXPECT_GE(cycles, 501);
  // One row per cycle, the reason in the header and at the end.
  const trajcal::test::ExecutorLog csv =
      trajcal::test::read_executor_log((log / "execute.csv").string());
  EXPECT_EQ(csv.stop_reason, "finished");
  EXPECT_EQ(csv.rows, cycles);
  EXPECT_TRUE(csv.has_end);
  EXPECT_EQ(csv.comments.count("end") ? csv.comments.at("end") : "", "finished");
}

TEST(CliExecute, BadInputIsOneErrorLineAndExitTwo) {
  const std::string base = "execute --robot seed-arm --plan ";
  expect_bad_input_result(run(base + write_plan("nan.csv", 0.5, 120, 2, "nan").string()), "joint3");
  expect_bad_input_result(run(base + write_plan("nan.csv", 0.5, 120, 2, "nan").string()),
                          "sample 120");
  expect_bad_input_result(run(base + write_plan("jump.csv", 0.5, 200, 0, "3.0").string()),
                          "joint1");
  expect_bad_input_result(run(base + (scratch() / "missing.csv").string()), "missing.csv");
  const fs::path drives = scratch() / "drives.yaml";
  std::ofstream(drives) << "bitrate: 1000000\nspeed: 3\n";
  expect_bad_input_result(run(base + write_plan("d.csv").string() + " --drives " + drives.string()),
                          "drives.yaml:2");
  expect_bad_input_result(run(base + write_plan("s.csv").string() + " --bus socketcan:can0"),
                          "socketcan:can0");
  const fs::path feedback = scratch() / "feedback.yaml";
  std::ofstream(feedback) << "bitrate: 1000000\ntorque_feedback: maybe\n";
  expect_bad_input_result(
      run(base + write_plan("f.csv").string() + " --drives " + feedback.string()),
      "feedback.yaml:2");
  const fs::path gears = scratch() / "gears.yaml";
  std::ofstream(gears) << "joints:\n  joint1: {gear_ratio: 100}\n";
  expect_bad_input_result(run(base + write_plan("g.csv").string() + " --drives " + gears.string()),
                          "gear_ratio");
}

// The JSON result says where the observer's torque came from and what the master saw.
TEST(CliExecute, JsonNamesTheObserverTorqueSourceAndTheMasterState) {
  const fs::path drives = scratch() / "model_torque.yaml";
  std::ofstream(drives) << "torque_feedback: false\n";
  const CliResult r = run("execute --robot seed-arm --plan " + write_plan("m.csv").string() +
                          " --bus sim --no-realtime --json --drives " + drives.string());
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["final_state"], j["master_state"]);
  EXPECT_TRUE(j["drives_state_known"].get<bool>());
  if (j["observer"]["enabled"].get<bool>()) {
    EXPECT_EQ(j["observer"]["torque"], "model");
  }
}

}  // namespace
