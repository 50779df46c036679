// Simulator runs as PCR log directories (see pcr_log_export.hpp).
#include "planners/pcr_log_export.hpp"

#include <algorithm>
#include <cmath>
#include <random>

#include "problems/error.hpp"

namespace trajcal {

PcrLog pcr_log_from_runs(const std::vector<PcrTrackResult>& runs,
                         const PcrLogExportOptions& options) {
  if (runs.empty()) throw Error("PCR log export: no runs");
  if (!(options.tracker_rate > 0) || !(options.tracker_phase >= 0) ||
      !(options.tracker_noise >= 0) || !(options.dropout_probability >= 0) ||
      !(options.dropout_probability < 1) || !(options.run_gap > 0))
    throw Error(
        "PCR log export: tracker rate and run gap must be > 0, phase and noise >= 0, dropout "
        "probability in [0, 1)");
  const int n = runs.front().log.empty() ? 0 : runs.front().log.front().motor_angle.size();
  if (n < 1) throw Error("PCR log export: run 0 has no log samples");
  auto per_motor = [&](const PcrArmVector& v, double fallback, const char* what) {
    if (v.size() == 0) return PcrArmVector(PcrArmVector::Constant(n, fallback));
    if (v.size() != n || !v.allFinite())
      throw Error(std::string("PCR log export: ") + what + " needs " + std::to_string(n) +
                  " finite values");
    return v;
  };
  const PcrArmVector scale = per_motor(options.motor_scale, 1.0, "motor_scale");
  const PcrArmVector offset = per_motor(options.motor_offset, 0.0, "motor_offset");

  PcrLog out;
  PcrMotorLog& motors = out.motors;
  motors.num_motors = n;
  motors.has_velocity = options.include_velocity;
  motors.has_current = options.include_current;
  motors.has_setpoints = options.include_setpoints;
  std::mt19937_64 rng(options.seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);

  double clock = 0.0;  // log time of the current run's t = 0
  for (size_t k = 0; k < runs.size(); ++k) {
    const std::vector<PcrSimSample>& log = runs[k].log;
    if (log.empty()) throw Error("PCR log export: run " + std::to_string(k) + " has no samples");
    if (k > 0) clock = motors.samples.back().t + options.run_gap - log.front().t;
    for (const PcrSimSample& s : log) {
      if (s.motor_angle.size() != n)
        throw Error("PCR log export: run " + std::to_string(k) + " has " +
                    std::to_string(s.motor_angle.size()) + " motors, run 0 has " +
                    std::to_string(n));
      PcrMotorSample m;
      m.t = clock + s.t;
      m.q = scale.cwiseProduct(s.motor_angle) + offset;
      if (motors.has_velocity) m.qdot = scale.cwiseProduct(s.motor_velocity);
      if (motors.has_current) m.current = s.current;
      if (motors.has_setpoints) {
        m.setpoint_q = scale.cwiseProduct(s.setpoint_position) + offset;
        m.setpoint_qdot = scale.cwiseProduct(s.setpoint_velocity);
      }
      motors.samples.push_back(std::move(m));
    }
    // Tracker: the true EE interpolated linearly between log samples, plus noise.
    const double period = 1.0 / options.tracker_rate;
    size_t j = 0;
    for (long i = 0;; ++i) {
      const double t = log.front().t + options.tracker_phase + i * period;
      if (t > log.back().t) break;
      while (j + 1 < log.size() && log[j + 1].t < t) ++j;
      const PcrSimSample& a = log[j];
      const PcrSimSample& b = log[std::min(j + 1, log.size() - 1)];
      const double f = b.t > a.t ? std::clamp((t - a.t) / (b.t - a.t), 0.0, 1.0) : 0.0;
      PcrTrackerSample ts;
      ts.t = clock + t;
      const Eigen::Vector2d noise(normal(rng), normal(rng));
      ts.valid = !(options.dropout_probability > 0 && uniform(rng) < options.dropout_probability);
      ts.p = ts.valid ? Eigen::Vector2d(a.ee + f * (b.ee - a.ee) + options.tracker_noise * noise)
                      : Eigen::Vector2d::Constant(std::nan(""));
      out.tracker.samples.push_back(ts);
    }
  }
  return out;
}

PcrLog export_pcr_log(const std::vector<PcrTrackResult>& runs, const std::string& directory,
                      const PcrLogExportOptions& options) {
  PcrLog log = pcr_log_from_runs(runs, options);
  write_pcr_log(log, directory);
  log.directory = directory;
  return log;
}

}  // namespace trajcal
