#pragma once
// A serial chain between two frames of a Model (base must be an ancestor of tip), flattened
// for speed: fixed joints are folded into the next moving joint, the leading and trailing
// fixed transforms are precomputed. Chains copy what they need from the Model, so a Chain
// stays valid on its own and is immutable after construction; ChainData is per-thread.
//
// q_chain holds the chain's own joints (dof() entries, root-most first); q_indices() maps them
// into the full configuration vector of the Model.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "problems/model.hpp"

namespace trajcal {

class Chain;

// One moving joint of a flattened chain, turned so that it moves along its own z axis:
//   T_parent_child(q) = [R_origin | p_origin] * Rz(q)   (revolute)
//                       [R_origin | p_origin] * Tz(q)   (prismatic)
// Any joint axis a is brought to z by a fixed rotation Q (a = Q z); Q^T is folded into the
// next segment's origin (or the tip offset), so FK needs one sincos and a 3x3 product per joint
// and never a general Rodrigues rotation. `to_link` (= Q^T) recovers the true child-link frame.
struct ChainSegment {
  Eigen::Matrix3d R_origin;
  Eigen::Vector3d p_origin;
  Eigen::Matrix3d to_link;
  bool prismatic = false;
};

struct ChainData {
  explicit ChainData(const Chain& chain);
  // Filled by Chain::frames / Chain::jacobian: base -> child link of each moving joint.
  std::vector<Eigen::Isometry3d> joint_frame;
  std::vector<Eigen::Vector3d> axis;    // joint axes in the base frame
  std::vector<Eigen::Vector3d> origin;  // joint origins in the base frame
};

class Chain {
 public:
  Chain() = default;
  // Throws trajcal::Error when a frame is unknown or base is not an ancestor of tip.
  Chain(const Model& model, const std::string& base_frame, const std::string& tip_frame);

  const std::string& base_frame() const { return base_frame_; }
  const std::string& tip_frame() const { return tip_frame_; }
  int dof() const { return static_cast<int>(segments_.size()); }
  const std::vector<int>& q_indices() const { return q_indices_; }
  const std::vector<std::string>& joint_names() const { return joint_names_; }
  const Eigen::VectorXd& lower_limits() const { return lower_; }
  const Eigen::VectorXd& upper_limits() const { return upper_; }
  const Eigen::VectorXd& velocity_limits() const { return velocity_; }
  const std::vector<JointType>& joint_types() const { return types_; }

  // Tip pose in the base frame. Allocation-free; needs no ChainData.
  Eigen::Isometry3d tip_pose(const Eigen::Ref<const Eigen::VectorXd>& q) const;
  // Frame after every moving joint (data.joint_frame) and the tip pose (returned).
  Eigen::Isometry3d frames(ChainData& data, const Eigen::Ref<const Eigen::VectorXd>& q) const;
  // Geometric Jacobian of the tip (6 x dof, base frame, reference point at the tip origin);
  // returns the tip pose computed on the way. Fills data.axis / data.origin, not joint_frame.
  Eigen::Isometry3d jacobian(ChainData& data, const Eigen::Ref<const Eigen::VectorXd>& q,
                             Eigen::Ref<Eigen::Matrix<double, 6, Eigen::Dynamic>> J) const;

  // The flattened form: one z-axis segment per moving joint (fixed joints folded in), then the
  // fixed transform from the last segment's frame to the tip frame.
  const std::vector<ChainSegment>& segments() const { return segments_; }
  const Eigen::Isometry3d& tip_offset() const { return tip_offset_; }

  // Gathers the chain's joint values from a full configuration vector.
  void extract(const Eigen::Ref<const Eigen::VectorXd>& q_full,
               Eigen::Ref<Eigen::VectorXd> q_chain) const;

 private:
  Eigen::Isometry3d walk(ChainData& data, const Eigen::Ref<const Eigen::VectorXd>& q,
                         bool link_frames) const;
  std::string base_frame_, tip_frame_;
  Eigen::Isometry3d tip_offset_ = Eigen::Isometry3d::Identity();  // last child -> tip frame
  std::vector<ChainSegment> segments_;
  std::vector<int> q_indices_;
  std::vector<std::string> joint_names_;
  std::vector<JointType> types_;
  Eigen::VectorXd lower_, upper_, velocity_;
};

}  // namespace trajcal
