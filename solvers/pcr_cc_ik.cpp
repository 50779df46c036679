// CC inverse kinematics of the PCR (solvers/pcr_cc_ik.hpp).
//
// One ceres::Problem per solve with one parameter block (|kappa_i|, bounded to
// [0, max_curvature]) and one residual block h_i per arm, with the analytic derivative
// cc_dh_dkappa. The arms do not interact, so the Jacobian is diagonal and Levenberg-Marquardt
// with a small damping is Newton's method on every arm at once.
//
// h is even in kappa and dh/dkappa = 0 at kappa = 0 (straight arm), where Newton cannot start.
// Arms whose target distance is >= l (within reach()'s tolerance) are therefore straight in
// closed form, and arms at <= the exclusion radius take max_curvature; the others start from
// the warm start or, without one, from the small-curvature inversion of the chord
// c = l (1 - (l kappa)^2 / 24), i.e. kappa0 = sqrt(24 (1 - d / l)) / l, which is > 0 there.
#include "solvers/pcr_cc_ik.hpp"

#include <ceres/ceres.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>
#include <string>
#include <utility>

namespace trajcal {
namespace {

class ArmResidual final : public ceres::SizedCostFunction<1, 1> {
 public:
  ArmResidual(double arm_length, double distance) : l_(arm_length), d_(distance) {}

  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    const double k = parameters[0][0];
    residuals[0] = cc_h(l_, k, d_);
    if (jacobians && jacobians[0]) jacobians[0][0] = cc_dh_dkappa(l_, k);
    return true;
  }

 private:
  double l_, d_;
};

// Ends the solve as soon as every |h_i| meets the tolerance (Ceres' own tests are set too tight
// to stop earlier): Newton's quadratic convergence then overshoots the tolerance anyway, and a
// warm start saves iterations. Needs update_state_every_iteration.
class ToleranceCallback final : public ceres::IterationCallback {
 public:
  ToleranceCallback(double arm_length, const PcrArmVector& distance, const PcrArmVector& magnitude,
                    const bool* solved, double tolerance)
      : l_(arm_length),
        distance_(distance),
        magnitude_(magnitude),
        solved_(solved),
        tolerance_(tolerance) {}

  ceres::CallbackReturnType operator()(const ceres::IterationSummary&) override {
    for (int i = 0; i < distance_.size(); ++i)
      if (solved_[i] && !(std::abs(cc_h(l_, magnitude_[i], distance_[i])) <= tolerance_))
        return ceres::SOLVER_CONTINUE;
    return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
  }

 private:
  double l_;
  const PcrArmVector& distance_;
  const PcrArmVector& magnitude_;
  const bool* solved_;
  double tolerance_;
};

std::string format_point(const Eigen::Vector2d& p) {
  std::ostringstream s;
  s << "(" << p.x() << ", " << p.y() << ")";
  return s.str();
}

}  // namespace

const char* to_string(PcrIkStatus status) {
  switch (status) {
    case PcrIkStatus::Success: return "success";
    case PcrIkStatus::Unreachable: return "unreachable";
    case PcrIkStatus::TooCloseToBase: return "too_close_to_base";
    case PcrIkStatus::NotConverged: return "not_converged";
    case PcrIkStatus::InvalidInput: return "invalid_input";
  }
  return "unknown";
}

PcrIkResult solve_pcr_cc_ik(const PcrModel& model, const Eigen::Vector2d& target,
                            const PcrIkOptions& options) {
  using Clock = std::chrono::steady_clock;
  const Clock::time_point start = Clock::now();
  const int n = model.num_arms();
  const double l = model.arm_length();
  const double kmax = model.params().max_curvature;

  PcrIkResult result;
  result.kappa = PcrArmVector::Zero(n);
  result.motor_angles = PcrArmVector::Zero(n);
  result.residual = PcrArmVector::Zero(n);
  auto finish = [&](PcrIkStatus status, std::string message) -> PcrIkResult {
    result.status = status;
    result.message = std::move(message);
    result.time_us = std::chrono::duration<double, std::micro>(Clock::now() - start).count();
    return result;
  };

  if (!target.allFinite())
    return finish(PcrIkStatus::InvalidInput, "target " + format_point(target) + " is not finite");
  PcrArmVector signs =
      options.bend_signs.size() == 0 ? model.default_bend_signs() : options.bend_signs;
  if (signs.size() != n) {
    return finish(PcrIkStatus::InvalidInput, "bend_signs has " + std::to_string(signs.size()) +
                                                 " entries, the robot has " + std::to_string(n) +
                                                 " arms");
  }
  for (int i = 0; i < n; ++i) {
    if (!(std::isfinite(signs[i]) && signs[i] != 0.0)) {
      return finish(PcrIkStatus::InvalidInput,
                    "bend_signs[" + std::to_string(i) + "] must be +1 or -1");
    }
    signs[i] = signs[i] > 0.0 ? 1.0 : -1.0;
  }
  const bool warm = options.warm_start.size() != 0;
  if (warm && (options.warm_start.size() != n || !options.warm_start.allFinite())) {
    return finish(PcrIkStatus::InvalidInput,
                  "warm_start must hold " + std::to_string(n) + " finite curvatures");
  }
  if (!(options.tolerance > 0.0) || options.max_iterations < 0) {
    return finish(PcrIkStatus::InvalidInput, "tolerance must be > 0 and max_iterations >= 0");
  }

  int arm = -1;
  const PcrReach reach = model.reach_all(target, &arm);
  if (reach != PcrReach::Ok) {
    const double d = (target - model.base(arm)).norm();
    std::ostringstream msg;
    msg.precision(9);
    msg << "arm " << arm << ": target " << format_point(target) << " is " << d
        << " m from its base " << format_point(model.base(arm)) << ", ";
    result.failing_arm = arm;
    if (reach == PcrReach::BeyondArmLength) {
      msg << "beyond the arm length " << l << " m";
      return finish(PcrIkStatus::Unreachable, msg.str());
    }
    msg << "inside the exclusion radius " << model.params().exclusion_radius()
        << " m (chord at max curvature " << kmax << " 1/m)";
    return finish(PcrIkStatus::TooCloseToBase, msg.str());
  }

  PcrArmVector distance(n), magnitude(n);
  bool solved[kMaxPcrArms] = {};  // by Ceres (the others have a closed-form answer)
  ceres::Problem problem;
  const double d_min = model.params().exclusion_radius();
  const double k_floor = 1e-12 * kmax;  // keeps Newton off the flat point kappa = 0
  for (int i = 0; i < n; ++i) {
    distance[i] = (target - model.base(i)).norm();
    if (distance[i] >= l) {
      magnitude[i] = 0.0;
      continue;
    }
    if (distance[i] <= d_min) {
      magnitude[i] = kmax;
      continue;
    }
    double k0 = std::sqrt(24.0 * (1.0 - distance[i] / l)) / l;
    if (warm && std::abs(options.warm_start[i]) > k_floor) k0 = std::abs(options.warm_start[i]);
    magnitude[i] = std::clamp(k0, k_floor, kmax);
    solved[i] = true;
    problem.AddResidualBlock(new ArmResidual(l, distance[i]), nullptr, &magnitude[i]);
    problem.SetParameterLowerBound(&magnitude[i], 0, 0.0);
    problem.SetParameterUpperBound(&magnitude[i], 0, kmax);
  }

  if (problem.NumResidualBlocks() > 0) {
    ceres::Solver::Options solver;
    solver.minimizer_type = ceres::TRUST_REGION;
    solver.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
    solver.linear_solver_type = ceres::DENSE_QR;
    solver.max_num_iterations = options.max_iterations;
    solver.function_tolerance = 1e-16;
    solver.gradient_tolerance = 1e-20;
    solver.parameter_tolerance = 1e-16;
    solver.logging_type = ceres::SILENT;
    solver.minimizer_progress_to_stdout = false;
    solver.num_threads = 1;
    solver.update_state_every_iteration = true;
    ToleranceCallback callback(l, distance, magnitude, solved, options.tolerance);
    solver.callbacks.push_back(&callback);
    ceres::Solver::Summary summary;
    ceres::Solve(solver, &problem, &summary);
    // summary.iterations[0] is the start point.
    result.iterations = std::max(0, static_cast<int>(summary.iterations.size()) - 1);
  }

  for (int i = 0; i < n; ++i) {
    result.kappa[i] = signs[i] * magnitude[i];
    result.motor_angles[i] = model.motor_angle(i, result.kappa[i]);
    result.residual[i] = cc_h(l, result.kappa[i], distance[i]);
  }
  for (int i = 0; i < n; ++i) {
    if (!(std::abs(result.residual[i]) <= options.tolerance)) {
      result.failing_arm = i;
      std::ostringstream msg;
      msg << "arm " << i << ": |h| = " << std::abs(result.residual[i]) << " > tolerance "
          << options.tolerance << " after " << result.iterations << " iterations (target "
          << distance[i] << " m from its base)";
      return finish(PcrIkStatus::NotConverged, msg.str());
    }
  }
  return finish(PcrIkStatus::Success, "");
}

}  // namespace trajcal
