#include "problems/dh.hpp"

#include <cmath>

#include "problems/error.hpp"

namespace trajcal {
namespace {

Eigen::Isometry3d rot_z(double angle) {
  return Eigen::Isometry3d(Eigen::AngleAxisd(angle, Eigen::Vector3d::UnitZ()));
}
Eigen::Isometry3d rot_x(double angle) {
  return Eigen::Isometry3d(Eigen::AngleAxisd(angle, Eigen::Vector3d::UnitX()));
}
Eigen::Isometry3d trans(double x, double y, double z) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() << x, y, z;
  return T;
}

}  // namespace

Model model_from_dh(const DhTable& table) {
  if (table.rows.empty()) throw Error("DH table '" + table.name + "' has no rows");
  ModelBuilder builder(table.name);
  builder.add_link(table.base_link);
  std::string parent = table.base_link;
  for (size_t i = 0; i < table.rows.size(); ++i) {
    const DhRow& row = table.rows[i];
    const std::string where = "DH table '" + table.name + "' row " + std::to_string(i + 1);
    if (row.joint_name.empty() || row.link_name.empty())
      throw Error(where + ": joint and link names are required");
    if (row.type != JointType::Revolute && row.type != JointType::Prismatic &&
        row.type != JointType::Continuous)
      throw Error(where + ": DH rows are revolute, continuous or prismatic");
    for (double v : {row.theta, row.d, row.a, row.alpha})
      if (!std::isfinite(v)) throw Error(where + " (" + row.joint_name + "): non-finite parameter");
    const bool prismatic = row.type == JointType::Prismatic;
    if (table.convention == DhConvention::Modified) {
      builder.add_link(row.link_name);
      Joint& j = builder.add_joint(row.joint_name, row.type, parent, row.link_name);
      // Rx(alpha) Tx(a) Rz(theta + q) Tz(d) = [Rx Tx Tz(d) Rz(theta)] Rz(q), and the prismatic
      // form [Rx Tx Rz(theta) Tz(d)] Tz(q).
      j.origin = rot_x(row.alpha) * trans(row.a, 0, 0) *
                 (prismatic ? rot_z(row.theta) * trans(0, 0, row.d)
                            : trans(0, 0, row.d) * rot_z(row.theta));
      j.axis = Eigen::Vector3d::UnitZ();
      j.limits = row.limits;
    } else {
      // Rz(theta + q) Tz(d) Tx(a) Rx(alpha) = Rz(q) [Rz(theta) Tz(d) Tx(a) Rx(alpha)], and for
      // prismatic rows Rz(theta) Tz(q) [Tz(d) Tx(a) Rx(alpha)].
      const std::string axis_link = row.joint_name + "_axis";
      builder.add_link(axis_link);
      builder.add_link(row.link_name);
      Joint& j = builder.add_joint(row.joint_name, row.type, parent, axis_link);
      j.origin = prismatic ? rot_z(row.theta) : Eigen::Isometry3d::Identity();
      j.axis = Eigen::Vector3d::UnitZ();
      j.limits = row.limits;
      Joint& fixed =
          builder.add_joint(row.joint_name + "_dh", JointType::Fixed, axis_link, row.link_name);
      fixed.origin = (prismatic ? Eigen::Isometry3d::Identity() : rot_z(row.theta)) *
                     trans(0, 0, row.d) * trans(row.a, 0, 0) * rot_x(row.alpha);
    }
    parent = row.link_name;
  }
  return builder.build();
}

}  // namespace trajcal
