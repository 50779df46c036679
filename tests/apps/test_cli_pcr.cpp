// End-to-end tests of `trajcal pcr ik | fk | track`: JSON contents, agreement between the
// commands, the bad-input contract (exit 2, one error line naming what and where), logs.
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

const fs::path& scratch_path() { return trajcal::test::cli_scratch_dir("cli_pcr_test"); }

CliResult run(const std::string& args) {
  return trajcal::test::run_cli(TRAJCAL_BINARY, args, scratch_path());
}

nlohmann::json json_of(const CliResult& r) {
  EXPECT_EQ(r.code, 0) << r.err;
  return nlohmann::json::parse(r.out);
}

TEST(CliPcr, IkThenFkReturnsTheTargetWithBothModels) {
  const nlohmann::json ik = json_of(run("pcr ik --robot pcr --x 0.31 --y 0.22 --json"));
  EXPECT_EQ(ik["status"], "success");
  const std::vector<double> q = ik["motor_angle_rad"];
  ASSERT_EQ(q.size(), 2u);
  EXPECT_LT(q[0], 0.0);  // default bend sides: the arms bulge outward
  EXPECT_GT(q[1], 0.0);
  char qs[128];
  std::snprintf(qs, sizeof qs, "\"%.17g %.17g\"", q[0], q[1]);
  for (const char* model : {"cc", "rod"}) {
    SCOPED_TRACE(model);
    const nlohmann::json fk =
        json_of(run(std::string("pcr fk --robot pcr --json --model ") + model + " --q " + qs));
    EXPECT_NEAR(fk["ee_m"][0].get<double>(), 0.31, 1e-8);
    EXPECT_NEAR(fk["ee_m"][1].get<double>(), 0.22, 1e-8);
  }
  // Under a load the rod model's EE moves; the CC model has no loads.
  const nlohmann::json loaded = json_of(
      run(std::string("pcr fk --robot pcr --json --model rod --load \"0.02 0\" --q ") + qs));
  EXPECT_GT(loaded["ee_m"][0].get<double>(), 0.31 + 1e-4);
  expect_bad_input_result(run(std::string("pcr fk --robot pcr --load \"1 0\" --q ") + qs),
                          "--load");
}

TEST(CliPcr, IkReportsUnreachableTargetsAndBadInput) {
  expect_bad_input_result(run("pcr ik --robot pcr --x 0.25 --y 0.9"), "beyond the arm length");
  expect_bad_input_result(run("pcr ik --robot pcr --x 0.55 --y -0.14"), "arm 1");
  expect_bad_input_result(run("pcr ik --robot pcr --x nan --y 0.2"), "--x");
  expect_bad_input_result(run("pcr ik --robot pcr --x 0.2 --y 0.2 --bend \"1\""), "--bend");
  expect_bad_input_result(run("pcr ik --robot no-such-robot --x 0.2 --y 0.2"), "no-such-robot");
}

TEST(CliPcr, FkRejectsWrongCountsAndAnglesBeyondTheLimit) {
  expect_bad_input_result(run("pcr fk --robot pcr --q \"1 2 3\""), "expected 2 values");
  expect_bad_input_result(run("pcr fk --robot pcr --q \"1e6 0\""), "beyond");
  expect_bad_input_result(run("pcr fk --robot pcr --q \"1 2\" --model spline"), "--model");
}

TEST(CliPcr, TrackPrintsTheTableAndWritesOneLogPerRun) {
  const fs::path logs = scratch_path() / "logs";
  const CliResult r =
      run("pcr track --robot pcr --traj hline --controller pid,model --period 0.1 "
          "--json --log " +
          logs.string());
  const nlohmann::json j = json_of(r);
  ASSERT_EQ(j["runs"].size(), 2u);
  for (const auto& run : j["runs"]) {
    SCOPED_TRACE(run["controller"].get<std::string>());
    EXPECT_TRUE(run["ok"].get<bool>());
    EXPECT_EQ(run["task"], "hline");
    EXPECT_GT(run["rmse_m"].get<double>(), 0.0);
    EXPECT_NEAR(run["reference_length_m"].get<double>(), 0.3, 1e-9);
    EXPECT_TRUE(fs::exists(run["log"].get<std::string>()));
  }
  EXPECT_LE(j["runs"][1]["rmse_m"].get<double>(), 0.005);  // ours: the model-based controller
  EXPECT_TRUE(fs::exists(logs / "hline_pid.csv"));
  EXPECT_TRUE(fs::exists(logs / "hline_model.csv"));
}

TEST(CliPcr, TrackRejectsReferencesThatLeaveTheWorkspace) {
  const fs::path csv = scratch_path() / "far.csv";
  std::ofstream(csv) << "x,y\n0.20,0.20\n0.25,0.30\n0.25,0.85\n0.30,0.30\n";
  const CliResult r = run("pcr track --robot pcr --controller pid --traj " + csv.string());
  expect_bad_input_result(r, "waypoint 2 (0.2500, 0.8500) is out of reach of arm 0");
  const fs::path bad = scratch_path() / "bad.csv";
  std::ofstream(bad) << "x,y\n0.20,0.20\n0.25,oops\n";
  expect_bad_input_result(run("pcr track --robot pcr --traj " + bad.string()), "bad.csv:3");
  expect_bad_input_result(run("pcr track --robot pcr --traj spiral"), "spiral");
  expect_bad_input_result(run("pcr track --robot pcr --traj hline --controller mpc"), "mpc");
}

}  // namespace
