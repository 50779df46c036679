// trajcal ik / trajcal ik-bench: inverse kinematics on any chain or on both arms, and the
// TRAC-IK benchmark protocol with KDL run side by side.
#include <algorithm>
#include <cstdio>
#include <iostream>
#include <numeric>
#include <random>
#include <sstream>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "benches/baselines/kdl_ik.hpp"
#include "problems/configuration.hpp"
#include "problems/error.hpp"
#include "problems/pose_text.hpp"
#include "solvers/ik_solver.hpp"

namespace trajcal::cli {
namespace {

struct IkCliOptions : CommonOptions {
  std::string chain, target, seed, solver = "ceres", search = "speed";
  std::string left, right, object, grasp_left, grasp_right;
  double timeout_ms = 0.0;  // 0: 5 ms for one chain, 20 ms for two arms
  double tol = 1e-5;
  bool position_only = false;
};

std::string chain_list(const Robot& robot) {
  std::string s;
  for (const NamedChain& c : robot.chains) s += (s.empty() ? "" : ", ") + c.name;
  return s;
}

// The chain for single-chain IK: --chain, or the robot's only chain.
std::pair<std::string, Chain> pick_chain(const Robot& robot, const std::string& spec) {
  if (!spec.empty()) return {spec, robot.resolve_chain(spec)};
  if (robot.chains.size() == 1) return {robot.chains[0].name, robot.chains[0].chain};
  throw Error("robot '" + robot.name + "' has several chains (" + chain_list(robot) +
              "): pick one with --chain NAME|BASE:TIP" +
              (robot.dual_arm ? ", or give --left/--right or --object for both arms" : ""));
}

double effective_timeout_s(double timeout_ms, bool dual) {
  if (timeout_ms < 0 || !std::isfinite(timeout_ms))
    throw Error("--timeout-ms must be a positive number");
  return (timeout_ms > 0 ? timeout_ms : (dual ? 20.0 : 5.0)) * 1e-3;
}

Eigen::VectorXd default_seed(const IkProblem& p) {
  Eigen::VectorXd seed(p.num_variables());
  for (int i = 0; i < seed.size(); ++i)
    seed[i] = std::isfinite(p.lower[i]) && std::isfinite(p.upper[i])
                  ? 0.5 * (p.lower[i] + p.upper[i])
                  : 0.0;
  return seed;
}

// --seed holds the problem's variables, or the whole configuration in `info` order.
Eigen::VectorXd seed_from(const std::string& text, const IkProblem& p, const Model& m) {
  if (text.empty()) return default_seed(p);
  const Eigen::VectorXd v = parse_vector(text, "--seed");
  if (v.size() == p.num_variables()) {
    check_configuration(v, p.variable_names, p.lower, p.upper, "--seed");
    return v;
  }
  if (v.size() == m.nq()) {
    check_configuration(v, m.q_names(), m.lower_limits(), m.upper_limits(), "--seed");
    Eigen::VectorXd seed(p.num_variables());
    for (int i = 0; i < seed.size(); ++i) {
      const int j = m.find_joint(p.variable_names[i]);
      seed[i] = v[m.joints()[j].q_index];
    }
    return seed;
  }
  std::ostringstream msg;
  msg << "--seed: expected " << p.num_variables() << " values (";
  for (size_t i = 0; i < p.variable_names.size(); ++i) msg << (i ? " " : "") << p.variable_names[i];
  msg << ") or " << m.nq() << " (the whole robot), got " << v.size();
  throw Error(msg.str());
}

IkSearch parse_search(const std::string& s) {
  if (s == "speed") return IkSearch::Speed;
  if (s == "distance") return IkSearch::Distance;
  throw Error("--search must be speed or distance (got '" + s + "')");
}

nlohmann::json result_json(const IkResult& r, const IkProblem& p, const std::string& solver) {
  return {{"success", r.success()},
          {"status", to_string(r.status)},
          {"solver", solver},
          {"joint_names", p.variable_names},
          {"q", to_json(r.q)},
          {"position_error_m", r.errors.position},
          {"orientation_error_rad", r.errors.orientation},
          {"relative_position_error_m", r.errors.relative_position},
          {"relative_orientation_error_rad", r.errors.relative_orientation},
          {"within_limits", r.errors.within_limits},
          {"iterations", r.iterations},
          {"restarts", r.restarts},
          {"solutions_found", r.solutions_found},
          {"time_us", r.time_us},
          {"message", r.message}};
}

// ---------------------------------------------------------------------------------------
// ik-bench

struct BenchOptions : CommonOptions {
  std::string chain, seed_mode = "mid", solvers = "ceres,ipopt,kdl_nr_jl,kdl_lma";
  int samples = 10000;
  std::uint64_t rng_seed = 42;
  double timeout_ms = 0.0, tol = 1e-5;
  bool dual = false, quiet = false;
};

struct Stats {
  std::string solver;
  int samples = 0, successes = 0;
  std::vector<double> times_us;
  double max_position_error = 0, max_orientation_error = 0;  // over successes
  int limit_violations = 0;

  double rate() const { return samples ? double(successes) / samples : 0.0; }
  double mean() const {
    return times_us.empty()
               ? 0.0
               : std::accumulate(times_us.begin(), times_us.end(), 0.0) / times_us.size();
  }
  double percentile(double p) const {
    if (times_us.empty()) return 0.0;
    std::vector<double> t = times_us;
    const size_t k = std::min(t.size() - 1, static_cast<size_t>(p * (t.size() - 1) + 0.5));
    std::nth_element(t.begin(), t.begin() + k, t.end());
    return t[k];
  }
};

std::vector<std::string> split(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream in(s);
  std::string item;
  while (std::getline(in, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

void progress(const BenchOptions& o, const std::string& solver, int done, int total) {
  if (o.quiet || total < 10 || done % (total / 10) != 0) return;
  std::fprintf(stderr, "ik-bench: %s %d/%d samples\n", solver.c_str(), done, total);
}

Eigen::VectorXd random_within(const Eigen::VectorXd& lo, const Eigen::VectorXd& hi,
                              std::mt19937_64& rng) {
  Eigen::VectorXd q(lo.size());
  for (int i = 0; i < q.size(); ++i) {
    const double a = std::isfinite(lo[i]) ? lo[i] : -M_PI, b = std::isfinite(hi[i]) ? hi[i] : M_PI;
    q[i] = std::uniform_real_distribution<double>(a, b)(rng);
  }
  return q;
}

void record(Stats& s, const IkResult& r, const IkProblem& p) {
  ++s.samples;
  s.times_us.push_back(r.time_us);
  if (r.success()) {
    ++s.successes;
    s.max_position_error = std::max(s.max_position_error, r.errors.position);
    s.max_orientation_error = std::max(s.max_orientation_error, r.errors.orientation);
  }
  for (int i = 0; i < r.q.size(); ++i)
    if (r.q[i] < p.lower[i] - 1e-10 || r.q[i] > p.upper[i] + 1e-10) ++s.limit_violations;
}

int run_bench(const BenchOptions& o) {
  if (o.samples <= 0) throw Error("--samples must be positive");
  if (!(o.tol > 0)) throw Error("--tol must be positive");
  if (o.seed_mode != "mid" && o.seed_mode != "random")
    throw Error("--seed-mode must be mid or random");
  const Robot robot = load_robot(o.robot);
  const double timeout_s = effective_timeout_s(o.timeout_ms, o.dual);
  std::mt19937_64 rng(o.rng_seed);
  std::vector<std::string> solver_names = split(o.solvers);
  std::vector<Stats> stats;
  std::string task;
  IkOptions ik_options;
  ik_options.timeout_s = timeout_s;

  if (!o.dual) {
    const auto [chain_name, chain] = pick_chain(robot, o.chain);
    task = "chain " + chain_name + " (" + chain.base_frame() + " -> " + chain.tip_frame() + ", " +
           std::to_string(chain.dof()) + " joints)";
    IkProblem problem = IkProblem::single(chain_name, chain,
                                          chain.tip_pose(default_seed(IkProblem::single(
                                              chain_name, chain, Eigen::Isometry3d::Identity()))));
    problem.position_tolerance = problem.orientation_tolerance = o.tol;
    std::vector<std::unique_ptr<IkSolver>> ours;
    std::vector<std::unique_ptr<baseline::KdlIk>> kdl;
    for (const std::string& name : solver_names) {
      stats.push_back(Stats{name, 0, 0, {}, 0, 0, 0});
      if (name == "ceres" || name == "ipopt") {
        ours.push_back(make_ik_solver(name, problem));
        kdl.push_back(nullptr);
      } else if (name == "kdl_nr_jl" || name == "kdl_lma") {
        ours.push_back(nullptr);
        kdl.push_back(std::make_unique<baseline::KdlIk>(
            chain,
            name == "kdl_nr_jl" ? baseline::KdlIkKind::NewtonRaphsonJL
                                : baseline::KdlIkKind::LevenbergMarquardt,
            o.tol));
      } else {
        throw Error("--solvers: unknown solver '" + name + "' (ceres, ipopt, kdl_nr_jl, kdl_lma)");
      }
    }
    // The same targets and seeds for every solver; each solver then runs its own pass, so no
    // solver's caches are evicted by another's between calls.
    const Eigen::VectorXd mid = default_seed(problem);
    std::vector<Eigen::Isometry3d> targets(o.samples);
    std::vector<Eigen::VectorXd> seeds(o.samples);
    for (int k = 0; k < o.samples; ++k) {
      targets[k] = chain.tip_pose(random_within(problem.lower, problem.upper, rng));
      seeds[k] = o.seed_mode == "mid" ? mid : random_within(problem.lower, problem.upper, rng);
    }
    for (size_t s = 0; s < solver_names.size(); ++s) {
      std::mt19937_64 restart_rng(o.rng_seed + 1);
      for (int k = 0; k < o.samples; ++k) {
        if (ours[s]) {
          ours[s]->set_target(0, targets[k]);
          ik_options.rng_seed = o.rng_seed + k;
          record(stats[s], ours[s]->solve(seeds[k], ik_options), ours[s]->problem());
        } else {
          const baseline::KdlIkResult r =
              kdl[s]->solve(targets[k], seeds[k], timeout_s, restart_rng);
          IkResult as_ours;
          as_ours.status = r.success ? IkStatus::Success : IkStatus::NotConverged;
          as_ours.time_us = r.time_us;
          as_ours.errors.position = r.position_error;
          as_ours.errors.orientation = r.orientation_error;
          if (r.q.size() == problem.num_variables()) as_ours.q = r.q;
          record(stats[s], as_ours, problem);
        }
        progress(o, solver_names[s], k + 1, o.samples);
      }
    }
  } else {
    if (!robot.dual_arm) throw Error("robot '" + robot.name + "' is not a dual-arm robot (--dual)");
    const DualArm& arms = *robot.dual_arm;
    task = "coordinated dual arm " + arms.left_name() + " + " + arms.right_name() +
           ", held object with relative-pose constraint";
    const Eigen::VectorXd q0 = robot.model->neutral_configuration();
    const Eigen::Isometry3d grasp = Eigen::Isometry3d(Eigen::Translation3d(0, 0, 0.08));
    IkProblem problem =
        IkProblem::held_object(arms, robot.model->q_names(), arms.left_pose(q0) * grasp, grasp,
                               arms.right_pose(q0).inverse() * arms.left_pose(q0) * grasp);
    problem.position_tolerance = problem.orientation_tolerance = o.tol;
    std::vector<std::unique_ptr<IkSolver>> ours;
    for (const std::string& name : solver_names) {
      if (name != "ceres" && name != "ipopt") continue;  // KDL has no coordinated IK
      stats.push_back(Stats{name, 0, 0, {}, 0, 0, 0});
      ours.push_back(make_ik_solver(name, problem));
    }
    if (ours.empty()) throw Error("--dual: needs --solvers with ceres and/or ipopt");
    const Eigen::VectorXd mid = default_seed(problem);
    std::vector<Eigen::Isometry3d> lefts(o.samples), rights(o.samples);
    std::vector<Eigen::VectorXd> seeds(o.samples);
    for (int k = 0; k < o.samples; ++k) {
      const Eigen::VectorXd q_true = random_within(problem.lower, problem.upper, rng);
      arms.poses(q_true, lefts[k], rights[k]);
      seeds[k] = o.seed_mode == "mid" ? mid : random_within(problem.lower, problem.upper, rng);
    }
    for (size_t s = 0; s < ours.size(); ++s) {
      for (int k = 0; k < o.samples; ++k) {
        ours[s]->set_target(0, lefts[k]);
        ours[s]->set_target(1, rights[k]);
        ours[s]->set_relative(lefts[k].inverse() * rights[k]);
        ik_options.rng_seed = o.rng_seed + k;
        record(stats[s], ours[s]->solve(seeds[k], ik_options), ours[s]->problem());
        progress(o, stats[s].solver, k + 1, o.samples);
      }
    }
  }

  const Stats* reference = nullptr;
  for (const Stats& s : stats)
    if (s.solver == "kdl_nr_jl") reference = &s;
  if (o.json) {
    nlohmann::json solvers = nlohmann::json::object();
    for (const Stats& s : stats) {
      solvers[s.solver] = {{"success_rate", s.rate()},
                           {"successes", s.successes},
                           {"samples", s.samples},
                           {"mean_us", s.mean()},
                           {"median_us", s.percentile(0.5)},
                           {"p99_us", s.percentile(0.99)},
                           {"max_position_error_m", s.max_position_error},
                           {"max_orientation_error_rad", s.max_orientation_error},
                           {"limit_violations", s.limit_violations}};
      if (reference && s.mean() > 0)
        solvers[s.solver]["speedup_vs_kdl_nr_jl"] = reference->mean() / s.mean();
    }
    std::cout << nlohmann::json{{"robot", robot.name},
                                {"task", task},
                                {"protocol",
                                 {{"samples", o.samples},
                                  {"rng_seed", o.rng_seed},
                                  {"timeout_ms", timeout_s * 1e3},
                                  {"tolerance", o.tol},
                                  {"seed_mode", o.seed_mode}}},
                                {"solvers", solvers},
                                {"published",
                                 {{"trac_ik",
                                   {{"yumi_arm", "99.60% / 0.42 ms"},
                                    {"baxter_arm", "99.62% / 0.43 ms"}}},
                                  {"kdl_nr", "61-77% / 1.4-2.2 ms"}}}}
                     .dump(2)
              << "\n";
    return 0;
  }
  std::printf("ik-bench: robot %s, %s\n", robot.name.c_str(), task.c_str());
  std::printf(
      "protocol: %d random configurations within limits -> FK -> IK from the %s seed, "
      "tol %.0e m / rad, timeout %.1f ms, rng seed %llu\n\n",
      o.samples, o.seed_mode == "mid" ? "joint-limit midpoint" : "random", o.tol, timeout_s * 1e3,
      static_cast<unsigned long long>(o.rng_seed));
  std::printf("  %-10s %9s %11s %11s %11s %14s %8s\n", "solver", "success", "mean [us]", "median",
              "p99", "vs kdl_nr_jl", "limits");
  for (const Stats& s : stats) {
    char ratio[32] = "-";
    if (reference && s.mean() > 0)
      std::snprintf(ratio, sizeof ratio, "%.1fx", reference->mean() / s.mean());
    std::printf("  %-10s %8.2f%% %11.1f %11.1f %11.1f %14s %8d\n", s.solver.c_str(), 100 * s.rate(),
                s.mean(), s.percentile(0.5), s.percentile(0.99), ratio, s.limit_violations);
  }
  std::printf(
      "\npublished (TRAC-IK paper, other hardware): TRAC-IK YuMi arm 99.60%% / 420 us, Baxter arm "
      "99.62%% / 430 us; KDL NR 61-77%% / 1400-2200 us\n");
  return 0;
}

}  // namespace

Runner register_ik(CLI::App& app) {
  auto o = std::make_shared<IkCliOptions>();
  CLI::App* cmd =
      app.add_subcommand("ik", "inverse kinematics of one chain or of both arms (Ceres or Ipopt)");
  add_common(*cmd, *o);
  cmd->add_option("--chain,-c", o->chain,
                  "chain NAME or BASE:TIP (default: the robot's only chain)");
  cmd->add_option("--target,-t", o->target,
                  "tip pose \"x y z qw qx qy qz\" in the chain's base frame [m]");
  cmd->add_option("--left", o->left, "dual arm: left tool pose \"x y z qw qx qy qz\"");
  cmd->add_option("--right", o->right, "dual arm: right tool pose");
  cmd->add_option("--object", o->object, "dual arm: pose of a held object");
  cmd->add_option("--grasp-left", o->grasp_left, "object pose in the left tool frame");
  cmd->add_option("--grasp-right", o->grasp_right, "object pose in the right tool frame");
  cmd->add_option(
      "--seed", o->seed,
      "start configuration (the problem's joints, or the whole robot); default: limit midpoints");
  cmd->add_option("--solver", o->solver, "ceres or ipopt")->capture_default_str();
  cmd->add_option("--timeout-ms", o->timeout_ms,
                  "time budget [ms] (default 5, or 20 for two arms)");
  cmd->add_option("--tol", o->tol, "position [m] and orientation [rad] tolerance")
      ->capture_default_str();
  cmd->add_option("--search", o->search,
                  "speed (first solution) or distance (closest to the seed within the budget)")
      ->capture_default_str();
  cmd->add_flag("--position-only", o->position_only,
                "single chain: match the position, ignore orientation");
  return [o] {
    const Robot robot = load_robot(o->robot);
    const bool dual = !o->left.empty() || !o->right.empty() || !o->object.empty() ||
                      !o->grasp_left.empty() || !o->grasp_right.empty();
    IkProblem problem;
    std::string what;
    if (dual) {
      if (!robot.dual_arm)
        throw Error("robot '" + robot.name + "' is not a dual-arm robot (--left/--right/--object)");
      if (!o->target.empty() || !o->chain.empty())
        throw Error("give either --target (one chain) or the dual-arm options, not both");
      const DualArm& arms = *robot.dual_arm;
      if (!o->object.empty()) {
        if (o->grasp_left.empty() || o->grasp_right.empty())
          throw Error("--object needs --grasp-left and --grasp-right");
        if (!o->left.empty() || !o->right.empty())
          throw Error("give --object or --left/--right, not both");
        problem = IkProblem::held_object(
            arms, robot.model->q_names(), parse_pose(o->object, "--object"),
            parse_pose(o->grasp_left, "--grasp-left"), parse_pose(o->grasp_right, "--grasp-right"));
        what = "held object";
      } else {
        if (o->left.empty() || o->right.empty())
          throw Error("dual-arm IK needs both --left and --right (or --object)");
        problem = IkProblem::dual_poses(arms, robot.model->q_names(), parse_pose(o->left, "--left"),
                                        parse_pose(o->right, "--right"));
        what = "both tool poses";
      }
    } else {
      if (o->target.empty())
        throw Error("give --target \"x y z qw qx qy qz\" (or --left/--right for both arms)");
      const auto [name, chain] = pick_chain(robot, o->chain);
      problem = IkProblem::single(name, chain, parse_pose(o->target, "--target"));
      if (o->position_only) problem.targets[0].kind = IkTargetKind::Position;
      what = "chain " + name;
    }
    if (!(o->tol > 0)) throw Error("--tol must be positive");
    problem.position_tolerance = problem.orientation_tolerance = o->tol;
    IkOptions options;
    options.timeout_s = effective_timeout_s(o->timeout_ms, dual);
    options.search = parse_search(o->search);
    const Eigen::VectorXd seed = seed_from(o->seed, problem, *robot.model);
    auto solver = make_ik_solver(o->solver, problem);
    const IkResult r = solver->solve(seed, options);
    if (r.status == IkStatus::InvalidInput) throw Error(r.message);
    if (o->json) {
      std::cout << result_json(r, solver->problem(), o->solver).dump(2) << "\n";
    } else {
      std::printf("ik: robot %s, %s, solver %s: %s\n", robot.name.c_str(), what.c_str(),
                  o->solver.c_str(), r.success() ? "success" : "FAILED (best effort below)");
      std::printf("  q [rad]:");
      for (int i = 0; i < r.q.size(); ++i) std::printf(" %s", format_number(r.q[i], 6).c_str());
      std::printf("\n  joints: ");
      for (const auto& n : problem.variable_names) std::printf(" %s", n.c_str());
      std::printf("\n  position error    %.3e m\n  orientation error %.3e rad\n", r.errors.position,
                  r.errors.orientation);
      if (problem.relative)
        std::printf("  relative pose     %.3e m, %.3e rad\n", r.errors.relative_position,
                    r.errors.relative_orientation);
      std::printf("  iterations %d, restarts %d, time %.1f us\n", r.iterations, r.restarts,
                  r.time_us);
      if (!r.success() && !r.message.empty()) std::printf("  %s\n", r.message.c_str());
    }
    if (!r.success())
      std::fprintf(stderr,
                   "trajcal: ik: no solution within %.1f ms (closest: position error %.3e m, "
                   "orientation error %.3e rad)\n",
                   options.timeout_s * 1e3, r.errors.position, r.errors.orientation);
    return r.success() ? 0 : 1;
  };
}

Runner register_ik_bench(CLI::App& app) {
  auto o = std::make_shared<BenchOptions>();
  CLI::App* cmd = app.add_subcommand(
      "ik-bench", "TRAC-IK benchmark protocol: our solvers beside KDL in the same run");
  add_common(*cmd, *o);
  cmd->add_option("--chain,-c", o->chain,
                  "chain NAME or BASE:TIP (default: the robot's only chain)");
  cmd->add_option("--samples,-n", o->samples, "random configurations")->capture_default_str();
  cmd->add_option("--rng-seed", o->rng_seed, "random seed")->capture_default_str();
  cmd->add_option("--timeout-ms", o->timeout_ms,
                  "budget per IK [ms] (default 5, or 20 with --dual)");
  cmd->add_option("--tol", o->tol, "position [m] and orientation [rad] tolerance")
      ->capture_default_str();
  cmd->add_option("--seed-mode", o->seed_mode, "mid (joint-limit midpoint) or random")
      ->capture_default_str();
  cmd->add_option("--solvers", o->solvers, "comma-separated: ceres, ipopt, kdl_nr_jl, kdl_lma")
      ->capture_default_str();
  cmd->add_flag("--dual", o->dual,
                "coordinated dual-arm tasks (held object, relative-pose constraint)");
  cmd->add_flag("--quiet,-q", o->quiet, "no progress lines on stderr");
  return [o] { return run_bench(*o); };
}

}  // namespace trajcal::cli
