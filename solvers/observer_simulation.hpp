#pragma once
// Closed-loop simulation of a serial arm with generalized-momentum collision observers
// (DESIGN.md "Generalized-momentum collision observer"; observers in momentum_observer.hpp).
//
// Plant:  D(q) q'' + C(q, q') q' + G(q) + tau_f(q') = tau + tau_ext      (forward_dynamics)
// integrated by SUNDIALS CVODE (BDF, dense direct linear solver, relative / absolute tolerances
// of the parameters) TOGETHER with the continuous-time state of every observer
// (MomentumObserver::derivative), so the continuous observers see the true q(t), q'(t) and the
// applied torque. The state vector is [q; q'; x_observer_1; ...; x_observer_m].
//
// 1 kHz loop (sample period T): CVODE is stopped exactly at every sample t_k = k T (stop time,
// CV_NORMAL). At each sample:
//   1. measure: q_m = encoder quantisation of q (counts_per_rev per joint revolution); q'_m the
//      true q' (VelocityMeasurement::Exact) or the backward difference (q_m,k - q_m,k-1) / T,
//      optionally through a first-order low-pass (a = 1 - exp(-2 pi f_c T));
//   2. the controller (from q_m, q'_m; zero-order hold until the next sample);
//   3. the discrete observers: MomentumObserver::update(q_m, q'_m, tau_m, T) (the online form;
//      reset(q_m, q'_m, tau_m) at k = 0) with the measured torque
//        tau_m,k = (tau_k-1 + tau_k) / 2 + Gaussian noise (seeded),
//      the mean of the two sides of the ZOH step at t_k: the observer's trapezoid over
//      [t_k-1, t_k] then integrates the staircase torque to a quarter of its second difference.
//      (The left side alone, the torque applied over the last sample, lags half a sample: with
//      a PD loop reacting to a 5 N m step it put 1.8 % of the step into r, against 0.45 %.)
//   4. the continuous residuals: MomentumObserver::residual of the integrated state.
// The controller and every observer use the `nominal` model (the plant with a mass error and
// a mismatched friction model, if the caller built it so).
//
// Discontinuities: the zero-order-hold torque jumps at every sample, so q'' does; torque events
// (steps / pulses), obstacles appearing / disappearing, contact onset / release. CVODE is stopped
// exactly at each (stop time for samples and timed events, root finding on the signed
// penetration for contacts reached during the motion) and re-initialised there (CVodeReInit),
// so no step straddles a jump and no BDF history reaches across one. (Without the restart at
// the samples, BDF's high-order history across the jump of q'' fails the error test again and
// again: with the 1 kHz PD loop of the bundled scenarios CVODE gave up with h ~ 1e-9 s within
// the first second.) A restart costs the first steps at order 1 and a Newton matrix; the
// Jacobian behind it is reused from an earlier sample (up to jacobian_reuse_samples old) unless
// the Newton iteration failed to converge since it was handed out or an event changed the
// dynamics, and the first step is the previous sample's, doubled while restarts pass the error
// test, quartered after a failure (CVODE's own estimate costs ~3 right-hand sides each time).
//
// Newton matrix: our own Jacobian, by columns: the plant block (d q''/d q, d q''/d q') by
// forward differences of the plant alone, each observer's own block by two grouped differences
// (the observer state of joint i drives only the derivative of joint i), and no coupling from
// the plant into the observers (the system is block lower triangular: a modified Newton
// iteration with this matrix converges anyway, and it costs 2 dof forward-dynamics calls plus 2
// evaluations per observer instead of one full right-hand side per state).
//
// Contacts (joint-space wall or Cartesian plane, spring-damper): penetration delta >= 0,
//   normal force / torque  f = max(0, k delta + d delta'),
//   joint wall:      tau_ext_j = -side f      (side = +1: the wall blocks q_j > position)
//   Cartesian plane: tau_ext = J_p(q)^T (f n) (n the plane normal into free space, J_p the
//                    position Jacobian of the contact point tip_offset in the tip frame).
//
// PlantIntegrator::Rk4 (for long no-collision runs): classic RK4 with rk4_substeps per sample on
// the plant only (a continuous controller evaluated at every stage); no continuous observers, no
// events.
//
// SI units throughout: s, rad, rad/s, N m, N, m.
#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include "problems/dynamics.hpp"
#include "solvers/momentum_observer.hpp"

namespace trajcal {

// ---- reference trajectory -------------------------------------------------------------------

enum class ReferenceKind { Hold, Quintic, Sinusoid, Samples };

// q_i(t) += amplitude_i sin(2 pi frequency_i t + phase_i)  [rad, Hz, rad]
struct SinusoidTerm {
  Eigen::VectorXd amplitude, frequency, phase;
};

struct JointReference {
  ReferenceKind kind = ReferenceKind::Hold;
  Eigen::VectorXd start;  // hold: the position; quintic: q(start_time); sinusoid: the centre
  Eigen::VectorXd goal;   // quintic: q(start_time + duration), at rest
  double start_time = 0.0, duration = 1.0;  // quintic [s]
  std::vector<SinusoidTerm> terms;          // sinusoid
  // Samples (for example `trajcal traj` output): times (increasing) and positions (dof x N);
  // velocities / accelerations (dof x N) optional, else from the piecewise-linear positions.
  // Linear interpolation, held at the ends.
  std::vector<double> times;
  Eigen::MatrixXd positions, velocities, accelerations;
  // Beyond end_time() run the motion backwards, then forwards again (for long no-collision
  // runs of a rest-to-rest motion; a quintic stays C2 through the turns).
  bool ping_pong = false;

  int dof() const;
  // Quintic: start_time + duration; samples: the last time; hold / sinusoid: 0.
  double end_time() const;
  // Throws trajcal::Error when the vectors do not have dof entries or values are not finite.
  void validate(int dof) const;
  void evaluate(double t, Eigen::Ref<Eigen::VectorXd> q, Eigen::Ref<Eigen::VectorXd> qd,
                Eigen::Ref<Eigen::VectorXd> qdd) const;
};

// ---- controller, sensors, events ------------------------------------------------------------

enum class ControllerKind {
  None,            // tau = 0 (free motion)
  PdGravity,       // Kp e + Kd e' + G_hat(q_m) [+ tau_f_hat(q'_ref)]
  ComputedTorque,  // D_hat(q_m)(q''_ref + Kp e + Kd e') + C_hat q'_m + G_hat [+ tau_f_hat(q'_ref)]
  // e = q_ref - q_m, e' = q'_ref - q'_m; the friction feed-forward at the reference velocity
  // (at the measured one it would chatter with the velocity noise around q' = 0).
};
const char* controller_kind_name(ControllerKind kind);  // "none", "pd-gravity", "computed-torque"
ControllerKind parse_controller_kind(const std::string& name);  // throws trajcal::Error

// Sampled: the controller runs at the 1 kHz samples on the measured signals and its torque is
// held (ZOH) until the next sample, as on the robot; CVODE restarts at every sample.
// Continuous: the controller is part of the right-hand side, evaluated on the true state at
// every CVODE stage (an ideal analog loop); CVODE then runs across the samples (their states
// by interpolation), restarting only at events. The observers see the 1 kHz measured signals
// either way. Continuous is for long runs where the sampled loop's restarts cost too much.
enum class ControllerTiming { Sampled, Continuous };
const char* controller_timing_name(ControllerTiming timing);        // "sampled", "continuous"
ControllerTiming parse_controller_timing(const std::string& name);  // throws trajcal::Error

struct ControllerParameters {
  ControllerKind kind = ControllerKind::PdGravity;
  ControllerTiming timing = ControllerTiming::Sampled;
  // 1 or dof entries. pd-gravity: Kp [N m/rad], Kd [N m s/rad]; computed torque: Kp [1/s^2],
  // Kd [1/s].
  Eigen::VectorXd kp, kd;
  Eigen::VectorXd torque_limit;      // [N m], 1 or dof entries, empty = none
  bool friction_feedforward = true;  // add the nominal model's friction at q'_ref
};

enum class VelocityMeasurement { Exact, Difference };

struct SensorParameters {
  double counts_per_rev = 0.0;  // encoder counts per JOINT revolution; 0 = exact q
  VelocityMeasurement velocity = VelocityMeasurement::Difference;
  double velocity_filter_hz = 0.0;  // low-pass cut-off of the difference [Hz]; 0 = none
  Eigen::VectorXd torque_noise;     // standard deviation [N m], 1 or dof entries; empty = none
  std::uint64_t seed = 1;
};

// External torque on one joint: `torque` [N m] over [start, start + duration) (infinite
// duration: a step that stays).
struct TorqueEvent {
  int joint = 0;  // chain index, 0-based
  double start = 0.0;
  double duration = std::numeric_limits<double>::infinity();
  double torque = 0.0;
};

enum class ContactKind { Joint, Cartesian };

// A stiff obstacle present during [start, end): contact begins when it is reached (or at
// `start` if the arm is already inside).
struct ContactEvent {
  ContactKind kind = ContactKind::Cartesian;
  double start = 0.0, end = std::numeric_limits<double>::infinity();
  double stiffness = 1e4;  // k: N/m (Cartesian) or N m/rad (joint)
  double damping = 0.0;    // d: N s/m or N m s/rad
  // joint wall
  int joint = 0;
  double position = 0.0;  // [rad]
  double side = 1.0;      // +1 blocks q_j > position, -1 blocks q_j < position
  // Cartesian plane (chain base frame)
  Eigen::Vector3d point = Eigen::Vector3d::Zero();
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();     // unit, pointing into free space
  Eigen::Vector3d tip_offset = Eigen::Vector3d::Zero();  // contact point in the tip frame [m]
};

enum class PlantIntegrator { Cvode, Rk4 };

struct ObserverSimulationParameters {
  double duration = 1.0;        // [s]
  double sample_period = 1e-3;  // T [s]
  PlantIntegrator integrator = PlantIntegrator::Cvode;
  double rel_tol = 1e-8, abs_tol = 1e-10;  // CVODE
  long max_steps_per_sample = 20000;       // CVODE
  int jacobian_reuse_samples = 20;         // CVODE: reuse a Jacobian this many samples old
  int rk4_substeps = 1;                    // Rk4

  JointReference reference;
  Eigen::VectorXd initial_q, initial_qd;  // empty: the reference at t = 0
  ControllerParameters controller;
  SensorParameters sensors;
  std::vector<TorqueEvent> torque_events;
  std::vector<ContactEvent> contacts;

  std::vector<MomentumObserverParameters> observers;
  bool continuous_observers = true;  // integrate their continuous form too (CVODE only)
  bool record = true;                // keep the time series in the result
};

// What a per-sample callback sees (valid during the call only).
struct ObserverSampleView {
  long k = 0;
  double t = 0.0;
  const Eigen::VectorXd* q = nullptr;        // true
  const Eigen::VectorXd* qd = nullptr;       // true
  const Eigen::VectorXd* tau = nullptr;      // applied from t on (ZOH)
  const Eigen::VectorXd* tau_ext = nullptr;  // true external torque at t (after events at t)
  const std::vector<Eigen::VectorXd>* r_discrete = nullptr;    // per observer
  const std::vector<Eigen::VectorXd>* r_continuous = nullptr;  // per observer (or empty)
};
using ObserverSampleCallback = std::function<void(const ObserverSampleView&)>;

struct ObserverSimulationCounts {
  long samples = 0;  // including t = 0
  long steps = 0;
  long rhs_evaluations = 0;       // full right-hand sides (plant + continuous observers)
  long jacobian_evaluations = 0;  // Newton-matrix Jacobians computed (ours, see above)
  long jacobian_reuses = 0;       // ... and handed out again after a sample's restart
  long error_test_failures = 0, nonlinear_failures = 0;
  long reinitialisations = 0;  // every sample, events, contact roots
  long roots = 0;              // contact onsets / releases found by root finding
};

struct ObserverSimulationResult {
  bool ok = false;
  std::string message;                      // when !ok: what failed and at which time
  std::vector<std::string> observer_names;  // momentum_observer_kind_name of each
  // Time series (when record): samples k = 0..N, columns of dof x (N + 1) matrices.
  Eigen::VectorXd t;
  Eigen::MatrixXd q, qd, q_measured, qd_measured, tau, tau_measured, tau_ext;
  std::vector<Eigen::MatrixXd> r_discrete;    // per observer
  std::vector<Eigen::MatrixXd> r_continuous;  // per observer (empty without continuous)
  // The times CVODE stopped at for a discontinuity (events, contact roots), in order.
  std::vector<double> discontinuities;
  ObserverSimulationCounts counts;
  double simulated_time_s = 0.0;
  double wall_time_s = 0.0;
  double real_time_factor = 0.0;    // simulated / wall time
  double observer_update_ns = 0.0;  // mean cost of one discrete MomentumObserver::update
};

// Throws trajcal::Error for inconsistent parameters (sizes, ranges, joints, an Rk4 run with
// events). Integration failures come back as !ok with the message.
ObserverSimulationResult simulate_observers(const RigidBodyModel& plant,
                                            const RigidBodyModel& nominal,
                                            const ObserverSimulationParameters& parameters,
                                            const ObserverSampleCallback& on_sample = {});

// Quantise an angle to the encoder grid (counts per revolution; 0 = unchanged).
double quantize_angle(double q, double counts_per_rev);

}  // namespace trajcal
