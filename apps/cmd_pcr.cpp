// trajcal pcr: the planar parallel continuum robot — CC / rod-model kinematics and closed-loop
// tracking in the simulator (thesis references, repetition task).
#include <sys/stat.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <sstream>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "planners/pcr_reference.hpp"
#include "planners/pcr_sim.hpp"
#include "problems/configuration.hpp"
#include "problems/error.hpp"
#include "problems/pcr_model.hpp"
#include "problems/waypoints_csv.hpp"
#include "solvers/pcr_cc_ik.hpp"
#include "solvers/pcr_rod.hpp"

namespace trajcal::cli {
namespace {

struct PcrOptions {
  std::string robot = "pcr";
  bool json = false;
  // ik
  double x = NAN, y = NAN;
  std::string bend;
  // fk
  std::string q;
  std::string model = "cc";
  std::string load;
  // track
  std::string traj = "all";
  std::string controllers = "cc,pid,model";
  std::string log_dir;
  double friction = 0.05;
  double deadband = 0.0;
  double noise = 0.0005;
  double tracker_rate = 40.0;
  double period = 0.2;
  int repetitions = 10;
  std::uint64_t seed = 1;
  std::string rod_integrator = "rk4";
};

PcrArmVector arm_vector(const std::string& text, const char* option, int arms) {
  const Eigen::VectorXd v = parse_vector(text, option);
  if (v.size() != arms)
    throw Error(std::string(option) + ": expected " + std::to_string(arms) + " values (one per " +
                "arm), got " + std::to_string(v.size()));
  for (int i = 0; i < v.size(); ++i)
    if (!std::isfinite(v[i]))
      throw Error(std::string(option) + ": the value of arm " + std::to_string(i) +
                  " is not finite");
  return v;
}

nlohmann::json arm_json(const PcrArmVector& v) {
  nlohmann::json a = nlohmann::json::array();
  for (int i = 0; i < v.size(); ++i) a.push_back(v[i]);
  return a;
}

std::vector<std::string> split_list(const std::string& text) {
  std::vector<std::string> items;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) items.push_back(item);
  return items;
}

int run_ik(const PcrOptions& o) {
  const PcrModel model(load_pcr(o.robot));
  if (!std::isfinite(o.x) || !std::isfinite(o.y)) throw Error("--x and --y must be finite");
  PcrIkOptions options;
  if (!o.bend.empty()) options.bend_signs = arm_vector(o.bend, "--bend", model.num_arms());
  const Eigen::Vector2d target(o.x, o.y);
  const PcrIkResult r = solve_pcr_cc_ik(model, target, options);
  if (!r.success()) throw Error(r.message);
  if (o.json) {
    nlohmann::json j = {{"robot", model.params().name},
                        {"target_m", {o.x, o.y}},
                        {"status", to_string(r.status)},
                        {"iterations", r.iterations},
                        {"time_us", r.time_us},
                        {"curvature_per_m", arm_json(r.kappa)},
                        {"motor_angle_rad", arm_json(r.motor_angles)},
                        {"residual", arm_json(r.residual)}};
    std::cout << j.dump(2) << "\n";
  } else {
    std::printf("robot %s, target (%s, %s) m: CC inverse kinematics %s (%d iterations, %.1f us)\n",
                model.params().name.c_str(), format_number(o.x, 4).c_str(),
                format_number(o.y, 4).c_str(), to_string(r.status), r.iterations, r.time_us);
    std::printf("  arm  curvature [1/m]  motor angle [rad]  |h|\n");
    for (int i = 0; i < model.num_arms(); ++i)
      std::printf("  %-3d  %15.9f  %17.6f  %.1e\n", i, r.kappa[i], r.motor_angles[i],
                  std::abs(r.residual[i]));
  }
  return 0;
}

int run_fk(const PcrOptions& o) {
  const PcrModel model(load_pcr(o.robot));
  const PcrArmVector q = arm_vector(o.q, "--q", model.num_arms());
  // Readings -> curvatures through the robot file's tendon calibration (if any); the rod model
  // takes the nominal motor angles of those curvatures.
  PcrArmVector kappa(model.num_arms()), nominal_q(model.num_arms());
  for (int i = 0; i < q.size(); ++i) {
    kappa[i] = model.curvature(i, q[i]);
    nominal_q[i] = model.motor_angle(kappa[i]);
    if (std::abs(kappa[i]) > model.params().max_curvature)
      throw Error("--q: motor angle of arm " + std::to_string(i) + " = " + format_number(q[i]) +
                  " rad bends it to " + format_number(kappa[i]) +
                  " 1/m, beyond the max curvature " + format_number(model.params().max_curvature) +
                  " 1/m (+-" +
                  format_number(model.motor_angle(i, model.params().max_curvature) -
                                model.motor_angle(i, 0.0)) +
                  " rad from straight)");
  }
  Eigen::Vector2d ee;
  nlohmann::json j = {
      {"robot", model.params().name}, {"model", o.model}, {"motor_angle_rad", arm_json(q)}};
  j["curvature_per_m"] = arm_json(kappa);
  std::string detail;
  if (o.model == "cc") {
    if (!o.load.empty()) throw Error("--load needs --model rod (the CC model has no loads)");
    const PcrFkStatus s = model.forward(kappa, &ee);
    if (s != PcrFkStatus::Ok)
      throw Error(std::string("--q: CC forward kinematics failed: ") + to_string(s));
  } else if (o.model == "rod") {
    PcrRodModel rod(model);
    PcrRodLoads loads;
    if (!o.load.empty()) {
      const Eigen::VectorXd f = parse_vector(o.load, "--load");
      if (f.size() != 2 || !f.allFinite()) throw Error("--load: expected 'Fx Fy' in newtons");
      loads.ee_force = f;
    }
    const PcrRodResult r = rod.solve(nominal_q, loads);
    if (!r.success())
      throw Error("rod model: " + std::string(to_string(r.status)) + ": " + r.message);
    ee = r.ee;
    nlohmann::json arms = nlohmann::json::array();
    for (int i = 0; i < r.num_arms; ++i)
      arms.push_back({{"base_angle_rad", r.arms[i].base_angle},
                      {"tip_angle_rad", r.arms[i].tip_angle},
                      {"tendon_tension_N", r.arms[i].tendon_tension},
                      {"tip_force_N", {r.arms[i].tip_force.x(), r.arms[i].tip_force.y()}}});
    j["arms"] = arms;
    j["load_N"] = {loads.ee_force.x(), loads.ee_force.y()};
    j["residual"] = r.residual_norm;
    j["newton_iterations"] = r.newton_iterations;
    j["time_us"] = r.time_us;
    char buf[200];
    std::snprintf(buf, sizeof buf, " (%d Newton iterations, residual %.1e, %.0f us)",
                  r.newton_iterations, r.residual_norm, r.time_us);
    detail = buf;
  } else {
    throw Error("--model: expected cc or rod, got '" + o.model + "'");
  }
  j["ee_m"] = {ee.x(), ee.y()};
  if (o.json) {
    std::cout << j.dump(2) << "\n";
  } else {
    std::printf("robot %s, %s model%s\n", model.params().name.c_str(), o.model.c_str(),
                detail.c_str());
    for (int i = 0; i < q.size(); ++i)
      std::printf("  arm %d: motor angle %s rad, curvature %s 1/m\n", i,
                  format_number(q[i]).c_str(), format_number(kappa[i]).c_str());
    std::printf("  end effector (%s, %s) m\n", format_number(ee.x(), 6).c_str(),
                format_number(ee.y(), 6).c_str());
  }
  return 0;
}

PcrReference reference_from(const std::string& name, double period) {
  PcrReference ref;
  if (name.find('/') != std::string::npos || name.find(".csv") != std::string::npos) {
    const WaypointTable table = load_waypoints_csv(name);
    if (table.axis_names.size() != 2 || table.axis_names[0] != "x" || table.axis_names[1] != "y")
      throw Error(name + ": a PCR reference needs the columns x,y (metres, robot frame)");
    ref.name = name;
    for (int k = 0; k < table.points.cols(); ++k) ref.waypoints.push_back(table.points.col(k));
  } else {
    ref = make_pcr_reference(parse_pcr_reference(name));
  }
  ref.waypoint_period = period;
  return ref;
}

void make_directory(const std::string& dir) {
  std::string partial;
  for (size_t i = 0; i <= dir.size(); ++i) {
    if (i == dir.size() || dir[i] == '/') {
      if (!partial.empty() && ::mkdir(partial.c_str(), 0755) != 0 && errno != EEXIST)
        throw Error("--log: cannot create " + partial + ": " + std::strerror(errno));
    }
    if (i < dir.size()) partial += dir[i];
  }
}

int run_track(const PcrOptions& o) {
  const PcrModel model(load_pcr(o.robot));
  std::vector<std::string> tasks = split_list(o.traj);
  if (o.traj == "all") tasks = {"circle", "square", "zigzag", "hline", "vline", "repeat"};
  std::vector<PcrControllerKind> controllers;
  for (const std::string& c : split_list(o.controllers))
    controllers.push_back(parse_pcr_controller(c));
  if (tasks.empty() || controllers.empty()) throw Error("--traj and --controller need a value");
  if (!(o.period > 0)) throw Error("--period must be > 0 s");
  if (o.repetitions < 1) throw Error("--repetitions must be >= 1");
  // Validate every reference before running anything.
  std::vector<PcrReference> references(tasks.size());
  for (size_t k = 0; k < tasks.size(); ++k)
    if (tasks[k] != "repeat") {
      references[k] = reference_from(tasks[k], o.period);
      check_pcr_reference_reachable(model, references[k]);
    }
  if (!o.log_dir.empty()) make_directory(o.log_dir);

  PcrSimParameters params;
  params.plant.friction_force = o.friction;
  params.plant.tendon_deadband = o.deadband;
  params.tracker.noise = o.noise;
  params.tracker.rate = o.tracker_rate;
  params.tracker.seed = o.seed;
  if (o.rod_integrator == "cvode") {
    params.plant.rod.integrator = PcrRodOptions::Integrator::Cvode;
    params.plant.rod.rel_tol = 1e-8;
    params.plant.rod.abs_tol = 1e-10;
    params.plant.rod.residual_tol = 1e-8;
  } else if (o.rod_integrator != "rk4") {
    throw Error("--rod-integrator: expected rk4 or cvode, got '" + o.rod_integrator + "'");
  }

  nlohmann::json runs = nlohmann::json::array();
  std::vector<PcrTrackResult> results;
  bool all_ok = true;
  for (size_t k = 0; k < tasks.size(); ++k) {
    for (PcrControllerKind c : controllers) {
      params.controller = c;
      std::fprintf(stderr, "pcr track: %s with %s ...\n", tasks[k].c_str(), to_string(c));
      PcrTrackResult r;
      if (tasks[k] == "repeat") {
        PcrRepetitionTask task;
        task.repetitions = o.repetitions;
        r = run_pcr_repetition(model, task, params);
      } else {
        r = run_pcr_reference(model, references[k], params);
      }
      all_ok = all_ok && r.ok;
      nlohmann::json j = {{"task", r.task},
                          {"controller", to_string(c)},
                          {"ok", r.ok},
                          {"controller_update_us", r.controller_update_us},
                          {"plant_solve_us", r.plant_solve_us},
                          {"plant_failures", r.plant_failures},
                          {"ticks", r.ticks},
                          {"wall_time_s", r.wall_time_s}};
      if (!r.ok) j["message"] = r.message;
      if (r.task == "repeat") {
        j["repetitions"] = r.repetitions;
        j["repetitions_succeeded"] = r.repetitions_succeeded;
        j["max_frechet_m"] = r.max_frechet;
        j["repetition_times_s"] = r.repetition_times;
      } else {
        j["duration_s"] = r.duration;
        j["path_length_m"] = r.path_length;
        j["reference_length_m"] = r.reference_length;
        j["rmse_m"] = r.rmse;
        j["max_error_m"] = r.max_error;
      }
      if (!o.log_dir.empty()) {
        std::string stem = r.task;
        for (char& ch : stem)
          if (ch == '/' || ch == '.') ch = '_';
        const std::string path = o.log_dir + "/" + stem + "_" + to_string(c) + ".csv";
        write_pcr_log_csv(r, path);
        j["log"] = path;
      }
      runs.push_back(j);
      r.log.clear();
      results.push_back(std::move(r));
    }
  }
  if (o.json) {
    std::cout << nlohmann::json{{"robot", model.params().name},      {"friction_N", o.friction},
                                {"tendon_deadband_m", o.deadband},   {"tracker_noise_m", o.noise},
                                {"tracker_rate_hz", o.tracker_rate}, {"runs", runs}}
                     .dump(2)
              << "\n";
  } else {
    std::printf(
        "robot %s (simulated: rod model, EE friction %.2f N, dead-band %.4f m, tracker "
        "%.0f Hz, noise %.1f mm)\n",
        model.params().name.c_str(), o.friction, o.deadband, o.tracker_rate, o.noise * 1e3);
    std::printf("%-8s %-6s %-4s %9s %10s %10s %10s %12s\n", "task", "ctrl", "ok", "time [s]",
                "path [m]", "RMSE [mm]", "max [mm]", "update [us]");
    for (const PcrTrackResult& r : results) {
      if (r.task == "repeat")
        std::printf("%-8s %-6s %-4s %9s %10s %10s %10s %12.3f   max Frechet %.1f mm (%d/%d)\n",
                    r.task.c_str(), to_string(r.controller), r.ok ? "yes" : "NO", "-", "-", "-",
                    "-", r.controller_update_us, r.max_frechet * 1e3, r.repetitions_succeeded,
                    r.repetitions);
      else
        std::printf("%-8s %-6s %-4s %9.2f %10.3f %10.1f %10.1f %12.3f\n", r.task.c_str(),
                    to_string(r.controller), r.ok ? "yes" : "NO", r.duration, r.path_length,
                    r.rmse * 1e3, r.max_error * 1e3, r.controller_update_us);
      if (!r.ok) std::printf("         %s\n", r.message.c_str());
    }
  }
  return all_ok ? 0 : 1;
}

}  // namespace

Runner register_pcr(CLI::App& app) {
  auto o = std::make_shared<PcrOptions>();
  CLI::App* cmd = app.add_subcommand(
      "pcr", "planar parallel continuum robot: CC / rod kinematics, closed-loop tracking");
  cmd->require_subcommand(1);
  auto robot_option = [&](CLI::App* sub) {
    sub->add_option("--robot,-r", o->robot, "pcr, pcr-lab or a robot YAML with a pcr: section")
        ->capture_default_str();
    sub->add_flag("--json", o->json, "print JSON instead of a table");
  };
  CLI::App* ik = cmd->add_subcommand("ik", "CC inverse kinematics: curvatures and motor angles");
  robot_option(ik);
  ik->add_option("--x", o->x, "target x [m], robot frame")->required();
  ik->add_option("--y", o->y, "target y [m], robot frame")->required();
  ik->add_option("--bend", o->bend, "bend side per arm, e.g. \"-1 1\" (default: bulge outward)");
  CLI::App* fk = cmd->add_subcommand("fk", "forward kinematics from motor angles");
  robot_option(fk);
  fk->add_option("--q", o->q, "motor angles [rad], one per arm, e.g. \"-120 150\"")->required();
  fk->add_option("--model", o->model, "cc (constant curvature) or rod (Kirchhoff rod)")
      ->capture_default_str();
  fk->add_option("--load", o->load, "external EE force 'Fx Fy' [N] (rod model)");
  CLI::App* track = cmd->add_subcommand(
      "track", "closed-loop tracking in the simulator: thesis references and repetition task");
  robot_option(track);
  track
      ->add_option("--traj", o->traj,
                   "circle, square, zigzag, hline, vline, repeat, all, a comma list, or a CSV "
                   "file with columns x,y [m]")
      ->capture_default_str();
  track->add_option("--controller", o->controllers, "cc, pid, model or a comma list")
      ->capture_default_str();
  track->add_option("--log", o->log_dir, "write one CSV log per run into DIR");
  track->add_option("--friction", o->friction, "EE Coulomb friction on the table, mu N [N]")
      ->capture_default_str();
  track->add_option("--deadband", o->deadband, "tendon slack dead-band width [m]")
      ->capture_default_str();
  track->add_option("--noise", o->noise, "tracker noise, standard deviation per axis [m]")
      ->capture_default_str();
  track->add_option("--tracker-rate", o->tracker_rate, "tracker samples per second")
      ->capture_default_str();
  track->add_option("--period", o->period, "seconds per reference waypoint")->capture_default_str();
  track->add_option("--repetitions", o->repetitions, "repetition task: home -> target count")
      ->capture_default_str();
  track->add_option("--seed", o->seed, "tracker noise seed")->capture_default_str();
  track
      ->add_option("--rod-integrator", o->rod_integrator,
                   "the simulated robot's rod ODEs: rk4 (fixed step, 100 per arm) or cvode "
                   "(SUNDIALS, rel. tol. 1e-8; ~10x slower)")
      ->capture_default_str();
  return [o, ik, fk, track] {
    if (ik->parsed()) return run_ik(*o);
    if (fk->parsed()) return run_fk(*o);
    if (track->parsed()) return run_track(*o);
    return 0;
  };
}

}  // namespace trajcal::cli
