#include "problems/dynamics.hpp"

#include <Eigen/Eigenvalues>
#include <cmath>
#include <limits>
#include <sstream>
#include <utility>

#include "problems/error.hpp"
#include "problems/fast_math.hpp"

namespace trajcal {

namespace {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat6 = Eigen::Matrix<double, 6, 6>;

std::string num(double x) {
  std::ostringstream s;
  s << x;
  return s.str();
}

Mat3 skew(const Vec3& a) {
  Mat3 S;
  S << 0, -a.z(), a.y(), a.z(), 0, -a.x(), -a.y(), a.x(), 0;
  return S;
}

// Mass and rotational inertia (about the COM) of one link or body: physically possible?
// Returns an empty string when it is, else what is wrong.
std::string inertial_problem(double mass, const Mat3& inertia) {
  if (!std::isfinite(mass)) return "a non-finite mass";
  if (mass < 0) return "a negative mass (" + num(mass) + " kg)";
  if (!inertia.allFinite()) return "a non-finite inertia";
  const double scale = inertia.cwiseAbs().maxCoeff();
  if ((inertia - inertia.transpose()).cwiseAbs().maxCoeff() > 1e-12 * scale)
    return "an asymmetric inertia matrix";
  if (scale == 0) return "";
  const Eigen::Vector3d ev =
      Eigen::SelfAdjointEigenSolver<Mat3>(inertia, Eigen::EigenvaluesOnly).eigenvalues();
  const double tol = 1e-9 * scale;
  if (ev[0] < -tol)
    return "an inertia that is not positive semi-definite (principal moments " + num(ev[0]) + ", " +
           num(ev[1]) + ", " + num(ev[2]) + " kg m^2)";
  // Relative 1e-6: URDF files print rounded principal moments of thin rods and plates.
  if (ev[0] + ev[1] < ev[2] - 1e-6 * scale)
    return "an inertia that violates the triangle inequality (principal moments " + num(ev[0]) +
           ", " + num(ev[1]) + ", " + num(ev[2]) + " kg m^2)";
  return "";
}

// Sum of rigid bodies expressed in one frame: mass, first moment, inertia about the origin.
struct InertiaSum {
  double mass = 0;
  Vec3 moment = Vec3::Zero();
  Mat3 inertia_origin = Mat3::Zero();

  // A body with COM `com` and rotational inertia `inertia_com` about it, both in this frame.
  void add(double m, const Vec3& com, const Mat3& inertia_com) {
    mass += m;
    moment += m * com;
    inertia_origin +=
        inertia_com + m * (com.squaredNorm() * Mat3::Identity() - com * com.transpose());
  }
  RigidBody body() const {
    RigidBody b;
    b.mass = mass;
    b.com = mass > 0 ? Vec3(moment / mass) : Vec3::Zero();
    b.inertia = inertia_origin -
                mass * (b.com.squaredNorm() * Mat3::Identity() - b.com * b.com.transpose());
    b.inertia = 0.5 * (b.inertia + b.inertia.transpose()).eval();
    return b;
  }
};

void check_gravity(const Eigen::Vector3d& g) {
  if (!g.allFinite()) throw Error("rigid-body model: gravity is not finite");
}

void check_size(const char* function, const char* what, Eigen::Index got, int dof) {
  if (got != dof)
    throw Error(std::string(function) + ": " + what + " has " + std::to_string(got) +
                " entries, the chain has " + std::to_string(dof) + " joints");
}

// ---- spatial algebra: motion [w; v], force [n; f], both at the body-frame origin ----------------

// Body inertia about the body origin: mass m, first moment h = m c, rotational inertia Io.
struct BodyInertia {
  double m;
  Vec3 h;
  Mat3 Io;
};

inline BodyInertia body_inertia(const RigidBody& b) {
  return {
      b.mass, b.mass * b.com,
      b.inertia + b.mass * (b.com.squaredNorm() * Mat3::Identity() - b.com * b.com.transpose())};
}

inline Vec6 inertia_times(const BodyInertia& I, const Vec6& v) {
  Vec6 out;
  out.head<3>().noalias() = I.Io * v.head<3>();
  out.head<3>() += I.h.cross(v.tail<3>());
  out.tail<3>() = I.m * v.tail<3>() - I.h.cross(v.head<3>());
  return out;
}

// v x* f
inline Vec6 cross_force(const Vec6& v, const Vec6& f) {
  Vec6 out;
  out.head<3>() = v.head<3>().cross(f.head<3>()) + v.tail<3>().cross(f.tail<3>());
  out.tail<3>() = v.head<3>().cross(f.tail<3>());
  return out;
}

// Motion vector from parent to body coordinates (X m), body at p with orientation R in the parent.
inline Vec6 motion_to_body(const Mat3& R, const Vec3& p, const Vec6& m) {
  Vec6 out;
  out.head<3>().noalias() = R.transpose() * m.head<3>();
  out.tail<3>().noalias() = R.transpose() * (m.tail<3>() + m.head<3>().cross(p));
  return out;
}

// Force vector from body to parent coordinates (X^T f).
inline Vec6 force_to_parent(const Mat3& R, const Vec3& p, const Vec6& f) {
  Vec6 out;
  out.tail<3>().noalias() = R * f.tail<3>();
  out.head<3>().noalias() = R * f.head<3>();
  out.head<3>() += p.cross(out.tail<3>());
  return out;
}

// Index of the joint's motion subspace S in a 6-vector: S = e_2 (revolute about z) or e_5.
inline int s_index(const ChainSegment& seg) {
  return seg.prismatic ? 5 : 2;
}

// A rigid-body inertia (about the body origin) moved from a body's frame into its parent's,
// the body at p with orientation R: two 3x3 products instead of a 6x6 congruence.
inline void move_to_parent(const Mat3& R, const Vec3& p, BodyInertia& I) {
  const Vec3 r = R * I.h;
  Mat3 RI;
  RI.noalias() = R * I.Io;
  I.Io.noalias() = RI * R.transpose();
  I.Io += (I.m * p.squaredNorm() + 2 * p.dot(r)) * Mat3::Identity();
  I.Io.noalias() -= I.m * p * p.transpose();
  I.Io.noalias() -= r * p.transpose();
  I.Io.noalias() -= p * r.transpose();
  I.h = r + I.m * p;
}

// I S for the joint's motion subspace S (revolute: [z; 0], prismatic: [0; z]).
inline Vec6 composite_times_s(const BodyInertia& I, bool prismatic) {
  Vec6 F;
  if (!prismatic)
    F << I.Io.col(2), -I.h.y(), I.h.x(), 0;
  else
    F << I.h.y(), -I.h.x(), 0, 0, 0, I.m;
  return F;
}

// data.rotation / translation (parent -> body) and data.frame (base -> body) at q.
void update_kinematics(const RigidBodyModel& model, RigidBodyData& data,
                       const Eigen::Ref<const Eigen::VectorXd>& q) {
  const std::vector<ChainSegment>& segs = model.chain().segments();
  const int n = model.dof();
  for (int i = 0; i < n; ++i) {
    const ChainSegment& seg = segs[i];
    Mat3& R = data.rotation[i];
    Vec3& p = data.translation[i];
    if (seg.prismatic) {
      R = seg.R_origin;
      p = seg.p_origin + q[i] * seg.R_origin.col(2);
    } else {
      double s, c;
      fast_sincos(q[i], s, c);
      R.col(0) = c * seg.R_origin.col(0) + s * seg.R_origin.col(1);
      R.col(1) = c * seg.R_origin.col(1) - s * seg.R_origin.col(0);
      R.col(2) = seg.R_origin.col(2);
      p = seg.p_origin;
    }
    Eigen::Isometry3d& T = data.frame[i];
    if (i == 0) {
      T.linear() = R;
      T.translation() = p;
    } else {
      const Eigen::Isometry3d& Tp = data.frame[i - 1];
      T.linear().noalias() = Tp.linear() * R;
      T.translation().noalias() = Tp.linear() * p;
      T.translation() += Tp.translation();
    }
  }
}

// Body velocities v_i (data.v) and, when wanted, S_i' = v_i x S_i (data.s_dot). Needs
// update_kinematics.
void update_velocities(const RigidBodyModel& model, RigidBodyData& data,
                       const Eigen::Ref<const Eigen::VectorXd>& qd, bool s_dot) {
  const std::vector<ChainSegment>& segs = model.chain().segments();
  const int n = model.dof();
  for (int i = 0; i < n; ++i) {
    Vec6& v = data.v[i];
    if (i == 0)
      v.setZero();
    else
      v = motion_to_body(data.rotation[i], data.translation[i], data.v[i - 1]);
    const int s = s_index(segs[i]);
    v[s] += qd[i];
    if (s_dot) {
      Vec6& sd = data.s_dot[i];
      if (s == 2)  // [w x z; v x z]
        sd << v[1], -v[0], 0, v[4], -v[3], 0;
      else  // [0; w x z]
        sd << 0, 0, 0, v[1], -v[0], 0;
    }
  }
}

// RNEA after update_kinematics: tau = D qdd + C qd + G (qd / qdd may be null = zero, gravity
// optional). Body forces end up in data.f (composite, in body coordinates).
void rnea(const RigidBodyModel& model, RigidBodyData& data, const double* qd, const double* qdd,
          bool gravity, Eigen::Ref<Eigen::VectorXd> tau) {
  const std::vector<ChainSegment>& segs = model.chain().segments();
  const std::vector<RigidBody>& bodies = model.bodies();
  const int n = model.dof();
  Vec6 a0 = Vec6::Zero();
  if (gravity) a0.tail<3>() = -model.gravity();
  for (int i = 0; i < n; ++i) {
    const Mat3& R = data.rotation[i];
    const Vec3& p = data.translation[i];
    const int s = s_index(segs[i]);
    Vec6& v = data.v[i];
    Vec6& a = data.a[i];
    if (i == 0) {
      v.setZero();
      a = motion_to_body(R, p, a0);
    } else {
      v = motion_to_body(R, p, data.v[i - 1]);
      a = motion_to_body(R, p, data.a[i - 1]);
    }
    if (qd) {
      const double w = qd[i];
      v[s] += w;
      if (s == 2) {  // + v x (z w, 0)
        a[0] += v[1] * w;
        a[1] -= v[0] * w;
        a[3] += v[4] * w;
        a[4] -= v[3] * w;
      } else {  // + v x (0, z w)
        a[3] += v[1] * w;
        a[4] -= v[0] * w;
      }
    }
    if (qdd) a[s] += qdd[i];
    const BodyInertia I = body_inertia(bodies[i]);
    data.f[i] = inertia_times(I, a);
    if (qd) data.f[i] += cross_force(v, inertia_times(I, v));
  }
  for (int i = n - 1; i >= 0; --i) {
    tau[i] = data.f[i][s_index(segs[i])];
    if (i > 0) data.f[i - 1] += force_to_parent(data.rotation[i], data.translation[i], data.f[i]);
  }
}

// CRBA after update_kinematics. The composite inertia is carried as (mass, first moment,
// inertia about the origin): moving it to the parent frame costs two 3x3 products, a third of
// a 6x6 congruence.
void crba(const RigidBodyModel& model, RigidBodyData& data, Eigen::Ref<Eigen::MatrixXd> D) {
  const std::vector<ChainSegment>& segs = model.chain().segments();
  const std::vector<RigidBody>& bodies = model.bodies();
  const int n = model.dof();
  BodyInertia Ic{0, Vec3::Zero(), Mat3::Zero()};
  for (int i = n - 1; i >= 0; --i) {
    if (i < n - 1) move_to_parent(data.rotation[i + 1], data.translation[i + 1], Ic);
    const BodyInertia I = body_inertia(bodies[i]);
    Ic.m += I.m;
    Ic.h += I.h;
    Ic.Io += I.Io;
    Vec6 F = composite_times_s(Ic, segs[i].prismatic);
    D(i, i) = F[s_index(segs[i])];
    for (int j = i - 1; j >= 0; --j) {
      F = force_to_parent(data.rotation[j + 1], data.translation[j + 1], F);
      D(j, i) = D(i, j) = F[s_index(segs[j])];
    }
  }
}

double friction_of(const JointFriction& f, double v) {
  const double sign = f.smoothing_velocity > 0 ? std::tanh(v / f.smoothing_velocity)
                                               : static_cast<double>((v > 0) - (v < 0));
  double level = f.coulomb;
  if (f.stribeck > 0) {
    const double r = v / f.stribeck_velocity;
    level += (f.stribeck - f.coulomb) * std::exp(-r * r);
  }
  return level * sign + f.viscous * v;
}

}  // namespace

// ---- model --------------------------------------------------------------------------------------

RigidBodyModel::RigidBodyModel(const Model& model, const std::string& base_frame,
                               const std::string& tip_frame, const Eigen::Vector3d& gravity)
    : chain_(model, base_frame, tip_frame), gravity_(gravity) {
  const std::string where = "dynamics of chain " + base_frame + " -> " + tip_frame;
  check_gravity(gravity);
  if (chain_.dof() == 0) throw Error(where + ": the chain has no moving joints");
  const std::vector<Link>& links = model.links();
  const std::vector<Joint>& joints = model.joints();
  std::vector<std::vector<int>> child_joints(links.size());
  for (size_t j = 0; j < joints.size(); ++j) child_joints[joints[j].parent_link].push_back(j);

  const int base_link = model.frames()[model.frame(base_frame)].link;
  const int tip_link = model.frames()[model.frame(tip_frame)].link;
  int k = 0;
  for (int j : model.joint_path(base_link, tip_link)) {
    if (!joints[j].is_actuated()) continue;
    // The child link's frame in the joint's segment frame is the rotation to_link; then every
    // link reached from it through fixed joints only (the rest of the chain up to the next
    // moving joint, fixed side branches, links beyond the tip frame) moves with it.
    Eigen::Isometry3d T_link = Eigen::Isometry3d::Identity();
    T_link.linear() = chain_.segments()[k].to_link;
    InertiaSum sum;
    std::vector<std::pair<int, Eigen::Isometry3d>> stack{{joints[j].child_link, T_link}};
    while (!stack.empty()) {
      const auto [l, T] = stack.back();
      stack.pop_back();
      const Link& link = links[l];
      if (link.has_inertial) {
        const std::string problem = inertial_problem(link.inertial.mass, link.inertial.inertia);
        if (!problem.empty()) throw Error(where + ": link '" + link.name + "' has " + problem);
        const Eigen::Isometry3d com_frame = T * link.inertial.origin;
        const Mat3& Rc = com_frame.linear();
        sum.add(link.inertial.mass, com_frame.translation(),
                Rc * link.inertial.inertia * Rc.transpose());
      }
      for (int cj : child_joints[l])
        if (joints[cj].type == JointType::Fixed)
          stack.emplace_back(joints[cj].child_link, T * joints[cj].origin);
    }
    bodies_.push_back(sum.body());
    ++k;
  }
  bool any_mass = false;
  for (const RigidBody& b : bodies_) any_mass = any_mass || b.mass > 0 || !b.inertia.isZero(0);
  if (!any_mass)
    throw Error(where + ": no link of the chain has an inertial (mass), so it has no dynamics");
  friction_.assign(bodies_.size(), JointFriction{});
}

RigidBodyModel::RigidBodyModel(const Chain& chain, std::vector<RigidBody> bodies,
                               const Eigen::Vector3d& gravity)
    : chain_(chain), bodies_(std::move(bodies)), gravity_(gravity) {
  const std::string where = "dynamics of chain " + chain.base_frame() + " -> " + chain.tip_frame();
  check_gravity(gravity);
  if (chain_.dof() == 0) throw Error(where + ": the chain has no moving joints");
  if (static_cast<int>(bodies_.size()) != chain_.dof())
    throw Error(where + ": " + std::to_string(bodies_.size()) + " bodies for " +
                std::to_string(chain_.dof()) + " joints");
  for (size_t i = 0; i < bodies_.size(); ++i) {
    const std::string problem = inertial_problem(bodies_[i].mass, bodies_[i].inertia);
    if (!problem.empty())
      throw Error(where + ": body " + std::to_string(i) + " (joint '" + chain_.joint_names()[i] +
                  "') has " + problem);
    if (!bodies_[i].com.allFinite())
      throw Error(where + ": body " + std::to_string(i) + " (joint '" + chain_.joint_names()[i] +
                  "') has a non-finite centre of mass");
  }
  friction_.assign(bodies_.size(), JointFriction{});
}

RigidBodyModel RigidBodyModel::with_friction(std::vector<JointFriction> friction) const {
  if (static_cast<int>(friction.size()) != dof())
    throw Error("friction: " + std::to_string(friction.size()) + " entries for " +
                std::to_string(dof()) + " joints");
  for (size_t i = 0; i < friction.size(); ++i) {
    const JointFriction& f = friction[i];
    const std::string joint = "friction of joint '" + chain_.joint_names()[i] + "': ";
    for (const auto& [name, value] : {std::pair<const char*, double>{"coulomb", f.coulomb},
                                      {"viscous", f.viscous},
                                      {"stribeck", f.stribeck},
                                      {"stribeck_velocity", f.stribeck_velocity},
                                      {"smoothing_velocity", f.smoothing_velocity}})
      if (!(value >= 0) || !std::isfinite(value))
        throw Error(joint + name + " must be finite and >= 0 (got " + num(value) + ")");
    if (f.stribeck > 0 && !(f.stribeck_velocity > 0))
      throw Error(joint + "stribeck_velocity must be > 0 when stribeck > 0");
  }
  RigidBodyModel out = *this;
  out.friction_ = std::move(friction);
  return out;
}

RigidBodyModel RigidBodyModel::with_scaled_masses(double factor) const {
  if (!(factor > 0) || !std::isfinite(factor))
    throw Error("with_scaled_masses: the factor must be finite and > 0 (got " + num(factor) + ")");
  RigidBodyModel out = *this;
  for (RigidBody& b : out.bodies_) {
    b.mass *= factor;
    b.inertia *= factor;
  }
  return out;
}

RigidBodyModel RigidBodyModel::with_gravity(const Eigen::Vector3d& gravity) const {
  check_gravity(gravity);
  RigidBodyModel out = *this;
  out.gravity_ = gravity;
  return out;
}

RigidBodyData::RigidBodyData(const RigidBodyModel& model)
    : frame(model.dof(), Eigen::Isometry3d::Identity()),
      rotation(model.dof(), Eigen::Matrix3d::Identity()),
      translation(model.dof(), Eigen::Vector3d::Zero()),
      v(model.dof(), Vec6::Zero()),
      a(model.dof(), Vec6::Zero()),
      f(model.dof(), Vec6::Zero()),
      s_dot(model.dof(), Vec6::Zero()),
      composite(model.dof(), Mat6::Zero()),
      D(Eigen::MatrixXd::Zero(model.dof(), model.dof())),
      C(Eigen::MatrixXd::Zero(model.dof(), model.dof())),
      tmp0(Eigen::VectorXd::Zero(model.dof())),
      tmp1(Eigen::VectorXd::Zero(model.dof())),
      tmp2(Eigen::VectorXd::Zero(model.dof())),
      llt(model.dof()) {}

// ---- algorithms ---------------------------------------------------------------------------------

void inverse_dynamics(const RigidBodyModel& model, RigidBodyData& data,
                      const Eigen::Ref<const Eigen::VectorXd>& q,
                      const Eigen::Ref<const Eigen::VectorXd>& qd,
                      const Eigen::Ref<const Eigen::VectorXd>& qdd,
                      Eigen::Ref<Eigen::VectorXd> tau) {
  const int n = model.dof();
  check_size("inverse_dynamics", "q", q.size(), n);
  check_size("inverse_dynamics", "qd", qd.size(), n);
  check_size("inverse_dynamics", "qdd", qdd.size(), n);
  check_size("inverse_dynamics", "tau", tau.size(), n);
  update_kinematics(model, data, q);
  rnea(model, data, qd.data(), qdd.data(), true, tau);
}

void mass_matrix(const RigidBodyModel& model, RigidBodyData& data,
                 const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Ref<Eigen::MatrixXd> D) {
  const int n = model.dof();
  check_size("mass_matrix", "q", q.size(), n);
  check_size("mass_matrix", "D (rows)", D.rows(), n);
  check_size("mass_matrix", "D (columns)", D.cols(), n);
  update_kinematics(model, data, q);
  crba(model, data, D);
}

void gravity_torque(const RigidBodyModel& model, RigidBodyData& data,
                    const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Ref<Eigen::VectorXd> G) {
  const int n = model.dof();
  check_size("gravity_torque", "q", q.size(), n);
  check_size("gravity_torque", "G", G.size(), n);
  update_kinematics(model, data, q);
  rnea(model, data, nullptr, nullptr, true, G);
}

// C_ij = S_i . (Ic_l S_j' + Bc_l S_j), l = max(i, j), Ic / Bc the composites of I_k / B_k over
// the bodies k >= l (Echeandia & Wensing 2021, Algorithm 1 specialised to a serial chain):
//   column i above the diagonal:  C_ji = S_j . f1,  f1 = Ic_i S_i' + Bc_i S_i
//   row i left of the diagonal:   C_ij = S_j' . f2 + S_j . f3,  f2 = Ic_i S_i,  f3 = Bc_i^T S_i
// with f1..f3 carried down the chain as forces.
void coriolis_matrix(const RigidBodyModel& model, RigidBodyData& data,
                     const Eigen::Ref<const Eigen::VectorXd>& q,
                     const Eigen::Ref<const Eigen::VectorXd>& qd, Eigen::Ref<Eigen::MatrixXd> C) {
  const std::vector<ChainSegment>& segs = model.chain().segments();
  const std::vector<RigidBody>& bodies = model.bodies();
  const int n = model.dof();
  check_size("coriolis_matrix", "q", q.size(), n);
  check_size("coriolis_matrix", "qd", qd.size(), n);
  check_size("coriolis_matrix", "C (rows)", C.rows(), n);
  check_size("coriolis_matrix", "C (columns)", C.cols(), n);
  update_kinematics(model, data, q);
  update_velocities(model, data, qd, true);
  BodyInertia Ic{0, Vec3::Zero(), Mat3::Zero()};
  for (int i = n - 1; i >= 0; --i) {
    Mat6& Bc = data.composite[i];
    if (i == n - 1) {
      Bc.setZero();
    } else {
      const Mat6& Bn = data.composite[i + 1];
      const Mat3& R = data.rotation[i + 1];
      const Vec3& p = data.translation[i + 1];
      move_to_parent(R, p, Ic);
      // Bc <- X^T Bc X = Xs^T (diag(R) Bc diag(R)^T) Xs, Xs = [1 0; -[p] 1].
      Mat3 B11, B12, B21, B22, T;
      T.noalias() = R * Bn.topLeftCorner<3, 3>();
      B11.noalias() = T * R.transpose();
      T.noalias() = R * Bn.topRightCorner<3, 3>();
      B12.noalias() = T * R.transpose();
      T.noalias() = R * Bn.bottomLeftCorner<3, 3>();
      B21.noalias() = T * R.transpose();
      T.noalias() = R * Bn.bottomRightCorner<3, 3>();
      B22.noalias() = T * R.transpose();
      const Mat3 P = skew(p);
      Mat3 B21s = B21;
      B21s.noalias() -= B22 * P;
      Bc.topLeftCorner<3, 3>() = B11;
      Bc.topLeftCorner<3, 3>().noalias() -= B12 * P;
      Bc.topLeftCorner<3, 3>().noalias() += P * B21s;
      Bc.topRightCorner<3, 3>() = B12;
      Bc.topRightCorner<3, 3>().noalias() += P * B22;
      Bc.bottomLeftCorner<3, 3>() = B21s;
      Bc.bottomRightCorner<3, 3>() = B22;
    }
    const BodyInertia I = body_inertia(bodies[i]);
    Ic.m += I.m;
    Ic.h += I.h;
    Ic.Io += I.Io;
    // B_i = 1/2 (A + A^T + (I v) xbar*) with A = (v x*) I:
    //   A = [[w] Io - [vl][h], [w][h] + m [vl]; -[w][h], m [w]],
    //   (f xbar*) = -[[n] [f]; [f] 0] for f = [n; f].
    const Vec6& v = data.v[i];
    const Mat3 W = skew(v.head<3>()), V = skew(v.tail<3>()), H = skew(I.h);
    Mat3 A11, A12, A21;
    A11.noalias() = W * I.Io;
    A11.noalias() -= V * H;
    A12.noalias() = W * H;
    A21 = -A12;
    A12 += I.m * V;
    const Vec6 hv = inertia_times(I, v);
    const Mat3 Hn = skew(hv.head<3>()), Hf = skew(hv.tail<3>());
    Bc.topLeftCorner<3, 3>() += 0.5 * (A11 + A11.transpose() - Hn);
    Bc.topRightCorner<3, 3>() += 0.5 * (A12 + A21.transpose() - Hf);
    Bc.bottomLeftCorner<3, 3>() += 0.5 * (A21 + A12.transpose() - Hf);
    // (A22 = m [w] is skew: no contribution.)

    const int si = s_index(segs[i]);
    Vec6 f1 = inertia_times(Ic, data.s_dot[i]);
    f1 += Bc.col(si);
    Vec6 f2 = composite_times_s(Ic, segs[i].prismatic);
    Vec6 f3 = Bc.row(si).transpose();
    C(i, i) = f1[si];
    for (int j = i - 1; j >= 0; --j) {
      const Mat3& R = data.rotation[j + 1];
      const Vec3& p = data.translation[j + 1];
      f1 = force_to_parent(R, p, f1);
      f2 = force_to_parent(R, p, f2);
      f3 = force_to_parent(R, p, f3);
      const int sj = s_index(segs[j]);
      C(j, i) = f1[sj];
      C(i, j) = data.s_dot[j].dot(f2) + f3[sj];
    }
  }
}

void friction_torque(const RigidBodyModel& model, const Eigen::Ref<const Eigen::VectorXd>& qd,
                     Eigen::Ref<Eigen::VectorXd> tau_f) {
  const int n = model.dof();
  check_size("friction_torque", "qd", qd.size(), n);
  check_size("friction_torque", "tau_f", tau_f.size(), n);
  const std::vector<JointFriction>& friction = model.friction();
  for (int i = 0; i < n; ++i) tau_f[i] = friction_of(friction[i], qd[i]);
}

void forward_dynamics(const RigidBodyModel& model, RigidBodyData& data,
                      const Eigen::Ref<const Eigen::VectorXd>& q,
                      const Eigen::Ref<const Eigen::VectorXd>& qd,
                      const Eigen::Ref<const Eigen::VectorXd>& tau,
                      const Eigen::Ref<const Eigen::VectorXd>& tau_ext,
                      Eigen::Ref<Eigen::VectorXd> qdd) {
  const int n = model.dof();
  check_size("forward_dynamics", "q", q.size(), n);
  check_size("forward_dynamics", "qd", qd.size(), n);
  check_size("forward_dynamics", "tau", tau.size(), n);
  if (tau_ext.size() != 0) check_size("forward_dynamics", "tau_ext", tau_ext.size(), n);
  check_size("forward_dynamics", "qdd", qdd.size(), n);
  update_kinematics(model, data, q);
  rnea(model, data, qd.data(), nullptr, true, data.tmp0);  // C q' + G
  friction_torque(model, qd, data.tmp1);
  data.tmp2 = tau - data.tmp0 - data.tmp1;
  if (tau_ext.size() != 0) data.tmp2 += tau_ext;
  crba(model, data, data.D);
  data.llt.compute(data.D);
  if (data.llt.info() != Eigen::Success) {
    qdd.setConstant(std::numeric_limits<double>::quiet_NaN());
    return;
  }
  data.llt.solveInPlace(data.tmp2);
  qdd = data.tmp2;
}

double mechanical_energy(const RigidBodyModel& model, RigidBodyData& data,
                         const Eigen::Ref<const Eigen::VectorXd>& q,
                         const Eigen::Ref<const Eigen::VectorXd>& qd) {
  const int n = model.dof();
  check_size("mechanical_energy", "q", q.size(), n);
  check_size("mechanical_energy", "qd", qd.size(), n);
  update_kinematics(model, data, q);
  update_velocities(model, data, qd, false);
  double kinetic = 0, potential = 0;
  for (int i = 0; i < n; ++i) {
    const RigidBody& b = model.bodies()[i];
    kinetic += 0.5 * data.v[i].dot(inertia_times(body_inertia(b), data.v[i]));
    potential -= b.mass * model.gravity().dot(data.frame[i] * b.com);
  }
  return kinetic + potential;
}

// P_i = S_i . hc_i and (C^T q')_i = S_i' . hc_i with hc_i = sum_{k >= i} I_k v_k (the momentum of
// bodies i..n), G_i = S_i . (sum_{k >= i} I_k a_g,k) with the gravity acceleration a_g.
void momentum_terms(const RigidBodyModel& model, RigidBodyData& data,
                    const Eigen::Ref<const Eigen::VectorXd>& q,
                    const Eigen::Ref<const Eigen::VectorXd>& qd, Eigen::Ref<Eigen::VectorXd> P,
                    Eigen::Ref<Eigen::VectorXd> ct_qd, Eigen::Ref<Eigen::VectorXd> G) {
  const std::vector<ChainSegment>& segs = model.chain().segments();
  const std::vector<RigidBody>& bodies = model.bodies();
  const int n = model.dof();
  check_size("momentum_terms", "q", q.size(), n);
  check_size("momentum_terms", "qd", qd.size(), n);
  check_size("momentum_terms", "P", P.size(), n);
  check_size("momentum_terms", "ct_qd", ct_qd.size(), n);
  check_size("momentum_terms", "G", G.size(), n);
  update_kinematics(model, data, q);
  update_velocities(model, data, qd, true);
  for (int i = 0; i < n; ++i) {
    const BodyInertia I = body_inertia(bodies[i]);
    Vec6 ag;
    ag.head<3>().setZero();
    ag.tail<3>().noalias() = -(data.frame[i].linear().transpose() * model.gravity());
    data.a[i] = inertia_times(I, data.v[i]);  // body momentum
    data.f[i] = inertia_times(I, ag);         // body weight (reversed)
  }
  for (int i = n - 1; i >= 0; --i) {
    const int s = s_index(segs[i]);
    P[i] = data.a[i][s];
    ct_qd[i] = data.s_dot[i].dot(data.a[i]);
    G[i] = data.f[i][s];
    if (i > 0) {
      data.a[i - 1] += force_to_parent(data.rotation[i], data.translation[i], data.a[i]);
      data.f[i - 1] += force_to_parent(data.rotation[i], data.translation[i], data.f[i]);
    }
  }
}

}  // namespace trajcal
