#pragma once
// Inverse kinematics stated as an optimisation problem, independent of any solver. Backends in
// solvers/ (Ceres, Ipopt) consume the same IkProblem; IkEvaluator supplies every residual,
// constraint and analytic Jacobian they need, allocation-free after construction.
//
// Variables: the union of the joints of the problem's chains, in the Model's configuration
// order (a single arm: its own joints; a dual-arm robot with a torso: torso + both arms).
//
// Residual of a pose target (6 rows, base frame of the chain):
//   [ w_p * (p(q) - p_target) ;  w_o * log(R(q) R_target^T) ]
// position targets use the first 3 rows only. The rotation error is the SO(3) log map, and its
// Jacobian uses the inverse left Jacobian of SO(3), so it is exact, not a small-angle guess.
//
// Relative-pose constraint between the tips of chains a and b (both in the common base frame):
//   T_a(q)^-1 T_b(q) = a_T_b, residual [R_a^T (p_b - p_a) - p_ab ; log(R_a^T R_b R_ab^T)]
// expressed in frame a.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "problems/chain.hpp"

namespace trajcal {

class DualArm;

enum class IkTargetKind { Pose, Position };

struct IkTarget {
  int chain = 0;  // index into IkProblem::chains
  IkTargetKind kind = IkTargetKind::Pose;
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();  // tip in the chain's base frame
  double position_weight = 1.0;                            // 1/m
  double orientation_weight = 1.0;                         // 1/rad
};

struct IkPosture {
  Eigen::VectorXd preferred;  // one value per variable
  double weight = 1e-3;       // residual weight * (q - preferred)
};

struct IkRelativePose {
  int chain_a = 0, chain_b = 1;
  Eigen::Isometry3d a_T_b = Eigen::Isometry3d::Identity();
};

// Interface for minimum-clearance constraints: d_i(q) >= min_distance. The planning issue
// provides a scene-backed implementation; evaluate() must not allocate.
class IkClearance {
 public:
  virtual ~IkClearance() = default;
  virtual int num_constraints() const = 0;
  virtual double min_distance() const = 0;  // m
  // distances: num_constraints(); jacobian: num_constraints() x num_variables (row-major),
  // may be null.
  virtual void evaluate(const Eigen::Ref<const Eigen::VectorXd>& q, double* distances,
                        double* jacobian) const = 0;
};

struct IkChain {
  std::string name;
  Chain chain;
  std::vector<int> variable;  // chain joint i -> variable index
};

struct IkProblem {
  std::vector<std::string> variable_names;
  Eigen::VectorXd lower, upper;  // bounds per variable (inf for continuous joints)
  std::vector<IkChain> chains;
  std::vector<IkTarget> targets;
  std::optional<IkPosture> posture;
  std::optional<IkRelativePose> relative;
  std::vector<std::shared_ptr<const IkClearance>> clearances;
  double position_tolerance = 1e-5;     // m, per target (Euclidean norm)
  double orientation_tolerance = 1e-5;  // rad, per target (rotation angle)

  int num_variables() const { return static_cast<int>(variable_names.size()); }
  // Throws trajcal::Error when indices, sizes or poses are inconsistent.
  void validate() const;

  // One chain, one full-pose target; variables are the chain's joints.
  static IkProblem single(const std::string& name, const Chain& chain,
                          const Eigen::Isometry3d& target);
  // Both arms of a dual-arm robot over their union of joints (shared torso joints once).
  // Chain 0 is the left arm, chain 1 the right; targets are added by the caller or by
  // dual_poses / held_object.
  static IkProblem dual(const DualArm& robot, const std::vector<std::string>& model_q_names);
  static IkProblem dual_poses(const DualArm& robot, const std::vector<std::string>& model_q_names,
                              const Eigen::Isometry3d& left, const Eigen::Isometry3d& right);
  // A held object: tool_T_object grasps for each hand; targets are object * grasp^-1 for each
  // tool, plus the relative-pose constraint that keeps both grasps on the same object.
  static IkProblem held_object(const DualArm& robot, const std::vector<std::string>& model_q_names,
                               const Eigen::Isometry3d& object, const Eigen::Isometry3d& grasp_left,
                               const Eigen::Isometry3d& grasp_right);
};

// Errors of a candidate solution, for reports and convergence tests.
struct IkErrors {
  double position = 0.0;                                       // max over targets, m
  double orientation = 0.0;                                    // max over pose targets, rad
  double relative_position = 0.0, relative_orientation = 0.0;  // 0 without a constraint
  double min_clearance_margin = 0.0;  // min over clearances of d - d_min; +inf without
  bool within_limits = true;
  bool converged(const IkProblem& p) const;
};

// Per-thread scratch + evaluation. Row-major Jacobians of size rows x num_variables().
class IkEvaluator {
 public:
  explicit IkEvaluator(const IkProblem& problem);

  const IkProblem& problem() const { return *problem_; }
  int num_variables() const { return n_; }
  int num_target_residuals() const { return target_rows_; }  // 6 per pose, 3 per position
  int num_relative_residuals() const { return problem_->relative ? 6 : 0; }
  int num_posture_residuals() const { return problem_->posture ? n_ : 0; }
  int num_clearance_constraints() const { return clearance_rows_; }

  // Weighted target residuals (and Jacobian when J != nullptr).
  void target_residuals(const Eigen::Ref<const Eigen::VectorXd>& x, double* r, double* J);
  // Unweighted relative-pose residual (6) in frame a.
  void relative_residuals(const Eigen::Ref<const Eigen::VectorXd>& x, double* r, double* J);
  // Posture residual weight * (x - preferred); J is weight * I.
  void posture_residuals(const Eigen::Ref<const Eigen::VectorXd>& x, double* r, double* J) const;
  void clearance_values(const Eigen::Ref<const Eigen::VectorXd>& x, double* d, double* J) const;

  IkErrors errors(const Eigen::Ref<const Eigen::VectorXd>& x);

  // Tip pose of chain c at x (after any of the calls above, or computed now).
  const Eigen::Isometry3d& tip(int c, const Eigen::Ref<const Eigen::VectorXd>& x);

 private:
  // FK (and Jacobians) of every chain at x; cached while x does not change.
  void update(const Eigen::Ref<const Eigen::VectorXd>& x, bool jacobians);
  const IkProblem* problem_;
  int n_ = 0, target_rows_ = 0, clearance_rows_ = 0;
  std::vector<ChainData> data_;
  std::vector<Eigen::Matrix<double, 6, Eigen::Dynamic>> jac_;        // per chain, 6 x num_variables
  std::vector<Eigen::Matrix<double, 6, Eigen::Dynamic>> jac_chain_;  // per chain, 6 x dof
  std::vector<Eigen::Isometry3d> tip_;                               // per chain
  std::vector<Eigen::VectorXd> q_chain_;                             // per chain
  Eigen::VectorXd last_x_;
  std::vector<double> clearance_scratch_;  // sized once: errors() stays allocation-free
  bool have_fk_ = false, have_jacobians_ = false;
};

// SO(3) helpers shared by the backends and tests.
Eigen::Vector3d rotation_log(const Eigen::Matrix3d& R);
// Inverse of the left Jacobian of SO(3) at phi: d log(exp([w]) R) / dw at w = 0.
Eigen::Matrix3d so3_left_jacobian_inverse(const Eigen::Vector3d& phi);

}  // namespace trajcal
