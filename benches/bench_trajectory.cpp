// Trajectory benchmarks (planners/feedrate.hpp, DESIGN.md "NURBS trajectory"):
//   interpolation step 14-D   NurbsInterpolator::step on a 14-joint (dual-arm) NURBS curve:
//                             the part that runs at 1 kHz online (target <= 1 µs per step)
//   plan 100 waypoints 14-D   fit_nurbs + plan_trajectory (look-ahead, S-curve profile,
//                             interpolation of every 1 ms sample, verification)
//   duration vs trapezoid     the planned duration beside a trapezoidal-velocity baseline on
//                             the same waypoints and the same per-axis v / a limits
//
// Baseline (deliberately simple and stated): straight-line segments between consecutive
// waypoints, stopping at every waypoint; on each segment every axis runs a trapezoidal
// velocity profile (|v_i| <= v_i, |a_i| <= a_i, unlimited jerk) and the segment time is the
// slowest axis's, i.e. t_seg = max_i (d_i >= v_i²/a_i ? d_i/v_i + v_i/a_i : 2 sqrt(d_i/a_i)).
// Our plan additionally bounds jerk (|x⃛_i| <= j_i), the 1e-5 rad chord error and passes
// through the waypoints on a C² curve without stopping.
//
// The 14-D path is a seeded random walk in joint space (100 waypoints, steps of 0.05..0.25
// rad per joint). After the run a summary prints the step cost with the target as PASS / MISS,
// the planning time, both durations and their ratio; timing never fails the process.
#include <benchmark/benchmark.h>

#include "benches/bench_support.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <map>
#include <memory>
#include <optional>
#include <random>
#include <string>

#include "planners/feedrate.hpp"
#include "planners/nurbs.hpp"

namespace {

constexpr int kDim = 14;

struct PathCase {
  Eigen::MatrixXd waypoints;  // 14 x 100
  trajcal::NurbsCurve curve;
  trajcal::TrajectoryResult plan;
  double trapezoid_duration = 0.0;
};

struct Fixture {
  trajcal::FeedrateParams params;
  PathCase walk;    // random walk: a sharp 14-D corner at every waypoint (worst case)
  PathCase smooth;  // a smooth joint motion (sum of sinusoids) sampled at 100 waypoints
};
std::unique_ptr<Fixture> g_fixture;

double trapezoid_time(double d, double v, double a) {
  d = std::abs(d);
  return d >= v * v / a ? d / v + v / a : 2.0 * std::sqrt(d / a);
}

double trapezoid_duration(const Eigen::MatrixXd& W, const trajcal::FeedrateParams& P) {
  double total = 0.0;
  for (int j = 0; j + 1 < W.cols(); ++j) {
    double seg = 0.0;
    for (int i = 0; i < W.rows(); ++i)
      seg = std::max(
          seg, trapezoid_time(W(i, j + 1) - W(i, j), P.axis_velocity[i], P.axis_acceleration[i]));
    total += seg;
  }
  return total;
}

void plan_case(PathCase& c, const trajcal::FeedrateParams& P, const char* label) {
  c.curve = trajcal::fit_nurbs(c.waypoints).curve;
  c.plan = trajcal::plan_trajectory(c.curve, P);
  if (c.plan.status != trajcal::TrajectoryStatus::Success)
    throw std::runtime_error(std::string("plan_trajectory failed: ") + c.plan.message);
  c.trapezoid_duration = trapezoid_duration(c.waypoints, P);
  const trajcal::TrajectoryResult& r = c.plan;
  double margin_v = 0, margin_a = 0, margin_j = 0;
  for (int i = 0; i < kDim; ++i) {
    margin_v = std::max(margin_v, r.max_velocity[i] / P.axis_velocity[i]);
    margin_a = std::max(margin_a, r.max_acceleration[i] / P.axis_acceleration[i]);
    margin_j = std::max(margin_j, r.max_jerk[i] / P.axis_jerk[i]);
  }
  std::printf(
      "plan %s: %zu samples, duration %.3f s (trapezoid %.3f s), path %.3f rad, %d corners, "
      "max feed fluctuation %.3g, max chord error %.3g rad, planning %.1f ms, worst limit use "
      "v %.4f a %.4f j %.4f\n",
      label, r.samples.size(), r.duration, c.trapezoid_duration, r.path_length, r.corners,
      r.max_feed_fluctuation, r.max_chord_error, r.planning_time_us * 1e-3, margin_v, margin_a,
      margin_j);
}

std::unique_ptr<Fixture> make_fixture() {
  auto f = std::make_unique<Fixture>();
  trajcal::FeedrateParams& P = f->params;
  P.sample_period = 1e-3;
  P.max_feed = 1e3;  // path limits out of the way: the per-axis limits decide
  P.max_path_acceleration = 1e4;
  P.max_path_jerk = 1e6;
  P.chord_tolerance = 1e-5;                                    // rad
  P.axis_velocity = Eigen::VectorXd::Constant(kDim, 1.5);      // rad/s
  P.axis_acceleration = Eigen::VectorXd::Constant(kDim, 5.0);  // rad/s²
  P.axis_jerk = Eigen::VectorXd::Constant(kDim, 50.0);         // rad/s³
  for (int i = 7; i < kDim; ++i) P.axis_velocity[i] = 2.0;     // wrist-side joints faster

  std::mt19937_64 rng(2024);
  std::uniform_real_distribution<double> step(0.05, 0.25), sign(-1.0, 1.0), phase(0.0, 6.283);
  Eigen::MatrixXd& W = f->walk.waypoints;
  W.resize(kDim, 100);
  W.col(0).setZero();
  for (int j = 1; j < 100; ++j)
    for (int i = 0; i < kDim; ++i) W(i, j) = W(i, j - 1) + (sign(rng) < 0 ? -1.0 : 1.0) * step(rng);
  Eigen::MatrixXd& S = f->smooth.waypoints;
  S.resize(kDim, 100);
  for (int i = 0; i < kDim; ++i) {
    const double p1 = phase(rng), p2 = phase(rng), p3 = phase(rng);
    for (int j = 0; j < 100; ++j) {
      const double x = 6.283 * j / 99.0;
      S(i, j) = 0.8 * std::sin(x + p1) + 0.4 * std::sin(2 * x + p2) + 0.2 * std::sin(3 * x + p3);
    }
  }
  plan_case(f->walk, P, "random walk");
  plan_case(f->smooth, P, "smooth");
  return f;
}

// ---------------------------------------------------------------------------------------

void BM_InterpolationStep14D(benchmark::State& state) {
  const Fixture& f = *g_fixture;
  trajcal::NurbsInterpolator ip(f.walk.curve, f.walk.plan.profile, f.params.sample_period);
  trajcal::TrajectorySample s;
  ip.step(s);
  for (auto _ : state) {
    if (!ip.step(s)) {
      ip.reset();
      ip.step(s);
    }
    benchmark::DoNotOptimize(s.position.data());
    benchmark::ClobberMemory();
  }
}

void BM_Plan100Waypoints14D(benchmark::State& state) {
  const Fixture& f = *g_fixture;
  double samples = 0;
  for (auto _ : state) {
    const trajcal::NurbsCurve c = trajcal::fit_nurbs(f.walk.waypoints).curve;
    trajcal::TrajectoryResult r = trajcal::plan_trajectory(c, f.params);
    samples = static_cast<double>(r.samples.size());
    benchmark::DoNotOptimize(r.samples.data());
  }
  state.counters["samples"] = samples;
}

void BM_DurationVsTrapezoid(benchmark::State& state) {
  const Fixture& f = *g_fixture;
  for (auto _ : state) {
    double d = trapezoid_duration(f.walk.waypoints, f.params);
    benchmark::DoNotOptimize(d);
  }
  state.counters["walk_ratio"] = f.walk.plan.duration / f.walk.trapezoid_duration;
  state.counters["smooth_ratio"] = f.smooth.plan.duration / f.smooth.trapezoid_duration;
}

using trajcal::bench::CollectingReporter;

}  // namespace

BENCHMARK(BM_InterpolationStep14D)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_Plan100Waypoints14D)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_DurationVsTrapezoid)->Unit(benchmark::kNanosecond);

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  try {
    g_fixture = make_fixture();
  } catch (const std::exception& e) {
    std::cerr << "bench_trajectory: setup failed: " << e.what() << "\n";
    return 1;
  }
  CollectingReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();

  const Fixture& f = *g_fixture;
  std::printf("\nSummary\n");
  const auto step = reporter.ns("BM_InterpolationStep14D");
  if (step) std::printf("  interpolation step 14-D: %.1f ns per 1 kHz step\n", *step);
  if (const auto plan = reporter.ns("BM_Plan100Waypoints14D"))
    std::printf("  plan 100 waypoints 14-D, random walk (fit + plan, %zu samples): %.2f ms\n",
                f.walk.plan.samples.size(), *plan * 1e-6);
  for (const auto& [label, c] :
       {std::pair<const char*, const PathCase*>{"random walk", &f.walk}, {"smooth", &f.smooth}})
    std::printf(
        "  duration %s: ours %.3f s, trapezoid baseline (stop at every waypoint) %.3f s, "
        "ratio ours/baseline %.3f\n",
        label, c->plan.duration, c->trapezoid_duration, c->plan.duration / c->trapezoid_duration);
  if (step) {
    const bool fast = *step <= 1000.0;
    std::printf("\nTarget (14-D interpolation step <= 1 us): %s (%.1f ns %s 1000 ns)\n",
                fast ? "PASS" : "MISS", *step, fast ? "<=" : ">");
  }
  return 0;
}
