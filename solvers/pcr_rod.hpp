#pragma once
// Quasi-static planar Kirchhoff rod model of the whole parallel continuum robot (PCR), solved
// by shooting. Each arm is an inextensible, unshearable elastic rod (Euler-Bernoulli bending,
// EI = E w t^3 / 12); the arms are coupled by the end-effector (EE) pin. Unlike the CC model
// (problems/pcr_model.hpp) the arms may deviate from circular arcs under an EE load.
//
// Physics (SI; conventions of pcr_model.hpp: kappa > 0 = counter-clockwise base -> tip,
// q [rad motor shaft], EE on the workspace side). Arm i, arc length s in [0, l], base O_i:
//   state (x, y, theta, m): position, tangent angle, bending moment of the beam section;
//   x' = cos theta, y' = sin theta, theta' = m / EI,
//   m' = F_x sin theta - F_y cos theta          (= -(x' F_y - y' F_x))
// where F_i is the force the EE pin applies to the tip of arm i. No distributed load acts on
// the arm (it lies flat on the table: in-plane gravity is zero), so the section force of the
// rod + tendon composite is F_i everywhere and m(s) = (p(l) - p(s)) x F_i + tau_i: the moment
// of the tip force about the section (a x b = a_x b_y - a_y b_x) plus the tendon moment
// tau_i = T_i l_t (T_i the tendon tension; tau > 0 bends the arm counter-clockwise, i.e. the
// tendon on the left side pulls).
//
// Tendon: rigid and fully constrained at offset l_t, so its displacement is
//   l_t (theta(l) - theta(0)) = r_m q_i / G.
// By virtual work the tension (the constraint's Lagrange multiplier) acts on the rod as the
// end moments +tau at the tip section and -tau at the base section. Both pins carry no moment,
// hence the boundary conditions m(0) = tau and m(l) = tau. Together they give
// (p(l) - O_i) x F_i = 0: every arm is a two-force member, its tip force along its chord.
//
// Shooting: per arm the unknowns (theta0_i, F_i, tau_i), plus the EE position; the ODE is
// integrated from the base with (x, y, theta, m)(0) = (O_i, theta0_i, tau_i). Residuals per
// arm: tendon constraint, tip moment m(l) - tau = 0, tip position p(l) - EE = 0 (2); EE force
// balance sum_i F_i = F_ext + F_friction (2). 4N + 2 unknowns, 4N + 2 residuals. With no load
// the exact solution is F_i = 0, tau_i = EI kappa_i: every arm is the CC arc and the EE is the
// CC forward kinematics. Friction against the table: F_friction = -mu N v / sqrt(|v|^2 + eps^2)
// with v the EE velocity given by the caller (a constant force for one solve).
//
// Numerics: everything is made dimensionless with l and EI (s/l, p/l, m l / EI, F l^2 / EI), so
// residuals are comparable; residual_norm is the max-norm of that dimensionless residual. The
// variational equations are integrated with the state (20 values per arm), so every pass gives
// the exact Jacobian of the shooting residual. KINSOL (Newton with line search, the dense
// Jacobian supplied) solves the system. The ODE is integrated either by CVODE (Adams,
// fixed-point iteration, all arms in one system; the reference) or by a fixed-step RK4 of our
// own (the real-time path; its Jacobian is the exact derivative of the discrete map).
// Warm start: the model keeps the last converged solution and predicts the next one with the
// tangent (implicit function theorem) of the motor-angle and load change.
//
// Limits: beyond loads of ~EI / l^2 (0.065 N for the bundled beams) the rods have several
// equilibria (buckled, snapped-through); the solver returns the one Newton reaches from the warm
// start or, by load continuation, from the CC guess, and does not check stability (a compliance
// that is not positive definite flags an unstable EE). For loads of tens of EI / l^2 the
// integration noise of CVODE can exceed residual_tol: tighten rel_tol (or use FixedStep).
//
// One PcrRodModel per thread. solve() allocates nothing once constructed (SUNDIALS memory,
// vectors and matrices are preallocated; the result's message stays empty on success).
#include <Eigen/Core>
#include <array>
#include <memory>
#include <string>
#include <vector>

#include "problems/pcr_model.hpp"

namespace trajcal {

struct PcrRodOptions {
  enum class Integrator {
    Cvode,      // SUNDIALS CVODE, Adams, tolerances rel_tol / abs_tol (reference, default)
    FixedStep,  // classical RK4 with fixed_steps equal steps per arm (real-time path)
  };
  Integrator integrator = Integrator::Cvode;
  double rel_tol = 1e-10;     // CVODE, on the dimensionless state
  double abs_tol = 1e-12;     // CVODE, on the dimensionless state
  long max_ode_steps = 2000;  // CVODE steps per pass (a smooth pass needs ~100)
  int fixed_steps = 100;      // RK4 steps per arm (error ~ 0.34 m / n^4 at max curvature, no load)
  double residual_tol = 1e-10;  // Newton stops at max-norm of the dimensionless residual <= this
  int max_newton_iterations = 30;
  double friction_eps = 1e-3;  // regularisation speed of the Coulomb friction [m/s]
};

struct PcrRodLoads {
  Eigen::Vector2d ee_force = Eigen::Vector2d::Zero();     // external force on the EE [N]
  double friction_force = 0.0;                            // mu N [N], >= 0; 0 = no friction
  Eigen::Vector2d ee_velocity = Eigen::Vector2d::Zero();  // EE velocity for friction [m/s]
  // Implicit friction (time stepping): when dt > 0 the friction's velocity is the backward
  // difference (EE - previous_ee) / dt of this solve's own EE, an unknown of the Newton system,
  // and ee_velocity is ignored. A quasi-static EE responds instantly to its friction force, so
  // a velocity taken from the previous step would flip the force back and forth (chatter);
  // the implicit form is stable at any step.
  double dt = 0.0;                                        // [s]
  Eigen::Vector2d previous_ee = Eigen::Vector2d::Zero();  // EE at the previous step [m]
};

enum class PcrRodStatus {
  Success,
  NotConverged,       // Newton did not reach residual_tol (also after restarts)
  InvalidInput,       // motor angles / loads / target rejected; see message
  IntegrationFailed,  // the ODE integrator failed at the initial guess
};
const char* to_string(PcrRodStatus status);

struct PcrRodArmState {
  double motor_angle = 0.0;     // q_i [rad]
  double base_angle = 0.0;      // tangent angle at the base, theta_i(0) [rad]
  double tip_angle = 0.0;       // tangent angle at the tip, theta_i(l) [rad]
  double tendon_moment = 0.0;   // tau_i [N m], signed (> 0 bends counter-clockwise)
  double tendon_tension = 0.0;  // tau_i / l_t [N], signed like tau_i
  // Force the EE pin applies to the arm's tip [N]. The arm pushes the EE with -tip_force; the
  // base (pin and tendon exit together) holds the arm with -tip_force. Along the chord.
  Eigen::Vector2d tip_force = Eigen::Vector2d::Zero();
};

// On failure the fields hold the last Newton iterate when there was one (diagnostics only).
struct PcrRodResult {
  PcrRodStatus status = PcrRodStatus::NotConverged;
  Eigen::Vector2d ee = Eigen::Vector2d::Zero();  // EE position [m], robot frame
  int num_arms = 0;
  std::array<PcrRodArmState, kMaxPcrArms> arms{};
  Eigen::Vector2d friction = Eigen::Vector2d::Zero();  // friction force applied to the EE [N]
  double residual_norm = 0.0;  // max-norm of the dimensionless residual (see header comment)
  int newton_iterations = 0;   // summed over restarts
  int integrations = 0;        // ODE passes (one pass integrates every arm)
  double time_us = 0.0;
  std::string message;  // empty on success

  bool success() const { return status == PcrRodStatus::Success; }
};

class PcrRodModel {
 public:
  // Throws trajcal::Error for bad options (non-positive tolerances, steps, friction_eps).
  explicit PcrRodModel(const PcrModel& model, PcrRodOptions options = {});
  ~PcrRodModel();
  PcrRodModel(const PcrRodModel&) = delete;
  PcrRodModel& operator=(const PcrRodModel&) = delete;
  PcrRodModel(PcrRodModel&&) noexcept;
  PcrRodModel& operator=(PcrRodModel&&) noexcept;

  const PcrModel& cc_model() const;
  const PcrRodOptions& options() const;
  int num_arms() const;

  // Equilibrium for the (effective) motor angles under the loads. Tries the tangent-predicted
  // warm start, the last solution, the CC guess (first when the prediction moves the EE more
  // than 0.1 l or a base angle more than 0.5 rad), then load continuation from the CC guess.
  // Motor angles must be finite and within +-PcrModel::max_motor_angle(); without a warm start
  // the CC forward kinematics must exist (else InvalidInput).
  PcrRodResult solve(const PcrArmVector& motor_angles, const PcrRodLoads& loads = {});

  // Motor angles that put the EE at `target` under the loads (exactly two arms; the same
  // system with q_i unknown and the EE fixed). On success *motor_angles holds them and the
  // model's last solution is this equilibrium. Bend sides follow the last solution (else the
  // CC default_bend_signs()).
  PcrRodResult solve_inverse(const Eigen::Vector2d& target, const PcrRodLoads& loads,
                             PcrArmVector* motor_angles);

  // Forget the last solution: the next solve starts from the CC guess.
  void reset();
  bool has_solution() const;

  // Shape of arm `arm` at the last solution: `samples` >= 2 points from base to tip, equally
  // spaced in arc length [m] (allocates: for output). Empty without a solution or bad args.
  std::vector<Eigen::Vector2d> arm_shape(int arm, int samples) const;

  // d EE / d q (2 x N) [m/rad] at the last solution, by the implicit function theorem on the
  // shooting Jacobian. False without a solution or when the Jacobian is singular.
  bool ee_jacobian(PcrEeJacobian* jacobian) const;
  // d EE / d F_ext (2 x 2) [m/N] at the last solution (the EE compliance).
  bool ee_compliance(Eigen::Matrix2d* compliance) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace trajcal
