#include "tests/support/test_support.hpp"

#include <urdf_parser/urdf_parser.h>
#include <cmath>
#include <filesystem>
#include <kdl/chain.hpp>
#include <stdexcept>

#ifndef TRAJCAL_SHARED_DIR
#error "TRAJCAL_SHARED_DIR must be defined by CMake"
#endif
#ifndef TRAJCAL_EXAMPLES_DIR
#error "TRAJCAL_EXAMPLES_DIR must be defined by CMake"
#endif

namespace trajcal::test {

std::string shared_dir() {
  return TRAJCAL_SHARED_DIR;
}
std::string examples_dir() {
  return TRAJCAL_EXAMPLES_DIR;
}

std::optional<std::string> shared_file(const std::string& relative) {
  const std::filesystem::path path = std::filesystem::path(shared_dir()) / relative;
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) return std::nullopt;
  return path.string();
}

std::string examples_file(const std::string& relative) {
  return (std::filesystem::path(examples_dir()) / relative).string();
}

Eigen::VectorXd random_configuration(const Eigen::VectorXd& lower, const Eigen::VectorXd& upper,
                                     std::mt19937_64& rng) {
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  Eigen::VectorXd q(lower.size());
  for (Eigen::Index i = 0; i < q.size(); ++i) {
    double lo = lower[i], hi = upper[i];
    if (!std::isfinite(lo) || !std::isfinite(hi)) {
      lo = -M_PI;
      hi = M_PI;
    }
    q[i] = lo + (hi - lo) * unit(rng);
  }
  return q;
}

Eigen::Isometry3d to_eigen(const KDL::Frame& frame) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  for (int r = 0; r < 3; ++r) {
    T.translation()[r] = frame.p(r);
    for (int c = 0; c < 3; ++c) T.linear()(r, c) = frame.M(r, c);
  }
  return T;
}

Eigen::Matrix<double, 6, Eigen::Dynamic> to_eigen(const KDL::Jacobian& J) {
  return J.data;
}

double position_error(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
  return (a.translation() - b.translation()).cwiseAbs().maxCoeff();
}

double rotation_error(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
  return (a.linear() - b.linear()).cwiseAbs().maxCoeff();
}

Eigen::Vector3d rotation_log(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.angle() * aa.axis();
}

Eigen::Matrix<double, 6, Eigen::Dynamic> finite_difference_jacobian(
    const std::function<Eigen::Isometry3d(const Eigen::VectorXd&)>& pose, const Eigen::VectorXd& q,
    double h) {
  Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, q.size());
  for (Eigen::Index i = 0; i < q.size(); ++i) {
    Eigen::VectorXd qp = q, qm = q;
    qp[i] += h;
    qm[i] -= h;
    const Eigen::Isometry3d Tp = pose(qp), Tm = pose(qm);
    J.block<3, 1>(0, i) = (Tp.translation() - Tm.translation()) / (2 * h);
    J.block<3, 1>(3, i) = rotation_log(Tp.linear() * Tm.linear().transpose()) / (2 * h);
  }
  return J;
}

std::map<std::string, MimicInfo> urdf_mimic_joints(const std::string& urdf_path) {
  const urdf::ModelInterfaceSharedPtr model = urdf::parseURDFFile(urdf_path);
  if (!model) throw std::runtime_error("urdfdom cannot parse '" + urdf_path + "'");
  std::map<std::string, MimicInfo> out;
  for (const auto& [name, joint] : model->joints_)
    if (joint->mimic)
      out[name] =
          MimicInfo{joint->mimic->joint_name, joint->mimic->multiplier, joint->mimic->offset};
  return out;
}

JointValueMap::JointValueMap(std::vector<std::string> q_names,
                             std::map<std::string, MimicInfo> mimic)
    : q_names_(std::move(q_names)), mimic_(std::move(mimic)) {
  for (size_t i = 0; i < q_names_.size(); ++i) index_[q_names_[i]] = static_cast<int>(i);
}

double JointValueMap::value(const std::string& joint, const Eigen::VectorXd& q) const {
  if (auto it = index_.find(joint); it != index_.end()) return q[it->second];
  if (auto it = mimic_.find(joint); it != mimic_.end())
    return it->second.multiplier * value(it->second.master, q) + it->second.offset;
  throw std::runtime_error("JointValueMap: no configuration entry for joint '" + joint + "'");
}

void JointValueMap::tree_q(const KDL::Tree& tree, const Eigen::VectorXd& q,
                           KDL::JntArray& out) const {
  if (out.rows() != tree.getNrOfJoints()) out.resize(tree.getNrOfJoints());
  for (const auto& [name, element] : tree.getSegments()) {
    const KDL::Joint& joint = GetTreeElementSegment(element).getJoint();
    if (joint.getType() == KDL::Joint::Fixed) continue;
    out(GetTreeElementQNr(element)) = value(joint.getName(), q);
  }
}

void JointValueMap::chain_q(const std::vector<std::string>& names, const Eigen::VectorXd& q,
                            KDL::JntArray& out) const {
  if (out.rows() != names.size()) out.resize(static_cast<unsigned int>(names.size()));
  for (size_t i = 0; i < names.size(); ++i) out(static_cast<unsigned int>(i)) = value(names[i], q);
}

std::vector<std::string> kdl_joint_names(const KDL::Chain& chain) {
  std::vector<std::string> names;
  for (unsigned int i = 0; i < chain.getNrOfSegments(); ++i) {
    const KDL::Joint& joint = chain.getSegment(i).getJoint();
    if (joint.getType() != KDL::Joint::Fixed) names.push_back(joint.getName());
  }
  return names;
}

}  // namespace trajcal::test
