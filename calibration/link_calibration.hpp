#pragma once
// Link (kinematic) calibration of a serial chain from measured marker positions and joint
// readings (README.md has the full description).
//
// Measurement model, marker k at configuration q, in the measurement (tracker) frame:
//   p_k(q) = T_base * B0 * S_1(q_1) * ... * S_n(q_n) * T_tail * m_k
// T_base = base_reference * Trans(base.x, .y, .z) * Rot(base.rx, .ry, .rz)  (the correction in
// the robot's base frame, so base.z moves along the base z axis; base_reference is the rigid
// registration of the nominal model to the data); B0 chain base frame -> model frame 0
// (identity for DH tables read from the robot file and for the urdf model); T_tail last model
// frame -> chain tip frame; m_k the marker position in the tip frame (marker<k>.x/.y/.z). The
// joint segments S_i, with nominal values from the robot and corrections as parameters:
//   dh  (standard): Rz(theta + dtheta + q) Tz(d + dd) Tx(a + da) Rx(alpha + dalpha) [Ry(beta)]
//   mdh (Craig):    Rx(alpha + dalpha) Tx(a + da) [Ry(beta)] Rz(theta + dtheta + q) Tz(d + dd)
//   urdf:           Pre * Trans(x, y, z) * Origin * Rot(rx, ry, rz) * Motion(axis, q)
// (prismatic rows add q to d, URDF prismatic joints translate along the axis). Rows whose
// nominal axes are nearly parallel (|cos alpha| > cos 1 deg) use Hayati's rotation beta about
// y instead of dd: there d is ill-defined (it jumps with tiny axis tilts) and dd of consecutive
// parallel rows are redundant. Pre is the fixed transform from the previous moving joint's child
// link to this joint's parent link, Origin the joint's URDF origin; (x, y, z) corrects the
// URDF xyz in the parent frame and (rx, ry, rz) is a rotation vector in the joint frame (rz is
// the joint offset for a z axis). Rotation vectors use the exact exponential map.
//
// DH parameters for chains that are not a DH table of the robot file (URDF robots, a sub-chain,
// or the other convention) are derived numerically from the joint axes at q = 0 (Khalil's
// standard-DH / Craig's modified-DH construction: common normals between consecutive axes,
// the foot of the previous origin for parallel axes, frame 0 on the first axis and frame n =
// frame n-1 (standard) or on the common normal (modified)); the derived model reproduces the
// chain's FK to 1e-9 m / 1e-9 rad or construction throws.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "calibration/identifiability.hpp"
#include "calibration/measurements_csv.hpp"
#include "problems/robot.hpp"

namespace trajcal {

enum class LinkModel { Dh, Mdh, Urdf };
const char* to_string(LinkModel model);
LinkModel parse_link_model(const std::string& text);  // dh | mdh | urdf; throws trajcal::Error

// dh when the robot file is a DH table, urdf otherwise.
LinkModel default_link_model(const Robot& robot);

enum class RobustLoss { None, Huber, Cauchy };
const char* to_string(RobustLoss loss);
RobustLoss parse_robust_loss(const std::string& text);  // none | huber | cauchy

enum class ParameterGroup { Base, Marker, Joint };
enum class ParameterUnit { Length, Angle };  // m, rad

struct CalibrationParameter {
  std::string name;  // "base.rz", "marker2.x", "<joint>.theta|d|beta|a|alpha|x|y|z|rx|ry|rz"
  ParameterGroup group = ParameterGroup::Joint;
  ParameterUnit unit = ParameterUnit::Length;
  std::string kind;      // the part after the dot
  int joint = -1;        // chain joint index (Joint group)
  int marker = -1;       // marker index (Marker group)
  double nominal = 0.0;  // the nominal DH/URDF value the correction adds to (0 for base/urdf)
};

// One moving joint of the model with its nominal geometry.
struct CalibrationJoint {
  std::string name;
  bool prismatic = false;
  // dh / mdh rows (rad, m); hayati rows use beta instead of a d correction.
  double theta = 0.0, d = 0.0, a = 0.0, alpha = 0.0;
  bool hayati = false;
  // urdf structure (every model keeps it: the URDF export needs it).
  Eigen::Isometry3d pre = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d origin = Eigen::Isometry3d::Identity();
  Eigen::Vector3d axis = Eigen::Vector3d::UnitZ();
  // dh / mdh: the URDF joint frame relative to the frame the DH row moves (a constant that
  // commutes with the joint motion); the URDF export applies it to the calibrated DH frames.
  Eigen::Isometry3d dh_to_joint = Eigen::Isometry3d::Identity();
  double lower = 0.0, upper = 0.0;  // limits used to draw poses (continuous: -pi..pi)
};

struct ArmModelOptions {
  LinkModel model = LinkModel::Dh;
  int num_markers = 1;                        // 1..3
  std::vector<Eigen::Vector3d> marker_guess;  // tip frame, m; empty: all at the tip origin
  bool hayati = true;                         // false: plain d corrections also on parallel axes
  double parallel_threshold = 1.0 * M_PI / 180.0;  // rad, for the Hayati rule
};

// The parameterised measurement model of one chain. Immutable except for the base reference.
class ArmCalibrationModel {
 public:
  ArmCalibrationModel() = default;
  // Throws trajcal::Error: unknown chain, mimic joints, bad marker count, a DH derivation that
  // does not reproduce the chain.
  ArmCalibrationModel(const Robot& robot, const std::string& chain_spec,
                      const ArmModelOptions& options);

  LinkModel model() const { return options_.model; }
  const ArmModelOptions& options() const { return options_; }
  const std::string& robot_name() const { return robot_name_; }
  const std::string& robot_source() const { return robot_source_; }
  const std::string& chain_spec() const { return chain_spec_; }
  const Chain& chain() const { return chain_; }
  int dof() const { return static_cast<int>(joints_.size()); }
  int num_markers() const { return options_.num_markers; }
  int num_parameters() const { return static_cast<int>(parameters_.size()); }
  const std::vector<CalibrationParameter>& parameters() const { return parameters_; }
  std::vector<std::string> parameter_names() const;
  int find_parameter(const std::string& name) const;  // -1 when absent
  int joint_parameter_offset(int joint) const { return joint_offset_[joint]; }
  const std::vector<CalibrationJoint>& joints() const { return joints_; }
  // True when the rows come from the robot file's DH table (then exported as a DH table).
  bool from_dh_table() const { return from_dh_table_; }
  const Eigen::Isometry3d& base_fixed() const { return base_fixed_; }  // B0
  const Eigen::Isometry3d& tail() const { return tail_; }              // T_tail
  const Eigen::Isometry3d& urdf_tail() const { return urdf_tail_; }    // last link -> tip
  // A length that turns angle columns into metres (sum of the nominal link offsets, >= 0.1 m).
  double characteristic_length() const { return characteristic_length_; }
  // Column scale for comparable units: 1 for lengths, characteristic_length() for angles.
  Eigen::VectorXd parameter_scale() const;

  const Eigen::Isometry3d& base_reference() const { return base_reference_; }
  void set_base_reference(const Eigen::Isometry3d& T) { base_reference_ = T; }

  // Zeros, except the marker parameters (marker_guess).
  Eigen::VectorXd nominal_parameters() const;

  Eigen::Isometry3d base_pose(const Eigen::VectorXd& x) const;  // T_base
  // Tip pose in the chain base frame (no T_base) and marker positions.
  Eigen::Isometry3d tip_pose(const Eigen::VectorXd& x, const Eigen::VectorXd& q) const;
  Eigen::Matrix3Xd markers_in_chain_base(const Eigen::VectorXd& x, const Eigen::VectorXd& q) const;
  Eigen::Matrix3Xd markers_in_measurement_frame(const Eigen::VectorXd& x,
                                                const Eigen::VectorXd& q) const;
  // d markers_in_measurement_frame / d x[columns]: (3 * markers) x columns.size().
  Eigen::MatrixXd jacobian(const Eigen::VectorXd& x, const Eigen::VectorXd& q,
                           const std::vector<int>& columns) const;

  // Calibrated URDF joint frames at q = 0 in the chain base frame, and the joint origins
  // (relative to each joint's parent link) they imply.
  std::vector<Eigen::Isometry3d> joint_frames_at_zero(const Eigen::VectorXd& x) const;
  std::vector<Eigen::Isometry3d> joint_origins(const Eigen::VectorXd& x) const;
  // Last moving link -> tip frame implied by x (differs from urdf_tail() only when tip-side DH
  // corrections are identified).
  Eigen::Isometry3d calibrated_urdf_tail(const Eigen::VectorXd& x) const;

  // Joint configurations drawn uniformly within `fraction` of each joint's range.
  std::vector<Eigen::VectorXd> random_poses(int count, std::uint64_t seed,
                                            double fraction = 0.9) const;

 private:
  ArmModelOptions options_;
  std::string robot_name_, robot_source_, chain_spec_;
  Chain chain_;
  std::vector<CalibrationJoint> joints_;
  std::vector<CalibrationParameter> parameters_;
  std::vector<int> joint_offset_;
  bool from_dh_table_ = false;
  Eigen::Isometry3d base_fixed_ = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d tail_ = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d urdf_tail_ = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d base_reference_ = Eigen::Isometry3d::Identity();
  double characteristic_length_ = 1.0;
};

// ------------------------------------------------------------------------------------------
// Calibration

struct LinkCalibrationOptions {
  RobustLoss loss = RobustLoss::Huber;
  double loss_scale = 1e-4;  // m, on the 3-D error of one marker
  // Parameter masks: glob patterns ('*', '?') on parameter names. `fixed` are held at their
  // initial values; a non-empty `free` holds everything it does not match. All six base
  // parameters fixed means the data are in the chain base frame (no registration).
  std::vector<std::string> fixed;
  std::vector<std::string> free;
  double rank_tolerance = 1e-6;  // identifiability (identifiability.hpp)
  int max_iterations = 200;
};

// A parameter mask from the command line: comma-separated glob patterns of parameters to hold
// fixed ("joint1.*,base.z"), or a YAML file (.yaml/.yml) with the lists `fixed` and/or `free`:
//   fixed: [marker1.*, "*.beta"]
//   free: ["joint*"]          # optional: only these are estimated
// Throws trajcal::Error naming file:line for malformed files.
struct ParameterMask {
  std::vector<std::string> fixed, free;
};
ParameterMask parse_parameter_mask(const std::string& text_or_file);

enum class CalibrationStatus { Converged, NoConvergence };
const char* to_string(CalibrationStatus status);

struct PositionErrorStats {
  int points = 0;                            // markers x rows
  double rmse = 0.0, mean = 0.0, max = 0.0;  // m, of the 3-D marker errors
};

enum class ParameterStatus { Identified, Fixed, Removed };
const char* to_string(ParameterStatus status);

struct ParameterEstimate {
  CalibrationParameter parameter;
  ParameterStatus status = ParameterStatus::Identified;
  double value = 0.0;   // correction (base, joints) or position (markers), SI
  double stddev = 0.0;  // identified parameters only (0 otherwise)
  std::string note;     // why it was removed
};

struct LinkCalibrationResult {
  CalibrationStatus status = CalibrationStatus::Converged;
  std::string message;        // solver termination
  ArmCalibrationModel model;  // with the fitted base reference
  Eigen::VectorXd x;          // all parameters
  Eigen::VectorXd x_before;   // nominal joints, fitted base and markers
  std::vector<ParameterEstimate> parameters;
  std::vector<RemovedParameter> removed;  // columns index model.parameters()
  PositionErrorStats calibration_before, calibration_after;
  std::optional<PositionErrorStats> holdout_before, holdout_after;
  double sigma = 0.0;            // m, residual standard deviation per coordinate
  int downweighted = 0;          // marker points the robust loss weighted below 0.5
  ObservabilityIndices indices;  // identified parameters, scaled columns, calibration poses
  Eigen::MatrixXd covariance;    // identified parameters (order of `identified`), SI
  std::vector<int> identified;   // parameter indices
  int iterations = 0;
};

// Throws trajcal::Error on bad input: no rows, wrong q sizes or marker counts, fewer scalar
// measurements than identifiable parameters, masks that match no parameter.
LinkCalibrationResult calibrate_links(const ArmCalibrationModel& model,
                                      const std::vector<ArmMeasurement>& calibration,
                                      const std::vector<ArmMeasurement>& holdout,
                                      const LinkCalibrationOptions& options = {});

PositionErrorStats position_errors(const ArmCalibrationModel& model, const Eigen::VectorXd& x,
                                   const std::vector<ArmMeasurement>& rows);

// Seeded split: `fraction` of the rows (rounded) into the second set.
void split_holdout(const std::vector<ArmMeasurement>& rows, double fraction, std::uint64_t seed,
                   std::vector<ArmMeasurement>& calibration, std::vector<ArmMeasurement>& holdout);

// Identifiability of `columns` (default: every parameter) at x over the poses `q` (chain order).
struct ArmIdentifiability {
  IdentifiabilityResult analysis;  // columns index model.parameters()
  ObservabilityIndices indices;    // identifiable columns, scaled
};
ArmIdentifiability arm_identifiability(const ArmCalibrationModel& model, const Eigen::VectorXd& x,
                                       const std::vector<Eigen::VectorXd>& poses,
                                       std::vector<int> columns = {},
                                       const IdentifiabilityOptions& options = {});

// Chooses `count` of `candidates` by an observability index of the identifiable parameters.
PoseSelectionResult select_calibration_poses(const ArmCalibrationModel& model,
                                             const Eigen::VectorXd& x,
                                             const std::vector<Eigen::VectorXd>& candidates,
                                             const std::vector<int>& columns, int count,
                                             const PoseSelectionOptions& options = {});

// ------------------------------------------------------------------------------------------
// Simulation (tests, examples)

struct PerturbationOptions {
  double length_min = 1e-4, length_max = 1e-3;                             // m
  double angle_min = 0.05 * M_PI / 180.0, angle_max = 0.5 * M_PI / 180.0;  // rad
  std::uint64_t seed = 1;
};
// x with every joint parameter in `columns` (default: all joint parameters) set to a random
// magnitude in [min, max] of its unit with a random sign; base and markers from `x0`.
Eigen::VectorXd perturb_parameters(const ArmCalibrationModel& model, const Eigen::VectorXd& x0,
                                   const PerturbationOptions& options,
                                   const std::vector<int>& columns = {});

struct SimulationOptions {
  double noise_stddev = 2e-5;  // m, per coordinate
  int outliers = 0;            // rows with one marker displaced by outlier_size
  double outlier_size = 2e-3;  // m
  std::uint64_t seed = 1;
};
std::vector<ArmMeasurement> simulate_measurements(const ArmCalibrationModel& model,
                                                  const Eigen::VectorXd& x_true,
                                                  const std::vector<Eigen::VectorXd>& poses,
                                                  const SimulationOptions& options);

// ------------------------------------------------------------------------------------------
// Export: the calibrated model as files every other command can load.

struct ExportedModel {
  std::string robot_yaml;          // <dir>/robot.yaml
  std::string urdf;                // <dir>/robot.urdf when the model is written as URDF
  bool dh_table = false;           // robot.yaml holds a corrected DH table
  double max_fk_difference = 0.0;  // m: reloaded files vs the calibrated model (checked)
  std::vector<std::string> warnings;
};

// Writes robot.yaml (+ robot.urdf, + robot.srdf when the robot has one) into `dir` (created),
// each through a temporary file and a rename, after checking that the reloaded robot reproduces
// the calibrated chain (markers in the chain base frame) to 1e-9 m. The base transform and the
// markers are properties of the measurement set-up, not of the robot, and are not written.
ExportedModel export_calibrated_robot(const ArmCalibrationModel& model, const Eigen::VectorXd& x,
                                      const std::string& dir, const std::string& description);

}  // namespace trajcal
