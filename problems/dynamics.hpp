#pragma once
// Rigid-body dynamics of a serial chain from the URDF inertials (DESIGN.md "Generalized-momentum
// collision observer"):  D(q) q'' + C(q, q') q' + G(q) + tau_f(q') = tau (+ external torques).
// Immutable RigidBodyModel (the chain, its bodies' inertias with fixed-joint children merged in,
// gravity, per-joint friction) + per-thread RigidBodyData (scratch); every function below is
// allocation-free once the data exists. SI: rad, rad/s, N m, kg, m.
//
//   inverse_dynamics  RNEA: tau = D q'' + C q' + G (no friction)
//   mass_matrix       CRBA: D(q), symmetric positive definite
//   coriolis_matrix   C(q, q') with D' - 2C skew-symmetric (Christoffel form), so that
//                     C q' equals the RNEA velocity terms and
//                     P' = tau - tau_f + tau_ext + C^T q' - G holds for the generalized
//                     momentum P = D q' (tau_ext as in forward_dynamics)
//   gravity_torque    G(q)
//   friction_torque   per joint: Coulomb + viscous + optional Stribeck, smoothed sign
//   forward_dynamics  q'' = D^-1 (tau - C q' - G - tau_f)
//   momentum_terms    P = D q', C^T q' and G in one O(dof) pass (what a momentum observer needs
//                     per sample; far cheaper than D and C themselves)
//
// Algorithms (Featherstone's spatial algebra, motion vectors [w; v], body = joint segment frame):
// RNEA, CRBA, and C = sum_k J_k^T (I_k J_k' + B_k J_k) with
// B_k = 1/2 (v_k x* I_k - I_k v_k x + (I_k v_k) xbar*) (Echeandia & Wensing 2021), whose entries
// are the Christoffel symbols of D: C_ij = sum_k 1/2 (dD_ij/dq_k + dD_ik/dq_j - dD_jk/dq_i) q'_k.
// Since B_k^T v_k = 0, C^T q' = sum_k J_k'^T I_k v_k, which momentum_terms evaluates in O(dof).
#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "problems/chain.hpp"
#include "problems/model.hpp"

namespace trajcal {

// tau_f(v) = (Fc + (Fs - Fc) exp(-(v/vs)^2)) tanh(v / v_eps) + Fv v. Fs = 0 means no Stribeck
// term (then the Coulomb level is Fc); v_eps = 0 means the hard sign (0 at v = 0). Every
// coefficient >= 0.
struct JointFriction {
  double coulomb = 0.0;              // Fc [N m]
  double viscous = 0.0;              // Fv [N m s/rad]
  double stribeck = 0.0;             // Fs [N m], static (breakaway) level; 0 = none
  double stribeck_velocity = 0.1;    // vs [rad/s]
  double smoothing_velocity = 1e-3;  // v_eps [rad/s] of the smoothed sign
};

// One moving body of the flattened chain, in the frame of its joint (z = joint axis, as in
// ChainSegment): mass, centre of mass, rotational inertia about the COM.
struct RigidBody {
  double mass = 0.0;
  Eigen::Vector3d com = Eigen::Vector3d::Zero();
  Eigen::Matrix3d inertia = Eigen::Matrix3d::Zero();
};

class RigidBodyModel {
 public:
  RigidBodyModel() = default;
  // The chain base_frame -> tip_frame of the model; each moving joint's body is its child link
  // plus every link attached to it through fixed joints (up to the next moving joint, and the
  // links hanging off the chain on fixed joints; links after moving side branches, e.g. the
  // other arm, are not part of it). Gravity in the base frame. Throws trajcal::Error for unknown
  // frames, a chain without moving joints or without any mass, a negative or non-finite mass,
  // or an inertia that is not symmetric positive semi-definite or violates the triangle
  // inequality (naming the link). Point masses (zero inertia) are accepted.
  RigidBodyModel(const Model& model, const std::string& base_frame, const std::string& tip_frame,
                 const Eigen::Vector3d& gravity = Eigen::Vector3d(0, 0, -9.81));
  // Directly from bodies (for analytic test arms): a chain built from a Model as above, then
  // bodies replaced (bodies.size() == chain.dof()). Bodies are checked like link inertials.
  RigidBodyModel(const Chain& chain, std::vector<RigidBody> bodies,
                 const Eigen::Vector3d& gravity = Eigen::Vector3d(0, 0, -9.81));

  int dof() const { return chain_.dof(); }
  const Chain& chain() const { return chain_; }
  const std::vector<RigidBody>& bodies() const { return bodies_; }
  const Eigen::Vector3d& gravity() const { return gravity_; }
  const std::vector<JointFriction>& friction() const { return friction_; }

  // Copies with changes (the model itself stays immutable): friction per joint (size dof()),
  // every mass and inertia scaled by `factor` (a +-10 % model error), another gravity.
  // Throw trajcal::Error for a wrong size, a negative / non-finite coefficient, Fs > 0 with
  // vs <= 0, factor <= 0, or a non-finite gravity.
  RigidBodyModel with_friction(std::vector<JointFriction> friction) const;
  RigidBodyModel with_scaled_masses(double factor) const;
  RigidBodyModel with_gravity(const Eigen::Vector3d& gravity) const;

 private:
  Chain chain_;
  std::vector<RigidBody> bodies_;
  std::vector<JointFriction> friction_;  // dof() entries, zero by default
  Eigen::Vector3d gravity_ = Eigen::Vector3d(0, 0, -9.81);
};

struct RigidBodyData {
  explicit RigidBodyData(const RigidBodyModel& model);
  // Scratch (sized once): spatial velocities / accelerations / forces per body (body
  // coordinates, [angular; linear]), composite terms, the mass matrix factorisation,
  // temporaries.
  std::vector<Eigen::Isometry3d> frame;      // base -> body frame at the last evaluated q
  std::vector<Eigen::Matrix3d> rotation;     // parent body -> body (R_origin Rz(q))
  std::vector<Eigen::Vector3d> translation;  // body origin in the parent body frame
  std::vector<Eigen::Matrix<double, 6, 1>> v, a, f;
  std::vector<Eigen::Matrix<double, 6, 1>> s_dot;      // d/dt of the joint's motion subspace
  std::vector<Eigen::Matrix<double, 6, 6>> composite;  // coriolis_matrix: sum_{k >= i} B_k
  Eigen::MatrixXd D, C;
  Eigen::VectorXd tmp0, tmp1, tmp2;
  Eigen::LLT<Eigen::MatrixXd> llt;
};

// All q, qd, qdd, tau vectors have dof() entries (chain order).
void inverse_dynamics(const RigidBodyModel& model, RigidBodyData& data,
                      const Eigen::Ref<const Eigen::VectorXd>& q,
                      const Eigen::Ref<const Eigen::VectorXd>& qd,
                      const Eigen::Ref<const Eigen::VectorXd>& qdd,
                      Eigen::Ref<Eigen::VectorXd> tau);
void mass_matrix(const RigidBodyModel& model, RigidBodyData& data,
                 const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Ref<Eigen::MatrixXd> D);
void coriolis_matrix(const RigidBodyModel& model, RigidBodyData& data,
                     const Eigen::Ref<const Eigen::VectorXd>& q,
                     const Eigen::Ref<const Eigen::VectorXd>& qd, Eigen::Ref<Eigen::MatrixXd> C);
void gravity_torque(const RigidBodyModel& model, RigidBodyData& data,
                    const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Ref<Eigen::VectorXd> G);
void friction_torque(const RigidBodyModel& model, const Eigen::Ref<const Eigen::VectorXd>& qd,
                     Eigen::Ref<Eigen::VectorXd> tau_f);
// q'' = D^-1 (tau - C q' - G - tau_f + tau_ext); tau_ext may be empty (size 0) for none.
// qdd may alias tau. Leaves D(q) in data.D and its factorisation in data.llt. If D is not
// positive definite (a chain part without mass or inertia about its joint axis), qdd is NaN.
void forward_dynamics(const RigidBodyModel& model, RigidBodyData& data,
                      const Eigen::Ref<const Eigen::VectorXd>& q,
                      const Eigen::Ref<const Eigen::VectorXd>& qd,
                      const Eigen::Ref<const Eigen::VectorXd>& tau,
                      const Eigen::Ref<const Eigen::VectorXd>& tau_ext,
                      Eigen::Ref<Eigen::VectorXd> qdd);
// Kinetic + potential energy (potential -m g . p_com summed over the bodies) [J].
// G(q) = dV/dq for the potential V(q) = mechanical_energy(q, 0).
double mechanical_energy(const RigidBodyModel& model, RigidBodyData& data,
                         const Eigen::Ref<const Eigen::VectorXd>& q,
                         const Eigen::Ref<const Eigen::VectorXd>& qd);
// P = D(q) q', ct_qd = C(q, q')^T q' (the Christoffel C of coriolis_matrix) and G(q), equal to
// the matrix functions' results up to rounding, in one O(dof) pass.
void momentum_terms(const RigidBodyModel& model, RigidBodyData& data,
                    const Eigen::Ref<const Eigen::VectorXd>& q,
                    const Eigen::Ref<const Eigen::VectorXd>& qd, Eigen::Ref<Eigen::VectorXd> P,
                    Eigen::Ref<Eigen::VectorXd> ct_qd, Eigen::Ref<Eigen::VectorXd> G);

}  // namespace trajcal
