#include "problems/model.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <sstream>

#include "problems/error.hpp"

namespace trajcal {

const char* to_string(JointType type) {
  switch (type) {
    case JointType::Revolute: return "revolute";
    case JointType::Continuous: return "continuous";
    case JointType::Prismatic: return "prismatic";
    case JointType::Fixed: return "fixed";
  }
  return "unknown";
}

const char* to_string(GeometryType type) {
  switch (type) {
    case GeometryType::Sphere: return "sphere";
    case GeometryType::Box: return "box";
    case GeometryType::Cylinder: return "cylinder";
    case GeometryType::Capsule: return "capsule";
    case GeometryType::Mesh: return "mesh";
  }
  return "unknown";
}

Eigen::Matrix3d rpy_to_matrix(const Eigen::Vector3d& rpy) {
  return (Eigen::AngleAxisd(rpy.z(), Eigen::Vector3d::UnitZ()) *
          Eigen::AngleAxisd(rpy.y(), Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(rpy.x(), Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

Eigen::Isometry3d make_pose(const Eigen::Vector3d& xyz, const Eigen::Vector3d& rpy) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = rpy_to_matrix(rpy);
  T.translation() = xyz;
  return T;
}

static Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d S;
  S << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return S;
}

JointMotion JointMotion::from(const Joint& joint) {
  JointMotion m;
  m.type = joint.type;
  m.q_index = joint.q_index;
  if (joint.is_mimic()) {
    m.q_scale = joint.mimic_multiplier;
    m.q_offset = joint.mimic_offset;
  }
  const Eigen::Matrix3d R0 = joint.origin.linear();
  m.p_origin = joint.origin.translation();
  m.axis_in_parent = R0 * joint.axis;
  if (joint.type == JointType::Revolute || joint.type == JointType::Continuous) {
    // Rodrigues: Rot(a, q) = cos(q) (I - a a^T) + sin(q) [a]x + a a^T.
    const Eigen::Matrix3d aaT = joint.axis * joint.axis.transpose();
    m.A = R0 * (Eigen::Matrix3d::Identity() - aaT);
    m.B = R0 * skew(joint.axis);
    m.C = R0 * aaT;
  } else {
    m.A.setZero();
    m.B.setZero();
    m.C = R0;
  }
  return m;
}

// ---------------------------------------------------------------------------------------

int Model::find_link(const std::string& name) const {
  for (size_t i = 0; i < links_.size(); ++i)
    if (links_[i].name == name) return static_cast<int>(i);
  return -1;
}

int Model::find_joint(const std::string& name) const {
  for (size_t i = 0; i < joints_.size(); ++i)
    if (joints_[i].name == name) return static_cast<int>(i);
  return -1;
}

int Model::find_frame(const std::string& name) const {
  for (size_t i = 0; i < frames_.size(); ++i)
    if (frames_[i].name == name) return static_cast<int>(i);
  return -1;
}

static std::string list_names(const std::vector<Frame>& frames, size_t max_names = 12) {
  std::ostringstream out;
  for (size_t i = 0; i < frames.size() && i < max_names; ++i)
    out << (i ? ", " : "") << frames[i].name;
  if (frames.size() > max_names) out << ", ... (" << frames.size() << " in all)";
  return out.str();
}

int Model::link(const std::string& name) const {
  const int i = find_link(name);
  if (i < 0) throw Error("robot '" + name_ + "' has no link '" + name + "'");
  return i;
}

int Model::frame(const std::string& name) const {
  const int i = find_frame(name);
  if (i < 0)
    throw Error("robot '" + name_ + "' has no frame '" + name +
                "' (frames: " + list_names(frames_) + ")");
  return i;
}

bool Model::is_ancestor(int ancestor, int link) const {
  while (link >= 0) {
    if (link == ancestor) return true;
    const int j = links_[link].parent_joint;
    link = j < 0 ? -1 : joints_[j].parent_link;
  }
  return false;
}

std::vector<int> Model::joint_path(int ancestor, int link) const {
  std::vector<int> path;
  while (link != ancestor) {
    const int j = links_[link].parent_joint;
    if (j < 0) throw Error("link '" + links_[ancestor].name + "' is not an ancestor");
    path.push_back(j);
    link = joints_[j].parent_link;
  }
  std::reverse(path.begin(), path.end());
  return path;
}

Eigen::VectorXd Model::neutral_configuration() const {
  Eigen::VectorXd q(nq());
  for (int i = 0; i < nq(); ++i) {
    const double lo = lower_[i], hi = upper_[i];
    q[i] = (std::isfinite(lo) && std::isfinite(hi)) ? 0.5 * (lo + hi) : 0.0;
  }
  return q;
}

void Model::add_frame(const std::string& name, int link, const Eigen::Isometry3d& offset) {
  if (find_frame(name) >= 0) throw Error("frame '" + name + "' already exists");
  if (link < 0 || link >= static_cast<int>(links_.size()))
    throw Error("frame '" + name + "': parent link index out of range");
  frames_.push_back(Frame{name, link, offset, false});
}

// ---------------------------------------------------------------------------------------

Link& ModelBuilder::add_link(const std::string& name) {
  links_.push_back(Link{});
  links_.back().name = name;
  return links_.back();
}

Joint& ModelBuilder::add_joint(const std::string& name, JointType type, const std::string& parent,
                               const std::string& child) {
  PendingJoint pj;
  pj.joint.name = name;
  pj.joint.type = type;
  pj.parent = parent;
  pj.child = child;
  joints_.push_back(pj);
  return joints_.back().joint;
}

Model ModelBuilder::build() const {
  const std::string where = "robot '" + name_ + "'";
  if (links_.empty()) throw Error(where + ": no links");
  std::map<std::string, int> link_by_name;
  for (size_t i = 0; i < links_.size(); ++i) {
    if (links_[i].name.empty()) throw Error(where + ": a link has an empty name");
    if (!link_by_name.emplace(links_[i].name, static_cast<int>(i)).second)
      throw Error(where + ": link '" + links_[i].name + "' defined twice");
  }
  std::map<std::string, int> joint_names;
  std::vector<int> parent_joint_of(links_.size(), -1);
  std::vector<std::vector<int>> children(links_.size());
  for (size_t j = 0; j < joints_.size(); ++j) {
    const PendingJoint& pj = joints_[j];
    const std::string jw = where + ": joint '" + pj.joint.name + "'";
    if (!joint_names.emplace(pj.joint.name, static_cast<int>(j)).second)
      throw Error(where + ": joint '" + pj.joint.name + "' defined twice");
    auto p = link_by_name.find(pj.parent), c = link_by_name.find(pj.child);
    if (p == link_by_name.end()) throw Error(jw + " names unknown parent link '" + pj.parent + "'");
    if (c == link_by_name.end()) throw Error(jw + " names unknown child link '" + pj.child + "'");
    if (parent_joint_of[c->second] >= 0)
      throw Error(where + ": link '" + pj.child + "' is the child of two joints ('" +
                  joints_[parent_joint_of[c->second]].joint.name + "' and '" + pj.joint.name +
                  "')");
    parent_joint_of[c->second] = static_cast<int>(j);
    children[p->second].push_back(static_cast<int>(j));
    if (pj.joint.is_actuated()) {
      const double n = pj.joint.axis.norm();
      if (!(n > 1e-12) || !pj.joint.axis.allFinite())
        throw Error(jw + " has a zero or non-finite axis");
      const JointLimits& l = pj.joint.limits;
      if (std::isnan(l.lower) || std::isnan(l.upper) || l.lower > l.upper)
        throw Error(jw + " has lower limit > upper limit");
    }
    if (!pj.joint.origin.matrix().allFinite()) throw Error(jw + " has a non-finite origin");
  }
  int root = -1;
  for (size_t i = 0; i < links_.size(); ++i) {
    if (parent_joint_of[i] < 0) {
      if (root >= 0)
        throw Error(where + ": more than one root link ('" + links_[root].name + "' and '" +
                    links_[i].name + "')");
      root = static_cast<int>(i);
    }
  }
  if (root < 0) throw Error(where + ": the joints form a cycle (no root link)");

  Model model;
  model.name_ = name_;
  // Depth-first from the root, children in the order their joints were added (document order
  // for URDF): parents come before children, each branch's joints stay contiguous in the
  // configuration vector, and joint k always has child link k + 1.
  std::vector<int> new_index(links_.size(), -1);
  new_index[root] = 0;
  model.links_.push_back(links_[root]);
  model.links_.back().parent_joint = -1;
  std::vector<int> stack(children[root].rbegin(), children[root].rend());
  while (!stack.empty()) {
    const int j = stack.back();
    stack.pop_back();
    const PendingJoint& pj = joints_[j];
    const int old_parent = link_by_name.at(pj.parent);
    const int old_child = link_by_name.at(pj.child);
    if (new_index[old_child] >= 0) throw Error(where + ": the joints form a cycle");
    Joint joint = pj.joint;
    joint.axis.normalize();
    joint.parent_link = new_index[old_parent];
    joint.child_link = static_cast<int>(model.links_.size());
    new_index[old_child] = joint.child_link;
    if (joint.type == JointType::Continuous) {
      joint.limits.lower = -std::numeric_limits<double>::infinity();
      joint.limits.upper = std::numeric_limits<double>::infinity();
    }
    if (joint.is_independent()) {
      joint.q_index = static_cast<int>(model.q_joints_.size());
      model.q_joints_.push_back(static_cast<int>(model.joints_.size()));
      model.q_names_.push_back(joint.name);
    } else {
      joint.q_index = -1;
    }
    model.links_.push_back(links_[old_child]);
    model.links_.back().parent_joint = static_cast<int>(model.joints_.size());
    model.joints_.push_back(joint);
    stack.insert(stack.end(), children[old_child].rbegin(), children[old_child].rend());
  }
  if (model.links_.size() != links_.size())
    throw Error(where + ": some links are not connected to root link '" + links_[root].name + "'");

  for (Joint& joint : model.joints_) {
    if (!joint.is_mimic()) continue;
    const std::string jw = where + ": joint '" + joint.name + "'";
    if (!joint.is_actuated()) throw Error(jw + " is fixed but has a <mimic>");
    const int master = model.find_joint(joint.mimic_joint);
    if (master < 0) throw Error(jw + " mimics unknown joint '" + joint.mimic_joint + "'");
    const Joint& m = model.joints_[master];
    if (!m.is_independent())
      throw Error(jw + " mimics '" + m.name + "', which is fixed or a mimic joint itself");
    joint.q_index = m.q_index;
  }
  for (size_t i = 0; i < model.links_.size(); ++i)
    model.frames_.push_back(
        Frame{model.links_[i].name, static_cast<int>(i), Eigen::Isometry3d::Identity(), true});
  for (const Joint& j : model.joints_) model.motions_.push_back(JointMotion::from(j));
  const int nq = model.nq();
  model.lower_.resize(nq);
  model.upper_.resize(nq);
  model.velocity_.resize(nq);
  for (int i = 0; i < nq; ++i) {
    const Joint& j = model.joints_[model.q_joints_[i]];
    model.lower_[i] = j.limits.lower;
    model.upper_[i] = j.limits.upper;
    model.velocity_[i] = j.limits.velocity;
  }
  return model;
}

}  // namespace trajcal
