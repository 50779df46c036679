#pragma once
// Tendon calibration of the planar parallel continuum robot (issue #8 item 6): from motor
// readings and tracker end-effector positions (a PCR log, problems/pcr_logs.hpp, aligned in
// time), fit per arm the effective tendon ratio, the motor zero offset and the tendon slack
// dead-band, plus the base positions and the effective arm length, with the constant-curvature
// model (problems/pcr_model.hpp) or the Kirchhoff-rod model (solvers/pcr_rod.hpp).
//
// Motor side, per arm i with motor reading q_i [rad] (G, r_m, l_t from the robot file):
//   x_i     = r_m (q_i - o_i) / (G rho_i)   spindle winding as a tendon length [m]
//   dl_i    = dz(x_i, w_i / 2)              tendon displacement past the slack band [m]
//             (dz(x, h) = x - h sign x for |x| > h, else 0: the band is a dead zone around
//             straight, as PcrMotorParameters::TendonSlack::DeadZone simulates it)
//   kappa_i = dl_i / (l l_t)                curvature (Eq. 1) [1/m]
// Away from the band, q_i - o_i = rho_i k kappa_i with k = G l l_t / r_m the robot file's
// motor angle per curvature: rho_i is arm i's effective tendon ratio (l_t / r_m)_i relative
// to the file's (l_t and r_m themselves are not separable), o_i the reading at straight arm,
// w_i the band's total width in tendon metres (one shared width by default).
// End effector: CC forward kinematics of kappa with bases O_i and arm length l; or the rod
// model at the effective motor angles G dl_i / r_m under the table friction mu N (a fitted
// parameter). Without friction the rod model gives the CC end effector (pcr_rod.hpp), so it
// only pays off when the end effector drags on the table. Friction has memory (the EE stays
// held off its frictionless equilibrium while the motors rest, it lags at reversals), so from
// a whole log the rod model is replayed through the motor stream (replay_rate, default 50 Hz)
// with the implicit friction of the simulator's plant (PcrRodLoads::dt: the friction opposes
// the EE's own motion since the previous step); from aligned samples alone (and with
// replay_rate 0) each sample is solved on its own with the friction opposing the EE velocity
// J_cc(kappa) kappa_dot estimated from the motor velocities, which misses that memory.
//
// The fit: Ceres Levenberg-Marquardt over the free parameters, one 2-D residual block
// (predicted - measured EE) per sample under a robust loss; the Jacobian is taken by finite
// differences over all samples at once (the rod model needs one rod model per parameter set).
// Identifiability: before the fit the Jacobian at the initial values goes through
// analyse_identifiability (calibration/identifiability.hpp, priority: bases, arm length,
// ratios, zero offsets, dead-band, friction); parameters it removes keep their initial values
// and are listed with the reason. After the fit: covariance s^2 (J^T W J)^-1 (W the robust
// loss's weights, s^2 the weighted residual variance), 1-sigma values, correlations, and
// warnings for strongly correlated pairs (e.g. arm length and tendon ratios), bounds reached,
// arms that bent to one side only (zero offset and dead-band then are not separable), and a
// held-out error well above the fitted one. The tracker must report in the robot frame: the
// bases are then absolute (a tracker-frame registration fitted alongside would make a common
// shift of the bases a gauge freedom; it is not fitted here).
#include <Eigen/Core>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "problems/pcr_logs.hpp"
#include "problems/pcr_model.hpp"
#include "solvers/pcr_rod.hpp"

namespace trajcal {

enum class PcrEeModel { Cc, Rod };
const char* to_string(PcrEeModel model);                 // "cc", "rod"
PcrEeModel parse_pcr_ee_model(const std::string& name);  // throws trajcal::Error

struct TendonParameters {
  PcrArmVector ratio;        // rho_i: effective (l_t / r_m)_i over the robot file's; 1 = nominal
  PcrArmVector zero_offset;  // o_i: motor reading at straight arm [rad]
  PcrArmVector deadband;     // w_i: total width of the tendon slack band [m]
  double friction = 0.0;     // mu N of the EE on the table [N] (rod model)

  static TendonParameters nominal(int arms);  // ratio 1, offsets 0, no band, no friction
  // Throws trajcal::Error unless every vector has `arms` finite entries, ratio > 0,
  // deadband >= 0, friction >= 0.
  void validate(int arms) const;
};

// Curvatures [1/m] from motor readings; with qdot given, *kappa_dot their rates [1/(m s)]
// (0 inside the slack band).
PcrArmVector tendon_curvatures(const PcrParameters& robot, const TendonParameters& tendons,
                               const PcrArmVector& q, const PcrArmVector* qdot = nullptr,
                               PcrArmVector* kappa_dot = nullptr);

struct PcrEeErrorStats {
  int samples = 0;
  int failures = 0;  // samples the model had no solution for (left out of the figures)
  double rmse = 0.0, mean = 0.0, max = 0.0;  // |predicted - measured| [m]
};

// Predicted EE of each sample ([m]; NaN where the model has no solution). Returns the number
// of failures. Throws trajcal::Error for invalid parameters.
int predict_pcr_ee(PcrEeModel model, const PcrParameters& robot, const TendonParameters& tendons,
                   const std::vector<PcrAlignedSample>& samples, std::vector<Eigen::Vector2d>* ee,
                   const PcrRodOptions& rod = {});
PcrEeErrorStats pcr_ee_errors(PcrEeModel model, const PcrParameters& robot,
                              const TendonParameters& tendons,
                              const std::vector<PcrAlignedSample>& samples,
                              const PcrRodOptions& rod = {});

struct TendonCalibrationOptions {
  PcrEeModel model = PcrEeModel::Cc;
  double holdout = 0.3;    // fraction of the samples held out of the fit (seeded random split)
  std::uint64_t seed = 1;  // of the split
  // At most this many fit / held-out samples, evenly spread in time (0 = all for the CC model
  // and the rod replay, 150 fit and 300 held-out samples for per-sample rod solves: one rod
  // solve per sample and parameter per Jacobian).
  int max_fit_samples = 0;
  int max_holdout_samples = 0;
  // Parameter masks: a group left false keeps its initial values.
  bool fit_ratio = true, fit_zero_offset = true, fit_deadband = true;
  bool fit_arm_length = true, fit_bases = true;
  bool fit_friction = true;  // rod model only (the CC model has no loads)
  // Single parameters kept at their initial values, by name or prefix: "ratio[1]",
  // "zero_offset", "deadband", "arm_length", "base[0]" (both coordinates), "base[1].y",
  // "friction". Unknown names throw trajcal::Error.
  std::vector<std::string> fixed;
  bool per_arm_deadband = false;  // one band width per tendon instead of one shared
  enum class Loss { None, Huber, Cauchy };
  Loss loss = Loss::Huber;
  double loss_scale = 0.002;  // [m]: residuals beyond it count as outliers
  int max_iterations = 100;
  double correlation_warning = 0.95;  // |correlation| above it is reported
  double rank_tolerance = 1e-6;       // identifiability, relative (unit-length columns)
  // Rod model from a log: replay rate of the motor stream [Hz] (0 = per-sample solves). The
  // replay's cost is one rod solve per replayed motor sample and parameter per Jacobian.
  double replay_rate = 50.0;
  bool rod_start_from_cc = true;  // the rod fit starts from a CC fit of the same samples
  PcrAlignOptions align;          // calibrate_tendons(robot, log, ...)
  PcrRodOptions rod = [] {
    PcrRodOptions o;
    o.integrator = PcrRodOptions::Integrator::FixedStep;
    o.fixed_steps = 20;  // RK4: ~2e-6 m at max curvature, far less at working curvatures
    o.residual_tol = 1e-10;
    o.friction_eps = 2e-3;  // the simulator's plant (planners/pcr_sim.hpp)
    return o;
  }();
};

struct TendonCalibrationParameter {
  std::string name;  // "ratio[0]", "zero_offset[1]", "deadband", "arm_length", "base[0].x", ...
  std::string unit;  // "1", "rad", "m", "N"
  double initial = 0.0, value = 0.0;
  double sigma = 0.0;   // 1-sigma standard deviation (0 when not fitted)
  bool fitted = false;  // false: masked, fixed by name, or dropped as unidentifiable
};

enum class TendonCalibrationStatus {
  Converged,
  NoConvergence,  // the iteration limit was reached (the values are the last iterate)
  Failed,         // not enough samples, the solver failed; see message
};
const char* to_string(TendonCalibrationStatus status);

struct TendonCalibrationResult {
  TendonCalibrationStatus status = TendonCalibrationStatus::Failed;
  std::string message;
  PcrEeModel model = PcrEeModel::Cc;
  PcrParameters robot;       // fitted arm length and bases; the rest as given
  TendonParameters tendons;  // fitted
  std::vector<TendonCalibrationParameter> parameters;  // every parameter of the model
  std::vector<std::string> dropped;       // "name: reason" for parameters found unidentifiable
  std::vector<std::string> warnings;      // identifiability and data-coverage warnings
  std::vector<std::string> fitted_names;  // rows / columns of covariance and correlation
  Eigen::MatrixXd covariance, correlation;
  double condition_number = 0.0;  // of the column-normalised Jacobian at the solution
  double residual_sigma = 0.0;    // s: residual standard deviation per axis [m]
  PcrEeErrorStats fit_before, fit_after, holdout_before, holdout_after;
  int aligned_samples = 0, fit_samples = 0, holdout_samples = 0;
  int outliers = 0;  // fit samples with |residual| > loss_scale at the solution
  int iterations = 0;
  double initial_cost = 0.0, final_cost = 0.0;  // Ceres cost (robust loss, 1/2 sum)
  double fit_time_s = 0.0, total_time_s = 0.0;
  long model_evaluations = 0;  // model solves during the fit (per sample or replay step)
  bool replayed = false;       // the rod model was replayed through the motor stream
  int replay_steps = 0;        // steps of one replay

  bool ok() const { return status == TendonCalibrationStatus::Converged; }
  const TendonCalibrationParameter* find(const std::string& name) const;
};

// `samples`: aligned samples (align_pcr_log); `robot`: the nominal robot (arm length, bases,
// l_t, G, r_m, beam); `initial`: starting tendon values (default nominal). Throws
// trajcal::Error for invalid options or parameters; an unusable data set (too few samples for
// the parameters) returns status Failed with a message.
TendonCalibrationResult calibrate_tendons(const PcrParameters& robot,
                                          const std::vector<PcrAlignedSample>& samples,
                                          const TendonCalibrationOptions& options = {},
                                          const TendonParameters* initial = nullptr);
// From a whole log: aligned with options.align; the rod model replays the motor stream (see
// replay_rate). Throws trajcal::Error when the log's motor count differs from the robot's.
TendonCalibrationResult calibrate_tendons(const PcrParameters& robot, const PcrLog& log,
                                          const TendonCalibrationOptions& options = {},
                                          const TendonParameters* initial = nullptr);

// The calibrated robot file (YAML, written to a temporary file and renamed): `name`, the pcr:
// block with the fitted arm length and bases, the nominal l_t, G, r_m, and the per-arm ratios,
// zero offsets and dead-bands as its tendon_calibration (PcrTendonCalibration, which
// PcrModel::curvature(arm, q) / motor_angle(arm, kappa) apply); the table friction, a property
// of the set-up, goes into a comment and the report.
void write_calibrated_pcr_yaml(const TendonCalibrationResult& result, const std::string& path,
                               const std::string& name);
// Report: parameters with sigma, errors before / after, warnings, correlation, timing.
nlohmann::json tendon_calibration_report(const TendonCalibrationResult& result);

}  // namespace trajcal
