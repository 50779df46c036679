// Learned forward kinematics (calibration/learned_fk.hpp) beside the analytic FK it replaces:
//   analytic tip FK     seed-arm Chain::tip_pose (7 joints, the baseline)
//   learned FK h=3/12   LearnedFk::evaluate, pure network 4-h-3 on the wrist centre (the
//                       smallest and largest hidden size of DESIGN.md's search range)
//   hybrid FK h=12      Chain::tip_pose + the 4-12-3 residual network
//   Jacobians           MlpFk::jacobian (3 x 4) beside Chain::jacobian (6 x 7)
//   training            Levenberg-Marquardt epochs of a 4-12-3 net on 990 samples (10/weight)
// The networks are trained briefly at start-up: evaluation cost does not depend on the weights.
// Inputs cycle over 1024 random configurations; results pass through DoNotOptimize. A summary
// prints ours beside the analytic FK with the ratio; timing never fails the process.
#include <benchmark/benchmark.h>

#include <cmath>
#include <cstdio>
#include <memory>

#include "benches/bench_support.hpp"
#include "calibration/learned_fk.hpp"
#include "problems/robot.hpp"

namespace {

struct Fixture {
  trajcal::Chain chain;
  Eigen::MatrixXd Q;  // 7 x 1024
  trajcal::LearnedFk small, large, hybrid;
  Eigen::MatrixXd X_train, Y_train;  // for the training benchmark
};
std::unique_ptr<Fixture> g;

trajcal::LearnedFk train(const trajcal::Chain& chain, int hidden, const trajcal::Chain* truth) {
  trajcal::LearnedFkOptions o;
  o.hidden = hidden;
  o.samples = 10 * trajcal::MlpFk::num_weights(4, hidden, 3);
  o.test_samples = 100;
  o.validation_samples = 100;
  o.train.max_epochs = 50;
  return trajcal::learn_fk(chain, o, truth).model;
}

void setup() {
  g = std::make_unique<Fixture>();
  g->chain = trajcal::load_robot("seed-arm").resolve_chain("arm");
  g->Q = trajcal::sample_configurations(g->chain, 1024, 42);
  g->small = train(g->chain, 3, nullptr);
  g->large = train(g->chain, 12, nullptr);
  g->hybrid = train(g->chain, 12, &g->chain);  // the residual's size is what costs, not its value
  const Eigen::MatrixXd Q = trajcal::sample_configurations(g->chain, 990, 7);
  g->X_train = Q.topRows(4);
  g->Y_train.resize(3, Q.cols());
  for (Eigen::Index c = 0; c < Q.cols(); ++c)
    g->Y_train.col(c) = g->chain.tip_pose(Q.col(c)).translation();
}

void BM_AnalyticTipPose(benchmark::State& state) {
  Eigen::Index k = 0;
  for (auto _ : state) {
    const Eigen::Isometry3d T = g->chain.tip_pose(g->Q.col(k));
    benchmark::DoNotOptimize(T.translation().data());
    k = (k + 1) & 1023;
  }
}
BENCHMARK(BM_AnalyticTipPose);

void learned(benchmark::State& state, const trajcal::LearnedFk& model) {
  trajcal::LearnedFkData data(model);
  Eigen::VectorXd y(model.output_size());
  Eigen::Index k = 0;
  for (auto _ : state) {
    model.evaluate(g->Q.col(k), y, data);
    benchmark::DoNotOptimize(y.data());
    k = (k + 1) & 1023;
  }
}
void BM_LearnedFkH3(benchmark::State& state) {
  learned(state, g->small);
}
BENCHMARK(BM_LearnedFkH3);
void BM_LearnedFkH12(benchmark::State& state) {
  learned(state, g->large);
}
BENCHMARK(BM_LearnedFkH12);
void BM_HybridFkH12(benchmark::State& state) {
  learned(state, g->hybrid);
}
BENCHMARK(BM_HybridFkH12);

void BM_MlpJacobianH12(benchmark::State& state) {
  const trajcal::MlpFk& net = g->large.net;
  trajcal::MlpFkData data(net);
  Eigen::VectorXd x(4), y(3);
  Eigen::MatrixXd J(3, 4);
  Eigen::Index k = 0;
  for (auto _ : state) {
    x = g->Q.col(k).head(4);
    net.jacobian(x, y, J, data);
    benchmark::DoNotOptimize(J.data());
    k = (k + 1) & 1023;
  }
}
BENCHMARK(BM_MlpJacobianH12);

void BM_AnalyticJacobian(benchmark::State& state) {
  trajcal::ChainData data(g->chain);
  Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, g->chain.dof());
  Eigen::Index k = 0;
  for (auto _ : state) {
    g->chain.jacobian(data, g->Q.col(k), J);
    benchmark::DoNotOptimize(J.data());
    k = (k + 1) & 1023;
  }
}
BENCHMARK(BM_AnalyticJacobian);

// 20 epochs per iteration; the summary divides.
void BM_Train20EpochsH12(benchmark::State& state) {
  trajcal::MlpTrainOptions o;
  o.max_epochs = 20;
  o.goal_mse = 0;
  for (auto _ : state) {
    trajcal::MlpFk net =
        trajcal::make_mlp(12, g->large.net.input_scale, trajcal::MinMaxScaler::fit(g->Y_train));
    const trajcal::MlpTrainResult r = trajcal::train_mlp(net, g->X_train, g->Y_train, o);
    benchmark::DoNotOptimize(r.train_mse);
  }
}
BENCHMARK(BM_Train20EpochsH12)->Unit(benchmark::kMillisecond)->Iterations(3);

}  // namespace

int main(int argc, char** argv) {
  setup();
  benchmark::Initialize(&argc, argv);
  trajcal::bench::CollectingReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  benchmark::Shutdown();
  auto ns = [&](const char* name) { return reporter.ns(name).value_or(NAN); };
  const double analytic = ns("BM_AnalyticTipPose");
  std::printf("\nSummary (seed-arm wrist centre; baseline: analytic Chain::tip_pose %.1f ns)\n",
              analytic);
  struct Row {
    const char* what;
    const char* bench;
  };
  const Row rows[] = {{"learned FK, hidden 3", "BM_LearnedFkH3"},
                      {"learned FK, hidden 12", "BM_LearnedFkH12"},
                      {"hybrid FK, hidden 12", "BM_HybridFkH12"}};
  for (const Row& r : rows) {
    const double ours = ns(r.bench);
    std::printf("  %-24s %8.1f ns  analytic %6.1f ns  ratio %5.2fx (%s)\n", r.what, ours, analytic,
                ours / analytic, ours <= analytic ? "faster" : "slower");
  }
  const double mj = ns("BM_MlpJacobianH12"), aj = ns("BM_AnalyticJacobian");
  std::printf("  %-24s %8.1f ns  Chain::jacobian %6.1f ns  ratio %5.2fx\n", "network Jacobian (12)",
              mj, aj, mj / aj);
  std::printf("  %-24s %8.2f ms per LM epoch (4-12-3, 990 samples, 99 weights)\n", "training",
              ns("BM_Train20EpochsH12") * 1e-6 / 20.0);
  return 0;
}
