#pragma once
// Ipopt backend of the IK problem: settings beyond IkOptions. make_ipopt_ik(problem) in
// ik_solver.hpp uses the defaults below; see solvers/ipopt_ik.cpp for the formulation.
#include <memory>

#include "solvers/ik_solver.hpp"

namespace trajcal {

struct IpoptIkSettings {
  // Targets as boxes instead of equalities: every residual component (m, rad) within
  // +-0.7 * tolerance / sqrt(3), so any point Ipopt accepts has a position error below
  // 0.7 * position_tolerance and an orientation error below 0.7 * orientation_tolerance.
  // The relative-pose constraint stays an equality either way.
  bool pose_as_tolerance_band = false;
  // Exact Hessian of the Lagrangian (analytic second derivatives of the chain kinematics and
  // of the SO(3) log map) instead of Ipopt's limited-memory BFGS approximation.
  bool exact_hessian = false;
  // In IkSearch::Speed without a posture the objective (distance to the seed) only
  // regularises the search, so an attempt ends at the first iterate that meets every
  // constraint. Set false to always run Ipopt to its own optimality test.
  bool stop_when_feasible = true;
  // Clearance constraints are posed as d_i(q) >= min_distance + clearance_margin, m, so that
  // Ipopt's bound relaxation and constraint tolerance never leave d_i below min_distance.
  double clearance_margin = 1e-6;
};

// Throws trajcal::Error when the problem is invalid, when exact_hessian is combined with
// clearance constraints (IkClearance has no second derivatives), or when Ipopt rejects its
// options. A solver is not thread-safe; use one per thread.
std::unique_ptr<IkSolver> make_ipopt_ik(const IkProblem& problem, const IpoptIkSettings& settings);

namespace detail {
// The NLP exactly as the Ipopt backend states it, evaluated at x (exposed for tests):
// objective 0.5 ||x - x_ref||^2 and its gradient, constraint values g with their bounds, the
// dense constraint Jacobian (constraints x variables) and, with settings.exact_hessian, the
// Hessian of obj_factor * f + lambda^T g (else empty). An empty lambda means zeros.
struct IpoptIkNlpValues {
  double f = 0.0;
  Eigen::VectorXd grad_f, g, g_lower, g_upper;
  Eigen::MatrixXd jacobian, hessian;
};
IpoptIkNlpValues evaluate_ipopt_ik_nlp(const IkProblem& problem, const IpoptIkSettings& settings,
                                       const Eigen::VectorXd& x, const Eigen::VectorXd& x_ref,
                                       double obj_factor, const Eigen::VectorXd& lambda);
}  // namespace detail

}  // namespace trajcal
