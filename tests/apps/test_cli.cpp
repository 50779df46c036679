// End-to-end tests of the trajcal program: help, --json contracts, and every bad-input path
// (one "trajcal: error: ..." line on stderr, exit 2, nothing on stdout).
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "tests/support/cli_process.hpp"

namespace fs = std::filesystem;

namespace {

using Result = trajcal::test::CliResult;
using trajcal::test::count_lines;

fs::path scratch_dir() {
  static const fs::path dir = [] {
    fs::path d = fs::temp_directory_path() / ("trajcal_cli_test_" + std::to_string(::getpid()));
    fs::create_directories(d);
    return d;
  }();
  return dir;
}

Result run(const std::string& args) {
  return trajcal::test::run_cli(TRAJCAL_BINARY, args, scratch_dir());
}

fs::path write(const std::string& name, const std::string& text) {
  const fs::path p = scratch_dir() / name;
  std::ofstream(p) << text;
  return p;
}

// The bad-input contract: exit 2, nothing on stdout, exactly one error line naming `needle`.
void expect_bad_input(const std::string& args, const std::string& needle) {
  SCOPED_TRACE(args);
  trajcal::test::expect_bad_input_result(run(args), needle);
}

const char* kMedarmHome = "0 0 0 0 0 0 0 0 0 0 0 0 0 0 0";

}  // namespace

TEST(Cli, HelpListsCommands) {
  const Result r = run("--help");
  EXPECT_EQ(r.code, 0);
  for (const char* cmd : {"info", "fk", "robots"})
    EXPECT_NE(r.out.find(cmd), std::string::npos) << cmd;
  for (const char* cmd : {"info", "fk", "robots"}) {
    const Result h = run(std::string(cmd) + " --help");
    EXPECT_EQ(h.code, 0) << cmd;
    EXPECT_NE(h.out.find("--json"), std::string::npos) << cmd;
  }
}

TEST(Cli, NoCommandIsAnError) {
  const Result r = run("");
  EXPECT_EQ(r.code, 2);
  EXPECT_EQ(r.err.rfind("trajcal: error: ", 0), 0u) << r.err;
}

TEST(Cli, InfoJsonIsOneObject) {
  const Result r = run("info --robot medarm --json");
  ASSERT_EQ(r.code, 0) << r.err;
  const nlohmann::json j = nlohmann::json::parse(r.out);  // throws on trailing garbage
  ASSERT_TRUE(j.is_object());
  EXPECT_EQ(j["robot"], "medarm");
  EXPECT_EQ(j["kind"], "dual_arm");
  EXPECT_EQ(j["nq"], 15);
  EXPECT_EQ(j["joints"].size(), 15u);
  EXPECT_EQ(j["joints"][0]["name"], "torso_yaw");
  EXPECT_EQ(j["dual_arm"]["shared_joints"], nlohmann::json::array({"torso_yaw"}));
  EXPECT_GE(j["chains"].size(), 2u);
}

TEST(Cli, InfoText) {
  const Result r = run("info --robot seed-arm");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("joint7"), std::string::npos);
  EXPECT_NE(r.out.find("arm"), std::string::npos);
  EXPECT_NE(r.out.find("-2.9671"), std::string::npos) << "joint1 lower limit -170 deg in rad";
}

TEST(Cli, InfoPcr) {
  for (const char* robot : {"pcr", "pcr-lab"}) {
    const Result r = run(std::string("info --json --robot ") + robot);
    ASSERT_EQ(r.code, 0) << r.err;
    const auto j = nlohmann::json::parse(r.out);
    EXPECT_EQ(j["kind"], "pcr");
    EXPECT_EQ(j["pcr"]["bases_m"].size(), 2u);
    EXPECT_DOUBLE_EQ(j["pcr"]["gear_ratio"].get<double>(), 64.0);
  }
}

TEST(Cli, RobotsListsBundled) {
  const Result r = run("robots --json");
  ASSERT_EQ(r.code, 0);
  const auto names = nlohmann::json::parse(r.out)["robots"];
  for (const char* n : {"medarm", "seed-arm", "pcr", "pcr-lab"})
    EXPECT_NE(std::find(names.begin(), names.end(), n), names.end()) << n;
}

TEST(Cli, FkJsonSeedArmMatchesEq5) {
  const double q[7] = {0.3, -0.4, 0.5, 0.7, -0.2, 0.1, 0.9};
  std::ostringstream args;
  args << "fk --robot seed-arm --json --q \"";
  for (double v : q) args << v << " ";
  args << "\"";
  const Result r = run(args.str());
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  ASSERT_EQ(j["frames"].size(), 1u);
  const auto& p = j["frames"][0]["position"];
  const double D1 = 0.34, D2 = 0.2, D3 = 0.2, D4 = 0.4;
  const double s1 = std::sin(q[0]), c1 = std::cos(q[0]), s2 = std::sin(q[1]), c2 = std::cos(q[1]);
  const double s3 = std::sin(q[2]), c3 = std::cos(q[2]), s4 = std::sin(q[3]), c4 = std::cos(q[3]);
  EXPECT_NEAR(p[0].get<double>(),
              D2 * s1 * s2 + D3 * s1 * s2 - D4 * (c4 * (c1 * s3 + s1 * c2 * c3) - s1 * s2 * s4),
              1e-12);
  EXPECT_NEAR(p[1].get<double>(),
              -D4 * (c4 * (s1 * s3 - c1 * c2 * c3) + c1 * s2 * s4) - D2 * c1 * s2 - D3 * c1 * s2,
              1e-12);
  EXPECT_NEAR(p[2].get<double>(), D1 + D2 * c2 + D3 * c2 + D4 * (c2 * s4 + s2 * c3 * c4), 1e-12);
  const auto& quat = j["frames"][0]["quaternion_wxyz"];
  double n = 0;
  for (const auto& v : quat) n += v.get<double>() * v.get<double>();
  EXPECT_NEAR(n, 1.0, 1e-12);
  EXPECT_EQ(j["frames"][0]["matrix"].size(), 4u);
}

TEST(Cli, FkTextDefaultsToEveryChainAndAcceptsFramesAndChains) {
  Result r = run(std::string("fk --robot medarm --q \"") + kMedarmHome + "\"");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("left_tool"), std::string::npos);
  EXPECT_NE(r.out.find("right_tool"), std::string::npos);
  EXPECT_NE(r.out.find("quaternion (w x y z)"), std::string::npos);
  r = run(
      std::string("fk --robot medarm --json --chain torso:left_tool --frame right_tool --q \"") +
      kMedarmHome + "\"");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  ASSERT_EQ(j["frames"].size(), 2u);
  EXPECT_EQ(j["frames"][0]["reference"], "torso");
  EXPECT_EQ(j["frames"][1]["frame"], "right_tool");
}

TEST(Cli, FkAcceptsSrdfGroupState) {
  const Result r = run("fk --robot medarm --q ready --json");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["q"].size(), 15u);
}

TEST(Cli, OutOfLimitsWarnsThenStrictFails) {
  const std::string q = "\"0 3.5 0 0 0 0 0 0 0 0 0 0 0 0 0\"";
  const Result r = run("fk --robot medarm --q " + q);
  EXPECT_EQ(r.code, 0);
  EXPECT_NE(r.err.find("trajcal: warning: "), std::string::npos);
  EXPECT_NE(r.err.find("left_joint1"), std::string::npos) << r.err;
  expect_bad_input("fk --robot medarm --strict --q " + q, "left_joint1");
}

TEST(Cli, BadInputPaths) {
  expect_bad_input("info --robot no-such-robot", "unknown robot 'no-such-robot'");
  expect_bad_input("info --robot /nonexistent/robot.yaml", "not found");
  expect_bad_input("fk --robot medarm --q \"0 0 0\"", "expected 15 joint values");
  expect_bad_input("fk --robot medarm --q \"0 0 0 0 0 nan 0 0 0 0 0 0 0 0 0\"", "not finite");
  expect_bad_input("fk --robot medarm --q \"0 0 0 0 0 inf 0 0 0 0 0 0 0 0 0\"", "left_joint5");
  expect_bad_input("fk --robot medarm --q \"0 0 zero 0 0 0 0 0 0 0 0 0 0 0 0\"",
                   "'zero' is not a number");
  expect_bad_input(std::string("fk --robot medarm --chain nope --q \"") + kMedarmHome + "\"",
                   "no chain 'nope'");
  expect_bad_input(std::string("fk --robot medarm --frame nope --q \"") + kMedarmHome + "\"",
                   "no frame 'nope'");
  expect_bad_input(
      std::string("fk --robot medarm --chain left_tool:base --q \"") + kMedarmHome + "\"",
      "is not on the path");
  expect_bad_input("fk --robot pcr --q \"0 0\"", "continuum robot");
  expect_bad_input("fk --robot medarm", "--q");
  expect_bad_input("info --robot medarm --no-such-flag", "no-such-flag");
  expect_bad_input("nosuchcommand", "nosuchcommand");
}

TEST(Cli, MalformedFilesNameFileAndLine) {
  const fs::path urdf = write("broken.urdf", "<robot name=\"r\">\n  <link name=\"a\">\n</robot>\n");
  expect_bad_input("info --robot " + urdf.string(), "broken.urdf:");
  const fs::path missing_link = write("missing_link.urdf",
                                      "<robot name=\"r\">\n<link name=\"a\"/>\n<joint name=\"j\" "
                                      "type=\"fixed\"><parent link=\"a\"/>"
                                      "<child link=\"b\"/></joint>\n</robot>\n");
  expect_bad_input("info --robot " + missing_link.string(), "missing_link.urdf");
  const fs::path yaml = write("broken.yaml", "name: x\nurdf: [unclosed\n");
  expect_bad_input("info --robot " + yaml.string(), "broken.yaml:");
  const fs::path typo = write("typo.yaml", "name: x\nurdf: x.urdf\nchians: {}\n");
  expect_bad_input("info --robot " + typo.string(), "typo.yaml:3: unknown key 'chians'");
  const fs::path no_urdf = write("no_urdf.yaml", "name: x\nurdf: does_not_exist.urdf\n");
  expect_bad_input("info --robot " + no_urdf.string(), "does_not_exist.urdf");
  const fs::path bad_pcr =
      write("bad_pcr.yaml", "name: p\npcr:\n  arm_length: -1\n  bases: [[0, 0], [1, 0]]\n");
  expect_bad_input("info --robot " + bad_pcr.string(), "arm_length");
  const fs::path empty = write("empty.urdf", "");
  expect_bad_input("info --robot " + empty.string(), "empty.urdf");
}

// ---------------------------------------------------------------------------------------
// trajcal ik / ik-bench

namespace {

std::string pose_of_seed_arm(const std::string& q) {
  const Result r = run("fk --robot seed-arm --json --q \"" + q + "\"");
  const auto f = nlohmann::json::parse(r.out)["frames"][0];
  std::ostringstream s;
  s.precision(17);
  for (int i = 0; i < 3; ++i) s << f["position"][i].get<double>() << " ";
  for (int i = 0; i < 4; ++i) s << f["quaternion_wxyz"][i].get<double>() << " ";
  return s.str();
}

}  // namespace

TEST(CliIk, RoundTripOnBothSolvers) {
  const std::string target = pose_of_seed_arm("0.3 -0.4 0.5 0.7 -0.2 0.1 0.9");
  for (const char* solver : {"ceres", "ipopt"}) {
    SCOPED_TRACE(solver);
    const Result r = run(std::string("ik --robot seed-arm --json --timeout-ms 200 --solver ") +
                         solver + " --target \"" + target + "\"");
    ASSERT_EQ(r.code, 0) << r.err << r.out;
    const auto j = nlohmann::json::parse(r.out);
    EXPECT_TRUE(j["success"].get<bool>());
    EXPECT_LE(j["position_error_m"].get<double>(), 1e-5);
    EXPECT_LE(j["orientation_error_rad"].get<double>(), 1e-5);
    EXPECT_EQ(j["q"].size(), 7u);
    EXPECT_GT(j["time_us"].get<double>(), 0.0);
  }
}

TEST(CliIk, TextOutputNamesTheFigures) {
  const std::string target = pose_of_seed_arm("0.1 0.2 0.3 0.4 0.5 0.6 0.7");
  const Result r = run("ik --robot seed-arm --timeout-ms 200 --target \"" + target + "\"");
  ASSERT_EQ(r.code, 0) << r.err;
  for (const char* s :
       {"success", "q [rad]", "position error", "orientation error", "iterations", "time"})
    EXPECT_NE(r.out.find(s), std::string::npos) << s;
}

TEST(CliIk, UnreachableTargetExitsOneWithClosestError) {
  const Result r = run("ik --robot seed-arm --json --timeout-ms 20 --target \"3 0 0 1 0 0 0\"");
  EXPECT_EQ(r.code, 1);
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_FALSE(j["success"].get<bool>());
  EXPECT_GT(j["position_error_m"].get<double>(), 1.0);
  EXPECT_NE(r.err.find("no solution"), std::string::npos) << r.err;
}

TEST(CliIk, DualArmHeldObject) {
  const Result fk = run("fk --robot medarm --json --q ready");
  ASSERT_EQ(fk.code, 0);
  const Result r =
      run("ik --robot medarm --json --timeout-ms 500 --object \"0.40 0.0 0.75 0 1 0 0\" "
          "--grasp-left \"0 0.2 0.05 1 0 0 0\" --grasp-right \"0 -0.2 0.05 1 0 0 0\"");
  ASSERT_EQ(r.code, 0) << r.err << r.out;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["q"].size(), 15u);
  EXPECT_LE(j["relative_position_error_m"].get<double>(), 1e-5);
  EXPECT_LE(j["relative_orientation_error_rad"].get<double>(), 1e-5);
}

TEST(CliIk, BadTargets) {
  expect_bad_input("ik --robot seed-arm --target \"0 0 0.5 1 0 0\"", "expected 7 numbers");
  expect_bad_input("ik --robot seed-arm --target \"0 0 0.5 2 0 0 0\"", "unit quaternion");
  expect_bad_input("ik --robot seed-arm --target \"0 nan 0.5 1 0 0 0\"", "not finite");
  expect_bad_input("ik --robot medarm --target \"0 0 0.5 1 0 0 0\"", "--chain");
  expect_bad_input("ik --robot medarm --left \"0.4 0.2 0.8 0 1 0 0\"", "--right");
  expect_bad_input(
      "ik --robot seed-arm --left \"0.4 0.2 0.8 0 1 0 0\" --right \"0.4 0.2 0.8 0 1 0 0\"",
      "not a dual-arm robot");
  expect_bad_input("ik --robot seed-arm --target \"0 0 0.5 1 0 0 0\" --seed \"0 0\"",
                   "--seed: expected 7");
  expect_bad_input("ik --robot seed-arm --target \"0 0 0.5 1 0 0 0\" --solver gurobi",
                   "unknown IK solver");
}

TEST(CliIkBench, SmallRunPrintsEverySolverAsJson) {
  const Result r = run("ik-bench --robot seed-arm --samples 20 --json --quiet");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  for (const char* s : {"ceres", "ipopt", "kdl_nr_jl", "kdl_lma"}) {
    ASSERT_TRUE(j["solvers"].contains(s)) << s;
    EXPECT_EQ(j["solvers"][s]["samples"], 20);
    EXPECT_GE(j["solvers"][s]["success_rate"].get<double>(), 0.0);
    EXPECT_EQ(j["solvers"][s]["limit_violations"], 0);
  }
  EXPECT_GE(j["solvers"]["ceres"]["success_rate"].get<double>(), 0.9);
  const Result dual =
      run("ik-bench --robot medarm --dual --samples 5 --json --quiet --solvers ceres");
  ASSERT_EQ(dual.code, 0) << dual.err;
  EXPECT_TRUE(nlohmann::json::parse(dual.out)["solvers"].contains("ceres"));
  expect_bad_input("ik-bench --robot seed-arm --seed-mode sideways", "--seed-mode");
}

// ---------------------------------------------------------------------------------------
// trajcal traj

TEST(CliTraj, CartesianWaypointsToCsvAndJsonSummary) {
  const fs::path wp = write("wp.csv", "x,y,z\n0,0,0\n0.1,0,0\n0.1,0.1,0\n0.2,0.1,0.05\n");
  const fs::path out = scratch_dir() / "traj.csv";
  const Result r = run("traj --space cartesian --json --vmax 0.1 --amax 0.5 --jmax 5 --waypoints " +
                       wp.string() + " --out " + out.string());
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_GT(j["samples"].get<int>(), 100);
  EXPECT_LE(j["max_chord_error"].get<double>(), 1e-5);
  EXPECT_LE(j["max_feed_fluctuation"].get<double>(), 1e-4);
  for (const auto& axis : j["axes"]) {
    EXPECT_LE(axis["max_velocity"].get<double>(), 0.1 * (1 + 1e-6));
    EXPECT_LE(axis["max_acceleration"].get<double>(), 0.5 * (1 + 1e-6));
    EXPECT_LE(axis["max_jerk"].get<double>(), 5 * (1 + 1e-6));
  }
  std::ifstream csv(out);
  std::string header, first, line, last;
  std::getline(csv, header);
  EXPECT_EQ(header, "t,x,y,z,d_x,d_y,d_z,dd_x,dd_y,dd_z,ddd_x,ddd_y,ddd_z");
  std::getline(csv, first);
  int rows = 1;
  while (std::getline(csv, line)) {
    last = line;
    ++rows;
  }
  EXPECT_EQ(rows, j["samples"].get<int>());
  EXPECT_EQ(first.rfind("0.000000,0,0,0,", 0), 0u) << first;
  EXPECT_NE(last.find(",0.2,0.1,0.05,"), std::string::npos) << last;  // ends at the last waypoint
}

TEST(CliTraj, JointWaypointsUseTheRobot) {
  const fs::path wp = write("wj.csv",
                            "joint1,joint2,joint3,joint4,joint5,joint6,joint7\n0,0,0,0,0,0,0\n"
                            "0.5,0.2,0,0.3,0,0,0\n1,0,0.2,0,0,0.1,0\n");
  const Result r = run("traj --robot seed-arm --amax 2 --jmax 20 --waypoints " + wp.string() +
                       " --out " + (scratch_dir() / "tj.csv").string());
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("joint7"), std::string::npos);
}

TEST(CliTraj, BadWaypointFiles) {
  const std::string out =
      " --vmax 1 --amax 1 --jmax 1 --out " + (scratch_dir() / "bad.csv").string();
  expect_bad_input("traj --waypoints " + write("ragged.csv", "x,y\n0,0\n1\n").string() + out,
                   "ragged.csv:3");
  expect_bad_input("traj --waypoints " + write("nan.csv", "x,y\n0,0\n1,nan\n").string() + out,
                   "not finite");
  expect_bad_input("traj --waypoints " + write("one.csv", "x,y\n0,0\n").string() + out,
                   "at least 2 waypoints");
  expect_bad_input("traj --waypoints " + write("rep.csv", "x,y\n0,0\n0,0\n").string() + out,
                   "repeats");
  expect_bad_input(
      "traj --robot seed-arm --waypoints " + write("dim.csv", "x,y\n0,0\n1,1\n").string() + out,
      "has 7 joints");
  expect_bad_input(
      "traj --space cartesian --waypoints " + write("c2.csv", "x,y\n0,0\n1,1\n").string() + out,
      "3 axes");
  expect_bad_input("traj --waypoints " + write("ok.csv", "x,y\n0,0\n1,1\n").string() + " --out " +
                       (scratch_dir() / "bad.csv").string(),
                   "jerk limits");
  EXPECT_FALSE(fs::exists(scratch_dir() / "bad.csv"));
}

TEST(CliTraj, CartesianPathThroughIkOnTheSeedArm) {
  // Starts at FK of the seed configuration; every 1 ms sample is solved by IK.
  const fs::path wp =
      write("wc.csv", "x,y,z\n0.00048,-0.12732,1.08462\n0.03,-0.12,1.08\n0.05,-0.10,1.07\n");
  const Result r =
      run("traj --robot seed-arm --space cartesian --json --seed \"0.2 0.5 0.1 0.9 0.1 0.6 0\" "
          "--vmax 0.05 --amax 0.5 --jmax 5 --waypoints " +
          wp.string() + " --out " + (scratch_dir() / "tc.csv").string());
  ASSERT_EQ(r.code, 0) << r.err << r.out;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_TRUE(j["ik"]["success"].get<bool>());
  EXPECT_LE(j["ik"]["max_overlap_error_m"].get<double>(), 1e-6);
  EXPECT_TRUE(j["ik"]["within_limits"].get<bool>());
  EXPECT_TRUE(j["ik"]["velocity_feasible"].get<bool>());
  EXPECT_LE(j["max_feed_fluctuation"].get<double>(), 1e-4);
  std::ifstream csv(scratch_dir() / "tc.csv");
  std::string header;
  std::getline(csv, header);
  EXPECT_NE(header.find(",q_joint1,"), std::string::npos) << header;
}
