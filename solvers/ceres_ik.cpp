// Ceres backend of the IK problem (solvers/ik_solver.hpp).
//
// Formulation. One dense residual block over one parameter block x (num_variables()):
//   r = [ target residuals          IkEvaluator::target_residuals (weighted)
//         w_rel * relative residuals when the problem has a relative-pose constraint
//         posture residuals         when the problem has a posture objective
//         clearance penalties ]     one row per clearance constraint
// with the analytic Jacobian from IkEvaluator (row-major residuals x variables: exactly the
// layout Ceres wants). No numeric differentiation anywhere.
//
// Ceres has no general constraints, so the relative-pose constraint is a weighted residual
// and each minimum-clearance constraint d_i(q) >= d_min becomes the one-sided penalty
//   p_i = kClearanceWeight * max(0, d_min + kClearanceMargin - d_i(q))
// (its square is C^1; zero wherever the constraint holds with the margin; Jacobian
// -kClearanceWeight * grad d_i while active, 0 otherwise). The small margin makes the
// least-squares optimum land on the feasible side of d_min instead of converging to it from
// below. A solution is accepted only when IkErrors::converged holds, i.e. every clearance
// really is >= d_min. Joint limits are Ceres parameter bounds (infinite ones are skipped;
// joints with lower == upper are held constant by a SubsetManifold, since Ceres rejects empty
// boxes).
//
// Solver. The ceres::Problem is built once per solver and reused by every solve(): an attempt
// only writes its start point into x and calls ceres::Solve (Levenberg-Marquardt, dense normal
// Cholesky, silent, one thread). An IterationCallback ends an attempt as soon as
// IkErrors::converged holds at the current iterate (so LM never iterates past the tolerance),
// when the deadline has passed (SOLVER_ABORT), or when the attempt stagnates in a local
// minimum (then a restart is cheaper than more iterations). Ceres' own convergence tests are
// set tight (1e-16) so they never stop an attempt above the tolerance. The callback keeps its
// own copy of the latest iterate: Ceres restores the start point after SOLVER_ABORT.
//
// Posture. The posture is a secondary objective: among the configurations that meet every
// tolerance, prefer the one closest to the preferred configuration. Its weight is capped at
// kPostureWeightCap * sqrt(min tolerance) (3e-4 for 1e-5 tolerances) so that the weighted
// least-squares optimum still meets the tolerances. Such a small weight guides the search but
// moves a solution along its self-motion manifold only very slowly (its curvature w^2 is tiny
// next to Marquardt's diag(J^T J)), so a converged attempt is polished in two more Solves:
// "pull" with the posture weighted kPullPostureWeight (which leaves the tolerances), then
// re-project with the capped weight until every tolerance holds again. The polished point is
// kept when it meets every tolerance and is closer to the preferred configuration.
//
// Relative-pose weight. A solution is accepted only when the relative-pose error meets the
// tolerances, so for a found solution the constraint holds like a hard one whatever w_rel is;
// w_rel only shapes the path and the best effort. A large w_rel makes the search stiff (a
// penalty method's ill-conditioning: LM must creep along the curved constraint manifold): on
// medarm held-object tasks w_rel = 100 solved 93 % within 20 ms (median 2.5 ms), w_rel = 1
// 100 % (median 0.2 ms). So the search uses w_rel = 1, and only when no solution was found
// does a final refinement from the best attempt use w_rel = kRelativeWeight (100) in the
// last kRefinementShare of the budget, so that an infeasible task returns a best effort that
// keeps the relative pose (a held object stays held) and gives up the targets instead.
//
// Attempts. Attempt 1 starts from the seed clamped into the bounds, later ones from uniform
// random configurations within the bounds (seed +- pi for unbounded joints), drawn from a
// std::mt19937_64 seeded with IkOptions::rng_seed, until the time budget or max_attempts ends.
// IkSearch::Speed returns the first solution, IkSearch::Distance the one closest to the seed
// (Euclidean in joint space) among all found within the budget (it stops early only when a
// solution equals the seed). With no solution the result is NotConverged with the lowest-cost
// attempt as best effort.
//
// Tuning (seed-arm, Baxter and YuMi, TRAC-IK protocol; numbers in the IK issue report). The
// LM diagonal is Marquardt's diag(J^T J), which makes the iterates invariant to column scaling,
// so Jacobi scaling is off (it only costs time). A small initial trust region (10) beats a
// large one (1e4 needs ~2x the iterations here: the first steps from a far start overshoot).
// Ceres' projected line search for bounded problems is off: it doubles the Jacobian
// evaluations per iteration and allocates, for no gain. The step-quality stagnation rule cuts
// the mean time by ~25 % on seed-arm and by half on Baxter and YuMi. Dense normal
// Cholesky is ~15 % faster per iteration than dense QR on these tiny systems. What is left is
// Ceres' own overhead: ~5 us per solve() that converges at the seed (one Solve, 0 iterations)
// and ~3.5-4 us per LM iteration, against 0.36 us for the residual + Jacobian of a 7-joint arm.
#include <ceres/ceres.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "problems/error.hpp"
#include "solvers/ik_common.hpp"
#include "solvers/ik_solver.hpp"

namespace trajcal {

namespace {

using Clock = std::chrono::steady_clock;

// Relative-pose residual weight (1/m, 1/rad): 1 while searching, kRelativeWeight in the
// best-effort refinement (see the file comment).
constexpr double kSearchRelativeWeight = 1.0;
constexpr double kRelativeWeight = 100.0;
constexpr double kRefinementShare = 0.1;    // of the budget, reserved for that refinement
constexpr double kClearanceWeight = 100.0;  // clearance penalty weight (1/m)
constexpr double kClearanceMargin = 1e-5;   // m: the penalty starts this far above d_min
constexpr double kInitialTrustRegion = 10.0;
constexpr double kPostureWeightCap = 0.1;   // times sqrt(tolerance)
constexpr double kPullPostureWeight = 0.1;  // posture weight of the polish's pull
// Stagnation: an attempt is abandoned when its cost has not halved within kStagnationWindow
// iterations, or when kLowRhoCount consecutive iterations had a step quality (actual / model
// cost decrease) below kLowRho. Converging LM steps have a quality near 1 and cut the cost by
// orders of magnitude; a run of poor steps means a nonlinear valley or a local minimum.
constexpr int kStagnationWindow = 15;
constexpr double kLowRho = 0.35;
constexpr int kLowRhoCount = 2;

// The stacked residual of the problem with its analytic Jacobian.
class IkCostFunction final : public ceres::CostFunction {
 public:
  explicit IkCostFunction(IkEvaluator& evaluator) : eval_(evaluator) {
    n_ = eval_.num_variables();
    target_rows_ = eval_.num_target_residuals();
    relative_rows_ = eval_.num_relative_residuals();
    posture_rows_ = eval_.num_posture_residuals();
    clearance_rows_ = eval_.num_clearance_constraints();
    set_num_residuals(target_rows_ + relative_rows_ + posture_rows_ + clearance_rows_);
    mutable_parameter_block_sizes()->push_back(n_);
    distances_.resize(clearance_rows_);
  }

  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    const Eigen::Map<const Eigen::VectorXd> x(parameters[0], n_);
    double* J = jacobians != nullptr ? jacobians[0] : nullptr;
    int row = 0;
    eval_.target_residuals(x, residuals, J);
    row += target_rows_;
    if (relative_rows_ > 0) {
      double* Jr = J ? J + row * n_ : nullptr;
      eval_.relative_residuals(x, residuals + row, Jr);
      for (int i = 0; i < relative_rows_; ++i) residuals[row + i] *= relative_weight_;
      if (Jr)
        for (int i = 0; i < relative_rows_ * n_; ++i) Jr[i] *= relative_weight_;
      row += relative_rows_;
    }
    if (posture_rows_ > 0) {
      double* Jp = J ? J + row * n_ : nullptr;
      eval_.posture_residuals(x, residuals + row, Jp);
      if (posture_scale_ != 1.0) {
        for (int i = 0; i < posture_rows_; ++i) residuals[row + i] *= posture_scale_;
        if (Jp)
          for (int i = 0; i < posture_rows_ * n_; ++i) Jp[i] *= posture_scale_;
      }
      row += posture_rows_;
    }
    if (clearance_rows_ > 0) {
      double* Jc = J ? J + row * n_ : nullptr;
      eval_.clearance_values(x, distances_.data(), Jc);
      int k = 0;
      for (const auto& c : eval_.problem().clearances) {
        const double threshold = c->min_distance() + kClearanceMargin;
        for (int i = 0; i < c->num_constraints(); ++i, ++k) {
          const double violation = threshold - distances_[k];
          const bool active = violation > 0.0;
          residuals[row + k] = active ? kClearanceWeight * violation : 0.0;
          if (Jc) {
            double* Jrow = Jc + k * n_;
            for (int j = 0; j < n_; ++j) Jrow[j] = active ? -kClearanceWeight * Jrow[j] : 0.0;
          }
        }
      }
      row += clearance_rows_;
    }
    for (int i = 0; i < row; ++i)
      if (!std::isfinite(residuals[i])) return false;
    return true;
  }

  void set_relative_weight(double weight) { relative_weight_ = weight; }
  void set_posture_scale(double scale) { posture_scale_ = scale; }

 private:
  IkEvaluator& eval_;
  double relative_weight_ = kSearchRelativeWeight;
  double posture_scale_ = 1.0;
  int n_ = 0, target_rows_ = 0, relative_rows_ = 0, posture_rows_ = 0, clearance_rows_ = 0;
  mutable std::vector<double> distances_;  // sized once; Evaluate does not allocate
};

// Per-iteration checks of one Solve. The parameter block holds the current iterate during the
// callbacks because Solver::Options::update_state_every_iteration is set.
class AttemptCallback final : public ceres::IterationCallback {
 public:
  enum class Mode {
    Search,  // stop at the first converged iterate; abandon stagnating attempts
    Pull,    // posture pull: iterate until progress ends, whatever the tolerances
    Refine,  // best-effort refinement: stop at a converged iterate or when progress ends
  };

  AttemptCallback(IkEvaluator& evaluator, const double* x)
      : latest(evaluator.num_variables()), eval_(evaluator), x_(x) {}

  void reset(Mode mode, Clock::time_point deadline) {
    mode_ = mode;
    deadline_ = deadline;
    called = converged = timed_out = stagnated = false;
    iterations = 0;
    cost = std::numeric_limits<double>::infinity();
    reference_cost_ = cost;
    reference_iteration_ = 0;
    low_rho_ = 0;
  }

  ceres::CallbackReturnType operator()(const ceres::IterationSummary& s) override {
    called = true;
    iterations = s.iteration;
    const Eigen::Map<const Eigen::VectorXd> x(x_, eval_.num_variables());
    if (s.step_is_successful || s.iteration == 0) {
      latest = x;  // no allocation: same size
      cost = s.cost;
    }
    if (mode_ != Mode::Pull && eval_.errors(latest).converged(eval_.problem())) {
      converged = true;
      return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
    }
    if (Clock::now() >= deadline_) {
      timed_out = true;
      return ceres::SOLVER_ABORT;
    }
    if (s.iteration == 0) return ceres::SOLVER_CONTINUE;
    if (mode_ != Mode::Search) {
      // Stop once a successful step no longer lowers the cost noticeably, or after a few
      // rejected steps in a row.
      if (s.step_is_successful && s.cost_change <= 1e-10 * s.cost)
        return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
      low_rho_ = s.step_is_successful ? 0 : low_rho_ + 1;
      if (low_rho_ >= 5) return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
      return ceres::SOLVER_CONTINUE;
    }
    low_rho_ = s.relative_decrease < kLowRho ? low_rho_ + 1 : 0;
    if (low_rho_ >= kLowRhoCount) {
      stagnated = true;
      return ceres::SOLVER_ABORT;
    }
    if (s.cost < 0.5 * reference_cost_) {
      reference_cost_ = s.cost;
      reference_iteration_ = s.iteration;
    } else if (s.iteration - reference_iteration_ >= kStagnationWindow) {
      stagnated = true;
      return ceres::SOLVER_ABORT;
    }
    return ceres::SOLVER_CONTINUE;
  }

  bool called = false, converged = false, timed_out = false, stagnated = false;
  int iterations = 0;
  double cost = std::numeric_limits<double>::infinity();  // at latest
  Eigen::VectorXd latest;                                 // the current iterate

 private:
  IkEvaluator& eval_;
  const double* x_;
  Mode mode_ = Mode::Search;
  Clock::time_point deadline_;
  double reference_cost_ = 0.0;
  int reference_iteration_ = 0;
  int low_rho_ = 0;
};

using ik_detail::format_errors;

std::string plural(int count, const char* word) {
  return std::to_string(count) + " " + word + (count == 1 ? "" : "s");
}

class CeresIk final : public IkSolver {
 public:
  explicit CeresIk(const IkProblem& problem)
      : problem_(problem),
        evaluator_(problem_),  // validates; refers to our own copy, which never moves
        cost_(evaluator_),
        x_(Eigen::VectorXd::Zero(problem_.num_variables())),
        ceres_problem_(problem_options()),
        callback_(evaluator_, x_.data()) {
    const int n = problem_.num_variables();
    start_ = best_x_ = solution_ = solution_candidate_ = x_;
    ceres_problem_.AddResidualBlock(&cost_, nullptr, x_.data());
    std::vector<int> fixed;
    for (int i = 0; i < n; ++i) {
      const double lo = problem_.lower[i], hi = problem_.upper[i];
      if (lo == hi) {
        fixed.push_back(i);
        continue;
      }
      if (std::isfinite(lo)) ceres_problem_.SetParameterLowerBound(x_.data(), i, lo);
      if (std::isfinite(hi)) ceres_problem_.SetParameterUpperBound(x_.data(), i, hi);
    }
    if (static_cast<int>(fixed.size()) == n)
      ceres_problem_.SetParameterBlockConstant(x_.data());
    else if (!fixed.empty())
      ceres_problem_.SetManifold(x_.data(), new ceres::SubsetManifold(n, fixed));

    if (problem_.posture && problem_.posture->weight > 0) {
      const double cap = kPostureWeightCap * std::sqrt(std::min(problem_.position_tolerance,
                                                                problem_.orientation_tolerance));
      search_posture_scale_ = std::min(1.0, cap / problem_.posture->weight);
      pull_posture_scale_ = kPullPostureWeight / problem_.posture->weight;
      cost_.set_posture_scale(search_posture_scale_);
      polish_ = true;
    }

    options_.minimizer_type = ceres::TRUST_REGION;
    options_.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
    options_.linear_solver_type = ceres::DENSE_NORMAL_CHOLESKY;
    options_.dense_linear_algebra_library_type = ceres::EIGEN;
    options_.jacobi_scaling = false;
    options_.max_num_line_search_step_size_iterations = 0;
    options_.function_tolerance = 1e-16;
    options_.gradient_tolerance = 1e-16;
    options_.parameter_tolerance = 1e-16;
    options_.logging_type = ceres::SILENT;
    options_.minimizer_progress_to_stdout = false;
    options_.num_threads = 1;
    options_.update_state_every_iteration = true;
    options_.callbacks.push_back(&callback_);

    // Warm-up: the first ceres::Solve of a process pays one-off costs (lazy symbol binding,
    // first allocations) of a few milliseconds; pay them here, not inside a timed solve().
    for (int i = 0; i < n; ++i) {
      const double lo = problem_.lower[i], hi = problem_.upper[i];
      start_[i] = std::isfinite(lo) && std::isfinite(hi) ? 0.5 * (lo + hi)
                  : std::isfinite(lo)                    ? lo
                  : std::isfinite(hi)                    ? hi
                                                         : 0.0;
    }
    run(AttemptCallback::Mode::Search, Clock::now() + std::chrono::milliseconds(50), 1);
  }

  const char* name() const override { return "ceres"; }
  const IkProblem& problem() const override { return problem_; }

  void set_target(int index, const Eigen::Isometry3d& pose) override {
    ik_detail::replace_target(problem_, index, pose, "ceres IK");
  }

  void set_relative(const Eigen::Isometry3d& a_T_b) override {
    ik_detail::replace_relative(problem_, a_T_b, "ceres IK");
  }

  IkResult solve(const Eigen::VectorXd& seed, const IkOptions& options) override;

 private:
  static ceres::Problem::Options problem_options() {
    ceres::Problem::Options o;
    o.cost_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;  // cost_ is a member
    o.enable_fast_removal = false;
    return o;
  }

  // One ceres::Solve from start_ with the time left until deadline; x_ is its last iterate.
  void run(AttemptCallback::Mode mode, Clock::time_point deadline, int max_iterations) {
    x_ = start_;
    const double remaining = std::chrono::duration<double>(deadline - Clock::now()).count();
    options_.max_num_iterations = max_iterations;
    options_.max_solver_time_in_seconds = std::max(remaining, 1e-9);
    options_.initial_trust_region_radius = kInitialTrustRegion;
    callback_.reset(mode, deadline);
    ceres::Solve(options_, &ceres_problem_, &summary_);
    if (callback_.called) x_ = callback_.latest;  // Ceres restores the start after an abort
  }

  void random_start(const Eigen::VectorXd& seed) {
    ik_detail::random_start(problem_, seed, rng_, start_);
  }

  bool converged_at_x() { return callback_.converged || evaluator_.errors(x_).converged(problem_); }

  IkProblem problem_;  // first member: evaluator_ and cost_ refer to it
  IkEvaluator evaluator_;
  IkCostFunction cost_;
  Eigen::VectorXd x_;             // the parameter block (never resized)
  ceres::Problem ceres_problem_;  // refers to cost_ and x_ (owns neither), outlived by both
  AttemptCallback callback_;
  ceres::Solver::Options options_;
  ceres::Solver::Summary summary_;
  Eigen::VectorXd start_, best_x_, solution_, solution_candidate_;
  std::mt19937_64 rng_;
  bool polish_ = false;
  double search_posture_scale_ = 1.0, pull_posture_scale_ = 1.0;
};

IkResult CeresIk::solve(const Eigen::VectorXd& seed_in, const IkOptions& options) {
  const Clock::time_point t0 = Clock::now();
  IkResult result;
  const auto elapsed_us = [&] {
    return std::chrono::duration<double, std::micro>(Clock::now() - t0).count();
  };
  const auto invalid = [&](const std::string& message) {
    result.status = IkStatus::InvalidInput;
    result.message = "ceres IK: " + message;
    result.time_us = elapsed_us();
    return result;
  };
  if (const std::string bad = ik_detail::check_inputs(problem_, seed_in, options); !bad.empty())
    return invalid(bad);

  const auto after = [&](double seconds) { return ik_detail::deadline_after(t0, seconds); };
  const bool refine = problem_.relative.has_value() && options.max_iterations > 0;
  const Clock::time_point deadline = after(options.timeout_s);
  const Clock::time_point search_deadline =
      refine ? after((1.0 - kRefinementShare) * options.timeout_s) : deadline;
  rng_.seed(options.rng_seed);

  Eigen::VectorXd seed = seed_in;
  ik_detail::clamp_to_bounds(problem_, seed);

  double best_cost = std::numeric_limits<double>::infinity();
  double best_distance = std::numeric_limits<double>::infinity();
  int attempts = 0;
  bool out_of_time = false;
  while (options.max_attempts == 0 || attempts < options.max_attempts) {
    if (attempts > 0 && Clock::now() >= search_deadline) {
      out_of_time = true;
      break;
    }
    if (attempts == 0)
      start_ = seed;
    else
      random_start(seed);
    run(AttemptCallback::Mode::Search, search_deadline, options.max_iterations);
    ++attempts;
    result.iterations += callback_.iterations;
    bool timed_out = callback_.timed_out;
    // Ceres may also stop without calling back (no free variable, failed evaluation).
    const bool converged = converged_at_x();
    if (converged && polish_ && options.max_iterations > 0 && !timed_out) {
      // Posture polish: pull toward the preferred configuration, then re-project onto the
      // tolerances; keep the result only if it is a better solution.
      solution_candidate_ = x_;
      start_ = x_;
      cost_.set_posture_scale(pull_posture_scale_);
      run(AttemptCallback::Mode::Pull, search_deadline, options.max_iterations);
      cost_.set_posture_scale(search_posture_scale_);
      result.iterations += callback_.iterations;
      if (!callback_.timed_out) {
        start_ = x_;
        run(AttemptCallback::Mode::Search, search_deadline, options.max_iterations);
        result.iterations += callback_.iterations;
      }
      timed_out = callback_.timed_out;
      const Eigen::VectorXd& preferred = problem_.posture->preferred;
      if (!(converged_at_x() &&
            (x_ - preferred).squaredNorm() < (solution_candidate_ - preferred).squaredNorm()))
        x_ = solution_candidate_;
    }
    if (converged) {
      ++result.solutions_found;
      const double distance = (x_ - seed).norm();
      if (distance < best_distance) {
        best_distance = distance;
        solution_ = x_;
      }
      if (options.search == IkSearch::Speed || distance == 0.0) break;
    } else if (result.solutions_found == 0) {
      double cost = callback_.cost;
      if (!std::isfinite(cost) && summary_.final_cost >= 0) cost = summary_.final_cost;
      if (attempts == 1 || cost < best_cost) {
        best_cost = cost;
        best_x_ = x_;
      }
    }
    if (timed_out) {
      out_of_time = true;
      break;
    }
  }
  if (result.solutions_found == 0 && refine && Clock::now() < deadline) {
    // Best-effort refinement: from the lowest-cost attempt, minimise again with the
    // relative-pose residual weighted kRelativeWeight, so that an infeasible task keeps the
    // relative pose (a held object stays held) and gives up the targets instead. It may
    // still reach every tolerance.
    start_ = best_x_;
    cost_.set_relative_weight(kRelativeWeight);
    run(AttemptCallback::Mode::Refine, deadline, options.max_iterations);
    cost_.set_relative_weight(kSearchRelativeWeight);
    result.iterations += callback_.iterations;
    if (converged_at_x()) {
      result.solutions_found = 1;
      solution_ = x_;
    } else {
      best_x_ = x_;  // LM never increases the cost it minimises
    }
  }
  result.restarts = attempts - 1;
  if (result.solutions_found > 0) {
    result.status = IkStatus::Success;
    result.q = solution_;
    result.errors = evaluator_.errors(result.q);
    result.message = "converged: " + plural(result.solutions_found, "solution") + " in " +
                     plural(attempts, "attempt");
  } else {
    result.status = IkStatus::NotConverged;
    result.q = best_x_;
    result.errors = evaluator_.errors(result.q);
    result.message = "no solution within tolerance after " + plural(attempts, "attempt") + " (" +
                     (out_of_time ? "time budget exhausted" : "attempt limit reached") +
                     "); best effort: " + format_errors(result.errors);
  }
  result.time_us = elapsed_us();
  return result;
}

}  // namespace

std::unique_ptr<IkSolver> make_ceres_ik(const IkProblem& problem) {
  return std::make_unique<CeresIk>(problem);
}

}  // namespace trajcal
