#include "problems/pose_text.hpp"

#include <cmath>
#include <cstdio>

#include "problems/configuration.hpp"
#include "problems/error.hpp"

namespace trajcal {

Eigen::Isometry3d parse_pose(const std::string& text, const std::string& what) {
  const Eigen::VectorXd v = parse_vector(text, what);
  if (v.size() != 7)
    throw Error(what + ": expected 7 numbers \"x y z qw qx qy qz\", got " +
                std::to_string(v.size()));
  for (int i = 0; i < 7; ++i)
    if (!std::isfinite(v[i]))
      throw Error(what + ": value " + std::to_string(i + 1) + " is not finite");
  Eigen::Quaterniond q(v[3], v[4], v[5], v[6]);
  const double norm = q.norm();
  if (std::fabs(norm - 1.0) > 1e-3) {
    char buffer[160];
    std::snprintf(buffer, sizeof buffer,
                  "%s: quaternion (w x y z) has norm %.6g, expected a unit quaternion",
                  what.c_str(), norm);
    throw Error(buffer);
  }
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = q.normalized().toRotationMatrix();
  T.translation() = v.head<3>();
  return T;
}

std::string format_pose(const Eigen::Isometry3d& pose, int precision) {
  const Eigen::Quaterniond q(pose.linear());
  char buffer[256];
  const Eigen::Vector3d p = pose.translation();
  std::snprintf(buffer, sizeof buffer, "%.*f %.*f %.*f %.*f %.*f %.*f %.*f", precision, p.x(),
                precision, p.y(), precision, p.z(), precision, q.w(), precision, q.x(), precision,
                q.y(), precision, q.z());
  return buffer;
}

}  // namespace trajcal
