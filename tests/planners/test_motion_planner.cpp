// planners/motion_planner.cpp: OMPL planning over a group with our checker, shortcutting, and
// the continuous verification, on medarm (bundled) and on MotionBenchMaker Baxter problems.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdlib>
#include <random>

#include "planners/motion_planner.hpp"
#include "problems/kinematics.hpp"
#include "problems/robot.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal {
namespace {

std::vector<std::string> left_arm_joints() {
  std::vector<std::string> j;
  for (int i = 1; i <= 7; ++i) j.push_back("left_joint" + std::to_string(i));
  return j;
}

Eigen::VectorXd state(const Robot& robot, const std::string& name) {
  Eigen::VectorXd q = robot.model->neutral_configuration();
  for (const auto& s : robot.srdf->group_states)
    if (s.name == name)
      for (const auto& [joint, value] : s.joint_values)
        q[robot.model->joints()[robot.model->find_joint(joint)].q_index] = value;
  return q;
}

// Dense discrete check of a returned path, independent of the planner's own verification.
bool dense_path_free(MotionPlanner& planner, const std::vector<Eigen::VectorXd>& path) {
  for (size_t k = 1; k < path.size(); ++k)
    if (!planner.motion_valid(path[k - 1], path[k], 0.002)) return false;
  for (const auto& q : path)
    if (!planner.valid(q)) return false;
  return true;
}

struct MedarmCase {
  Robot robot = load_robot("medarm");
  Eigen::VectorXd start_full, goal_full;
  Scene scene;
  MedarmCase() {
    start_full = state(robot, "home");
    goal_full = state(robot, "ready");
    // A ball where the left tool passes halfway along the straight joint-space line: the
    // straight motion collides, a detour exists.
    const Eigen::VectorXd mid = 0.5 * (start_full + goal_full);
    KinematicsData kin(*robot.model);
    forward_kinematics(*robot.model, kin, mid);
    SceneShape ball;
    ball.type = GeometryType::Sphere;
    ball.radius = 0.06;
    ball.pose.translation() =
        frame_pose(*robot.model, kin, robot.model->frame("left_tool")).translation();
    scene.objects.push_back({"ball", {ball}});
  }
  std::unique_ptr<MotionPlanner> planner(
      const std::vector<std::string>& joints = left_arm_joints()) {
    auto cm = std::make_shared<CollisionModel>(robot.model, &*robot.srdf, scene);
    return std::make_unique<MotionPlanner>(cm, make_group(*robot.model, "left", joints),
                                           start_full);
  }
};

TEST(MotionPlanner, DetoursAroundAnObstacleOnTheStraightLine) {
  MedarmCase c;
  auto planner = c.planner();
  const Eigen::VectorXd start = planner->group().extract(c.start_full);
  const Eigen::VectorXd goal = planner->group().extract(c.goal_full);
  ASSERT_TRUE(planner->valid(start));
  ASSERT_TRUE(planner->valid(goal));
  ASSERT_FALSE(planner->motion_valid(start, goal, 0.01)) << "the test obstacle must block the line";
  PlannerParams params;
  params.time_limit = 5.0;
  const PlanResult r = planner->plan(start, {goal}, params);
  ASSERT_EQ(r.status, PlanStatus::Solved) << r.message;
  ASSERT_GE(r.path.size(), 3u);
  EXPECT_TRUE(r.path.front().isApprox(start));
  EXPECT_TRUE(r.path.back().isApprox(goal));
  EXPECT_TRUE(dense_path_free(*planner, r.path));
  for (const auto& q : r.path)
    for (int i = 0; i < q.size(); ++i) {
      EXPECT_GE(q[i], planner->group().lower[i] - 1e-12);
      EXPECT_LE(q[i], planner->group().upper[i] + 1e-12);
    }
  EXPECT_GT(r.min_clearance, params.verify_clearance);
  EXPECT_NEAR(r.path_length, path_length(r.path), 1e-12);
  EXPECT_GT(r.collisions.states, 0);
}

std::vector<std::string> both_arm_joints() {
  std::vector<std::string> j = left_arm_joints();
  for (int i = 1; i <= 7; ++i) j.push_back("right_joint" + std::to_string(i));
  return j;
}

// Baxter's two 7-joint arms, left first.
std::vector<std::string> baxter_arm_joints() {
  std::vector<std::string> joints;
  for (const std::string side : {"left", "right"})
    for (const std::string j : {"_s0", "_s1", "_e0", "_e1", "_w0", "_w1", "_w2"})
      joints.push_back(side + j);
  return joints;
}

bool starts_with(const std::string& s, const std::string& prefix) {
  return s.compare(0, prefix.size(), prefix) == 0;
}

TEST(MotionPlanner, PlansTwoIndependentArmsOneAtATimeUnlessAskedNotTo) {
  MedarmCase c;
  auto planner = c.planner(both_arm_joints());
  const Eigen::VectorXd start = planner->group().extract(c.start_full);
  const Eigen::VectorXd goal = planner->group().extract(c.goal_full);
  ASSERT_FALSE(planner->motion_valid(start, goal, 0.01)) << "the test obstacle must block the line";
  PlannerParams params;
  params.time_limit = 5.0;
  const PlanResult r = planner->plan(start, {goal}, params);
  ASSERT_EQ(r.status, PlanStatus::Solved) << r.message;
  // Planned one arm after the other; run at once when the arms stay clear of each other.
  EXPECT_TRUE(starts_with(r.strategy, "chains at once: ") ||
              starts_with(r.strategy, "chain by chain: "))
      << r.strategy;
  EXPECT_NE(r.strategy.find("left_joint1"), std::string::npos) << r.strategy;
  EXPECT_NE(r.strategy.find("right_joint1"), std::string::npos) << r.strategy;
  EXPECT_TRUE(r.path.front().isApprox(start));
  EXPECT_TRUE(r.path.back().isApprox(goal));
  EXPECT_TRUE(dense_path_free(*planner, r.path));
  for (size_t k = 1; k < r.path.size(); ++k)
    EXPECT_TRUE(planner->verify_segment(r.path[k - 1], r.path[k], params.verify_clearance));
  EXPECT_GT(r.min_clearance, params.verify_clearance);
  EXPECT_GT(r.collisions.states, 0);  // the chain planners' checks are counted too
  EXPECT_GT(r.motion_checks, 0);

  params.decompose = false;
  const PlanResult whole = planner->plan(start, {goal}, params);
  ASSERT_EQ(whole.status, PlanStatus::Solved) << whole.message;
  EXPECT_EQ(whole.strategy, "whole group");
  EXPECT_TRUE(dense_path_free(*planner, whole.path));

  // One arm is one chain: nothing to split.
  auto left = c.planner();
  const PlanResult one = left->plan(left->group().extract(c.start_full),
                                    {left->group().extract(c.goal_full)}, PlannerParams{});
  ASSERT_EQ(one.status, PlanStatus::Solved) << one.message;
  EXPECT_EQ(one.strategy, "whole group");
}

// Start and goal where neither arm can go first (each arm's goal collides with the other arm
// at its start): the arm-by-arm attempt fails in both orders and the whole group is searched.
TEST(MotionPlanner, FallsBackToTheWholeGroupWhenNeitherArmCanMoveFirst) {
  MedarmCase c;
  c.scene.objects.clear();
  auto free_planner = c.planner(both_arm_joints());
  const PlanningGroup& group = free_planner->group();
  const int n = group.size();
  std::mt19937_64 rng(7);
  Eigen::VectorXd start(n), goal(n);
  const auto sample = [&](Eigen::VectorXd& q) {
    for (int i = 0; i < n; ++i)
      q[i] = std::uniform_real_distribution<double>(group.lower[i], group.upper[i])(rng);
  };
  const auto mixed = [&](const Eigen::VectorXd& left_from, const Eigen::VectorXd& right_from) {
    Eigen::VectorXd q = right_from;
    q.head(7) = left_from.head(7);
    return q;
  };
  bool found = false;
  for (int trial = 0; trial < 200000 && !found; ++trial) {
    sample(start);
    sample(goal);
    found = free_planner->valid(start) && free_planner->valid(goal) &&
            !free_planner->valid(mixed(goal, start)) && !free_planner->valid(mixed(start, goal)) &&
            free_planner->motion_valid(start, goal, 0.01);
  }
  ASSERT_TRUE(found) << "no start/goal pair where neither arm can move first";
  // A ball on the straight line (at the left tool halfway), so a search is needed.
  Eigen::VectorXd mid_full = c.start_full;
  group.insert(0.5 * (start + goal), mid_full);
  KinematicsData kin(*c.robot.model);
  forward_kinematics(*c.robot.model, kin, mid_full);
  SceneShape ball;
  ball.type = GeometryType::Sphere;
  ball.radius = 0.03;
  ball.pose.translation() =
      frame_pose(*c.robot.model, kin, c.robot.model->frame("left_tool")).translation();
  c.scene.objects = {{"ball", {ball}}};
  auto planner = c.planner(both_arm_joints());
  if (!planner->valid(start) || !planner->valid(goal))
    GTEST_SKIP() << "the ball touches the start or goal of the sampled pair";
  ASSERT_FALSE(planner->motion_valid(start, goal, 0.01));
  PlannerParams params;
  params.time_limit = 10.0;
  const PlanResult r = planner->plan(start, {goal}, params);
  ASSERT_EQ(r.status, PlanStatus::Solved) << r.message;
  EXPECT_EQ(r.strategy, "whole group");
  EXPECT_TRUE(dense_path_free(*planner, r.path));
  EXPECT_TRUE(r.path.back().isApprox(goal));
}

// A goal 0.05 mm from an obstacle, closer than the 0.1 mm verify_clearance: reached, with the
// path verified at half the goal's clearance; beside a farther goal it is dropped instead.
TEST(MotionPlanner, GoalCloserThanTheVerificationClearanceIsReachedWithTheMarginItLeaves) {
  MedarmCase c;
  KinematicsData kin(*c.robot.model);
  forward_kinematics(*c.robot.model, kin, c.goal_full);
  SceneShape near_ball;
  near_ball.type = GeometryType::Sphere;
  near_ball.radius = 0.02;
  near_ball.pose.translation() =
      frame_pose(*c.robot.model, kin, c.robot.model->frame("left_tool")).translation() +
      Eigen::Vector3d(0.0, 0.0, -0.15);
  c.scene.objects.push_back({"near_ball", {near_ball}});
  ASSERT_GT(c.planner()->checker().clearance(c.goal_full), 1e-3);
  // Growing the ball's radius shortens every distance to it by as much; the clearance is the
  // smallest of all distances, so grow until the ball's is that one.
  const double target = 5e-5;
  auto planner = c.planner();
  for (int i = 0; i < 20; ++i) {
    const double gap = planner->checker().clearance(c.goal_full) - target;
    if (std::abs(gap) < 1e-9) break;
    c.scene.objects.back().shapes[0].radius += gap;
    planner = c.planner();
  }
  ASSERT_NEAR(planner->checker().clearance(c.goal_full), target, 1e-7);
  const Eigen::VectorXd start = planner->group().extract(c.start_full);
  const Eigen::VectorXd goal = planner->group().extract(c.goal_full);
  PlannerParams params;
  params.time_limit = 5.0;
  const PlanResult r = planner->plan(start, {goal}, params);
  ASSERT_EQ(r.status, PlanStatus::Solved) << r.message;
  EXPECT_NEAR(r.verify_clearance, 0.5 * target, 1e-7);
  EXPECT_TRUE(r.path.back().isApprox(goal));
  EXPECT_TRUE(dense_path_free(*planner, r.path));
  for (size_t k = 1; k < r.path.size(); ++k)
    EXPECT_TRUE(planner->verify_segment(r.path[k - 1], r.path[k], r.verify_clearance));

  // With a farther alternative the close goal is not used and d_min stays as asked.
  Eigen::VectorXd far = goal;
  far[0] += 0.2;
  Eigen::VectorXd far_full = c.goal_full;
  planner->group().insert(far, far_full);
  ASSERT_GT(planner->checker().clearance(far_full), params.verify_clearance);
  const PlanResult both = planner->plan(start, {goal, far}, params);
  ASSERT_EQ(both.status, PlanStatus::Solved) << both.message;
  EXPECT_EQ(both.goal_index, 1);
  EXPECT_EQ(both.verify_clearance, params.verify_clearance);
}

TEST(MotionPlanner, EveryNamedPlannerSolvesIt) {
  MedarmCase c;
  auto planner = c.planner();
  const Eigen::VectorXd start = planner->group().extract(c.start_full);
  const Eigen::VectorXd goal = planner->group().extract(c.goal_full);
  for (const std::string name :
       {"RRTConnect", "RRT*", "BIT*", "PRM*", "KPIECE1", "RRTConnectkConfigDefault"}) {
    PlannerParams params;
    params.planner = name;
    params.time_limit = 5.0;
    const PlanResult r = planner->plan(start, {goal}, params);
    EXPECT_EQ(r.status, PlanStatus::Solved) << name << ": " << r.message;
    if (r.status == PlanStatus::Solved) {
      EXPECT_TRUE(dense_path_free(*planner, r.path)) << name;
    }
  }
}

TEST(MotionPlanner, SameSeedSamePath) {
  MedarmCase c;
  auto a = c.planner();
  auto b = c.planner();
  const Eigen::VectorXd start = a->group().extract(c.start_full);
  const Eigen::VectorXd goal = a->group().extract(c.goal_full);
  PlannerParams params;
  params.seed = 42;
  params.restart_after = 0.0;
  params.time_limit = 5.0;
  const PlanResult ra = a->plan(start, {goal}, params);
  const PlanResult rb = b->plan(start, {goal}, params);
  ASSERT_EQ(ra.status, PlanStatus::Solved);
  ASSERT_EQ(rb.status, PlanStatus::Solved);
  ASSERT_EQ(ra.path.size(), rb.path.size());
  for (size_t k = 0; k < ra.path.size(); ++k) EXPECT_TRUE(ra.path[k].isApprox(rb.path[k], 1e-12));
}

TEST(MotionPlanner, SeveralGoalsAnyOneReached) {
  MedarmCase c;
  auto planner = c.planner();
  const Eigen::VectorXd start = planner->group().extract(c.start_full);
  Eigen::VectorXd bad = planner->group().extract(c.goal_full);
  bad[0] = 1e3;  // outside the limits: dropped
  const Eigen::VectorXd goal = planner->group().extract(c.goal_full);
  const PlanResult r = planner->plan(start, {bad, goal}, PlannerParams{});
  ASSERT_EQ(r.status, PlanStatus::Solved) << r.message;
  EXPECT_EQ(r.goal_index, 1);
}

TEST(MotionPlanner, InvalidStartsAndGoalsAreReportedNotPlanned) {
  MedarmCase c;
  auto planner = c.planner();
  const Eigen::VectorXd start = planner->group().extract(c.start_full);
  const Eigen::VectorXd mid = 0.5 * (start + planner->group().extract(c.goal_full));
  const PlanResult g = planner->plan(start, {mid}, PlannerParams{});
  EXPECT_EQ(g.status, PlanStatus::InvalidGoal);
  EXPECT_NE(g.message.find("ball"), std::string::npos) << g.message;
  const PlanResult s = planner->plan(mid, {start}, PlannerParams{});
  EXPECT_EQ(s.status, PlanStatus::InvalidStart);
  Eigen::VectorXd out = start;
  out[2] = 100.0;
  const PlanResult l = planner->plan(out, {start}, PlannerParams{});
  EXPECT_EQ(l.status, PlanStatus::InvalidStart);
  EXPECT_NE(l.message.find("left_joint3"), std::string::npos) << l.message;
  EXPECT_THROW(planner->plan(Eigen::VectorXd::Zero(3), {start}, PlannerParams{}), Error);
  Eigen::VectorXd nan = start;
  nan[1] = std::nan("");
  EXPECT_THROW(planner->plan(nan, {start}, PlannerParams{}), Error);
  PlannerParams unknown;
  unknown.planner = "NoSuchPlanner";
  try {
    planner->plan(start, {planner->group().extract(c.goal_full)}, unknown);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("RRTConnect"), std::string::npos) << e.what();
  }
}

TEST(MotionPlanner, OneJointBlockedIsInfeasibleWithinTheTimeLimit) {
  MedarmCase c;
  // Only the left shoulder joint moves: the ball blocks the only (1-D) way.
  auto planner = c.planner({"left_joint2"});
  Eigen::VectorXd start(1), goal(1);
  start << c.start_full[c.robot.model->joints()[c.robot.model->find_joint("left_joint2")].q_index];
  goal << -1.2;
  // Put a ball on the swept path of the tool between the two.
  SceneShape ball;
  ball.type = GeometryType::Sphere;
  ball.radius = 0.05;
  Eigen::VectorXd q = c.start_full;
  q[c.robot.model->joints()[c.robot.model->find_joint("left_joint2")].q_index] =
      0.5 * (start[0] + goal[0]);
  KinematicsData kin(*c.robot.model);
  forward_kinematics(*c.robot.model, kin, q);
  ball.pose.translation() =
      frame_pose(*c.robot.model, kin, c.robot.model->frame("left_tool")).translation();
  c.scene.objects = {{"ball", {ball}}};
  planner = c.planner({"left_joint2"});
  ASSERT_TRUE(planner->valid(start));
  ASSERT_TRUE(planner->valid(goal));
  PlannerParams params;
  params.time_limit = 0.3;
  const auto t0 = std::chrono::steady_clock::now();
  const PlanResult r = planner->plan(start, {goal}, params);
  const double elapsed =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(r.status, PlanStatus::NoSolution) << r.message;
  EXPECT_LT(elapsed, 5.0);  // bounded by the time limit, not a hang (generous for slow CI)
}

TEST(MotionPlanner, ContinuousVerificationCatchesWhatCoarseChecksMiss) {
  Robot robot = load_robot("medarm");
  Eigen::VectorXd a_full = state(robot, "home");
  Eigen::VectorXd b_full = a_full;
  const int j1 = robot.model->joints()[robot.model->find_joint("left_joint1")].q_index;
  b_full[j1] = a_full[j1] + 1.0;
  // A thin plate where the tool passes at t = 0.37 of the motion: a 0.5 rad resolution checks
  // only t = 0.5 and the ends.
  Eigen::VectorXd probe = a_full;
  probe[j1] = a_full[j1] + 0.37;
  KinematicsData kin(*robot.model);
  forward_kinematics(*robot.model, kin, probe);
  SceneShape plate;
  plate.type = GeometryType::Sphere;
  plate.radius = 0.01;
  plate.pose.translation() =
      frame_pose(*robot.model, kin, robot.model->frame("left_tool")).translation();
  Scene scene;
  scene.objects.push_back({"pin", {plate}});
  auto cm = std::make_shared<CollisionModel>(robot.model, &*robot.srdf, scene);
  MotionPlanner planner(cm, make_group(*robot.model, "left", left_arm_joints()), a_full);
  const Eigen::VectorXd a = planner.group().extract(a_full), b = planner.group().extract(b_full);
  ASSERT_TRUE(planner.valid(a));
  ASSERT_TRUE(planner.valid(b));
  EXPECT_TRUE(planner.motion_valid(a, b, 0.5));      // the coarse check misses the pin
  EXPECT_FALSE(planner.verify_segment(a, b, 1e-4));  // the continuous one does not
  // Without the pin the same segment passes, with its clearance reported.
  auto clean = std::make_shared<CollisionModel>(robot.model, &*robot.srdf, Scene{});
  MotionPlanner free_planner(clean, make_group(*robot.model, "left", left_arm_joints()), a_full);
  double clearance = std::numeric_limits<double>::infinity();
  EXPECT_TRUE(free_planner.verify_segment(a, b, 1e-4, &clearance));
  EXPECT_GT(clearance, 1e-4);
}

// verify_segment (per-item horizons) against dense sampling on random short segments of
// Baxter's arms in a MotionBenchMaker shelf: a segment it passes keeps more than d_min / 2 of
// clearance at every one of 400 samples, and a segment whose samples collide never passes.
TEST(MotionPlanner, VerificationAgreesWithDenseSamplingOnBaxterSegments) {
  const auto urdf = test::shared_file("robots/baxter/baxter_spherized.urdf");
  const auto srdf_path = test::shared_file("robots/baxter/baxter.srdf");
  const auto archive = test::shared_file("benchmarks/mbm-baxter/problems.tar.bz2");
  if (!urdf || !srdf_path || !archive)
    GTEST_SKIP() << "needs ../shared Baxter files (" << test::shared_dir() << ")";
  test::TempDir dir("trajcal-verify");
  const std::string file = "problems/bookshelf_tall_both_arms_easy_baxter/scene0002.yaml";
  ASSERT_EQ(
      std::system(("tar -xjf '" + *archive + "' -C '" + dir.path().string() + "' " + file).c_str()),
      0);
  Robot robot = load_robot(*urdf);
  const Srdf srdf = load_srdf_file(*srdf_path);
  const Scene scene = load_moveit_scene_file((dir.path() / file).string());
  auto cm = std::make_shared<CollisionModel>(robot.model, &srdf, scene);
  MotionPlanner planner(cm, make_group(*robot.model, "both", baxter_arm_joints()),
                        robot.model->neutral_configuration());
  CollisionChecker dense(cm);
  const PlanningGroup& g = planner.group();
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const double d_min = 1e-3;
  int passed = 0, refused = 0, colliding = 0;
  for (int trial = 0; trial < 150; ++trial) {
    Eigen::VectorXd a(g.size()), b(g.size());
    for (int i = 0; i < g.size(); ++i) {
      a[i] = g.lower[i] + unit(rng) * (g.upper[i] - g.lower[i]);
      b[i] = std::clamp(a[i] + 0.6 * (unit(rng) - 0.5), g.lower[i], g.upper[i]);
    }
    if (!planner.valid(a)) continue;
    double smallest = std::numeric_limits<double>::infinity();
    Eigen::VectorXd full = robot.model->neutral_configuration();
    for (int k = 0; k <= 400; ++k) {
      g.insert(a + (b - a) * (k / 400.0), full);
      smallest = std::min(smallest, dense.clearance(full));
    }
    const bool ok = planner.verify_segment(a, b, d_min);
    if (ok) {
      ++passed;
      EXPECT_GT(smallest, 0.5 * d_min) << "trial " << trial;
    } else {
      ++refused;
    }
    if (smallest <= 0.0) {
      ++colliding;
      EXPECT_FALSE(ok) << "trial " << trial;
    }
  }
  // Both outcomes occur, so the comparison means something.
  EXPECT_GT(passed, 10);
  EXPECT_GT(colliding, 5);
}

// verify_segment restricted to some body pairs (the arm-against-arm pairs, as the arm-by-arm
// planner uses it) against dense sampling of exactly those pairs' distances.
TEST(MotionPlanner, PairRestrictedVerificationAgreesWithDenseSamplingOfThosePairs) {
  const auto urdf = test::shared_file("robots/baxter/baxter_spherized.urdf");
  const auto srdf_path = test::shared_file("robots/baxter/baxter.srdf");
  if (!urdf || !srdf_path)
    GTEST_SKIP() << "needs ../shared Baxter files (" << test::shared_dir() << ")";
  Robot robot = load_robot(*urdf);
  const Srdf srdf = load_srdf_file(*srdf_path);
  auto cm = std::make_shared<CollisionModel>(robot.model, &srdf, Scene{});
  MotionPlanner planner(cm, make_group(*robot.model, "both", baxter_arm_joints()),
                        robot.model->neutral_configuration());
  const auto side = [&](int body) { return cm->bodies()[body].name.substr(0, 5); };
  std::vector<char> between_arms;
  for (const auto& bp : cm->body_pairs()) {
    const std::string a = side(bp.a), b = side(bp.b);
    between_arms.push_back((a == "left_" && b.rfind("right", 0) == 0) ||
                           (b == "left_" && a.rfind("right", 0) == 0));
  }
  ASSERT_GT(std::count(between_arms.begin(), between_arms.end(), 1), 0);
  CollisionChecker dense(cm);
  const PlanningGroup& g = planner.group();
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const double d_min = 1e-3;
  int passed = 0, colliding = 0;
  std::vector<double> world, pairs;
  for (int trial = 0; trial < 300; ++trial) {
    Eigen::VectorXd a(g.size()), b(g.size());
    for (int i = 0; i < g.size(); ++i) {
      a[i] = g.lower[i] + unit(rng) * (g.upper[i] - g.lower[i]);
      b[i] = std::clamp(a[i] + 1.2 * (unit(rng) - 0.5), g.lower[i], g.upper[i]);
    }
    double smallest = std::numeric_limits<double>::infinity();
    Eigen::VectorXd full = robot.model->neutral_configuration();
    for (int k = 0; k <= 400; ++k) {
      g.insert(a + (b - a) * (k / 400.0), full);
      dense.body_distances(full, 10.0, world, pairs);  // exact everywhere
      for (size_t p = 0; p < pairs.size(); ++p)
        if (between_arms[p]) smallest = std::min(smallest, pairs[p]);
    }
    const bool ok = planner.verify_segment(a, b, d_min, nullptr, &between_arms);
    if (ok) {
      ++passed;
      EXPECT_GT(smallest, 0.5 * d_min) << "trial " << trial;
    }
    if (smallest <= 0.0) {
      ++colliding;
      EXPECT_FALSE(ok) << "trial " << trial;
    }
  }
  EXPECT_GT(passed, 10);
  EXPECT_GT(colliding, 3);
}

TEST(MotionPlanner, SolvesMotionBenchMakerBaxterProblems) {
  const auto urdf = test::shared_file("robots/baxter/baxter_spherized.urdf");
  const auto srdf_path = test::shared_file("robots/baxter/baxter.srdf");
  const auto archive = test::shared_file("benchmarks/mbm-baxter/problems.tar.bz2");
  if (!urdf || !srdf_path || !archive)
    GTEST_SKIP() << "needs ../shared Baxter files (" << test::shared_dir() << ")";
  test::TempDir dir("trajcal-mbm");
  const std::string set = "problems/bookshelf_tall_both_arms_easy_baxter/";
  const std::vector<std::string> ids = {"0301", "0002", "0010"};
  std::string files;
  for (const auto& id : ids)
    files += " " + set + "scene" + id + ".yaml " + set + "request" + id + ".yaml";
  ASSERT_EQ(
      std::system(("tar -xjf '" + *archive + "' -C '" + dir.path().string() + "'" + files).c_str()),
      0);
  Robot robot = load_robot(*urdf);
  const Srdf srdf = load_srdf_file(*srdf_path);
  int solved = 0, valid = 0;
  for (const auto& id : ids) {
    const Scene scene =
        load_moveit_scene_file((dir.path() / (set + "scene" + id + ".yaml")).string());
    const MotionPlanRequest req =
        load_motion_plan_request_file((dir.path() / (set + "request" + id + ".yaml")).string());
    Eigen::VectorXd base = robot.model->neutral_configuration();
    for (const auto& [name, value] : req.start)
      if (const int j = robot.model->find_joint(name);
          j >= 0 && robot.model->joints()[j].is_independent())
        base[robot.model->joints()[j].q_index] = value;
    std::vector<std::string> joints;
    Eigen::VectorXd goal(static_cast<int>(req.goal.size()));
    for (size_t i = 0; i < req.goal.size(); ++i) {
      joints.push_back(req.goal[i].first);
      goal[static_cast<int>(i)] = req.goal[i].second;
    }
    auto cm = std::make_shared<CollisionModel>(robot.model, &srdf, scene);
    MotionPlanner planner(cm, make_group(*robot.model, req.group_name, joints), base);
    PlannerParams params;
    params.time_limit = 10.0;
    const PlanResult r = planner.plan(planner.group().extract(base), {goal}, params);
    if (r.status == PlanStatus::InvalidGoal) continue;
    ++valid;
    if (r.status == PlanStatus::Solved) {
      ++solved;
      EXPECT_TRUE(dense_path_free(planner, r.path)) << "problem " << id;
    }
  }
  EXPECT_GT(valid, 0);
  EXPECT_EQ(solved, valid);
}

}  // namespace
}  // namespace trajcal
