#pragma once
// Generalized-momentum collision observers (DESIGN.md "Generalized-momentum collision observer",
// seed paper §3.3, Eqs. 16-20): the first-order observer of De Luca / Haddadin (baseline), the
// paper's second-order observer (Eq. 18, with the stable sign) and its improved observer
// (Eqs. 19-20: compensation term, friction compensation, variable damping). None uses measured
// or differentiated acceleration: only q, q', the motor torque tau and the observer's model.
//
// Sign convention (the one place it is defined; everything else follows):
//   tau_ext = the torque the ENVIRONMENT applies to the joints, i.e. the plant is
//     D(q) q'' + C(q, q') q' + G(q) + tau_f(q') = tau + tau_ext,
//   the convention of forward_dynamics (problems/dynamics.hpp). The paper / DESIGN.md write
//   D q'' + C q' + G + tau_e + tau_f = tau, so their tau_e = -tau_ext (a collision torque the
//   motors must overcome). Every observer's residual r estimates tau_ext: r -> tau_ext for a
//   constant external torque. (To compare with the paper's plots, negate r.)
//
// Momentum P = D(q) q'. With D' = C + C^T (Christoffel C, see dynamics.hpp):
//   P' = tau + tau_ext - tau_f + C^T q' - G = beta + tau_ext,
//   beta(q, q', tau) = tau - tau_f_hat(q') + C^T(q, q') q' - G(q)      (observer model; tau_f_hat
//   is the observer model's friction when friction_compensation, else 0).
// All three observers are special cases of one structure, per joint i (gains diagonal):
//   P_hat' = beta + r     (model prediction of P, corrected by r)
//   e      = P - P_hat    (momentum error; e' = tau_ext - r with an exact model)
//   z'     = K1 (e - K2 r)  (Eq. 18's integral, stable sign)
//   r      = z + K e      (Eq. 20: K u_f with u_f = e, see below)
// Transfer functions r/tau_ext (exact model, constant gains), per joint:
//   first-order   (K1 = 0, no z):   r = K [P - int(beta + r) dt - P(0)] = K e
//                                   r' = K (tau_ext - r)      =>  K / (s + K)
//                                   50 % of a step at t = ln 2 / K.
//   second-order  (K = 0):          r = K1 int(-K2 r + (P - P_hat)) dt
//                                   s r = K1 (-K2 r + (tau_ext - r)/s)
//                                   =>  K1 / (s^2 + K1 K2 s + K1)
//                                   natural frequency sqrt(K1), damping ratio K2 sqrt(K1) / 2.
//     The paper's (P_hat - P): written for r_p = -r (the paper's tau_e) with P_hat' =
//     beta - r_p, Eq. 18 is exactly this observer (r_p' = K1 (-K2 r_p + (P_hat - P))). Mixing
//     the signs — (P_hat - P) with P_hat' = beta + r, r estimating tau_ext — gives s e =
//     r - tau_ext and r/tau_ext = -K1 / (s^2 + K1 K2 s - K1): negative constant coefficient,
//     a real pole at (-K1 K2 + sqrt((K1 K2)^2 + 4 K1)) / 2 > 0, unstable for all K1, K2 > 0.
//     That is the "literal sign" DESIGN.md warns about; here e = P - P_hat throughout.
//   improved      (Eq. 20):         r = K1 int(-K2 r + e) dt + K u_f,
//     u_f = P - P(0) - int(beta + r) dt = e. Eq. 19 writes int(beta) dt - P, i.e. P_hat - P in
//     the paper's tau_e sign (so its sign is flipped here, where r estimates tau_ext, to make
//     K u_f ADD), and without the correction r inside the integral; we include it (as in the
//     first-order observer), so K u_f is exactly the first-order observer's residual: a fast
//     path with initial slope r'(0+) = K tau_ext (Eq. 18 starts with zero slope). Then
//     s r = -K1 K2 r + (K1 + K s)(tau_ext - r)/s, so
//                                   =>  (K s + K1) / (s^2 + (K + K1 K2) s + K1)
//     DC gain 1, stable for K, K2 >= 0, K1 > 0; K adds damping (K + K1 K2 instead of K1 K2)
//     and a zero at -K1/K. K = 0 gives Eq. 18, K1 -> 0 the first-order observer.
//     With w = sqrt(K1) and K = w (2 - K2 w) the denominator is (s + w)^2 (critical damping);
//     if moreover K2 = 1/w (so K = w) the zero cancels a pole: r/tau_ext = w / (s + w).
//     Taken literally (no r inside u_f's integral, u_f' = tau_ext), Eq. 20 would give
//     (K s + K1)/(s^2 + K1 K2 s + K1) — no extra damping, MORE overshoot than Eq. 18 — and
//     u_f and the K1 integral would grow without bound under a persistent contact or model
//     error (their sum stays bounded); not used.
//   Friction compensation (flag, every kind): tau_f_hat of the observer model in beta, so r ->
//     tau_ext - (tau_f_true - tau_f_hat); without it r -> tau_ext - tau_f_true.
//   Variable damping (improved, flag): per joint K2 depends on the current residual,
//     K2(r) = K2_min + (K2_max - K2_min) / (1 + (r / r_d)^2),   r_d = damping_threshold [N m]:
//     K2_max (heavy damping, low bandwidth) while |r| << r_d, i.e. in free motion where r is
//     sensor / model noise: noise rejection, fewer false alarms; K2 -> K2_min once |r| >> r_d
//     (a contact): fast convergence to the contact torque. K2 acts only through the slow z
//     path; the contact's onset goes through the K e path, whose slope is independent of K2,
//     so detection is not delayed by the heavy damping. (The reverse schedule, high damping at
//     large |r|, brakes overshoot but leaves a slow pole ~ 1/K2_max in the approach: rejected.)
//     With k2_min == k2_max it is the constant-K2 observer of the transfer function above.
//
// Two uses of the same observer:
//  * continuous time (simulation, e.g. integrated with the plant by CVODE): state x of
//    state_size() doubles: [P_hat (dof); z (dof, not for first-order)]; initial_state() sets
//    P_hat = P(0), z = 0 (r(0) = 0); derivative() is the right-hand side; residual() reads r.
//  * discrete time (online, 1 kHz): reset() then update() once per sample with the measured
//    q, q', tau; allocation-free. Discretisation: over each sample [t_{k-1}, t_k] the
//    observer's ODE is integrated EXACTLY (2x2 matrix exponential per joint, closed form) with
//    the input d = (P_k - P_{k-1} - int beta dt) / dt held constant, where int beta dt is the
//    trapezoid (beta_{k-1} + beta_k) dt / 2 (second-order accurate for smooth motion; P is
//    exact, so no acceleration is needed). In the error coordinates (e, z) the observer is
//    linear with input d (d = tau_ext for an exact model), so for piecewise-constant d the
//    samples are exactly those of the continuous observer. Consequence of the trapezoid: a
//    torque step between samples k-1 and k enters half in [t_{k-1}, t_k] (the response is the
//    average of the continuous step responses started at t_{k-1} and t_k, i.e. centred half a
//    sample early). Variable damping: K2 from r_{k-1}, held over the sample. The first update
//    after reset(q, qd) (no torque) uses beta_k alone for that sample.
//    Cost per sample: P and beta by one O(n) pass over the chain (forward kinematics with the
//    body velocities and spatial momenta, then a backward sum; no D or C matrix is formed:
//    P_i = S_i^T H_i, (C^T q')_i = dT/dq_i, G_i from the subtree's weight, see the .cpp), one
//    friction evaluation, O(dof) scalar work (plus 2x2 exponentials per joint when variable
//    damping changes K2, or dt changes). Tested equal (1e-12) to mass_matrix * q',
//    coriolis_matrix^T q' and gravity_torque of problems/dynamics.hpp.
//
// One MomentumObserver per thread (it owns scratch; the methods that evaluate dynamics are
// therefore non-const). SI: rad, rad/s, N m, N m s.
#include <Eigen/Core>
#include <string>
#include <vector>

#include "problems/dynamics.hpp"

namespace trajcal {

enum class MomentumObserverKind { FirstOrder, SecondOrder, Improved };

// "first-order", "second-order", "improved".
const char* momentum_observer_kind_name(MomentumObserverKind kind);
// Accepts the names above (and "eq18" / "eq20" as aliases of second-order / improved); throws
// trajcal::Error naming the valid kinds otherwise.
MomentumObserverKind parse_momentum_observer_kind(const std::string& name);
std::vector<std::string> momentum_observer_kind_names();

// Per-joint gains: each vector has 1 entry (used for every joint) or dof() entries.
struct MomentumObserverParameters {
  MomentumObserverKind kind = MomentumObserverKind::Improved;
  Eigen::VectorXd gain_k;  // K  [1/s]   first-order gain / improved compensation gain (>0 / >=0)
  Eigen::VectorXd k1;      // K1 [1/s^2] second-order and improved (> 0)
  Eigen::VectorXd k2;      // K2 [s]     constant damping (>= 0), when !variable_damping
  bool variable_damping = false;      // improved only (ignored otherwise): K2(r) law above
  Eigen::VectorXd k2_min;             // [s] K2 for |r| >> damping_threshold (0 <= k2_min <= k2_max)
  Eigen::VectorXd k2_max;             // [s] K2 for |r| << damping_threshold
  Eigen::VectorXd damping_threshold;  // r_d [N m] (> 0)
  bool friction_compensation = true;  // subtract the observer model's friction in beta
};

// Defaults (every joint alike): first-order K = 50/s; second-order K1 = 2500/s^2 (sqrt(K1) =
// 50 rad/s), K2 = 0.02 s (damping ratio 0.5, 16 % overshoot); improved: the same K1, K = 50/s,
// k2 = 0.02 s when constant (then r/tau_ext = 50/(s + 50): no overshoot), and variable damping
// ON between k2_min = 0.01 s (in contact: damping ratio (K + K1 k2_min) / (2 sqrt(K1)) = 0.75)
// and k2_max = 0.1 s (at rest: overdamped, lower noise bandwidth) with damping_threshold =
// 0.5 N m. Friction compensation on. Measured in the tests (5 N m step, 1 kHz): overshoot
// 9.2 % vs 16.3 % for Eq. 18; 10 % / 50 % / 90 % of the step after 2.5 / 13.7 / 29.8 ms vs
// 9.8 / 25.9 / 42.5 ms; 2 % settling 103 vs 161 ms; residual noise std 43 % lower (0.5 N m
// white torque noise). Constant k2 = 0.02: 0 % overshoot, 2.1 / 13.9 / 46.1 ms, settling 78 ms.
MomentumObserverParameters default_momentum_observer_parameters(MomentumObserverKind kind);

// Analytic step response of r/tau_ext to a unit step at t = 0 (constant gains, t < 0 -> 0), for
// the kind's transfer function above; used by the tests and handy for reports.
double momentum_observer_step_response(MomentumObserverKind kind, double gain_k, double k1,
                                       double k2, double t);

class MomentumObserver {
 public:
  // Copies the observer model (its friction is the observer's friction model). Throws
  // trajcal::Error for gain vectors of the wrong size or out-of-range values (naming them).
  MomentumObserver(const RigidBodyModel& observer_model, MomentumObserverParameters parameters);

  MomentumObserverKind kind() const { return parameters_.kind; }
  const char* name() const { return momentum_observer_kind_name(parameters_.kind); }
  int dof() const { return dof_; }
  // dof() for first-order, 2 dof() otherwise.
  int state_size() const { return has_z_ ? 2 * dof_ : dof_; }
  const MomentumObserverParameters& parameters() const { return parameters_; }
  const RigidBodyModel& model() const { return model_; }

  // ---- continuous time -----------------------------------------------------------------
  // x (state_size()) at the start: P_hat = D(q) q', z = 0.
  void initial_state(const Eigen::Ref<const Eigen::VectorXd>& q,
                     const Eigen::Ref<const Eigen::VectorXd>& qd, double* x);
  // xdot = f(x; q, q', tau). Allocation-free. P and beta by the O(n) recursion (below).
  void derivative(const Eigen::Ref<const Eigen::VectorXd>& q,
                  const Eigen::Ref<const Eigen::VectorXd>& qd,
                  const Eigen::Ref<const Eigen::VectorXd>& tau, const double* x, double* xdot);
  // Same f, with P and beta from the dynamics API instead (mass_matrix, coriolis_matrix,
  // gravity_torque, friction_torque with the caller's scratch, built from model()): the
  // reference the O(n) path is tested against; ~10x slower for 7 DOF.
  void derivative(const Eigen::Ref<const Eigen::VectorXd>& q,
                  const Eigen::Ref<const Eigen::VectorXd>& qd,
                  const Eigen::Ref<const Eigen::VectorXd>& tau, const double* x, double* xdot,
                  RigidBodyData& data);
  // The observer's inputs at (q, q', tau): P = D(q) q' and beta = tau - tau_f_hat + C^T q' - G
  // (tau_f_hat only with friction_compensation), by the O(n) recursion. Allocation-free.
  void momentum_terms(const Eigen::Ref<const Eigen::VectorXd>& q,
                      const Eigen::Ref<const Eigen::VectorXd>& qd,
                      const Eigen::Ref<const Eigen::VectorXd>& tau, Eigen::Ref<Eigen::VectorXd> P,
                      Eigen::Ref<Eigen::VectorXd> beta);
  // r = z + K (D(q) q' - P_hat) of state x (dof() entries). Allocation-free.
  void residual(const Eigen::Ref<const Eigen::VectorXd>& q,
                const Eigen::Ref<const Eigen::VectorXd>& qd, const double* x,
                Eigen::Ref<Eigen::VectorXd> r);
  // The damping K2 the observer uses at residual r (per joint; constant without variable
  // damping, 0 for first-order).
  void damping(const Eigen::Ref<const Eigen::VectorXd>& r, Eigen::Ref<Eigen::VectorXd> k2) const;

  // ---- discrete time (online) ----------------------------------------------------------
  // Start at (q, q') with r = 0, e = 0, z = 0. With tau, the first sample's beta integral is
  // the trapezoid too (use it when tau at the reset instant is known).
  void reset(const Eigen::Ref<const Eigen::VectorXd>& q,
             const Eigen::Ref<const Eigen::VectorXd>& qd);
  void reset(const Eigen::Ref<const Eigen::VectorXd>& q,
             const Eigen::Ref<const Eigen::VectorXd>& qd,
             const Eigen::Ref<const Eigen::VectorXd>& tau);
  // One sample, dt [s] (> 0) after the previous one (or the reset); returns r. Allocation-free.
  const Eigen::VectorXd& update(const Eigen::Ref<const Eigen::VectorXd>& q,
                                const Eigen::Ref<const Eigen::VectorXd>& qd,
                                const Eigen::Ref<const Eigen::VectorXd>& tau, double dt);
  const Eigen::VectorXd& residual() const { return r_; }
  // e = P - P_hat of the discrete observer.
  const Eigen::VectorXd& momentum_error() const { return e_; }

 private:
  // P_ and beta_ (if tau) by the O(n) recursion / by the dynamics API.
  void evaluate(const Eigen::Ref<const Eigen::VectorXd>& q,
                const Eigen::Ref<const Eigen::VectorXd>& qd,
                const Eigen::Ref<const Eigen::VectorXd>* tau);
  void evaluate_reference(RigidBodyData& data, const Eigen::Ref<const Eigen::VectorXd>& q,
                          const Eigen::Ref<const Eigen::VectorXd>& qd,
                          const Eigen::Ref<const Eigen::VectorXd>* tau);
  void rhs(const double* x, double* xdot) const;  // from P_, beta_
  double damping_of(int joint, double r) const;
  void discretise(int joint, double k2, double dt);  // phi_/gamma_ of the joint

  RigidBodyModel model_;
  MomentumObserverParameters parameters_;  // gains expanded to dof() entries
  int dof_ = 0;
  bool has_z_ = false;                                       // second-order, improved
  bool variable_ = false;                                    // improved with variable damping
  Eigen::MatrixXd D_, C_;                                    // scratch of evaluate_reference()
  Eigen::VectorXd P_, beta_, G_, tau_f_;                     // scratch of evaluate()
  std::vector<Eigen::Matrix<double, 6, 1>> S_, v_, h_, fg_;  // per body, base frame
  // discrete state
  Eigen::VectorXd e_, z_, r_, P_prev_, beta_prev_;
  bool have_beta_prev_ = false;
  // per-joint exact discretisation [phi00 phi01 phi10 phi11 gamma0 gamma1] and its (dt, k2)
  Eigen::Matrix<double, Eigen::Dynamic, 6> step_;
  Eigen::VectorXd step_dt_, step_k2_;
};

}  // namespace trajcal
