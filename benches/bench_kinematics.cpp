// Kinematics benchmarks, trajcal beside KDL in the same binary, on the same chains:
//   tip FK 7-DOF       seed-arm Chain::tip_pose      vs KDL ChainFkSolverPos_recursive
//   all-frames FK      Chain::frames                 vs KDL JntToCart(q, std::vector<Frame>)
//   Jacobian 7-DOF     Chain::jacobian               vs KDL ChainJntToJacSolver
//   dual-arm FK        medarm DualArm::poses (15 q)  vs two KDL chain FK calls
//   (and Baxter's 14-DOF dual arm when ../shared is present)
//
// The KDL chains come from the URDFs through our own urdfdom -> KDL conversion
// (tests/support), compacted to one segment per joint (KDL's fastest form); the seed-arm's
// KDL chain is medarm's left_mount -> left_wrist, which is the same arm (checked at start-up).
// Each benchmark cycles through the same 1024 random configurations; KDL gets its JntArrays
// prepared in advance. After the run a summary prints ours / KDL / speed-up per pair and the
// target of the kinematics issue (7-DOF tip FK <= 200 ns and >= 3x faster than KDL) as
// PASS / MISS; timing never fails the process.
#include <benchmark/benchmark.h>

#include "benches/bench_support.hpp"

#include <cstdio>
#include <iostream>
#include <kdl/chainfksolverpos_recursive.hpp>
#include <kdl/chainjnttojacsolver.hpp>
#include <map>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "problems/chain.hpp"
#include "problems/robot.hpp"
#include "problems/urdf_loader.hpp"
#include "tests/support/kdl_from_urdf.hpp"
#include "tests/support/test_support.hpp"

namespace {

using trajcal::test::compact_chain;
using trajcal::test::kdl_chain;

constexpr size_t kConfigs = 1024;  // power of two: the index wraps with a mask
static_assert((kConfigs & (kConfigs - 1)) == 0);

KDL::JntArray to_jnt(const Eigen::VectorXd& q) {
  KDL::JntArray out(static_cast<unsigned>(q.size()));
  out.data = q;
  return out;
}

struct ArmCase {
  trajcal::Chain chain;
  KDL::Chain kdl;
  std::vector<Eigen::VectorXd> q;
  std::vector<KDL::JntArray> q_kdl;
};

struct DualCase {
  trajcal::DualArm dual;
  KDL::Chain kdl_left, kdl_right;
  std::vector<Eigen::VectorXd> q;  // full configuration
  std::vector<KDL::JntArray> q_left, q_right;
};

struct Fixture {
  ArmCase seed;                            // 7-DOF seed-arm
  std::optional<ArmCase> seed_urdf_chain;  // the same arm as KDL sees it straight from URDF
  DualCase medarm;
  std::optional<DualCase> baxter;  // 14-DOF, when ../shared is present
};
std::unique_ptr<Fixture> g_fixture;

DualCase make_dual(const trajcal::Model& model, const trajcal::DualArm& dual, const KDL::Tree& tree,
                   std::mt19937_64& rng) {
  DualCase d{dual,
             compact_chain(kdl_chain(tree, dual.left().base_frame(), dual.left().tip_frame())),
             compact_chain(kdl_chain(tree, dual.right().base_frame(), dual.right().tip_frame())),
             {},
             {},
             {}};
  for (size_t i = 0; i < kConfigs; ++i) {
    d.q.push_back(
        trajcal::test::random_configuration(model.lower_limits(), model.upper_limits(), rng));
    Eigen::VectorXd ql(dual.left().dof()), qr(dual.right().dof());
    dual.left().extract(d.q.back(), ql);
    dual.right().extract(d.q.back(), qr);
    d.q_left.push_back(to_jnt(ql));
    d.q_right.push_back(to_jnt(qr));
  }
  return d;
}

double max_pose_error(const Eigen::Isometry3d& a, const KDL::Frame& b) {
  const Eigen::Isometry3d B = trajcal::test::to_eigen(b);
  return std::max(trajcal::test::position_error(a, B), trajcal::test::rotation_error(a, B));
}

std::unique_ptr<Fixture> make_fixture() {
  auto f = std::make_unique<Fixture>();
  std::mt19937_64 rng(12345);

  const trajcal::Robot seed = trajcal::load_robot("seed-arm");
  const trajcal::NamedChain* arm = seed.find_chain("arm");
  if (!arm) throw std::runtime_error("seed-arm has no chain 'arm'");
  const std::string medarm_urdf = trajcal::test::examples_file("robots/medarm/medarm.urdf");
  const KDL::Tree medarm_tree = trajcal::test::kdl_tree_from_urdf_file(medarm_urdf);
  const KDL::Chain left_arm = kdl_chain(medarm_tree, "left_mount", "left_wrist");
  f->seed.chain = arm->chain;
  f->seed.kdl = compact_chain(left_arm);
  for (size_t i = 0; i < kConfigs; ++i) {
    f->seed.q.push_back(trajcal::test::random_configuration(arm->chain.lower_limits(),
                                                            arm->chain.upper_limits(), rng));
    f->seed.q_kdl.push_back(to_jnt(f->seed.q.back()));
  }
  f->seed_urdf_chain = ArmCase{arm->chain, left_arm, f->seed.q, f->seed.q_kdl};

  const trajcal::Robot medarm = trajcal::load_robot("medarm");
  if (!medarm.dual_arm) throw std::runtime_error("medarm has no dual_arm");
  f->medarm = make_dual(*medarm.model, *medarm.dual_arm, medarm_tree, rng);

  if (const auto baxter_urdf = trajcal::test::shared_file("robots/baxter/baxter.urdf")) {
    const trajcal::Model model = trajcal::load_urdf_file(*baxter_urdf);
    const trajcal::DualArm dual(model, "left", trajcal::Chain(model, "base", "left_gripper"),
                                "right", trajcal::Chain(model, "base", "right_gripper"));
    f->baxter = make_dual(model, dual, trajcal::test::kdl_tree_from_urdf_file(*baxter_urdf), rng);
  } else {
    std::cout << "../shared not found at " << trajcal::test::shared_dir()
              << "; skipping the Baxter benchmark\n";
  }

  // The comparison is only meaningful if both sides compute the same thing.
  double worst = 0;
  KDL::ChainFkSolverPos_recursive fk(f->seed.kdl), fk_urdf(left_arm);
  KDL::Frame F;
  for (size_t i = 0; i < kConfigs; ++i) {
    fk.JntToCart(f->seed.q_kdl[i], F);
    worst = std::max(worst, max_pose_error(f->seed.chain.tip_pose(f->seed.q[i]), F));
    fk_urdf.JntToCart(f->seed.q_kdl[i], F);
    worst = std::max(worst, max_pose_error(f->seed.chain.tip_pose(f->seed.q[i]), F));
  }
  for (DualCase* d : {&f->medarm, f->baxter ? &*f->baxter : nullptr}) {
    if (!d) continue;
    KDL::ChainFkSolverPos_recursive fl(d->kdl_left), fr(d->kdl_right);
    for (size_t i = 0; i < kConfigs; ++i) {
      Eigen::Isometry3d L, R;
      d->dual.poses(d->q[i], L, R);
      fl.JntToCart(d->q_left[i], F);
      worst = std::max(worst, max_pose_error(L, F));
      fr.JntToCart(d->q_right[i], F);
      worst = std::max(worst, max_pose_error(R, F));
    }
  }
  std::printf(
      "sanity: trajcal vs KDL, worst pose difference %.3g over the benchmark configurations\n",
      worst);
  if (!(worst < 1e-9))
    throw std::runtime_error("trajcal and KDL disagree; the benchmark would be meaningless");
  return f;
}

// ---------------------------------------------------------------------------------------
// 7-DOF tip FK

void BM_TipFk_Trajcal(benchmark::State& state) {
  const ArmCase& c = g_fixture->seed;
  size_t i = 0;
  for (auto _ : state) {
    Eigen::Isometry3d T = c.chain.tip_pose(c.q[i]);
    benchmark::DoNotOptimize(T);
    i = (i + 1) & (kConfigs - 1);
  }
}
void BM_TipFk_Kdl(benchmark::State& state) {
  const ArmCase& c = g_fixture->seed;
  KDL::ChainFkSolverPos_recursive fk(c.kdl);
  KDL::Frame F;
  size_t i = 0;
  for (auto _ : state) {
    fk.JntToCart(c.q_kdl[i], F);
    benchmark::DoNotOptimize(F);
    i = (i + 1) & (kConfigs - 1);
  }
}
// KDL on the chain exactly as the URDF gives it (fixed segments not folded): what a
// kdl_parser user gets.
void BM_TipFk_KdlUrdfChain(benchmark::State& state) {
  const ArmCase& c = *g_fixture->seed_urdf_chain;
  KDL::ChainFkSolverPos_recursive fk(c.kdl);
  KDL::Frame F;
  size_t i = 0;
  for (auto _ : state) {
    fk.JntToCart(c.q_kdl[i], F);
    benchmark::DoNotOptimize(F);
    i = (i + 1) & (kConfigs - 1);
  }
}

// ---------------------------------------------------------------------------------------
// All-frames FK (frame after every joint)

void BM_AllFramesFk_Trajcal(benchmark::State& state) {
  const ArmCase& c = g_fixture->seed;
  trajcal::ChainData data(c.chain);
  size_t i = 0;
  for (auto _ : state) {
    Eigen::Isometry3d T = c.chain.frames(data, c.q[i]);
    benchmark::DoNotOptimize(T);
    benchmark::DoNotOptimize(data.joint_frame.data());
    benchmark::ClobberMemory();
    i = (i + 1) & (kConfigs - 1);
  }
}
void BM_AllFramesFk_Kdl(benchmark::State& state) {
  const ArmCase& c = g_fixture->seed;
  KDL::ChainFkSolverPos_recursive fk(c.kdl);
  std::vector<KDL::Frame> frames(c.kdl.getNrOfSegments());
  size_t i = 0;
  for (auto _ : state) {
    fk.JntToCart(c.q_kdl[i], frames);
    benchmark::DoNotOptimize(frames.data());
    benchmark::ClobberMemory();
    i = (i + 1) & (kConfigs - 1);
  }
}

// ---------------------------------------------------------------------------------------
// 7-DOF tip Jacobian

void BM_Jacobian_Trajcal(benchmark::State& state) {
  const ArmCase& c = g_fixture->seed;
  trajcal::ChainData data(c.chain);
  Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, c.chain.dof());
  size_t i = 0;
  for (auto _ : state) {
    Eigen::Isometry3d T = c.chain.jacobian(data, c.q[i], J);
    benchmark::DoNotOptimize(T);
    benchmark::DoNotOptimize(J.data());
    benchmark::ClobberMemory();
    i = (i + 1) & (kConfigs - 1);
  }
}
void BM_Jacobian_Kdl(benchmark::State& state) {
  const ArmCase& c = g_fixture->seed;
  KDL::ChainJntToJacSolver solver(c.kdl);
  KDL::Jacobian J(c.kdl.getNrOfJoints());
  size_t i = 0;
  for (auto _ : state) {
    solver.JntToJac(c.q_kdl[i], J);
    benchmark::DoNotOptimize(J.data.data());
    benchmark::ClobberMemory();
    i = (i + 1) & (kConfigs - 1);
  }
}

// ---------------------------------------------------------------------------------------
// Dual-arm FK: both tool poses from one configuration vector

void dual_trajcal(benchmark::State& state, const DualCase& d) {
  Eigen::Isometry3d L, R;
  size_t i = 0;
  for (auto _ : state) {
    d.dual.poses(d.q[i], L, R);
    benchmark::DoNotOptimize(L);
    benchmark::DoNotOptimize(R);
    i = (i + 1) & (kConfigs - 1);
  }
}
void dual_kdl(benchmark::State& state, const DualCase& d) {
  KDL::ChainFkSolverPos_recursive fl(d.kdl_left), fr(d.kdl_right);
  KDL::Frame L, R;
  size_t i = 0;
  for (auto _ : state) {
    fl.JntToCart(d.q_left[i], L);
    fr.JntToCart(d.q_right[i], R);
    benchmark::DoNotOptimize(L);
    benchmark::DoNotOptimize(R);
    i = (i + 1) & (kConfigs - 1);
  }
}
void BM_DualArmFk_Trajcal(benchmark::State& state) {
  dual_trajcal(state, g_fixture->medarm);
}
void BM_DualArmFk_Kdl(benchmark::State& state) {
  dual_kdl(state, g_fixture->medarm);
}
void BM_BaxterDualArmFk_Trajcal(benchmark::State& state) {
  if (!g_fixture->baxter) return state.SkipWithError("../shared/robots/baxter not found");
  dual_trajcal(state, *g_fixture->baxter);
}
void BM_BaxterDualArmFk_Kdl(benchmark::State& state) {
  if (!g_fixture->baxter) return state.SkipWithError("../shared/robots/baxter not found");
  dual_kdl(state, *g_fixture->baxter);
}

// ---------------------------------------------------------------------------------------

using trajcal::bench::CollectingReporter;

}  // namespace

BENCHMARK(BM_TipFk_Trajcal)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_TipFk_Kdl)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_TipFk_KdlUrdfChain)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_AllFramesFk_Trajcal)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_AllFramesFk_Kdl)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_Jacobian_Trajcal)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_Jacobian_Kdl)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_DualArmFk_Trajcal)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_DualArmFk_Kdl)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_BaxterDualArmFk_Trajcal)->Unit(benchmark::kNanosecond);
BENCHMARK(BM_BaxterDualArmFk_Kdl)->Unit(benchmark::kNanosecond);

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  try {
    g_fixture = make_fixture();
  } catch (const std::exception& e) {
    std::cerr << "bench_kinematics: setup failed: " << e.what() << "\n";
    return 1;
  }
  CollectingReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();

  struct Pair {
    const char* label;
    const char* ours;
    const char* kdl;
  };
  const Pair pairs[] = {
      {"tip FK 7-DOF", "BM_TipFk_Trajcal", "BM_TipFk_Kdl"},
      {"tip FK 7-DOF (KDL on the raw URDF chain)", "BM_TipFk_Trajcal", "BM_TipFk_KdlUrdfChain"},
      {"all-frames FK 7-DOF", "BM_AllFramesFk_Trajcal", "BM_AllFramesFk_Kdl"},
      {"Jacobian 7-DOF", "BM_Jacobian_Trajcal", "BM_Jacobian_Kdl"},
      {"dual-arm FK medarm (2 x 8 joints, 15 q)", "BM_DualArmFk_Trajcal", "BM_DualArmFk_Kdl"},
      {"dual-arm FK Baxter (2 x 7 joints, 14 q)", "BM_BaxterDualArmFk_Trajcal",
       "BM_BaxterDualArmFk_Kdl"},
  };
  std::printf("\nSummary (real time per call; speed-up = KDL / trajcal)\n");
  for (const Pair& p : pairs) {
    const auto ours = reporter.ns(p.ours), kdl = reporter.ns(p.kdl);
    if (!ours || !kdl) continue;  // filtered out or skipped
    std::printf("  %s: trajcal %.1f ns, KDL %.1f ns, speed-up %.1fx\n", p.label, *ours, *kdl,
                *kdl / *ours);
  }
  const auto ours = reporter.ns("BM_TipFk_Trajcal"), kdl = reporter.ns("BM_TipFk_Kdl");
  if (ours && kdl) {
    const bool fast = *ours <= 200.0, faster = *kdl / *ours >= 3.0;
    std::printf(
        "\nTarget (7-DOF tip FK <= 200 ns and >= 3x faster than KDL): %s (%.1f ns %s 200 ns, %.1fx "
        "%s 3x)\n",
        fast && faster ? "PASS" : "MISS", *ours, fast ? "<=" : ">", *kdl / *ours,
        faster ? ">=" : "<");
  }
  return 0;
}
