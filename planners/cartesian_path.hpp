#pragma once
// Cartesian trajectories executed through IK (seed paper §4.2): every sample of a Cartesian
// (3-D position) trajectory is solved by IK warm-started from the previous sample's solution,
// holding the start orientation (or position only). Reports the IK -> FK overlap error along
// the path and joint-limit and joint-velocity feasibility.
#include <Eigen/Core>
#include <string>
#include <vector>

#include "planners/feedrate.hpp"
#include "problems/chain.hpp"

namespace trajcal {

struct CartesianIkParams {
  std::string backend = "ceres";
  double tolerance = 1e-7;       // m and rad, per sample
  double timeout_s = 0.005;      // per sample
  bool hold_orientation = true;  // false: position-only targets
};

struct CartesianIkResult {
  bool success = false;  // every sample solved, within limits and joint velocity limits
  std::string message;
  std::vector<Eigen::VectorXd> q;      // one joint vector per trajectory sample
  double max_position_error = 0.0;     // max |FK(q_k) - x_k| [m] (the IK -> FK overlap error)
  double max_orientation_error = 0.0;  // [rad] (0 with hold_orientation = false)
  int failed_samples = 0;
  bool within_limits = true;
  Eigen::VectorXd max_joint_velocity;  // max |q_k - q_{k-1}| / T per joint [rad/s]
  bool velocity_feasible = true;       // max_joint_velocity <= the chain's velocity limits
  double time_us = 0.0;
};

// `trajectory` samples have 3-D positions in the chain's base frame; q_start seeds the first
// IK and fixes the held orientation (FK(q_start)). Throws trajcal::Error for a trajectory that
// is not 3-D or a q_start of the wrong size.
CartesianIkResult solve_cartesian_path(const Chain& chain, const Eigen::VectorXd& q_start,
                                       const TrajectoryResult& trajectory,
                                       const CartesianIkParams& params = {});

}  // namespace trajcal
