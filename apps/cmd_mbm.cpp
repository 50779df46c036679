// trajcal mbm: MotionBenchMaker problems as they are shipped (MoveIt scene + request YAML),
// planned by our planner and, in the same run, by the MoveIt-style OMPL + FCL baseline.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <limits>
#include <map>
#include <numeric>
#include <regex>

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "benches/baselines/moveit_fcl_baseline.hpp"
#include "planners/collision.hpp"
#include "planners/motion_planner.hpp"
#include "planners/plan_job.hpp"
#include "problems/error.hpp"
#include "problems/scene.hpp"

namespace fs = std::filesystem;

namespace trajcal::cli {
namespace {

struct MbmOptions {
  std::string robot, srdf, problems, set;
  int limit = 0;
  double time_limit = 1.0;
  std::string planner = PlannerParams{}.planner;
  double range = PlannerParams{}.range;
  double resolution = PlannerParams{}.resolution;
  double restart_after = PlannerParams{}.restart_after;
  bool exact_neighbors = PlannerParams{}.exact_neighbors;
  bool decompose = PlannerParams{}.decompose;
  double decompose_time_fraction = PlannerParams{}.decompose_time_fraction;
  int shortcut_iterations = PlannerParams{}.shortcut_iterations;
  double verify_clearance = PlannerParams{}.verify_clearance;
  bool baseline = true;
  bool smooth = false;
  double baseline_range = 0.0;
  unsigned long seed = 1;
  bool json = false;
};

struct ProblemFiles {
  std::string set, scene, request;
  int index;
};

// A temporary directory removed on scope exit (for unpacked archives).
struct TempTree {
  fs::path path;
  ~TempTree() {
    std::error_code ec;
    if (!path.empty()) fs::remove_all(path, ec);
  }
};

// tar -xf ARCHIVE -C DIR, without a shell (paths are passed as arguments, never parsed).
std::string unpack(const std::string& archive, TempTree& tmp) {
  const std::string base = (fs::temp_directory_path() / "trajcal-mbm-XXXXXX").string();
  std::vector<char> pattern(base.begin(), base.end());
  pattern.push_back('\0');
  if (!mkdtemp(pattern.data()))
    throw Error("cannot create a temporary directory to unpack " + archive);
  tmp.path = pattern.data();
  const std::string dir = tmp.path.string();
  const pid_t pid = fork();
  if (pid < 0) throw Error(archive + ": cannot start tar");
  if (pid == 0) {
    const int devnull = open("/dev/null", O_WRONLY);
    if (devnull >= 0) dup2(devnull, STDERR_FILENO);  // our one-line error replaces tar's
    const char* argv[] = {"tar", "-xf", archive.c_str(), "-C", dir.c_str(), nullptr};
    execvp("tar", const_cast<char* const*>(argv));
    _exit(127);
  }
  int status = 0;
  if (waitpid(pid, &status, 0) < 0 || !WIFEXITED(status) || WEXITSTATUS(status) != 0)
    throw Error(archive + ": cannot unpack (tar failed" +
                (WIFEXITED(status) && WEXITSTATUS(status) == 127 ? std::string(": tar not found")
                                                                 : std::string()) +
                ")");
  return dir;
}

std::vector<ProblemFiles> find_problems(const std::string& root, const std::string& set_filter) {
  std::map<std::string, std::vector<ProblemFiles>> sets;
  const std::regex scene_re("scene(\\d+)\\.yaml");
  for (const auto& entry : fs::recursive_directory_iterator(root)) {
    if (!entry.is_regular_file()) continue;
    std::smatch m;
    const std::string name = entry.path().filename().string();
    if (!std::regex_match(name, m, scene_re)) continue;
    const fs::path request = entry.path().parent_path() / ("request" + m[1].str() + ".yaml");
    if (!fs::exists(request))
      throw Error(entry.path().string() + ": no matching " + request.filename().string());
    const std::string set = entry.path().parent_path().filename().string();
    if (!set_filter.empty() && set.find(set_filter) == std::string::npos) continue;
    sets[set].push_back({set, entry.path().string(), request.string(), std::stoi(m[1].str())});
  }
  if (sets.empty())
    throw Error(root + ": no MotionBenchMaker problems (sceneNNNN.yaml + requestNNNN.yaml)" +
                (set_filter.empty() ? std::string() : " in a set matching '" + set_filter + "'"));
  std::vector<ProblemFiles> out;
  for (auto& [name, list] : sets) {
    std::sort(list.begin(), list.end(),
              [](const auto& a, const auto& b) { return a.index < b.index; });
    out.insert(out.end(), list.begin(), list.end());
  }
  return out;
}

struct Stats {
  int solved = 0, total = 0;
  std::vector<double> times_ms;  // solved only
  double length_sum = 0.0;
  long long states = 0;
  nlohmann::json to_json() const {
    std::vector<double> t = times_ms;
    std::sort(t.begin(), t.end());
    const auto q = [&](double p) {
      return t.empty() ? 0.0
                       : t[std::min(t.size() - 1, static_cast<size_t>(p * (t.size() - 1) + 0.5))];
    };
    const double mean = t.empty() ? 0.0 : std::accumulate(t.begin(), t.end(), 0.0) / t.size();
    return {{"solved", solved},
            {"total", total},
            {"success_rate", total ? static_cast<double>(solved) / total : 0.0},
            {"median_ms", q(0.5)},
            {"p95_ms", q(0.95)},
            {"mean_ms", mean},
            {"mean_path_length", solved ? length_sum / solved : 0.0},
            {"states_checked_per_problem", total ? static_cast<double>(states) / total : 0.0}};
  }
};

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

Eigen::VectorXd full_configuration(const Model& model, const MotionPlanRequest& request) {
  Eigen::VectorXd q = model.neutral_configuration();
  for (const auto& [name, value] : request.start) {
    const int j = model.find_joint(name);
    if (j < 0) continue;  // e.g. virtual joints
    const Joint& joint = model.joints()[j];
    if (joint.is_independent()) q[joint.q_index] = value;
  }
  return q;
}

int run_mbm(const MbmOptions& o) {
  Robot robot = load_robot(o.robot);
  std::optional<Srdf> srdf;
  if (!o.srdf.empty())
    srdf = load_srdf_file(o.srdf);
  else if (robot.srdf)
    srdf = robot.srdf;
  if (!srdf) {
    warn("no SRDF: generating the disabled collision pairs from random samples");
    srdf = generate_disabled_collisions(robot.model);
  }
  TempTree tmp;
  std::string root = o.problems;
  if (!fs::exists(root)) throw Error(root + ": no such file or folder");
  if (fs::is_regular_file(root)) root = unpack(root, tmp);
  std::vector<ProblemFiles> problems = find_problems(root, o.set);
  if (o.limit > 0) {
    // Evenly spaced within each set, so a small run still covers every set.
    std::map<std::string, std::vector<ProblemFiles>> by_set;
    for (const auto& p : problems) by_set[p.set].push_back(p);
    problems.clear();
    for (auto& [name, list] : by_set) {
      const int n = std::min<int>(o.limit, static_cast<int>(list.size()));
      for (int i = 0; i < n; ++i)
        problems.push_back(list[static_cast<size_t>(i) * list.size() / n]);
    }
  }

  PlannerParams params;
  params.planner = o.planner;
  params.time_limit = o.time_limit;
  params.range = o.range;
  params.resolution = o.resolution;
  params.restart_after = o.restart_after;
  params.exact_neighbors = o.exact_neighbors;
  params.decompose = o.decompose;
  params.decompose_time_fraction = o.decompose_time_fraction;
  params.shortcut_iterations = o.shortcut_iterations;
  params.verify_clearance = o.verify_clearance;
  BaselineParams bparams;
  bparams.time_limit = o.time_limit;
  bparams.range = o.baseline_range;

  Stats ours, base;
  int invalid = 0;
  std::vector<double> speedups, speedups_both;
  int baseline_paths = 0, baseline_paths_colliding = 0;
  int solved_by_chains = 0;   // PlannerParams::decompose
  int lowered_clearance = 0;  // start or goal closer than --verify-clearance (PlanResult)
  // --smooth: every solved path through plan jobs' smoothing (planners/plan_job.hpp)
  int smoothed = 0, smoothing_failed = 0, densified = 0, stopping = 0;
  std::vector<double> smoothing_ms;
  double max_velocity_ratio = 0.0, max_acceleration_ratio = 0.0;
  double smoothed_min_clearance = std::numeric_limits<double>::infinity();
  std::string first_smoothing_failure;
  const SmoothingParams smoothing;
  nlohmann::json per_problem = nlohmann::json::array();
  const auto t_start = std::chrono::steady_clock::now();
  auto last_report = t_start;
  for (size_t k = 0; k < problems.size(); ++k) {
    const ProblemFiles& pf = problems[k];
    const Scene scene = load_moveit_scene_file(pf.scene);
    const MotionPlanRequest request = load_motion_plan_request_file(pf.request);
    std::vector<std::string> joints;
    Eigen::VectorXd goal(static_cast<int>(request.goal.size()));
    for (size_t i = 0; i < request.goal.size(); ++i) {
      joints.push_back(request.goal[i].first);
      goal[static_cast<int>(i)] = request.goal[i].second;
    }
    const Eigen::VectorXd base_q = full_configuration(*robot.model, request);
    auto cm = std::make_shared<CollisionModel>(robot.model, &*srdf, scene);
    MotionPlanner planner(cm, make_group(*robot.model, request.group_name, joints), base_q);
    const Eigen::VectorXd start = planner.group().extract(base_q);
    params.seed = o.seed + k;
    const PlanResult r = planner.plan(start, {goal}, params);
    nlohmann::json row = {{"set", pf.set}, {"index", pf.index}, {"status", to_string(r.status)}};
    if (r.status == PlanStatus::InvalidGoal || r.status == PlanStatus::InvalidStart) {
      ++invalid;
      row["message"] = r.message;
      per_problem.push_back(row);
      continue;
    }
    ++ours.total;
    const double our_ms =
        1e3 * (r.planning_time_s + r.simplification_time_s + r.verification_time_s);
    ours.states += r.collisions.states;
    if (r.status == PlanStatus::Solved) {
      ++ours.solved;
      if (r.strategy != "whole group") ++solved_by_chains;
      ours.times_ms.push_back(our_ms);
      ours.length_sum += r.path_length;
    }
    row["ours_ms"] = our_ms;
    if (r.verify_clearance < o.verify_clearance) {
      row["verify_clearance_m"] = r.verify_clearance;
      ++lowered_clearance;
    }
    if (r.status != PlanStatus::Solved) {
      row["message"] = r.message;
      Eigen::VectorXd goal_q = base_q;
      planner.group().insert(goal, goal_q);
      row["start_clearance_m"] = planner.checker().clearance(base_q);
      row["goal_clearance_m"] = planner.checker().clearance(goal_q);
    }
    row["ours_search_ms"] = 1e3 * r.planning_time_s;
    row["ours_simplify_ms"] = 1e3 * r.simplification_time_s;
    row["ours_verify_ms"] = 1e3 * r.verification_time_s;
    row["ours_states"] = r.collisions.states;
    row["ours_states_colliding"] = r.collisions.colliding;
    row["raw_waypoints"] = r.raw_waypoints;
    row["waypoints"] = r.path.size();
    row["replans"] = r.replans;
    row["repairs"] = r.repairs;
    row["strategy"] = r.strategy;
    if (r.status == PlanStatus::Solved) row["path_length"] = r.path_length;
    if (o.smooth && r.status == PlanStatus::Solved) {
      const SmoothingReport s = smooth_path(smoothing, planner, r.path, r.verify_clearance);
      row["smoothing_ok"] = s.ok;
      row["smoothing_ms"] = 1e3 * s.time_s;
      if (s.ok) {
        ++smoothed;
        densified += s.densify_rounds > 0;
        stopping += s.stops_at_waypoints;
        row["stops_at_waypoints"] = s.stops_at_waypoints;
        smoothing_ms.push_back(1e3 * s.time_s);
        max_velocity_ratio = std::max(max_velocity_ratio, s.max_velocity_ratio);
        max_acceleration_ratio = std::max(max_acceleration_ratio, s.max_acceleration_ratio);
        smoothed_min_clearance = std::min(smoothed_min_clearance, s.min_clearance);
        row["duration_s"] = s.duration_s;
      } else {
        ++smoothing_failed;
        row["smoothing_problem"] = s.problem;
        if (first_smoothing_failure.empty())
          first_smoothing_failure = pf.set + " #" + std::to_string(pf.index) + ": " + s.problem;
      }
    }
    if (o.baseline) {
      const BaselineResult b = plan_moveit_style(cm, planner.group(), base_q, start, goal, bparams);
      ++base.total;
      base.states += b.states_checked;
      const double base_ms = 1e3 * (b.planning_time_s + b.simplification_time_s);
      if (b.solved) {
        ++base.solved;
        base.times_ms.push_back(base_ms);
        base.length_sum += b.path_length;
        ++baseline_paths;
        bool clean = true;
        for (size_t i = 1; i < b.path.size() && clean; ++i)
          clean = planner.verify_segment(b.path[i - 1], b.path[i], o.verify_clearance);
        if (!clean) ++baseline_paths_colliding;
      }
      row["baseline_ms"] = base_ms;
      row["baseline_solved"] = b.solved;
      const double limit_ms = 1e3 * o.time_limit;
      const double t_ours = r.status == PlanStatus::Solved ? our_ms : std::max(our_ms, limit_ms);
      const double t_base = b.solved ? base_ms : std::max(base_ms, limit_ms);
      speedups.push_back(t_base / t_ours);
      if (b.solved && r.status == PlanStatus::Solved) speedups_both.push_back(base_ms / our_ms);
    }
    per_problem.push_back(row);
    const auto now = std::chrono::steady_clock::now();
    if (std::chrono::duration<double>(now - last_report).count() > 2.0 ||
        k + 1 == problems.size()) {
      last_report = now;
      std::cerr << "mbm: " << (k + 1) << "/" << problems.size() << " problems, ours solved "
                << ours.solved << "/" << ours.total;
      if (o.baseline) std::cerr << ", baseline " << base.solved << "/" << base.total;
      std::cerr << ", " << format_number(std::chrono::duration<double>(now - t_start).count(), 3)
                << " s\n";
    }
  }

  nlohmann::json out;
  out["problems"] = problems.size();
  out["invalid"] = invalid;
  out["time_limit_s"] = o.time_limit;
  out["planner"] = o.planner;
  out["decompose"] = o.decompose;
  out["ours"] = ours.to_json();
  out["ours"]["solved_arm_by_arm"] = solved_by_chains;
  out["ours"]["verified_with_lower_clearance"] = lowered_clearance;
  if (o.smooth)
    out["ours"]["smoothing"] = {
        {"smoothed", smoothed},
        {"failed", smoothing_failed},
        {"densified", densified},
        {"stops_at_waypoints", stopping},
        {"median_ms", median(smoothing_ms)},
        {"max_velocity_ratio", max_velocity_ratio},
        {"velocity_scale", smoothing.velocity_scale},
        {"max_acceleration_ratio", max_acceleration_ratio},
        {"min_clearance_m", smoothed > 0 ? smoothed_min_clearance : 0.0},
        {"first_failure", first_smoothing_failure},
        {"description",
         "every solved path smoothed as plan jobs do: NURBS fit, feed-rate plan at " +
             format_number(smoothing.velocity_scale, 3) + " x the URDF velocity limits, " +
             format_number(smoothing.acceleration, 3) + " rad/s^2, " +
             format_number(smoothing.jerk, 3) +
             " rad/s^3, every 1 ms sample within the joint bounds and the sample polyline "
             "verified collision-free; ratios from the samples by finite differences"}};
  out["ours"]["verification"] =
      "every returned path verified by conservative advancement: the continuous motion keeps "
      "a clearance > " +
      format_number(o.verify_clearance * 1e3, 3) +
      " mm (half the start's or goal's own clearance where that is smaller: " +
      std::to_string(lowered_clearance) + " problems)";
  if (o.baseline) {
    out["baseline"] = base.to_json();
    out["baseline"]["description"] =
        "OMPL RRTConnect (range " +
        (o.baseline_range > 0 ? format_number(o.baseline_range, 3) : std::string("default")) +
        ", default 1% motion resolution) with MoveIt-style FCL checking";
    out["baseline"]["paths_colliding_under_conservative_check"] = baseline_paths_colliding;
    out["baseline"]["paths_checked"] = baseline_paths;
    out["speedup_median"] = median(speedups);
    out["speedup_median_both_solved"] = median(speedups_both);
  }
  if (o.json) {
    out["per_problem"] = per_problem;
    std::cout << out.dump(2) << "\n";
    return 0;
  }
  std::printf(
      "mbm: %zu problems (%d invalid: start or goal in collision, not counted), time limit %g s\n",
      problems.size(), invalid, o.time_limit);
  std::printf("\n  %-34s %9s %9s %11s %9s %9s %12s\n", "planner", "solved", "success", "median[ms]",
              "mean", "p95", "states/prob");
  const auto line = [](const std::string& name, const nlohmann::json& s) {
    std::printf("  %-34s %4d/%-4d %8.2f%% %11.2f %9.2f %9.2f %12.0f\n", name.c_str(),
                s["solved"].get<int>(), s["total"].get<int>(),
                100.0 * s["success_rate"].get<double>(), s["median_ms"].get<double>(),
                s["mean_ms"].get<double>(), s["p95_ms"].get<double>(),
                s["states_checked_per_problem"].get<double>());
  };
  line("ours (" + o.planner + ", range " + format_number(o.range, 3) +
           (o.decompose ? ", arm by arm" : ", whole group") + ")",
       out["ours"]);
  if (o.baseline) {
    line("baseline (MoveIt-style OMPL+FCL)", out["baseline"]);
    std::printf("\n  speedup, median over problems (unsolved at the time limit): %.1fx\n",
                out["speedup_median"].get<double>());
    std::printf("  speedup, median over problems both solved:                  %.1fx\n",
                out["speedup_median_both_solved"].get<double>());
    std::printf("  baseline paths failing our continuous verification: %d of %d\n",
                baseline_paths_colliding, baseline_paths);
  }
  if (o.decompose)
    std::printf(
        "  ours: %d of %d solved arm by arm (the rest as one group; --no-decompose: "
        "whole group only)\n",
        solved_by_chains, ours.solved);
  std::printf("  ours: %s\n", out["ours"]["verification"].get<std::string>().c_str());
  if (o.smooth) {
    std::printf(
        "  smoothed (NURBS + feed rate, samples verified): %d of %d, median %.1f ms; "
        "max |v| / URDF limit %.3f (scale %.2f), max |a| / limit %.3f, min clearance "
        "%.3f mm, %d densified, %d stopping at the waypoints\n",
        smoothed, smoothed + smoothing_failed, median(smoothing_ms), max_velocity_ratio,
        smoothing.velocity_scale, max_acceleration_ratio,
        smoothed > 0 ? 1e3 * smoothed_min_clearance : 0.0, densified, stopping);
    if (smoothing_failed > 0)
      std::printf("  first smoothing failure: %s\n", first_smoothing_failure.c_str());
  }
  return 0;
}

}  // namespace

Runner register_mbm(CLI::App& app) {
  auto o = std::make_shared<MbmOptions>();
  CLI::App* cmd = app.add_subcommand(
      "mbm", "MotionBenchMaker problems: our planner beside a MoveIt-style OMPL+FCL baseline");
  cmd->add_option("--robot", o->robot, "robot URDF (e.g. baxter_spherized.urdf) or robot name")
      ->required();
  cmd->add_option("--srdf", o->srdf, "SRDF with the disabled collision pairs");
  cmd->add_option("problems", o->problems, "problems .tar.bz2 or an unpacked folder")->required();
  cmd->add_option("--set", o->set, "only sets whose folder name contains this (e.g. easy)");
  cmd->add_option("--limit", o->limit, "at most N problems per set, evenly spaced (0: all)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_option("--time-limit", o->time_limit, "per problem and planner [s]")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--planner", o->planner, "our OMPL planner")->capture_default_str();
  cmd->add_option("--range", o->range, "our planner's range [rad] (0: OMPL default)")
      ->capture_default_str();
  cmd->add_option("--resolution", o->resolution, "our motion-check resolution [rad]")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--restart-after", o->restart_after,
                  "restart our search with a fresh tree after this many s, doubling (0: never)")
      ->capture_default_str();
  cmd->add_flag("--exact-neighbors", o->exact_neighbors,
                "RRTConnect: exact nearest neighbours (default: square-root approximate)");
  cmd->add_flag("!--no-decompose", o->decompose,
                "search the whole group only (default: arm by arm first, the whole group when "
                "that fails; PlannerParams::decompose)");
  cmd->add_option("--decompose-time-fraction", o->decompose_time_fraction,
                  "share of the time limit for planning arm by arm")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  cmd->add_option("--shortcut-iterations", o->shortcut_iterations,
                  "random shortcut attempts after the vertex reduction")
      ->capture_default_str();
  cmd->add_option("--verify-clearance", o->verify_clearance,
                  "clearance the conservative path verification requires [m]")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_flag("!--no-baseline", o->baseline, "skip the baseline");
  cmd->add_flag("--smooth", o->smooth,
                "also smooth every solved path as plan jobs do and report limits and clearance");
  cmd->add_option("--baseline-range", o->baseline_range,
                  "baseline RRTConnect range [rad] (0: OMPL default, as MoveIt)")
      ->capture_default_str();
  cmd->add_option("--rng-seed", o->seed, "seed of problem 0 (problem k uses seed + k)")
      ->capture_default_str();
  cmd->add_flag("--json", o->json, "print one JSON object (with per-problem rows)");
  return [o] { return run_mbm(*o); };
}

}  // namespace trajcal::cli
