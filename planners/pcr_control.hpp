#pragma once
// Controllers of the planar parallel continuum robot (thesis §3.2-3.3, DESIGN.md "PCR
// constant-curvature model"): the two baseline robot controllers (differential CC, Eqs. 4-7;
// prismatic PID, Eqs. 8-9), the per-motor cascade inner loop (Table 2) and the robot commander
// state machine (Tables 3 and 5). Every update() runs at 1 kHz and allocates nothing.
//
// Units: SI inside (m, rad, rad/s, A, s). The thesis's gains act on the ODRI micro-driver's
// units (motor revolutions, 10^3 rev/min = krpm, A; DESIGN.md "CAN"). The parameter structs
// hold the thesis values in those units, as in the thesis, and the constructors convert them
// once with pcr_units::rev_to_rad and pcr_units::krpm_to_rad_per_s:
//   - prismatic PID: Kp = 4 krpm per m of distance error -> 4 * 104.72 (rad/s) / m;
//   - differential CC: Eq. 7's q_dot = Kp G l l_t / r_m (-B^-1 A)^-1 (O_goal - O_ee) is
//     dimensionally rad/s with Kp = 0.01 1/s, but with that gain the robot barely moves; the
//     thesis sent the value to the board as a velocity set point in krpm. We keep that
//     interpretation: q_dot_SI = krpm_to_rad_per_s * (Eq. 7), i.e. the effective task-space
//     gain is Kp * 104.72 = 1.047 1/s. The commanded EE velocity reported below is the
//     effective one, so A kappa_dot + B O_dot = 0 holds in SI;
//   - motor loop (Table 2): position / recovery gains in A per rev (A/rev, A/(rev s), A s/rev),
//     velocity gains in A per krpm (A/krpm, A/(krpm s), A s/krpm).
//
// Sign conventions (problems/pcr_model.hpp): kappa_i signed, its sign is the bend side s_i;
// q_i = kappa_i G l l_t / r_m. The chord (and the EE) depends on |kappa_i| only and decreases in
// |kappa_i|, so extending arm i (a longer chord, Eq. 8's e_i > 0) means driving |kappa_i|, and
// therefore s_i q_i, down: q_dot_i = -s_i (Kp e_i + Ki int e_i + Kd de_i/dt). s_i is the sign of
// the current kappa_i, or the bend-sign vector's entry while |kappa_i| < straight_curvature (at
// home every arm is straight and the bend side is a choice; default
// PcrModel::default_bend_signs(): the arms bulge outward).
#include <Eigen/Core>
#include <array>
#include <cstddef>
#include <functional>
#include <utility>

#include "problems/pcr_model.hpp"
#include "problems/pcr_motor.hpp"

namespace trajcal {

// --- Robot controllers ------------------------------------------------------------------------

struct DifferentialCcParameters {
  double kp = 0.01;  // Eq. 5 [1/s], krpm interpretation (see above): effective 1.047 1/s
  // Damped inverse of a_i = dh_i/dkappa_i: a / (a^2 + damping^2) [m] (dh/dkappa is in m).
  double damping = 0.005;
  // Below this |kappa_i| [1/m] the arm counts as straight: the bend side comes from bend_signs
  // and dh/dkappa is evaluated at s_i * straight_curvature (it is exactly 0 at kappa = 0).
  double straight_curvature = 0.02;
  double max_motor_speed = 200.0;  // |q_dot_i| bound [rad/s]; all arms scaled together
  PcrArmVector bend_signs;         // +-1 per arm; empty = PcrModel::default_bend_signs()
};

struct DifferentialCcResult {
  Eigen::Vector2d ee_velocity = Eigen::Vector2d::Zero();  // commanded O_dot (effective) [m/s]
  PcrArmVector kappa_dot;        // -A^-1 B O_dot (damped) before the speed limit [1/(m s)]
  PcrArmVector q_dot;            // motor speed command after the speed limit [rad/s]
  bool singular_damped = false;  // some arm straight or |dh/dkappa| <= damping
  bool speed_limited = false;    // q_dot was scaled down to max_motor_speed
};

// Differential CC controller (Eqs. 4-7): O_dot = Kp (O_goal - O_ee) as a vector,
// A = diag(dh_i/dkappa_i), B_i = (O_i - O_ee)^T / (l |O_ee - O_i|), kappa_dot = -A^-1 B O_dot,
// q_dot = G l l_t / r_m kappa_dot. A is diagonal, so this per-arm form is the least-squares
// (left-inverse) solution of A kappa_dot = -B O_dot for any number of arms (the thesis's
// (-B^-1 A)^-1 needs B square: two arms); the damping makes it the damped least-squares one.
class DifferentialCcController {
 public:
  // Throws trajcal::Error for bad parameters (negative gains, bend signs of the wrong size).
  explicit DifferentialCcController(const PcrModel& model, DifferentialCcParameters params = {});

  // ee: measured O_ee [m]; goal [m]; kappa: current curvature estimate [1/m] (from the motor
  // angles, PcrModel::curvature); dt [s] (unused: a pure P law, kept for a uniform interface).
  const DifferentialCcResult& update(const Eigen::Vector2d& ee, const Eigen::Vector2d& goal,
                                     const PcrArmVector& kappa, double dt);
  const DifferentialCcResult& result() const { return result_; }

  const DifferentialCcParameters& params() const { return params_; }
  double ee_gain_si() const { return ee_gain_; }  // effective O_dot gain [1/s]

 private:
  PcrModel model_;
  DifferentialCcParameters params_;
  double ee_gain_;
  DifferentialCcResult result_;
};

struct PrismaticPidParameters {
  double kp = 4.0;                   // Eq. 9 [krpm / m]
  double ki = 0.0;                   // [krpm / (m s)]
  double kd = 0.0;                   // [krpm s / m]
  double integral_limit = 0.05;      // anti-windup: |int e_i dt| <= limit [m s]
  double max_motor_speed = 200.0;    // |q_dot_i| bound [rad/s]; all arms scaled together
  double straight_curvature = 0.02;  // [1/m], as in DifferentialCcParameters
  PcrArmVector bend_signs;           // +-1 per arm; empty = PcrModel::default_bend_signs()
};

struct PrismaticPidResult {
  PcrArmVector error;       // e_i = |O_goal - O_i| - |O_ee - O_i| (Eq. 8) [m]
  PcrArmVector error_rate;  // de_i/dt, backward difference (0 on the first update) [m/s]
  PcrArmVector integral;    // int e_i dt [m s]
  PcrArmVector q_dot;       // motor speed command after the speed limit [rad/s]
  bool speed_limited = false;
};

// Prismatic-assumption PID (Eqs. 8-9), q_dot_i = -s_i (Kp e_i + Kd de_i/dt + Ki int e_i) with
// the gains in SI. The integral does not grow while the output is speed-limited.
class PrismaticPidController {
 public:
  explicit PrismaticPidController(const PcrModel& model, PrismaticPidParameters params = {});

  // Clears the integral and the derivative's memory.
  void reset();
  // kappa: current curvature estimate [1/m] (only its sign is used, for the bend side).
  const PrismaticPidResult& update(const Eigen::Vector2d& ee, const Eigen::Vector2d& goal,
                                   const PcrArmVector& kappa, double dt);
  const PrismaticPidResult& result() const { return result_; }

  const PrismaticPidParameters& params() const { return params_; }
  double kp_si() const { return kp_; }  // [(rad/s) / m]
  double ki_si() const { return ki_; }  // [(rad/s) / (m s)]
  double kd_si() const { return kd_; }  // [(rad/s) s / m]

 private:
  PcrModel model_;
  PrismaticPidParameters params_;
  double kp_, ki_, kd_;
  PcrArmVector previous_error_;
  bool has_previous_ = false;
  PrismaticPidResult result_;
};

// Bend side s_i of an arm: the sign of kappa, or `default_sign` while |kappa| < straight.
double pcr_bend_sign(double kappa, double default_sign, double straight_curvature);

// --- Motor controller (inner loop) ------------------------------------------------------------

enum class PcrMotorMode {
  Off,       // zero current (ERROR: motors disabled)
  Position,  // PID on the position error, Table 2 "Position"
  Recovery,  // the same with Table 2's soft "Position (Recovery)" gains
  Velocity,  // PID on the velocity error, Table 2 "Velocity"
};
const char* to_string(PcrMotorMode mode);

struct PcrMotorSetpoint {
  PcrMotorMode mode = PcrMotorMode::Position;
  double position = 0.0;  // [rad] (Position, Recovery)
  double velocity = 0.0;  // [rad/s]: the target (Velocity), the reference's own rate (Position)
};

struct PidGains {
  double kp = 0.0, ki = 0.0, kd = 0.0;
};

struct PcrMotorControllerParameters {
  PidGains position{20.0, 10.0, 0.2};  // [A/rev, A/(rev s), A s/rev]
  PidGains recovery{0.05, 0.03, 0.7};  // [A/rev, A/(rev s), A s/rev]
  PidGains velocity{3.0, 60.0, 0.0};   // [A/krpm, A/(krpm s), A s/krpm]
  double current_limit = 2.5;          // |i| <= limit [A]
};

// One motor's PID current loop. Position / Recovery: i = Kp e + Ki int e + Kd (v_ref - v)
// with e = p_ref - p (derivative on measurement: a step in p_ref gives no kick; v_ref is the
// set point's velocity, 0 for a fixed point). Velocity: i = Kp e_v + Ki int e_v - Kd dv/dt with
// e_v = v_ref - v. Output clamped to +-current_limit; anti-windup by conditional integration
// (the integral freezes while the output saturates in the error's direction) and a clamp of
// |Ki int e| to current_limit. A mode change resets the integrator.
class PcrMotorController {
 public:
  explicit PcrMotorController(PcrMotorControllerParameters params = {});

  void reset();
  // measured_position [rad], measured_velocity [rad/s], dt [s] -> current command [A].
  double update(const PcrMotorSetpoint& reference, double measured_position,
                double measured_velocity, double dt);

  const PcrMotorControllerParameters& params() const { return params_; }
  // SI gains of a mode: [A/rad, A/(rad s), A s/rad] or, for Velocity, [A s/rad, A/rad, A s^2/rad].
  PidGains gains_si(PcrMotorMode mode) const;
  double integral() const { return integral_; }

 private:
  PcrMotorControllerParameters params_;
  PidGains position_, recovery_, velocity_;
  PcrMotorMode mode_ = PcrMotorMode::Off;
  double integral_ = 0.0;
  double previous_velocity_ = 0.0;
  bool has_previous_ = false;
};

// --- Robot commander (Tables 3 and 5) ---------------------------------------------------------

enum class PcrCommanderState {
  Error,
  Stopped,
  RandomTracking,
  ReferenceTracking,
  ReferenceStarting,
  ManualTrackingJoint,
  ManualTrackingTask,
  Recover,
  Ready,
  Holding,
};
const char* to_string(PcrCommanderState state);

enum class PcrTermination {
  None,  // no sample has ended yet / this transition ends none
  Success,
  Stalled,
  TrackerLost,
  Recovery,
  ModeSwitch,
  UserTerminated,
  TrackingFinished,
  Error,
};
const char* to_string(PcrTermination cause);

enum class PcrUserCommand {
  None,
  StartReference,       // READY -> REFERENCE_STARTING (goal = the reference's start point)
  StartRandomTracking,  // -> RANDOM_TRACKING
  StartManualJoint,     // -> MANUAL_TRACKING_JOINT (goal in joint space: joint_goal)
  StartManualTask,      // -> MANUAL_TRACKING_TASK
  Stop,                 // -> STOPPED (code runs, the robot must stay put)
  Release,              // STOPPED -> READY (that code has completed)
  Terminate,            // tracking -> READY, UserTerminated
  Recover,              // -> RECOVER (home on the encoders only)
  Reset,                // ERROR -> READY (after the manual reset of software and hardware)
};
const char* to_string(PcrUserCommand command);

enum class PcrTrackerReading {
  None,     // no new tracker sample this tick (the tracker runs slower than 1 kHz)
  Valid,    // a new sample: ee holds it
  Missing,  // the tracker reported an error (e.g. the EE left its field)
};

// Which robot controller runs in a state (the caller owns the controllers).
enum class PcrRobotControl {
  None,           // motors off
  Hold,           // Position mode at hold_angles (latched on entering the state)
  TaskSpace,      // the robot controller's q_dot (differential CC or PID) in Velocity mode
  JointPosition,  // Position mode at joint_goal
  Home,           // Recovery mode to q = 0 from the encoders only
};
const char* to_string(PcrRobotControl control);

struct PcrCommanderParameters {
  double success_radius = 0.02;     // point-tracking success: |O_ee - O_goal| < radius [m]
  double stall_speed = 0.001;       // EE speed below which the EE counts as stalled [m/s]
  double stall_time = 5.0;          // stalled for more than this [s]
  int tracker_lost_readings = 3;    // consecutive Missing readings -> tracker lost
  double hold_period = 5.0;         // HOLDING -> REFERENCE_TRACKING after [s]
  double home_tolerance = 0.05;     // home reached: every |q_i| <= tolerance [rad]
  double joint_tolerance = 0.05;    // MANUAL_TRACKING_JOINT success: every |q_i - goal_i| [rad]
  double recovery_timeout = 120.0;  // RECOVER longer than this -> ERROR (failed recovery) [s]
};

struct PcrCommanderInput {
  double time = 0.0;  // [s], non-decreasing
  PcrTrackerReading tracker = PcrTrackerReading::None;
  Eigen::Vector2d ee = Eigen::Vector2d::Zero();    // robot frame [m], when tracker == Valid
  Eigen::Vector2d goal = Eigen::Vector2d::Zero();  // task-space goal / reference point [m]
  PcrArmVector joint_goal;                         // MANUAL_TRACKING_JOINT goal [rad]
  PcrArmVector motor_angles;                       // measured (encoders) [rad]
  bool reference_finished = false;                 // the reference trajectory is complete
  bool fault = false;  // motor fault, crashed thread, watchdog: -> ERROR
  PcrUserCommand command = PcrUserCommand::None;
};

struct PcrCommanderOutput {
  PcrCommanderState state = PcrCommanderState::Ready;
  PcrRobotControl control = PcrRobotControl::Hold;
  PcrMotorMode motor_mode = PcrMotorMode::Position;
  PcrArmVector hold_angles;    // for Hold [rad]
  bool sample_active = false;  // a sample (point goal or reference run) is under way
  bool terminated = false;     // a sample ended on this tick, with `termination`
  PcrTermination termination = PcrTermination::None;
};

struct PcrTransition {
  double time = 0.0;
  PcrCommanderState from = PcrCommanderState::Ready, to = PcrCommanderState::Ready;
  PcrTermination cause = PcrTermination::None;  // None: the transition ends no sample
};

// The robot commander of thesis §3.2 as a deterministic state machine, one tick() per control
// period. Starts in READY. Per tick, in this order:
//  1. fault -> ERROR (cause Error, also with no sample under way) from any state; ERROR is left
//     only by Reset (-> READY) on a tick without fault;
//  2. tracker bookkeeping: consecutive Missing readings (a Valid one resets the count), EE
//     speed between consecutive Valid readings;
//  3. user commands: from READY the Start* commands, Stop, Recover; STOPPED: Release -> READY;
//     tracking states (RANDOM/REFERENCE/MANUAL tracking, REFERENCE_STARTING, HOLDING):
//     Terminate -> READY (UserTerminated), a Start* / Stop -> that state (ModeSwitch),
//     Recover -> RECOVER (Recovery) - the cause only while a sample is active (not after a
//     Success that waits for the next goal); RECOVER ignores commands; a command that changes
//     the state skips step 4 on that tick;
//  4. automatic: tracker lost (tracker_lost_readings consecutive Missing readings) in the
//     states that use the tracker (all tracking states except MANUAL_TRACKING_JOINT, plus
//     HOLDING) -> RECOVER (TrackerLost); stall (no EE speed >= stall_speed for more than
//     stall_time while a sample is active, not in HOLDING / MANUAL_TRACKING_JOINT) -> READY
//     (Stalled); REFERENCE_STARTING within success_radius of the start -> HOLDING; HOLDING
//     after hold_period -> REFERENCE_TRACKING; reference_finished in REFERENCE_TRACKING ->
//     READY (TrackingFinished); RANDOM / MANUAL_TASK within success_radius (MANUAL_JOINT: joint
//     goal within joint_tolerance) -> Success, the state stays (Table 3: left by the user) and
//     the robot holds until the goal changes, which starts the next sample; RECOVER when home
//     is reached -> READY, after recovery_timeout -> ERROR (Error: a failed recovery).
// Transitions go to a fixed-capacity ring buffer and to an optional callback (set once: no
// allocation per tick); a Success that keeps the state is logged as a self-transition.
class PcrCommander {
 public:
  static constexpr std::size_t kLogCapacity = 64;

  explicit PcrCommander(PcrCommanderParameters params = {});

  const PcrCommanderOutput& tick(const PcrCommanderInput& input);

  PcrCommanderState state() const { return state_; }
  PcrTermination last_termination() const { return last_termination_; }
  const PcrCommanderOutput& output() const { return output_; }
  const PcrCommanderParameters& params() const { return params_; }
  int consecutive_missing() const { return missing_; }

  // Transitions so far, oldest first: log(0) .. log(log_size() - 1); the buffer keeps the last
  // kLogCapacity; transitions_total() counts all.
  std::size_t log_size() const;
  const PcrTransition& log(std::size_t i) const;
  std::size_t transitions_total() const { return total_transitions_; }
  void set_transition_callback(std::function<void(const PcrTransition&)> callback) {
    callback_ = std::move(callback);
  }

 private:
  void enter(PcrCommanderState to, PcrTermination cause, const PcrCommanderInput& in);
  void start_sample(const PcrCommanderInput& in);
  void record(PcrCommanderState to, PcrTermination cause, double time);
  bool command_transition(const PcrCommanderInput& in);
  void automatic_transition(const PcrCommanderInput& in);
  bool uses_tracker() const;
  bool stall_monitored() const;
  bool home_reached() const;
  void fill_output();

  PcrCommanderParameters params_;
  bool started_ = false;
  PcrCommanderState state_ = PcrCommanderState::Ready;
  PcrTermination last_termination_ = PcrTermination::None;
  PcrCommanderOutput output_;
  double state_entry_time_ = 0.0;
  // Sample bookkeeping.
  bool sample_active_ = false;
  Eigen::Vector2d sample_goal_ = Eigen::Vector2d::Zero();
  PcrArmVector sample_joint_goal_;
  double last_fast_time_ = 0.0;  // end of the last interval with EE speed >= stall_speed
  // Tracker bookkeeping.
  int missing_ = 0;
  bool has_ee_ = false;
  Eigen::Vector2d last_ee_ = Eigen::Vector2d::Zero();
  double last_ee_time_ = 0.0;
  // Hold / joint goal.
  PcrArmVector hold_angles_;
  PcrArmVector motor_angles_;
  // Log.
  std::array<PcrTransition, kLogCapacity> log_{};
  std::size_t total_transitions_ = 0;
  std::function<void(const PcrTransition&)> callback_;
};

}  // namespace trajcal
