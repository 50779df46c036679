#pragma once
// Immutable kinematic tree (the "Model" of the Model/Data split). Built once by a loader
// (URDF, DH table), then shared read-only between threads; all scratch space lives in
// KinematicsData (kinematics.hpp) or ChainData (chain.hpp).
//
// Conventions: SI units (m, rad, kg); a joint's child frame is
//   T_parent_child(q) = origin * Motion(axis, q)
// exactly as in URDF. Links are stored parent-before-child, link 0 is the root, and joint j
// always has child link j + 1, so the tree is walked with one forward loop.
#include <Eigen/Geometry>
#include <limits>
#include <string>
#include <vector>

#include "problems/fast_math.hpp"

namespace trajcal {

enum class JointType { Revolute, Continuous, Prismatic, Fixed };

const char* to_string(JointType type);

struct JointLimits {
  double lower = -std::numeric_limits<double>::infinity();  // rad or m
  double upper = std::numeric_limits<double>::infinity();
  double velocity = std::numeric_limits<double>::infinity();  // rad/s or m/s
  double effort = std::numeric_limits<double>::infinity();    // Nm or N
};

struct Inertial {
  double mass = 0.0;                                         // kg
  Eigen::Isometry3d origin = Eigen::Isometry3d::Identity();  // link frame -> centre of mass frame
  Eigen::Matrix3d inertia = Eigen::Matrix3d::Zero();  // kg m^2 about the COM, in the COM frame
};

enum class GeometryType { Sphere, Box, Cylinder, Capsule, Mesh };

const char* to_string(GeometryType type);

struct CollisionGeometry {
  GeometryType type = GeometryType::Sphere;
  Eigen::Isometry3d origin = Eigen::Isometry3d::Identity();  // link frame -> geometry frame
  double radius = 0.0;                                       // sphere, cylinder, capsule [m]
  double length = 0.0;                                 // cylinder, capsule (along local z) [m]
  Eigen::Vector3d box_size = Eigen::Vector3d::Zero();  // full edge lengths [m]
  std::string mesh_filename;
  Eigen::Vector3d mesh_scale = Eigen::Vector3d::Ones();
};

struct Link {
  std::string name;
  int parent_joint = -1;  // -1 for the root
  bool has_inertial = false;
  Inertial inertial;
  std::vector<CollisionGeometry> collisions;
};

struct Joint {
  std::string name;
  JointType type = JointType::Fixed;
  int parent_link = -1;
  int child_link = -1;
  Eigen::Isometry3d origin = Eigen::Isometry3d::Identity();
  Eigen::Vector3d axis = Eigen::Vector3d::UnitZ();  // unit, in the joint (child) frame
  JointLimits limits;
  int q_index = -1;  // position in the configuration vector, -1 for fixed joints
  // Mimic joints (URDF <mimic>) follow another joint: value = multiplier * q[master] + offset.
  // They have no configuration entry of their own; q_index is the master's.
  std::string mimic_joint;
  double mimic_multiplier = 1.0;
  double mimic_offset = 0.0;

  bool is_actuated() const { return type != JointType::Fixed; }
  bool is_mimic() const { return !mimic_joint.empty(); }
  bool is_independent() const { return is_actuated() && !is_mimic(); }
  bool is_prismatic() const { return type == JointType::Prismatic; }
};

// A named frame: every link is a frame (same index as the link), and extra frames (tool
// frames, markers) hang off a link with a fixed offset.
struct Frame {
  std::string name;
  int link = -1;
  Eigen::Isometry3d offset = Eigen::Isometry3d::Identity();  // link frame -> this frame
  bool is_link = true;
};

// Precomputed per-joint motion so FK needs one sincos and two small products per joint:
//   R_origin * Rot(axis, q) = cos(q) * A + sin(q) * B + C      (revolute, continuous)
//   p = p_origin + q * axis_in_parent                          (prismatic)
struct JointMotion {
  Eigen::Matrix3d A, B, C;
  Eigen::Vector3d p_origin;
  Eigen::Vector3d axis_in_parent;  // R_origin * axis
  JointType type = JointType::Fixed;
  int q_index = -1;
  double q_scale = 1.0, q_offset = 0.0;  // joint value = q_scale * q[q_index] + q_offset

  static JointMotion from(const Joint& joint);
  // Local transform parent -> child at joint value q (q ignored for fixed joints).
  void local(double q, Eigen::Matrix3d& R, Eigen::Vector3d& p) const {
    switch (type) {
      case JointType::Revolute:
      case JointType::Continuous: {
        double s, c;
        fast_sincos(q, s, c);
        R.noalias() = c * A + s * B + C;
        p = p_origin;
        break;
      }
      case JointType::Prismatic:
        R = C;
        p = p_origin + q * axis_in_parent;
        break;
      default:  // fixed
        R = C;
        p = p_origin;
        break;
    }
  }
};

class ModelBuilder;

class Model {
 public:
  const std::string& name() const { return name_; }
  const std::vector<Link>& links() const { return links_; }
  const std::vector<Joint>& joints() const { return joints_; }
  const std::vector<Frame>& frames() const { return frames_; }
  const std::vector<JointMotion>& motions() const { return motions_; }

  int nq() const { return static_cast<int>(q_joints_.size()); }
  // Joint index for each configuration entry, in configuration order.
  const std::vector<int>& q_joints() const { return q_joints_; }
  const std::vector<std::string>& q_names() const { return q_names_; }
  const Eigen::VectorXd& lower_limits() const { return lower_; }
  const Eigen::VectorXd& upper_limits() const { return upper_; }
  const Eigen::VectorXd& velocity_limits() const { return velocity_; }

  // -1 when absent.
  int find_link(const std::string& name) const;
  int find_joint(const std::string& name) const;
  int find_frame(const std::string& name) const;
  // Throw trajcal::Error naming the missing item and listing what exists.
  int link(const std::string& name) const;
  int frame(const std::string& name) const;

  // True when `ancestor` lies on the path from the root to `link` (a link is its own ancestor).
  bool is_ancestor(int ancestor, int link) const;
  // Joints from `ancestor` down to `link`, root-most first.
  std::vector<int> joint_path(int ancestor, int link) const;

  // Midpoint of the position limits (0 for unbounded joints).
  Eigen::VectorXd neutral_configuration() const;

  // Adds a named frame after construction (tool frames from a robot file).
  void add_frame(const std::string& name, int link, const Eigen::Isometry3d& offset);

 private:
  friend class ModelBuilder;
  std::string name_;
  std::vector<Link> links_;
  std::vector<Joint> joints_;
  std::vector<Frame> frames_;
  std::vector<JointMotion> motions_;
  std::vector<int> q_joints_;
  std::vector<std::string> q_names_;
  Eigen::VectorXd lower_, upper_, velocity_;
};

// Collects links and joints in any order, then sorts them into a Model. Checks: unique
// names, one root, no cycles, every joint's links exist, unit axes, lower <= upper.
class ModelBuilder {
 public:
  explicit ModelBuilder(std::string name) : name_(std::move(name)) {}
  Link& add_link(const std::string& name);
  Joint& add_joint(const std::string& name, JointType type, const std::string& parent,
                   const std::string& child);
  Model build() const;  // throws trajcal::Error

 private:
  struct PendingJoint {
    Joint joint;
    std::string parent, child;
  };
  std::string name_;
  std::vector<Link> links_;
  std::vector<PendingJoint> joints_;
};

// "x y z" helpers used by loaders and printers.
Eigen::Isometry3d make_pose(const Eigen::Vector3d& xyz, const Eigen::Vector3d& rpy);
// URDF rpy convention: R = Rz(yaw) * Ry(pitch) * Rx(roll).
Eigen::Matrix3d rpy_to_matrix(const Eigen::Vector3d& rpy);

}  // namespace trajcal
