// One collision check of Baxter (75 spheres, both arms) in a MotionBenchMaker bookshelf scene:
// ours against the MoveIt-style FCL baseline, on the same random configurations, in the same
// run. Needs ../shared (skips with a message otherwise).
#include <benchmark/benchmark.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <random>

#include "benches/baselines/moveit_fcl_baseline.hpp"
#include "benches/bench_support.hpp"
#include "planners/collision.hpp"
#include "problems/robot.hpp"
#include "tests/support/test_support.hpp"

namespace {

using namespace trajcal;

struct Setup {
  std::shared_ptr<const CollisionModel> cm;
  std::vector<Eigen::VectorXd> samples;
  // States along straight joint-space segments at a 0.1 rad step, in order: what a planner's
  // motion checks ask (successive states close together).
  std::vector<Eigen::VectorXd> walk;
};

const Setup* setup() {
  static std::optional<Setup> s;
  static bool tried = false;
  if (tried) return s ? &*s : nullptr;
  tried = true;
  const auto urdf = test::shared_file("robots/baxter/baxter_spherized.urdf");
  const auto srdf = test::shared_file("robots/baxter/baxter.srdf");
  const auto archive = test::shared_file("benchmarks/mbm-baxter/problems.tar.bz2");
  if (!urdf || !srdf || !archive) return nullptr;
  const std::filesystem::path dir =
      std::filesystem::temp_directory_path() / "trajcal-bench-collision";
  std::filesystem::create_directories(dir);
  const std::string file = "problems/bookshelf_tall_both_arms_medium_baxter/scene0100.yaml";
  const std::string cmd = "tar -xjf '" + *archive + "' -C '" + dir.string() + "' " + file;
  if (std::system(cmd.c_str()) != 0) return nullptr;
  Robot robot = load_robot(*urdf);
  const Srdf disabled = load_srdf_file(*srdf);
  const Scene scene = load_moveit_scene_file((dir / file).string());
  Setup out;
  out.cm = std::make_shared<CollisionModel>(robot.model, &disabled, scene);
  std::mt19937_64 rng(1);
  for (int i = 0; i < 1024; ++i)
    out.samples.push_back(
        test::random_configuration(robot.model->lower_limits(), robot.model->upper_limits(), rng));
  for (int k = 0; k + 1 < 64; ++k) {
    const Eigen::VectorXd& a = out.samples[k];
    const Eigen::VectorXd& b = out.samples[k + 1];
    const int steps = static_cast<int>(std::ceil((b - a).cwiseAbs().maxCoeff() / 0.1));
    for (int i = 0; i < steps; ++i) out.walk.push_back(a + (b - a) * (double(i) / steps));
  }
  s = std::move(out);
  return &*s;
}

void BM_CollisionCheck_Ours(benchmark::State& state) {
  const Setup* s = setup();
  if (!s) return state.SkipWithError("needs ../shared Baxter files");
  CollisionChecker checker(s->cm);
  size_t i = 0;
  int hits = 0;
  for (auto _ : state) {
    hits += checker.in_collision(s->samples[i++ & 1023]);
  }
  benchmark::DoNotOptimize(hits);
}
BENCHMARK(BM_CollisionCheck_Ours);

void BM_CollisionCheck_Ours_Walk(benchmark::State& state) {
  const Setup* s = setup();
  if (!s) return state.SkipWithError("needs ../shared Baxter files");
  CollisionChecker checker(s->cm);
  size_t i = 0;
  long long hits = 0, checks = 0;
  for (auto _ : state) {
    hits += checker.in_collision(s->walk[i++ % s->walk.size()]);
    ++checks;
  }
  state.counters["colliding"] = static_cast<double>(hits) / static_cast<double>(checks);
  state.counters["narrow_per_state"] =
      static_cast<double>(checker.counters().narrow) / static_cast<double>(checks);
}
BENCHMARK(BM_CollisionCheck_Ours_Walk);

void BM_CollisionCheck_MoveItStyleFcl_Walk(benchmark::State& state) {
  const Setup* s = setup();
  if (!s) return state.SkipWithError("needs ../shared Baxter files");
  MoveItStyleChecker checker(s->cm);
  size_t i = 0;
  int hits = 0;
  for (auto _ : state) hits += checker.in_collision(s->walk[i++ % s->walk.size()]);
  benchmark::DoNotOptimize(hits);
}
BENCHMARK(BM_CollisionCheck_MoveItStyleFcl_Walk);

void BM_CollisionCheck_MoveItStyleFcl(benchmark::State& state) {
  const Setup* s = setup();
  if (!s) return state.SkipWithError("needs ../shared Baxter files");
  MoveItStyleChecker checker(s->cm);
  size_t i = 0;
  int hits = 0;
  for (auto _ : state) {
    hits += checker.in_collision(s->samples[i++ & 1023]);
  }
  benchmark::DoNotOptimize(hits);
}
BENCHMARK(BM_CollisionCheck_MoveItStyleFcl);

void BM_Clearance_Ours(benchmark::State& state) {
  const Setup* s = setup();
  if (!s) return state.SkipWithError("needs ../shared Baxter files");
  CollisionChecker checker(s->cm);
  size_t i = 0;
  double sum = 0.0;
  for (auto _ : state) sum += checker.clearance(s->samples[i++ & 1023]);
  benchmark::DoNotOptimize(sum);
}
BENCHMARK(BM_Clearance_Ours);

}  // namespace

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  trajcal::bench::CollectingReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  const auto ours = reporter.ns("BM_CollisionCheck_Ours");
  const auto base = reporter.ns("BM_CollisionCheck_MoveItStyleFcl");
  if (ours && base)
    std::printf(
        "\nsummary: Baxter (75 spheres) in an MBM bookshelf scene, one state check:\n"
        "  ours %.0f ns vs MoveIt-style FCL %.0f ns -> %.1fx faster\n",
        *ours, *base, *base / *ours);
  const auto ours_walk = reporter.ns("BM_CollisionCheck_Ours_Walk");
  const auto base_walk = reporter.ns("BM_CollisionCheck_MoveItStyleFcl_Walk");
  if (ours_walk && base_walk)
    std::printf("  states along 0.1 rad motion-check steps: ours %.0f ns vs %.0f ns -> %.1fx\n",
                *ours_walk, *base_walk, *base_walk / *ours_walk);
  benchmark::Shutdown();
  return 0;
}
