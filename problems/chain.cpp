#include "problems/chain.hpp"

#include "problems/error.hpp"
#include "problems/fast_math.hpp"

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
    // Q turns z onto the joint axis: R_origin * Rot(a, q) = (R_origin Q) Rz(q) Q^T.
    const Eigen::Matrix3d Q =
        Eigen::Quaterniond::FromTwoVectors(Eigen::Vector3d::UnitZ(), joint.axis).toRotationMatrix();
    const Eigen::Isometry3d origin = pending * joint.origin;
    ChainSegment seg;
    seg.R_origin = origin.linear() * Q;
    seg.p_origin = origin.translation();
    seg.to_link = Q.transpose();
    seg.prismatic = joint.is_prismatic();
    segments_.push_back(seg);
    q_indices_.push_back(joint.q_index);
    joint_names_.push_back(joint.name);
    types_.push_back(joint.type);
    pending = Eigen::Isometry3d(Eigen::Matrix3d(Q.transpose()));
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

namespace {

// R <- R * R_origin * Rz(q) and p <- p + R * p_origin (or along z for prismatic joints).
inline void advance(const ChainSegment& seg, double q, Eigen::Matrix3d& R, Eigen::Vector3d& p) {
  p.noalias() += R * seg.p_origin;
  Eigen::Matrix3d M;
  M.noalias() = R * seg.R_origin;
  if (seg.prismatic) {
    R = M;
    p.noalias() += q * R.col(2);
    return;
  }
  double s, c;
  fast_sincos(q, s, c);
  R.col(0) = c * M.col(0) + s * M.col(1);
  R.col(1) = c * M.col(1) - s * M.col(0);
  R.col(2) = M.col(2);
}

inline void start(const ChainSegment& seg, double q, Eigen::Matrix3d& R, Eigen::Vector3d& p) {
  p = seg.p_origin;
  if (seg.prismatic) {
    R = seg.R_origin;
    p.noalias() += q * R.col(2);
    return;
  }
  double s, c;
  fast_sincos(q, s, c);
  R.col(0) = c * seg.R_origin.col(0) + s * seg.R_origin.col(1);
  R.col(1) = c * seg.R_origin.col(1) - s * seg.R_origin.col(0);
  R.col(2) = seg.R_origin.col(2);
}

}  // namespace

Eigen::Isometry3d Chain::tip_pose(const Eigen::Ref<const Eigen::VectorXd>& q) const {
  const int n = dof();
  Eigen::Matrix3d R;
  Eigen::Vector3d p;
  if (n == 0) {
    R.setIdentity();
    p.setZero();
  } else {
    start(segments_[0], q[0], R, p);  // the base frame is the identity: no product needed
  }
  for (int i = 1; i < n; ++i) advance(segments_[i], q[i], R, p);
  Eigen::Isometry3d T;
  T.linear().noalias() = R * tip_offset_.linear();
  T.translation().noalias() = R * tip_offset_.translation() + p;
  T.makeAffine();
  return T;
}

Eigen::Isometry3d Chain::frames(ChainData& data, const Eigen::Ref<const Eigen::VectorXd>& q) const {
  return walk(data, q, true);
}

Eigen::Isometry3d Chain::walk(ChainData& data, const Eigen::Ref<const Eigen::VectorXd>& q,
                              bool link_frames) const {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  const int n = dof();
  for (int i = 0; i < n; ++i) {
    advance(segments_[i], q[i], R, p);
    // The joint axis is the segment's z axis, through its origin (for prismatic joints the
    // origin before the slide; the Jacobian only needs the axis then).
    data.axis[i] = R.col(2);
    data.origin[i] = segments_[i].prismatic ? Eigen::Vector3d(p - q[i] * R.col(2)) : p;
    if (link_frames) {
      data.joint_frame[i].linear().noalias() = R * segments_[i].to_link;
      data.joint_frame[i].translation() = p;
    }
  }
  Eigen::Isometry3d T;
  T.linear().noalias() = R * tip_offset_.linear();
  T.translation().noalias() = R * tip_offset_.translation() + p;
  T.makeAffine();
  return T;
}

Eigen::Isometry3d Chain::jacobian(ChainData& data, const Eigen::Ref<const Eigen::VectorXd>& q,
                                  Eigen::Ref<Eigen::Matrix<double, 6, Eigen::Dynamic>> J) const {
  const Eigen::Isometry3d T = walk(data, q, false);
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
