#include "tests/support/kdl_from_urdf.hpp"

#include <urdf_parser/urdf_parser.h>
#include <stdexcept>

namespace trajcal::test {
namespace {

KDL::Vector to_kdl(const urdf::Vector3& v) {
  return KDL::Vector(v.x, v.y, v.z);
}

// urdfdom turns the text rpy into a quaternion (Rz(yaw) Ry(pitch) Rx(roll)). kdl_parser goes
// back through getRPY() and KDL::Rotation::RPY(); near pitch = +-pi/2 (Baxter's and YuMi's
// "-pi/2 pi 0" style origins) that round trip is ill-conditioned and loses ~5e-12 in the
// rotation entries, more than the 1e-12 the tests demand. KDL::Rotation::Quaternion is exact
// to ~1e-16, so the oracle uses it.
KDL::Frame to_kdl(const urdf::Pose& pose) {
  const urdf::Rotation& r = pose.rotation;
  return KDL::Frame(KDL::Rotation::Quaternion(r.x, r.y, r.z, r.w), to_kdl(pose.position));
}

KDL::Joint to_kdl(const urdf::Joint& joint, const KDL::Frame& F_parent_jnt) {
  switch (joint.type) {
    case urdf::Joint::REVOLUTE:
    case urdf::Joint::CONTINUOUS:
      return KDL::Joint(joint.name, F_parent_jnt.p, F_parent_jnt.M * to_kdl(joint.axis),
                        KDL::Joint::RotAxis);
    case urdf::Joint::PRISMATIC:
      return KDL::Joint(joint.name, F_parent_jnt.p, F_parent_jnt.M * to_kdl(joint.axis),
                        KDL::Joint::TransAxis);
    case urdf::Joint::FIXED: return KDL::Joint(joint.name, KDL::Joint::Fixed);
    default:
      throw std::runtime_error("kdl_from_urdf: joint '" + joint.name +
                               "' has a type KDL cannot represent (floating/planar)");
  }
}

// kdl_parser's urdf::Inertial -> KDL::RigidBodyInertia in the link frame.
KDL::RigidBodyInertia to_kdl(const urdf::Inertial& in) {
  const KDL::Frame F = to_kdl(in.origin);
  const KDL::RotationalInertia I(in.ixx, in.iyy, in.izz, in.ixy, in.ixz, in.iyz);
  const KDL::RigidBodyInertia rotated = F.M * KDL::RigidBodyInertia(0, KDL::Vector::Zero(), I);
  return KDL::RigidBodyInertia(in.mass, F.p, rotated.getRotationalInertia());
}

// Inertia of `link` plus every link hanging off it on fixed joints, except the subtree of
// `skip` (the next chain link), in the link's frame.
KDL::RigidBodyInertia fixed_subtree_inertia(const urdf::Link& link, const std::string& skip) {
  KDL::RigidBodyInertia I = link.inertial ? to_kdl(*link.inertial) : KDL::RigidBodyInertia::Zero();
  for (const urdf::LinkSharedPtr& child : link.child_links) {
    if (child->name == skip || child->parent_joint->type != urdf::Joint::FIXED) continue;
    I = I + to_kdl(child->parent_joint->parent_to_joint_origin_transform) *
                fixed_subtree_inertia(*child, "");
  }
  return I;
}

void add_children(const urdf::Link& link, KDL::Tree& tree) {
  for (const urdf::LinkSharedPtr& child : link.child_links) {
    const urdf::JointSharedPtr& joint = child->parent_joint;
    if (!joint)
      throw std::runtime_error("kdl_from_urdf: link '" + child->name + "' has no parent joint");
    const KDL::Frame F_parent_jnt = to_kdl(joint->parent_to_joint_origin_transform);
    const KDL::Segment segment(child->name, to_kdl(*joint, F_parent_jnt), F_parent_jnt);
    if (!tree.addSegment(segment, link.name))
      throw std::runtime_error("kdl_from_urdf: cannot hook '" + child->name + "' to '" + link.name +
                               "'");
    add_children(*child, tree);
  }
}

}  // namespace

KDL::Tree kdl_tree_from_urdf_model(const urdf::ModelInterface& model) {
  const urdf::LinkConstSharedPtr root = model.getRoot();
  if (!root) throw std::runtime_error("kdl_from_urdf: URDF has no root link");
  KDL::Tree tree(root->name);
  add_children(*root, tree);
  return tree;
}

KDL::Tree kdl_tree_from_urdf_file(const std::string& path) {
  const urdf::ModelInterfaceSharedPtr model = urdf::parseURDFFile(path);
  if (!model) throw std::runtime_error("kdl_from_urdf: urdfdom cannot parse '" + path + "'");
  return kdl_tree_from_urdf_model(*model);
}

KDL::Tree kdl_tree_from_urdf_string(const std::string& xml) {
  const urdf::ModelInterfaceSharedPtr model = urdf::parseURDF(xml);
  if (!model) throw std::runtime_error("kdl_from_urdf: urdfdom cannot parse the URDF string");
  return kdl_tree_from_urdf_model(*model);
}

KDL::Chain kdl_chain(const KDL::Tree& tree, const std::string& base_link,
                     const std::string& tip_link) {
  KDL::Chain chain;
  if (!tree.getChain(base_link, tip_link, chain))
    throw std::runtime_error("kdl_from_urdf: no chain '" + base_link + "' -> '" + tip_link + "'");
  return chain;
}

KDL::Chain compact_chain(const KDL::Chain& chain) {
  // Moving segment s: pose(q) = J_s(q) * F_s, J_s a rotation/translation about an axis through
  // JointOrigin(). A fixed prefix P in front of it is conjugated into the joint (origin P*o,
  // axis P.M*a) and prepended to F_s; fixed segments after it are appended to F_s.
  KDL::Chain out;
  KDL::Frame prefix = KDL::Frame::Identity();
  bool have_moving = false;
  KDL::Joint joint;
  KDL::Frame tip;
  std::string name;
  auto flush = [&]() {
    if (have_moving) out.addSegment(KDL::Segment(name, joint, tip));
  };
  for (unsigned int i = 0; i < chain.getNrOfSegments(); ++i) {
    const KDL::Segment& seg = chain.getSegment(i);
    const KDL::Joint& j = seg.getJoint();
    if (j.getType() == KDL::Joint::Fixed) {
      if (have_moving)
        tip = tip * seg.getFrameToTip();
      else
        prefix = prefix * seg.getFrameToTip();
      name = seg.getName();
      continue;
    }
    flush();
    const KDL::Joint::JointType type =
        (j.getType() == KDL::Joint::TransAxis || j.getType() == KDL::Joint::TransX ||
         j.getType() == KDL::Joint::TransY || j.getType() == KDL::Joint::TransZ)
            ? KDL::Joint::TransAxis
            : KDL::Joint::RotAxis;
    joint = KDL::Joint(j.getName(), prefix * j.JointOrigin(), prefix.M * j.JointAxis(), type);
    tip = prefix * seg.getFrameToTip();
    prefix = KDL::Frame::Identity();
    name = seg.getName();
    have_moving = true;
  }
  flush();
  if (!have_moving) out.addSegment(KDL::Segment(name, KDL::Joint(KDL::Joint::Fixed), prefix));
  return out;
}

KDL::Chain kdl_chain_from_dh(const trajcal::DhTable& table) {
  KDL::Chain chain;
  for (const trajcal::DhRow& row : table.rows) {
    const bool prismatic = row.type == trajcal::JointType::Prismatic;
    if (row.type == trajcal::JointType::Fixed)
      throw std::runtime_error("kdl_chain_from_dh: fixed DH rows are not supported");
    if (table.convention == trajcal::DhConvention::Standard) {
      chain.addSegment(KDL::Segment(
          row.link_name,
          KDL::Joint(row.joint_name, prismatic ? KDL::Joint::TransZ : KDL::Joint::RotZ),
          KDL::Frame::DH(row.a, row.alpha, row.d, row.theta)));
    } else {
      const KDL::Frame F = KDL::Frame::DH_Craig1989(row.a, row.alpha, row.d, row.theta);
      const KDL::Vector origin(row.a, 0, 0);
      const KDL::Vector axis = KDL::Rotation::RotX(row.alpha) * KDL::Vector(0, 0, 1);
      chain.addSegment(
          KDL::Segment(row.link_name,
                       KDL::Joint(row.joint_name, origin, axis,
                                  prismatic ? KDL::Joint::TransAxis : KDL::Joint::RotAxis),
                       F));
    }
  }
  return chain;
}

KDL::Chain kdl_dynamic_chain(const std::string& urdf_file, const std::string& base_link,
                             const std::string& tip_link) {
  const KDL::Chain bare = kdl_chain(kdl_tree_from_urdf_file(urdf_file), base_link, tip_link);
  const urdf::ModelInterfaceSharedPtr urdf = urdf::parseURDFFile(urdf_file);
  if (!urdf) throw std::runtime_error("kdl_from_urdf: urdfdom rejects " + urdf_file);
  KDL::Chain out;
  for (unsigned s = 0; s < bare.getNrOfSegments(); ++s) {
    const KDL::Segment& seg = bare.getSegment(s);
    const std::string next =
        s + 1 < bare.getNrOfSegments() ? bare.getSegment(s + 1).getName() : std::string();
    const urdf::LinkConstSharedPtr link = urdf->getLink(seg.getName());
    out.addSegment(KDL::Segment(seg.getName(), seg.getJoint(), seg.getFrameToTip(),
                                fixed_subtree_inertia(*link, next)));
  }
  return out;
}

}  // namespace trajcal::test
