// Generalized-momentum collision observers; conventions and derivations in the header.
#include "solvers/momentum_observer.hpp"

#include <cmath>
#include <sstream>
#include <utility>

#include "problems/error.hpp"
#include "problems/fast_math.hpp"

namespace trajcal {
namespace {

// Expands a per-joint gain vector (1 or dof entries) to dof entries, checking the range.
Eigen::VectorXd expand_gain(const Eigen::VectorXd& v, int dof, const char* name, const char* kind,
                            double min_value, bool strict) {
  if (v.size() != 1 && v.size() != dof) {
    std::ostringstream os;
    os << kind << " momentum observer: " << name << " has " << v.size()
       << " entries, expected 1 or " << dof << " (one per joint)";
    throw Error(os.str());
  }
  Eigen::VectorXd out = v.size() == 1 ? Eigen::VectorXd::Constant(dof, v[0]) : v;
  for (int i = 0; i < dof; ++i) {
    const double x = out[i];
    if (!std::isfinite(x) || (strict ? !(x > min_value) : !(x >= min_value))) {
      std::ostringstream os;
      os << kind << " momentum observer: " << name << "[" << i << "] = " << x << " must be "
         << (strict ? "> " : ">= ") << min_value;
      throw Error(os.str());
    }
  }
  return out;
}

// cosh(sqrt(x)) and sinh(sqrt(x)) / sqrt(x) for any real x (cos / sin of sqrt(-x) for x < 0),
// without cancellation near x = 0.
void cosh_sinhc(double x, double& c, double& sc) {
  if (std::abs(x) < 1e-6) {
    c = 1.0 + x / 2.0 + x * x / 24.0;
    sc = 1.0 + x / 6.0 + x * x / 120.0;
  } else if (x > 0.0) {
    const double w = std::sqrt(x);
    c = std::cosh(w);
    sc = std::sinh(w) / w;
  } else {
    const double w = std::sqrt(-x);
    c = std::cos(w);
    sc = std::sin(w) / w;
  }
}

}  // namespace

const char* momentum_observer_kind_name(MomentumObserverKind kind) {
  switch (kind) {
    case MomentumObserverKind::FirstOrder: return "first-order";
    case MomentumObserverKind::SecondOrder: return "second-order";
    case MomentumObserverKind::Improved: return "improved";
  }
  return "unknown";
}

std::vector<std::string> momentum_observer_kind_names() {
  return {"first-order", "second-order", "improved"};
}

MomentumObserverKind parse_momentum_observer_kind(const std::string& name) {
  if (name == "first-order") return MomentumObserverKind::FirstOrder;
  if (name == "second-order" || name == "eq18") return MomentumObserverKind::SecondOrder;
  if (name == "improved" || name == "eq20") return MomentumObserverKind::Improved;
  throw Error("unknown momentum observer kind '" + name +
              "' (expected first-order, second-order or improved)");
}

MomentumObserverParameters default_momentum_observer_parameters(MomentumObserverKind kind) {
  MomentumObserverParameters p;
  p.kind = kind;
  p.friction_compensation = true;
  switch (kind) {
    case MomentumObserverKind::FirstOrder: p.gain_k = Eigen::VectorXd::Constant(1, 50.0); break;
    case MomentumObserverKind::SecondOrder:
      p.k1 = Eigen::VectorXd::Constant(1, 2500.0);
      p.k2 = Eigen::VectorXd::Constant(1, 0.02);
      break;
    case MomentumObserverKind::Improved:
      p.gain_k = Eigen::VectorXd::Constant(1, 50.0);
      p.k1 = Eigen::VectorXd::Constant(1, 2500.0);
      p.k2 = Eigen::VectorXd::Constant(1, 0.02);
      p.variable_damping = true;
      p.k2_min = Eigen::VectorXd::Constant(1, 0.01);
      p.k2_max = Eigen::VectorXd::Constant(1, 0.1);
      p.damping_threshold = Eigen::VectorXd::Constant(1, 0.5);
      break;
  }
  return p;
}

double momentum_observer_step_response(MomentumObserverKind kind, double gain_k, double k1,
                                       double k2, double t) {
  if (t < 0.0) return 0.0;
  if (kind == MomentumObserverKind::FirstOrder) return -std::expm1(-gain_k * t);
  const double k = kind == MomentumObserverKind::Improved ? gain_k : 0.0;
  // H = (k s + k1) / (s^2 + a1 s + k1) = H2 + (k / k1) s H2 with H2 = k1 / (s^2 + a1 s + k1):
  // step response y2 + (k / k1) h2, h2 = y2' the impulse response of H2.
  const double sigma = 0.5 * (k + k1 * k2);
  const double disc = sigma * sigma - k1;
  double y2, h2;
  if (std::abs(disc) <= 1e-12 * sigma * sigma) {  // critically damped
    const double ex = std::exp(-sigma * t);
    y2 = 1.0 - ex * (1.0 + sigma * t);
    h2 = k1 * t * ex;
  } else if (disc < 0.0) {  // underdamped
    const double wd = std::sqrt(-disc);
    const double ex = std::exp(-sigma * t);
    y2 = 1.0 - ex * (std::cos(wd * t) + sigma / wd * std::sin(wd * t));
    h2 = k1 / wd * ex * std::sin(wd * t);
  } else {  // overdamped: poles -p1, -p2
    const double root = std::sqrt(disc);
    const double p1 = sigma - root, p2 = sigma + root;
    const double e1 = std::exp(-p1 * t), e2 = std::exp(-p2 * t);
    y2 = 1.0 - (p2 * e1 - p1 * e2) / (p2 - p1);
    h2 = k1 * (e1 - e2) / (p2 - p1);
  }
  return y2 + k / k1 * h2;
}

MomentumObserver::MomentumObserver(const RigidBodyModel& observer_model,
                                   MomentumObserverParameters parameters)
    : model_(observer_model), parameters_(std::move(parameters)), dof_(observer_model.dof()) {
  const char* kind = momentum_observer_kind_name(parameters_.kind);
  MomentumObserverParameters& p = parameters_;
  has_z_ = p.kind != MomentumObserverKind::FirstOrder;
  variable_ = p.kind == MomentumObserverKind::Improved && p.variable_damping;
  if (!variable_) p.variable_damping = false;
  switch (p.kind) {
    case MomentumObserverKind::FirstOrder:
      p.gain_k = expand_gain(p.gain_k, dof_, "gain_k", kind, 0.0, true);
      p.k1 = Eigen::VectorXd::Zero(dof_);
      p.k2 = Eigen::VectorXd::Zero(dof_);
      break;
    case MomentumObserverKind::SecondOrder:
      p.gain_k = Eigen::VectorXd::Zero(dof_);
      p.k1 = expand_gain(p.k1, dof_, "k1", kind, 0.0, true);
      p.k2 = expand_gain(p.k2, dof_, "k2", kind, 0.0, false);
      break;
    case MomentumObserverKind::Improved:
      p.gain_k = expand_gain(p.gain_k, dof_, "gain_k", kind, 0.0, false);
      p.k1 = expand_gain(p.k1, dof_, "k1", kind, 0.0, true);
      if (variable_) {
        p.k2_min = expand_gain(p.k2_min, dof_, "k2_min", kind, 0.0, false);
        p.k2_max = expand_gain(p.k2_max, dof_, "k2_max", kind, 0.0, false);
        p.damping_threshold =
            expand_gain(p.damping_threshold, dof_, "damping_threshold", kind, 0.0, true);
        for (int i = 0; i < dof_; ++i) {
          if (p.k2_min[i] > p.k2_max[i]) {
            std::ostringstream os;
            os << kind << " momentum observer: k2_min[" << i << "] = " << p.k2_min[i]
               << " exceeds k2_max[" << i << "] = " << p.k2_max[i];
            throw Error(os.str());
          }
        }
        // k2 (unused by the law) reports the damping at r = 0.
        p.k2 = p.k2_max;
      } else {
        p.k2 = expand_gain(p.k2, dof_, "k2", kind, 0.0, false);
      }
      break;
  }
  D_.setZero(dof_, dof_);
  C_.setZero(dof_, dof_);
  P_.setZero(dof_);
  beta_.setZero(dof_);
  G_.setZero(dof_);
  tau_f_.setZero(dof_);
  e_.setZero(dof_);
  z_.setZero(dof_);
  r_.setZero(dof_);
  P_prev_.setZero(dof_);
  beta_prev_.setZero(dof_);
  S_.assign(dof_, Eigen::Matrix<double, 6, 1>::Zero());
  v_ = h_ = fg_ = S_;
  step_.setZero(dof_, 6);
  step_dt_.setConstant(dof_, -1.0);  // nothing discretised yet
  step_k2_.setConstant(dof_, -1.0);
}

// O(n) momentum terms (no D or C matrix). Spatial vectors [angular; linear] in the chain's
// base frame, Pluecker coordinates at the base origin. Body j (the frame after moving joint j,
// z = joint axis): rotation R_j, origin o_j, joint axis a_j = R_j z; motion subspace
// S_j = [a_j; o_j x a_j] (revolute) or [0; a_j] (prismatic); velocity v_j = v_{j-1} + S_j qd_j;
// spatial momentum h_j = I_j v_j (linear m (v_O + w x c), angular I_c w + c x linear).
// With H_i = sum_{j >= i} h_j over the subtree (a chain: the bodies after i):
//   P_i        = S_i^T H_i                                        (= (D qd)_i)
//   (C^T qd)_i = dT/dq_i = -S_i^T (v_i x* H_i)
//     (T the kinetic energy: moving q_i turns every body j >= i by S_i, so dv_j/dq_i =
//     S_i x (v_j - v_i) and dI_j/dq_i = S_i x* I_j - I_j S_i x; the two contributions sum to
//     -h_j . (S_i x v_i), and -H_i . (S_i x v_i) = -S_i . (v_i x* H_i).)
//   G_i        = -S_i^T sum_{j >= i} [c_j x m_j g; m_j g]
// (C^T qd)_i = 1/2 qd^T (dD/dq_i) qd holds for every C with D' = C + C^T, so beta is the one
// of coriolis_matrix() whatever its factorisation.
namespace {

using Vec3 = Eigen::Vector3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;

// v x* f for v = [w; v_O], f = [n; F]: [w x n + v_O x F; w x F].
inline Vec6 cross_force(const Vec6& v, const Vec6& f) {
  Vec6 out;
  const Vec3 w = v.head<3>(), vo = v.tail<3>(), n = f.head<3>(), F = f.tail<3>();
  out.head<3>() = w.cross(n) + vo.cross(F);
  out.tail<3>() = w.cross(F);
  return out;
}

}  // namespace

void MomentumObserver::evaluate(const Eigen::Ref<const Eigen::VectorXd>& q,
                                const Eigen::Ref<const Eigen::VectorXd>& qd,
                                const Eigen::Ref<const Eigen::VectorXd>* tau) {
  const std::vector<ChainSegment>& segs = model_.chain().segments();
  const std::vector<RigidBody>& bodies = model_.bodies();
  const Vec3 g = model_.gravity();
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity(), Rj;
  Vec3 o = Vec3::Zero();
  Vec6 v = Vec6::Zero();
  for (int j = 0; j < dof_; ++j) {
    const ChainSegment& seg = segs[j];
    // Body frame j = frame j-1 * [R_origin | p_origin] * Rz(q) (or Tz(q)).
    if (seg.prismatic) {
      o += R * (seg.p_origin + q[j] * seg.R_origin.col(2));
      Rj.noalias() = R * seg.R_origin;
    } else {
      double sn, cs;
      fast_sincos(q[j], sn, cs);
      Eigen::Matrix3d Rl;
      Rl.col(0) = cs * seg.R_origin.col(0) + sn * seg.R_origin.col(1);
      Rl.col(1) = cs * seg.R_origin.col(1) - sn * seg.R_origin.col(0);
      Rl.col(2) = seg.R_origin.col(2);
      o += R * seg.p_origin;
      Rj.noalias() = R * Rl;
    }
    R = Rj;
    const Vec3 a = R.col(2);
    Vec6& S = S_[j];
    if (seg.prismatic) {
      S << 0, 0, 0, a;
    } else {
      S.head<3>() = a;
      S.tail<3>() = o.cross(a);
    }
    v += S * qd[j];
    v_[j] = v;
    const RigidBody& b = bodies[j];
    const Vec3 c = o + R * b.com;
    const Vec3 w = v.head<3>();
    const Vec3 lin = b.mass * (v.tail<3>() + w.cross(c));
    Vec6& h = h_[j];
    h.tail<3>() = lin;
    h.head<3>().noalias() = R * (b.inertia * (R.transpose() * w));
    h.head<3>() += c.cross(lin);
    fg_[j].tail<3>() = b.mass * g;
    fg_[j].head<3>() = c.cross(fg_[j].tail<3>());
  }
  Vec6 H = Vec6::Zero(), F = Vec6::Zero();
  const bool need_beta = tau != nullptr;
  for (int j = dof_ - 1; j >= 0; --j) {
    H += h_[j];
    P_[j] = S_[j].dot(H);
    if (!need_beta) continue;
    F += fg_[j];
    const double ctqd = -S_[j].dot(cross_force(v_[j], H));
    beta_[j] = (*tau)[j] + ctqd + S_[j].dot(F);  // tau + C^T qd - G
  }
  if (need_beta && parameters_.friction_compensation) {
    friction_torque(model_, qd, tau_f_);
    beta_ -= tau_f_;
  }
}

void MomentumObserver::evaluate_reference(RigidBodyData& data,
                                          const Eigen::Ref<const Eigen::VectorXd>& q,
                                          const Eigen::Ref<const Eigen::VectorXd>& qd,
                                          const Eigen::Ref<const Eigen::VectorXd>* tau) {
  mass_matrix(model_, data, q, D_);
  P_.noalias() = D_ * qd;
  if (tau == nullptr) return;
  coriolis_matrix(model_, data, q, qd, C_);
  gravity_torque(model_, data, q, G_);
  beta_ = *tau - G_;
  beta_.noalias() += C_.transpose() * qd;
  if (parameters_.friction_compensation) {
    friction_torque(model_, qd, tau_f_);
    beta_ -= tau_f_;
  }
}

void MomentumObserver::momentum_terms(const Eigen::Ref<const Eigen::VectorXd>& q,
                                      const Eigen::Ref<const Eigen::VectorXd>& qd,
                                      const Eigen::Ref<const Eigen::VectorXd>& tau,
                                      Eigen::Ref<Eigen::VectorXd> P,
                                      Eigen::Ref<Eigen::VectorXd> beta) {
  evaluate(q, qd, &tau);
  P = P_;
  beta = beta_;
}

double MomentumObserver::damping_of(int joint, double r) const {
  const MomentumObserverParameters& p = parameters_;
  if (!variable_) return p.k2[joint];
  const double x = r / p.damping_threshold[joint];
  return p.k2_min[joint] + (p.k2_max[joint] - p.k2_min[joint]) / (1.0 + x * x);
}

void MomentumObserver::damping(const Eigen::Ref<const Eigen::VectorXd>& r,
                               Eigen::Ref<Eigen::VectorXd> k2) const {
  for (int i = 0; i < dof_; ++i) k2[i] = damping_of(i, r[i]);
}

void MomentumObserver::initial_state(const Eigen::Ref<const Eigen::VectorXd>& q,
                                     const Eigen::Ref<const Eigen::VectorXd>& qd, double* x) {
  evaluate(q, qd, nullptr);
  for (int i = 0; i < dof_; ++i) x[i] = P_[i];
  if (has_z_)
    for (int i = 0; i < dof_; ++i) x[dof_ + i] = 0.0;
}

void MomentumObserver::derivative(const Eigen::Ref<const Eigen::VectorXd>& q,
                                  const Eigen::Ref<const Eigen::VectorXd>& qd,
                                  const Eigen::Ref<const Eigen::VectorXd>& tau, const double* x,
                                  double* xdot) {
  evaluate(q, qd, &tau);
  rhs(x, xdot);
}

void MomentumObserver::derivative(const Eigen::Ref<const Eigen::VectorXd>& q,
                                  const Eigen::Ref<const Eigen::VectorXd>& qd,
                                  const Eigen::Ref<const Eigen::VectorXd>& tau, const double* x,
                                  double* xdot, RigidBodyData& data) {
  evaluate_reference(data, q, qd, &tau);
  rhs(x, xdot);
}

void MomentumObserver::rhs(const double* x, double* xdot) const {
  const MomentumObserverParameters& p = parameters_;
  for (int i = 0; i < dof_; ++i) {
    const double e = P_[i] - x[i];
    const double z = has_z_ ? x[dof_ + i] : 0.0;
    const double r = z + p.gain_k[i] * e;
    xdot[i] = beta_[i] + r;
    if (has_z_) xdot[dof_ + i] = p.k1[i] * (e - damping_of(i, r) * r);
  }
}

void MomentumObserver::residual(const Eigen::Ref<const Eigen::VectorXd>& q,
                                const Eigen::Ref<const Eigen::VectorXd>& qd, const double* x,
                                Eigen::Ref<Eigen::VectorXd> r) {
  evaluate(q, qd, nullptr);
  for (int i = 0; i < dof_; ++i) {
    const double z = has_z_ ? x[dof_ + i] : 0.0;
    r[i] = z + parameters_.gain_k[i] * (P_[i] - x[i]);
  }
}

void MomentumObserver::reset(const Eigen::Ref<const Eigen::VectorXd>& q,
                             const Eigen::Ref<const Eigen::VectorXd>& qd) {
  evaluate(q, qd, nullptr);
  P_prev_ = P_;
  e_.setZero();
  z_.setZero();
  r_.setZero();
  have_beta_prev_ = false;
}

void MomentumObserver::reset(const Eigen::Ref<const Eigen::VectorXd>& q,
                             const Eigen::Ref<const Eigen::VectorXd>& qd,
                             const Eigen::Ref<const Eigen::VectorXd>& tau) {
  evaluate(q, qd, &tau);
  P_prev_ = P_;
  beta_prev_ = beta_;
  e_.setZero();
  z_.setZero();
  r_.setZero();
  have_beta_prev_ = true;
}

// Per joint, in the error coordinates (e, z) with r = z + K e and input d (= tau_ext for an
// exact model):  e' = d - z - K e,  z' = K1 (1 - K2 K) e - K1 K2 z,  i.e. x' = A x + B d with
// A = [-K, -1; K1 (1 - K2 K), -K1 K2], B = [1; 0], det A = K1, trace A = -(K + K1 K2).
// Exact zero-order-hold discretisation: Phi = exp(A dt) = e^{s dt} [(c - s dt sc) I + dt sc A]
// (s = trace / 2, c = cosh(w dt), sc = sinh(w dt)/(w dt), w^2 = s^2 - det; Cayley-Hamilton),
// Gamma = A^-1 (Phi - I) B. First-order: scalar e' = d - K e.
void MomentumObserver::discretise(int joint, double k2, double dt) {
  const double k = parameters_.gain_k[joint];
  auto set = [&](int j, double v) { step_(joint, j) = v; };
  if (!has_z_) {
    const double a = std::exp(-k * dt);
    set(0, a);
    set(1, 0.0);
    set(2, 0.0);
    set(3, 0.0);
    set(4, -std::expm1(-k * dt) / k);
    set(5, 0.0);
  } else {
    const double k1 = parameters_.k1[joint];
    const double a00 = -k, a01 = -1.0, a10 = k1 * (1.0 - k2 * k), a11 = -k1 * k2;
    const double s = 0.5 * (a00 + a11);
    const double det = k1;
    double c, sc;
    cosh_sinhc((s * s - det) * dt * dt, c, sc);
    const double ex = std::exp(s * dt);
    const double diag = ex * (c - s * dt * sc), off = ex * dt * sc;
    const double p00 = diag + off * a00, p01 = off * a01;
    const double p10 = off * a10, p11 = diag + off * a11;
    // A^-1 = [a11, -a01; -a10, a00] / det applied to (Phi - I) B = [p00 - 1; p10].
    const double m0 = p00 - 1.0, m1 = p10;
    set(0, p00);
    set(1, p01);
    set(2, p10);
    set(3, p11);
    set(4, (a11 * m0 - a01 * m1) / det);
    set(5, (-a10 * m0 + a00 * m1) / det);
  }
  step_dt_[joint] = dt;
  step_k2_[joint] = k2;
}

const Eigen::VectorXd& MomentumObserver::update(const Eigen::Ref<const Eigen::VectorXd>& q,
                                                const Eigen::Ref<const Eigen::VectorXd>& qd,
                                                const Eigen::Ref<const Eigen::VectorXd>& tau,
                                                double dt) {
  if (!(dt > 0.0)) throw Error("momentum observer update: dt must be > 0");
  evaluate(q, qd, &tau);
  const MomentumObserverParameters& p = parameters_;
  for (int i = 0; i < dof_; ++i) {
    const double beta_integral =
        have_beta_prev_ ? 0.5 * dt * (beta_prev_[i] + beta_[i]) : dt * beta_[i];
    const double d = (P_[i] - P_prev_[i] - beta_integral) / dt;
    const double k2 = has_z_ ? damping_of(i, r_[i]) : 0.0;
    if (step_dt_[i] != dt || step_k2_[i] != k2) discretise(i, k2, dt);
    const double e = e_[i], z = z_[i];
    e_[i] = step_(i, 0) * e + step_(i, 1) * z + step_(i, 4) * d;
    z_[i] = step_(i, 2) * e + step_(i, 3) * z + step_(i, 5) * d;
    r_[i] = z_[i] + p.gain_k[i] * e_[i];
  }
  P_prev_ = P_;
  beta_prev_ = beta_;
  have_beta_prev_ = true;
  return r_;
}

}  // namespace trajcal
