#pragma once
// Whole-tree forward kinematics and frame Jacobians over the full configuration vector.
// KinematicsData is the per-thread scratch space: construct it once per Model, then
// forward_kinematics / frame_pose / frame_jacobian allocate nothing.
//
// Jacobian convention (same as KDL's ChainJntToJacSolver): 6 x nq, rows 0-2 linear velocity
// of the frame origin, rows 3-5 angular velocity, both expressed in the root frame.
#include <Eigen/Core>
#include <vector>

#include "problems/model.hpp"

namespace trajcal {

struct KinematicsData {
  explicit KinematicsData(const Model& model);
  std::vector<Eigen::Isometry3d> link_pose;       // root -> link
  std::vector<Eigen::Vector3d> joint_axis_world;  // per joint, after FK
  std::vector<Eigen::Vector3d> joint_origin_world;
};

// q has model.nq() entries in Model::q_names() order.
void forward_kinematics(const Model& model, KinematicsData& data,
                        const Eigen::Ref<const Eigen::VectorXd>& q);

// Valid after forward_kinematics.
Eigen::Isometry3d frame_pose(const Model& model, const KinematicsData& data, int frame);

// J must be 6 x nq; columns of joints not between the root and the frame are zero.
void frame_jacobian(const Model& model, const KinematicsData& data, int frame,
                    Eigen::Ref<Eigen::Matrix<double, 6, Eigen::Dynamic>> J);

}  // namespace trajcal
