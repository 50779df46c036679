// Collision-observer scenarios (planners/observer_scenario.cpp): the bundled scenarios, the
// YAML loader's errors (FILE:LINE: field), the metrics on synthetic data, the job's outputs.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <vector>

#include "planners/observer_scenario.hpp"
#include "problems/error.hpp"
#include "tests/support/temp_dir.hpp"
#include "tests/support/test_support.hpp"

namespace trajcal::test {
namespace {

namespace fs = std::filesystem;

std::string scenario_file(const std::string& name) {
  return examples_file("scenarios/" + name);
}

const ObserverMetrics& by_label(const ObserverScenarioResult& r, const std::string& label) {
  for (const ObserverMetrics& m : r.observers)
    if (m.label == label) return m;
  throw std::runtime_error("no observer " + label);
}

TEST(ObserverScenario, BundledTwoLinkScenarioImprovedBeatsEq18) {
  ObserverScenario s = load_observer_scenario(scenario_file("two_link_collision.yaml"));
  EXPECT_EQ(s.name, "two_link_collision");
  ASSERT_EQ(s.joint_names.size(), 2u);
  EXPECT_EQ(s.link_names[1], "link2");
  ASSERT_EQ(s.observer_labels, (std::vector<std::string>{"first-order", "eq18", "eq20"}));
  ASSERT_EQ(s.events.size(), 1u);
  EXPECT_DOUBLE_EQ(s.mass_scale, 1.1);
  s.false_alarm.duration = 20.0;  // short here; bench_observer runs the simulated hour
  const ObserverScenarioResult r = run_observer_scenario(s);
  ASSERT_TRUE(r.run.ok);
  const ObserverEventMetrics& eq18 = by_label(r, "eq18").events.at(0);
  const ObserverEventMetrics& eq20 = by_label(r, "eq20").events.at(0);
  for (const ObserverMetrics& m : r.observers) {
    SCOPED_TRACE(m.label);
    ASSERT_EQ(m.events.size(), 1u);
    const ObserverEventMetrics& e = m.events[0];
    EXPECT_TRUE(e.detected);
    EXPECT_EQ(e.isolated_joint, 1);
    EXPECT_EQ(e.isolated_link, "link2");
    EXPECT_DOUBLE_EQ(e.onset, 2.0);
    EXPECT_NEAR(e.reference_torque, 5.0, 1e-12);
    EXPECT_EQ(m.false_alarms, 0);
    EXPECT_EQ(m.alarms_before_first_event, 0);
    EXPECT_LT(m.false_alarm_peak_ratio, 1.0);
    EXPECT_GT(m.threshold.minCoeff(), 0.0);
    // Model error (masses +10 %) and friction mismatch: a steady offset of a few % of the step.
    EXPECT_LT(std::abs(e.steady_state_error), 0.05 * 5.0);
  }
  // The seed paper's Fig. 12 claims: faster and less overshoot.
  EXPECT_LE(eq20.detection_delay, 0.005);
  EXPECT_LT(eq20.detection_delay, eq18.detection_delay);
  EXPECT_LT(eq20.peak_overshoot, eq18.peak_overshoot - 2.0);  // percentage points
  EXPECT_LT(eq20.settling_time, eq18.settling_time);
  // Eq. 18 at these gains: damping ratio 0.5, 16 % overshoot in theory.
  EXPECT_NEAR(eq18.peak_overshoot, 16.3, 2.0);
}

TEST(ObserverScenario, NoFalseAlarmInAShortNoCollisionRun) {
  ObserverScenario s = load_observer_scenario(scenario_file("two_link_collision.yaml"));
  s.simulation.torque_events.clear();
  s.events.clear();
  s.simulation.duration = 2.0;
  s.false_alarm.duration = 10.0;
  const ObserverScenarioResult r = run_observer_scenario(s);
  for (const ObserverMetrics& m : r.observers) {
    SCOPED_TRACE(m.label);
    EXPECT_TRUE(m.events.empty());
    EXPECT_EQ(m.alarms_before_first_event, 0);
    EXPECT_EQ(m.false_alarms, 0);
    EXPECT_DOUBLE_EQ(m.false_alarms_per_hour, 0.0);
    EXPECT_GT(m.false_alarm_peak_ratio, 0.2);  // the residual is not trivially zero
  }
  EXPECT_TRUE(r.false_alarm.ran);
  EXPECT_EQ(r.false_alarm.integrator, PlantIntegrator::Rk4);
  EXPECT_NEAR(r.false_alarm.duration, 10.0, 1e-9);
}

TEST(ObserverScenario, BundledSevenDofScenarioLoads) {
  const ObserverScenario s = load_observer_scenario(scenario_file("medarm_arm_collision.yaml"));
  EXPECT_EQ(s.plant->dof(), 7);
  EXPECT_EQ(s.joint_names.front(), "left_joint1");
  EXPECT_EQ(s.link_names.back(), "left_link7");
  ASSERT_EQ(s.events.size(), 2u);
  EXPECT_FALSE(s.events[0].contact);
  EXPECT_TRUE(s.events[1].contact);
  EXPECT_EQ(s.simulation.controller.kind, ControllerKind::ComputedTorque);
  EXPECT_EQ(s.simulation.observers.size(), 3u);
  // The nominal model is the plant with masses + 10 % (its friction 80 % of the plant's).
  EXPECT_NEAR(s.nominal->bodies()[3].mass, 1.1 * s.plant->bodies()[3].mass, 1e-12);
  EXPECT_NEAR(s.nominal->friction()[0].coulomb, 0.8 * s.plant->friction()[0].coulomb, 1e-12);
}

// A small contact scenario: the two-link arm pushed into a joint wall.
const char* kContactScenario = R"(name: wall
robot: two-link-arm
chain: arm
duration: 1.2
integrator: {rel_tol: 1.0e-6, abs_tol: 1.0e-8}
reference: {type: quintic, start: [0.4, 0.0], goal: [0.4, 0.6], start_time: 0.1, duration: 0.6}
controller: {type: pd-gravity, kp: 200, kd: 20}
events:
  - {type: joint-contact, joint: joint2, position: 0.3, side: upper, stiffness: 2000, damping: 5}
observers:
  - {kind: first-order}
  - {kind: eq18}
  - {kind: eq20, name: improved-fixed, variable_damping: false, k2: 0.02}
detection: {threshold: 0.5}
)";

TEST(ObserverScenario, ContactEventOnsetIsTheRootTime) {
  TempDir dir;
  const ObserverScenario s = load_observer_scenario(dir.write("wall.yaml", kContactScenario));
  EXPECT_EQ(s.simulation.contacts.size(), 1u);
  EXPECT_EQ(s.simulation.contacts[0].joint, 1);
  const ObserverScenarioResult r = run_observer_scenario(s);
  EXPECT_FALSE(r.calibration.ran);  // fixed thresholds
  ASSERT_FALSE(r.run.discontinuities.empty());
  for (const ObserverMetrics& m : r.observers) {
    SCOPED_TRACE(m.label);
    ASSERT_EQ(m.events.size(), 1u);
    const ObserverEventMetrics& e = m.events[0];
    EXPECT_EQ(e.onset, r.run.discontinuities[0]);
    EXPECT_EQ(e.joint, 1);
    EXPECT_LT(e.reference_torque, 0.0);  // the wall pushes back
    EXPECT_TRUE(e.detected);
    EXPECT_EQ(e.isolated_link, "link2");
    EXPECT_LT(e.detection_delay, 0.05);
    EXPECT_NEAR(m.threshold[0], 0.5, 0.0);
  }
}

// A reference from samples (the `trajcal traj` CSV layout: t, the axes, d_ velocities).
TEST(ObserverScenario, CsvReferenceIsTracked) {
  TempDir dir;
  std::string csv = "t,joint1,joint2,d_joint1,d_joint2\n";
  for (int k = 0; k <= 100; ++k) {
    const double t = 0.01 * k, s = std::sin(M_PI * t), c = std::cos(M_PI * t);
    char row[160];
    std::snprintf(row, sizeof row, "%.6f,%.9f,%.9f,%.9f,%.9f\n", t, 0.4 + 0.2 * s, 0.3 * s,
                  0.2 * M_PI * c, 0.3 * M_PI * c);
    csv += row;
  }
  dir.write("ref.csv", csv);
  std::string text = kContactScenario;
  const std::string from =
      "reference: {type: quintic, start: [0.4, 0.0], goal: [0.4, 0.6], start_time: 0.1, "
      "duration: 0.6}";
  ASSERT_NE(text.find(from), std::string::npos);
  text.replace(text.find(from), from.size(), "reference: {type: csv, file: ref.csv}");
  text.replace(text.find("events:"), std::string("events:").size(), "unused_events:");
  text.erase(text.find("unused_events:"), text.find("observers:") - text.find("unused_events:"));
  ObserverScenario s = load_observer_scenario(dir.write("csv.yaml", text));
  ASSERT_EQ(s.simulation.reference.kind, ReferenceKind::Samples);
  EXPECT_EQ(s.simulation.reference.times.size(), 101u);
  EXPECT_EQ(s.simulation.reference.velocities.cols(), 101);
  s.simulation.duration = 1.0;
  const ObserverScenarioResult r = run_observer_scenario(s);
  Eigen::VectorXd q(2), qd(2), qdd(2);
  for (double t : {0.25, 0.5, 0.75}) {
    s.simulation.reference.evaluate(t, q, qd, qdd);
    const long k = std::lround(t / 1e-3);
    EXPECT_LT((r.run.q.col(k) - q).cwiseAbs().maxCoeff(), 0.02) << "t = " << t;
  }
  // A column missing from the file: named, with the line of the reference.
  dir.write("ref.csv", "t,joint1,other\n0,0,0\n1,1,1\n");
  const std::string message =
      error_message_of([&] { load_observer_scenario(dir.path().string() + "/csv.yaml"); });
  EXPECT_NE(message.find("no column 'joint2'"), std::string::npos) << message;
  EXPECT_TRUE(has_file_line(message, dir.path().string() + "/csv.yaml")) << message;
}

// ---- metrics on synthetic data --------------------------------------------------------------

TEST(ObserverScenario, MetricsOnASyntheticResidual) {
  TempDir dir;
  ObserverScenario s = load_observer_scenario(dir.write("wall.yaml", kContactScenario));
  // Replace the events by one torque step of 4 N m on joint 1 at 0.1 s, lasting 0.2 s.
  s.simulation.contacts.clear();
  s.simulation.torque_events = {{0, 0.1, 0.2, 4.0}};
  s.events = {{"step", false, 0, 0.1, 0.3}};
  s.simulation.observers.resize(1);
  s.observer_labels = {"obs"};
  const double T = 1e-3;
  const long N = 400;
  ObserverSimulationResult run;
  run.t.resize(N);
  run.tau_ext.setZero(2, N);
  run.r_discrete.assign(1, Eigen::MatrixXd::Zero(2, N));
  for (long k = 0; k < N; ++k) {
    run.t[k] = k * T;
    const double t = run.t[k] - 0.1;
    const bool on = k >= 100 && k < 300;
    run.tau_ext(0, k) = on ? 4.0 : 0.0;
    // an offset of 0.2 N m, then a damped oscillation settling to 4 N m
    double r = 0.2;
    if (on) r += 4.0 * (1.0 - std::exp(-100 * t) * std::cos(50 * t));
    run.r_discrete[0](0, k) = r;
    run.r_discrete[0](1, k) = on ? 0.3 : 0.0;  // some coupling into joint 2
  }
  const std::vector<Eigen::VectorXd> thr = {Eigen::Vector2d(1.0, 0.5)};
  const std::vector<ObserverMetrics> m = observer_event_metrics(s, run, thr);
  ASSERT_EQ(m.size(), 1u);
  ASSERT_EQ(m[0].events.size(), 1u);
  const ObserverEventMetrics& e = m[0].events[0];
  EXPECT_DOUBLE_EQ(e.onset, 0.1);
  EXPECT_EQ(e.joint, 0);
  EXPECT_DOUBLE_EQ(e.reference_torque, 4.0);
  EXPECT_NEAR(e.residual_offset, 0.2, 1e-12);
  // First sample with r - 0.2 > 0.8: 4 (1 - e^{-100t} cos 50t) > 0.8 at t ~ 2.2 ms -> 3 ms.
  ASSERT_TRUE(e.detected);
  EXPECT_NEAR(e.detection_delay, 0.003, 1e-12);
  EXPECT_EQ(e.isolated_joint, 0);
  // The peak of -e^{-100t} cos(50t) beyond 1: the analytic maximum of the overshoot.
  double peak = 0;
  for (double t = 0; t < 0.2; t += 1e-3)
    peak = std::max(peak, -std::exp(-100 * t) * std::cos(50 * t));
  EXPECT_NEAR(e.peak_overshoot, 100 * peak, 1e-9);
  // Settled (within 5 % of 4 N m from the offset) once e^{-100t} |cos 50t| < 0.05.
  long last_out = -1;
  for (long k = 100; k < 300; ++k) {
    const double t = (k - 100) * T;
    if (4.0 * std::abs(std::exp(-100 * t) * std::cos(50 * t)) > 0.2) last_out = k;
  }
  EXPECT_NEAR(e.settling_time, (last_out + 1 - 100) * T, 1e-12);
  EXPECT_NEAR(e.steady_state_error, 0.2, 1e-6);
  EXPECT_EQ(m[0].alarms_before_first_event, 0);
}

// ---- outputs ------------------------------------------------------------------------------------

TEST(ObserverScenario, JsonAndCsv) {
  TempDir dir;
  ObserverScenario s = load_observer_scenario(dir.write("wall.yaml", kContactScenario));
  s.simulation.duration = 0.5;
  const ObserverScenarioResult r = run_observer_scenario(s);
  const nlohmann::json j = observer_scenario_json(s, r);
  EXPECT_EQ(j["scenario"], "wall");
  EXPECT_EQ(j["joints"].size(), 2u);
  ASSERT_EQ(j["observers"].size(), 3u);
  EXPECT_EQ(j["observers"][2]["name"], "improved-fixed");
  EXPECT_EQ(j["observers"][2]["kind"], "improved");
  EXPECT_TRUE(j["observers"][0]["events"][0].contains("detection_delay_s"));
  EXPECT_GT(j["simulation"]["real_time_factor"].get<double>(), 0.0);
  EXPECT_TRUE(j["false_alarm_run"].is_null());

  const std::string csv = (dir.path() / "r.csv").string();
  write_observer_residual_csv(s, r, csv);
  EXPECT_FALSE(fs::exists(csv + ".part"));
  std::ifstream in(csv);
  std::string header;
  std::getline(in, header);
  EXPECT_EQ(header.rfind("t,q_joint1,q_joint2,qd_joint1", 0), 0u) << header;
  EXPECT_NE(header.find(",r_first-order_joint2,"), std::string::npos);
  EXPECT_NE(header.find(",rc_improved-fixed_joint2"), std::string::npos);
  long rows = 0;
  std::string line;
  while (std::getline(in, line)) ++rows;
  EXPECT_EQ(rows, r.run.t.size());
  EXPECT_THROW(write_observer_residual_csv(s, r, (dir.path() / "no/such/dir.csv").string()), Error);
}

// ---- loader errors ------------------------------------------------------------------------------

struct BadCase {
  const char* label;
  std::string from, to;  // replace in kContactScenario
  const char* needle;
};

TEST(ObserverScenario, LoaderErrorsNameFileLineAndField) {
  const std::vector<BadCase> cases = {
      {"unknown_root_key", "duration: 1.2", "duration: 1.2\nspeed: 3", "unknown key 'speed'"},
      {"unknown_nested_key", "kp: 200, kd: 20", "kp: 200, kd: 20, ki: 3", "unknown key 'ki'"},
      {"missing_duration", "duration: 1.2\n", "", "duration is missing"},
      {"nan", "duration: 1.2", "duration: .nan", "duration is not finite"},
      {"not_a_number", "duration: 1.2", "duration: long", "duration must be a number"},
      {"wrong_joint_count", "kp: 200", "kp: [1, 2, 3]", "controller.kp has 3 values"},
      {"reference_count", "start: [0.4, 0.0]", "start: [0.4]", "reference.start has 1 values"},
      {"unknown_kind", "{kind: eq18}", "{kind: eq99}", "observers[1].kind"},
      {"bad_gain", "{kind: first-order}", "{kind: first-order, gain_k: -1}", "gain_k"},
      {"duplicate_name", "{kind: eq18}", "{kind: first-order}", "a second observer named"},
      {"unknown_joint", "joint: joint2", "joint: elbow", "no joint 'elbow'"},
      {"joint_number", "joint: joint2", "joint: 3", "joint number 3 outside 1..2"},
      {"bad_side", "side: upper", "side: up", "side must be upper"},
      {"unknown_event", "type: joint-contact", "type: bump", "unknown 'bump'"},
      {"unknown_robot", "robot: two-link-arm", "robot: no-such-arm", "no-such-arm"},
      {"unknown_chain", "chain: arm", "chain: leg", "chain:"},
      {"negative_noise", "observers:", "sensors: {torque_noise: -0.1}\nobservers:",
       "sensors.torque_noise must be >= 0"},
      {"controller_kind", "type: pd-gravity", "type: pid", "controller.type"},
      {"controller_timing", "type: pd-gravity", "type: pd-gravity, timing: analog",
       "controller.timing"},
      {"event_after_end", "events:\n",
       "events:\n  - {type: torque, joint: 1, start: 5, torque: 1}\n", "not before the end"},
      {"continuous_rk4", "detection: {threshold: 0.5}",
       "detection: {threshold: 0.5, signal: continuous}\nfalse_alarm: {duration: 10}",
       "continuous detection needs integrator: cvode"},
      {"not_a_mapping", "controller: {type: pd-gravity, kp: 200, kd: 20}", "controller: [1, 2]",
       "controller must be a mapping"},
  };
  TempDir dir;
  for (const BadCase& c : cases) {
    SCOPED_TRACE(c.label);
    std::string text = kContactScenario;
    const size_t at = text.find(c.from);
    ASSERT_NE(at, std::string::npos);
    text.replace(at, c.from.size(), c.to);
    const std::string file = dir.write(std::string(c.label) + ".yaml", text);
    const std::string message = error_message_of([&] { load_observer_scenario(file); });
    EXPECT_NE(message.find(c.needle), std::string::npos) << message;
    EXPECT_TRUE(has_file_line(message, file)) << message;
  }
  EXPECT_NE(error_message_of([&] {
              load_observer_scenario(dir.path().string() + "/none.yaml");
            }).find("no such scenario file"),
            std::string::npos);
  const std::string broken = dir.write("broken.yaml", "name: [unclosed\n");
  EXPECT_TRUE(has_file_line(error_message_of([&] { load_observer_scenario(broken); }), broken));
}

}  // namespace
}  // namespace trajcal::test
