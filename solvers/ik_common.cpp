#include "solvers/ik_common.hpp"

#include "problems/error.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

namespace trajcal::ik_detail {

std::string check_inputs(const IkProblem& problem, const Eigen::VectorXd& seed,
                         const IkOptions& options) {
  const int n = problem.num_variables();
  if (seed.size() != n)
    return "the seed has " + std::to_string(seed.size()) + " values, the problem has " +
           std::to_string(n) + " variables";
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(seed[i]))
      return "seed value " + std::to_string(i + 1) + " ('" + problem.variable_names[i] +
             "') is not finite";
  if (!(options.timeout_s > 0))
    return "timeout_s must be positive (got " + std::to_string(options.timeout_s) + ")";
  if (options.max_attempts < 0) return "max_attempts must be >= 0 (0: unlimited)";
  if (options.max_iterations < 0) return "max_iterations must be >= 0";
  if (!std::isfinite(options.timeout_s) && options.max_attempts == 0)
    return "an infinite timeout_s needs a positive max_attempts";
  return {};
}

Clock::time_point deadline_after(Clock::time_point t0, double seconds) {
  if (!(seconds < 1e6)) return Clock::time_point::max();
  return t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
}

void clamp_to_bounds(const IkProblem& problem, Eigen::Ref<Eigen::VectorXd> x) {
  for (Eigen::Index i = 0; i < x.size(); ++i)
    x[i] = std::clamp(x[i], problem.lower[i], problem.upper[i]);
}

void random_start(const IkProblem& problem, const Eigen::VectorXd& seed, std::mt19937_64& rng,
                  Eigen::Ref<Eigen::VectorXd> start) {
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  for (Eigen::Index i = 0; i < start.size(); ++i) {
    const double lo = std::isfinite(problem.lower[i]) ? problem.lower[i] : seed[i] - M_PI;
    const double hi = std::isfinite(problem.upper[i]) ? problem.upper[i] : seed[i] + M_PI;
    start[i] = std::clamp(lo + (hi - lo) * unit(rng), problem.lower[i], problem.upper[i]);
  }
}

void replace_target(IkProblem& problem, int index, const Eigen::Isometry3d& pose, const char* who) {
  if (index < 0 || index >= static_cast<int>(problem.targets.size()))
    throw Error(std::string(who) + ": target index " + std::to_string(index) +
                " is out of range (the problem has " + std::to_string(problem.targets.size()) +
                " targets)");
  const Eigen::Isometry3d old = problem.targets[index].pose;
  problem.targets[index].pose = pose;
  try {
    problem.validate();
  } catch (const Error& e) {
    problem.targets[index].pose = old;
    throw Error(std::string(who) + ": " + e.what());
  }
}

void replace_relative(IkProblem& problem, const Eigen::Isometry3d& a_T_b, const char* who) {
  if (!problem.relative)
    throw Error(std::string(who) + ": the problem has no relative-pose constraint");
  const Eigen::Isometry3d old = problem.relative->a_T_b;
  problem.relative->a_T_b = a_T_b;
  try {
    problem.validate();
  } catch (const Error& e) {
    problem.relative->a_T_b = old;
    throw Error(std::string(who) + ": " + e.what());
  }
}

std::string format_errors(const IkErrors& e) {
  std::ostringstream out;
  out << "position error " << e.position << " m, orientation error " << e.orientation << " rad";
  if (e.relative_position > 0 || e.relative_orientation > 0)
    out << ", relative-pose error " << e.relative_position << " m / " << e.relative_orientation
        << " rad";
  if (std::isfinite(e.min_clearance_margin))
    out << ", clearance margin " << e.min_clearance_margin << " m";
  if (!e.within_limits) out << ", outside the joint limits";
  return out.str();
}

}  // namespace trajcal::ik_detail
