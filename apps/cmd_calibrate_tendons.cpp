// trajcal calibrate tendons: PCR tendon parameters (per-arm tendon ratio, motor zero offset,
// slack dead-band) plus base positions and arm length from a motor + tracker log directory
// (problems/pcr_logs.hpp), with the CC or the rod model (calibration/tendon_calibration.hpp).
// Writes DIR/robot.yaml (usable by `trajcal pcr ... --robot DIR/robot.yaml`) and
// DIR/report.json.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <sstream>

#include "apps/calibrate_commands.hpp"
#include "apps/cli_common.hpp"
#include "calibration/tendon_calibration.hpp"
#include "problems/error.hpp"
#include "problems/pcr_logs.hpp"
#include "problems/robot.hpp"
#include "problems/text_files.hpp"

namespace trajcal::cli {
namespace {

namespace fs = std::filesystem;

struct TendonOptions {
  std::string robot = "pcr";
  std::string logs;
  std::string out;
  std::string model = "cc";
  double holdout = 0.3;
  std::uint64_t seed = 1;
  std::string fix;
  bool per_arm_deadband = false;
  std::string loss = "huber";
  double loss_scale = 0.002;
  double tracker_delay = 0.0;
  double replay_rate = 50.0;
  int max_iterations = 100;
  std::string name;
  bool json = false;
};

std::vector<std::string> split_names(const std::string& text) {
  std::vector<std::string> items;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    const auto b = item.find_first_not_of(" \t"), e = item.find_last_not_of(" \t");
    if (b != std::string::npos) items.push_back(item.substr(b, e - b + 1));
  }
  return items;
}

std::string mm(double metres) {
  return format_number(metres * 1e3, 3);
}

int run(const TendonOptions& o) {
  const PcrParameters robot = load_pcr(o.robot);
  const PcrEeModel model = parse_pcr_ee_model(o.model);
  if (!(o.holdout >= 0 && o.holdout < 1))
    throw Error("--holdout must be in [0, 1) (got " + format_number(o.holdout, 3) + ")");
  if (!(o.loss_scale > 0)) throw Error("--loss-scale must be > 0 m");
  if (!(o.replay_rate >= 0)) throw Error("--replay-rate must be >= 0 Hz");
  if (o.max_iterations < 1) throw Error("--max-iterations must be >= 1");
  TendonCalibrationOptions options;
  options.model = model;
  options.holdout = o.holdout;
  options.seed = o.seed;
  options.fixed = split_names(o.fix);
  options.per_arm_deadband = o.per_arm_deadband;
  if (o.loss == "huber")
    options.loss = TendonCalibrationOptions::Loss::Huber;
  else if (o.loss == "cauchy")
    options.loss = TendonCalibrationOptions::Loss::Cauchy;
  else if (o.loss == "none")
    options.loss = TendonCalibrationOptions::Loss::None;
  else
    throw Error("--loss: expected huber, cauchy or none, got '" + o.loss + "'");
  options.loss_scale = o.loss_scale;
  options.align.tracker_delay = o.tracker_delay;
  options.replay_rate = o.replay_rate;
  options.max_iterations = o.max_iterations;

  const PcrLog log = read_pcr_log(o.logs);
  const PcrAlignment aligned = align_pcr_log(log, options.align);
  if (aligned.samples.empty())
    throw Error(o.logs + ": no tracker sample lies within the motor log (" +
                std::to_string(aligned.invalid) + " invalid, " + std::to_string(aligned.outside) +
                " outside its time span, " + std::to_string(aligned.in_gaps) +
                " in gaps): check that both files use one clock");
  const TendonCalibrationResult r = calibrate_tendons(robot, log, options);
  if (r.status == TendonCalibrationStatus::Failed)
    throw Error("calibrate tendons: " + o.logs + ": " + r.message);

  std::error_code ec;
  fs::create_directories(o.out, ec);
  if (!fs::is_directory(o.out))
    throw Error("--out: cannot create " + o.out + (ec ? ": " + ec.message() : std::string()));
  const std::string yaml = (fs::path(o.out) / "robot.yaml").string();
  const std::string report_path = (fs::path(o.out) / "report.json").string();
  const std::string name = o.name.empty() ? robot.name + "-calibrated" : o.name;
  write_calibrated_pcr_yaml(r, yaml, name);
  nlohmann::json report = tendon_calibration_report(r);
  report["robot"] = robot.name;
  report["logs"] = o.logs;
  report["log"] = {{"motor_samples", log.motors.samples.size()},
                   {"tracker_samples", log.tracker.samples.size()},
                   {"aligned", aligned.samples.size()},
                   {"invalid", aligned.invalid},
                   {"outside", aligned.outside},
                   {"in_gaps", aligned.in_gaps}};
  report["files"] = {{"robot", yaml}, {"report", report_path}};
  write_file_atomically(report_path, report.dump(2) + "\n");

  for (const std::string& w : r.warnings) warn(w);
  for (const std::string& d : r.dropped) warn("dropped " + d);
  if (r.status == TendonCalibrationStatus::NoConvergence) warn(r.message);
  if (o.json) {
    std::cout << report.dump(2) << "\n";
  } else {
    std::printf(
        "robot %s, logs %s: %zu motor samples, %zu tracker samples (%zu aligned, %d "
        "invalid)\n",
        robot.name.c_str(), o.logs.c_str(), log.motors.samples.size(), log.tracker.samples.size(),
        aligned.samples.size(), aligned.invalid);
    std::printf("%s model%s: %s in %d iterations, %.2f s; %d fit / %d held-out samples\n",
                to_string(r.model), r.replayed ? " (replayed through the motor log)" : "",
                to_string(r.status), r.iterations, r.fit_time_s, r.fit_samples, r.holdout_samples);
    std::printf("  EE error [mm]   RMSE before   RMSE after   mean after   max after\n");
    auto row = [&](const char* what, const PcrEeErrorStats& before, const PcrEeErrorStats& after) {
      std::printf("  %-14s %12s %12s %12s %11s\n", what, mm(before.rmse).c_str(),
                  mm(after.rmse).c_str(), mm(after.mean).c_str(), mm(after.max).c_str());
    };
    row("fit", r.fit_before, r.fit_after);
    if (r.holdout_samples > 0) row("held-out", r.holdout_before, r.holdout_after);
    std::printf("  %-16s %-4s %14s %14s %12s\n", "parameter", "unit", "initial", "fitted", "sigma");
    for (const TendonCalibrationParameter& p : r.parameters)
      std::printf("  %-16s %-4s %14s %14s %12s%s\n", p.name.c_str(), p.unit.c_str(),
                  format_number(p.initial, 6).c_str(), format_number(p.value, 6).c_str(),
                  p.fitted ? format_number(p.sigma, 6).c_str() : "-",
                  p.fitted ? "" : "  (not fitted)");
    std::printf("wrote %s, %s\n", yaml.c_str(), report_path.c_str());
  }
  return r.status == TendonCalibrationStatus::Converged ? 0 : 1;
}

}  // namespace

std::pair<CLI::App*, Runner> add_calibrate_tendons(CLI::App& calibrate) {
  auto o = std::make_shared<TendonOptions>();
  CLI::App* cmd = calibrate.add_subcommand(
      "tendons",
      "PCR tendon calibration from motor + tracker logs: tendon ratios, zero offsets, "
      "dead-band, bases, arm length");
  cmd->add_option("--robot,-r", o->robot, "pcr, pcr-lab or a robot YAML with a pcr: section")
      ->capture_default_str();
  cmd->add_option("--logs", o->logs, "log directory holding motors.csv and tracker.csv")
      ->required();
  cmd->add_option("--out", o->out, "output directory (robot.yaml, report.json)")->required();
  cmd->add_option("--model", o->model, "cc (constant curvature) or rod (Kirchhoff rod, friction)")
      ->capture_default_str();
  cmd->add_option("--holdout", o->holdout, "fraction of the samples held out of the fit")
      ->capture_default_str();
  cmd->add_option("--seed", o->seed, "seed of the hold-out split")->capture_default_str();
  cmd->add_option("--fix", o->fix,
                  "parameters kept at their nominal values, comma list (e.g. "
                  "\"base[0],deadband\")");
  cmd->add_flag("--per-arm-deadband", o->per_arm_deadband,
                "fit one dead-band width per tendon (default: one shared)");
  cmd->add_option("--loss", o->loss, "robust loss: huber, cauchy or none")->capture_default_str();
  cmd->add_option("--loss-scale", o->loss_scale, "robust loss scale [m]")->capture_default_str();
  cmd->add_option("--tracker-delay", o->tracker_delay,
                  "tracker latency [s]: a sample stamped t shows the robot at t - delay")
      ->capture_default_str();
  cmd->add_option("--replay-rate", o->replay_rate,
                  "rod model: replay the motor log at this rate [Hz] (0 = per-sample solves)")
      ->capture_default_str();
  cmd->add_option("--max-iterations", o->max_iterations, "solver iteration limit")
      ->capture_default_str();
  cmd->add_option("--name", o->name, "robot name in robot.yaml (default: <robot>-calibrated)");
  cmd->add_flag("--json", o->json, "print the report as one JSON object on stdout");
  return {cmd, [o]() { return run(*o); }};
}

}  // namespace trajcal::cli
