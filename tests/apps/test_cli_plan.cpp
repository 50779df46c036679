// End-to-end tests of `trajcal plan` and `trajcal batch`: exit codes (0 solved, 1 not solved,
// 2 bad input), --json printing exactly one object, outputs on disk, and a batch with a failing
// job whose neighbours still solve, merged results and resume.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <string>

#include "tests/support/test_support.hpp"

#include "tests/support/cli_process.hpp"

namespace fs = std::filesystem;

namespace {

using Result = trajcal::test::CliResult;
using trajcal::test::count_lines;

std::string read_file(const fs::path& p) {
  return trajcal::test::read_text_file(p);
}

// One folder per test process, removed at exit.
struct ScratchDir {
  fs::path path;
  ScratchDir() {
    path = fs::temp_directory_path() / ("trajcal_cli_plan_test_" + std::to_string(::getpid()));
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~ScratchDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
};

fs::path scratch_dir() {
  static const ScratchDir dir;
  return dir.path;
}

Result run(const std::string& args) {
  return trajcal::test::run_cli(TRAJCAL_BINARY, args, scratch_dir());
}

std::string write(const std::string& name, const std::string& text) {
  const fs::path p = scratch_dir() / name;
  fs::create_directories(p.parent_path());
  std::ofstream(p) << text;
  return p.string();
}

std::string pharmacy() {
  return trajcal::test::examples_file("scenes/pharmacy.yaml");
}

// A quick joint-space job (both arms, ready -> home) and one whose goal is in collision (a box
// where the left tool is in `home`).
std::string good_job(const std::string& name) {
  return write(name + ".yaml", "name: " + name + "\nscene: " + pharmacy() +
                                   "\ngroup: both_arms\nstart: ready\ngoal: home\n");
}

std::string bad_job(const std::string& name) {
  write("blocked_scene.yaml",
        "objects:\n  - {id: block, box: [0.1, 0.1, 0.1], xyz: [0.5, 0.2, 1.3]}\n");
  return write(name + ".yaml", "name: " + name +
                                   "\nscene: blocked_scene.yaml\ngroup: both_arms\nstart: ready\n"
                                   "goal: home\n");
}

void expect_bad_input(const std::string& args, const std::string& needle) {
  SCOPED_TRACE(args);
  trajcal::test::expect_bad_input_result(run(args), needle);
}

}  // namespace

TEST(CliPlan, HelpListsPlanAndBatch) {
  const Result r = run("--help");
  EXPECT_EQ(r.code, 0);
  EXPECT_NE(r.out.find("plan"), std::string::npos);
  EXPECT_NE(r.out.find("batch"), std::string::npos);
}

TEST(CliPlan, SolvedJobPrintsSummaryAndWritesTrajectory) {
  const std::string job = good_job("park_test");
  const fs::path out = scratch_dir() / "plan_out";
  const Result r = run("plan " + job + " --out " + out.string());
  EXPECT_EQ(r.code, 0) << r.out << r.err;
  EXPECT_NE(r.out.find("park_test: solved"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("trajectory"), std::string::npos) << r.out;
  EXPECT_TRUE(fs::exists(out / "park_test.csv"));
  EXPECT_TRUE(fs::exists(out / "park_test.json"));
  const std::string csv = read_file(out / "park_test.csv");
  EXPECT_EQ(csv.rfind("t,left_joint1,", 0), 0u) << csv.substr(0, 80);
}

TEST(CliPlan, JsonIsExactlyOneObject) {
  const std::string job = trajcal::test::examples_file("jobs/reach_vial.yaml");
  const fs::path out = scratch_dir() / "plan_json";
  const Result r = run("plan " + job + " --out " + out.string() + " --json");
  EXPECT_EQ(r.code, 0) << r.err;
  nlohmann::json j;
  ASSERT_NO_THROW(j = nlohmann::json::parse(r.out)) << r.out;
  ASSERT_TRUE(j.is_object());
  EXPECT_EQ(j.at("status"), "solved");
  EXPECT_EQ(j.at("name"), "reach_vial");
  EXPECT_EQ(j.at("trajectory"), "reach_vial.csv");
  EXPECT_GT(j.at("duration_s").get<double>(), 0.0);
  EXPECT_TRUE(fs::exists(out / "reach_vial.csv"));
}

TEST(CliPlan, UnsolvedJobExitsOneWithoutTrajectory) {
  const std::string job = bad_job("blocked");
  const fs::path out = scratch_dir() / "plan_bad";
  const Result r = run("plan " + job + " --out " + out.string());
  EXPECT_EQ(r.code, 1) << r.out << r.err;
  EXPECT_NE(r.out.find("invalid_goal"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(out / "blocked.csv"));
  EXPECT_TRUE(fs::exists(out / "blocked.json"));
  const Result rj = run("plan " + job + " --out " + out.string() + " --json");
  EXPECT_EQ(rj.code, 1);
  nlohmann::json j;
  ASSERT_NO_THROW(j = nlohmann::json::parse(rj.out)) << rj.out;
  EXPECT_EQ(j.at("status"), "invalid_goal");
}

TEST(CliPlan, BadInputExitsTwo) {
  const std::string out = (scratch_dir() / "plan_err").string();
  const std::string typo =
      write("typo.yaml", "start: ready\ngoal: home\nplaner: {time_limit: 1}\n");
  expect_bad_input("plan " + typo + " --out " + out, typo + ":3: unknown key 'planer'");
  const std::string counts = write("counts.yaml", "group: left_arm\nstart: [0, 0]\ngoal: home\n");
  expect_bad_input("plan " + counts + " --out " + out, counts + ":2: start has 2 values");
  expect_bad_input("plan " + (scratch_dir() / "missing.yaml").string() + " --out " + out,
                   "no such job file");
  expect_bad_input("plan " + typo, "--out");
}

TEST(CliPlan, BatchRunsEveryJobResumesAndSummarises) {
  const std::string a = good_job("batch_a");
  const std::string b = bad_job("batch_b");
  const std::string manifest =
      write("batch_manifest.yaml",
            "defaults:\n  planner: {time_limit: 0.5}\n  smoothing: {velocity_scale: 0.6}\njobs:\n"
            "  - " +
                a + "\n  - {file: " + b + ", name: batch_b}\n  - {file: " +
                trajcal::test::examples_file("jobs/reach_vial.yaml") + ", name: vial}\n");
  const fs::path out = scratch_dir() / "batch_out";
  fs::remove_all(out);
  const Result r = run("batch " + manifest + " --out " + out.string() + " --threads 2");
  EXPECT_EQ(r.code, 1) << r.out << r.err;  // one job failed
  for (const char* name : {"batch_a", "batch_b", "vial"})
    EXPECT_NE(r.out.find(name), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("invalid_goal"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("planning ms"), std::string::npos) << r.out;
  const std::string jsonl = read_file(out / "results.jsonl");
  ASSERT_EQ(count_lines(jsonl), 3) << jsonl;
  std::map<std::string, std::string> status;
  std::stringstream lines(jsonl);
  for (std::string line; std::getline(lines, line);) {
    const nlohmann::json j = nlohmann::json::parse(line);
    status[j.at("name")] = j.at("status");
    if (j.at("status") == "solved") {
      // The manifest's default where the job sets none (reach_vial sets its own 1.0 s).
      EXPECT_DOUBLE_EQ(j.at("result").at("time_limit_s").get<double>(),
                       j.at("name") == "vial" ? 1.0 : 0.5);
      EXPECT_TRUE(fs::exists(out / "trajectories" / (j.at("name").get<std::string>() + ".csv")));
    }
  }
  EXPECT_EQ(status["batch_a"], "solved");
  EXPECT_EQ(status["vial"], "solved");
  EXPECT_EQ(status["batch_b"], "invalid_goal");
  EXPECT_FALSE(fs::exists(out / "trajectories" / "batch_b.csv"));
  EXPECT_TRUE(fs::exists(out / "trajectories" / "batch_b.json"));

  // Rerun: every job already has a result and is skipped; --json is one object.
  const Result again = run("batch " + manifest + " --out " + out.string() + " --json");
  EXPECT_EQ(again.code, 1);
  nlohmann::json j;
  ASSERT_NO_THROW(j = nlohmann::json::parse(again.out)) << again.out;
  ASSERT_TRUE(j.is_object());
  EXPECT_EQ(j.at("skipped"), 3);
  EXPECT_EQ(j.at("completed"), 0);
  EXPECT_EQ(j.at("succeeded"), 2);
  EXPECT_EQ(j.at("jobs").size(), 3u);

  const Result fresh =
      run("batch " + manifest + " --out " + out.string() + " --no-resume --json --threads 1");
  ASSERT_NO_THROW(j = nlohmann::json::parse(fresh.out)) << fresh.out;
  EXPECT_EQ(j.at("completed"), 3);
  EXPECT_EQ(count_lines(read_file(out / "results.jsonl")), 3);
}

TEST(CliPlan, BatchAllSolvedExitsZero) {
  const std::string manifest = write("ok_manifest.yaml", "jobs:\n  - " + good_job("only_a") + "\n");
  const fs::path out = scratch_dir() / "batch_ok";
  const Result r = run("batch " + manifest + " --out " + out.string());
  EXPECT_EQ(r.code, 0) << r.out << r.err;
  EXPECT_NE(r.out.find("1 solved, 0 failed"), std::string::npos) << r.out;
}

TEST(CliPlan, BatchBadManifestExitsTwo) {
  const std::string out = (scratch_dir() / "batch_err").string();
  const std::string job = good_job("m_job");
  const std::string typo = write("typo_manifest.yaml", "jobz:\n  - " + job + "\n");
  expect_bad_input("batch " + typo + " --out " + out, "typo_manifest.yaml");
  const std::string defaults =
      write("bad_defaults.yaml", "defaults:\n  planner: {time_limt: 1}\njobs:\n  - " + job + "\n");
  expect_bad_input("batch " + defaults + " --out " + out, "time_limt");
  expect_bad_input("batch " + (scratch_dir() / "none.yaml").string() + " --out " + out,
                   "none.yaml");
}

// `trajcal mbm` on a few shipped MotionBenchMaker problems (skipped without ../shared) and
// `trajcal srdf` on the bundled robot.
TEST(CliMbm, RunsShippedProblemsBesideTheBaselineAndPrintsOneJsonObject) {
  const auto urdf = trajcal::test::shared_file("robots/baxter/baxter_spherized.urdf");
  const auto srdf = trajcal::test::shared_file("robots/baxter/baxter.srdf");
  const auto archive = trajcal::test::shared_file("benchmarks/mbm-baxter/problems.tar.bz2");
  if (!urdf || !srdf || !archive)
    GTEST_SKIP() << "needs ../shared Baxter robot and MBM problems (" << trajcal::test::shared_dir()
                 << ")";
  const Result r = run("mbm --robot " + *urdf + " --srdf " + *srdf + " " + *archive +
                       " --set easy --limit 2 --time-limit 0.5 --json");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);  // exactly one object
  for (const char* side : {"ours", "baseline"})
    for (const char* key : {"solved", "total", "success_rate", "median_ms", "p95_ms", "mean_ms"})
      EXPECT_TRUE(j[side].contains(key)) << side << "." << key;
  EXPECT_TRUE(j.contains("speedup_median"));
  EXPECT_EQ(j["problems"].get<int>(), 2);
  EXPECT_EQ(j["per_problem"].size(), 2u);
  EXPECT_TRUE(j["decompose"].get<bool>());
  EXPECT_LE(j["ours"]["solved_arm_by_arm"].get<int>(), j["ours"]["solved"].get<int>());
  for (const auto& row : j["per_problem"]) {
    if (row.contains("ours_ms")) {
      EXPECT_TRUE(row.contains("strategy")) << row.dump();
    }
  }
  // --smooth: every solved path smoothed, within the limits and verified.
  const Result smooth = run("mbm --robot " + *urdf + " --srdf " + *srdf + " " + *archive +
                            " --set easy --limit 2 --time-limit 0.5 --no-baseline --smooth --json");
  ASSERT_EQ(smooth.code, 0) << smooth.err;
  const auto sm = nlohmann::json::parse(smooth.out);
  const auto& s = sm["ours"]["smoothing"];
  EXPECT_EQ(s["smoothed"].get<int>() + s["failed"].get<int>(), sm["ours"]["solved"].get<int>());
  EXPECT_EQ(s["failed"].get<int>(), 0) << s.dump();
  if (s["smoothed"].get<int>() > 0) {
    EXPECT_GT(s["max_velocity_ratio"].get<double>(), 0.0);
    EXPECT_LE(s["max_velocity_ratio"].get<double>(), 1.02 * s["velocity_scale"].get<double>());
    EXPECT_LE(s["max_acceleration_ratio"].get<double>(), 1.05);
    EXPECT_GT(s["min_clearance_m"].get<double>(), 0.0);
  }
  // --no-decompose: the whole group only.
  const Result whole =
      run("mbm --robot " + *urdf + " --srdf " + *srdf + " " + *archive +
          " --set easy --limit 1 --time-limit 0.5 --no-baseline --no-decompose --json");
  ASSERT_EQ(whole.code, 0) << whole.err;
  const auto w = nlohmann::json::parse(whole.out);
  EXPECT_FALSE(w["decompose"].get<bool>());
  EXPECT_EQ(w["ours"]["solved_arm_by_arm"].get<int>(), 0);
  for (const auto& row : w["per_problem"]) {
    if (row.contains("strategy")) {
      EXPECT_EQ(row["strategy"], "whole group");
    }
  }
}

TEST(CliMbm, BadInputExitsTwoWithOneLine) {
  const Result missing = run("mbm --robot medarm /nonexistent/problems --no-baseline");
  EXPECT_EQ(missing.code, 2);
  EXPECT_NE(missing.err.find("/nonexistent/problems"), std::string::npos) << missing.err;
  const Result empty = run("mbm --robot medarm " + scratch_dir().string() + " --no-baseline");
  EXPECT_EQ(empty.code, 2);
  EXPECT_NE(empty.err.find("no MotionBenchMaker problems"), std::string::npos) << empty.err;
  const std::string garbage = write("garbage/problems.tar.bz2", "not an archive\n");
  const Result bad = run("mbm --robot medarm " + garbage + " --no-baseline");
  EXPECT_EQ(bad.code, 2);
  EXPECT_EQ(count_lines(bad.err), 1) << bad.err;
  EXPECT_NE(bad.err.find("cannot unpack"), std::string::npos) << bad.err;
}

TEST(CliSrdf, GeneratesDisabledPairsForABundledRobot) {
  const fs::path out = scratch_dir() / "medarm_generated.srdf";
  const Result r = run("srdf --robot medarm --samples 100 --out " + out.string());
  ASSERT_EQ(r.code, 0) << r.err;
  const std::string xml = read_file(out);
  EXPECT_NE(xml.find("<disable_collisions"), std::string::npos);
  EXPECT_NE(xml.find("reason=\"Adjacent\""), std::string::npos);
  EXPECT_NE(r.err.find("disabled pairs"), std::string::npos) << r.err;
}

// The same `trajcal batch` command under a two-rank mpirun splits the jobs and merges them.
TEST(CliBatch, UnderMpirunTheRanksShareTheJobsAndOneMergeHasThemAll) {
  if (std::system("command -v mpirun >/dev/null 2>&1") != 0) GTEST_SKIP() << "mpirun not on PATH";
  const fs::path out = scratch_dir() / "mpi_demo";
  const std::string manifest = trajcal::test::examples_file("jobs/demo.yaml");
  // detect_leaks=0: in the sanitizer build, Open MPI's own allocations (from components it has
  // dlclosed by exit, so no suppression can name them) would fail the ranks. No effect otherwise.
  const std::string cmd =
      "ASAN_OPTIONS=detect_leaks=0 timeout 120 mpirun -x ASAN_OPTIONS --oversubscribe "
      "--allow-run-as-root -np 2 " +
      std::string(TRAJCAL_BINARY) + " batch " + manifest + " --out " + out.string() +
      " >/dev/null 2>&1 </dev/null";
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  const std::string jsonl = read_file(out / "results.jsonl");
  ASSERT_EQ(count_lines(jsonl), 7) << jsonl;
  std::set<int> ranks;
  std::set<std::string> names;
  std::istringstream lines(jsonl);
  for (std::string line; std::getline(lines, line);) {
    const auto j = nlohmann::json::parse(line);
    ranks.insert(j["rank"].get<int>());
    names.insert(j["name"].get<std::string>());
    EXPECT_EQ(j["status"], "solved") << line;
  }
  EXPECT_EQ(ranks, (std::set<int>{0, 1}));
  EXPECT_EQ(names.size(), 7u);  // every job exactly once
}
