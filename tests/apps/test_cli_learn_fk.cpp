// End-to-end tests of `trajcal learn-fk`: the files it writes (network.json, report.json), the
// JSON report, progress lines of the hidden-size search, the hybrid on a perturbed seed-arm, and
// the bad-input contract (exit 2, one error line naming what is wrong). Small nets and few
// epochs keep each run well under a few seconds.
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
  return trajcal::test::cli_scratch_dir("cli_learn_fk_test");
}

CliResult run(const std::string& args) {
  return trajcal::test::run_cli(TRAJCAL_BINARY, args, scratch());
}

nlohmann::json json_of(const CliResult& r) {
  EXPECT_EQ(r.code, 0) << r.err;
  return nlohmann::json::parse(r.out);
}

nlohmann::json read_json(const fs::path& p) {
  std::ifstream in(p);
  return nlohmann::json::parse(in);
}

// seed-arm with errors of 0.5-1 mm on the lengths and 0.1-0.4 deg on the angles and offsets of
// the rows that move the wrist centre (examples/robots/seed-arm.yaml otherwise).
std::string perturbed_seed_arm() {
  const fs::path p = scratch() / "seed-arm-perturbed.yaml";
  std::ofstream(p) << R"(name: seed-arm-perturbed
dh:
  convention: standard
  angle_unit: deg
  base_link: base
  joints:
    - {name: joint1, link: link1, type: revolute, theta: 90.3, d: 0.3408, a: 0.0005, alpha: 90.2, lower: -170, upper: 170, velocity: 98, effort: 176}
    - {name: joint2, link: link2, type: revolute, theta: -0.2, d: 0.0005, a: -0.0007, alpha: -89.9, lower: -120, upper: 120, velocity: 98, effort: 176}
    - {name: joint3, link: link3, type: revolute, theta: 0.25, d: 0.399, a: 0.0006, alpha: 89.85, lower: -170, upper: 170, velocity: 100, effort: 110}
    - {name: joint4, link: link4, type: revolute, theta: 89.6, d: 0.0006, a: 0.0009, alpha: 90.3, lower: -120, upper: 120, velocity: 130, effort: 110}
    - {name: joint5, link: link5, type: revolute, theta: 0.1, d: 0.401, a: 0.0, alpha: -90.2, lower: -170, upper: 170, velocity: 140, effort: 110}
    - {name: joint6, link: link6, type: revolute, theta: 0, d: 0.0, a: 0.0, alpha: 90.1, lower: -120, upper: 120, velocity: 180, effort: 40}
    - {name: joint7, link: link7, type: revolute, theta: 0, d: 0.0, a: 0.0, alpha: 0, lower: -175, upper: 175, velocity: 180, effort: 40}
chains:
  arm: base -> link7
)";
  return p.string();
}

TEST(CliLearnFk, WritesTheNetworkAndTheReport) {
  const fs::path out = scratch() / "pure";
  const nlohmann::json r = json_of(
      run("learn-fk --robot seed-arm --joints 3 --range 0.2 --samples 400 --hidden 6 --epochs 150 "
          "--seed 3 --json --out " +
          out.string()));
  EXPECT_EQ(r["robot"], "seed-arm");
  EXPECT_EQ(r["chain"]["tip"], "link7");
  EXPECT_EQ(r["inputs"], (nlohmann::json{"joint1", "joint2", "joint3"}));
  EXPECT_EQ(r["fixed_joints"]["joint4"], 0.0);
  EXPECT_EQ(r["model"], "pure");
  EXPECT_EQ(r["samples"]["train"], 400);
  EXPECT_EQ(r["pure"]["hidden"], 6);
  EXPECT_EQ(r["pure"]["weights"], 45);
  EXPECT_EQ(r["pure"]["candidates"].size(), 1u);
  const nlohmann::json& acc = r["pure"]["accuracy"];
  EXPECT_EQ(acc["samples"], 500);
  EXPECT_GT(acc["position_mean_mm"].get<double>(), 0.0);
  EXPECT_LT(acc["position_mean_mm"].get<double>(), 20.0);
  EXPECT_GE(acc["position_max_mm"].get<double>(), acc["position_rmse_mm"].get<double>());
  EXPECT_GE(acc["position_rmse_mm"].get<double>(), acc["position_mean_mm"].get<double>());
  EXPECT_GT(r["timing"]["learned_fk_ns"].get<double>(), 0.0);
  EXPECT_GT(r["timing"]["analytic_fk_ns"].get<double>(), 0.0);
  EXPECT_FALSE(r.contains("hybrid"));
  // The files: the report is what was printed; the network has the documented layout.
  EXPECT_EQ(read_json(out / "report.json"), r);
  const nlohmann::json net = read_json(out / "network.json");
  EXPECT_EQ(net["format"], "trajcal-learned-fk");
  EXPECT_EQ(net["kind"], "pure");
  EXPECT_EQ(net["input_joints"], (nlohmann::json{0, 1, 2}));
  EXPECT_EQ(net["network"]["hidden"], 6);
  EXPECT_EQ(net["network"]["W1"].size(), 6u);
  EXPECT_EQ(net["network"]["W1"][0].size(), 3u);
  EXPECT_EQ(net["network"]["W2"].size(), 3u);
  EXPECT_EQ(net["network"]["inputs"][0]["unit"], "rad");
  EXPECT_EQ(net["network"]["outputs"][2]["name"], "z");
  EXPECT_EQ(net["network"]["outputs"][2]["unit"], "m");
  for (const auto& entry : fs::directory_iterator(out))  // no temp files left behind
    EXPECT_NE(entry.path().filename().string()[0], '.') << entry.path();
}

TEST(CliLearnFk, HiddenSearchReportsProgressAndStaysInTheDesignRange) {
  const fs::path out = scratch() / "search";
  const CliResult res = run(
      "learn-fk --robot seed-arm --joints 3 --range 0.2 --samples 300 --epochs 15 --json --out " +
      out.string());
  const nlohmann::json r = json_of(res);
  EXPECT_EQ(r["hidden_range"], (nlohmann::json{3, 12}));  // floor(sqrt(3 + 3)) + 1 .. + 10
  // 300 samples give 5 per weight up to hidden 8 (59 weights): 9..12 are skipped.
  EXPECT_EQ(r["skipped_hidden"], (nlohmann::json{9, 10, 11, 12}));
  const nlohmann::json& c = r["pure"]["candidates"];
  ASSERT_EQ(c.size(), 6u);
  EXPECT_EQ(c[0]["hidden"], 3);
  const int chosen = r["pure"]["hidden"];
  EXPECT_GE(chosen, 3);
  EXPECT_LE(chosen, 8);
  for (const auto& cand : c)
    EXPECT_GE(cand["validation_mse"].get<double>(), r["pure"]["validation_mse"].get<double>());
  size_t progress = 0;
  for (size_t at = 0; (at = res.err.find("learn-fk: pure hidden", at)) != std::string::npos; ++at)
    ++progress;
  EXPECT_EQ(progress, 6u) << res.err;
  EXPECT_NE(res.err.find("warning: hidden sizes 9..12 skipped"), std::string::npos) << res.err;
}

TEST(CliLearnFk, HybridBeatsThePureNetworkOnAPerturbedRobot) {
  const fs::path out = scratch() / "hybrid";
  const CliResult res =
      run("learn-fk --robot seed-arm --range 0.25 --samples 300 --hidden 6 --epochs 200 "
          "--hybrid-truth " +
          perturbed_seed_arm() + " --out " + out.string());
  ASSERT_EQ(res.code, 0) << res.err;
  EXPECT_NE(res.out.find("hybrid: analytic FK + learned residual"), std::string::npos) << res.out;
  EXPECT_NE(res.out.find("evaluation: learned"), std::string::npos) << res.out;
  const nlohmann::json r = read_json(out / "report.json");
  EXPECT_EQ(r["model"], "hybrid");
  EXPECT_EQ(r["inputs"], (nlohmann::json{"joint1", "joint2", "joint3", "joint4"}));
  const double analytic = r["analytic_vs_truth"]["position_mean_mm"];
  const double pure = r["pure"]["accuracy"]["position_mean_mm"];
  const double hybrid = r["hybrid"]["accuracy"]["position_mean_mm"];
  EXPECT_GT(analytic, 2.0);
  EXPECT_LT(hybrid, 0.3 * analytic);
  EXPECT_LT(hybrid, 0.1 * pure);
  EXPECT_EQ(r["hybrid"]["truth_robot"], "seed-arm-perturbed");
  const nlohmann::json net = read_json(out / "network.json");
  EXPECT_EQ(net["kind"], "hybrid");
  EXPECT_EQ(net["network"]["outputs"][0]["name"], "dx");
}

TEST(CliLearnFk, BadInputIsOneErrorLine) {
  const std::string out = " --out " + (scratch() / "bad").string();
  expect_bad_input_result(run("learn-fk --robot seed-arm --chain nowhere" + out), "no chain");
  expect_bad_input_result(run("learn-fk --robot seed-arm --hidden 0" + out), "--hidden");
  expect_bad_input_result(run("learn-fk --robot seed-arm --hidden lots" + out), "--hidden");
  expect_bad_input_result(run("learn-fk --robot seed-arm --samples 50" + out), "too few");
  expect_bad_input_result(run("learn-fk --robot seed-arm --hidden 12 --samples 400" + out),
                          "99 weights");
  expect_bad_input_result(run("learn-fk --robot seed-arm --joints 8" + out), "--joints");
  expect_bad_input_result(run("learn-fk --robot seed-arm --range 2" + out), "--range");
  expect_bad_input_result(
      run("learn-fk --robot seed-arm --samples 300 --hybrid-truth two-link-arm" + out),
      "--hybrid-truth");
  expect_bad_input_result(run("learn-fk --robot no-such-robot" + out), "no-such-robot");
  expect_bad_input_result(run("learn-fk --robot seed-arm"), "--out");
  EXPECT_FALSE(fs::exists(scratch() / "bad" / "network.json"));
}

}  // namespace
