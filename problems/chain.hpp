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

struct ChainData {
  explicit ChainData(const Chain& chain);
  // Filled by Chain::frames / Chain::jacobian: base -> frame after each moving joint.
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
  // returns the tip pose computed on the way.
  Eigen::Isometry3d jacobian(ChainData& data, const Eigen::Ref<const Eigen::VectorXd>& q,
                             Eigen::Ref<Eigen::Matrix<double, 6, Eigen::Dynamic>> J) const;

  // Gathers the chain's joint values from a full configuration vector.
  void extract(const Eigen::Ref<const Eigen::VectorXd>& q_full,
               Eigen::Ref<Eigen::VectorXd> q_chain) const;

 private:
  std::string base_frame_, tip_frame_;
  Eigen::Isometry3d tip_offset_ = Eigen::Isometry3d::Identity();   // last child -> tip frame
  std::vector<JointMotion> segments_;
  std::vector<int> q_indices_;
  std::vector<std::string> joint_names_;
  std::vector<JointType> types_;
  Eigen::VectorXd lower_, upper_, velocity_;
};

}  // namespace trajcal
