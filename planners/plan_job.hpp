#pragma once
// Plan jobs: the main job of trajcal. One YAML file says which robot, scene, planning group,
// start and goal(s); run_plan_job() turns it into a verified, collision-free, time-parameterised
// joint trajectory (CSV) and a report (JSON).
//
// Job YAML (paths relative to the job file; every key optional unless marked):
//   name: reach_vial            # default: the file stem; letters, digits, '.', '_', '-'
//   description: ...            # free text, ignored
//   robot: medarm               # bundled robot name, or a robot YAML / URDF path (default medarm)
//   srdf: path.srdf             # else the robot's own SRDF, else generate_disabled_collisions
//   scene: ../scenes/x.yaml     # MoveIt or compact scene (load_scene_file); default: empty
//   group: both_arms            # SRDF group | robot chain name | [joint, ...]
//                               # default: the joints of both dual-arm chains (or all joints)
//   start: ready                # REQUIRED. SRDF group_state | [values in group order] |
//                               # {joint: value}; joints it does not name keep the limit
//                               # midpoints; start fixes the joints outside the group too
//   goal: GOAL                  # one of goal / goals / coordinated is REQUIRED
//   goals: [GOAL, ...]          # alternatives, any one reached
//   coordinated: {object_from: POSE, object_to: POSE, grasp_left: POSE, grasp_right: POSE,
//                 steps: 20, ik_timeout_ms: 20}
//   planner: {name: RRTConnect, time_limit: 1.0, range: 0.5, resolution: 0.1, seed: 1,
//             restart_after: 0.08, optimize: false, exact_neighbors: false,
//             decompose: true, decompose_time_fraction: 0.5,
//             shortcut_iterations: 50,
//             simplify_time_limit: 0.5, verify_clearance: 1e-4, max_replans: 2}
//   smoothing: {enabled: true, velocity_scale: 0.5, acceleration: 2.0, jerk: 20.0,
//               sample_period: 0.001, chord_tolerance: 1e-5}
//
// GOAL: the forms of `start` (a group state contributes its group joints; joints it does not
// name keep their start values; a {joint: value} map may only name group joints), or
//   {pose: POSE, chain: left_arm}                           # robot chain name or BASE:TIP
//   {left: POSE, right: POSE}                               # both tool frames (dual arm)
//   {object: POSE, grasp_left: POSE, grasp_right: POSE}     # held object
// each with optional ik_solutions (default 4) and ik_timeout_ms (default 20).
// POSE: "x y z qw qx qy qz" (m, unit quaternion w first, in the chain's base frame), or
// {xyz: [x, y, z], rpy: [r, p, y]} (rad, URDF convention), {xyz, rpy_deg}, {xyz, quat: [w, x, y,
// z]}. A grasp is the object's pose in that tool's frame.
//
// Pose goals are solved by IK (solvers/ make_ik_solver "ceres"): the first seed is the start,
// the next ones random within the group bounds; chain joints outside the group are held at
// their start values. Up to ik_solutions distinct solutions that MotionPlanner::valid accepts
// become alternative OMPL goal states (IK budget: ik_solutions x ik_timeout_ms per goal).
//
// A coordinated move carries a held object with both hands: the object pose is interpolated
// from object_from to object_to (linear position, slerp orientation) in `steps` steps; each
// step is held-object IK warm-started from the previous solution (step 0 from the start); every
// joint-space segment is checked with MotionPlanner::verify_segment. The trajectory starts at
// the step-0 solution. The relative-pose error between the tools is reported along the
// waypoints and along the trajectory samples. (The held object itself is not a collision body.)
//
// Smoothing: fit_nurbs through the verified waypoints (end tangents along the first and last
// segments; control points clamped to the joint limits, so by the convex-hull property the
// curve cannot leave them), plan_trajectory with per-joint velocity limits = URDF velocity x
// velocity_scale, acceleration / jerk limits and sample_period; then every consecutive pair of
// samples is verified with MotionPlanner::verify_segment (clearance planner.verify_clearance,
// or the plan's lowered one) and checked against the joint limits. Where it fails, every
// waypoint segment gets its midpoint (for coordinated moves: solved by IK at the mid object
// pose) and the fit is redone, up to max_densify (8) times. Then a path follows its verified
// waypoints instead, every segment from rest to rest (report: stops_at_waypoints); a
// coordinated move fails with "smoothing_failed".
// With smoothing disabled the trajectory is the waypoints themselves, each segment timed at the
// scaled velocity limits.
//
// Errors in job files: trajcal::Error "FILE:LINE: field: what" (yaml-cpp marks): unknown keys,
// wrong joint counts, unknown joints / states / chains / groups, NaN, missing files, bad values.
#include <Eigen/Geometry>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "planners/collision.hpp"
#include "planners/motion_planner.hpp"
#include "problems/robot.hpp"
#include "problems/scene.hpp"
#include "problems/srdf.hpp"

namespace trajcal {

enum class PlanGoalKind { Joints, Pose, DualPose, HeldObject };

struct PlanGoal {
  PlanGoalKind kind = PlanGoalKind::Joints;
  std::string where;                                       // "FILE:LINE" of the goal, for messages
  Eigen::VectorXd q;                                       // Joints: group coordinates
  std::string chain;                                       // Pose: robot chain name or BASE:TIP
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();  // Pose
  Eigen::Isometry3d left = Eigen::Isometry3d::Identity(), right = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d object = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d grasp_left = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d grasp_right = Eigen::Isometry3d::Identity();
  int ik_solutions = 4;
  double ik_timeout_ms = 20.0;
};

struct CoordinatedMove {
  Eigen::Isometry3d object_from = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d object_to = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d grasp_left = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d grasp_right = Eigen::Isometry3d::Identity();
  int steps = 20;
  double ik_timeout_ms = 20.0;  // per step
  double max_joint_step = 0.5;  // rad: a larger jump between steps is an IK branch switch
};

struct SmoothingParams {
  bool enabled = true;
  double velocity_scale = 0.5;    // x URDF velocity limit
  double acceleration = 2.0;      // rad/s^2, every joint
  double jerk = 20.0;             // rad/s^3, every joint
  double sample_period = 0.001;   // s
  double chord_tolerance = 1e-5;  // rad
  // Midpoint rounds when the samples fail verification. 8: on 145 MotionBenchMaker Baxter
  // paths 104 needed a round, the worst 6 (with 4, two of them failed).
  int max_densify = 8;
  // Sample verification: blocks of samples certified at once by one verify_segment with a
  // deviation margin (plan_job.cpp, verify_samples), or "pairs": every consecutive pair.
  bool verify_blocks = true;
};

struct PlanJob {
  std::string name;
  std::string source;      // the job file
  std::string robot_path;  // resolved robot file
  std::string srdf_path;   // "" when the robot's own SRDF or a generated one is used
  std::string scene_path;  // "" for no scene
  std::shared_ptr<const Robot> robot;
  std::shared_ptr<const Srdf> srdf;  // the one in effect (job's, robot's or generated)
  std::shared_ptr<const Scene> scene;
  std::string group_name;
  std::vector<std::string> group_joints;
  Eigen::VectorXd base;   // full configuration at the start (joints outside the group too)
  Eigen::VectorXd start;  // group coordinates
  std::vector<PlanGoal> goals;
  std::optional<CoordinatedMove> coordinated;
  PlannerParams planner;
  SmoothingParams smoothing;
};

// Loaded robots, SRDFs, scenes, collision models and motion planners, keyed by file paths (and
// group joints), so the jobs of one batch worker reuse their setup. Not thread-safe: one cache
// per thread.
class PlanJobCache {
 public:
  PlanJobCache();
  ~PlanJobCache();
  PlanJobCache(const PlanJobCache&) = delete;
  PlanJobCache& operator=(const PlanJobCache&) = delete;

  std::shared_ptr<const Robot> robot(const std::string& path);
  std::shared_ptr<const Srdf> srdf_file(const std::string& path);
  // generate_disabled_collisions for a robot without an SRDF (slow: cached per robot file).
  std::shared_ptr<const Srdf> generated_srdf(const std::string& robot_path,
                                             const std::shared_ptr<const Robot>& robot);
  std::shared_ptr<const Scene> scene(const std::string& path);
  std::shared_ptr<const CollisionModel> collision_model(const PlanJob& job);
  // The planner for the job's robot, SRDF, scene and group; its base is set to job.base.
  MotionPlanner& planner(const PlanJob& job);

  struct Stats {
    int robots = 0, srdfs = 0, scenes = 0, collision_models = 0, planners = 0;  // built
    int hits = 0;  // lookups served from the cache
  };
  const Stats& stats() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Throws trajcal::Error "FILE:LINE: ..." (see the header comment). `defaults` is a JSON object
// {"planner": {...}, "smoothing": {...}} (from a batch manifest) whose fields the job's own
// override; `cache` (optional) supplies already loaded robots and scenes.
PlanJob load_plan_job(const std::string& path, const nlohmann::json& defaults = {},
                      PlanJobCache* cache = nullptr);
// Throws trajcal::Error naming the bad field of a defaults object (unknown key, wrong type).
void check_plan_job_defaults(const nlohmann::json& defaults, const std::string& what = "defaults");

struct PlanJobReport {
  std::string status;  // solved, no_solution, invalid_start, invalid_goal, ik_failed,
                       // smoothing_failed, error
  std::string message;
  nlohmann::json json;         // the report (also written to OUT/NAME.json)
  std::string trajectory_csv;  // OUT/NAME.csv, "" when not solved
  std::string report_json;     // OUT/NAME.json
  bool solved() const { return status == "solved"; }
};

// Runs the job and writes OUT/NAME.csv (solved only: header "t," + group joint names, then one
// row per sample; s, rad / m) and OUT/NAME.json (always), each through a temporary file in OUT
// renamed into place. On failure a stale OUT/NAME.csv from an earlier run is removed. Never
// throws for planning failures (status "error" for unexpected exceptions); throws
// trajcal::Error only when OUT cannot be created or written.
PlanJobReport run_plan_job(const PlanJob& job, const std::string& out_dir,
                           PlanJobCache* cache = nullptr);

// run_plan_job's smoothing of a verified joint path on its own (for benchmarks): NURBS fit,
// feed-rate plan at the scaled URDF limits, every sample within the joint bounds, the sample
// polyline verified with `clearance` (PlanResult::verify_clearance), densify-and-refit rounds.
struct SmoothingReport {
  bool ok = false;
  std::string problem;  // what failed; "" when ok
  int samples = 0, densify_rounds = 0;
  bool stops_at_waypoints = false;  // the verified waypoints followed, stopping at each
  double duration_s = 0.0;          // of the trajectory
  double time_s = 0.0;              // fit + feed-rate planning + verification, wall clock
  double min_clearance = 0.0;       // m, along the verified samples
  // max over joints and samples of |velocity| / URDF velocity limit (joints with a limit);
  // at most SmoothingParams::velocity_scale when the limits hold
  double max_velocity_ratio = 0.0;
  // max over joints and samples of |acceleration| / SmoothingParams::acceleration
  double max_acceleration_ratio = 0.0;
};
SmoothingReport smooth_path(const SmoothingParams& params, MotionPlanner& planner,
                            const std::vector<Eigen::VectorXd>& waypoints, double clearance);

}  // namespace trajcal
