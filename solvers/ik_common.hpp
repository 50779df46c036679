#pragma once
// Pieces every IK backend shares: input checks, deadlines, clamping, restart sampling.
#include <Eigen/Core>
#include <chrono>
#include <random>
#include <string>

#include "problems/ik_problem.hpp"
#include "solvers/ik_solver.hpp"

namespace trajcal::ik_detail {

using Clock = std::chrono::steady_clock;

// Empty when the seed and options are usable, else a message naming the bad value.
std::string check_inputs(const IkProblem& problem, const Eigen::VectorXd& seed,
                         const IkOptions& options);

// t0 + seconds, saturating to "never" for huge or infinite budgets.
Clock::time_point deadline_after(Clock::time_point t0, double seconds);

// x clamped into the problem's bounds, in place.
void clamp_to_bounds(const IkProblem& problem, Eigen::Ref<Eigen::VectorXd> x);

// A uniform random restart within the bounds; unbounded joints in seed +- pi.
void random_start(const IkProblem& problem, const Eigen::VectorXd& seed, std::mt19937_64& rng,
                  Eigen::Ref<Eigen::VectorXd> start);

// Replace one target pose / the relative pose, validating the problem; on error the old value
// is restored and trajcal::Error (prefixed with `who`) is thrown.
void replace_target(IkProblem& problem, int index, const Eigen::Isometry3d& pose, const char* who);
void replace_relative(IkProblem& problem, const Eigen::Isometry3d& a_T_b, const char* who);

// "position error ... m, orientation error ... rad[, relative-pose ...][, clearance ...]".
std::string format_errors(const IkErrors& e);

}  // namespace trajcal::ik_detail
