// Learned forward kinematics (learned_fk.hpp).
//
// Training. trainlm solves (J^T J + mu I) dw = -J^T e once per epoch, raising mu until the step
// lowers the error. Ceres' Levenberg-Marquardt is the same method with a trust region in place
// of 1/mu (and Marquardt's diag(J^T J) in place of I, which makes the steps invariant to the
// scale of each weight); an "epoch" here is an accepted step, rejected steps only change the
// region. One residual block per sample with outputs() residuals and its analytic Jacobian
// over the one flat parameter block of all weights: the Jacobian is dense (every weight except
// the other outputs' W2 rows moves every residual), so the linear solver is dense QR for tiny
// networks and the normal-equation Cholesky otherwise (a 4-12-3 net on 990 samples: J is
// 2970 x 99, J^T J costs ~3 ms per factorisation in QR and well under 1 ms as Cholesky).
// Ceres' own convergence tests are set tight so that, like trainlm, only the goal MSE, the
// epoch limit or a vanishing gradient end a run.
#include "calibration/learned_fk.hpp"

#include <ceres/ceres.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <memory>
#include <random>
#include <sstream>
#include <tuple>

#include "problems/error.hpp"

namespace trajcal {

namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

// Independent seeds for the sample streams and restarts (splitmix64 of seed and stream).
std::uint64_t derive_seed(std::uint64_t seed, std::uint64_t stream) {
  std::uint64_t z = seed + 0x9E3779B97F4A7C15ULL * (stream + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

constexpr double kDegenerateRange = 1e-12;

// tanh(z) = 1 - 2 / (1 + e^(2z)): within 4e-16 (absolute) of std::tanh and 2-3x faster than
// glibc's tanh, which dominates the network's evaluation. Saturates correctly (e^(2z) = inf or
// 0); NaN stays NaN. Training and evaluation use the same function.
inline double fast_tanh(double z) {
  return 1.0 - 2.0 / (1.0 + std::exp(2.0 * z));
}

}  // namespace

// --- MinMaxScaler ---------------------------------------------------------------------

namespace {
inline bool degenerate(double lo, double hi) {
  return hi - lo <= kDegenerateRange * std::max(1.0, std::max(std::fabs(lo), std::fabs(hi)));
}
}  // namespace

MinMaxScaler MinMaxScaler::from_range(const Eigen::VectorXd& lo, const Eigen::VectorXd& hi) {
  if (lo.size() != hi.size()) throw Error("scaler: min and max sizes differ");
  MinMaxScaler s;
  s.min = lo;
  s.max = hi;
  s.center.resize(lo.size());
  s.half.resize(lo.size());
  s.inv_half.resize(lo.size());
  for (Eigen::Index i = 0; i < lo.size(); ++i) {
    if (!std::isfinite(lo[i]) || !std::isfinite(hi[i]) || hi[i] < lo[i])
      throw Error("scaler: component " + std::to_string(i) + " has no finite range [" +
                  std::to_string(lo[i]) + ", " + std::to_string(hi[i]) + "]");
    s.center[i] = 0.5 * (lo[i] + hi[i]);
    s.half[i] = degenerate(lo[i], hi[i]) ? 0.0 : 0.5 * (hi[i] - lo[i]);
    s.inv_half[i] = s.half[i] > 0.0 ? 1.0 / s.half[i] : 0.0;
  }
  return s;
}

MinMaxScaler MinMaxScaler::fit(const Eigen::MatrixXd& samples) {
  if (samples.cols() == 0) throw Error("scaler: no samples");
  return from_range(samples.rowwise().minCoeff(), samples.rowwise().maxCoeff());
}

double MinMaxScaler::gain(int i) const {
  return inv_half[i];
}

void MinMaxScaler::normalise(const double* x, double* xn) const {
  for (int i = 0; i < size(); ++i) xn[i] = (x[i] - center[i]) * inv_half[i];
}

void MinMaxScaler::denormalise(const double* xn, double* x) const {
  for (int i = 0; i < size(); ++i) x[i] = center[i] + half[i] * xn[i];
}

// --- MlpFk ------------------------------------------------------------------------------

MlpFkData::MlpFkData(const MlpFk& net)
    : xn(Eigen::VectorXd::Zero(net.inputs())),
      a(Eigen::VectorXd::Zero(net.hidden())),
      yn(Eigen::VectorXd::Zero(net.outputs())) {}

MlpFk::MlpFk(int inputs, int hidden, int outputs) {
  if (inputs < 1 || outputs < 1 || hidden < 1 || hidden > kMaxHidden)
    throw Error("network: sizes " + std::to_string(inputs) + "-" + std::to_string(hidden) + "-" +
                std::to_string(outputs) + " are not valid (hidden size 1.." +
                std::to_string(kMaxHidden) + ")");
  W1 = RowMatrix::Zero(hidden, inputs);
  b1 = Eigen::VectorXd::Zero(hidden);
  W2 = RowMatrix::Zero(outputs, hidden);
  b2 = Eigen::VectorXd::Zero(outputs);
  input_scale =
      MinMaxScaler::from_range(-Eigen::VectorXd::Ones(inputs), Eigen::VectorXd::Ones(inputs));
  output_scale =
      MinMaxScaler::from_range(-Eigen::VectorXd::Ones(outputs), Eigen::VectorXd::Ones(outputs));
}

void MlpFk::get_weights(Eigen::Ref<Eigen::VectorXd> w) const {
  if (w.size() != num_weights()) throw Error("network: weight vector has the wrong size");
  const int h = hidden(), in = inputs(), out = outputs();
  double* p = w.data();
  p = std::copy(W1.data(), W1.data() + h * in, p);
  p = std::copy(b1.data(), b1.data() + h, p);
  p = std::copy(W2.data(), W2.data() + out * h, p);
  std::copy(b2.data(), b2.data() + out, p);
}

Eigen::VectorXd MlpFk::weights() const {
  Eigen::VectorXd w(num_weights());
  get_weights(w);
  return w;
}

void MlpFk::set_weights(const Eigen::Ref<const Eigen::VectorXd>& w) {
  if (w.size() != num_weights()) throw Error("network: weight vector has the wrong size");
  const int h = hidden(), in = inputs(), out = outputs();
  const double* p = w.data();
  std::copy(p, p + h * in, W1.data());
  p += h * in;
  std::copy(p, p + h, b1.data());
  p += h;
  std::copy(p, p + out * h, W2.data());
  p += out * h;
  std::copy(p, p + out, b2.data());
}

void MlpFk::forward(const double* w, int in, int h, int out, const double* xn, double* a,
                    double* yn, double* J) {
  const double* W1 = w;
  const double* b1 = W1 + h * in;
  const double* W2 = b1 + h;
  const double* b2 = W2 + out * h;
  for (int j = 0; j < h; ++j) {
    double z = b1[j];
    for (int i = 0; i < in; ++i) z += W1[j * in + i] * xn[i];
    a[j] = fast_tanh(z);
  }
  for (int k = 0; k < out; ++k) {
    double y = b2[k];
    for (int j = 0; j < h; ++j) y += W2[k * h + j] * a[j];
    yn[k] = y;
  }
  if (J == nullptr) return;
  const int n = num_weights(in, h, out);
  const int w2_offset = h * in + h, b2_offset = w2_offset + out * h;
  for (int k = 0; k < out; ++k) {
    double* row = J + static_cast<std::ptrdiff_t>(k) * n;
    std::fill(row, row + n, 0.0);
    for (int j = 0; j < h; ++j) {
      const double d = W2[k * h + j] * (1.0 - a[j] * a[j]);
      for (int i = 0; i < in; ++i) row[j * in + i] = d * xn[i];
      row[h * in + j] = d;
      row[w2_offset + k * h + j] = a[j];
    }
    row[b2_offset + k] = 1.0;
  }
}

void MlpFk::evaluate(const Eigen::Ref<const Eigen::VectorXd>& x, Eigen::Ref<Eigen::VectorXd> y,
                     MlpFkData& data) const {
  const int in = inputs(), h = hidden(), out = outputs();
  input_scale.normalise(x.data(), data.xn.data());
  const double* xn = data.xn.data();
  double* a = data.a.data();
  for (int j = 0; j < h; ++j) {
    const double* w = W1.data() + j * in;
    double z = b1[j];
    for (int i = 0; i < in; ++i) z += w[i] * xn[i];
    a[j] = fast_tanh(z);
  }
  double* yn = data.yn.data();
  for (int k = 0; k < out; ++k) {
    const double* w = W2.data() + k * h;
    double v = b2[k];
    for (int j = 0; j < h; ++j) v += w[j] * a[j];
    yn[k] = v;
  }
  output_scale.denormalise(yn, y.data());
}

Eigen::VectorXd MlpFk::operator()(const Eigen::Ref<const Eigen::VectorXd>& x) const {
  MlpFkData data(*this);
  Eigen::VectorXd y(outputs());
  evaluate(x, y, data);
  return y;
}

void MlpFk::jacobian(const Eigen::Ref<const Eigen::VectorXd>& x, Eigen::Ref<Eigen::VectorXd> y,
                     Eigen::Ref<Eigen::MatrixXd> J, MlpFkData& data) const {
  evaluate(x, y, data);
  const int in = inputs(), h = hidden(), out = outputs();
  // dy_k/dx_i = half_out_k sum_j W2_kj (1 - a_j^2) W1_ji / half_in_i
  J.setZero();
  for (int j = 0; j < h; ++j) {
    const double da = 1.0 - data.a[j] * data.a[j];
    for (int k = 0; k < out; ++k) {
      const double c = output_scale.half[k] * W2(k, j) * da;
      for (int i = 0; i < in; ++i) J(k, i) += c * W1(j, i) * input_scale.inv_half[i];
    }
  }
}

MlpFk make_mlp(int hidden, const MinMaxScaler& input_scale, const MinMaxScaler& output_scale) {
  MlpFk net(input_scale.size(), hidden, output_scale.size());
  net.input_scale = input_scale;
  net.output_scale = output_scale;
  return net;
}

// --- Training ---------------------------------------------------------------------------

const char* to_string(MlpTrainStatus status) {
  switch (status) {
    case MlpTrainStatus::GoalReached: return "goal_reached";
    case MlpTrainStatus::MaxEpochs: return "max_epochs";
    case MlpTrainStatus::Converged: return "converged";
    case MlpTrainStatus::TimeLimit: return "time_limit";
    case MlpTrainStatus::Failed: return "failed";
  }
  return "failed";
}

namespace {

// Residuals yn(x_n; w) - t_n of one sample.
class SampleCost final : public ceres::CostFunction {
 public:
  SampleCost(int in, int h, int out, const double* xn, const double* tn)
      : in_(in), h_(h), out_(out), xn_(xn), tn_(tn) {
    set_num_residuals(out);
    mutable_parameter_block_sizes()->push_back(MlpFk::num_weights(in, h, out));
  }

  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    double a[MlpFk::kMaxHidden];
    MlpFk::forward(parameters[0], in_, h_, out_, xn_, a, residuals,
                   jacobians != nullptr ? jacobians[0] : nullptr);
    for (int k = 0; k < out_; ++k) {
      residuals[k] -= tn_[k];
      if (!std::isfinite(residuals[k])) return false;
    }
    return true;
  }

 private:
  int in_, h_, out_;
  const double* xn_;
  const double* tn_;
};

// Counts epochs (accepted steps) and ends the run at the goal MSE or the epoch limit.
class EpochCallback final : public ceres::IterationCallback {
 public:
  EpochCallback(double rows, double goal, int max_epochs)
      : rows_(rows), goal_(goal), max_epochs_(max_epochs) {}

  ceres::CallbackReturnType operator()(const ceres::IterationSummary& s) override {
    if (s.iteration > 0 && s.step_is_successful) ++epochs;
    if (s.iteration == 0) initial_mse = 2.0 * s.cost / rows_;
    if (2.0 * s.cost / rows_ <= goal_) {
      goal_reached = true;
      return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
    }
    if (epochs >= max_epochs_) {
      max_epochs_reached = true;
      return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
    }
    return ceres::SOLVER_CONTINUE;
  }

  void reset() {
    epochs = 0;
    goal_reached = max_epochs_reached = false;
    initial_mse = 0;
  }

  int epochs = 0;
  bool goal_reached = false, max_epochs_reached = false;
  double initial_mse = 0;

 private:
  double rows_, goal_;
  int max_epochs_;
};

// Nguyen-Widrow for tanh hidden units on inputs in [-1, 1], as MATLAB's initnw: rows of W1
// random directions of length 0.7 h^(1/in), biases spread evenly over [-that, that] so the
// active regions of the units tile the input box; small random output weights.
void nguyen_widrow(int in, int h, int out, std::mt19937_64& rng, Eigen::VectorXd& w) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const double beta = 0.7 * std::pow(static_cast<double>(h), 1.0 / in);
  double* W1 = w.data();
  double* b1 = W1 + h * in;
  double* W2 = b1 + h;
  double* b2 = W2 + out * h;
  for (int j = 0; j < h; ++j) {
    double norm = 0.0;
    do {
      norm = 0.0;
      for (int i = 0; i < in; ++i) {
        W1[j * in + i] = u(rng);
        norm += W1[j * in + i] * W1[j * in + i];
      }
    } while (norm < 1e-6);
    norm = std::sqrt(norm);
    for (int i = 0; i < in; ++i) W1[j * in + i] *= beta / norm;
    const double spread = h > 1 ? -1.0 + 2.0 * j / (h - 1) : 0.0;
    b1[j] = beta * spread * (W1[j * in] >= 0.0 ? 1.0 : -1.0);
  }
  for (int k = 0; k < out * h; ++k) W2[k] = 0.5 * u(rng);
  for (int k = 0; k < out; ++k) b2[k] = 0.0;
}

Eigen::MatrixXd normalise_columns(const MinMaxScaler& s, const Eigen::MatrixXd& X) {
  Eigen::MatrixXd Xn(X.rows(), X.cols());
  for (Eigen::Index n = 0; n < X.cols(); ++n) s.normalise(X.col(n).data(), Xn.col(n).data());
  return Xn;
}

void check_training_data(const MlpFk& net, const Eigen::MatrixXd& X, const Eigen::MatrixXd& Y) {
  if (net.hidden() < 1) throw Error("train: the network has no hidden units");
  if (net.input_scale.size() != net.inputs() || net.output_scale.size() != net.outputs())
    throw Error("train: the network's scalers do not match its sizes");
  if (X.rows() != net.inputs() || Y.rows() != net.outputs() || X.cols() != Y.cols())
    throw Error("train: data is " + std::to_string(X.rows()) + " x " + std::to_string(X.cols()) +
                " -> " + std::to_string(Y.rows()) + " x " + std::to_string(Y.cols()) +
                ", the network " + std::to_string(net.inputs()) + " -> " +
                std::to_string(net.outputs()));
  if (X.cols() == 0) throw Error("train: no samples");
  if (!X.allFinite() || !Y.allFinite()) throw Error("train: samples contain NaN or inf");
}

}  // namespace

MlpTrainResult train_mlp(MlpFk& net, const Eigen::MatrixXd& X, const Eigen::MatrixXd& Y,
                         const MlpTrainOptions& options) {
  check_training_data(net, X, Y);
  if (options.max_epochs < 1) throw Error("train: max_epochs must be >= 1");
  if (options.restarts < 1) throw Error("train: restarts must be >= 1");
  const Clock::time_point start = Clock::now();
  const int in = net.inputs(), h = net.hidden(), out = net.outputs();
  const int n_weights = net.num_weights();
  const Eigen::Index N = X.cols();
  const Eigen::MatrixXd Xn = normalise_columns(net.input_scale, X);
  const Eigen::MatrixXd Tn = normalise_columns(net.output_scale, Y);
  const double rows = static_cast<double>(N) * out;

  Eigen::VectorXd w(n_weights);
  ceres::Problem problem;
  for (Eigen::Index n = 0; n < N; ++n)
    problem.AddResidualBlock(new SampleCost(in, h, out, Xn.col(n).data(), Tn.col(n).data()),
                             nullptr, w.data());

  EpochCallback callback(rows, options.goal_mse, options.max_epochs);
  ceres::Solver::Options so;
  so.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  const bool qr = options.linear_solver == MlpLinearSolver::DenseQr ||
                  (options.linear_solver == MlpLinearSolver::Auto &&
                   n_weights <= MlpTrainOptions::kQrMaxWeights);
  so.linear_solver_type = qr ? ceres::DENSE_QR : ceres::DENSE_NORMAL_CHOLESKY;
  so.max_num_iterations = 3 * options.max_epochs + 10;  // rejected steps count here too
  so.function_tolerance = 1e-15;
  so.parameter_tolerance = 1e-15;
  so.gradient_tolerance = 1e-14;
  so.num_threads = std::max(1, options.threads);
  so.logging_type = ceres::SILENT;
  so.minimizer_progress_to_stdout = false;
  so.callbacks.push_back(&callback);

  MlpTrainResult best;
  best.train_mse = std::numeric_limits<double>::infinity();
  Eigen::VectorXd best_w = Eigen::VectorXd::Zero(n_weights);
  int iterations = 0;
  for (int r = 0; r < options.restarts; ++r) {
    if (options.time_limit_s > 0) {
      const double left = options.time_limit_s - seconds_since(start);
      if (left <= 0 && r > 0) break;
      so.max_solver_time_in_seconds = std::max(left, 1e-3);
    }
    std::mt19937_64 rng(derive_seed(options.seed, 1000 + r));
    nguyen_widrow(in, h, out, rng, w);
    callback.reset();
    ceres::Solver::Summary summary;
    ceres::Solve(so, &problem, &summary);
    iterations += static_cast<int>(summary.iterations.size());
    MlpTrainResult run;
    run.restart = r;
    run.epochs = callback.epochs;
    run.initial_mse = callback.initial_mse;
    run.message = summary.message;
    if (callback.goal_reached) {
      run.status = MlpTrainStatus::GoalReached;
    } else if (callback.max_epochs_reached) {
      run.status = MlpTrainStatus::MaxEpochs;
    } else if (summary.termination_type == ceres::CONVERGENCE) {
      run.status = MlpTrainStatus::Converged;
    } else if (summary.termination_type == ceres::NO_CONVERGENCE) {
      run.status = summary.message.find("time") != std::string::npos ? MlpTrainStatus::TimeLimit
                                                                     : MlpTrainStatus::MaxEpochs;
    } else {
      run.status = MlpTrainStatus::Failed;
    }
    if (run.status == MlpTrainStatus::Failed) continue;
    run.train_mse = 2.0 * summary.final_cost / rows;
    if (!(run.train_mse < best.train_mse)) continue;
    best = run;
    best_w = w;
    if (best.status == MlpTrainStatus::GoalReached) break;
  }
  best.iterations = iterations;
  best.seconds = seconds_since(start);
  if (!std::isfinite(best.train_mse)) {
    best.status = MlpTrainStatus::Failed;
    best.train_mse = std::numeric_limits<double>::quiet_NaN();
    return best;
  }
  net.set_weights(best_w);
  return best;
}

double mlp_mse(const MlpFk& net, const Eigen::MatrixXd& X, const Eigen::MatrixXd& Y) {
  check_training_data(net, X, Y);
  MlpFkData data(net);
  Eigen::VectorXd y(net.outputs()), yn(net.outputs()), tn(net.outputs());
  double sum = 0.0;
  for (Eigen::Index n = 0; n < X.cols(); ++n) {
    net.evaluate(X.col(n), y, data);
    for (int k = 0; k < net.outputs(); ++k) {
      // Normalised difference: gain * (y - t) (a constant output has gain 0 and no error).
      const double d = net.output_scale.gain(k) * (y[k] - Y(k, n));
      sum += d * d;
    }
  }
  return sum / (static_cast<double>(X.cols()) * net.outputs());
}

std::pair<int, int> hidden_size_range(int inputs, int outputs) {
  const int s = static_cast<int>(std::floor(std::sqrt(static_cast<double>(inputs + outputs))));
  return {s + 1, s + 10};
}

HiddenSearchResult search_hidden_size(const MinMaxScaler& input_scale,
                                      const MinMaxScaler& output_scale,
                                      const Eigen::MatrixXd& X_train,
                                      const Eigen::MatrixXd& Y_train, const Eigen::MatrixXd& X_val,
                                      const Eigen::MatrixXd& Y_val,
                                      const HiddenSearchOptions& options) {
  const Clock::time_point start = Clock::now();
  const auto range = hidden_size_range(input_scale.size(), output_scale.size());
  const int lo = options.min_hidden > 0 ? options.min_hidden : range.first;
  const int hi = options.max_hidden > 0 ? options.max_hidden : range.second;
  if (lo > hi)
    throw Error("hidden-size search: empty range " + std::to_string(lo) + ".." +
                std::to_string(hi));
  HiddenSearchResult result;
  double best_mse = std::numeric_limits<double>::infinity();
  for (int h = lo; h <= hi; ++h) {
    MlpFk net = make_mlp(h, input_scale, output_scale);
    HiddenCandidate c;
    c.hidden = h;
    c.weights = net.num_weights();
    c.train = train_mlp(net, X_train, Y_train, options.train);
    c.validation_mse = c.train.status == MlpTrainStatus::Failed
                           ? std::numeric_limits<double>::infinity()
                           : mlp_mse(net, X_val, Y_val);
    result.candidates.push_back(c);
    if (c.validation_mse < best_mse) {
      best_mse = c.validation_mse;
      result.best = std::move(net);
      result.best_index = static_cast<int>(result.candidates.size()) - 1;
    }
    if (options.progress) options.progress(c);
  }
  if (result.best_index < 0) throw Error("hidden-size search: every training run failed");
  result.seconds = seconds_since(start);
  return result;
}

// --- Chain outputs ----------------------------------------------------------------------

void fk_outputs(const Eigen::Isometry3d& pose, bool orientation, Eigen::Ref<Eigen::VectorXd> y) {
  y.head<3>() = pose.translation();
  if (!orientation) return;
  y.segment<3>(3) = pose.linear().col(0);
  y.segment<3>(6) = pose.linear().col(1);
}

Eigen::Isometry3d pose_from_outputs(const Eigen::Ref<const Eigen::VectorXd>& y, bool orientation) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = y.head<3>();
  if (!orientation) return T;
  Eigen::Vector3d x = y.segment<3>(3);
  Eigen::Vector3d v = y.segment<3>(6);
  const double nx = x.norm();
  x = nx > 0 ? Eigen::Vector3d(x / nx) : Eigen::Vector3d::UnitX();
  v -= x * x.dot(v);
  const double nv = v.norm();
  v = nv > 0 ? Eigen::Vector3d(v / nv) : x.unitOrthogonal();
  T.linear().col(0) = x;
  T.linear().col(1) = v;
  T.linear().col(2) = x.cross(v);
  return T;
}

std::vector<std::string> fk_output_names(bool orientation) {
  std::vector<std::string> names = {"x", "y", "z"};
  if (orientation)
    for (const char* n : {"r11", "r21", "r31", "r12", "r22", "r32"}) names.push_back(n);
  return names;
}

namespace {

void joint_interval(const Chain& chain, int j, double fraction, double& lo, double& hi) {
  lo = chain.lower_limits()[j];
  hi = chain.upper_limits()[j];
  if (!std::isfinite(lo) || !std::isfinite(hi)) {
    lo = -M_PI;
    hi = M_PI;
  }
  const double mid = 0.5 * (lo + hi), half = 0.5 * (hi - lo) * fraction;
  lo = mid - half;
  hi = mid + half;
}

}  // namespace

Eigen::MatrixXd sample_configurations(const Chain& chain, int n, std::uint64_t seed,
                                      double range_fraction) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  Eigen::MatrixXd Q(chain.dof(), n);
  Eigen::VectorXd lo(chain.dof()), hi(chain.dof());
  for (int j = 0; j < chain.dof(); ++j) joint_interval(chain, j, range_fraction, lo[j], hi[j]);
  for (int c = 0; c < n; ++c)
    for (int j = 0; j < chain.dof(); ++j) Q(j, c) = lo[j] + (hi[j] - lo[j]) * u(rng);
  return Q;
}

std::vector<int> moving_joints(const Chain& chain, bool orientation) {
  const Eigen::MatrixXd Q = sample_configurations(chain, 64, 0x5EEDu);
  ChainData data(chain);
  Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, chain.dof());
  Eigen::VectorXd largest = Eigen::VectorXd::Zero(chain.dof());
  const int rows = orientation ? 6 : 3;
  for (Eigen::Index c = 0; c < Q.cols(); ++c) {
    chain.jacobian(data, Q.col(c), J);
    for (int j = 0; j < chain.dof(); ++j)
      largest[j] = std::max(largest[j], J.col(j).head(rows).norm());
  }
  std::vector<int> moving;
  for (int j = 0; j < chain.dof(); ++j)
    if (largest[j] > 1e-9) moving.push_back(j);
  return moving;
}

// --- LearnedFk --------------------------------------------------------------------------

LearnedFkData::LearnedFkData(const LearnedFk& model)
    : net(model.net),
      x(Eigen::VectorXd::Zero(model.net.inputs())),
      y(Eigen::VectorXd::Zero(model.net.outputs())) {}

void LearnedFk::evaluate(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Ref<Eigen::VectorXd> y,
                         LearnedFkData& data) const {
  for (size_t i = 0; i < input_joints.size(); ++i) data.x[i] = q[input_joints[i]];
  if (kind == Kind::Pure) {
    net.evaluate(data.x, y, data.net);
    return;
  }
  net.evaluate(data.x, data.y, data.net);
  fk_outputs(analytic.tip_pose(q), orientation, y);
  y += data.y;
}

Eigen::Vector3d LearnedFk::position(const Eigen::Ref<const Eigen::VectorXd>& q,
                                    LearnedFkData& data) const {
  Eigen::Matrix<double, 9, 1> y;
  evaluate(q, y.head(output_size()), data);
  return y.head<3>();
}

Eigen::Isometry3d LearnedFk::pose(const Eigen::Ref<const Eigen::VectorXd>& q,
                                  LearnedFkData& data) const {
  Eigen::Matrix<double, 9, 1> y;
  evaluate(q, y.head(output_size()), data);
  return pose_from_outputs(y.head(output_size()), orientation);
}

// --- JSON -------------------------------------------------------------------------------

namespace {

constexpr const char* kFormat = "trajcal-learned-fk";
constexpr int kVersion = 1;

const nlohmann::json& field(const nlohmann::json& j, const std::string& key,
                            const std::string& where) {
  if (!j.is_object() || !j.contains(key))
    throw Error("learned FK JSON: " + where + " has no field '" + key + "'");
  return j.at(key);
}

template <class T>
T get_as(const nlohmann::json& j, const std::string& key, const std::string& where) {
  try {
    return field(j, key, where).get<T>();
  } catch (const nlohmann::json::exception& e) {
    throw Error("learned FK JSON: " + where + " field '" + key + "': " + e.what());
  }
}

nlohmann::json matrix_json(const MlpFk::RowMatrix& M) {
  nlohmann::json rows = nlohmann::json::array();
  for (Eigen::Index r = 0; r < M.rows(); ++r) {
    nlohmann::json row = nlohmann::json::array();
    for (Eigen::Index c = 0; c < M.cols(); ++c) row.push_back(M(r, c));
    rows.push_back(row);
  }
  return rows;
}

nlohmann::json vector_json(const Eigen::VectorXd& v) {
  return nlohmann::json(std::vector<double>(v.data(), v.data() + v.size()));
}

MlpFk::RowMatrix matrix_from(const nlohmann::json& j, const std::string& key, int rows, int cols) {
  const auto data = get_as<std::vector<std::vector<double>>>(j, key, "network");
  if (static_cast<int>(data.size()) != rows)
    throw Error("learned FK JSON: network field '" + key + "' has " + std::to_string(data.size()) +
                " rows, expected " + std::to_string(rows));
  MlpFk::RowMatrix M(rows, cols);
  for (int r = 0; r < rows; ++r) {
    if (static_cast<int>(data[r].size()) != cols)
      throw Error("learned FK JSON: network field '" + key + "' row " + std::to_string(r) +
                  " has " + std::to_string(data[r].size()) + " values, expected " +
                  std::to_string(cols));
    for (int c = 0; c < cols; ++c) M(r, c) = data[r][c];
  }
  if (!M.allFinite()) throw Error("learned FK JSON: network field '" + key + "' is not finite");
  return M;
}

Eigen::VectorXd vector_from(const nlohmann::json& j, const std::string& key, int size,
                            const std::string& where) {
  const auto data = get_as<std::vector<double>>(j, key, where);
  if (static_cast<int>(data.size()) != size)
    throw Error("learned FK JSON: " + where + " field '" + key + "' has " +
                std::to_string(data.size()) + " values, expected " + std::to_string(size));
  Eigen::VectorXd v = Eigen::Map<const Eigen::VectorXd>(data.data(), size);
  if (!v.allFinite())
    throw Error("learned FK JSON: " + where + " field '" + key + "' is not finite");
  return v;
}

nlohmann::json ports_json(const MinMaxScaler& s, const std::vector<std::string>& names,
                          const std::vector<std::string>& units) {
  nlohmann::json ports = nlohmann::json::array();
  for (int i = 0; i < s.size(); ++i)
    ports.push_back({{"name", i < static_cast<int>(names.size()) ? names[i] : ""},
                     {"unit", i < static_cast<int>(units.size()) ? units[i] : ""},
                     {"min", s.min[i]},
                     {"max", s.max[i]}});
  return ports;
}

void ports_from(const nlohmann::json& j, const std::string& key, MinMaxScaler& s,
                std::vector<std::string>& names, std::vector<std::string>& units) {
  const nlohmann::json& ports = field(j, key, "network");
  if (!ports.is_array() || ports.empty())
    throw Error("learned FK JSON: network field '" + key + "' must be a non-empty array");
  Eigen::VectorXd lo(ports.size()), hi(ports.size());
  names.clear();
  units.clear();
  for (size_t i = 0; i < ports.size(); ++i) {
    const std::string where = key + "[" + std::to_string(i) + "]";
    names.push_back(get_as<std::string>(ports[i], "name", where));
    units.push_back(get_as<std::string>(ports[i], "unit", where));
    lo[i] = get_as<double>(ports[i], "min", where);
    hi[i] = get_as<double>(ports[i], "max", where);
  }
  try {
    s = MinMaxScaler::from_range(lo, hi);
  } catch (const Error& e) {
    throw Error("learned FK JSON: network field '" + key + "': " + e.what());
  }
}

}  // namespace

nlohmann::json to_json(const MlpFk& net) {
  return {{"hidden_activation", "tanh"},
          {"output_activation", "linear"},
          {"normalisation", "mapminmax to [-1, 1]: x_n = 2 (x - min) / (max - min) - 1"},
          {"weight_units", "normalised"},
          {"hidden", net.hidden()},
          {"inputs", ports_json(net.input_scale, net.input_names, net.input_units)},
          {"outputs", ports_json(net.output_scale, net.output_names, net.output_units)},
          {"W1", matrix_json(net.W1)},
          {"b1", vector_json(net.b1)},
          {"W2", matrix_json(net.W2)},
          {"b2", vector_json(net.b2)}};
}

MlpFk mlp_from_json(const nlohmann::json& j) {
  if (!j.is_object()) throw Error("learned FK JSON: the network is not an object");
  if (get_as<std::string>(j, "hidden_activation", "network") != "tanh" ||
      get_as<std::string>(j, "output_activation", "network") != "linear")
    throw Error("learned FK JSON: only tanh hidden and linear output layers are supported");
  MinMaxScaler in_scale, out_scale;
  std::vector<std::string> in_names, in_units, out_names, out_units;
  ports_from(j, "inputs", in_scale, in_names, in_units);
  ports_from(j, "outputs", out_scale, out_names, out_units);
  const int h = get_as<int>(j, "hidden", "network");
  if (h < 1 || h > MlpFk::kMaxHidden)
    throw Error("learned FK JSON: network field 'hidden' is " + std::to_string(h) +
                ", expected 1.." + std::to_string(MlpFk::kMaxHidden));
  MlpFk net = make_mlp(h, in_scale, out_scale);
  net.input_names = in_names;
  net.input_units = in_units;
  net.output_names = out_names;
  net.output_units = out_units;
  net.W1 = matrix_from(j, "W1", h, net.inputs());
  net.b1 = vector_from(j, "b1", h, "network");
  net.W2 = matrix_from(j, "W2", net.outputs(), h);
  net.b2 = vector_from(j, "b2", net.outputs(), "network");
  return net;
}

nlohmann::json to_json(const LearnedFk& model) {
  return {{"format", kFormat},
          {"version", kVersion},
          {"kind", model.kind == LearnedFk::Kind::Pure ? "pure" : "hybrid"},
          {"model", model.kind == LearnedFk::Kind::Pure
                        ? "y = net(q_in)"
                        : "y = FK_analytic(q) + net(q_in) (the network learns the residual)"},
          {"robot", model.robot},
          {"base_frame", model.base_frame},
          {"tip_frame", model.tip_frame},
          {"joint_names", model.analytic.joint_names()},
          {"input_joints", model.input_joints},
          {"q_fixed", vector_json(model.q_fixed)},
          {"orientation", model.orientation},
          {"network", to_json(model.net)}};
}

LearnedFk learned_fk_from_json(const nlohmann::json& j, const Chain& analytic) {
  if (get_as<std::string>(j, "format", "file") != kFormat)
    throw Error(std::string("learned FK JSON: format is not '") + kFormat + "'");
  const int version = get_as<int>(j, "version", "file");
  if (version != kVersion)
    throw Error("learned FK JSON: version " + std::to_string(version) + " is not supported");
  LearnedFk m;
  const std::string kind = get_as<std::string>(j, "kind", "file");
  if (kind == "pure") {
    m.kind = LearnedFk::Kind::Pure;
  } else if (kind == "hybrid") {
    m.kind = LearnedFk::Kind::Hybrid;
  } else {
    throw Error("learned FK JSON: kind '" + kind + "' is not pure or hybrid");
  }
  m.robot = get_as<std::string>(j, "robot", "file");
  m.base_frame = get_as<std::string>(j, "base_frame", "file");
  m.tip_frame = get_as<std::string>(j, "tip_frame", "file");
  m.orientation = get_as<bool>(j, "orientation", "file");
  const auto names = get_as<std::vector<std::string>>(j, "joint_names", "file");
  if (names != analytic.joint_names())
    throw Error("learned FK JSON: joint_names do not match the chain " + analytic.base_frame() +
                " -> " + analytic.tip_frame());
  m.analytic = analytic;
  m.input_joints = get_as<std::vector<int>>(j, "input_joints", "file");
  for (int i : m.input_joints)
    if (i < 0 || i >= analytic.dof())
      throw Error("learned FK JSON: input joint " + std::to_string(i) + " is not in the chain");
  m.q_fixed = vector_from(j, "q_fixed", analytic.dof(), "file");
  m.net = mlp_from_json(field(j, "network", "file"));
  if (m.net.inputs() != static_cast<int>(m.input_joints.size()) ||
      m.net.outputs() != m.output_size())
    throw Error("learned FK JSON: the network's sizes do not match input_joints / orientation");
  return m;
}

nlohmann::json to_json(const FkAccuracy& a) {
  nlohmann::json j = {{"samples", a.samples},
                      {"position_mean_mm", a.mean_mm},
                      {"position_max_mm", a.max_mm},
                      {"position_rmse_mm", a.rmse_mm}};
  if (a.orientation) {
    j["orientation_mean_deg"] = a.mean_deg;
    j["orientation_max_deg"] = a.max_deg;
  }
  return j;
}

// --- Training on a chain ----------------------------------------------------------------

namespace {

struct ResolvedOptions {
  std::vector<int> inputs;
  int lo = 0, hi = 0;  // hidden candidates
  int samples = 0, validation = 0, test = 0;
  std::vector<int> skipped;
};

int weights_of(int inputs, int hidden, int outputs) {
  return MlpFk::num_weights(inputs, hidden, outputs);
}

ResolvedOptions resolve(const Chain& chain, const LearnedFkOptions& o) {
  if (chain.dof() < 1) throw Error("learned FK: the chain has no moving joints");
  if (o.samples < 0) throw Error("samples must be >= 0 (0: automatic)");
  if (o.validation_samples < 0 || o.test_samples < 0)
    throw Error("validation and test samples must be >= 0 (0: automatic)");
  if (o.hidden < 0 || o.hidden > MlpFk::kMaxHidden)
    throw Error("hidden size " + std::to_string(o.hidden) + " is out of range (1.." +
                std::to_string(MlpFk::kMaxHidden) + ", or 0: search)");
  if (o.joints < -1 || o.joints > chain.dof())
    throw Error("joints " + std::to_string(o.joints) + ": the chain has " +
                std::to_string(chain.dof()) + " joints");
  if (!(o.range_fraction > 0.0 && o.range_fraction <= 1.0))
    throw Error("range fraction must be in (0, 1]");
  if (!(o.min_samples_per_weight > 0.0) || !(o.default_samples_per_weight > 0.0))
    throw Error("samples per weight must be > 0");
  if (o.train.max_epochs < 1) throw Error("epochs must be >= 1");
  if (o.train.restarts < 1) throw Error("restarts must be >= 1");
  ResolvedOptions r;
  if (o.joints == -1) {
    r.inputs = moving_joints(chain, o.orientation);
    if (r.inputs.empty()) throw Error("learned FK: no joint of the chain moves its tip");
  } else {
    const int n = o.joints == 0 ? chain.dof() : o.joints;
    for (int j = 0; j < n; ++j) r.inputs.push_back(j);
  }
  const int in = static_cast<int>(r.inputs.size()), out = fk_output_size(o.orientation);
  if (o.hidden > 0) {
    r.lo = r.hi = o.hidden;
  } else {
    std::tie(r.lo, r.hi) = hidden_size_range(in, out);
  }
  const int w_max = weights_of(in, r.hi, out);
  r.samples =
      o.samples > 0 ? o.samples : static_cast<int>(std::ceil(o.default_samples_per_weight * w_max));
  const auto needed = [&](int h) {
    return static_cast<int>(std::ceil(o.min_samples_per_weight * weights_of(in, h, out)));
  };
  if (r.samples < needed(r.lo)) {
    std::ostringstream msg;
    msg << r.samples << " training samples are too few for "
        << (o.hidden > 0 ? "a network" : "the smallest network") << " of hidden size " << r.lo
        << " (" << weights_of(in, r.lo, out) << " weights, " << in << " inputs, " << out
        << " outputs): at least " << needed(r.lo) << " needed (" << o.min_samples_per_weight
        << " per weight)";
    throw Error(msg.str());
  }
  while (r.hi > r.lo && r.samples < needed(r.hi)) r.skipped.insert(r.skipped.begin(), r.hi--);
  r.validation = o.validation_samples > 0 ? o.validation_samples : std::max(200, r.samples / 2);
  r.test = o.test_samples > 0 ? o.test_samples : std::max(500, r.samples / 2);
  return r;
}

Eigen::MatrixXd outputs_of(const Chain& chain, const Eigen::MatrixXd& Q, bool orientation) {
  Eigen::MatrixXd Y(fk_output_size(orientation), Q.cols());
  for (Eigen::Index c = 0; c < Q.cols(); ++c)
    fk_outputs(chain.tip_pose(Q.col(c)), orientation, Y.col(c));
  return Y;
}

Eigen::MatrixXd rows_of(const Eigen::MatrixXd& Q, const std::vector<int>& rows) {
  Eigen::MatrixXd X(rows.size(), Q.cols());
  for (size_t i = 0; i < rows.size(); ++i) X.row(i) = Q.row(rows[i]);
  return X;
}

struct FkAccumulator {
  double sum = 0, sum_sq = 0, max = 0, sum_deg = 0, max_deg = 0;
  int n = 0;
  bool orientation = false;
  void add(const Eigen::Isometry3d& model, const Eigen::Isometry3d& ref, bool orientation) {
    const double e = (model.translation() - ref.translation()).norm() * 1e3;
    sum += e;
    sum_sq += e * e;
    max = std::max(max, e);
    if (orientation) {
      this->orientation = true;
      const double deg =
          Eigen::AngleAxisd(model.linear().transpose() * ref.linear()).angle() * 180.0 / M_PI;
      sum_deg += deg;
      max_deg = std::max(max_deg, deg);
    }
    ++n;
  }
  FkAccuracy result() const {
    FkAccuracy a;
    a.samples = n;
    a.orientation = orientation;
    if (n == 0) return a;
    a.mean_mm = sum / n;
    a.rmse_mm = std::sqrt(sum_sq / n);
    a.max_mm = max;
    a.mean_deg = sum_deg / n;
    a.max_deg = max_deg;
    return a;
  }
};

}  // namespace

FkAccuracy fk_accuracy(const LearnedFk& model, const Chain& reference, const Eigen::MatrixXd& Q) {
  if (Q.rows() != model.dof() || reference.dof() != model.dof())
    throw Error("accuracy: configurations, model and reference have different joint counts");
  LearnedFkData data(model);
  FkAccumulator acc;
  for (Eigen::Index c = 0; c < Q.cols(); ++c)
    acc.add(model.pose(Q.col(c), data), reference.tip_pose(Q.col(c)), model.orientation);
  return acc.result();
}

FkAccuracy fk_accuracy(const Chain& model, const Chain& reference, const Eigen::MatrixXd& Q) {
  if (Q.rows() != model.dof() || reference.dof() != model.dof())
    throw Error("accuracy: configurations, model and reference have different joint counts");
  FkAccumulator acc;
  for (Eigen::Index c = 0; c < Q.cols(); ++c)
    acc.add(model.tip_pose(Q.col(c)), reference.tip_pose(Q.col(c)), true);
  return acc.result();
}

void check_learned_fk_options(const Chain& chain, const LearnedFkOptions& options) {
  resolve(chain, options);
}

LearnedFkResult learn_fk(const Chain& chain, const LearnedFkOptions& o, const Chain* truth) {
  const Clock::time_point start = Clock::now();
  const ResolvedOptions r = resolve(chain, o);
  if (truth != nullptr && truth->joint_names() != chain.joint_names())
    throw Error("learned FK: the truth chain " + truth->base_frame() + " -> " + truth->tip_frame() +
                " does not have the joints of " + chain.base_frame() + " -> " + chain.tip_frame());
  const int dof = chain.dof();
  LearnedFkResult result;
  result.input_joints = r.inputs;
  result.skipped_hidden = r.skipped;
  result.train_samples = r.samples;
  result.validation_samples = r.validation;
  result.test_samples = r.test;

  // Joints that are no inputs sit at q_fixed in every sample.
  Eigen::VectorXd q_fixed(dof);
  for (int j = 0; j < dof; ++j) {
    double lo, hi;
    joint_interval(chain, j, 1.0, lo, hi);
    q_fixed[j] = std::clamp(o.q_fixed_value, lo, hi);
  }
  std::vector<bool> is_input(dof, false);
  for (int j : r.inputs) is_input[j] = true;
  const auto sample = [&](int n, std::uint64_t stream) {
    Eigen::MatrixXd Q =
        sample_configurations(chain, n, derive_seed(o.seed, stream), o.range_fraction);
    for (int j = 0; j < dof; ++j)
      if (!is_input[j]) Q.row(j).setConstant(q_fixed[j]);
    return Q;
  };
  const Eigen::MatrixXd Q_train = sample(r.samples, 1), Q_val = sample(r.validation, 2),
                        Q_test = sample(r.test, 3);
  const Eigen::MatrixXd X_train = rows_of(Q_train, r.inputs), X_val = rows_of(Q_val, r.inputs);

  const int in = static_cast<int>(r.inputs.size());
  Eigen::VectorXd in_lo(in), in_hi(in);
  std::vector<std::string> in_names, in_units;
  for (int i = 0; i < in; ++i) {
    const int j = r.inputs[i];
    joint_interval(chain, j, o.range_fraction, in_lo[i], in_hi[i]);
    in_names.push_back(chain.joint_names()[j]);
    in_units.push_back(chain.joint_types()[j] == JointType::Prismatic ? "m" : "rad");
  }
  const MinMaxScaler in_scale = MinMaxScaler::from_range(in_lo, in_hi);

  const Chain& reference = truth != nullptr ? *truth : chain;
  const Eigen::MatrixXd Y_train = outputs_of(reference, Q_train, o.orientation);
  const Eigen::MatrixXd Y_val = outputs_of(reference, Q_val, o.orientation);
  const std::vector<std::string> out_names = fk_output_names(o.orientation);
  std::vector<std::string> out_units(out_names.size(), "1");
  for (int k = 0; k < 3; ++k) out_units[k] = "m";

  HiddenSearchOptions so;
  so.min_hidden = r.lo;
  so.max_hidden = r.hi;
  so.train = o.train;
  so.train.seed = derive_seed(o.seed, 4);

  const auto make_model = [&](LearnedFk::Kind kind, MlpFk net) {
    LearnedFk m;
    m.kind = kind;
    m.orientation = o.orientation;
    net.input_names = in_names;
    net.input_units = in_units;
    net.output_names = out_names;
    if (kind == LearnedFk::Kind::Hybrid)
      for (std::string& n : net.output_names) n = "d" + n;
    net.output_units = out_units;
    m.net = std::move(net);
    m.input_joints = r.inputs;
    m.q_fixed = q_fixed;
    m.analytic = chain;
    m.base_frame = chain.base_frame();
    m.tip_frame = chain.tip_frame();
    return m;
  };

  {
    const Clock::time_point t0 = Clock::now();
    if (o.progress) so.progress = [&](const HiddenCandidate& c) { o.progress("pure", c); };
    result.pure.search = search_hidden_size(in_scale, MinMaxScaler::fit(Y_train), X_train, Y_train,
                                            X_val, Y_val, so);
    result.model = make_model(LearnedFk::Kind::Pure, result.pure.search.best);
    result.pure.accuracy = fk_accuracy(result.model, reference, Q_test);
    result.pure.seconds = seconds_since(t0);
  }
  if (truth != nullptr) {
    const Clock::time_point t0 = Clock::now();
    const Eigen::MatrixXd R_train = Y_train - outputs_of(chain, Q_train, o.orientation);
    const Eigen::MatrixXd R_val = Y_val - outputs_of(chain, Q_val, o.orientation);
    if (o.progress) so.progress = [&](const HiddenCandidate& c) { o.progress("hybrid", c); };
    result.hybrid.search = search_hidden_size(in_scale, MinMaxScaler::fit(R_train), X_train,
                                              R_train, X_val, R_val, so);
    result.model = make_model(LearnedFk::Kind::Hybrid, result.hybrid.search.best);
    result.hybrid.accuracy = fk_accuracy(result.model, *truth, Q_test);
    result.hybrid.seconds = seconds_since(t0);
    result.has_hybrid = true;
    result.analytic_vs_truth = fk_accuracy(chain, *truth, Q_test);
  }
  result.seconds = seconds_since(start);
  return result;
}

}  // namespace trajcal
