#pragma once
// Shared helpers for the GoogleTest suite and the benchmarks: where the robots are, random
// configurations within limits, KDL <-> Eigen conversions, pose comparison, finite-difference
// Jacobians.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <functional>
#include <kdl/frames.hpp>
#include <kdl/jacobian.hpp>
#include <kdl/jntarray.hpp>
#include <kdl/tree.hpp>
#include <map>
#include <optional>
#include <random>
#include <string>
#include <vector>

namespace trajcal::test {

// Compile-time locations (CMake: TRAJCAL_SHARED_DIR, TRAJCAL_EXAMPLES_DIR).
std::string shared_dir();
std::string examples_dir();
// ${TRAJCAL_SHARED_DIR}/<relative>, or nullopt when the file does not exist (tests then
// GTEST_SKIP with the path they looked at).
std::optional<std::string> shared_file(const std::string& relative);
std::string examples_file(const std::string& relative);

// Uniform in [lower, upper] per entry; unbounded entries (continuous joints) in [-pi, pi].
Eigen::VectorXd random_configuration(const Eigen::VectorXd& lower, const Eigen::VectorXd& upper,
                                     std::mt19937_64& rng);

Eigen::Isometry3d to_eigen(const KDL::Frame& frame);
Eigen::Matrix<double, 6, Eigen::Dynamic> to_eigen(const KDL::Jacobian& J);

// max |difference| over the translation and over the 3x3 rotation entries.
double position_error(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b);
double rotation_error(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b);

// Rotation vector (axis * angle) of R, robust near 0.
Eigen::Vector3d rotation_log(const Eigen::Matrix3d& R);

// Central finite differences of a pose function: rows 0-2 d p / dq, rows 3-5 the angular
// velocity log(R(q + h e_i) R(q - h e_i)^T) / 2h, both in the pose's reference frame.
Eigen::Matrix<double, 6, Eigen::Dynamic> finite_difference_jacobian(
    const std::function<Eigen::Isometry3d(const Eigen::VectorXd&)>& pose, const Eigen::VectorXd& q,
    double h = 1e-6);

// Joint values for KDL from a trajcal configuration, matched by joint name. URDF mimic joints
// (which have no configuration entry of their own) follow their master with multiplier and
// offset as urdfdom read them.
struct MimicInfo {
  std::string master;
  double multiplier = 1.0, offset = 0.0;
};
std::map<std::string, MimicInfo> urdf_mimic_joints(const std::string& urdf_path);

class JointValueMap {
 public:
  JointValueMap(std::vector<std::string> q_names, std::map<std::string, MimicInfo> mimic = {});
  double value(const std::string& joint, const Eigen::VectorXd& q) const;  // throws when unknown
  // Filled by the tree's q_nr numbering.
  void tree_q(const KDL::Tree& tree, const Eigen::VectorXd& q, KDL::JntArray& out) const;
  // Filled in chain order (KDL::Chain joints, root-most first).
  void chain_q(const std::vector<std::string>& chain_joint_names, const Eigen::VectorXd& q,
               KDL::JntArray& out) const;

 private:
  std::vector<std::string> q_names_;
  std::map<std::string, int> index_;
  std::map<std::string, MimicInfo> mimic_;
};

// Moving joints of a KDL chain, root-most first.
std::vector<std::string> kdl_joint_names(const KDL::Chain& chain);

}  // namespace trajcal::test
