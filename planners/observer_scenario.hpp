#pragma once
// Collision-observer scenarios: the YAML format (examples/scenarios/README.md documents every
// field with its unit), the job that runs every observer of a scenario in one simulation, and
// the detection metrics.
//
// A run of run_observer_scenario is three simulations (solvers/observer_simulation.hpp):
//  1. calibration: the scenario without its events (noise seed + 1). The per-joint thresholds
//     are threshold_j = |mean_j| + sigma_factor * sigma_j of each observer's residual there (or
//     the scenario's fixed thresholds, then no calibration run), at least min_threshold;
//  2. the collision run (the scenario as written), which the event metrics come from;
//  3. the false-alarm run: false_alarm.duration seconds without events (noise seed + 2; a
//     rest-to-rest reference runs back and forth), by default on the fixed-step RK4 plant with
//     the discrete observers only (CVODE with the continuous observers costs ~20x more; the
//     observers, controller and sensors are the same code either way). false alarms per hour =
//     alarm episodes (rising edges of "some |r_j| > threshold_j") / duration * 3600.
//
// Metrics per observer and event (the residual used is the discrete, online one unless
// detection.signal is continuous). Window of an event: from its onset (the torque start, or the
// contact's first sample with a non-zero external torque, refined to the CVODE root time) to its
// end (torque off, obstacle removed, the next event, or the end of the run). On the event's joint
// (a contact: the joint with the largest |tau_ext| in the window), with A = the true external
// torque averaged over the last 10 % of the window (a contact: its peak, signed), and b = the
// residual's offset, the mean of r - tau_ext over the 20 ms before the onset (model error and
// friction mismatch: it drifts slowly with the motion and is not part of the observer's transient):
//   detection delay      first sample t_k >= onset with |r_j| > threshold_j on any joint, - onset
//   isolated joint/link  argmax_j |r_j| / threshold_j at that sample
//   peak overshoot       max over the window of sign(A) (r - tau_ext - b), in % of |A| (>= 0)
//   settling time        from the onset until |r - tau_ext - b| stays within settling_band |A|
//                        (NaN: not settled within the window)
//   steady-state error   mean of r - tau_ext over the last 10 % of the window [N m] (with b)
// SI units inside (s, N m); the JSON names carry their unit.
#include <Eigen/Core>
#include <limits>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "problems/dynamics.hpp"
#include "solvers/momentum_observer.hpp"
#include "solvers/observer_simulation.hpp"

namespace trajcal {

struct ObserverDetectionSettings {
  bool continuous = false;          // metrics on the continuous residuals
  Eigen::VectorXd fixed_threshold;  // [N m], 1 or dof entries; empty = calibrate
  double sigma_factor = 5.0;        // k of |mean| + k sigma
  double min_threshold = 0.0;       // [N m]
  double settling_band = 0.05;      // fraction of |A|
};

struct ObserverFalseAlarmSettings {
  double duration = 0.0;  // [s] of no-collision simulation; 0 = none
  PlantIntegrator integrator = PlantIntegrator::Rk4;
  int rk4_substeps = 1;
};

// One event of the scenario, as the metrics see it.
struct ObserverScenarioEvent {
  std::string description;  // e.g. "torque 5 N m on joint2 at 1 s for 0.5 s"
  bool contact = false;
  int index = 0;  // into simulation.torque_events / simulation.contacts
  double start = 0.0, end = std::numeric_limits<double>::infinity();  // [s]
};

struct ObserverScenario {
  std::string name, description, source;
  std::string robot, chain;                          // as given
  std::vector<std::string> joint_names, link_names;  // per chain joint
  std::shared_ptr<const RigidBodyModel> plant;       // with the true friction
  std::shared_ptr<const RigidBodyModel> nominal;     // masses scaled, friction mismatched
  double mass_scale = 1.0, friction_scale = 1.0;
  ObserverSimulationParameters simulation;
  std::vector<std::string> observer_labels;  // per simulation.observers entry
  std::vector<ObserverScenarioEvent> events;
  ObserverDetectionSettings detection;
  ObserverFalseAlarmSettings false_alarm;
};

// Throws trajcal::Error "FILE:LINE: field: ..." for unknown keys, missing fields, wrong
// counts, unknown joints / observers / controller kinds, NaN and out-of-range values.
ObserverScenario load_observer_scenario(const std::string& path);

struct ObserverEventMetrics {
  std::string event;
  double onset = std::numeric_limits<double>::quiet_NaN();  // [s]
  int joint = -1;                                           // evaluated joint (chain index)
  double reference_torque = 0.0;                            // A [N m]
  bool detected = false;
  double detection_delay = std::numeric_limits<double>::quiet_NaN();  // [s]
  int isolated_joint = -1;
  std::string isolated_joint_name, isolated_link;
  double peak_overshoot = std::numeric_limits<double>::quiet_NaN();      // [% of |A|]
  double peak_residual = std::numeric_limits<double>::quiet_NaN();       // max sign(A) r [N m]
  double residual_offset = 0.0;                                          // b [N m]
  double settling_time = std::numeric_limits<double>::quiet_NaN();       // [s] after onset
  double steady_state_error = std::numeric_limits<double>::quiet_NaN();  // [N m]
};

struct ObserverMetrics {
  std::string label;
  MomentumObserverKind kind = MomentumObserverKind::Improved;
  Eigen::VectorXd threshold;                            // [N m] per joint
  Eigen::VectorXd calibration_mean, calibration_sigma;  // [N m] (empty with fixed thresholds)
  std::vector<ObserverEventMetrics> events;
  long alarms_before_first_event = 0;  // in the collision run
  long false_alarms = 0;               // in the false-alarm run
  double false_alarms_per_hour = std::numeric_limits<double>::quiet_NaN();
  double false_alarm_peak_ratio = std::numeric_limits<double>::quiet_NaN();  // max |r_j|/thr_j
};

struct ObserverRunSummary {
  bool ran = false;
  double duration = 0.0, wall_time_s = 0.0, real_time_factor = 0.0;
  PlantIntegrator integrator = PlantIntegrator::Cvode;
  ObserverSimulationCounts counts;
};

struct ObserverScenarioResult {
  ObserverSimulationResult run;  // the collision run, with its time series
  ObserverRunSummary calibration, false_alarm;
  std::vector<ObserverMetrics> observers;
  double wall_time_s = 0.0;  // all three runs
};

// Throws trajcal::Error when a simulation fails (naming the run and the time).
ObserverScenarioResult run_observer_scenario(const ObserverScenario& scenario);

// The metrics of `run` with the given thresholds (one vector per observer); exposed for tests.
std::vector<ObserverMetrics> observer_event_metrics(const ObserverScenario& scenario,
                                                    const ObserverSimulationResult& run,
                                                    const std::vector<Eigen::VectorXd>& thresholds);

nlohmann::json observer_scenario_json(const ObserverScenario& scenario,
                                      const ObserverScenarioResult& result);

// t, per joint q_, qd_, tau_, tau_ext_, per observer r_LABEL_JOINT (discrete) and rc_LABEL_JOINT
// (continuous, when integrated); SI units. Written to PATH.part, then renamed.
void write_observer_residual_csv(const ObserverScenario& scenario,
                                 const ObserverScenarioResult& result, const std::string& path);

}  // namespace trajcal
