// Learned forward kinematics (calibration/learned_fk.hpp): the network's Jacobians against
// finite differences, normalisation, LM training to the goal MSE, the hidden-size search range,
// seed-arm wrist accuracy, JSON round trip, the hybrid on a perturbed seed-arm, option errors,
// allocation-free evaluation. Nets and sample counts are small so the file runs in seconds.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "calibration/learned_fk.hpp"
#include "problems/dh.hpp"
#include "problems/error.hpp"
#include "problems/robot.hpp"
#include "tests/support/allocation_counter.hpp"

namespace {

using namespace trajcal;

constexpr double kDeg = M_PI / 180.0;

// seed-arm's DH table (examples/robots/seed-arm.yaml), optionally with realistic errors on the
// rows that move the wrist centre: 0.5-1 mm lengths, 0.1-0.4 deg angles and joint offsets.
DhTable seed_arm_table(bool perturbed) {
  struct Row {
    double theta_deg, d, a, alpha_deg, limit_deg;
  };
  const Row nominal[7] = {{90, 0.34, 0, 90, 170}, {0, 0, 0, -90, 120},   {0, 0.4, 0, 90, 170},
                          {90, 0, 0, 90, 120},    {0, 0.4, 0, -90, 170}, {0, 0, 0, 90, 120},
                          {0, 0, 0, 0, 175}};
  const Row error[7] = {{0.3, 0.0008, 0.0005, 0.2, 0},
                        {-0.2, 0.0005, -0.0007, 0.1, 0},
                        {0.25, -0.001, 0.0006, -0.15, 0},
                        {-0.4, 0.0006, 0.0009, 0.3, 0},
                        {0.1, 0.001, 0, -0.2, 0},
                        {0, 0, 0, 0.1, 0},
                        {0, 0, 0, 0, 0}};
  DhTable t;
  t.name = perturbed ? "seed-arm-perturbed" : "seed-arm";
  for (int i = 0; i < 7; ++i) {
    const double s = perturbed ? 1.0 : 0.0;
    DhRow r;
    r.joint_name = "joint" + std::to_string(i + 1);
    r.link_name = "link" + std::to_string(i + 1);
    r.theta = (nominal[i].theta_deg + s * error[i].theta_deg) * kDeg;
    r.d = nominal[i].d + s * error[i].d;
    r.a = nominal[i].a + s * error[i].a;
    r.alpha = (nominal[i].alpha_deg + s * error[i].alpha_deg) * kDeg;
    r.limits.lower = -nominal[i].limit_deg * kDeg;
    r.limits.upper = nominal[i].limit_deg * kDeg;
    t.rows.push_back(r);
  }
  return t;
}

Chain seed_arm() {
  return load_robot("seed-arm").resolve_chain("arm");
}

MinMaxScaler box(int n, double lo, double hi) {
  return MinMaxScaler::from_range(Eigen::VectorXd::Constant(n, lo),
                                  Eigen::VectorXd::Constant(n, hi));
}

MlpFk random_net(int in, int h, int out, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Eigen::VectorXd lo(in), hi(in), ylo(out), yhi(out);
  for (int i = 0; i < in; ++i) {
    lo[i] = -1.0 - u(rng) * 0.5;
    hi[i] = 1.5 + u(rng);
  }
  for (int k = 0; k < out; ++k) {
    ylo[k] = -0.3 + 0.1 * u(rng);
    yhi[k] = 0.7 + 0.2 * u(rng);
  }
  MlpFk net = make_mlp(h, MinMaxScaler::from_range(lo, hi), MinMaxScaler::from_range(ylo, yhi));
  Eigen::VectorXd w(net.num_weights());
  for (Eigen::Index i = 0; i < w.size(); ++i) w[i] = u(rng);
  net.set_weights(w);
  return net;
}

// The tiny analytic function of the training tests: y = (sin(2 x1) cos(x2), x1 x2) on [-1, 1]^2.
void analytic_samples(int n, std::uint64_t seed, Eigen::MatrixXd& X, Eigen::MatrixXd& Y) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  X.resize(2, n);
  Y.resize(2, n);
  for (int c = 0; c < n; ++c) {
    X(0, c) = u(rng);
    X(1, c) = u(rng);
    Y(0, c) = std::sin(2.0 * X(0, c)) * std::cos(X(1, c));
    Y(1, c) = X(0, c) * X(1, c);
  }
}

TEST(LearnedFkScaler, MapsTheRangeToPlusMinusOneAndRoundTrips) {
  Eigen::MatrixXd S(3, 4);
  S << -2, 0, 1, 3,        //
      0.1, 0.1, 0.1, 0.1,  //
      5, -5, 2, 0;
  const MinMaxScaler s = MinMaxScaler::fit(S);
  EXPECT_EQ(s.min, Eigen::Vector3d(-2, 0.1, -5));
  EXPECT_EQ(s.max, Eigen::Vector3d(3, 0.1, 5));
  double xn[3];
  const double lo[3] = {-2, 0.1, -5}, hi[3] = {3, 0.1, 5};
  s.normalise(lo, xn);
  EXPECT_DOUBLE_EQ(xn[0], -1.0);
  EXPECT_DOUBLE_EQ(xn[2], -1.0);
  EXPECT_EQ(xn[1], 0.0);  // constant component
  s.normalise(hi, xn);
  EXPECT_DOUBLE_EQ(xn[0], 1.0);
  EXPECT_DOUBLE_EQ(xn[2], 1.0);
  EXPECT_DOUBLE_EQ(s.gain(0), 2.0 / 5.0);
  EXPECT_EQ(s.gain(1), 0.0);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-10.0, 10.0);
  for (int i = 0; i < 100; ++i) {
    double x[3] = {u(rng), 0.1, u(rng)}, back[3];
    s.normalise(x, xn);
    s.denormalise(xn, back);
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(back[k], x[k], 1e-14);
  }
  EXPECT_THROW(MinMaxScaler::from_range(Eigen::Vector2d(0, 1), Eigen::Vector2d(1, 0)), Error);
  EXPECT_THROW(MinMaxScaler::fit(Eigen::MatrixXd(2, 0)), Error);
}

TEST(LearnedFkNetwork, InputJacobianMatchesFiniteDifferences) {
  const MlpFk net = random_net(4, 7, 3, 11);
  MlpFkData data(net);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 1.5);
  for (int trial = 0; trial < 20; ++trial) {
    Eigen::VectorXd x(4);
    for (int i = 0; i < 4; ++i) x[i] = u(rng);
    Eigen::VectorXd y(3), yp(3), ym(3);
    Eigen::MatrixXd J(3, 4);
    net.jacobian(x, y, J, data);
    EXPECT_LT((y - net(x)).norm(), 1e-15);
    const double h = 1e-6;
    for (int i = 0; i < 4; ++i) {
      Eigen::VectorXd xp = x, xm = x;
      xp[i] += h;
      xm[i] -= h;
      net.evaluate(xp, yp, data);
      net.evaluate(xm, ym, data);
      const Eigen::VectorXd fd = (yp - ym) / (2 * h);
      EXPECT_LT((J.col(i) - fd).norm(), 1e-8 * (1.0 + fd.norm())) << "input " << i;
    }
  }
}

TEST(LearnedFkNetwork, WeightJacobianMatchesFiniteDifferences) {
  const MlpFk net = random_net(3, 5, 2, 17);
  const int n = net.num_weights();
  ASSERT_EQ(n, 5 * 4 + 2 * 6);
  Eigen::VectorXd w = net.weights();
  const double xn[3] = {0.3, -0.7, 0.9};
  double a[5], yn[2], yp[2], ym[2];
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> J(2, n);
  MlpFk::forward(w.data(), 3, 5, 2, xn, a, yn, J.data());
  const double h = 1e-6;
  for (int p = 0; p < n; ++p) {
    Eigen::VectorXd wp = w, wm = w;
    wp[p] += h;
    wm[p] -= h;
    MlpFk::forward(wp.data(), 3, 5, 2, xn, a, yp, nullptr);
    MlpFk::forward(wm.data(), 3, 5, 2, xn, a, ym, nullptr);
    for (int k = 0; k < 2; ++k)
      EXPECT_NEAR(J(k, p), (yp[k] - ym[k]) / (2 * h), 1e-8) << "output " << k << " weight " << p;
  }
  // The normalised forward pass is evaluate() without the scalers.
  MlpFk plain = net;
  plain.input_scale = box(3, -1, 1);
  plain.output_scale = box(2, -1, 1);
  const Eigen::VectorXd y = plain(Eigen::Vector3d(xn[0], xn[1], xn[2]));
  EXPECT_NEAR(y[0], yn[0], 1e-15);
  EXPECT_NEAR(y[1], yn[1], 1e-15);
}

TEST(LearnedFkNetwork, WeightsRoundTripAndSizesAreChecked) {
  MlpFk net = random_net(2, 4, 3, 2);
  const Eigen::VectorXd w = net.weights();
  EXPECT_EQ(w.head(8), Eigen::Map<const Eigen::VectorXd>(net.W1.data(), 8));
  EXPECT_EQ(w.tail(3), net.b2);
  MlpFk copy = make_mlp(4, net.input_scale, net.output_scale);
  copy.set_weights(w);
  EXPECT_EQ(copy(Eigen::Vector2d(0.1, 0.2)), net(Eigen::Vector2d(0.1, 0.2)));
  EXPECT_THROW(MlpFk(2, 0, 3), Error);
  EXPECT_THROW(MlpFk(2, MlpFk::kMaxHidden + 1, 3), Error);
  EXPECT_THROW(MlpFk(0, 3, 3), Error);
  EXPECT_THROW(net.set_weights(Eigen::VectorXd::Zero(3)), Error);
}

TEST(LearnedFkTraining, TinyNetworkReachesTheGoalMse) {
  Eigen::MatrixXd X, Y, Xv, Yv;
  analytic_samples(300, 1, X, Y);
  analytic_samples(200, 2, Xv, Yv);
  MlpFk net = make_mlp(8, box(2, -1, 1), MinMaxScaler::fit(Y));
  MlpTrainOptions o;
  o.seed = 3;
  const MlpTrainResult r = train_mlp(net, X, Y, o);
  EXPECT_EQ(r.status, MlpTrainStatus::GoalReached) << r.message;
  EXPECT_LE(r.train_mse, 1e-6);
  EXPECT_GT(r.initial_mse, 1e-3);
  EXPECT_GT(r.epochs, 0);
  EXPECT_LE(r.epochs, 1000);
  EXPECT_NEAR(mlp_mse(net, X, Y), r.train_mse, 1e-9);
  EXPECT_LT(mlp_mse(net, Xv, Yv), 1e-5);  // it generalises, too
}

TEST(LearnedFkTraining, IsReproducibleAndRestartsKeepTheBest) {
  Eigen::MatrixXd X, Y;
  analytic_samples(200, 4, X, Y);
  MlpTrainOptions o;
  o.max_epochs = 30;
  o.goal_mse = 0;
  const auto train = [&](MlpTrainOptions opt) {
    MlpFk net = make_mlp(5, box(2, -1, 1), MinMaxScaler::fit(Y));
    const MlpTrainResult r = train_mlp(net, X, Y, opt);
    EXPECT_EQ(r.status, MlpTrainStatus::MaxEpochs);
    EXPECT_EQ(r.epochs, 30);
    return std::make_pair(net.weights(), r);
  };
  const auto a = train(o), b = train(o);
  EXPECT_EQ(a.first, b.first);
  o.seed = 2;
  const auto c = train(o);
  EXPECT_NE(a.first, c.first);
  o.restarts = 3;
  const auto d = train(o);
  EXPECT_LE(d.second.train_mse, c.second.train_mse);  // restart 0 is c's run
  EXPECT_GE(d.second.iterations, 3 * 30);
  MlpFk three_inputs = random_net(3, 2, 2, 1);
  EXPECT_THROW(train_mlp(three_inputs, X, Y), Error);
}

TEST(LearnedFkHiddenSearch, RangeIsDesignsAndTheChosenSizeHasTheLowestValidationMse) {
  EXPECT_EQ(hidden_size_range(3, 3), std::make_pair(3, 12));  // floor(sqrt 6) = 2
  EXPECT_EQ(hidden_size_range(4, 3), std::make_pair(3, 12));
  EXPECT_EQ(hidden_size_range(6, 3), std::make_pair(4, 13));
  EXPECT_EQ(hidden_size_range(7, 9), std::make_pair(5, 14));
  EXPECT_EQ(hidden_size_range(2, 2), std::make_pair(3, 12));
  EXPECT_EQ(hidden_size_range(2, 1), std::make_pair(2, 11));

  Eigen::MatrixXd X, Y, Xv, Yv;
  analytic_samples(300, 5, X, Y);
  analytic_samples(150, 6, Xv, Yv);
  HiddenSearchOptions o;
  o.train.max_epochs = 40;
  int calls = 0;
  o.progress = [&](const HiddenCandidate&) { ++calls; };
  const HiddenSearchResult r =
      search_hidden_size(box(2, -1, 1), MinMaxScaler::fit(Y), X, Y, Xv, Yv, o);
  ASSERT_EQ(r.candidates.size(), 10u);
  EXPECT_EQ(calls, 10);
  EXPECT_EQ(r.candidates.front().hidden, 3);
  EXPECT_EQ(r.candidates.back().hidden, 12);
  ASSERT_GE(r.best_index, 0);
  const HiddenCandidate& best = r.candidates[r.best_index];
  EXPECT_GE(best.hidden, 3);
  EXPECT_LE(best.hidden, 12);
  EXPECT_EQ(r.best.hidden(), best.hidden);
  for (const HiddenCandidate& c : r.candidates) {
    EXPECT_GE(c.validation_mse, best.validation_mse);
    EXPECT_EQ(c.weights, MlpFk::num_weights(2, c.hidden, 2));
  }
  EXPECT_NEAR(mlp_mse(r.best, Xv, Yv), best.validation_mse, 1e-15);
}

TEST(LearnedFkOutputs, PoseRoundTripAndSampling) {
  const Chain chain = seed_arm();
  const Eigen::MatrixXd Q = sample_configurations(chain, 200, 7, 0.5);
  EXPECT_EQ(Q, sample_configurations(chain, 200, 7, 0.5));
  for (int j = 0; j < chain.dof(); ++j) {
    const double half = 0.25 * (chain.upper_limits()[j] - chain.lower_limits()[j]);
    EXPECT_GE(Q.row(j).minCoeff(), -half);
    EXPECT_LE(Q.row(j).maxCoeff(), half);
    EXPECT_LT(Q.row(j).minCoeff(), -0.8 * half);  // spread over the interval
  }
  Eigen::VectorXd y(9);
  for (Eigen::Index c = 0; c < Q.cols(); ++c) {
    const Eigen::Isometry3d T = chain.tip_pose(Q.col(c));
    fk_outputs(T, true, y);
    const Eigen::Isometry3d back = pose_from_outputs(y, true);
    EXPECT_LT((back.matrix() - T.matrix()).norm(), 1e-12);
  }
  // Gram-Schmidt makes a proper rotation of perturbed columns.
  y.segment<3>(3) += Eigen::Vector3d(0.01, -0.02, 0.005);
  const Eigen::Matrix3d R = pose_from_outputs(y, true).linear();
  EXPECT_LT((R.transpose() * R - Eigen::Matrix3d::Identity()).norm(), 1e-12);
  EXPECT_NEAR(R.determinant(), 1.0, 1e-12);
  EXPECT_EQ(fk_output_names(false), (std::vector<std::string>{"x", "y", "z"}));
}

TEST(LearnedFkOutputs, TheSphericalWristDoesNotMoveItsCentre) {
  const Chain chain = seed_arm();
  EXPECT_EQ(moving_joints(chain, false), (std::vector<int>{0, 1, 2, 3}));
  EXPECT_EQ(moving_joints(chain, true), (std::vector<int>{0, 1, 2, 3, 4, 5, 6}));
}

// The paper's Eq. 5 robot with 3 joints (joint 4 held at 0): ~+-34 deg / +-24 deg / +-34 deg
// about the middle of the limits, a fixed 8-unit net, 10 samples per weight, 400 epochs.
TEST(LearnedFk, SeedArmWristHeldOutErrorIsSmall) {
  const Chain chain = seed_arm();
  LearnedFkOptions o;
  o.joints = 3;
  o.range_fraction = 0.2;
  o.hidden = 8;
  o.samples = 590;  // 59 weights
  o.train.max_epochs = 400;
  o.seed = 2;
  const LearnedFkResult r = learn_fk(chain, o);
  EXPECT_EQ(r.input_joints, (std::vector<int>{0, 1, 2}));
  ASSERT_EQ(r.pure.search.candidates.size(), 1u);
  EXPECT_EQ(r.model.net.hidden(), 8);
  EXPECT_EQ(r.model.kind, LearnedFk::Kind::Pure);
  EXPECT_EQ(r.test_samples, 500);
  EXPECT_EQ(r.pure.accuracy.samples, 500);
  EXPECT_FALSE(r.has_hybrid);
  // Measured: mean 2.7 mm, max 17.6 mm, RMSE 3.2 mm.
  EXPECT_LT(r.pure.accuracy.mean_mm, 5.0);
  EXPECT_LT(r.pure.accuracy.max_mm, 30.0);
  EXPECT_GT(r.pure.accuracy.mean_mm, 0.0);
  EXPECT_EQ(r.model.q_fixed[3], 0.0);
  EXPECT_EQ(r.model.net.input_names, (std::vector<std::string>{"joint1", "joint2", "joint3"}));
  EXPECT_EQ(r.model.net.output_units, (std::vector<std::string>{"m", "m", "m"}));
}

TEST(LearnedFk, JsonSaveLoadGivesIdenticalOutputs) {
  const Chain chain = seed_arm();
  LearnedFkOptions o;
  o.range_fraction = 0.3;
  o.hidden = 4;
  o.train.max_epochs = 20;
  o.orientation = true;
  const LearnedFkResult r = learn_fk(chain, o);
  EXPECT_EQ(r.input_joints.size(), 7u);
  LearnedFk model = r.model;
  model.robot = "seed-arm";
  const std::string text = to_json(model).dump(1);
  const LearnedFk loaded = learned_fk_from_json(nlohmann::json::parse(text), chain);
  EXPECT_EQ(loaded.kind, LearnedFk::Kind::Pure);
  EXPECT_TRUE(loaded.orientation);
  EXPECT_EQ(loaded.robot, "seed-arm");
  EXPECT_EQ(loaded.net.weights(), model.net.weights());
  EXPECT_EQ(loaded.net.input_scale.min, model.net.input_scale.min);
  EXPECT_EQ(loaded.net.output_names, model.net.output_names);
  LearnedFkData d1(model), d2(loaded);
  Eigen::VectorXd y1(9), y2(9);
  const Eigen::MatrixXd Q = sample_configurations(chain, 100, 9, 0.3);
  for (Eigen::Index c = 0; c < Q.cols(); ++c) {
    model.evaluate(Q.col(c), y1, d1);
    loaded.evaluate(Q.col(c), y2, d2);
    EXPECT_EQ(y1, y2);
  }
  nlohmann::json bad = nlohmann::json::parse(text);
  bad["network"]["W2"].erase(0);
  EXPECT_THROW(learned_fk_from_json(bad, chain), Error);
  bad = nlohmann::json::parse(text);
  bad["format"] = "something else";
  EXPECT_THROW(learned_fk_from_json(bad, chain), Error);
  bad = nlohmann::json::parse(text);
  bad["network"].erase("b1");
  try {
    learned_fk_from_json(bad, chain);
    ADD_FAILURE() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("'b1'"), std::string::npos) << e.what();
  }
  const Chain other = load_robot("two-link-arm").chains.front().chain;
  EXPECT_THROW(learned_fk_from_json(nlohmann::json::parse(text), other), Error);
}

TEST(LearnedFk, HybridBeatsThePureNetworkOnAPerturbedRobot) {
  const Model nominal = model_from_dh(seed_arm_table(false));
  const Model perturbed = model_from_dh(seed_arm_table(true));
  const Chain chain(nominal, "base", "link7"), truth(perturbed, "base", "link7");
  LearnedFkOptions o;
  o.range_fraction = 0.25;
  o.hidden = 6;
  o.samples = 300;  // 51 weights: ~6 per weight
  o.train.max_epochs = 300;
  const LearnedFkResult r = learn_fk(chain, o, &truth);
  ASSERT_TRUE(r.has_hybrid);
  EXPECT_EQ(r.model.kind, LearnedFk::Kind::Hybrid);
  EXPECT_EQ(r.input_joints, (std::vector<int>{0, 1, 2, 3}));
  EXPECT_EQ(r.model.net.output_names, (std::vector<std::string>{"dx", "dy", "dz"}));
  // Measured: analytic FK alone ~5 mm mean, pure network ~20 mm, hybrid ~0.3 mm.
  EXPECT_GT(r.analytic_vs_truth.mean_mm, 2.0);
  EXPECT_LT(r.hybrid.accuracy.mean_mm, 0.25 * r.analytic_vs_truth.mean_mm);
  EXPECT_LT(r.hybrid.accuracy.mean_mm, 0.1 * r.pure.accuracy.mean_mm);
  EXPECT_LT(r.hybrid.accuracy.max_mm, 3.0);
  EXPECT_LT(r.hybrid.accuracy.max_mm, r.analytic_vs_truth.max_mm);
  // The result's accuracy is that of the model it returns.
  const Eigen::MatrixXd Q = sample_configurations(chain, 300, 77, 0.25);
  EXPECT_LT(fk_accuracy(r.model, truth, Q).mean_mm, 0.25 * fk_accuracy(chain, truth, Q).mean_mm);
  // A hybrid file reloads onto the analytic chain.
  const LearnedFk loaded = learned_fk_from_json(to_json(r.model), chain);
  LearnedFkData d1(r.model), d2(loaded);
  EXPECT_EQ(r.model.position(Q.col(0), d1), loaded.position(Q.col(0), d2));
}

TEST(LearnedFk, OptionsAreCheckedBeforeTraining) {
  const Chain chain = seed_arm();
  const auto message = [&](const LearnedFkOptions& o, const Chain* truth = nullptr) {
    try {
      if (truth)
        learn_fk(chain, o, truth);
      else
        check_learned_fk_options(chain, o);
    } catch (const Error& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  LearnedFkOptions o;
  o.hidden = 12;
  o.samples = 100;
  EXPECT_NE(message(o).find("too few"), std::string::npos) << message(o);
  EXPECT_NE(message(o).find("99 weights"), std::string::npos) << message(o);
  o.hidden = 0;  // search: the smallest net (hidden 3, 27 weights) needs 135
  EXPECT_NE(message(o).find("at least 135"), std::string::npos) << message(o);
  o.samples = 300;  // enough for hidden 3..7 only: the rest are skipped
  EXPECT_EQ(message(o), "no error");
  o.hidden = MlpFk::kMaxHidden + 1;
  EXPECT_NE(message(o).find("hidden size"), std::string::npos);
  o = {};
  o.joints = 8;
  EXPECT_NE(message(o).find("7 joints"), std::string::npos) << message(o);
  o = {};
  o.range_fraction = 0;
  EXPECT_NE(message(o).find("range"), std::string::npos);
  o = {};
  const Chain other = load_robot("two-link-arm").chains.front().chain;
  o.samples = 200;
  o.hidden = 2;
  EXPECT_NE(message(o, &other).find("does not have the joints"), std::string::npos);
}

class LearnedFkNoAllocation : public trajcal::test::NoAllocationTest {};

TEST_F(LearnedFkNoAllocation, EvaluationAllocatesNothing) {
  trajcal::test::expect_counters_work();
  const Model nominal = model_from_dh(seed_arm_table(false));
  const Chain chain(nominal, "base", "link7");
  LearnedFkOptions o;
  o.hidden = 5;
  o.train.max_epochs = 5;
  const LearnedFkResult pure = learn_fk(chain, o);
  const LearnedFkResult hybrid = learn_fk(chain, o, &chain);
  const Eigen::MatrixXd Q = sample_configurations(chain, 64, 1);
  Eigen::VectorXd y(3), x(4);
  Eigen::MatrixXd J(3, 4);
  double sink = 0;
  {
    MlpFkData data(pure.model.net);
    trajcal::test::expect_no_allocation("MlpFk::evaluate", [&](int i) {
      x = Q.col(i % 64).head(4);
      pure.model.net.evaluate(x, y, data);
      sink += y[0];
    });
    trajcal::test::expect_no_allocation("MlpFk::jacobian", [&](int i) {
      x = Q.col(i % 64).head(4);
      pure.model.net.jacobian(x, y, J, data);
      sink += J(0, 0);
    });
  }
  for (const LearnedFk* m : {&pure.model, &hybrid.model}) {
    LearnedFkData data(*m);
    trajcal::test::expect_no_allocation("LearnedFk::evaluate", [&](int i) {
      m->evaluate(Q.col(i % 64), y, data);
      sink += y[1] + m->position(Q.col(i % 64), data).z();
    });
  }
  EXPECT_TRUE(std::isfinite(sink));
}

}  // namespace
