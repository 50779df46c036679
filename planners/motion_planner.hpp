#pragma once
// Collision-free joint-space planning with OMPL over a planning group (one arm, both arms, or
// any joint list), our collision checker as the state validity checker and a motion validator
// with a configurable check resolution; then shortcutting and a conservative verification of
// the returned path.
//
// Verification (why the returned path is collision-free, not just sampled): conservative
// advancement along each straight joint-space segment q(t) = a + t (b - a). Each body's points
// move at most D_b = sum_j |dq_j| rho(j, b) per unit t (joints j above it), and two bodies
// approach each other at most at D_ab, the same sum over the joints above one but not the
// other (CollisionModel::body_rho). At t the exact distances (bounding-sphere lower bounds for
// pairs farther than 5 cm) therefore guarantee no contact for a step of (d - d_min/2) / D for
// every body and body pair. Each item keeps that horizon and is measured again only when the
// check reaches it; the check advances to the nearest horizon until t = 1, where every item is
// measured. A segment passes when every distance stays above d_min
// (PlannerParams::verify_clearance), so the whole continuous motion is collision-free with
// margin d_min / 2.
//
// Independent arms (PlannerParams::decompose): each arm is planned by its own MotionPlanner on
// the sub-group with the other arm held, so every piece is verified as above; when the arm
// paths run at once, each arm still moves along segments verified against the scene and
// itself, and only the body pairs between the arms are verified again (verify_segment's
// pairs_only).
//
// One MotionPlanner per thread (it owns a CollisionChecker, the OMPL setup and the planners of
// its independent chains).
#include <Eigen/Core>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "planners/collision.hpp"

namespace trajcal {

struct PlanningGroup {
  std::string name;
  std::vector<int> q_indices;  // into the full configuration
  std::vector<std::string> joint_names;
  Eigen::VectorXd lower, upper;  // bounds (unbounded joints: [-pi, pi] around 0)
  int size() const { return static_cast<int>(q_indices.size()); }
  Eigen::VectorXd extract(const Eigen::VectorXd& full) const;
  void insert(const Eigen::VectorXd& group_q, Eigen::VectorXd& full) const;
};

// By joint names (in that order). Throws trajcal::Error naming an unknown or fixed joint.
PlanningGroup make_group(const Model& model, const std::string& name,
                         const std::vector<std::string>& joint_names);

// Planner names accepted (OMPL geometric planners; MoveIt-style "RRTConnectkConfigDefault"
// and "RRT*" / "BIT*" / "PRM*" spellings too).
std::vector<std::string> planner_names();

struct PlannerParams {
  std::string planner = "RRTConnect";
  double time_limit = 1.0;  // s, for the search
  double range = 0.5;       // rad, planner step (0: OMPL's default)
  // Largest joint step (max over joints, rad / m) between states checked by the motion
  // validator during the search.
  double resolution = 0.1;
  unsigned long seed = 1;  // our samplers and shortcutting; OMPL's own RNG once per process
  // Restart the search with a fresh tree after this many seconds, doubling each time
  // (0: one run for the whole time limit).
  double restart_after = 0.08;
  // RRTConnect's nearest neighbours (planners/nearest_neighbors.hpp): false (default) samples
  // 1 + sqrt(n) tree nodes per query like OMPL's NearestNeighborsSqrtApprox; true scans them
  // all. On the 1,470 valid Baxter problems the approximate search gave a median of 44 ms
  // against 62 ms exact at the same success rate (96.9 / 96.8 %): the tree grows a little less
  // evenly, but each query stops costing O(n).
  bool exact_neighbors = false;
  bool optimize = false;             // optimizing planners: false stops at the first solution
  int shortcut_iterations = 50;      // random shortcut attempts after the greedy vertex reduction
  double simplify_time_limit = 0.5;  // s
  double verify_clearance = 1e-4;    // m: d_min of the verification (header comment)
  int max_replans = 2;               // when verification fails: replan with resolution / 4
  // Arm by arm first: when the group splits into independent chains (two arms: no joint of one
  // moves a link of the other), plan one chain at a time with the others held still (each a
  // search in 7-D instead of 14-D), run the chains' paths at the same time where they stay clear
  // of each other (else one after the other), then shortcut in the whole group. Up to
  // `decompose_time_fraction` of the time limit goes to this (both chain orders); the whole
  // group is searched with what is left when it fails. false: whole group only.
  bool decompose = true;
  double decompose_time_fraction = 0.5;
};

enum class PlanStatus { Solved, NoSolution, InvalidStart, InvalidGoal, Error };
const char* to_string(PlanStatus status);

struct PlanResult {
  PlanStatus status = PlanStatus::Error;
  std::string message;
  std::vector<Eigen::VectorXd> path;  // group coordinates, start first, verified
  int raw_waypoints = 0;
  double planning_time_s = 0.0, simplification_time_s = 0.0, verification_time_s = 0.0;
  double path_length = 0.0;    // joint space, Euclidean (rad)
  double min_clearance = 0.0;  // m, over the returned waypoints and verification states
  // m: the d_min the path was verified with: PlannerParams::verify_clearance, or half the
  // start's / goal's own clearance when that is smaller (MotionPlanner::plan)
  double verify_clearance = 0.0;
  int goal_index = -1;  // which goal was reached
  int replans = 0;
  int restarts = 0;  // planner runs (1 without restarts)
  // "whole group"; "chains at once: A, B" or "chain by chain: A, B" (PlannerParams::decompose:
  // the chains, by their first joint, planned one after the other, then run at the same time,
  // or one after the other when that collides; before shortcutting).
  std::string strategy = "whole group";
  int repairs = 0;  // segments that failed verification and were replanned locally
  long long motion_checks = 0;
  CollisionCounters collisions;  // during this plan() only
};

class MotionPlanner {
 public:
  // `base` supplies the joints outside the group (head, grippers, ...), full configuration.
  MotionPlanner(std::shared_ptr<const CollisionModel> model, PlanningGroup group,
                Eigen::VectorXd base);
  ~MotionPlanner();
  MotionPlanner(const MotionPlanner&) = delete;
  MotionPlanner& operator=(const MotionPlanner&) = delete;

  const PlanningGroup& group() const { return group_; }
  CollisionChecker& checker() { return checker_; }
  void set_base(const Eigen::VectorXd& base);

  bool valid(const Eigen::VectorXd& group_q);
  // Discrete check at `resolution` (max joint step) in bisection order.
  bool motion_valid(const Eigen::VectorXd& a, const Eigen::VectorXd& b, double resolution);
  // Conservative advancement along a straight segment (header comment): true when the whole
  // motion keeps a clearance above min_distance; min_clearance gets the smallest seen.
  // pairs_only (size CollisionModel::body_pairs()): verify only the marked body pairs, for a
  // motion whose other pairs and world distances the caller knows to stay clear.
  bool verify_segment(const Eigen::VectorXd& a, const Eigen::VectorXd& b, double min_distance,
                      double* min_clearance = nullptr,
                      const std::vector<char>* pairs_only = nullptr);

  // Goals: any one of them (OMPL GoalStates). All in group coordinates.
  PlanResult plan(const Eigen::VectorXd& start, const std::vector<Eigen::VectorXd>& goals,
                  const PlannerParams& params);

 private:
  struct Ompl;
  bool search(const Eigen::VectorXd& start, const std::vector<Eigen::VectorXd>& goals,
              const PlannerParams& params, const std::string& planner_name, double time_limit,
              double resolution, std::vector<Eigen::VectorXd>& raw, int& reached, int& runs);
  std::vector<Eigen::VectorXd> shortcut(std::vector<Eigen::VectorXd> path,
                                        const PlannerParams& params, double resolution);
  Eigen::VectorXd& full(const Eigen::VectorXd& group_q);
  // Arm by arm (PlannerParams::decompose): true with `raw` a whole-group path of verified
  // segments; adds the chains' times and counters to `result`.
  bool plan_by_chains(const Eigen::VectorXd& start, const Eigen::VectorXd& goal,
                      const PlannerParams& params, double budget, std::vector<Eigen::VectorXd>& raw,
                      PlanResult& result, CollisionCounters& chain_counters,
                      long long& chain_motion_checks);
  // The chains' paths (chain index, chain coordinates) joined to run at the same time.
  std::vector<Eigen::VectorXd> simultaneous(
      const Eigen::VectorXd& start,
      const std::vector<std::pair<int, std::vector<Eigen::VectorXd>>>& pieces) const;
  std::vector<std::vector<int>> chains_;  // group indices of the independent chains
  std::vector<char> inter_chain_pairs_;   // per body pair: its bodies hang from two chains
  std::vector<std::unique_ptr<MotionPlanner>> chain_planners_;  // made on first use
  // verify_segment with a per-plan() memo: shortcutting verifies most of the final segments
  // already, and its second greedy pass retries the same pairs.
  bool verify_memoized(const Eigen::VectorXd& a, const Eigen::VectorXd& b, double min_distance,
                       double* min_clearance = nullptr);
  struct VerifiedSegment {
    Eigen::VectorXd a, b;
    double min_distance, clearance;
    bool ok;
  };
  std::vector<VerifiedSegment> verified_;

  std::shared_ptr<const CollisionModel> model_;
  PlanningGroup group_;
  Eigen::VectorXd base_, full_;
  CollisionChecker checker_;
  std::unique_ptr<Ompl> ompl_;
  std::mt19937_64 rng_;
  long long motion_checks_ = 0;
  // verify_segment scratch (sized on first use, then reused)
  std::vector<double> world_distance_, pair_distance_, joint_change_, body_rate_, pair_rate_;
  std::vector<double> world_horizon_, pair_horizon_;
  std::vector<char> world_needed_, pair_needed_;
  Eigen::VectorXd delta_full_;
};

double path_length(const std::vector<Eigen::VectorXd>& path);

}  // namespace trajcal
