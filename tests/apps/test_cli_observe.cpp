// End-to-end tests of `trajcal observe SCENARIO [--json] [--csv FILE]`: the metrics of every
// observer, the residual CSV, the bad-input contract (exit 2, one error line naming FILE:LINE).
#include <gtest/gtest.h>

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
  return trajcal::test::cli_scratch_dir("cli_observe_test");
}

CliResult run(const std::string& args) {
  return trajcal::test::run_cli(TRAJCAL_BINARY, args, scratch());
}

// The bundled Fig. 12 scenario, shortened: 2.5 s, the step at 1.5 s, 5 s of false-alarm run.
const char* kScenario = R"(name: short_collision
robot: two-link-arm
chain: arm
duration: 2.5
integrator: {rel_tol: 1.0e-6, abs_tol: 1.0e-8}
reference:
  type: sinusoid
  center: [0.3, 0.9]
  terms:
    - {amplitude: [0.3, 0.4], frequency: [0.25, 0.4], phase: [0, 0]}
controller: {type: pd-gravity, kp: [400, 200], kd: [40, 10], torque_limit: 50}
plant:
  friction: {coulomb: [0.5, 0.3], viscous: [0.2, 0.1], smoothing_velocity: 0.01}
model_error: {mass_scale: 1.1, friction_scale: 0.8}
sensors: {encoder_counts_per_rev: 131072, gear_ratio: 100, velocity: difference, torque_noise: 0.1}
events:
  - {type: torque, joint: 2, start: 1.5, duration: 0.5, torque: 5.0}
observers:
  - {kind: first-order}
  - {kind: second-order, name: eq18}
  - {kind: improved, name: eq20}
false_alarm: {duration: 5}
)";

std::string write(const std::string& name, const std::string& text) {
  const fs::path p = scratch() / name;
  std::ofstream(p) << text;
  return p.string();
}

TEST(CliObserve, JsonReportsEveryObserver) {
  const std::string file = write("short.yaml", kScenario);
  const CliResult r = run("observe " + file + " --json");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(r.err, "");
  const nlohmann::json j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["scenario"], "short_collision");
  EXPECT_EQ(j["joints"], (std::vector<std::string>{"joint1", "joint2"}));
  EXPECT_GT(j["simulation"]["real_time_factor"].get<double>(), 0.0);
  EXPECT_GT(j["simulation"]["counts"]["reinitialisations"].get<long>(), 2000);
  EXPECT_EQ(j["false_alarm_run"]["integrator"], "rk4");
  ASSERT_EQ(j["observers"].size(), 3u);
  for (const auto& o : j["observers"]) {
    SCOPED_TRACE(o["name"].get<std::string>());
    EXPECT_EQ(o["threshold_Nm"].size(), 2u);
    EXPECT_EQ(o["false_alarms"], 0);
    ASSERT_EQ(o["events"].size(), 1u);
    const auto& e = o["events"][0];
    EXPECT_TRUE(e["detected"].get<bool>());
    EXPECT_EQ(e["isolated_link"], "link2");
    EXPECT_DOUBLE_EQ(e["onset_s"].get<double>(), 1.5);
    for (const char* key : {"detection_delay_s", "peak_overshoot_percent", "settling_time_s",
                            "steady_state_error_Nm", "reference_torque_Nm"})
      EXPECT_TRUE(e.contains(key)) << key;
  }
  const auto& eq18 = j["observers"][1]["events"][0];
  const auto& eq20 = j["observers"][2]["events"][0];
  EXPECT_LE(eq20["detection_delay_s"].get<double>(), 0.005);
  EXPECT_LT(eq20["detection_delay_s"].get<double>(), eq18["detection_delay_s"].get<double>());
  EXPECT_LT(eq20["peak_overshoot_percent"].get<double>(),
            eq18["peak_overshoot_percent"].get<double>());
}

TEST(CliObserve, TableAndResidualCsv) {
  const std::string file = write("short_csv.yaml", kScenario);
  const fs::path csv = scratch() / "residuals.csv";
  const CliResult r = run("observe " + file + " --csv " + csv.string());
  ASSERT_EQ(r.code, 0) << r.err;
  for (const char* needle : {"observer first-order", "observer eq18", "observer eq20", "delay [ms]",
                             "real-time factor", "torque 5 N m on joint2"})
    EXPECT_NE(r.out.find(needle), std::string::npos) << needle << "\n" << r.out;
  ASSERT_TRUE(fs::exists(csv));
  EXPECT_FALSE(fs::exists(csv.string() + ".part"));
  std::ifstream in(csv);
  std::string header, line;
  std::getline(in, header);
  EXPECT_EQ(header.rfind("t,q_joint1,q_joint2,qd_joint1,qd_joint2,tau_joint1", 0), 0u) << header;
  for (const char* column : {",tau_ext_joint2", ",r_eq20_joint2", ",rc_eq18_joint1"})
    EXPECT_NE(header.find(column), std::string::npos) << column;
  long rows = 0;
  while (std::getline(in, line)) ++rows;
  EXPECT_EQ(rows, 2501);
}

TEST(CliObserve, BadInput) {
  expect_bad_input_result(run("observe " + (scratch() / "missing.yaml").string()),
                          "no such scenario file");
  std::string text = kScenario;
  text += "speed: 3\n";  // line 23
  const std::string bad = write("bad_key.yaml", text);
  expect_bad_input_result(run("observe " + bad), bad + ":23: unknown key 'speed'");
  std::string nan = kScenario;
  nan.replace(nan.find("duration: 2.5"), 13, "duration: .nan");
  const std::string bad_nan = write("bad_nan.yaml", nan);
  expect_bad_input_result(run("observe " + bad_nan), bad_nan + ":4: duration is not finite");
  std::string count = kScenario;
  count.replace(count.find("kp: [400, 200]"), 14, "kp: [400, 200, 1]");
  const std::string bad_count = write("bad_count.yaml", count);
  expect_bad_input_result(run("observe " + bad_count),
                          bad_count + ":11: controller.kp has 3 values");
  expect_bad_input_result(run("observe"), "scenario");
  const std::string ok = write("ok.yaml", kScenario);
  expect_bad_input_result(run("observe " + ok + " --csv " + (scratch() / "no/dir.csv").string()),
                          "cannot write");
}

}  // namespace
