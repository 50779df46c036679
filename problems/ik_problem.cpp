#include "problems/ik_problem.hpp"

#include <algorithm>
#include <cmath>
#include <set>

#include "problems/error.hpp"
#include "problems/robot.hpp"

namespace trajcal {

namespace {

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d S;
  S << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return S;
}

using RowJacobian =
    Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;

bool is_rigid(const Eigen::Isometry3d& T) {
  return T.matrix().allFinite() &&
         (T.linear().transpose() * T.linear() - Eigen::Matrix3d::Identity()).norm() < 1e-9 &&
         T.linear().determinant() > 0;
}

}  // namespace

Eigen::Vector3d rotation_log(const Eigen::Matrix3d& R) {
  Eigen::Quaterniond q(R);
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  const Eigen::Vector3d v = q.vec();
  const double sin_half = v.norm();
  if (sin_half < 1e-12) return 2.0 * v / q.w();  // small angle: phi ~ 2 v
  const double angle = 2.0 * std::atan2(sin_half, q.w());
  return (angle / sin_half) * v;
}

Eigen::Matrix3d so3_left_jacobian_inverse(const Eigen::Vector3d& phi) {
  const double theta = phi.norm();
  const Eigen::Matrix3d S = skew(phi);
  double coefficient;
  if (theta < 1e-4) {
    coefficient = 1.0 / 12.0 + theta * theta / 720.0;
  } else {
    coefficient = 1.0 / (theta * theta) - (1.0 + std::cos(theta)) / (2.0 * theta * std::sin(theta));
  }
  return Eigen::Matrix3d::Identity() - 0.5 * S + coefficient * S * S;
}

// ---------------------------------------------------------------------------------------

void IkProblem::validate() const {
  const int n = num_variables();
  if (n == 0) throw Error("IK problem has no variables");
  if (lower.size() != n || upper.size() != n)
    throw Error("IK problem: bounds do not match the variables");
  for (int i = 0; i < n; ++i)
    if (std::isnan(lower[i]) || std::isnan(upper[i]) || lower[i] > upper[i])
      throw Error("IK problem: bad bounds for '" + variable_names[i] + "'");
  if (chains.empty()) throw Error("IK problem has no chains");
  for (const IkChain& c : chains) {
    if (static_cast<int>(c.variable.size()) != c.chain.dof())
      throw Error("IK problem: chain '" + c.name + "' variable map has the wrong size");
    for (int v : c.variable)
      if (v < 0 || v >= n)
        throw Error("IK problem: chain '" + c.name + "' maps outside the variables");
  }
  if (targets.empty() && !relative) throw Error("IK problem has no targets");
  for (size_t i = 0; i < targets.size(); ++i) {
    const IkTarget& t = targets[i];
    const std::string what = "IK target " + std::to_string(i + 1);
    if (t.chain < 0 || t.chain >= static_cast<int>(chains.size()))
      throw Error(what + ": unknown chain");
    if (!is_rigid(t.pose)) throw Error(what + ": the pose is not a finite rigid transform");
    if (!(t.position_weight > 0) || !(t.orientation_weight >= 0) ||
        !std::isfinite(t.position_weight) || !std::isfinite(t.orientation_weight))
      throw Error(what + ": weights must be finite, position weight > 0, orientation weight >= 0");
  }
  if (posture) {
    if (posture->preferred.size() != n)
      throw Error("IK posture: preferred configuration has the wrong size");
    if (!posture->preferred.allFinite() || !(posture->weight >= 0))
      throw Error("IK posture: non-finite preferred configuration or negative weight");
  }
  if (relative) {
    const int m = static_cast<int>(chains.size());
    if (relative->chain_a < 0 || relative->chain_a >= m || relative->chain_b < 0 ||
        relative->chain_b >= m || relative->chain_a == relative->chain_b)
      throw Error("IK relative-pose constraint: needs two different chains of the problem");
    if (!is_rigid(relative->a_T_b))
      throw Error("IK relative-pose constraint: not a rigid transform");
  }
  if (!(position_tolerance > 0) || !(orientation_tolerance > 0))
    throw Error("IK tolerances must be positive");
}

IkProblem IkProblem::single(const std::string& name, const Chain& chain,
                            const Eigen::Isometry3d& target) {
  IkProblem p;
  p.variable_names = chain.joint_names();
  p.lower = chain.lower_limits();
  p.upper = chain.upper_limits();
  IkChain c{name, chain, {}};
  for (int i = 0; i < chain.dof(); ++i) c.variable.push_back(i);
  p.chains.push_back(std::move(c));
  IkTarget t;
  t.chain = 0;
  t.pose = target;
  p.targets.push_back(t);
  return p;
}

IkProblem IkProblem::dual(const DualArm& robot, const std::vector<std::string>& model_q_names) {
  std::set<int> used(robot.left().q_indices().begin(), robot.left().q_indices().end());
  used.insert(robot.right().q_indices().begin(), robot.right().q_indices().end());
  const std::vector<int> model_index(used.begin(), used.end());
  IkProblem p;
  const int n = static_cast<int>(model_index.size());
  p.lower.resize(n);
  p.upper.resize(n);
  for (int v = 0; v < n; ++v) p.variable_names.push_back(model_q_names.at(model_index[v]));
  for (const auto* arm : {&robot.left(), &robot.right()}) {
    IkChain c{arm == &robot.left() ? robot.left_name() : robot.right_name(), *arm, {}};
    for (int i = 0; i < arm->dof(); ++i) {
      const int v = static_cast<int>(
          std::lower_bound(model_index.begin(), model_index.end(), arm->q_indices()[i]) -
          model_index.begin());
      c.variable.push_back(v);
      p.lower[v] = arm->lower_limits()[i];
      p.upper[v] = arm->upper_limits()[i];
    }
    p.chains.push_back(std::move(c));
  }
  return p;
}

IkProblem IkProblem::dual_poses(const DualArm& robot, const std::vector<std::string>& model_q_names,
                                const Eigen::Isometry3d& left, const Eigen::Isometry3d& right) {
  IkProblem p = dual(robot, model_q_names);
  IkTarget l, r;
  l.chain = 0;
  l.pose = left;
  r.chain = 1;
  r.pose = right;
  p.targets = {l, r};
  return p;
}

IkProblem IkProblem::held_object(const DualArm& robot,
                                 const std::vector<std::string>& model_q_names,
                                 const Eigen::Isometry3d& object,
                                 const Eigen::Isometry3d& grasp_left,
                                 const Eigen::Isometry3d& grasp_right) {
  IkProblem p = dual_poses(robot, model_q_names, object * grasp_left.inverse(),
                           object * grasp_right.inverse());
  IkRelativePose rel;
  rel.chain_a = 0;
  rel.chain_b = 1;
  rel.a_T_b = grasp_left * grasp_right.inverse();
  p.relative = rel;
  return p;
}

bool IkErrors::converged(const IkProblem& p) const {
  return within_limits && position <= p.position_tolerance &&
         orientation <= p.orientation_tolerance && relative_position <= p.position_tolerance &&
         relative_orientation <= p.orientation_tolerance && min_clearance_margin >= 0.0;
}

// ---------------------------------------------------------------------------------------

IkEvaluator::IkEvaluator(const IkProblem& problem) : problem_(&problem) {
  problem.validate();
  n_ = problem.num_variables();
  for (const IkTarget& t : problem.targets) target_rows_ += t.kind == IkTargetKind::Pose ? 6 : 3;
  for (const auto& c : problem.clearances) clearance_rows_ += c->num_constraints();
  for (const IkChain& c : problem.chains) {
    data_.emplace_back(c.chain);
    jac_.emplace_back(6, n_);
    jac_chain_.emplace_back(6, c.chain.dof());
    tip_.push_back(Eigen::Isometry3d::Identity());
    q_chain_.emplace_back(c.chain.dof());
  }
  last_x_ = Eigen::VectorXd::Constant(n_, std::nan(""));
  clearance_scratch_.resize(clearance_rows_);
}

void IkEvaluator::update(const Eigen::Ref<const Eigen::VectorXd>& x, bool jacobians) {
  const bool same = have_fk_ && x == last_x_;
  if (same && (!jacobians || have_jacobians_)) return;
  last_x_ = x;
  const auto& chains = problem_->chains;
  for (size_t c = 0; c < chains.size(); ++c) {
    const IkChain& ic = chains[c];
    for (int i = 0; i < ic.chain.dof(); ++i) q_chain_[c][i] = x[ic.variable[i]];
    if (jacobians) {
      tip_[c] = ic.chain.jacobian(data_[c], q_chain_[c], jac_chain_[c]);
      jac_[c].setZero();
      for (int i = 0; i < ic.chain.dof(); ++i) jac_[c].col(ic.variable[i]) += jac_chain_[c].col(i);
    } else {
      tip_[c] = ic.chain.tip_pose(q_chain_[c]);
    }
  }
  have_fk_ = true;
  have_jacobians_ = jacobians;
}

const Eigen::Isometry3d& IkEvaluator::tip(int c, const Eigen::Ref<const Eigen::VectorXd>& x) {
  update(x, false);
  return tip_[c];
}

void IkEvaluator::target_residuals(const Eigen::Ref<const Eigen::VectorXd>& x, double* r,
                                   double* J) {
  update(x, J != nullptr);
  int row = 0;
  for (const IkTarget& t : problem_->targets) {
    const Eigen::Isometry3d& T = tip_[t.chain];
    Eigen::Map<Eigen::Vector3d>(r + row) =
        t.position_weight * (T.translation() - t.pose.translation());
    if (J) RowJacobian(J + row * n_, 3, n_) = t.position_weight * jac_[t.chain].topRows<3>();
    if (t.kind == IkTargetKind::Pose) {
      const Eigen::Vector3d phi = rotation_log(T.linear() * t.pose.linear().transpose());
      Eigen::Map<Eigen::Vector3d>(r + row + 3) = t.orientation_weight * phi;
      if (J)
        RowJacobian(J + (row + 3) * n_, 3, n_).noalias() =
            t.orientation_weight * so3_left_jacobian_inverse(phi) * jac_[t.chain].bottomRows<3>();
      row += 6;
    } else {
      row += 3;
    }
  }
}

void IkEvaluator::relative_residuals(const Eigen::Ref<const Eigen::VectorXd>& x, double* r,
                                     double* J) {
  if (!problem_->relative) return;
  update(x, J != nullptr);
  const IkRelativePose& rel = *problem_->relative;
  const Eigen::Isometry3d& Ta = tip_[rel.chain_a];
  const Eigen::Isometry3d& Tb = tip_[rel.chain_b];
  const Eigen::Matrix3d RaT = Ta.linear().transpose();
  const Eigen::Vector3d d = Tb.translation() - Ta.translation();
  Eigen::Map<Eigen::Vector3d>(r + 0) = RaT * d - rel.a_T_b.translation();
  const Eigen::Vector3d phi = rotation_log(RaT * Tb.linear() * rel.a_T_b.linear().transpose());
  Eigen::Map<Eigen::Vector3d>(r + 3) = phi;
  if (!J) return;
  const auto& Ja = jac_[rel.chain_a];
  const auto& Jb = jac_[rel.chain_b];
  RowJacobian(J, 3, n_).noalias() =
      RaT * (Jb.topRows<3>() - Ja.topRows<3>() + skew(d) * Ja.bottomRows<3>());
  RowJacobian(J + 3 * n_, 3, n_).noalias() =
      so3_left_jacobian_inverse(phi) * RaT * (Jb.bottomRows<3>() - Ja.bottomRows<3>());
}

void IkEvaluator::posture_residuals(const Eigen::Ref<const Eigen::VectorXd>& x, double* r,
                                    double* J) const {
  if (!problem_->posture) return;
  const IkPosture& p = *problem_->posture;
  Eigen::Map<Eigen::VectorXd>(r, n_) = p.weight * (x - p.preferred);
  if (J) {
    RowJacobian Jm(J, n_, n_);
    Jm.setZero();
    Jm.diagonal().setConstant(p.weight);
  }
}

void IkEvaluator::clearance_values(const Eigen::Ref<const Eigen::VectorXd>& x, double* d,
                                   double* J) const {
  int row = 0;
  for (const auto& c : problem_->clearances) {
    c->evaluate(x, d + row, J ? J + row * n_ : nullptr);
    row += c->num_constraints();
  }
}

IkErrors IkEvaluator::errors(const Eigen::Ref<const Eigen::VectorXd>& x) {
  update(x, false);
  IkErrors e;
  for (const IkTarget& t : problem_->targets) {
    const Eigen::Isometry3d& T = tip_[t.chain];
    e.position = std::max(e.position, (T.translation() - t.pose.translation()).norm());
    if (t.kind == IkTargetKind::Pose)
      e.orientation =
          std::max(e.orientation, rotation_log(T.linear() * t.pose.linear().transpose()).norm());
  }
  if (problem_->relative) {
    const IkRelativePose& rel = *problem_->relative;
    const Eigen::Isometry3d rel_actual = tip_[rel.chain_a].inverse() * tip_[rel.chain_b];
    e.relative_position = (rel_actual.translation() - rel.a_T_b.translation()).norm();
    e.relative_orientation =
        rotation_log(rel_actual.linear() * rel.a_T_b.linear().transpose()).norm();
  }
  e.min_clearance_margin = std::numeric_limits<double>::infinity();
  if (clearance_rows_ > 0) {
    std::vector<double>& d = clearance_scratch_;
    clearance_values(x, d.data(), nullptr);
    int row = 0;
    for (const auto& c : problem_->clearances)
      for (int i = 0; i < c->num_constraints(); ++i, ++row)
        e.min_clearance_margin = std::min(e.min_clearance_margin, d[row] - c->min_distance());
  }
  for (int i = 0; i < n_; ++i)
    if (!(x[i] >= problem_->lower[i] - 1e-10 && x[i] <= problem_->upper[i] + 1e-10))
      e.within_limits = false;
  return e;
}

}  // namespace trajcal
