#pragma once
// Learned forward kinematics (DESIGN.md "Neural forward kinematics", the dual-arm paper's
// §3.1.2 and Algorithm 1): a one-hidden-layer network
//   yn = W2 tanh(W1 xn + b1) + b2,   xn, yn in [-1, 1] (MATLAB mapminmax)
// from joint angles to the end-effector position (and optionally orientation), trained by
// Levenberg-Marquardt (MATLAB trainlm) as a Ceres problem over all weights, with the hidden
// size chosen on a held-out validation set. A hybrid model learns only the residual on top of
// an analytic (possibly calibrated) FK: y = FK_analytic(q) + MLP(q).
//
// Outputs of a chain's tip (fk_outputs): position [m] (3 values), then, with orientation, the
// first two columns of the rotation matrix (6 values: continuous, unlike Euler angles or
// rotation vectors); a predicted rotation is re-orthonormalised by Gram-Schmidt.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "problems/chain.hpp"

namespace trajcal {

// x_n = 2 (x - min) / (max - min) - 1 per component (MATLAB mapminmax to [-1, 1]). A constant
// component (max - min below 1e-12 of its magnitude) maps to 0. Build it with fit / from_range:
// they also fill the cached centre and half-widths that normalise / denormalise use.
struct MinMaxScaler {
  Eigen::VectorXd min, max;
  Eigen::VectorXd center, half, inv_half;  // (min + max) / 2, (max - min) / 2, 1 / half or 0

  // Ranges of the columns of `samples` (one sample per column).
  static MinMaxScaler fit(const Eigen::MatrixXd& samples);
  static MinMaxScaler from_range(const Eigen::VectorXd& min, const Eigen::VectorXd& max);
  int size() const { return static_cast<int>(min.size()); }
  // d x_n / d x of component i.
  double gain(int i) const;
  // Allocation-free; in and out may alias.
  void normalise(const double* x, double* xn) const;
  void denormalise(const double* xn, double* x) const;
};

class MlpFk;

// Per-thread scratch of MlpFk::evaluate / jacobian.
struct MlpFkData {
  MlpFkData() = default;
  explicit MlpFkData(const MlpFk& net);
  Eigen::VectorXd xn, a, yn;  // normalised input, hidden activations, normalised output
};

// The network. Weights act on normalised values; evaluate() takes and returns physical ones.
// Flat weight layout (get_weights / set_weights / weight_jacobian, and the Ceres parameter
// block): W1 row-major (hidden x inputs), b1, W2 row-major (outputs x hidden), b2.
class MlpFk {
 public:
  using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  static constexpr int kMaxHidden = 512;

  MlpFk() = default;
  // Zero weights, identity-like scalers ([-1, 1]); throws trajcal::Error on sizes < 1 or a
  // hidden size above kMaxHidden.
  MlpFk(int inputs, int hidden, int outputs);

  static int num_weights(int inputs, int hidden, int outputs) {
    return hidden * (inputs + 1) + outputs * (hidden + 1);
  }
  int inputs() const { return static_cast<int>(W1.cols()); }
  int hidden() const { return static_cast<int>(W1.rows()); }
  int outputs() const { return static_cast<int>(W2.rows()); }
  int num_weights() const { return num_weights(inputs(), hidden(), outputs()); }

  void get_weights(Eigen::Ref<Eigen::VectorXd> w) const;
  Eigen::VectorXd weights() const;
  void set_weights(const Eigen::Ref<const Eigen::VectorXd>& w);

  // y = net(x), physical units. Allocation-free.
  void evaluate(const Eigen::Ref<const Eigen::VectorXd>& x, Eigen::Ref<Eigen::VectorXd> y,
                MlpFkData& data) const;
  // Convenience (allocates).
  Eigen::VectorXd operator()(const Eigen::Ref<const Eigen::VectorXd>& x) const;
  // dy/dx (outputs x inputs, physical units) and y. Allocation-free.
  void jacobian(const Eigen::Ref<const Eigen::VectorXd>& x, Eigen::Ref<Eigen::VectorXd> y,
                Eigen::Ref<Eigen::MatrixXd> J, MlpFkData& data) const;
  // Normalised forward pass with the flat weights w: yn and, when J is not null, d yn / d w
  // (outputs x num_weights, row-major). `a` holds hidden() values of scratch.
  static void forward(const double* w, int inputs, int hidden, int outputs, const double* xn,
                      double* a, double* yn, double* J);

  RowMatrix W1, W2;
  Eigen::VectorXd b1, b2;
  MinMaxScaler input_scale, output_scale;
  // Names and units of the inputs and outputs (saved with the network; may be empty).
  std::vector<std::string> input_names, input_units, output_names, output_units;
};

// --- Training ----------------------------------------------------------------------------

enum class MlpLinearSolver { Auto, DenseQr, DenseNormalCholesky };

struct MlpTrainOptions {
  int max_epochs = 1000;    // accepted LM steps (trainlm epochs)
  double goal_mse = 1e-6;   // on normalised outputs: stop once the training MSE is below
  int restarts = 1;         // independent initialisations; the lowest training MSE wins
  std::uint64_t seed = 1;   // Nguyen-Widrow initialisation
  double time_limit_s = 0;  // per training run (all restarts); 0: none
  int threads = 1;          // Ceres evaluation threads
  // Auto: dense QR for up to kQrMaxWeights weights, dense normal Cholesky above.
  MlpLinearSolver linear_solver = MlpLinearSolver::Auto;
  static constexpr int kQrMaxWeights = 40;
};

enum class MlpTrainStatus { GoalReached, MaxEpochs, Converged, TimeLimit, Failed };
const char* to_string(MlpTrainStatus status);

struct MlpTrainResult {
  MlpTrainStatus status = MlpTrainStatus::Failed;
  int epochs = 0;          // accepted LM steps of the winning restart
  int iterations = 0;      // LM iterations, accepted and rejected, of all restarts
  double train_mse = 0;    // normalised, at the returned weights
  double initial_mse = 0;  // of the winning restart
  int restart = 0;         // index of the winning restart
  double seconds = 0;
  std::string message;  // Ceres' message of the winning restart
};

// Trains `net` (its sizes and scalers must be set: see make_mlp) on X (inputs x N) -> Y
// (outputs x N), physical units. Nguyen-Widrow initialisation from options.seed (restart r
// uses a stream derived from seed and r), then Levenberg-Marquardt over all weights: one Ceres
// residual block per sample (outputs() residuals, analytic Jacobian), stopped at goal_mse by a
// callback or after max_epochs accepted steps. Throws trajcal::Error on mismatched sizes.
MlpTrainResult train_mlp(MlpFk& net, const Eigen::MatrixXd& X, const Eigen::MatrixXd& Y,
                         const MlpTrainOptions& options = {});

// A network with the given sizes and scalers, weights zero.
MlpFk make_mlp(int hidden, const MinMaxScaler& input_scale, const MinMaxScaler& output_scale);

// Normalised-output MSE of the network on (X, Y).
double mlp_mse(const MlpFk& net, const Eigen::MatrixXd& X, const Eigen::MatrixXd& Y);

// DESIGN.md's hidden-size range: floor(sqrt(in + out)) + 1 .. floor(sqrt(in + out)) + 10.
std::pair<int, int> hidden_size_range(int inputs, int outputs);

struct HiddenCandidate {
  int hidden = 0, weights = 0;
  double validation_mse = 0;  // normalised
  MlpTrainResult train;
};

struct HiddenSearchOptions {
  int min_hidden = 0, max_hidden = 0;  // 0: hidden_size_range
  MlpTrainOptions train;
  std::function<void(const HiddenCandidate&)> progress;  // after each candidate
};

struct HiddenSearchResult {
  MlpFk best;
  int best_index = -1;  // into candidates
  std::vector<HiddenCandidate> candidates;
  double seconds = 0;
};

// Trains one network per hidden size in [min_hidden, max_hidden] on the training set and keeps
// the one with the lowest validation MSE. Every candidate uses the same training seed.
HiddenSearchResult search_hidden_size(const MinMaxScaler& input_scale,
                                      const MinMaxScaler& output_scale,
                                      const Eigen::MatrixXd& X_train,
                                      const Eigen::MatrixXd& Y_train, const Eigen::MatrixXd& X_val,
                                      const Eigen::MatrixXd& Y_val,
                                      const HiddenSearchOptions& options = {});

// --- Forward kinematics of a chain -------------------------------------------------------

// 3 (position) or 9 (position + rotation columns x, y).
inline int fk_output_size(bool orientation) {
  return orientation ? 9 : 3;
}
// The outputs of a tip pose, as above. Allocation-free.
void fk_outputs(const Eigen::Isometry3d& pose, bool orientation, Eigen::Ref<Eigen::VectorXd> y);
// The pose from outputs (rotation by Gram-Schmidt of the two columns; identity without).
Eigen::Isometry3d pose_from_outputs(const Eigen::Ref<const Eigen::VectorXd>& y, bool orientation);
std::vector<std::string> fk_output_names(bool orientation);

// Uniform random configurations within the chain's limits (unbounded joints: [-pi, pi]),
// dof x n, from a std::mt19937_64 seeded with `seed`. `range_fraction` in (0, 1] shrinks each
// interval about its middle.
Eigen::MatrixXd sample_configurations(const Chain& chain, int n, std::uint64_t seed,
                                      double range_fraction = 1.0);

// Chain joints (indices) whose motion changes the outputs: joints with a zero Jacobian column
// (position rows; all rows with orientation) on every one of 64 random configurations are left
// out (a spherical wrist does not move its own centre).
std::vector<int> moving_joints(const Chain& chain, bool orientation);

class LearnedFk;

struct LearnedFkData {
  LearnedFkData() = default;
  explicit LearnedFkData(const LearnedFk& model);
  MlpFkData net;
  Eigen::VectorXd x, y;  // network input and output
};

// A trained model of one chain. Pure: y = MLP(q_in); hybrid: y = FK_analytic(q) + MLP(q_in).
// q_in are the chain joints listed in input_joints; the other joints do not reach the network
// (for the analytic part they take the values of q).
class LearnedFk {
 public:
  enum class Kind { Pure, Hybrid };

  Kind kind = Kind::Pure;
  bool orientation = false;
  MlpFk net;
  std::vector<int> input_joints;  // chain joint indices
  Eigen::VectorXd q_fixed;        // chain-sized: values of the joints that are not inputs
  Chain analytic;                 // the chain (hybrid: its FK is the base of the residual)
  std::string robot, base_frame, tip_frame;

  int dof() const { return static_cast<int>(q_fixed.size()); }
  int output_size() const { return fk_output_size(orientation); }
  // Outputs (fk_outputs layout) at the chain configuration q (dof() values). Allocation-free.
  void evaluate(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Ref<Eigen::VectorXd> y,
                LearnedFkData& data) const;
  Eigen::Vector3d position(const Eigen::Ref<const Eigen::VectorXd>& q, LearnedFkData& data) const;
  Eigen::Isometry3d pose(const Eigen::Ref<const Eigen::VectorXd>& q, LearnedFkData& data) const;
};

// Network (and model) files: JSON with format "trajcal-learned-fk", version 1, the kind,
// robot / chain / joints, the scalers as per-input and per-output {name, unit, min, max},
// the activations and W1, b1, W2, b2 (row-major nested arrays, normalised units). Doubles are
// written with round-trip precision, so a loaded model computes identical outputs.
nlohmann::json to_json(const MlpFk& net);
MlpFk mlp_from_json(const nlohmann::json& j);  // throws trajcal::Error naming the field
nlohmann::json to_json(const LearnedFk& model);
// `analytic` is the chain the model was trained for (needed for a hybrid; checked against the
// stored joint names for both kinds).
LearnedFk learned_fk_from_json(const nlohmann::json& j, const Chain& analytic);

// --- Training on a chain -----------------------------------------------------------------

struct FkAccuracy {
  int samples = 0;
  double mean_mm = 0, max_mm = 0, rmse_mm = 0;  // position error
  bool orientation = false;                     // mean_deg / max_deg are set
  double mean_deg = 0, max_deg = 0;             // orientation error
};
nlohmann::json to_json(const FkAccuracy& a);

struct LearnedFkOptions {
  int samples = 0;             // training samples; 0: 10 per weight of the largest network
  int validation_samples = 0;  // 0: max(200, samples / 2)
  int test_samples = 0;        // 0: max(500, samples / 2)
  int hidden = 0;              // 0: search hidden_size_range
  bool orientation = false;
  // Network inputs: -1 moving_joints(), 0 all chain joints, k > 0 the first k joints (the
  // others held at q_fixed_value clamped into their limits).
  int joints = -1;
  double q_fixed_value = 0.0;
  double range_fraction = 1.0;        // of each joint interval that is sampled
  double min_samples_per_weight = 5;  // the paper's 5-10 samples per weight
  double default_samples_per_weight = 10;
  std::uint64_t seed = 1;  // samples and initialisation
  MlpTrainOptions train;
  std::function<void(const std::string& stage, const HiddenCandidate&)> progress;
};

struct LearnedFkSearch {
  HiddenSearchResult search;
  FkAccuracy accuracy;  // on the test set, against the reference FK
  double seconds = 0;
};

struct LearnedFkResult {
  LearnedFk model;       // the hybrid when a truth chain was given, else the pure
  LearnedFkSearch pure;  // pure network: against the reference FK
  bool has_hybrid = false;
  LearnedFkSearch hybrid;        // residual network on the analytic FK, against the truth
  FkAccuracy analytic_vs_truth;  // the nominal analytic FK against the truth (hybrid only)
  std::vector<int> input_joints;
  std::vector<int> skipped_hidden;  // candidates left out: too few samples per weight
  int train_samples = 0, validation_samples = 0, test_samples = 0;
  double seconds = 0;
};

// Options are checked before any training (trajcal::Error naming the option: too few samples
// for the weights, hidden size out of range, joints beyond the chain). Samples: uniform random
// configurations within the limits, separate seeded streams for training / validation / test.
// Without `truth` the network learns `chain`'s FK and is scored against it. With `truth` (the
// same joints; a perturbed or calibrated robot standing in for measurements) both a pure
// network and the hybrid are trained on the same truth samples and scored against the truth.
void check_learned_fk_options(const Chain& chain, const LearnedFkOptions& options);
LearnedFkResult learn_fk(const Chain& chain, const LearnedFkOptions& options,
                         const Chain* truth = nullptr);

// Accuracy of `model` against `reference` on the configurations Q (dof x n).
FkAccuracy fk_accuracy(const LearnedFk& model, const Chain& reference, const Eigen::MatrixXd& Q);
// Accuracy of one analytic chain against another.
FkAccuracy fk_accuracy(const Chain& model, const Chain& reference, const Eigen::MatrixXd& Q);

}  // namespace trajcal
