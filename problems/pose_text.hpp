#pragma once
// Poses at the CLI/file boundary: "x y z qw qx qy qz" (metres, unit quaternion w first).
#include <Eigen/Geometry>
#include <string>

namespace trajcal {

// Throws trajcal::Error naming `what` for a wrong count, non-numbers, NaN/inf, or a quaternion
// whose norm differs from 1 by more than 1e-3 (it is normalised otherwise, so 4-digit input
// such as 0.7071 is accepted).
Eigen::Isometry3d parse_pose(const std::string& text, const std::string& what);
std::string format_pose(const Eigen::Isometry3d& pose, int precision = 9);

}  // namespace trajcal
