// Parallel continuum robot benchmarks (DESIGN.md "PCR constant-curvature model"), beside the
// thesis's published per-iteration times (Python on an i7-10700, measured on hardware):
//   differential CC update   DifferentialCcController::update        thesis 364.5 us, target <= 2
//   us prismatic PID update     PrismaticPidController::update          thesis  25.4 us, target <=
//   0.2 us rod solve, warm          PcrRodModel::solve of the whole 2-arm PCR after a 1 ms step of
//   a
//                            motion, warm-started; the simulator's fixed-step RK4 path and the
//                            CVODE reference                         target <= 200 us
//   model-based update       PcrModelBasedController::update (one warm rod-model IK per tick)
//   CC IK (Ceres)            solve_pcr_cc_ik, cold, the thesis's fsolve step
// Inputs cycle over points of the thesis's circle and motor angles along a slow sinusoid, so the
// branch predictor sees real variety. A summary prints ours beside the thesis with the ratio;
// timing never fails the process. The closed-loop accuracy table is `trajcal pcr track`.
#include <benchmark/benchmark.h>

#include <cmath>
#include <cstdio>
#include <memory>
#include <vector>

#include "benches/bench_support.hpp"
#include "planners/pcr_control.hpp"
#include "planners/pcr_reference.hpp"
#include "planners/pcr_sim.hpp"
#include "problems/robot.hpp"
#include "solvers/pcr_cc_ik.hpp"
#include "solvers/pcr_rod.hpp"

namespace {

using trajcal::PcrArmVector;

struct Fixture {
  std::unique_ptr<trajcal::PcrModel> model;
  std::vector<Eigen::Vector2d> ee, goal;  // measured EE and goal pairs
  std::vector<PcrArmVector> kappa;        // CC curvatures of the EE points
  std::vector<PcrArmVector> motion;       // motor angles along a motion, 1 ms apart
};
std::unique_ptr<Fixture> g;

void setup() {
  g = std::make_unique<Fixture>();
  g->model = std::make_unique<trajcal::PcrModel>(trajcal::load_pcr("pcr"));
  const trajcal::PcrReference circle =
      trajcal::make_pcr_reference(trajcal::PcrReferenceKind::Circle);
  const size_t n = circle.waypoints.size();
  for (size_t k = 0; k < n; ++k) {
    const Eigen::Vector2d ee = circle.waypoints[k];
    g->ee.push_back(ee);
    g->goal.push_back(circle.waypoints[(k + 3) % n]);
    const trajcal::PcrIkResult ik = trajcal::solve_pcr_cc_ik(*g->model, ee);
    g->kappa.push_back(ik.kappa);
  }
  // A motion through the workspace: motor angles of the circle, interpolated at 1 ms while the
  // circle takes 10 s (the speed of the thesis's references).
  for (int t = 0; t < 10000; ++t) {
    const double s = t / 10000.0 * (n - 1);
    const size_t i = static_cast<size_t>(s);
    const double f = s - i;
    const PcrArmVector k = (1 - f) * g->kappa[i] + f * g->kappa[std::min(i + 1, n - 1)];
    PcrArmVector q(2);
    for (int a = 0; a < 2; ++a) q[a] = g->model->motor_angle(k[a]);
    g->motion.push_back(q);
  }
}

void BM_DifferentialCcUpdate(benchmark::State& state) {
  trajcal::DifferentialCcController cc(*g->model);
  size_t k = 0;
  for (auto _ : state) {
    const auto& r = cc.update(g->ee[k], g->goal[k], g->kappa[k], 1e-3);
    benchmark::DoNotOptimize(r.q_dot.data());
    k = (k + 1) % g->ee.size();
  }
}
BENCHMARK(BM_DifferentialCcUpdate);

void BM_PrismaticPidUpdate(benchmark::State& state) {
  trajcal::PrismaticPidController pid(*g->model);
  size_t k = 0;
  for (auto _ : state) {
    const auto& r = pid.update(g->ee[k], g->goal[k], g->kappa[k], 1e-3);
    benchmark::DoNotOptimize(r.q_dot.data());
    k = (k + 1) % g->ee.size();
  }
}
BENCHMARK(BM_PrismaticPidUpdate);

void rod_warm(benchmark::State& state, trajcal::PcrRodOptions options) {
  trajcal::PcrRodModel rod(*g->model, options);
  trajcal::PcrRodLoads loads;
  loads.ee_force = Eigen::Vector2d(0.05, -0.02);  // a small EE load: the arms are not arcs
  size_t k = 0;
  rod.solve(g->motion[0], loads);
  long failures = 0;
  for (auto _ : state) {
    const trajcal::PcrRodResult r = rod.solve(g->motion[k], loads);
    failures += !r.success();
    benchmark::DoNotOptimize(r.ee.data());
    k = (k + 1) % g->motion.size();
    if (k == 0) {
      state.PauseTiming();
      rod.solve(g->motion[0], loads);  // the motion jumps back: re-seed outside the timing
      state.ResumeTiming();
    }
  }
  if (failures) state.SkipWithError("rod solves failed");
}

void BM_RodSolveWarmFixedStep(benchmark::State& state) {
  rod_warm(state, trajcal::PcrPlantParameters().rod);  // the simulator's plant settings
}
BENCHMARK(BM_RodSolveWarmFixedStep)->Unit(benchmark::kMicrosecond);

void BM_RodSolveWarmCvode(benchmark::State& state) {
  rod_warm(state, trajcal::PcrRodOptions());  // CVODE Adams, rel 1e-10 (the reference)
}
BENCHMARK(BM_RodSolveWarmCvode)->Unit(benchmark::kMicrosecond);

void BM_ModelBasedUpdate(benchmark::State& state) {
  trajcal::PcrModelBasedController control(*g->model);
  control.reset(g->motion[0], g->ee[0]);
  const trajcal::PcrReference circle =
      trajcal::make_pcr_reference(trajcal::PcrReferenceKind::Circle);
  long k = 0;
  for (auto _ : state) {
    const double t = (k % 9800) * 1e-3;
    const auto& r = control.update(circle.at(t), k % 25 == 0, circle.at(t), 1e-3);
    benchmark::DoNotOptimize(r.position.data());
    ++k;
    if (k % 9800 == 0) {
      state.PauseTiming();
      control.reset(g->motion[0], g->ee[0]);
      state.ResumeTiming();
    }
  }
}
BENCHMARK(BM_ModelBasedUpdate)->Unit(benchmark::kMicrosecond);

void BM_CcIkCeres(benchmark::State& state) {
  size_t k = 0;
  for (auto _ : state) {
    const trajcal::PcrIkResult r = trajcal::solve_pcr_cc_ik(*g->model, g->ee[k]);
    benchmark::DoNotOptimize(r.kappa.data());
    k = (k + 1) % g->ee.size();
  }
}
BENCHMARK(BM_CcIkCeres)->Unit(benchmark::kMicrosecond);

}  // namespace

int main(int argc, char** argv) {
  setup();
  benchmark::Initialize(&argc, argv);
  trajcal::bench::CollectingReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();
  auto us = [&](const char* name) { return reporter.ns(name).value_or(NAN) * 1e-3; };
  std::printf("\nSummary (ours on this machine vs the thesis's Python on an i7-10700)\n");
  struct Row {
    const char* what;
    const char* bench;
    double thesis_us, target_us;
  };
  const Row rows[] = {
      {"differential CC update", "BM_DifferentialCcUpdate", 364.5, 2.0},
      {"prismatic PID update", "BM_PrismaticPidUpdate", 25.4, 0.2},
  };
  for (const Row& r : rows) {
    const double ours = us(r.bench);
    std::printf("  %-24s ours %8.3f us  thesis %6.1f us  speedup %8.0fx  target <= %.1f us: %s\n",
                r.what, ours, r.thesis_us, r.thesis_us / ours, r.target_us,
                ours <= r.target_us ? "PASS" : "MISS");
  }
  const double fixed = us("BM_RodSolveWarmFixedStep"), cvode = us("BM_RodSolveWarmCvode");
  std::printf(
      "  %-24s ours %8.1f us (fixed-step RK4, the simulator's plant), %.1f us (CVODE "
      "reference); target <= 200 us: %s\n",
      "rod solve, warm", fixed, cvode, fixed <= 200.0 ? "PASS" : "MISS");
  std::printf("  %-24s ours %8.1f us (one warm rod-model IK per 1 kHz tick)\n",
              "model-based update", us("BM_ModelBasedUpdate"));
  std::printf("  %-24s ours %8.1f us per solve\n", "CC IK (Ceres)", us("BM_CcIkCeres"));
  return 0;
}
