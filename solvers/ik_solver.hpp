#pragma once
// Inverse-kinematics backends. Every backend consumes the same IkProblem (problems/) and
// returns the same IkResult, so a job switches solvers by name. A solver is built once per
// problem (setup is the expensive part) and then solved many times; targets can be replaced
// between solves without rebuilding.
#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>

#include "problems/ik_problem.hpp"

namespace trajcal {

enum class IkStatus {
  Success,       // every tolerance met, within joint limits
  NotConverged,  // time budget or attempt limit exhausted; q is the best effort found
  InvalidInput,  // the seed or problem was rejected; see message
};

const char* to_string(IkStatus status);

enum class IkSearch {
  Speed,     // return the first solution found
  Distance,  // keep restarting until the time budget ends, return the solution closest to the seed
};

struct IkOptions {
  double timeout_s = 0.005;  // wall-clock budget for the whole solve, restarts included
  int max_attempts = 0;      // 0: unlimited within the budget; attempt 1 starts from the seed
  int max_iterations = 100;  // per attempt
  IkSearch search = IkSearch::Speed;
  std::uint64_t rng_seed = 1;  // restart sampling (reproducible)
};

struct IkResult {
  IkStatus status = IkStatus::NotConverged;
  Eigen::VectorXd q;   // solution (closest to the seed among those found), or best effort
  IkErrors errors;     // of q
  int iterations = 0;  // summed over attempts
  int restarts = 0;    // attempts after the first
  int solutions_found = 0;
  double time_us = 0.0;
  std::string message;

  bool success() const { return status == IkStatus::Success; }
};

class IkSolver {
 public:
  virtual ~IkSolver() = default;
  virtual const char* name() const = 0;
  // The solver's own copy of the problem; change targets through set_target / set_relative.
  virtual const IkProblem& problem() const = 0;
  virtual void set_target(int index, const Eigen::Isometry3d& pose) = 0;
  virtual void set_relative(const Eigen::Isometry3d& a_T_b) = 0;
  // seed: one value per problem variable (clamped into the bounds).
  virtual IkResult solve(const Eigen::VectorXd& seed, const IkOptions& options) = 0;
};

std::unique_ptr<IkSolver> make_ceres_ik(const IkProblem& problem);
std::unique_ptr<IkSolver> make_ipopt_ik(const IkProblem& problem);
// "ceres" or "ipopt"; throws trajcal::Error otherwise.
std::unique_ptr<IkSolver> make_ik_solver(const std::string& backend, const IkProblem& problem);

}  // namespace trajcal
