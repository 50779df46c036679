// trajcal traj: waypoints -> the seed paper's NURBS fit -> look-ahead feed-rate plan -> samples
// at exactly 1/rate, written as CSV (t, axes, their velocities, accelerations, jerks).
#include <yaml-cpp/yaml.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <optional>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "planners/cartesian_path.hpp"
#include "planners/feedrate.hpp"
#include "planners/nurbs.hpp"
#include "problems/configuration.hpp"
#include "problems/error.hpp"
#include "problems/waypoints_csv.hpp"

namespace trajcal::cli {
namespace {

struct TrajOptions : CommonOptions {
  std::string waypoints, space = "joint", limits, out, chain, seed;
  double vmax = 0, amax = 0, jmax = 0, feed = 0, chord_tol = 1e-5, rate = 1000;
  // Offline: a generous wall-clock budget per sample, so a busy machine does not fail samples
  // a warm-started IK solves in microseconds.
  double ik_timeout = 0.1;
  bool use_robot = false;
};

// A limit given as one number (every axis) or a list (one per axis).
Eigen::VectorXd axis_limit(const YAML::Node& node, int dim, const std::string& what,
                           const std::string& file) {
  Eigen::VectorXd v(dim);
  const auto where = [&] {
    return file + ":" + std::to_string(node.Mark().line + 1) + ": " + what;
  };
  try {
    if (node.IsScalar()) {
      v.setConstant(node.as<double>());
    } else if (node.IsSequence() && static_cast<int>(node.size()) == dim) {
      for (int i = 0; i < dim; ++i) v[i] = node[i].as<double>();
    } else {
      throw Error(where() + " must be a number or a list of " + std::to_string(dim) + " numbers");
    }
  } catch (const YAML::Exception&) {
    throw Error(where() + " must be a number or a list of " + std::to_string(dim) + " numbers");
  }
  for (int i = 0; i < dim; ++i)
    if (!(v[i] > 0) || !std::isfinite(v[i])) throw Error(where() + " must be positive and finite");
  return v;
}

void load_limits(const std::string& path, int dim, FeedrateParams& p) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    throw Error(path + ": cannot open limits file");
  } catch (const YAML::Exception& e) {
    throw Error(path + ":" + std::to_string(e.mark.line + 1) + ": invalid YAML: " + e.msg);
  }
  if (!root.IsMap())
    throw Error(path + ": a limits file is a mapping (velocity, acceleration, jerk, ...)");
  for (const auto& kv : root) {
    const std::string key = kv.first.as<std::string>();
    if (key == "velocity")
      p.axis_velocity = axis_limit(kv.second, dim, key, path);
    else if (key == "acceleration")
      p.axis_acceleration = axis_limit(kv.second, dim, key, path);
    else if (key == "jerk")
      p.axis_jerk = axis_limit(kv.second, dim, key, path);
    else if (key == "feed")
      p.max_feed = axis_limit(kv.second, 1, key, path)[0];
    else if (key == "path_acceleration")
      p.max_path_acceleration = axis_limit(kv.second, 1, key, path)[0];
    else if (key == "path_jerk")
      p.max_path_jerk = axis_limit(kv.second, 1, key, path)[0];
    else
      throw Error(path + ":" + std::to_string(kv.first.Mark().line + 1) + ": unknown key '" + key +
                  "' (expected velocity, acceleration, jerk, feed, path_acceleration, path_jerk)");
  }
}

void write_csv(const std::string& path, const std::vector<std::string>& names,
               const TrajectoryResult& r, const std::vector<std::string>& joint_names = {},
               const std::vector<Eigen::VectorXd>* joints = nullptr) {
  const std::string tmp = path + ".part";
  {
    std::ofstream out(tmp);
    if (!out) throw Error(path + ": cannot write output file");
    out << "t";
    for (const char* prefix : {"", "d_", "dd_", "ddd_"})
      for (const auto& n : names) out << "," << prefix << n;
    for (const auto& n : joint_names) out << "," << n;
    out << "\n";
    char buffer[32];
    for (size_t k = 0; k < r.samples.size(); ++k) {
      const TrajectorySample& s = r.samples[k];
      std::snprintf(buffer, sizeof buffer, "%.6f", s.t);
      out << buffer;
      for (const Eigen::VectorXd* v : {&s.position, &s.velocity, &s.acceleration, &s.jerk})
        for (Eigen::Index i = 0; i < v->size(); ++i) {
          std::snprintf(buffer, sizeof buffer, "%.12g", (*v)[i]);
          out << "," << buffer;
        }
      if (joints)
        for (Eigen::Index i = 0; i < (*joints)[k].size(); ++i) {
          std::snprintf(buffer, sizeof buffer, "%.12g", (*joints)[k][i]);
          out << "," << buffer;
        }
      out << "\n";
    }
    if (!out) throw Error(path + ": write failed");
  }
  std::filesystem::rename(tmp, path);  // never leave a half-written file under the real name
}

nlohmann::json axis_json(const std::vector<std::string>& names, const TrajectoryResult& r,
                         const FeedrateParams& p) {
  nlohmann::json axes = nlohmann::json::array();
  for (size_t i = 0; i < names.size(); ++i) {
    const auto lim = [&](const Eigen::VectorXd& v) {
      return v.size() ? number_or_null(v[i]) : nlohmann::json(nullptr);
    };
    axes.push_back({{"name", names[i]},
                    {"max_velocity", r.max_velocity[i]},
                    {"velocity_limit", lim(p.axis_velocity)},
                    {"max_acceleration", r.max_acceleration[i]},
                    {"acceleration_limit", lim(p.axis_acceleration)},
                    {"max_jerk", r.max_jerk[i]},
                    {"jerk_limit", lim(p.axis_jerk)}});
  }
  return axes;
}

}  // namespace

Runner register_traj(CLI::App& app) {
  auto o = std::make_shared<TrajOptions>();
  CLI::App* cmd = app.add_subcommand(
      "traj", "waypoints -> NURBS fit -> feed-rate plan -> samples at 1/rate (CSV + summary)");
  cmd->add_option("--robot,-r", o->robot,
                  "robot whose joints the waypoints are (joint space: checks the count, "
                  "default velocity limits)");
  cmd->add_flag("--json", o->json, "print exactly one JSON object (the summary) on stdout");
  cmd->add_option("--waypoints,-w", o->waypoints,
                  "CSV: header row of axis names, one waypoint per row")
      ->required();
  cmd->add_option("--space", o->space, "joint or cartesian (axes in rad or m)")
      ->capture_default_str();
  cmd->add_option("--limits", o->limits,
                  "YAML: velocity, acceleration, jerk (a number or one per axis), "
                  "optional feed, path_acceleration, path_jerk");
  cmd->add_option("--vmax", o->vmax, "velocity limit of every axis [unit/s]");
  cmd->add_option("--amax", o->amax, "acceleration limit of every axis [unit/s^2]");
  cmd->add_option("--jmax", o->jmax, "jerk limit of every axis [unit/s^3]");
  cmd->add_option("--feed", o->feed, "path feed limit [unit/s] (default: from the axis limits)");
  cmd->add_option("--chord-tol", o->chord_tol, "chord error tolerance [unit]")
      ->capture_default_str();
  cmd->add_option("--rate", o->rate, "sampling rate [Hz]")->capture_default_str();
  cmd->add_option("--out,-o", o->out, "output CSV")->required();
  cmd->add_option("--chain,-c", o->chain,
                  "cartesian with --robot: chain whose tip follows the path (IK per sample)");
  cmd->add_option(
      "--seed", o->seed,
      "cartesian with --robot: start configuration of the chain (default: limit midpoints); "
      "its tip orientation is held along the path");
  cmd->add_option("--ik-timeout", o->ik_timeout,
                  "cartesian with --robot: IK time budget per sample [s]")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  return [o, cmd] {
    o->use_robot = cmd->count("--robot") > 0;
    if (o->space != "joint" && o->space != "cartesian")
      throw Error("--space must be joint or cartesian");
    if (!(o->rate > 0) || !std::isfinite(o->rate)) throw Error("--rate must be positive");
    if (!(o->chord_tol > 0)) throw Error("--chord-tol must be positive");
    const WaypointTable table = load_waypoints_csv(o->waypoints);
    const int dim = static_cast<int>(table.axis_names.size());
    if (o->space == "cartesian" && dim != 3)
      throw Error(o->waypoints + ": cartesian waypoints need 3 axes (x, y, z), found " +
                  std::to_string(dim));

    FeedrateParams p;
    p.sample_period = 1.0 / o->rate;
    p.chord_tolerance = o->chord_tol;
    p.max_feed = p.max_path_acceleration = p.max_path_jerk = 0.0;  // 0: derived below
    if (o->use_robot && o->space == "joint") {
      const Robot robot = load_robot(o->robot);
      if (dim != robot.model->nq()) {
        std::string names;
        for (const auto& n : robot.model->q_names()) names += " " + n;
        throw Error(o->waypoints + ": " + std::to_string(dim) + " axes, but robot '" + robot.name +
                    "' has " + std::to_string(robot.model->nq()) + " joints (" + names.substr(1) +
                    ")");
      }
      const Eigen::VectorXd& lo = robot.model->lower_limits();
      const Eigen::VectorXd& hi = robot.model->upper_limits();
      for (int k = 0; k < table.points.cols(); ++k)
        for (int i = 0; i < dim; ++i)
          if (table.points(i, k) < lo[i] || table.points(i, k) > hi[i])
            throw Error(o->waypoints + ":" + std::to_string(table.lines[k]) + ": joint '" +
                        robot.model->q_names()[i] + "' is outside its limits");
      if (robot.model->velocity_limits().allFinite())
        p.axis_velocity = robot.model->velocity_limits();
    }
    if (!o->limits.empty()) load_limits(o->limits, dim, p);
    if (o->vmax > 0) p.axis_velocity = Eigen::VectorXd::Constant(dim, o->vmax);
    if (o->amax > 0) p.axis_acceleration = Eigen::VectorXd::Constant(dim, o->amax);
    if (o->jmax > 0) p.axis_jerk = Eigen::VectorXd::Constant(dim, o->jmax);
    if (o->feed > 0) p.max_feed = o->feed;
    // Unset path bounds: the norm of the axis limits, which the axis limits themselves always
    // keep the path below (so these never bind, but stay finite and meaningful).
    if (p.axis_velocity.size() && !(p.max_feed > 0)) p.max_feed = p.axis_velocity.norm();
    if (p.axis_acceleration.size() && !(p.max_path_acceleration > 0))
      p.max_path_acceleration = p.axis_acceleration.norm();
    if (p.axis_jerk.size() && !(p.max_path_jerk > 0)) p.max_path_jerk = p.axis_jerk.norm();
    for (double v : {o->vmax, o->amax, o->jmax, o->feed})
      if (v < 0 || !std::isfinite(v)) throw Error("--vmax/--amax/--jmax/--feed must be positive");
    if (p.axis_velocity.size() == 0 || p.axis_acceleration.size() == 0 || p.axis_jerk.size() == 0)
      throw Error(
          "give velocity, acceleration and jerk limits (--vmax/--amax/--jmax or --limits "
          "FILE.yaml)");

    const NurbsFitResult fit = fit_nurbs(table.points);
    const TrajectoryResult r = plan_trajectory(fit.curve, p);
    if (r.status != TrajectoryStatus::Success) {
      std::cerr << "trajcal: traj: infeasible: " << r.message << "\n";
      return 1;
    }
    // Cartesian path on a robot: IK for every sample, warm-started from the previous one.
    std::optional<CartesianIkResult> ik;
    std::vector<std::string> joint_names;
    if (o->use_robot && o->space == "cartesian") {
      const Robot robot = load_robot(o->robot);
      Chain chain;
      if (!o->chain.empty())
        chain = robot.resolve_chain(o->chain);
      else if (robot.chains.size() == 1)
        chain = robot.chains[0].chain;
      else
        throw Error("--space cartesian with robot '" + robot.name +
                    "': pick the chain with --chain");
      Eigen::VectorXd seed(chain.dof());
      for (int i = 0; i < chain.dof(); ++i)
        seed[i] = std::isfinite(chain.lower_limits()[i]) && std::isfinite(chain.upper_limits()[i])
                      ? 0.5 * (chain.lower_limits()[i] + chain.upper_limits()[i])
                      : 0.0;
      if (!o->seed.empty()) {
        seed = parse_vector(o->seed, "--seed");
        check_configuration(seed, chain.joint_names(), chain.lower_limits(), chain.upper_limits(),
                            "--seed");
      }
      CartesianIkParams ik_params;
      ik_params.timeout_s = o->ik_timeout;
      ik = solve_cartesian_path(chain, seed, r, ik_params);
      for (const auto& n : chain.joint_names()) joint_names.push_back("q_" + n);
    }
    write_csv(o->out, table.axis_names, r, joint_names, ik ? &ik->q : nullptr);
    if (o->json) {
      nlohmann::json summary{{"waypoints", o->waypoints},
                             {"space", o->space},
                             {"out", o->out},
                             {"samples", r.samples.size()},
                             {"sample_period_s", p.sample_period},
                             {"duration_s", r.duration},
                             {"path_length", r.path_length},
                             {"max_waypoint_error", fit.max_waypoint_error},
                             {"max_chord_error", r.max_chord_error},
                             {"chord_tolerance", p.chord_tolerance},
                             {"max_feed_fluctuation", r.max_feed_fluctuation},
                             {"corners", r.corners},
                             {"planning_time_us", r.planning_time_us},
                             {"axes", axis_json(table.axis_names, r, p)}};
      if (ik)
        summary["ik"] = {{"success", ik->success},
                         {"message", ik->message},
                         {"max_overlap_error_m", ik->max_position_error},
                         {"max_orientation_error_rad", ik->max_orientation_error},
                         {"failed_samples", ik->failed_samples},
                         {"within_limits", ik->within_limits},
                         {"velocity_feasible", ik->velocity_feasible},
                         {"max_joint_velocity", to_json(ik->max_joint_velocity)},
                         {"time_us", ik->time_us}};
      std::cout << summary.dump(2) << "\n";
      return ik && !ik->success ? 1 : 0;
    }
    std::printf(
        "traj: %zu waypoints, %d axes (%s) -> %zu samples at %.0f Hz, duration %.3f s, path length "
        "%.6g\n",
        static_cast<size_t>(table.points.cols()), dim, o->space.c_str(), r.samples.size(), o->rate,
        r.duration, r.path_length);
    std::printf(
        "  max chord error %.3e (tol %.1e), max feed fluctuation %.2e, corners %d, planned in %.1f "
        "ms\n",
        r.max_chord_error, p.chord_tolerance, r.max_feed_fluctuation, r.corners,
        r.planning_time_us / 1e3);
    std::printf("  %-16s %12s %12s %12s %12s %12s %12s\n", "axis", "max |v|", "v limit", "max |a|",
                "a limit", "max |j|", "j limit");
    for (int i = 0; i < dim; ++i)
      std::printf("  %-16s %12.6g %12.6g %12.6g %12.6g %12.6g %12.6g\n",
                  table.axis_names[i].c_str(), r.max_velocity[i], p.axis_velocity[i],
                  r.max_acceleration[i], p.axis_acceleration[i], r.max_jerk[i], p.axis_jerk[i]);
    if (ik)
      std::printf(
          "  IK along the path: %s; overlap error %.2e m, orientation %.2e rad, failed samples %d, "
          "within limits %s, joint velocities %s, %.1f ms\n",
          ik->success ? "feasible" : ik->message.c_str(), ik->max_position_error,
          ik->max_orientation_error, ik->failed_samples, ik->within_limits ? "yes" : "no",
          ik->velocity_feasible ? "ok" : "EXCEEDED", ik->time_us / 1e3);
    std::printf("  written: %s\n", o->out.c_str());
    return ik && !ik->success ? 1 : 0;
  };
}

}  // namespace trajcal::cli
