#include "planners/cartesian_path.hpp"

#include <chrono>
#include <cmath>

#include "problems/error.hpp"
#include "problems/ik_problem.hpp"
#include "solvers/ik_solver.hpp"

namespace trajcal {

CartesianIkResult solve_cartesian_path(const Chain& chain, const Eigen::VectorXd& q_start,
                                       const TrajectoryResult& trajectory,
                                       const CartesianIkParams& params) {
  const auto t0 = std::chrono::steady_clock::now();
  if (q_start.size() != chain.dof())
    throw Error("cartesian path: q_start has " + std::to_string(q_start.size()) +
                " values, chain " + chain.base_frame() + " -> " + chain.tip_frame() + " has " +
                std::to_string(chain.dof()) + " joints");
  if (trajectory.samples.empty()) throw Error("cartesian path: the trajectory has no samples");
  if (trajectory.samples.front().position.size() != 3)
    throw Error("cartesian path: the trajectory must be 3-D (x, y, z), it has " +
                std::to_string(trajectory.samples.front().position.size()) + " axes");
  if (!(params.tolerance > 0) || !(params.timeout_s > 0))
    throw Error("cartesian path: tolerance and timeout must be positive");

  Eigen::Isometry3d target = chain.tip_pose(q_start);
  const Eigen::Matrix3d held = target.linear();
  IkProblem problem = IkProblem::single("path", chain, target);
  problem.position_tolerance = problem.orientation_tolerance = params.tolerance;
  if (!params.hold_orientation) problem.targets[0].kind = IkTargetKind::Position;
  auto solver = make_ik_solver(params.backend, problem);
  IkOptions options;
  options.timeout_s = params.timeout_s;

  CartesianIkResult out;
  const int n = chain.dof();
  out.max_joint_velocity = Eigen::VectorXd::Zero(n);
  out.q.reserve(trajectory.samples.size());
  Eigen::VectorXd q = q_start;
  const double T =
      trajectory.samples.size() > 1 ? trajectory.samples[1].t - trajectory.samples[0].t : 1e-3;
  for (size_t k = 0; k < trajectory.samples.size(); ++k) {
    target.linear() = held;
    target.translation() = trajectory.samples[k].position;
    solver->set_target(0, target);
    const IkResult r = solver->solve(q, options);  // warm start: the previous solution
    if (!r.success()) ++out.failed_samples;
    if (r.q.size() == n) {
      if (k > 0) out.max_joint_velocity = out.max_joint_velocity.cwiseMax((r.q - q).cwiseAbs() / T);
      q = r.q;
    }
    out.q.push_back(q);
    const Eigen::Isometry3d fk = chain.tip_pose(q);
    out.max_position_error =
        std::max(out.max_position_error, (fk.translation() - target.translation()).norm());
    if (params.hold_orientation)
      out.max_orientation_error =
          std::max(out.max_orientation_error, rotation_log(fk.linear() * held.transpose()).norm());
    for (int i = 0; i < n; ++i)
      if (q[i] < chain.lower_limits()[i] - 1e-10 || q[i] > chain.upper_limits()[i] + 1e-10)
        out.within_limits = false;
  }
  for (int i = 0; i < n; ++i)
    if (out.max_joint_velocity[i] > chain.velocity_limits()[i]) out.velocity_feasible = false;
  out.success = out.failed_samples == 0 && out.within_limits && out.velocity_feasible;
  if (out.failed_samples > 0)
    out.message = std::to_string(out.failed_samples) + " of " +
                  std::to_string(trajectory.samples.size()) + " samples had no IK solution";
  else if (!out.velocity_feasible)
    out.message = "the joint motion exceeds a joint velocity limit (slow the Cartesian feed)";
  out.time_us =
      std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
  return out;
}

}  // namespace trajcal
