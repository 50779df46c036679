// Ipopt backend of the IK problem (solvers/ik_solver.hpp, settings in solvers/ipopt_ik.hpp).
//
// Formulation (an Ipopt::TNLP over the problem's variables x, in the problem's order):
//   min_x  0.5 * || x - x_ref ||^2            x_ref = posture->preferred if the problem has a
//                                              posture, else the (clamped) seed
//   s.t.   lower <= x <= upper                joint limits (infinite ones -> +-1e20, beyond
//                                              nlp_{lower,upper}_bound_inf = -+1e19)
//          r_t(x) = 0                          each target: position (3 rows, m) and, for pose
//                                              targets, log(R R_target^T) (3 rows, rad)
//          r_rel(x) = 0                        the relative-pose residual (6 rows, m and rad)
//          d_i(x) >= d_min + clearance_margin  each clearance constraint (1 row each)
// Constraints are hard, so target weights cannot trade anything off: the target rows are the
// UNWEIGHTED residuals (IkEvaluator on a private copy of the problem with unit weights), in m
// and rad, which makes Ipopt's constraint tolerances and the tolerance band literal. The
// posture weight only scales the objective and does not move the constrained optimum, so the
// objective has unit weight per variable.
//
// Tolerance-band mode (IpoptIkSettings::pose_as_tolerance_band) turns the target rows into
// boxes |r_k| <= 0.7 * tol / sqrt(3) per component (any point inside meets the Euclidean
// tolerance with a 30 % margin). It is also used automatically when the equalities alone
// would outnumber the free variables (a 5-DOF arm with a pose target), which Ipopt rejects.
//
// Redundant rows: a relative-pose constraint between chains a and b together with a pose
// target on each of them (IkProblem::held_object) is 18 equalities of which 6 are implied;
// the rank-deficient Jacobian (and, on medarm, 18 equalities on 15 variables, which Ipopt
// rejects) must not reach Ipopt. In equality mode the two targets are kept and the
// relative-pose rows left out: for consistent targets this is the same feasible set, and the
// decoupled arms converge better (single-attempt success on held-object tasks from the
// midpoint seed 30 % instead of 15 %; 65 % vs 42 % of tasks solved in 20 ms). The relative
// error is bounded by the two target errors (position |dp_a| + |dp_b| + |p_ab| |dphi_a|,
// orientation |dphi_a| + |dphi_b|), and the early-stop level is tightened so that it stays
// within the tolerances; errors() checks it anyway. In tolerance-band mode (bands do not
// bound the relative error tightly enough), or with a pose target on one chain only, the
// relative-pose rows are kept as equalities and the targets on the other chain are left out.
// IkEvaluator::errors still checks every target and the relative pose, so targets that
// contradict the relative pose end NotConverged, with a message saying so.
//
// Derivatives: constraint Jacobians are IkEvaluator's analytic ones (dense). The Hessian of
// the Lagrangian is Ipopt's limited-memory BFGS approximation by default; with
// IpoptIkSettings::exact_hessian it is exact: second derivatives of the chain kinematics
// (d v_j / d q_i = a_min x v_max for the geometric Jacobian columns, see dv/dw), of the
// relative-pose residual and of the SO(3) log map (the directional derivative of the inverse
// left Jacobian, left_jacobian_inverse_derivative). It matches finite differences of the
// Lagrangian gradient to 1e-6 (tests/solvers/test_ipopt_ik.cpp). IkClearance supplies no
// second derivatives, so exact_hessian with clearance constraints is rejected rather than
// approximated. No manipulability term: its gradient needs the Jacobian's derivative in the
// objective and, with exact_hessian, third derivatives; it is left out.
//
// Search: one IpoptApplication per solver (options set and Initialize()d once); one TNLP per
// solver, re-optimised with ReOptimizeTNLP (same structure) so Ipopt's algorithm objects are
// not rebuilt for every attempt (~0.1 ms saved per attempt); the constructor runs one warm-up
// iteration so the first solve does not pay the one-time setup (~3 ms). Attempt 1 starts at the
// clamped seed, later attempts at uniform random configurations within the limits (continuous
// joints: seed +- pi) drawn from std::mt19937_64(options.rng_seed). intermediate_callback ends an
// attempt
//   - when the wall-clock deadline has passed (checked every iteration; max_cpu_time is not
//     used: with ReOptimizeTNLP Ipopt 3.11 counts it from the first solve),
//   - when Ipopt enters its restoration phase (it then mostly converges to a local minimiser
//     of the infeasibility after 20-40 iterations; a restart is cheaper), except for
//     over-determined problems, which need it,
//   - when the constraint violation has not halved for kStagnationWindow iterations,
//   - in Speed search without a posture, where the objective only regularises, at the first
//     iterate whose constraint violation is below 0.2 * tol / sqrt(3) per row;
// otherwise Ipopt runs to its own convergence test or to max_iter = options.max_iterations
// (not scaled up: successful IK attempts take 10-25 Ipopt iterations, and past that a restart
// pays better). Every attempt is judged by IkEvaluator::errors(x).converged(problem) on the
// clamped final iterate, never by Ipopt's return status. Speed returns the first solution;
// Distance restarts until the budget ends and returns the solution closest to the seed
// (Euclidean in joint space). Without a solution the result is NotConverged with the attempt
// of lowest max error (errors divided by their tolerances).
//
// Speed: these NLPs are tiny, so an iteration costs what Ipopt and MUMPS cost per call, not
// the kinematics: with Debian's MUMPS 5.5 every factorisation or solve call costs ~40-60 us
// whatever the size (DMUMPS_COMPUTE_MEMORY_SAVE runs on every call), and Ipopt 3.11 times
// every internal task with getrusage() and has no option to turn that off (3.14 has
// timing_statistics=no); we do not interpose on Ipopt's symbols to avoid it. The options below keep
// the number of MUMPS calls per iteration near two; an iteration still costs ~0.25 ms (vs ~2 us for
// an evaluation of residuals and Jacobians).
//
// Measured: see `trajcal ik-bench` figures in the README (TRAC-IK protocol, 5 ms budget);
// Ipopt solves roughly a third to a half of the samples in 5 ms and >90 % given 50-100 ms. The
// Ceres backend is the fast one; this one is for hard constraints (relative pose, clearances).
//
// Nothing is printed: the application has no console journal, print_level 0, sb yes, no
// output file, and no options file is read. A solver is not thread-safe: one per thread.
#include "solvers/ipopt_ik.hpp"

#include "solvers/ik_common.hpp"

#include <coin/IpIpoptApplication.hpp>
#include <coin/IpTNLP.hpp>
#include <coin/IpUtils.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <limits>
#include <random>
#include <sstream>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "problems/error.hpp"

namespace trajcal {

namespace {

using Clock = std::chrono::steady_clock;
using Ipopt::Index;
using Ipopt::Number;
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

constexpr double kInfinity = 1e20;         // beyond nlp_{lower,upper}_bound_inf
constexpr double kBandFraction = 0.7;      // tolerance band: 0.7 * tol / sqrt(3) per component
constexpr double kFeasibleFraction = 0.2;  // early stop: violation <= 0.2 * tol / sqrt(3)
constexpr double kPi = 3.14159265358979323846;
constexpr int kStagnationWindow = 10;  // iterations without halving the violation

inline Eigen::Vector3d cross(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return a.cross(b);
}

// Coefficient c(theta) of so3_left_jacobian_inverse (I - S/2 + c S^2, S = [phi]x) and
// c'(theta) / theta, for the derivative of the inverse left Jacobian.
void left_jacobian_inverse_coefficients(double theta, double& c, double& dc_over_theta) {
  if (theta < 0.1) {
    const double t2 = theta * theta;
    c = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0 + t2 * t2 * t2 / 1209600.0;
    dc_over_theta = 1.0 / 360.0 + t2 / 7560.0 + t2 * t2 / 201600.0;
    return;
  }
  const double s = std::sin(theta), co = std::cos(theta);
  const double half_cot = co / s + 1.0 / s;  // cot(theta / 2) = (1 + cos) / sin
  c = 1.0 / (theta * theta) - half_cot / (2.0 * theta);
  const double sh = std::sin(0.5 * theta);
  const double dc = -2.0 / (theta * theta * theta) + 1.0 / (4.0 * theta * sh * sh) +
                    half_cot / (2.0 * theta * theta);
  dc_over_theta = dc / theta;
}

// lambda^T (D Jinv(phi)[v]) w, the directional derivative of the inverse left Jacobian along v.
inline double left_jacobian_inverse_derivative(const Eigen::Vector3d& lambda,
                                               const Eigen::Vector3d& phi, double c,
                                               double dc_over_theta, const Eigen::Vector3d& v,
                                               const Eigen::Vector3d& w) {
  const Eigen::Vector3d pw = cross(phi, w);
  return -0.5 * lambda.dot(cross(v, w)) + dc_over_theta * phi.dot(v) * lambda.dot(cross(phi, pw)) +
         c * (lambda.dot(cross(v, pw)) + lambda.dot(cross(phi, cross(v, w))));
}

using ik_detail::format_errors;

// Max error relative to its tolerance (<= 1 when converged, apart from limits).
double error_score(const IkErrors& e, const IkProblem& p) {
  double s = std::max({e.position / p.position_tolerance, e.orientation / p.orientation_tolerance,
                       e.relative_position / p.position_tolerance,
                       e.relative_orientation / p.orientation_tolerance});
  if (e.min_clearance_margin < 0) s = std::max(s, -e.min_clearance_margin / p.position_tolerance);
  if (!std::isfinite(s)) s = std::numeric_limits<double>::infinity();
  return s;
}

const char* describe(Ipopt::ApplicationReturnStatus s) {
  switch (s) {
    case Ipopt::Solve_Succeeded: return "solve succeeded";
    case Ipopt::Solved_To_Acceptable_Level: return "solved to acceptable level";
    case Ipopt::Infeasible_Problem_Detected: return "infeasible problem detected";
    case Ipopt::Search_Direction_Becomes_Too_Small: return "search direction too small";
    case Ipopt::Diverging_Iterates: return "diverging iterates";
    case Ipopt::User_Requested_Stop: return "stopped by callback";
    case Ipopt::Feasible_Point_Found: return "feasible point found";
    case Ipopt::Maximum_Iterations_Exceeded: return "maximum iterations exceeded";
    case Ipopt::Restoration_Failed: return "restoration failed";
    case Ipopt::Error_In_Step_Computation: return "error in step computation";
    case Ipopt::Maximum_CpuTime_Exceeded: return "maximum CPU time exceeded";
    case Ipopt::Not_Enough_Degrees_Of_Freedom: return "not enough degrees of freedom";
    case Ipopt::Invalid_Problem_Definition: return "invalid problem definition";
    case Ipopt::Invalid_Option: return "invalid option";
    case Ipopt::Invalid_Number_Detected: return "invalid number detected";
    case Ipopt::Unrecoverable_Exception: return "unrecoverable exception";
    case Ipopt::NonIpopt_Exception_Thrown: return "non-Ipopt exception";
    case Ipopt::Insufficient_Memory: return "insufficient memory";
    case Ipopt::Internal_Error: return "internal error";
  }
  return "unknown status";
}

// ---------------------------------------------------------------------------------------
// The NLP. Owns a unit-weight copy of the problem and its evaluator; the solver drives it
// attempt by attempt through begin_attempt() and reads x() afterwards.

class IkNlp final : public Ipopt::TNLP {
 public:
  IkNlp(const IkProblem& problem, const IpoptIkSettings& settings)
      : problem_(unit_weights(problem)), settings_(settings), eval_(problem_) {
    n_ = problem_.num_variables();
    const int num_targets = static_cast<int>(problem_.targets.size());

    // Which rows become constraints (see "Redundant rows" above).
    if (problem_.relative) {
      chain_a_ = problem_.relative->chain_a;
      chain_b_ = problem_.relative->chain_b;
      for (int i = 0; i < num_targets; ++i)
        if (problem_.targets[i].kind == IkTargetKind::Pose) {
          if (problem_.targets[i].chain == chain_a_ && pose_on_a_ < 0) pose_on_a_ = i;
          if (problem_.targets[i].chain == chain_b_ && pose_on_b_ < 0) pose_on_b_ = i;
        }
    }
    int free_variables = 0;
    for (int i = 0; i < n_; ++i) free_variables += problem_.lower[i] < problem_.upper[i];
    band_ = settings_.pose_as_tolerance_band;
    select_rows(/*implied_relative=*/!band_ && pose_on_a_ >= 0 && pose_on_b_ >= 0);
    if (!band_ && target_rows_ + relative_rows_ > free_variables) {
      band_ = true;
      band_forced_ = true;
      select_rows(false);
    }
    clearance_rows_ = eval_.num_clearance_constraints();
    m_ = target_rows_ + relative_rows_ + clearance_rows_;

    if (settings_.exact_hessian && clearance_rows_ > 0)
      throw Error(
          "ipopt IK: exact_hessian needs second derivatives of the clearance constraints, "
          "which IkClearance does not provide; use the default L-BFGS Hessian");
    if (!(settings_.clearance_margin >= 0) || !std::isfinite(settings_.clearance_margin))
      throw Error("ipopt IK: clearance_margin must be finite and >= 0");

    const double pt = problem_.position_tolerance, ot = problem_.orientation_tolerance;
    g_lower_.resize(m_);
    g_upper_.resize(m_);
    for (int k = 0; k < target_rows_; ++k) {
      const double b =
          band_ ? kBandFraction * (target_row_is_position_[k] ? pt : ot) / std::sqrt(3.0) : 0.0;
      g_lower_[k] = -b;
      g_upper_[k] = b;
    }
    for (int k = 0; k < relative_rows_; ++k)
      g_lower_[target_rows_ + k] = g_upper_[target_rows_ + k] = 0.0;
    {
      int k = target_rows_ + relative_rows_;
      for (const auto& c : problem_.clearances)
        for (int i = 0; i < c->num_constraints(); ++i, ++k) {
          g_lower_[k] = c->min_distance() + settings_.clearance_margin;
          g_upper_[k] = kInfinity;
        }
    }

    r_targets_.resize(eval_.num_target_residuals());
    J_targets_.resize(eval_.num_target_residuals() * n_);
    r_relative_.resize(6);
    d_clearance_.resize(clearance_rows_);
    x_ = Eigen::VectorXd::Zero(n_);
    start_ = x_;
    ref_ = x_;

    if (settings_.exact_hessian) {
      const int nc = static_cast<int>(problem_.chains.size());
      chain_data_.reserve(nc);
      for (const IkChain& c : problem_.chains) {
        chain_data_.emplace_back(c.chain);
        chain_jac_.emplace_back(6, c.chain.dof());
        var_jac_.emplace_back(6, n_);
        chain_q_.emplace_back(c.chain.dof());
        std::vector<int> pos(n_, -1);
        for (int i = 0; i < c.chain.dof(); ++i) pos[c.variable[i]] = i;
        position_in_chain_.push_back(std::move(pos));
      }
      tips_.resize(nc);
      hessian_.resize(n_, n_);
    }
  }

  IkEvaluator& evaluator() { return eval_; }
  // Largest disagreement, relative to the tolerances, between the targets on one chain of the
  // relative-pose constraint and what a pose target on the other chain and the relative pose
  // imply for them (0 when consistent or when nothing is implied).
  double target_inconsistency() const {
    double worst = 0.0;
    const int anchor = pose_on_a_ >= 0 ? pose_on_a_ : pose_on_b_;
    if (!problem_.relative || anchor < 0) return worst;
    const Eigen::Isometry3d& a_T_b = problem_.relative->a_T_b;
    const bool anchor_is_a = anchor == pose_on_a_;
    const Eigen::Isometry3d& A = problem_.targets[anchor].pose;
    const Eigen::Isometry3d implied = anchor_is_a ? A * a_T_b : A * a_T_b.inverse();
    const int other = anchor_is_a ? chain_b_ : chain_a_;
    for (const IkTarget& t : problem_.targets) {
      if (t.chain != other) continue;
      worst = std::max(worst, (t.pose.translation() - implied.translation()).norm() /
                                  problem_.position_tolerance);
      if (t.kind == IkTargetKind::Pose)
        worst =
            std::max(worst, rotation_log(t.pose.linear() * implied.linear().transpose()).norm() /
                                problem_.orientation_tolerance);
    }
    return worst;
  }

  void set_target_pose(int index, const Eigen::Isometry3d& pose) {
    problem_.targets[index].pose = pose;
  }
  void set_relative_pose(const Eigen::Isometry3d& a_T_b) { problem_.relative->a_T_b = a_T_b; }

  void begin_attempt(const Eigen::VectorXd& start, const Eigen::VectorXd& ref,
                     Clock::time_point deadline, bool stop_when_feasible) {
    start_ = start;
    ref_ = ref;
    x_ = start;
    // Early-stop level per row: errors this small on every row meet every tolerance. With the
    // relative pose implied by two pose targets, its error is bounded by theirs: position
    // |dp_a| + |dp_b| + |p_ab| |dphi_a|, orientation |dphi_a| + |dphi_b|.
    const double pt = problem_.position_tolerance, ot = problem_.orientation_tolerance;
    feasible_threshold_ = kFeasibleFraction * std::min(pt, ot) / std::sqrt(3.0);
    if (implied_relative_) {
      const double lever = problem_.relative->a_T_b.translation().norm();
      feasible_threshold_ = std::min(feasible_threshold_,
                                     0.5 * std::min(pt / (2.0 + lever), 0.5 * ot) / std::sqrt(3.0));
    }
    if (clearance_rows_ > 0 && settings_.clearance_margin > 0)
      feasible_threshold_ = std::min(feasible_threshold_, 0.5 * settings_.clearance_margin);
    deadline_ = deadline;
    stop_when_feasible_ = stop_when_feasible;
    iterations_ = 0;
    timed_out_ = false;
    stop_reason_ = nullptr;
    reference_violation_ = std::numeric_limits<double>::infinity();
    reference_iteration_ = 0;
    callback_error_.clear();
  }
  const Eigen::VectorXd& x() const { return x_; }
  int iterations() const { return iterations_; }
  bool timed_out() const { return timed_out_; }
  const char* stop_reason() const { return stop_reason_; }
  const std::string& callback_error() const { return callback_error_; }

  // ---- Ipopt::TNLP ----
  bool get_nlp_info(Index& n, Index& m, Index& nnz_jac_g, Index& nnz_h_lag,
                    IndexStyleEnum& index_style) override {
    n = n_;
    m = m_;
    nnz_jac_g = m_ * n_;
    nnz_h_lag = settings_.exact_hessian ? n_ * (n_ + 1) / 2 : 0;
    index_style = C_STYLE;
    return true;
  }

  bool get_bounds_info(Index n, Number* x_l, Number* x_u, Index m, Number* g_l,
                       Number* g_u) override {
    for (int i = 0; i < n; ++i) {
      x_l[i] = std::isfinite(problem_.lower[i]) ? problem_.lower[i] : -kInfinity;
      x_u[i] = std::isfinite(problem_.upper[i]) ? problem_.upper[i] : kInfinity;
    }
    for (int k = 0; k < m; ++k) {
      g_l[k] = g_lower_[k];
      g_u[k] = g_upper_[k];
    }
    return true;
  }

  bool get_starting_point(Index n, bool init_x, Number* x, bool init_z, Number*, Number*, Index,
                          bool init_lambda, Number*) override {
    if (!init_x || init_z || init_lambda) return false;
    for (int i = 0; i < n; ++i) x[i] = start_[i];
    return true;
  }

  bool eval_f(Index n, const Number* x, bool, Number& obj_value) override {
    obj_value = 0.5 * (Eigen::Map<const Eigen::VectorXd>(x, n) - ref_).squaredNorm();
    return true;
  }

  bool eval_grad_f(Index n, const Number* x, bool, Number* grad_f) override {
    Eigen::Map<Eigen::VectorXd>(grad_f, n) = Eigen::Map<const Eigen::VectorXd>(x, n) - ref_;
    return true;
  }

  bool eval_g(Index n, const Number* x, bool, Index, Number* g) override {
    return guarded([&] {
      const Eigen::Map<const Eigen::VectorXd> xv(x, n);
      eval_.target_residuals(xv, r_targets_.data(), nullptr);
      for (int k = 0; k < target_rows_; ++k) g[k] = r_targets_[target_row_[k]];
      if (relative_rows_ > 0) eval_.relative_residuals(xv, g + target_rows_, nullptr);
      if (clearance_rows_ > 0)
        eval_.clearance_values(xv, g + target_rows_ + relative_rows_, nullptr);
      for (int k = 0; k < m_; ++k)
        if (!std::isfinite(g[k])) return false;
      return true;
    });
  }

  bool eval_jac_g(Index n, const Number* x, bool, Index m, Index nele_jac, Index* iRow, Index* jCol,
                  Number* values) override {
    if (values == nullptr) {
      for (int k = 0, e = 0; k < m; ++k)
        for (int j = 0; j < n; ++j, ++e) {
          iRow[e] = k;
          jCol[e] = j;
        }
      return nele_jac == m * n;
    }
    return guarded([&] {
      const Eigen::Map<const Eigen::VectorXd> xv(x, n);
      eval_.target_residuals(xv, r_targets_.data(), J_targets_.data());
      for (int k = 0; k < target_rows_; ++k)
        std::copy_n(J_targets_.data() + target_row_[k] * n, n, values + k * n);
      if (relative_rows_ > 0)
        eval_.relative_residuals(xv, r_relative_.data(), values + target_rows_ * n);
      if (clearance_rows_ > 0)
        eval_.clearance_values(xv, d_clearance_.data(),
                               values + (target_rows_ + relative_rows_) * n);
      for (int e = 0; e < m * n; ++e)
        if (!std::isfinite(values[e])) return false;
      return true;
    });
  }

  bool eval_h(Index n, const Number* x, bool, Number obj_factor, Index, const Number* lambda, bool,
              Index nele_hess, Index* iRow, Index* jCol, Number* values) override {
    if (!settings_.exact_hessian) return false;
    if (values == nullptr) {
      for (int i = 0, e = 0; i < n; ++i)
        for (int j = 0; j <= i; ++j, ++e) {
          iRow[e] = i;
          jCol[e] = j;
        }
      return nele_hess == n * (n + 1) / 2;
    }
    return guarded([&] {
      lagrangian_hessian(Eigen::Map<const Eigen::VectorXd>(x, n), obj_factor, lambda);
      for (int i = 0, e = 0; i < n; ++i)
        for (int j = 0; j <= i; ++j, ++e) values[e] = hessian_(i, j);
      return hessian_.allFinite();
    });
  }

  void finalize_solution(Ipopt::SolverReturn, Index n, const Number* x, const Number*,
                         const Number*, Index, const Number*, const Number*, Number,
                         const Ipopt::IpoptData*, Ipopt::IpoptCalculatedQuantities*) override {
    x_ = Eigen::Map<const Eigen::VectorXd>(x, n);
  }

  bool intermediate_callback(Ipopt::AlgorithmMode mode, Index iter, Number, Number inf_pr, Number,
                             Number, Number, Number, Number, Number, Index, const Ipopt::IpoptData*,
                             Ipopt::IpoptCalculatedQuantities*) override {
    iterations_ = iter;
    if (Clock::now() >= deadline_) {
      timed_out_ = true;
      stop_reason_ = "time budget exhausted";
      return false;
    }
    // Ipopt's restoration phase (entered when the filter line search stalls, mostly after huge
    // Newton steps near a singular Jacobian) ends at a local minimiser of the infeasibility in
    // about two thirds of the IK attempts we measured and costs 20-40 iterations: a random
    // restart is the better use of the budget. Over-determined problems (band_forced_) are the
    // exception: there the linearised constraints are inconsistent away from a solution and
    // the restoration phase is how Ipopt gets close.
    if (mode != Ipopt::RegularMode) {
      if (!band_forced_) {
        stop_reason_ = "restoration phase needed, restarted instead";
        return false;
      }
      if (inf_pr <= feasible_threshold_) return true;  // Ipopt returns to the regular phase
    } else if (inf_pr <= feasible_threshold_) {
      if (!stop_when_feasible_) return true;
      stop_reason_ = "feasible";
      return false;
    }
    // Stagnation while infeasible: the constraint violation has not halved within
    // kStagnationWindow iterations (local minimum of the violation, crawl along a limit);
    // a restart is cheaper.
    if (inf_pr < 0.5 * reference_violation_) {
      reference_violation_ = inf_pr;
      reference_iteration_ = iter;
    } else if (iter - reference_iteration_ >= kStagnationWindow) {
      stop_reason_ = "constraint violation stagnated";
      return false;
    }
    return true;
  }

  // Full (symmetric) Hessian of obj_factor * f + lambda^T g at x into hessian_.
  void lagrangian_hessian(const Eigen::Ref<const Eigen::VectorXd>& x, double obj_factor,
                          const double* lambda) {
    hessian_.setZero();
    hessian_.diagonal().setConstant(obj_factor);
    for (size_t c = 0; c < problem_.chains.size(); ++c) {
      const IkChain& ic = problem_.chains[c];
      for (int i = 0; i < ic.chain.dof(); ++i) chain_q_[c][i] = x[ic.variable[i]];
      tips_[c] = ic.chain.jacobian(chain_data_[c], chain_q_[c], chain_jac_[c]);
      var_jac_[c].setZero();
      for (int i = 0; i < ic.chain.dof(); ++i)
        var_jac_[c].col(ic.variable[i]) = chain_jac_[c].col(i);
    }
    int row = 0;
    for (int ti : kept_targets_) {
      const IkTarget& t = problem_.targets[ti];
      const int c = t.chain;
      const Eigen::Vector3d lp(lambda[row], lambda[row + 1], lambda[row + 2]);
      row += 3;
      for (int i = 0; i < n_; ++i)
        for (int j = 0; j <= i; ++j) hessian_(i, j) += lp.dot(dv(c, i, j));
      if (t.kind != IkTargetKind::Pose) continue;
      const Eigen::Vector3d lo(lambda[row], lambda[row + 1], lambda[row + 2]);
      row += 3;
      const Eigen::Vector3d phi = rotation_log(tips_[c].linear() * t.pose.linear().transpose());
      const Eigen::Matrix3d Jinv = so3_left_jacobian_inverse(phi);
      double cc, dc;
      left_jacobian_inverse_coefficients(phi.norm(), cc, dc);
      const Eigen::Vector3d lJ = Jinv.transpose() * lo;
      for (int i = 0; i < n_; ++i) {
        const Eigen::Vector3d wi = w(c, i);
        const Eigen::Vector3d dphi_i = Jinv * wi;
        for (int j = 0; j <= i; ++j)
          hessian_(i, j) += left_jacobian_inverse_derivative(lo, phi, cc, dc, dphi_i, w(c, j)) +
                            lJ.dot(dw(c, i, j));
      }
    }
    if (relative_rows_ > 0) {
      const IkRelativePose& rel = *problem_.relative;
      const int a = rel.chain_a, b = rel.chain_b;
      const Eigen::Matrix3d RaT = tips_[a].linear().transpose();
      const Eigen::Vector3d d = tips_[b].translation() - tips_[a].translation();
      const Eigen::Vector3d lp(lambda[row], lambda[row + 1], lambda[row + 2]);
      const Eigen::Vector3d lo(lambda[row + 3], lambda[row + 4], lambda[row + 5]);
      const Eigen::Vector3d mu =
          RaT.transpose() * lp;  // R_a lambda_p: position multipliers in the base
      const Eigen::Vector3d phi =
          rotation_log(RaT * tips_[b].linear() * rel.a_T_b.linear().transpose());
      const Eigen::Matrix3d Jinv = so3_left_jacobian_inverse(phi);
      double cc, dc;
      left_jacobian_inverse_coefficients(phi.norm(), cc, dc);
      const Eigen::Vector3d nu = RaT.transpose() * (Jinv.transpose() * lo);  // R_a Jinv^T lambda_o
      for (int i = 0; i < n_; ++i) {
        const Eigen::Vector3d wai = w(a, i);
        const Eigen::Vector3d dd_i = v(b, i) - v(a, i);
        const Eigen::Vector3d dphi_i = Jinv * (RaT * (w(b, i) - wai));
        for (int j = 0; j <= i; ++j) {
          const Eigen::Vector3d waj = w(a, j);
          // position: d/dx_i of R_a^T u_j, u_j = v_bj - v_aj + d x w_aj
          const Eigen::Vector3d u_j = v(b, j) - v(a, j) + cross(d, waj);
          const Eigen::Vector3d du_j =
              dv(b, i, j) - dv(a, i, j) + cross(dd_i, waj) + cross(d, dw(a, i, j));
          double h = mu.dot(du_j - cross(wai, u_j));
          // orientation: d/dx_i of Jinv(phi) z_j, z_j = R_a^T (w_bj - w_aj)
          const Eigen::Vector3d dwj = w(b, j) - waj;
          const Eigen::Vector3d z_j = RaT * dwj;
          h += left_jacobian_inverse_derivative(lo, phi, cc, dc, dphi_i, z_j);
          h += nu.dot(dw(b, i, j) - dw(a, i, j) - cross(wai, dwj));
          hessian_(i, j) += h;
        }
      }
    }
    hessian_.triangularView<Eigen::StrictlyUpper>() =
        hessian_.transpose().triangularView<Eigen::StrictlyUpper>();
  }

 private:
  // Target and relative rows. implied_relative: keep every target and leave the relative-pose
  // rows out (needs pose targets on both chains); else, with a relative pose and a pose target
  // on one of its chains, leave out the targets on the other chain.
  void select_rows(bool implied_relative) {
    implied_relative_ = implied_relative;
    kept_targets_.clear();
    target_row_.clear();
    target_row_is_position_.clear();
    int implied_chain = -1;
    if (problem_.relative && !implied_relative)
      implied_chain = pose_on_a_ >= 0 ? chain_b_ : (pose_on_b_ >= 0 ? chain_a_ : -1);
    int row = 0;
    for (int i = 0; i < static_cast<int>(problem_.targets.size()); ++i) {
      const IkTarget& t = problem_.targets[i];
      const int rows = t.kind == IkTargetKind::Pose ? 6 : 3;
      if (t.chain != implied_chain) {
        kept_targets_.push_back(i);
        for (int k = 0; k < rows; ++k) {
          target_row_.push_back(row + k);
          target_row_is_position_.push_back(k < 3);
        }
      }
      row += rows;
    }
    target_rows_ = static_cast<int>(target_row_.size());
    relative_rows_ = implied_relative ? 0 : eval_.num_relative_residuals();
  }

  static IkProblem unit_weights(IkProblem p) {
    for (IkTarget& t : p.targets) t.position_weight = t.orientation_weight = 1.0;
    return p;
  }

  // Any exception from user code (IkClearance) becomes an evaluation failure for Ipopt.
  template <class F>
  bool guarded(F&& f) {
    try {
      return f();
    } catch (const std::exception& e) {
      callback_error_ = e.what();
    } catch (...) {
      callback_error_ = "unknown exception";
    }
    return false;
  }

  // Columns of chain c's geometric Jacobian in variable space (zero off the chain).
  Eigen::Vector3d v(int c, int i) const { return var_jac_[c].block<3, 1>(0, i); }
  Eigen::Vector3d w(int c, int i) const { return var_jac_[c].block<3, 1>(3, i); }
  // d v_cj / d x_i and d w_cj / d x_i (tip linear / angular Jacobian columns): a revolute
  // joint rotates everything after it, a prismatic one translates it.
  Eigen::Vector3d dv(int c, int i, int j) const {
    const int pi = position_in_chain_[c][i], pj = position_in_chain_[c][j];
    if (pi < 0 || pj < 0) return Eigen::Vector3d::Zero();
    return pi <= pj ? cross(w(c, i), v(c, j)) : cross(w(c, j), v(c, i));
  }
  Eigen::Vector3d dw(int c, int i, int j) const {
    const int pi = position_in_chain_[c][i], pj = position_in_chain_[c][j];
    if (pi < 0 || pj < 0 || pi >= pj) return Eigen::Vector3d::Zero();
    return cross(w(c, i), w(c, j));
  }

  IkProblem problem_;  // unit weights; declared before eval_, which points at it
  IpoptIkSettings settings_;
  IkEvaluator eval_;
  int n_ = 0, m_ = 0, target_rows_ = 0, relative_rows_ = 0, clearance_rows_ = 0;
  int chain_a_ = -1, chain_b_ = -1;      // of the relative-pose constraint
  int pose_on_a_ = -1, pose_on_b_ = -1;  // first pose target on each of them
  bool implied_relative_ = false;        // relative-pose rows left out (implied by the targets)
  bool band_ = false, band_forced_ = false;
  std::vector<int> kept_targets_;
  std::vector<int> target_row_;  // constraint row k -> row of IkEvaluator::target_residuals
  std::vector<bool> target_row_is_position_;
  Eigen::VectorXd g_lower_, g_upper_;
  double feasible_threshold_ = 0.0;

  Eigen::VectorXd r_targets_, J_targets_, r_relative_, d_clearance_;
  Eigen::VectorXd x_, start_, ref_;
  Clock::time_point deadline_;
  bool stop_when_feasible_ = false, timed_out_ = false;
  const char* stop_reason_ = nullptr;  // why intermediate_callback stopped the attempt
  int iterations_ = 0, reference_iteration_ = 0;
  double reference_violation_ = 0.0;
  std::string callback_error_;

  // Exact Hessian scratch.
  std::vector<ChainData> chain_data_;
  std::vector<Eigen::Matrix<double, 6, Eigen::Dynamic>> chain_jac_, var_jac_;
  std::vector<Eigen::VectorXd> chain_q_;
  std::vector<std::vector<int>> position_in_chain_;
  std::vector<Eigen::Isometry3d> tips_;
  Eigen::MatrixXd hessian_;
};

// ---------------------------------------------------------------------------------------

class IpoptIk final : public IkSolver {
 public:
  IpoptIk(const IkProblem& problem, const IpoptIkSettings& settings)
      : problem_(problem), settings_(settings) {
    problem_.validate();
    nlp_ = new IkNlp(problem_, settings_);
    app_ = new Ipopt::IpoptApplication(/*create_console_out=*/false);
    set_option("print_level", 0);
    set_option("sb", "yes");
    set_option("print_user_options", "no");
    set_option("print_timing_statistics", "no");
    set_option("linear_solver", "mumps");
    set_option("hessian_approximation", settings_.exact_hessian ? "exact" : "limited-memory");
    set_option("nlp_scaling_method", "none");  // constraints are in m and rad already
    set_option("nlp_lower_bound_inf", -1e19);
    set_option("nlp_upper_bound_inf", 1e19);
    // Convergence: the constraint tolerance is what makes a solution; errors() decides anyway.
    const double tol = std::min(problem_.position_tolerance, problem_.orientation_tolerance);
    set_option("tol", 1e-8);
    set_option("constr_viol_tol", 0.1 * tol / std::sqrt(3.0));
    set_option("dual_inf_tol", 1e-6);
    set_option("compl_inf_tol", 1e-8);
    set_option("acceptable_tol", 1e-6);
    set_option("acceptable_iter", 3);
    set_option("acceptable_constr_viol_tol", 0.1 * tol / std::sqrt(3.0));
    set_option("acceptable_dual_inf_tol", 1e-4);
    set_option("acceptable_compl_inf_tol", 1e-6);
    // Per-iteration cost, which for these tiny NLPs is dominated by MUMPS calls (~50 us each
    // with Debian's MUMPS 5.5, whatever the size): a monotone barrier (no extra solves for the
    // adaptive mu oracle), L-BFGS terms inside the augmented system instead of
    // Sherman-Morrison backsolves, no least-squares multiplier estimate at the start, no
    // mandatory iterative refinement, and a small MUMPS workspace (Ipopt enlarges it on demand).
    set_option("mu_strategy", "monotone");
    set_option("mu_init", 1e-4);
    set_option("limited_memory_aug_solver", "extended");
    set_option("constr_mult_init_max", 0.0);
    set_option("min_refinement_steps", 0);
    set_option("mumps_mem_percent", 10);
    set_option("max_soc", 0);  // second-order corrections: extra solves, no gain measured here
    set_option("honor_original_bounds", "yes");
    set_option("max_iter", 100);
    set_option("max_cpu_time", 1e6);
    const Ipopt::ApplicationReturnStatus init = app_->Initialize(std::string());  // no options file
    if (init != Ipopt::Solve_Succeeded)
      throw Error(std::string("ipopt IK: Ipopt initialisation failed: ") + describe(init));
    warm_up();
  }

  const char* name() const override { return "ipopt"; }
  const IkProblem& problem() const override { return problem_; }

  void set_target(int index, const Eigen::Isometry3d& pose) override {
    ik_detail::replace_target(problem_, index, pose, "ipopt IK");
    nlp_->set_target_pose(index, pose);
  }

  void set_relative(const Eigen::Isometry3d& a_T_b) override {
    ik_detail::replace_relative(problem_, a_T_b, "ipopt IK");
    nlp_->set_relative_pose(a_T_b);
  }

  IkResult solve(const Eigen::VectorXd& seed, const IkOptions& options) override;

 private:
  template <class T>
  void set_option(const std::string& name, const T& value) {
    bool ok;
    if constexpr (std::is_same_v<T, int>)
      ok = app_->Options()->SetIntegerValue(name, value);
    else if constexpr (std::is_floating_point_v<T>)
      ok = app_->Options()->SetNumericValue(name, value);
    else
      ok = app_->Options()->SetStringValue(name, value);
    if (!ok) throw Error("ipopt IK: Ipopt rejected option '" + name + "'");
  }

  // The first OptimizeTNLP builds Ipopt's algorithm objects and the MUMPS instance and touches
  // much of both libraries for the first time: several ms, which would otherwise come out of
  // the first solve's budget. One iteration from the limit midpoint does all of it here.
  void warm_up() {
    const int n = problem_.num_variables();
    Eigen::VectorXd start(n);
    for (int i = 0; i < n; ++i) {
      const double lo = problem_.lower[i], hi = problem_.upper[i];
      start[i] = std::isfinite(lo) && std::isfinite(hi) ? 0.5 * (lo + hi) : std::clamp(0.0, lo, hi);
    }
    app_->Options()->SetIntegerValue("max_iter", 1);
    attempt(start, start, Clock::now() + std::chrono::milliseconds(100), false);
    app_->Options()->SetIntegerValue("max_iter", max_iter_set_);
  }

  // One Ipopt run from start; returns Ipopt's status.
  Ipopt::ApplicationReturnStatus attempt(const Eigen::VectorXd& start, const Eigen::VectorXd& ref,
                                         Clock::time_point deadline, bool stop_when_feasible) {
    nlp_->begin_attempt(start, ref, deadline, stop_when_feasible);
    Ipopt::ApplicationReturnStatus status;
    if (!structure_ready_) {
      status = app_->OptimizeTNLP(Ipopt::SmartPtr<Ipopt::TNLP>(Ipopt::GetRawPtr(nlp_)));
    } else {
      status = app_->ReOptimizeTNLP(Ipopt::SmartPtr<Ipopt::TNLP>(Ipopt::GetRawPtr(nlp_)));
    }
    // Ipopt's algorithm objects are reusable unless something went wrong outside the iteration.
    structure_ready_ = status > Ipopt::Not_Enough_Degrees_Of_Freedom;
    return status;
  }

  void random_start(const Eigen::VectorXd& seed, Eigen::VectorXd& start) {
    ik_detail::random_start(problem_, seed, rng_, start);
  }

  IkProblem problem_;
  IpoptIkSettings settings_;
  Ipopt::SmartPtr<IkNlp> nlp_;
  Ipopt::SmartPtr<Ipopt::IpoptApplication> app_;  // released first: it refers to nlp_
  bool structure_ready_ = false;
  int max_iter_set_ = 100;
  std::mt19937_64 rng_;
};

IkResult IpoptIk::solve(const Eigen::VectorXd& seed_in, const IkOptions& options) {
  const Clock::time_point t0 = Clock::now();
  IkResult result;
  const auto elapsed_us = [&] {
    return std::chrono::duration<double, std::micro>(Clock::now() - t0).count();
  };
  const int n = problem_.num_variables();
  const auto invalid = [&](const std::string& message) {
    result.status = IkStatus::InvalidInput;
    result.message = "ipopt IK: " + message;
    result.time_us = elapsed_us();
    return result;
  };
  if (const std::string bad = ik_detail::check_inputs(problem_, seed_in, options); !bad.empty())
    return invalid(bad);

  const Clock::time_point deadline = ik_detail::deadline_after(t0, options.timeout_s);
  rng_.seed(options.rng_seed);
  if (options.max_iterations != max_iter_set_) {
    app_->Options()->SetIntegerValue("max_iter", options.max_iterations);
    max_iter_set_ = options.max_iterations;
  }

  Eigen::VectorXd seed = seed_in;
  ik_detail::clamp_to_bounds(problem_, seed);
  const Eigen::VectorXd ref = problem_.posture ? problem_.posture->preferred : seed;
  const bool stop_when_feasible =
      settings_.stop_when_feasible && options.search == IkSearch::Speed && !problem_.posture;

  IkEvaluator& eval = nlp_->evaluator();
  Eigen::VectorXd start = seed, x(n), solution = seed, best_effort = seed;
  double best_distance = std::numeric_limits<double>::infinity();
  double best_score = std::numeric_limits<double>::infinity();
  int attempts = 0;
  bool out_of_time = false;
  std::string last_ipopt;
  while (options.max_attempts == 0 || attempts < options.max_attempts) {
    if (attempts > 0 && Clock::now() >= deadline) {
      out_of_time = true;
      break;
    }
    if (attempts > 0) random_start(seed, start);
    const Ipopt::ApplicationReturnStatus status = attempt(start, ref, deadline, stop_when_feasible);
    ++attempts;
    last_ipopt = status == Ipopt::User_Requested_Stop && nlp_->stop_reason() ? nlp_->stop_reason()
                                                                             : describe(status);
    if (!nlp_->callback_error().empty()) last_ipopt += " (" + nlp_->callback_error() + ")";
    result.iterations += nlp_->iterations();
    x = nlp_->x();
    for (int i = 0; i < n; ++i) x[i] = std::clamp(x[i], problem_.lower[i], problem_.upper[i]);
    const IkErrors e = eval.errors(x);
    if (e.converged(problem_)) {
      ++result.solutions_found;
      const double distance = (x - seed).norm();
      if (distance < best_distance) {
        best_distance = distance;
        solution = x;
      }
      if (options.search == IkSearch::Speed || distance == 0.0) break;
    } else if (result.solutions_found == 0) {
      const double score = error_score(e, problem_);
      if (score < best_score || attempts == 1) {
        best_score = score;
        best_effort = x;
      }
    }
    if (nlp_->timed_out()) {
      out_of_time = true;
      break;
    }
  }
  result.restarts = attempts - 1;
  const std::string plural = attempts == 1 ? "" : "s";
  if (result.solutions_found > 0) {
    result.status = IkStatus::Success;
    result.q = solution;
    result.errors = eval.errors(result.q);
    result.message = "converged (" + std::to_string(result.solutions_found) + " solution" +
                     (result.solutions_found == 1 ? "" : "s") + " in " + std::to_string(attempts) +
                     " attempt" + plural + ")";
  } else {
    result.status = IkStatus::NotConverged;
    result.q = best_effort;
    result.errors = eval.errors(result.q);
    result.message =
        "no solution within tolerance after " + std::to_string(attempts) + " attempt" + plural +
        " (" + (out_of_time ? "time budget exhausted" : "attempt limit reached") +
        "; last attempt: " + last_ipopt + "); best effort: " + format_errors(result.errors);
    if (nlp_->target_inconsistency() > 1.0)
      result.message +=
          "; the targets contradict the relative-pose constraint (target of one chain * "
          "relative pose != target of the other), so no configuration can meet them all";
  }
  result.time_us = elapsed_us();
  return result;
}

}  // namespace

std::unique_ptr<IkSolver> make_ipopt_ik(const IkProblem& problem, const IpoptIkSettings& settings) {
  return std::make_unique<IpoptIk>(problem, settings);
}

std::unique_ptr<IkSolver> make_ipopt_ik(const IkProblem& problem) {
  return make_ipopt_ik(problem, IpoptIkSettings{});
}

namespace detail {

IpoptIkNlpValues evaluate_ipopt_ik_nlp(const IkProblem& problem, const IpoptIkSettings& settings,
                                       const Eigen::VectorXd& x, const Eigen::VectorXd& x_ref,
                                       double obj_factor, const Eigen::VectorXd& lambda) {
  Ipopt::SmartPtr<IkNlp> nlp = new IkNlp(problem, settings);
  Index n, m, nnz_jac, nnz_h;
  Ipopt::TNLP::IndexStyleEnum style;
  nlp->get_nlp_info(n, m, nnz_jac, nnz_h, style);
  const Eigen::VectorXd multipliers = lambda.size() == 0 ? Eigen::VectorXd::Zero(m) : lambda;
  if (x.size() != n || x_ref.size() != n || multipliers.size() != m)
    throw Error("evaluate_ipopt_ik_nlp: x, x_ref or lambda has the wrong size (" +
                std::to_string(n) + " variables, " + std::to_string(m) + " constraints)");
  nlp->begin_attempt(x, x_ref, Clock::time_point::max(), false);
  IpoptIkNlpValues v;
  v.grad_f.resize(n);
  v.g.resize(m);
  v.g_lower.resize(m);
  v.g_upper.resize(m);
  Eigen::VectorXd x_l(n), x_u(n);
  nlp->get_bounds_info(n, x_l.data(), x_u.data(), m, v.g_lower.data(), v.g_upper.data());
  nlp->eval_f(n, x.data(), true, v.f);
  nlp->eval_grad_f(n, x.data(), false, v.grad_f.data());
  if (!nlp->eval_g(n, x.data(), false, m, v.g.data()))
    throw Error("evaluate_ipopt_ik_nlp: eval_g failed");
  RowMatrix J(m, n);
  if (!nlp->eval_jac_g(n, x.data(), false, m, nnz_jac, nullptr, nullptr, J.data()))
    throw Error("evaluate_ipopt_ik_nlp: eval_jac_g failed");
  v.jacobian = J;
  if (settings.exact_hessian) {
    Eigen::VectorXd lower(nnz_h);
    if (!nlp->eval_h(n, x.data(), false, obj_factor, m, multipliers.data(), true, nnz_h, nullptr,
                     nullptr, lower.data()))
      throw Error("evaluate_ipopt_ik_nlp: eval_h failed");
    v.hessian.resize(n, n);
    for (int i = 0, e = 0; i < n; ++i)
      for (int j = 0; j <= i; ++j, ++e) v.hessian(i, j) = v.hessian(j, i) = lower[e];
  }
  return v;
}

}  // namespace detail

}  // namespace trajcal
