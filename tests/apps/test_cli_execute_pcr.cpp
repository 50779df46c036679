// End-to-end tests of `trajcal execute --robot pcr` (the PCR path: ODRI boards, commander,
// controllers) against the simulated robot: dry run, a run to the end with its JSON, log and
// candump, Ctrl-C as a controlled stop, and the bad-input contract (exit 2, one error line).
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "tests/support/cli_process.hpp"
#include "tests/support/executor_log.hpp"

namespace fs = std::filesystem;

namespace {

using trajcal::test::CliResult;
using trajcal::test::expect_bad_input_result;

const fs::path& scratch() {
  return trajcal::test::cli_scratch_dir("cli_execute_pcr_test");
}

CliResult run(const std::string& args, const std::string& prefix = "") {
  return trajcal::test::run_cli(prefix + TRAJCAL_BINARY, args + " --no-realtime", scratch());
}

fs::path example(const std::string& name) {
  // tests/apps/<this file> -> the source tree's examples/.
  return fs::path(__FILE__).parent_path().parent_path().parent_path() / "examples" /
         "trajectories" / name;
}

// A short x,y line (11 waypoints, 0.2 s apart); waypoint `bad` replaced by `bad_text`.
fs::path write_reference(const std::string& name, int bad = -1, const std::string& bad_text = "") {
  const fs::path p = scratch() / name;
  std::ofstream out(p);
  out << "x,y\n";
  for (int k = 0; k <= 10; ++k) {
    if (k == bad)
      out << bad_text << "\n";
    else
      out << 0.20 + 0.01 * k << ",0.30\n";
  }
  return p;
}

TEST(CliExecutePcr, DryRunValidatesTheBundledReferenceAndEnablesNothing) {
  const CliResult r =
      run("execute --robot pcr --plan " + example("pcr_sine.csv").string() + " --dry-run");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("41 waypoints"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("valid"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("bus load"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("nothing was enabled"), std::string::npos) << r.out;
  const CliResult j = run("execute --robot pcr --plan circle --dry-run --json");
  ASSERT_EQ(j.code, 0) << j.err;
  const nlohmann::json json = nlohmann::json::parse(j.out);
  EXPECT_EQ(json["kind"], "pcr");
  EXPECT_EQ(json["waypoints"], 50);
  EXPECT_TRUE(json["dry_run"].get<bool>());
}

TEST(CliExecutePcr, SimulatedRobotTracksTheReferenceWithACompleteLog) {
  const fs::path log = scratch() / "log";
  const CliResult r =
      run("execute --robot pcr --plan " + write_reference("line.csv").string() +
          " --bus sim --controller model --log " + log.string() + " --candump --json");
  ASSERT_EQ(r.code, 0) << r.err << r.out;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  EXPECT_TRUE(j["finished"].get<bool>());
  EXPECT_EQ(j["result"], "finished");
  EXPECT_EQ(j["controller"], "model");
  EXPECT_EQ(j["final_state"], "stopped");
  EXPECT_EQ(j["commander_termination"], "tracking finished");
  EXPECT_LT(j["tracking"]["rmse_m"].get<double>(), 0.005);
  EXPECT_NEAR(j["tracking_cycles"].get<long>(), 2000, 5);
  EXPECT_GE(j["transitions"].size(), 3u);
  ASSERT_TRUE(j.contains("period_error_us"));
  EXPECT_TRUE(j["period_error_us"].contains("p99"));
  EXPECT_GE(j["deadline_misses"].get<long>(), 0);
  const long cycles = j["cycles"].get<long>();
  // One row per cycle, the reason in the header and at the end.
  const trajcal::test::ExecutorLog csv =
      trajcal::test::read_executor_log((log / "execute.csv").string());
  EXPECT_EQ(csv.stop_reason, "finished");
  EXPECT_EQ(csv.rows, cycles);
  EXPECT_TRUE(csv.has_end);
  EXPECT_EQ(csv.comments.count("end") ? csv.comments.at("end") : "", "finished");
  ASSERT_TRUE(fs::exists(log / "execute.candump.log"));
  // The ODRI start sequence is in the candump log: enable system (000#00000001 00000001).
  const std::string candump = trajcal::test::read_text_file(log / "execute.candump.log");
  EXPECT_NE(candump.find(" 000#0000000100000001"), std::string::npos);
  EXPECT_NE(candump.find(" 005#"), std::string::npos);  // current references
}

TEST(CliExecutePcr, CtrlCIsAControlledStop) {
  const fs::path log = scratch() / "sigint";
  // SIGINT after 2.5 s of wall time: the 1 kHz loop is paced, the robot is moving to the start.
  const CliResult r =
      run("execute --robot pcr --plan circle --bus sim --log " + log.string() + " --json",
          "timeout --preserve-status -s INT 2.5 ");
  ASSERT_EQ(r.code, 1) << r.err << r.out;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["result"], "operator-stop");
  EXPECT_EQ(j["final_state"], "stopped");
  EXPECT_FALSE(j["finished"].get<bool>());
  const std::string text = trajcal::test::read_text_file(log / "execute.csv");
  EXPECT_NE(text.find("# stop_reason: operator-stop"), std::string::npos);
  EXPECT_NE(text.find("# end: operator-stop"), std::string::npos);
}

TEST(CliExecutePcr, BadInputIsOneErrorLineAndExitTwo) {
  const std::string base = "execute --robot pcr --plan ";
  expect_bad_input_result(run(base + write_reference("nan.csv", 4, "0.24,nan").string()),
                          "nan.csv:6");
  expect_bad_input_result(run(base + write_reference("far.csv", 6, "0.25,0.9").string()),
                          "far.csv:8");
  expect_bad_input_result(run(base + write_reference("far.csv", 6, "0.25,0.9").string()),
                          "unreachable");
  expect_bad_input_result(run(base + write_reference("jump.csv", 10, "0.5,0.3").string()),
                          "discontinuous");
  expect_bad_input_result(run(base + (scratch() / "missing.csv").string()), "missing.csv");
  expect_bad_input_result(run(base + "circle --controller fuzzy"), "fuzzy");
  expect_bad_input_result(run(base + "spiral"), "spiral");
  expect_bad_input_result(run(base + "circle --drives x.yaml"), "--drives");
  // A real bus: the bus-budget warning (one ODRI board at 1 kHz is ~81 %) comes first, then the
  // error of the transport that cannot open; exit 2, nothing on stdout.
  const CliResult socketcan = run(base + "circle --bus socketcan:can0");
  EXPECT_EQ(socketcan.code, 2);
  EXPECT_EQ(socketcan.out, "");
  EXPECT_NE(socketcan.err.find("trajcal: error: socketcan:can0"), std::string::npos)
      << socketcan.err;
  expect_bad_input_result(run("execute --robot seed-arm --plan " +
                              write_reference("arm.csv").string() + " --controller pid"),
                          "--controller");
}

}  // namespace
