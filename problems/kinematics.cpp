#include "problems/kinematics.hpp"

#include "problems/error.hpp"

namespace trajcal {

KinematicsData::KinematicsData(const Model& model)
    : link_pose(model.links().size(), Eigen::Isometry3d::Identity()),
      joint_axis_world(model.joints().size(), Eigen::Vector3d::Zero()),
      joint_origin_world(model.joints().size(), Eigen::Vector3d::Zero()) {}

void forward_kinematics(const Model& model, KinematicsData& data,
                        const Eigen::Ref<const Eigen::VectorXd>& q) {
  const auto& motions = model.motions();
  const auto& joints = model.joints();
  data.link_pose[0].setIdentity();
  Eigen::Matrix3d R;
  Eigen::Vector3d p;
  for (size_t j = 0; j < motions.size(); ++j) {
    const JointMotion& m = motions[j];
    const Eigen::Isometry3d& parent = data.link_pose[joints[j].parent_link];
    m.local(m.q_index >= 0 ? m.q_scale * q[m.q_index] + m.q_offset : 0.0, R, p);
    Eigen::Isometry3d& child = data.link_pose[j + 1];
    data.joint_origin_world[j].noalias() = parent.linear() * m.p_origin + parent.translation();
    data.joint_axis_world[j].noalias() = parent.linear() * m.axis_in_parent;
    child.linear().noalias() = parent.linear() * R;
    child.translation().noalias() = parent.linear() * p + parent.translation();
  }
}

Eigen::Isometry3d frame_pose(const Model& model, const KinematicsData& data, int frame) {
  const Frame& f = model.frames()[frame];
  if (f.is_link) return data.link_pose[f.link];
  return data.link_pose[f.link] * f.offset;
}

void frame_jacobian(const Model& model, const KinematicsData& data, int frame,
                    Eigen::Ref<Eigen::Matrix<double, 6, Eigen::Dynamic>> J) {
  J.setZero();
  const Eigen::Vector3d p = frame_pose(model, data, frame).translation();
  const auto& joints = model.joints();
  int link = model.frames()[frame].link;
  while (link > 0) {
    const int j = model.links()[link].parent_joint;
    const Joint& joint = joints[j];
    if (joint.q_index >= 0) {
      // += and the scale: a mimic joint adds to its master's column.
      const double scale = model.motions()[j].q_scale;
      const Eigen::Vector3d& z = data.joint_axis_world[j];
      if (joint.is_prismatic()) {
        J.block<3, 1>(0, joint.q_index) += scale * z;
      } else {
        J.block<3, 1>(0, joint.q_index) += scale * z.cross(p - data.joint_origin_world[j]);
        J.block<3, 1>(3, joint.q_index) += scale * z;
      }
    }
    link = joint.parent_link;
  }
}

}  // namespace trajcal
