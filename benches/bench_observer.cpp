// Collision-observer benchmarks and the targets of the observer issue, ours beside each target:
//   discrete update, 7 DOF       MomentumObserver::update per sample (each kind), and KDL's
//                                ChainExternalWrenchEstimator::JntToExtWrench beside it
//                                                                     target <= 2 us (improved)
//   2-DOF Fig. 12 scenario       examples/scenarios/two_link_collision.yaml with one simulated
//                                hour of no-collision run (RK4 plant, discrete observers):
//                                improved detection delay of the 5 N m step on joint 2
//                                                                     target <= 5 ms, 0 false
//                                                                     alarms
//                                improved overshoot against Eq. 18    target: lower (quantified)
//   7-DOF simulation speed       10 s of examples/scenarios/medarm_arm_collision.yaml, the CVODE
//                                plant + every observer (continuous ones in the BDF system, and
//                                without them)                        target >= 50x real time
//   KDL agreement                our first-order observer vs KDL's estimator on the same
//                                simulated 7-DOF data (as tests/solvers/test_observer_simulation)
// Real-time factors are given on wall time and on this thread's CPU time (the machine may be
// shared). Timing never fails the process.
#include <benchmark/benchmark.h>
#include <time.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <kdl/chainexternalwrenchestimator.hpp>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "benches/bench_support.hpp"
#include "planners/observer_scenario.hpp"
#include "problems/robot.hpp"
#include "solvers/momentum_observer.hpp"
#include "solvers/observer_simulation.hpp"
#include "tests/support/kdl_from_urdf.hpp"
#include "tests/support/kdl_observer_replay.hpp"
#include "tests/support/test_support.hpp"

namespace {

using namespace trajcal;

double thread_cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

struct Fixture {
  std::unique_ptr<RigidBodyModel> arm;  // medarm left arm, 7 DOF
  KDL::Chain kdl;
  std::vector<Eigen::VectorXd> q, qd, tau;  // a smooth motion, 1 ms apart
};
std::unique_ptr<Fixture> g;

void setup() {
  g = std::make_unique<Fixture>();
  const Robot robot = load_robot("medarm");
  g->arm = std::make_unique<RigidBodyModel>(*robot.model, "left_mount", "left_tool");
  g->kdl = test::kdl_dynamic_chain(test::examples_file("robots/medarm/medarm.urdf"), "left_mount",
                                   "left_tool");
  RigidBodyData data(*g->arm);
  const int n = g->arm->dof();
  Eigen::VectorXd q(n), qd(n), qdd(n), tau(n);
  for (int k = 0; k < 4096; ++k) {
    const double t = 1e-3 * k;
    for (int i = 0; i < n; ++i) {
      const double w = 2 * M_PI * (0.2 + 0.05 * i);
      q[i] = 0.3 * std::sin(w * t + i);
      qd[i] = 0.3 * w * std::cos(w * t + i);
      qdd[i] = -0.3 * w * w * std::sin(w * t + i);
    }
    inverse_dynamics(*g->arm, data, q, qd, qdd, tau);
    g->q.push_back(q);
    g->qd.push_back(qd);
    g->tau.push_back(tau);
  }
}

void observer_update(benchmark::State& state, MomentumObserverKind kind) {
  MomentumObserver observer(*g->arm, default_momentum_observer_parameters(kind));
  observer.reset(g->q[0], g->qd[0], g->tau[0]);
  size_t k = 1;
  for (auto _ : state) {
    const Eigen::VectorXd& r = observer.update(g->q[k], g->qd[k], g->tau[k], 1e-3);
    benchmark::DoNotOptimize(r.data());
    if (++k == g->q.size()) k = 1;  // a jump back: harmless for the timing
  }
}
void BM_ObserverUpdate7Dof_FirstOrder(benchmark::State& s) {
  observer_update(s, MomentumObserverKind::FirstOrder);
}
void BM_ObserverUpdate7Dof_SecondOrder(benchmark::State& s) {
  observer_update(s, MomentumObserverKind::SecondOrder);
}
void BM_ObserverUpdate7Dof_Improved(benchmark::State& s) {
  observer_update(s, MomentumObserverKind::Improved);
}

void BM_KdlExternalWrenchEstimator7Dof(benchmark::State& state) {
  const Eigen::Vector3d gv = g->arm->gravity();
  KDL::ChainExternalWrenchEstimator kdl(g->kdl, KDL::Vector(gv.x(), gv.y(), gv.z()), 1000.0, 50.0,
                                        0.0);
  const int n = g->arm->dof();
  KDL::JntArray q(n), qd(n), tau(n), r(n);
  q.data = g->q[0];
  qd.data = g->qd[0];
  kdl.setInitialMomentum(q, qd);
  KDL::Wrench wrench;
  size_t k = 1;
  for (auto _ : state) {
    q.data = g->q[k];
    qd.data = g->qd[k];
    tau.data = g->tau[k];
    kdl.JntToExtWrench(q, qd, tau, wrench);
    kdl.getEstimatedJntTorque(r);
    benchmark::DoNotOptimize(r.data.data());
    if (++k == g->q.size()) k = 1;
  }
}

BENCHMARK(BM_ObserverUpdate7Dof_FirstOrder)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_ObserverUpdate7Dof_SecondOrder)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_ObserverUpdate7Dof_Improved)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_KdlExternalWrenchEstimator7Dof)->Unit(benchmark::kNanosecond);

const ObserverEventMetrics* event_of(const ObserverScenarioResult& r, const std::string& label) {
  for (const ObserverMetrics& m : r.observers)
    if (m.label == label && !m.events.empty()) return &m.events[0];
  return nullptr;
}
const ObserverMetrics* metrics_of(const ObserverScenarioResult& r, const std::string& label) {
  for (const ObserverMetrics& m : r.observers)
    if (m.label == label) return &m;
  return nullptr;
}

void two_link_targets() {
  ObserverScenario s =
      load_observer_scenario(test::examples_file("scenarios/two_link_collision.yaml"));
  s.false_alarm.duration = 3600.0;  // one simulated hour
  std::printf(
      "\n2-DOF Fig. 12 scenario (%s): 5 N m step on joint 2 at 2 s, torque noise 0.1 N m, "
      "17-bit encoder x 100:1, masses +10 %%, friction model 80 %%\n",
      s.source.c_str());
  const auto t0 = std::chrono::steady_clock::now();
  const ObserverScenarioResult r = run_observer_scenario(s);
  std::printf(
      "  runs: calibration %.0f s + collision %.0f s (CVODE, RTF %.1fx), no-collision hour "
      "(RK4 plant, RTF %.0fx); %.1f s wall\n",
      r.calibration.duration, r.run.simulated_time_s, r.run.real_time_factor,
      r.false_alarm.real_time_factor,
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  std::printf("  %-12s %10s %14s %10s %11s %13s %10s\n", "observer", "delay [ms]", "threshold j2",
              "over [%]", "settle [s]", "false alarms", "peak/thr");
  for (const ObserverMetrics& m : r.observers) {
    const ObserverEventMetrics& e = m.events.at(0);
    std::printf("  %-12s %10.1f %12.3f Nm %10.1f %11.3f %8ld / 1 h %10.2f\n", m.label.c_str(),
                e.detection_delay * 1e3, m.threshold[1], e.peak_overshoot, e.settling_time,
                m.false_alarms, m.false_alarm_peak_ratio);
  }
  const ObserverEventMetrics* eq20 = event_of(r, "eq20");
  const ObserverEventMetrics* eq18 = event_of(r, "eq18");
  const ObserverMetrics* m20 = metrics_of(r, "eq20");
  if (eq20 && eq18 && m20) {
    const bool detect = eq20->detected && eq20->detection_delay <= 0.005 && m20->false_alarms == 0;
    std::printf(
        "Target (improved detects the 5 N m step within 5 ms, 0 false alarms in 1 h): %s "
        "(%.1f ms, %ld false alarms in %.0f s)\n",
        detect ? "PASS" : "MISS", eq20->detection_delay * 1e3, m20->false_alarms,
        r.false_alarm.duration);
    const bool lower = eq20->peak_overshoot < eq18->peak_overshoot;
    std::printf(
        "Target (improved overshoot below Eq. 18's): %s (%.1f %% vs %.1f %%: %.1f points, "
        "%.0f %% less; detection %.1f ms vs %.1f ms)\n",
        lower ? "PASS" : "MISS", eq20->peak_overshoot, eq18->peak_overshoot,
        eq18->peak_overshoot - eq20->peak_overshoot,
        100.0 * (1.0 - eq20->peak_overshoot / eq18->peak_overshoot), eq20->detection_delay * 1e3,
        eq18->detection_delay * 1e3);
  }
}

void seven_dof_speed() {
  const ObserverScenario s =
      load_observer_scenario(test::examples_file("scenarios/medarm_arm_collision.yaml"));
  std::printf("\n7-DOF simulation speed (%s, 10 s, events included)\n", s.source.c_str());
  double best_rtf = 0.0;
  for (const ControllerTiming timing : {ControllerTiming::Sampled, ControllerTiming::Continuous})
    for (const bool continuous : {true, false}) {
      ObserverSimulationParameters p = s.simulation;
      p.continuous_observers = continuous;
      p.controller.timing = timing;
      const double cpu0 = thread_cpu_seconds();
      const ObserverSimulationResult r = simulate_observers(*s.plant, *s.nominal, p);
      const double cpu = thread_cpu_seconds() - cpu0;
      if (!r.ok) {
        std::printf("  simulation failed: %s\n", r.message.c_str());
        continue;
      }
      const double rtf_cpu = r.simulated_time_s / cpu;
      best_rtf = std::max(best_rtf, rtf_cpu);
      std::printf(
          "  %-10s controller, %-48s RTF %5.1fx wall, %5.1fx CPU; %.2f steps, %.1f RHS per "
          "sample, %ld Jacobians (%ld reused), %ld error-test failures\n",
          controller_timing_name(timing),
          continuous ? "plant + 3 continuous + 3 discrete observers:"
                     : "plant + 3 discrete observers (no continuous):",
          r.real_time_factor, rtf_cpu, static_cast<double>(r.counts.steps) / r.counts.samples,
          static_cast<double>(r.counts.rhs_evaluations) / r.counts.samples,
          r.counts.jacobian_evaluations, r.counts.jacobian_reuses, r.counts.error_test_failures);
    }
  std::printf(
      "Target (10 s of the 7-DOF arm >= 50x faster than real time, CVODE): %s (best "
      "%.1fx CPU)\n",
      best_rtf >= 50 ? "PASS" : "MISS", best_rtf);
  // The fixed-step path (what the false-alarm runs use): no events, no continuous observers;
  // its accuracy against CVODE on the same event-free run.
  ObserverSimulationParameters p = s.simulation;
  p.torque_events.clear();
  p.contacts.clear();
  p.continuous_observers = false;
  const ObserverSimulationResult cv = simulate_observers(*s.plant, *s.nominal, p);
  p.integrator = PlantIntegrator::Rk4;
  const double cpu0 = thread_cpu_seconds();
  const ObserverSimulationResult rk = simulate_observers(*s.plant, *s.nominal, p);
  const double cpu = thread_cpu_seconds() - cpu0;
  if (cv.ok && rk.ok) {
    double dr = 0;
    for (size_t o = 0; o < rk.r_discrete.size(); ++o)
      dr = std::max(dr, (rk.r_discrete[o] - cv.r_discrete[o]).cwiseAbs().maxCoeff());
    std::printf(
        "  fixed-step RK4 plant (1 step per sample, no events) + 3 discrete observers: "
        "RTF %.1fx wall, %.1fx CPU; against CVODE max |q| difference %.2e rad, max |r| "
        "difference %.3f N m\n",
        rk.real_time_factor, rk.simulated_time_s / cpu, (rk.q - cv.q).cwiseAbs().maxCoeff(), dr);
  }
}

void kdl_agreement() {
  const RigidBodyModel& arm = *g->arm;
  const test::KdlComparisonScenario scenario = test::kdl_comparison_scenario();
  const double A = scenario.step;
  const ObserverSimulationResult r = simulate_observers(arm, arm, scenario.parameters);
  if (!r.ok) return;
  const Eigen::MatrixXd r_kdl =
      test::kdl_external_torque_replay(g->kdl, arm.gravity(), scenario.observer_gain, r);
  double worst = 0, settled = 0;
  for (long k = 1; k < r.t.size(); ++k) {
    const double d = (r.r_discrete[0].col(k) - r_kdl.col(k)).cwiseAbs().maxCoeff();
    worst = std::max(worst, d);
    if (r.t[k] > 0.5) settled = std::max(settled, d);
  }
  const long last = r.t.size() - 1;
  const double kdl_ss = r_kdl(3, last), ours_ss = r.r_discrete[0](3, last);
  const double bound = A * scenario.observer_gain * 1e-3 / (2 * std::exp(1.0)) + 0.03;
  std::printf(
      "\nKDL ChainExternalWrenchEstimator vs our first-order observer (K = 50/s, 7 DOF, "
      "5 N m step on joint 4, same simulated data): max |difference| %.4f N m (bound "
      "%.4f N m: the Euler-vs-exact discretisation), %.4f N m once settled; final "
      "estimate KDL %.4f, ours %.4f, true %.1f N m: %s\n",
      worst, bound, settled, kdl_ss, ours_ss, A, worst <= bound ? "AGREE" : "DIFFER");
}

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  try {
    setup();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_observer: setup failed: %s\n", e.what());
    return 1;
  }
  trajcal::bench::CollectingReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();

  std::printf("\nSummary (real time per 1 kHz sample, 7 DOF)\n");
  for (const char* name : {"BM_ObserverUpdate7Dof_FirstOrder", "BM_ObserverUpdate7Dof_SecondOrder",
                           "BM_ObserverUpdate7Dof_Improved", "BM_KdlExternalWrenchEstimator7Dof"})
    if (const auto ns = reporter.ns(name)) std::printf("  %-36s %8.1f ns\n", name + 3, *ns);
  const auto improved = reporter.ns("BM_ObserverUpdate7Dof_Improved");
  const auto kdl = reporter.ns("BM_KdlExternalWrenchEstimator7Dof");
  if (improved) {
    std::printf("Target (discrete observer update <= 2 us for 7 DOF): %s (improved %.2f us",
                *improved <= 2000 ? "PASS" : "MISS", *improved * 1e-3);
    if (kdl)
      std::printf("; KDL's first-order estimator %.2f us, %.1fx ours", *kdl * 1e-3,
                  *kdl / *improved);
    std::printf(")\n");
  }
  try {
    kdl_agreement();
    two_link_targets();
    seven_dof_speed();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_observer: %s\n", e.what());
    return 1;
  }
  return 0;
}
