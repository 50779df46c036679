#pragma once
// Denavit-Hartenberg tables -> Model.
//
// Standard DH (row i):  T(i-1, i) = Rz(theta + q) Tz(d) Tx(a) Rx(alpha)
// Modified / Craig DH:  T(i-1, i) = Rx(alpha) Tx(a) Rz(theta + q) Tz(d)   (row i holds
//                        alpha(i-1) and a(i-1), as in Craig's tables)
// Prismatic rows add q to d instead of theta. The link named in row i is DH frame i. Standard
// DH moves about the *parent* frame's z axis, which URDF's origin*Motion form cannot express
// directly, so each standard row adds a frame "<joint>_axis" (on joint i's axis at frame i-1)
// and a fixed joint to frame i; chains fold that fixed joint away, so it costs nothing in FK.
#include <string>
#include <vector>

#include "problems/model.hpp"

namespace trajcal {

enum class DhConvention { Standard, Modified };

struct DhRow {
  std::string joint_name;
  std::string link_name;
  JointType type = JointType::Revolute;
  double theta = 0.0;  // rad (offset for revolute rows)
  double d = 0.0;      // m (offset for prismatic rows)
  double a = 0.0;      // m
  double alpha = 0.0;  // rad
  JointLimits limits;
};

struct DhTable {
  std::string name = "dh_robot";
  std::string base_link = "base";
  DhConvention convention = DhConvention::Standard;
  std::vector<DhRow> rows;
};

Model model_from_dh(const DhTable& table);

}  // namespace trajcal
