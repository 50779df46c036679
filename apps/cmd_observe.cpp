// trajcal observe: run a collision-observer scenario (planners/observer_scenario.hpp) and print
// every observer's detection metrics, optionally the residual time series as CSV.
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>

#include "apps/cli_common.hpp"
#include "apps/commands.hpp"
#include "planners/observer_scenario.hpp"
#include "problems/error.hpp"

namespace trajcal::cli {
namespace {

struct ObserveOptions {
  std::string scenario;
  bool json = false;
  std::string csv;
};

// "%.*f" of v * scale, or "-" for NaN.
std::string cell(double v, double scale, int precision) {
  if (!std::isfinite(v)) return "-";
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.*f", precision, v * scale);
  return buffer;
}

int run_observe(const ObserveOptions& o) {
  const ObserverScenario scenario = load_observer_scenario(o.scenario);
  const ObserverScenarioResult result = run_observer_scenario(scenario);
  if (!o.csv.empty()) write_observer_residual_csv(scenario, result, o.csv);
  if (o.json) {
    nlohmann::json j = observer_scenario_json(scenario, result);
    if (!o.csv.empty()) j["csv"] = o.csv;
    std::cout << j.dump(2) << "\n";
    return 0;
  }
  const ObserverSimulationResult& run = result.run;
  std::printf("scenario %s: robot %s, chain %s (%zu joints), %.3f s at %.0f Hz, %s residuals\n",
              scenario.name.c_str(), scenario.robot.c_str(), scenario.chain.c_str(),
              scenario.joint_names.size(), run.simulated_time_s,
              1.0 / scenario.simulation.sample_period,
              scenario.detection.continuous ? "continuous" : "discrete (online)");
  std::printf(
      "simulation: CVODE BDF, %ld steps, %ld right-hand sides, %ld Jacobians, %ld "
      "re-initialisations; wall %.3f s, real-time factor %.1fx; discrete observer "
      "update %.2f us\n",
      run.counts.steps, run.counts.rhs_evaluations, run.counts.jacobian_evaluations,
      run.counts.reinitialisations, run.wall_time_s, run.real_time_factor,
      run.observer_update_ns * 1e-3);
  if (result.false_alarm.ran)
    std::printf("false-alarm run: %.0f s without events (%s plant), real-time factor %.1fx\n",
                result.false_alarm.duration,
                result.false_alarm.integrator == PlantIntegrator::Rk4 ? "RK4" : "CVODE",
                result.false_alarm.real_time_factor);
  for (const ObserverMetrics& m : result.observers) {
    std::printf("\nobserver %s (%s): threshold [N m]", m.label.c_str(),
                momentum_observer_kind_name(m.kind));
    for (int j = 0; j < m.threshold.size(); ++j) std::printf(" %.3f", m.threshold[j]);
    if (result.false_alarm.ran)
      std::printf("; false alarms %ld (%.2f per hour, peak |r|/threshold %.2f)", m.false_alarms,
                  m.false_alarms_per_hour, m.false_alarm_peak_ratio);
    else
      std::printf("; no false-alarm run");
    std::printf("; alarms before the first event %ld\n", m.alarms_before_first_event);
    std::printf("  %-44s %10s %-10s %10s %10s %10s %11s\n", "event", "delay [ms]", "isolated",
                "peak [Nm]", "over [%]", "settle [s]", "ss err [Nm]");
    for (const ObserverEventMetrics& e : m.events) {
      std::string event = e.event.size() > 44 ? e.event.substr(0, 41) + "..." : e.event;
      std::printf("  %-44s %10s %-10s %10s %10s %10s %11s\n", event.c_str(),
                  e.detected ? cell(e.detection_delay, 1e3, 1).c_str() : "missed",
                  e.isolated_joint >= 0 ? e.isolated_link.c_str() : "-",
                  cell(e.peak_residual, 1, 3).c_str(), cell(e.peak_overshoot, 1, 1).c_str(),
                  cell(e.settling_time, 1, 3).c_str(), cell(e.steady_state_error, 1, 3).c_str());
    }
  }
  if (!o.csv.empty()) std::printf("\nresiduals: %s\n", o.csv.c_str());
  return 0;
}

}  // namespace

Runner register_observe(CLI::App& app) {
  auto o = std::make_shared<ObserveOptions>();
  CLI::App* cmd = app.add_subcommand(
      "observe", "collision-observer scenario: simulate, detect, print every observer's metrics");
  cmd->add_option("scenario", o->scenario, "scenario YAML (examples/scenarios/README.md)")
      ->required();
  cmd->add_flag("--json", o->json, "print one JSON object instead of the table");
  cmd->add_option("--csv", o->csv, "write the residual time series to FILE (CSV)");
  return [o] { return run_observe(*o); };
}

}  // namespace trajcal::cli
