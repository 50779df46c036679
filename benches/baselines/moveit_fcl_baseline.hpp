#pragma once
// The MoveIt-style planning baseline that `trajcal mbm` and the benches run beside our planner:
// collision checking the way MoveIt's FCL plugin does it — every robot collision shape an FCL
// CollisionObject updated from FK for each state (setTransform + computeAABB), the robot
// objects in a DynamicAABBTreeCollisionManager, the world in another, robot-world through
// manager-vs-manager collide and self-collision through the robot manager's self collide, both
// with a callback that filters pairs through the allowed-collision lists (SRDF, same rigid
// body, scene matrix) — and OMPL's RRTConnect with its default settings (default range unless
// one is given, DiscreteMotionValidator at the default 1 % resolution, simplifySolution).
#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

#include "planners/collision.hpp"
#include "planners/motion_planner.hpp"

namespace trajcal {

class MoveItStyleChecker {
 public:
  explicit MoveItStyleChecker(std::shared_ptr<const CollisionModel> model);
  ~MoveItStyleChecker();
  bool in_collision(const Eigen::Ref<const Eigen::VectorXd>& q);
  long long states() const { return states_; }

  struct Impl;  // FCL objects and managers (public only for the file-local callbacks)

 private:
  std::unique_ptr<Impl> impl_;
  long long states_ = 0;
};

struct BaselineParams {
  double time_limit = 1.0;  // s
  double range = 0.0;       // 0: OMPL's default (0.2 x the space's extent)
  bool simplify = true;
};

struct BaselineResult {
  bool solved = false;
  double planning_time_s = 0.0, simplification_time_s = 0.0;
  double path_length = 0.0;
  long long states_checked = 0;
  std::vector<Eigen::VectorXd> path;
};

// start / goal in group coordinates; `base` the full configuration for the other joints.
BaselineResult plan_moveit_style(std::shared_ptr<const CollisionModel> model,
                                 const PlanningGroup& group, const Eigen::VectorXd& base,
                                 const Eigen::VectorXd& start, const Eigen::VectorXd& goal,
                                 const BaselineParams& params);

}  // namespace trajcal
