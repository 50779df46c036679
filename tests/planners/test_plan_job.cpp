// Plan jobs (planners/plan_job.hpp): parsing of the bundled demo jobs, every malformed-job error
// (file:line and field), feasible / infeasible / in-collision problems on small scenes, pose
// goals through IK, the coordinated move's relative pose, and atomic outputs.
#include "planners/plan_job.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "planners/motion_planner.hpp"
#include "planners/nurbs.hpp"
#include "problems/error.hpp"
#include "problems/ik_problem.hpp"
#include "problems/kinematics.hpp"
#include "problems/robot.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace fs = std::filesystem;
using trajcal::test::error_message_of;
using trajcal::test::examples_file;
using trajcal::test::has_file_line;
using trajcal::test::TempDir;

namespace trajcal {
namespace {

const char* kDemoJobs[] = {"reach_vial", "reach_opener", "discard_cap", "reach_syringe",
                           "handover",   "carry_tray",   "park"};

struct Csv {
  std::vector<std::string> header;
  std::vector<std::vector<double>> rows;
};

Csv read_csv(const std::string& path) {
  Csv csv;
  std::ifstream in(path);
  std::string line;
  std::getline(in, line);
  std::stringstream h(line);
  for (std::string cell; std::getline(h, cell, ',');) csv.header.push_back(cell);
  while (std::getline(in, line)) {
    std::stringstream r(line);
    std::vector<double> row;
    for (std::string cell; std::getline(r, cell, ',');) row.push_back(std::stod(cell));
    csv.rows.push_back(row);
  }
  return csv;
}

// The left tool position of medarm at a full configuration.
Eigen::Vector3d left_tool(const Robot& robot, const Eigen::VectorXd& full) {
  const Chain& chain = robot.find_chain("left_arm")->chain;
  Eigen::VectorXd q(chain.dof());
  chain.extract(full, q);
  return chain.tip_pose(q).translation();
}

Eigen::VectorXd ready(const Robot& robot) {
  Eigen::VectorXd q = robot.model->neutral_configuration();
  for (const auto& s : robot.srdf->group_states)
    if (s.name == "ready")
      for (const auto& [joint, value] : s.joint_values)
        q[robot.model->joints()[robot.model->find_joint(joint)].q_index] = value;
  return q;
}

std::string box(const std::string& id, const Eigen::Vector3d& size, const Eigen::Vector3d& at) {
  std::ostringstream s;
  s << "  - {id: " << id << ", box: [" << size.x() << ", " << size.y() << ", " << size.z()
    << "], xyz: [" << at.x() << ", " << at.y() << ", " << at.z() << "]}\n";
  return s.str();
}

// Checks a solved job's outputs: the verified path (every segment again with verify_segment),
// the CSV (joint names, limits, velocity limits, collision-free at every sample and between
// consecutive samples by the pairwise check), and nothing temporary left in OUT.
void expect_verified_outputs(const PlanJob& job, const PlanJobReport& r, const std::string& out) {
  ASSERT_EQ(r.status, "solved") << r.message;
  PlanJobCache cache;
  MotionPlanner& planner = cache.planner(job);
  const double clearance = job.planner.verify_clearance;
  std::vector<Eigen::VectorXd> path;
  for (const auto& w : r.json.at("path")) {
    const std::vector<double> v = w.get<std::vector<double>>();
    path.emplace_back(
        Eigen::Map<const Eigen::VectorXd>(v.data(), static_cast<Eigen::Index>(v.size())));
  }
  ASSERT_GE(path.size(), 2u);
  EXPECT_LT((path.front() - job.start).norm(), 1e-12);
  for (size_t k = 1; k < path.size(); ++k)
    EXPECT_TRUE(planner.verify_segment(path[k - 1], path[k], clearance)) << "segment " << k;

  const Csv csv = read_csv(r.trajectory_csv);
  ASSERT_EQ(csv.header.size(), job.group_joints.size() + 1);
  EXPECT_EQ(csv.header[0], "t");
  for (size_t i = 0; i < job.group_joints.size(); ++i)
    EXPECT_EQ(csv.header[i + 1], job.group_joints[i]);
  ASSERT_GE(csv.rows.size(), 2u);
  const PlanningGroup& g = planner.group();
  const Model& model = *job.robot->model;
  Eigen::VectorXd prev;
  double prev_t = 0.0;
  for (size_t k = 0; k < csv.rows.size(); ++k) {
    const auto& row = csv.rows[k];
    ASSERT_EQ(row.size(), csv.header.size());
    Eigen::VectorXd q(g.size());
    for (int i = 0; i < g.size(); ++i) {
      q[i] = row[i + 1];
      ASSERT_GE(q[i], g.lower[i] - 1e-9) << "sample " << k;
      ASSERT_LE(q[i], g.upper[i] + 1e-9) << "sample " << k;
    }
    ASSERT_TRUE(planner.valid(q)) << "sample " << k << " in collision";
    if (k > 0) {
      const double dt = row[0] - prev_t;
      ASSERT_NEAR(dt, job.smoothing.sample_period, 1e-6);
      for (int i = 0; i < g.size(); ++i) {
        // Positions are printed to 12 digits: allow that rounding over one period.
        const double vmax = model.velocity_limits()[g.q_indices[i]] * job.smoothing.velocity_scale;
        EXPECT_LE(std::abs(q[i] - prev[i]) / dt, vmax * (1 + 1e-3) + 1e-6) << "sample " << k;
      }
      ASSERT_TRUE(planner.verify_segment(prev, q, clearance)) << "samples " << k - 1 << "-" << k;
    }
    prev = q;
    prev_t = row[0];
  }
  EXPECT_LT((prev - path.back()).cwiseAbs().maxCoeff(), 1e-9);  // ends at the goal
  EXPECT_NEAR(prev_t, r.json.at("duration_s").get<double>(), 1e-6);
  for (const auto& entry : fs::directory_iterator(out))
    EXPECT_EQ(entry.path().filename().string().find(".part"), std::string::npos) << entry.path();
}

TEST(PlanJob, ParsesEveryDemoJob) {
  for (const char* name : kDemoJobs) {
    SCOPED_TRACE(name);
    const std::string path = examples_file(std::string("jobs/") + name + ".yaml");
    PlanJob job;
    ASSERT_NO_THROW(job = load_plan_job(path)) << error_message_of([&] { load_plan_job(path); });
    EXPECT_EQ(job.name, name);
    EXPECT_EQ(job.robot->name, "medarm");
    EXPECT_NE(job.scene, nullptr);
    EXPECT_EQ(job.start.size(), static_cast<Eigen::Index>(job.group_joints.size()));
    EXPECT_TRUE(job.coordinated || !job.goals.empty());
  }
  const PlanJob carry = load_plan_job(examples_file("jobs/carry_tray.yaml"));
  ASSERT_TRUE(carry.coordinated);
  EXPECT_EQ(carry.coordinated->steps, 20);
  EXPECT_EQ(carry.group_joints.size(), 15u);  // default: torso + both arms
  const PlanJob park = load_plan_job(examples_file("jobs/park.yaml"));
  EXPECT_EQ(park.group_name, "both_arms");
  EXPECT_EQ(park.group_joints.size(), 14u);
  ASSERT_EQ(park.goals.size(), 1u);
  EXPECT_LT(park.goals[0].q.norm(), 1e-12);  // home: all zero
  const PlanJob discard = load_plan_job(examples_file("jobs/discard_cap.yaml"));
  EXPECT_EQ(discard.goals.size(), 2u);
  EXPECT_EQ(discard.goals[0].kind, PlanGoalKind::Pose);
  EXPECT_EQ(discard.goals[0].ik_solutions, 1);
  EXPECT_NEAR(discard.start[0], 0.1993, 1e-12);
  const PlanJob handover = load_plan_job(examples_file("jobs/handover.yaml"));
  EXPECT_EQ(handover.goals[0].kind, PlanGoalKind::DualPose);
}

TEST(PlanJob, DefaultsFillWhatTheJobLeavesOpen) {
  TempDir dir;
  const std::string job = dir.write("j.yaml",
                                    "start: ready\ngoal: home\ngroup: both_arms\n"
                                    "planner: {time_limit: 0.5}\nsmoothing: {jerk: 30}\n");
  const nlohmann::json defaults = {{"planner", {{"time_limit", 2.0}, {"seed", 7}}},
                                   {"smoothing", {{"velocity_scale", 0.25}}}};
  const PlanJob j = load_plan_job(job, defaults);
  EXPECT_EQ(j.name, "j");
  EXPECT_DOUBLE_EQ(j.planner.time_limit, 0.5);  // the job's own value wins
  EXPECT_EQ(j.planner.seed, 7u);
  EXPECT_DOUBLE_EQ(j.smoothing.velocity_scale, 0.25);
  EXPECT_DOUBLE_EQ(j.smoothing.jerk, 30.0);
  EXPECT_DOUBLE_EQ(j.smoothing.acceleration, 2.0);  // built-in
  EXPECT_NE(error_message_of([&] {
              check_plan_job_defaults({{"planner", {{"tim_limit", 1}}}});
            }).find("tim_limit"),
            std::string::npos);
  EXPECT_NE(error_message_of([&] {
              check_plan_job_defaults({{"smoothing", {{"jerk", "x"}}}});
            }).find("smoothing.jerk"),
            std::string::npos);
  EXPECT_NE(error_message_of([&] {
              check_plan_job_defaults({{"robot", "medarm"}});
            }).find("robot"),
            std::string::npos);
}

TEST(PlanJob, MalformedJobsNameFileLineAndField) {
  TempDir dir;
  const std::string scene = examples_file("scenes/pharmacy.yaml");
  struct Case {
    const char* text;
    const char* needle;
  };
  const Case cases[] = {
      {"start: ready\ngaol: home\n", "unknown key 'gaol'"},
      {"start: ready\n", "give one of goal, goals or coordinated"},
      {"goal: home\n", "start is missing"},
      {"start: ready\ngoal: home\ngoals: [home]\n", "only one of goal, goals or coordinated"},
      {"group: left_arm\nstart: [0, 0, 0]\ngoal: home\n",
       "start has 3 values, group 'left_arm' has 7"},
      {"group: left_arm\nstart: ready\ngoal: [0, 0, 0, 0, 0, 0, 0, 0]\n", "goal has 8 values"},
      {"start: {left_joint9: 0.1}\ngoal: home\n", "start: unknown joint 'left_joint9'"},
      {"group: left_arm\nstart: ready\ngoal: {right_joint1: 0.3}\n",
       "joint 'right_joint1' is not in group 'left_arm'"},
      {"start: readyy\ngoal: home\n", "start: unknown group state 'readyy'"},
      {"start: ready\ngoal: hoem\n", "goal: unknown group state 'hoem'"},
      {"group: left_armm\nstart: ready\ngoal: home\n", "group: unknown group or chain 'left_armm'"},
      {"group: [left_joint1, elbow]\nstart: ready\ngoal: home\n", "group: unknown joint 'elbow'"},
      {"group: left_arm\nstart: [.nan, 0, 0, 0, 0, 0, 0]\ngoal: home\n",
       "start[0] (left_joint1) is not finite"},
      {"start: ready\ngoal: {pose: \"0.5 0.3 0.7 0 1 0 0\", chain: left_hand}\n", "goal.chain"},
      {"start: ready\ngoal: {pose: \"0.5 0.3 0.7 0 1 0 0\"}\n", "goal.chain is missing"},
      {"start: ready\ngoal: {chain: left_arm}\n", "goal.pose is missing"},
      {"start: ready\ngoal: {pose: \"0.5 0.3 0.7 0 1 0\", chain: left_arm}\n", "goal.pose"},
      {"start: ready\ngoal: {pose: {xyz: [0.5, 0.3, 0.7], quat: [1, 1, 0, 0]}, chain: left_arm}\n",
       "goal.pose.quat must be a unit quaternion"},
      {"start: ready\ngoal: {pose: {xyz: [0.5, 0.3], rpy: [0, 0, 0]}, chain: left_arm}\n",
       "goal.pose.xyz must be a list of 3 numbers"},
      {"start: ready\ngoal: {pose: \"0.5 0.3 0.7 0 1 0 0\", chain: left_arm, ik_solutions: 0}\n",
       "goal.ik_solutions must be in 1..100"},
      {"start: ready\ngoal: {left: \"0.5 0.3 0.7 0 1 0 0\"}\n", "goal.right is missing"},
      {"start: ready\ngoals: []\n", "goals must be a non-empty list"},
      {"scene: missing.yaml\nstart: ready\ngoal: home\n", "scene: no such file"},
      {"robot: medarm2\nstart: ready\ngoal: home\n", "robot: "},
      {"robot: robots/none.yaml\nstart: ready\ngoal: home\n", "robot: no such file"},
      {"srdf: none.srdf\nstart: ready\ngoal: home\n", "srdf: no such file"},
      {"start: ready\ngoal: home\nplanner: {time_limit: -1}\n", "planner.time_limit must be > 0"},
      {"start: ready\ngoal: home\nplanner: {name: RRTConect}\n",
       "planner.name unknown planner 'RRTConect'"},
      {"start: ready\ngoal: home\nplanner: {seed: 1.5}\n", "planner.seed must be an integer"},
      {"start: ready\ngoal: home\nplanner: {decompose: maybe}\n",
       "planner.decompose must be true or false"},
      {"start: ready\ngoal: home\nplanner: {decompose_time_fraction: 2}\n",
       "planner.decompose_time_fraction must be in 0..1"},
      {"start: ready\ngoal: home\nsmoothing: {foo: 1}\n", "unknown key 'foo' in smoothing"},
      {"start: ready\ngoal: home\nsmoothing: {enabled: maybe}\n",
       "smoothing.enabled must be true or false"},
      {"start: ready\ngoal: home\nsmoothing: {verify: all}\n",
       "smoothing.verify must be blocks or pairs"},
      {"start: ready\ncoordinated: {object_from: \"0.4 0 0.75 0 1 0 0\", object_to: \"0.4 0 0.8 0 "
       "1 0 0\", "
       "grasp_left: \"0 0.2 0.05 1 0 0 0\"}\n",
       "coordinated.grasp_right is missing"},
      {"start: ready\ncoordinated: {object_from: \"0.4 0 0.75 0 1 0 0\", object_to: \"0.4 0 0.8 0 "
       "1 0 0\", "
       "grasp_left: \"0 0.2 0.05 1 0 0 0\", grasp_right: \"0 -0.2 0.05 1 0 0 0\", steps: 0}\n",
       "coordinated.steps must be in 1..10000"},
      {"robot: seed-arm\nstart: [0, 0, 0, 0, 0, 0, 0]\ngoal: {left: \"0.5 0.3 0.7 0 1 0 0\", "
       "right: \"0.5 0.3 0.7 0 1 0 0\"}\n",
       "not a dual-arm robot"},
      {"name: bad/name\nstart: ready\ngoal: home\n", "name 'bad/name'"},
      {"start: ready\ngoal: [home\n", "invalid YAML"},
  };
  int index = 0;
  for (const Case& c : cases) {
    const std::string file = dir.write("bad" + std::to_string(index++) + ".yaml", c.text);
    SCOPED_TRACE(c.text);
    const std::string message = error_message_of([&] { load_plan_job(file); });
    EXPECT_TRUE(has_file_line(message, file)) << message;
    EXPECT_NE(message.find(c.needle), std::string::npos)
        << "expected '" << c.needle << "' in: " << message;
  }
  EXPECT_NE(error_message_of([&] {
              load_plan_job((dir.path() / "nope.yaml").string());
            }).find("no such job file"),
            std::string::npos);
  (void)scene;
}

// A pillar in the way of the left tool's straight joint-space move: solved around it, verified.
TEST(PlanJob, FeasibleSceneIsSolvedVerifiedAndSmoothed) {
  TempDir dir;
  const Robot robot = load_robot("medarm");
  Eigen::VectorXd mid = ready(robot);
  mid[robot.model->joints()[robot.model->find_joint("left_joint1")].q_index] = 0.5;
  const Eigen::Vector3d p = left_tool(robot, mid);
  const std::string scene =
      dir.write("scene.yaml", "objects:\n" + box("pillar", {0.06, 0.06, 0.30}, p) +
                                  box("floor_mat", {0.4, 0.4, 0.02}, {0.6, 0.0, 0.3}));
  const std::string file =
      dir.write("pillar.yaml",
                "robot: medarm\nscene: scene.yaml\ngroup: left_arm\n"
                "start: ready\n"
                "goal: {left_joint1: 1.0, left_joint2: -0.5236, left_joint4: -0.5236}\n"
                "planner: {time_limit: 2.0, seed: 3}\n");
  const PlanJob job = load_plan_job(file);
  {
    // The straight line really is blocked.
    PlanJobCache cache;
    MotionPlanner& planner = cache.planner(job);
    EXPECT_FALSE(planner.motion_valid(job.start, job.goals[0].q, 0.01));
  }
  const std::string out = (dir.path() / "out").string();
  const PlanJobReport r = run_plan_job(job, out);
  ASSERT_EQ(r.status, "solved") << r.message;
  EXPECT_GT(r.json.at("waypoints").get<int>(), 2);
  EXPECT_GT(r.json.at("min_clearance_m").get<double>(), job.planner.verify_clearance);
  EXPECT_GT(r.json.at("duration_s").get<double>(), 0.0);
  EXPECT_LT(r.json.at("planning_time_s").get<double>(), job.planner.time_limit);
  EXPECT_TRUE(fs::exists(out + "/pillar.csv"));
  EXPECT_TRUE(fs::exists(out + "/pillar.json"));
  expect_verified_outputs(job, r, out);
  // The JSON file holds the report.
  std::ifstream in(r.report_json);
  const nlohmann::json written = nlohmann::json::parse(in);
  EXPECT_EQ(written.at("status"), "solved");
  EXPECT_EQ(written.at("trajectory"), "pillar.csv");
  for (const char* key :
       {"name", "robot", "joints", "planner", "planning_time_s", "simplification_time_s",
        "verification_time_s", "smoothing_time_s", "ik_time_s", "path_length", "waypoints",
        "min_clearance_m", "duration_s", "collision_checks", "goal_index", "restarts", "strategy"})
    EXPECT_TRUE(written.contains(key)) << key;

  // The same with pairwise sample verification.
  PlanJob pairs = job;
  pairs.smoothing.verify_blocks = false;
  const PlanJobReport rp = run_plan_job(pairs, out);
  ASSERT_EQ(rp.status, "solved") << rp.message;
  expect_verified_outputs(pairs, rp, out);
}

// The goal torso angle is walled in by two pillars in the left tool's sweep: no path exists.
// Moving the second pillar onto the goal puts the goal in collision.
TEST(PlanJob, EnclosedGoalHasNoSolutionAndGoalInCollisionIsInvalid) {
  TempDir dir;
  const Robot robot = load_robot("medarm");
  const int torso = robot.model->joints()[robot.model->find_joint("torso_yaw")].q_index;
  const auto tool_at = [&](double yaw) {
    Eigen::VectorXd q = ready(robot);
    q[torso] = yaw;
    return left_tool(robot, q);
  };
  const std::string job_text =
      "robot: medarm\nscene: SCENE\ngroup: [torso_yaw]\nstart: ready\n"
      "goal: {torso_yaw: 0.8}\nplanner: {time_limit: 0.3, seed: 2}\n";
  const auto job_with = [&](const std::string& name, const std::string& scene) {
    std::string text = job_text;
    text.replace(text.find("SCENE"), 5, scene);
    return dir.write(name + ".yaml", text);
  };
  dir.write("walls.yaml", "objects:\n" + box("wall_a", {0.05, 0.05, 0.4}, tool_at(0.4)) +
                              box("wall_b", {0.05, 0.05, 0.4}, tool_at(1.2)));
  dir.write("hit_scene.yaml", "objects:\n" + box("on_goal", {0.05, 0.05, 0.4}, tool_at(0.8)));
  const std::string out = (dir.path() / "out").string();

  const PlanJob enclosed = load_plan_job(job_with("enclosed", "walls.yaml"));
  const PlanJobReport r = run_plan_job(enclosed, out);
  EXPECT_EQ(r.status, "no_solution") << r.message;
  EXPECT_LE(r.json.at("planning_time_s").get<double>(), enclosed.planner.time_limit + 0.1);
  EXPECT_FALSE(fs::exists(out + "/enclosed.csv"));
  EXPECT_TRUE(fs::exists(out + "/enclosed.json"));

  const PlanJob hit = load_plan_job(job_with("hit", "hit_scene.yaml"));
  const PlanJobReport h = run_plan_job(hit, out);
  EXPECT_EQ(h.status, "invalid_goal") << h.message;
  EXPECT_NE(h.message.find("on_goal"), std::string::npos) << h.message;
  EXPECT_FALSE(fs::exists(out + "/hit.csv"));

  // Start in collision.
  dir.write("start_scene.yaml", "objects:\n" + box("on_start", {0.05, 0.05, 0.4}, tool_at(0.0)));
  const PlanJobReport s =
      run_plan_job(load_plan_job(job_with("start_hit", "start_scene.yaml")), out);
  EXPECT_EQ(s.status, "invalid_start") << s.message;
}

TEST(PlanJob, PoseGoalThroughIk) {
  const PlanJob job = load_plan_job(examples_file("jobs/reach_vial.yaml"));
  TempDir dir;
  const std::string out = dir.path().string();
  const PlanJobReport r = run_plan_job(job, out);
  ASSERT_EQ(r.status, "solved") << r.message;
  EXPECT_GE(r.json.at("goal_states").get<int>(), 1);
  EXPECT_LE(r.json.at("goal_states").get<int>(), job.goals[0].ik_solutions);
  EXPECT_GT(r.json.at("ik_time_s").get<double>(), 0.0);
  // The trajectory ends with the left tool on the target.
  const Csv csv = read_csv(r.trajectory_csv);
  Eigen::VectorXd full = job.base;
  PlanJobCache cache;
  const PlanningGroup& g = cache.planner(job).group();
  for (int i = 0; i < g.size(); ++i) full[g.q_indices[i]] = csv.rows.back()[i + 1];
  const Chain& chain = job.robot->find_chain("left_arm")->chain;
  Eigen::VectorXd q(chain.dof());
  chain.extract(full, q);
  const Eigen::Isometry3d tip = chain.tip_pose(q);
  EXPECT_LT((tip.translation() - job.goals[0].pose.translation()).norm(), 1e-4);
  EXPECT_LT(rotation_log(tip.linear() * job.goals[0].pose.linear().transpose()).norm(), 1e-4);
  expect_verified_outputs(job, r, out);

  // An unreachable pose: IK fails, no trajectory.
  TempDir dir2;
  const std::string far =
      dir2.write("far.yaml",
                 "group: left_arm\nstart: ready\n"
                 "goal: {pose: \"2.5 0.3 0.7 0 1 0 0\", chain: left_arm, ik_timeout_ms: 5}\n");
  const PlanJobReport f = run_plan_job(load_plan_job(far), dir2.path().string());
  EXPECT_EQ(f.status, "ik_failed") << f.message;
  EXPECT_FALSE(fs::exists(dir2.path() / "far.csv"));
}

TEST(PlanJob, CoordinatedMoveKeepsTheRelativePose) {
  const PlanJob job = load_plan_job(examples_file("jobs/carry_tray.yaml"));
  TempDir dir;
  const PlanJobReport r = run_plan_job(job, dir.path().string());
  ASSERT_EQ(r.status, "solved") << r.message;
  EXPECT_LE(r.json.at("max_relative_position_error").get<double>(), 1e-4);
  EXPECT_LE(r.json.at("max_relative_orientation_error").get<double>(), 1e-4);
  // Independently, along every waypoint: T_left^-1 T_right == grasp_left grasp_right^-1.
  const CoordinatedMove& c = *job.coordinated;
  const Eigen::Isometry3d a_T_b = c.grasp_left * c.grasp_right.inverse();
  PlanJobCache cache;
  const PlanningGroup& g = cache.planner(job).group();
  const auto& path = r.json.at("path");
  ASSERT_EQ(path.size(), static_cast<size_t>(c.steps + 1));
  Eigen::VectorXd full = job.base;
  for (size_t k = 0; k < path.size(); ++k) {
    const std::vector<double> w = path[k].get<std::vector<double>>();
    for (int i = 0; i < g.size(); ++i) full[g.q_indices[i]] = w[i];
    Eigen::Isometry3d left, right;
    job.robot->dual_arm->poses(full, left, right);
    const Eigen::Isometry3d rel = left.inverse() * right;
    EXPECT_LT((rel.translation() - a_T_b.translation()).norm(), 1e-4) << "waypoint " << k;
    EXPECT_LT(rotation_log(rel.linear() * a_T_b.linear().transpose()).norm(), 1e-4)
        << "waypoint " << k;
    // The object follows the interpolation.
    const double s = static_cast<double>(k) / c.steps;
    const Eigen::Vector3d object = (left * c.grasp_left).translation();
    const Eigen::Vector3d expected =
        (1 - s) * c.object_from.translation() + s * c.object_to.translation();
    EXPECT_LT((object - expected).norm(), 1e-4) << "waypoint " << k;
  }
  EXPECT_LT(r.json.at("trajectory_max_relative_position_error").get<double>(), 1e-3);
  expect_verified_outputs(job, r, dir.path().string());
}

TEST(PlanJob, OutputsAreAtomicAndNoCsvOnFailure) {
  TempDir dir;
  const std::string out = (dir.path() / "out").string();
  const std::string file = dir.write("move.yaml", "group: both_arms\nstart: ready\ngoal: home\n");
  const PlanJobReport ok = run_plan_job(load_plan_job(file), out);
  ASSERT_EQ(ok.status, "solved") << ok.message;
  ASSERT_TRUE(fs::exists(out + "/move.csv"));
  std::set<std::string> names;
  for (const auto& e : fs::directory_iterator(out)) names.insert(e.path().filename().string());
  EXPECT_EQ(names, (std::set<std::string>{"move.csv", "move.json"}));

  // The same name failing now (goal in collision with a box on the home tool pose) removes the
  // earlier trajectory and rewrites the report.
  Eigen::VectorXd home = load_robot("medarm").model->neutral_configuration();
  home.setZero();
  const Eigen::Vector3d p = left_tool(load_robot("medarm"), home);
  dir.write("hit.yaml", "objects:\n" + box("block", {0.1, 0.1, 0.1}, p));
  dir.write("move.yaml", "scene: hit.yaml\ngroup: both_arms\nstart: ready\ngoal: home\n");
  const PlanJobReport bad = run_plan_job(load_plan_job(file), out);
  EXPECT_EQ(bad.status, "invalid_goal") << bad.message;
  EXPECT_FALSE(fs::exists(out + "/move.csv"));
  std::ifstream in(out + "/move.json");
  EXPECT_EQ(nlohmann::json::parse(in).at("status"), "invalid_goal");
  names.clear();
  for (const auto& e : fs::directory_iterator(out)) names.insert(e.path().filename().string());
  EXPECT_EQ(names, (std::set<std::string>{"move.json"}));

  // An output folder that cannot be created is an error.
  const std::string blocker = dir.write("file", "x");
  EXPECT_THROW(run_plan_job(load_plan_job(file), blocker + "/sub"), Error);
}

TEST(PlanJob, CacheReusesSetupAcrossJobs) {
  PlanJobCache cache;
  const std::string a = examples_file("jobs/reach_vial.yaml");
  const std::string b = examples_file("jobs/discard_cap.yaml");
  const PlanJob ja = load_plan_job(a, {}, &cache);
  const PlanJob jb = load_plan_job(b, {}, &cache);
  EXPECT_EQ(cache.stats().robots, 1);
  EXPECT_EQ(cache.stats().scenes, 1);
  EXPECT_EQ(ja.robot.get(), jb.robot.get());
  MotionPlanner& pa = cache.planner(ja);
  MotionPlanner& pb = cache.planner(jb);  // same robot, scene and group (left_arm)
  EXPECT_EQ(&pa, &pb);
  EXPECT_EQ(cache.stats().planners, 1);
  EXPECT_EQ(cache.stats().collision_models, 1);
  const PlanJob park = load_plan_job(examples_file("jobs/park.yaml"), {}, &cache);
  cache.planner(park);
  EXPECT_EQ(cache.stats().planners, 2);
  EXPECT_EQ(cache.stats().collision_models, 1);
}

// Waypoints with a joint at its upper limit at an uneven corner: the interpolating fit bulges
// past the limit; smooth_path (run_plan_job's smoothing) stays within it and verifies.
TEST(PlanJob, SmoothingStaysWithinJointLimitsWhereTheFitWouldOvershoot) {
  const Robot robot = load_robot("medarm");
  auto cm = std::make_shared<CollisionModel>(robot.model, &*robot.srdf, Scene{});
  std::vector<std::string> joints;
  for (int i = 1; i <= 7; ++i) joints.push_back("left_joint" + std::to_string(i));
  const Eigen::VectorXd base = robot.model->neutral_configuration();
  MotionPlanner planner(cm, make_group(*robot.model, "left", joints), base);
  const PlanningGroup& g = planner.group();
  const double top = g.upper[1];
  Eigen::VectorXd mid = 0.5 * (g.lower + g.upper);
  std::vector<Eigen::VectorXd> path(4, mid);
  path[0][1] = top - 0.6;
  path[1][1] = top;  // at the limit, reached steeply ...
  path[2][1] = top - 0.02;
  path[2][3] += 0.8;  // ... and left slowly while another joint moves far
  path[3][1] = top - 0.3;
  path[3][3] += 1.2;
  for (const auto& q : path) ASSERT_TRUE(planner.valid(q));
  Eigen::MatrixXd W(g.size(), 4);
  for (int k = 0; k < 4; ++k) W.col(k) = path[k];
  const NurbsFitResult fit = fit_nurbs(W);
  double highest = -1e9;
  for (int k = 0; k <= 2000; ++k) highest = std::max(highest, fit.curve.point(k / 2000.0)[1]);
  ASSERT_GT(highest, top + 1e-6) << "the plain fit must overshoot for this test to mean anything";
  const SmoothingReport s = smooth_path(SmoothingParams{}, planner, path, 1e-4);
  ASSERT_TRUE(s.ok) << s.problem;
  EXPECT_GT(s.samples, 10);
  EXPECT_LE(s.max_velocity_ratio, 1.001 * SmoothingParams{}.velocity_scale);
  EXPECT_LE(s.max_acceleration_ratio, 1.05);
  EXPECT_GT(s.min_clearance, 1e-4);
}

// A ball outside a sharp corner of the planar two-link arm's path, where the smooth curve
// swings out: the curve comes closer to it than the waypoint polyline. With the verification
// clearance between the two and no densification rounds, the curve fails and the trajectory
// follows the verified waypoints, stopping at each; with a clearance the curve keeps, the
// curve itself is used.
TEST(PlanJob, SmoothingFallsBackToStoppingAtTheWaypointsWhenTheCurveCannotBeCertified) {
  Robot robot = load_robot("two-link-arm");
  const Srdf srdf = generate_disabled_collisions(robot.model);
  const Eigen::VectorXd base = robot.model->neutral_configuration();
  const std::vector<std::string> joints = {"joint1", "joint2"};
  std::vector<Eigen::VectorXd> path(3, Eigen::VectorXd(2));
  path[0] << -0.5, 1.0;
  path[1] << 0.5, 1.0;  // a right-angle corner
  path[2] << 0.5, 2.0;
  // The curve smooth() fits (end tangents along the end segments) and the tool point where it
  // is farthest from the polyline's.
  Eigen::MatrixXd W(2, 3);
  for (int k = 0; k < 3; ++k) W.col(k) = path[k];
  const double length = (W.col(1) - W.col(0)).norm() + (W.col(2) - W.col(1)).norm();
  NurbsFitParams fp;
  fp.start_tangent = Eigen::VectorXd((W.col(1) - W.col(0)).normalized() * length);
  fp.end_tangent = Eigen::VectorXd((W.col(2) - W.col(1)).normalized() * length);
  const NurbsCurve curve = fit_nurbs(W, fp).curve;
  KinematicsData kin(*robot.model);
  const int tool = robot.model->frame("tool");
  const auto tool_at = [&](const Eigen::VectorXd& q) {
    forward_kinematics(*robot.model, kin, q);
    return Eigen::Vector3d(frame_pose(*robot.model, kin, tool).translation());
  };
  std::vector<Eigen::Vector3d> polyline_tool;
  for (int s = 1; s < 3; ++s)
    for (int k = 0; k <= 400; ++k)
      polyline_tool.push_back(tool_at(path[s - 1] + (k / 400.0) * (path[s] - path[s - 1])));
  Eigen::Vector3d outward = Eigen::Vector3d::Zero(), worst_tool = Eigen::Vector3d::Zero();
  double farthest = -1.0;
  for (int k = 0; k <= 400; ++k) {
    const Eigen::Vector3d p = tool_at(curve.point(k / 400.0));
    double d = std::numeric_limits<double>::infinity();
    Eigen::Vector3d nearest = p;
    for (const auto& t : polyline_tool)
      if ((p - t).norm() < d) {
        d = (p - t).norm();
        nearest = t;
      }
    if (d > farthest) {
      farthest = d;
      worst_tool = p;
      outward = (p - nearest).normalized();
    }
  }
  ASSERT_GT(farthest, 0.02);
  SceneShape ball;
  ball.type = GeometryType::Sphere;
  ball.radius = 0.005;
  ball.pose.translation() = worst_tool + 0.04 * outward;
  Scene scene;
  scene.objects.push_back({"ball", {ball}});
  auto cm = std::make_shared<CollisionModel>(robot.model, &srdf, scene);
  MotionPlanner planner(cm, make_group(*robot.model, "arm", joints), base);
  double polyline_clearance = std::numeric_limits<double>::infinity();
  for (int s = 1; s < 3; ++s)
    ASSERT_TRUE(planner.verify_segment(path[s - 1], path[s], 1e-4, &polyline_clearance));
  double curve_clearance = std::numeric_limits<double>::infinity();
  for (int k = 0; k <= 2000; ++k)
    curve_clearance =
        std::min(curve_clearance, planner.checker().clearance(curve.point(k / 2000.0)));
  ASSERT_LT(curve_clearance, polyline_clearance - 0.005);
  const double clearance = 0.5 * (curve_clearance + polyline_clearance);
  SmoothingParams params;
  params.max_densify = 0;
  const SmoothingReport s = smooth_path(params, planner, path, clearance);
  ASSERT_TRUE(s.ok) << s.problem;
  EXPECT_TRUE(s.stops_at_waypoints);
  EXPECT_GT(s.min_clearance, clearance);
  EXPECT_LE(s.max_velocity_ratio, 1.001 * params.velocity_scale);
  EXPECT_LE(s.max_acceleration_ratio, 1.05);
  const SmoothingReport smooth = smooth_path(params, planner, path, 0.5 * curve_clearance);
  ASSERT_TRUE(smooth.ok) << smooth.problem;
  EXPECT_FALSE(smooth.stops_at_waypoints);
  EXPECT_LT(smooth.duration_s, s.duration_s);
}

}  // namespace
}  // namespace trajcal
