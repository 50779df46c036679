#include "problems/chain.hpp"

#include "problems/error.hpp"

namespace trajcal {

ChainData::ChainData(const Chain& chain)
    : joint_frame(chain.dof(), Eigen::Isometry3d::Identity()),
      axis(chain.dof(), Eigen::Vector3d::Zero()),
      origin(chain.dof(), Eigen::Vector3d::Zero()) {}

Chain::Chain(const Model& model, const std::string& base_frame, const std::string& tip_frame)
    : base_frame_(base_frame), tip_frame_(tip_frame) {
  const Frame& base = model.frames()[model.frame(base_frame)];
  const Frame& tip = model.frames()[model.frame(tip_frame)];
  if (!model.is_ancestor(base.link, tip.link))
    throw Error("chain " + base_frame + " -> " + tip_frame + ": '" + base_frame +
                "' is not on the path from the root to '" + tip_frame + "'");
  // Fixed transforms since the last moving joint (starting with base frame -> base link) are
  // folded into the next moving joint's origin; what is left goes into the tip offset.
  Eigen::Isometry3d pending = base.offset.inverse();
  for (int j : model.joint_path(base.link, tip.link)) {
    const Joint& joint = model.joints()[j];
    if (!joint.is_actuated()) {
      pending = pending * joint.origin;
      continue;
    }
    if (joint.is_mimic())
      throw Error("chain " + base_frame + " -> " + tip_frame + " passes through mimic joint '" +
                  joint.name + "'; chains take independent joints only");
    Joint folded = joint;
    folded.origin = pending * joint.origin;
    segments_.push_back(JointMotion::from(folded));
    q_indices_.push_back(joint.q_index);
    joint_names_.push_back(joint.name);
    types_.push_back(joint.type);
    pending.setIdentity();
  }
  tip_offset_ = pending * tip.offset;
  const int n = dof();
  lower_.resize(n);
  upper_.resize(n);
  velocity_.resize(n);
  for (int i = 0; i < n; ++i) {
    lower_[i] = model.lower_limits()[q_indices_[i]];
    upper_[i] = model.upper_limits()[q_indices_[i]];
    velocity_[i] = model.velocity_limits()[q_indices_[i]];
  }
}

Eigen::Isometry3d Chain::tip_pose(const Eigen::Ref<const Eigen::VectorXd>& q) const {
  const int n = dof();
  Eigen::Matrix3d R, Rl, Rn;
  Eigen::Vector3d p, pl;
  if (n == 0) {
    R.setIdentity();
    p.setZero();
  } else {
    segments_[0].local(q[0], R, p);  // the base frame is the identity: no product needed
  }
  for (int i = 1; i < n; ++i) {
    segments_[i].local(q[i], Rl, pl);
    p.noalias() += R * pl;
    Rn.noalias() = R * Rl;
    R = Rn;
  }
  Eigen::Isometry3d T;
  T.linear().noalias() = R * tip_offset_.linear();
  T.translation().noalias() = R * tip_offset_.translation() + p;
  T.makeAffine();
  return T;
}

Eigen::Isometry3d Chain::frames(ChainData& data, const Eigen::Ref<const Eigen::VectorXd>& q) const {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  Eigen::Matrix3d Rl, Rn;
  Eigen::Vector3d pl;
  const int n = dof();
  for (int i = 0; i < n; ++i) {
    const JointMotion& m = segments_[i];
    m.local(q[i], Rl, pl);
    data.origin[i].noalias() = R * m.p_origin + p;
    data.axis[i].noalias() = R * m.axis_in_parent;
    p.noalias() += R * pl;
    Rn.noalias() = R * Rl;
    R = Rn;
    data.joint_frame[i].linear() = R;
    data.joint_frame[i].translation() = p;
  }
  Eigen::Isometry3d T;
  T.linear().noalias() = R * tip_offset_.linear();
  T.translation().noalias() = R * tip_offset_.translation() + p;
  T.makeAffine();
  return T;
}

Eigen::Isometry3d Chain::jacobian(ChainData& data, const Eigen::Ref<const Eigen::VectorXd>& q,
                                  Eigen::Ref<Eigen::Matrix<double, 6, Eigen::Dynamic>> J) const {
  const Eigen::Isometry3d T = frames(data, q);
  const Eigen::Vector3d tip = T.translation();
  const int n = dof();
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d& z = data.axis[i];
    if (types_[i] == JointType::Prismatic) {
      J.block<3, 1>(0, i) = z;
      J.block<3, 1>(3, i).setZero();
    } else {
      J.block<3, 1>(0, i) = z.cross(tip - data.origin[i]);
      J.block<3, 1>(3, i) = z;
    }
  }
  return T;
}

void Chain::extract(const Eigen::Ref<const Eigen::VectorXd>& q_full,
                    Eigen::Ref<Eigen::VectorXd> q_chain) const {
  for (int i = 0; i < dof(); ++i) q_chain[i] = q_full[q_indices_[i]];
}

}  // namespace trajcal
