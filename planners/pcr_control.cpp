#include "planners/pcr_control.hpp"

#include <algorithm>
#include <cmath>
#include <string>

#include "problems/error.hpp"

namespace trajcal {

namespace {

using pcr_units::krpm_to_rad_per_s;
using pcr_units::rev_to_rad;

void require(bool ok, const std::string& what) {
  if (!ok) throw Error(what);
}

bool finite_non_negative(double v) {
  return std::isfinite(v) && v >= 0.0;
}
bool finite_positive(double v) {
  return std::isfinite(v) && v > 0.0;
}

PcrArmVector bend_signs_for(const PcrModel& model, const PcrArmVector& given, const char* who) {
  if (given.size() == 0) return model.default_bend_signs();
  require(given.size() == model.num_arms(),
          std::string(who) + ": bend_signs needs one entry per arm (" +
              std::to_string(model.num_arms()) + "), got " + std::to_string(given.size()));
  PcrArmVector signs(given.size());
  for (int i = 0; i < given.size(); ++i) {
    require(std::isfinite(given[i]) && given[i] != 0.0,
            std::string(who) + ": bend_signs[" + std::to_string(i) + "] must be +1 or -1");
    signs[i] = given[i] > 0.0 ? 1.0 : -1.0;
  }
  return signs;
}

// Scales v so that max |v_i| <= limit; true when it had to.
bool limit_speed(PcrArmVector& v, double limit) {
  const double peak = v.size() ? v.cwiseAbs().maxCoeff() : 0.0;
  if (!(peak > limit)) return false;
  v *= limit / peak;
  return true;
}

}  // namespace

double pcr_bend_sign(double kappa, double default_sign, double straight_curvature) {
  if (std::abs(kappa) < straight_curvature || !std::isfinite(kappa))
    return default_sign >= 0.0 ? 1.0 : -1.0;
  return kappa > 0.0 ? 1.0 : -1.0;
}

// --- DifferentialCcController -----------------------------------------------------------------

DifferentialCcController::DifferentialCcController(const PcrModel& model,
                                                   DifferentialCcParameters params)
    : model_(model), params_(std::move(params)) {
  const char* who = "differential CC controller";
  require(finite_non_negative(params_.kp), std::string(who) + ": kp must be >= 0");
  require(finite_non_negative(params_.damping), std::string(who) + ": damping must be >= 0");
  require(finite_positive(params_.straight_curvature),
          std::string(who) + ": straight_curvature must be > 0");
  require(finite_positive(params_.max_motor_speed),
          std::string(who) + ": max_motor_speed must be > 0");
  params_.bend_signs = bend_signs_for(model_, params_.bend_signs, who);
  ee_gain_ = params_.kp * krpm_to_rad_per_s;
  const int n = model_.num_arms();
  result_.kappa_dot = PcrArmVector::Zero(n);
  result_.q_dot = PcrArmVector::Zero(n);
}

const DifferentialCcResult& DifferentialCcController::update(const Eigen::Vector2d& ee,
                                                             const Eigen::Vector2d& goal,
                                                             const PcrArmVector& kappa,
                                                             double /*dt*/) {
  const int n = model_.num_arms();
  const double l = model_.arm_length();
  const double straight = params_.straight_curvature;
  const double lambda2 = params_.damping * params_.damping;
  DifferentialCcResult& r = result_;
  r.ee_velocity = ee_gain_ * (goal - ee);
  r.singular_damped = false;
  r.speed_limited = false;
  r.kappa_dot.setZero(n);
  if (!ee.allFinite() || !goal.allFinite() || kappa.size() != n || !kappa.allFinite()) {
    r.q_dot.setZero(n);
    return r;
  }
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector2d from_base = ee - model_.base(i);
    const double d = from_base.norm();
    // B_i O_dot = (O_i - O_ee) . O_dot / (l d) = -(d/dt |O_ee - O_i|) / l.
    const double b_odot = d > 0.0 ? -from_base.dot(r.ee_velocity) / (l * d) : 0.0;
    const bool straight_arm = std::abs(kappa[i]) < straight;
    const double side = pcr_bend_sign(kappa[i], params_.bend_signs[i], straight);
    const double a = cc_dh_dkappa(l, straight_arm ? side * straight : kappa[i]);
    if (straight_arm || std::abs(a) <= params_.damping) r.singular_damped = true;
    const double a_inverse = a / (a * a + lambda2);
    r.kappa_dot[i] = -a_inverse * b_odot;
  }
  r.q_dot = model_.params().motor_angle_per_curvature() * r.kappa_dot;
  r.speed_limited = limit_speed(r.q_dot, params_.max_motor_speed);
  return r;
}

// --- PrismaticPidController -------------------------------------------------------------------

PrismaticPidController::PrismaticPidController(const PcrModel& model, PrismaticPidParameters params)
    : model_(model), params_(std::move(params)) {
  const char* who = "prismatic PID controller";
  require(finite_non_negative(params_.kp) && finite_non_negative(params_.ki) &&
              finite_non_negative(params_.kd),
          std::string(who) + ": gains must be >= 0");
  require(finite_non_negative(params_.integral_limit),
          std::string(who) + ": integral_limit must be >= 0");
  require(finite_positive(params_.max_motor_speed),
          std::string(who) + ": max_motor_speed must be > 0");
  require(finite_positive(params_.straight_curvature),
          std::string(who) + ": straight_curvature must be > 0");
  params_.bend_signs = bend_signs_for(model_, params_.bend_signs, who);
  kp_ = params_.kp * krpm_to_rad_per_s;
  ki_ = params_.ki * krpm_to_rad_per_s;
  kd_ = params_.kd * krpm_to_rad_per_s;
  reset();
}

void PrismaticPidController::reset() {
  const int n = model_.num_arms();
  previous_error_ = PcrArmVector::Zero(n);
  has_previous_ = false;
  result_.error = PcrArmVector::Zero(n);
  result_.error_rate = PcrArmVector::Zero(n);
  result_.integral = PcrArmVector::Zero(n);
  result_.q_dot = PcrArmVector::Zero(n);
  result_.speed_limited = false;
}

const PrismaticPidResult& PrismaticPidController::update(const Eigen::Vector2d& ee,
                                                         const Eigen::Vector2d& goal,
                                                         const PcrArmVector& kappa, double dt) {
  const int n = model_.num_arms();
  PrismaticPidResult& r = result_;
  r.speed_limited = false;
  if (!ee.allFinite() || !goal.allFinite() || kappa.size() != n || !kappa.allFinite()) {
    r.q_dot.setZero(n);
    return r;
  }
  const bool timed = dt > 0.0 && std::isfinite(dt);
  const double limit = params_.integral_limit;
  PcrArmVector integral = r.integral;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector2d& base = model_.base(i);
    const double e = (goal - base).norm() - (ee - base).norm();
    r.error[i] = e;
    r.error_rate[i] = (has_previous_ && timed) ? (e - previous_error_[i]) / dt : 0.0;
    if (timed) integral[i] = std::clamp(integral[i] + e * dt, -limit, limit);
    const double extension_rate = kp_ * e + kd_ * r.error_rate[i] + ki_ * integral[i];
    const double side = pcr_bend_sign(kappa[i], params_.bend_signs[i], params_.straight_curvature);
    r.q_dot[i] = -side * extension_rate;
  }
  r.speed_limited = limit_speed(r.q_dot, params_.max_motor_speed);
  if (!r.speed_limited) r.integral = integral;
  previous_error_ = r.error;
  has_previous_ = true;
  return r;
}

// --- PcrMotorController -----------------------------------------------------------------------

const char* to_string(PcrMotorMode mode) {
  switch (mode) {
    case PcrMotorMode::Off: return "off";
    case PcrMotorMode::Position: return "position";
    case PcrMotorMode::Recovery: return "recovery";
    case PcrMotorMode::Velocity: return "velocity";
  }
  return "unknown";
}

PcrMotorController::PcrMotorController(PcrMotorControllerParameters params) : params_(params) {
  auto check = [](const PidGains& g, const char* name) {
    require(finite_non_negative(g.kp) && finite_non_negative(g.ki) && finite_non_negative(g.kd),
            std::string("pcr motor controller: ") + name + " gains must be >= 0");
  };
  check(params_.position, "position");
  check(params_.recovery, "recovery");
  check(params_.velocity, "velocity");
  require(finite_positive(params_.current_limit),
          "pcr motor controller: current_limit must be > 0");
  auto per_rev = [](const PidGains& g) {
    return PidGains{g.kp / rev_to_rad, g.ki / rev_to_rad, g.kd / rev_to_rad};
  };
  const PidGains& v = params_.velocity;
  position_ = per_rev(params_.position);
  recovery_ = per_rev(params_.recovery);
  velocity_ = {v.kp / krpm_to_rad_per_s, v.ki / krpm_to_rad_per_s, v.kd / krpm_to_rad_per_s};
}

PidGains PcrMotorController::gains_si(PcrMotorMode mode) const {
  switch (mode) {
    case PcrMotorMode::Position: return position_;
    case PcrMotorMode::Recovery: return recovery_;
    case PcrMotorMode::Velocity: return velocity_;
    case PcrMotorMode::Off: break;
  }
  return {};
}

void PcrMotorController::reset() {
  integral_ = 0.0;
  previous_velocity_ = 0.0;
  has_previous_ = false;
}

double PcrMotorController::update(const PcrMotorSetpoint& reference, double measured_position,
                                  double measured_velocity, double dt) {
  if (reference.mode != mode_) {
    reset();
    mode_ = reference.mode;
  }
  if (mode_ == PcrMotorMode::Off) return 0.0;
  if (!std::isfinite(measured_position) || !std::isfinite(measured_velocity) ||
      !std::isfinite(reference.position) || !std::isfinite(reference.velocity))
    return 0.0;
  const bool timed = dt > 0.0 && std::isfinite(dt);
  const PidGains g = gains_si(mode_);
  double error, derivative;
  if (mode_ == PcrMotorMode::Velocity) {
    error = reference.velocity - measured_velocity;
    derivative = (has_previous_ && timed) ? -(measured_velocity - previous_velocity_) / dt : 0.0;
  } else {
    error = reference.position - measured_position;
    derivative = reference.velocity - measured_velocity;
  }
  previous_velocity_ = measured_velocity;
  has_previous_ = true;

  const double limit = params_.current_limit;
  const double pd = g.kp * error + g.kd * derivative;
  double integral = timed ? integral_ + error * dt : integral_;
  if (g.ki > 0.0) integral = std::clamp(integral, -limit / g.ki, limit / g.ki);
  const double unsaturated = pd + g.ki * integral;
  // Conditional integration: no growth while saturated in the direction the error pushes.
  if (std::abs(unsaturated) > limit && error * unsaturated > 0.0 &&
      std::abs(integral) > std::abs(integral_))
    integral = integral_;
  integral_ = integral;
  return std::clamp(pd + g.ki * integral_, -limit, limit);
}

// --- PcrCommander -----------------------------------------------------------------------------

const char* to_string(PcrCommanderState state) {
  switch (state) {
    case PcrCommanderState::Error: return "ERROR";
    case PcrCommanderState::Stopped: return "STOPPED";
    case PcrCommanderState::RandomTracking: return "RANDOM_TRACKING";
    case PcrCommanderState::ReferenceTracking: return "REFERENCE_TRACKING";
    case PcrCommanderState::ReferenceStarting: return "REFERENCE_STARTING";
    case PcrCommanderState::ManualTrackingJoint: return "MANUAL_TRACKING_JOINT";
    case PcrCommanderState::ManualTrackingTask: return "MANUAL_TRACKING_TASK";
    case PcrCommanderState::Recover: return "RECOVER";
    case PcrCommanderState::Ready: return "READY";
    case PcrCommanderState::Holding: return "HOLDING";
  }
  return "UNKNOWN";
}

const char* to_string(PcrTermination cause) {
  switch (cause) {
    case PcrTermination::None: return "none";
    case PcrTermination::Success: return "success";
    case PcrTermination::Stalled: return "stalled";
    case PcrTermination::TrackerLost: return "tracker lost";
    case PcrTermination::Recovery: return "recovery";
    case PcrTermination::ModeSwitch: return "mode switch";
    case PcrTermination::UserTerminated: return "user terminated";
    case PcrTermination::TrackingFinished: return "tracking finished";
    case PcrTermination::Error: return "error";
  }
  return "unknown";
}

const char* to_string(PcrUserCommand command) {
  switch (command) {
    case PcrUserCommand::None: return "none";
    case PcrUserCommand::StartReference: return "start reference";
    case PcrUserCommand::StartRandomTracking: return "start random tracking";
    case PcrUserCommand::StartManualJoint: return "start manual joint";
    case PcrUserCommand::StartManualTask: return "start manual task";
    case PcrUserCommand::Stop: return "stop";
    case PcrUserCommand::Release: return "release";
    case PcrUserCommand::Terminate: return "terminate";
    case PcrUserCommand::Recover: return "recover";
    case PcrUserCommand::Reset: return "reset";
  }
  return "unknown";
}

const char* to_string(PcrRobotControl control) {
  switch (control) {
    case PcrRobotControl::None: return "none";
    case PcrRobotControl::Hold: return "hold";
    case PcrRobotControl::TaskSpace: return "task space";
    case PcrRobotControl::JointPosition: return "joint position";
    case PcrRobotControl::Home: return "home";
  }
  return "unknown";
}

namespace {

using S = PcrCommanderState;

bool is_tracking(S s) {
  return s == S::RandomTracking || s == S::ReferenceTracking || s == S::ReferenceStarting ||
         s == S::ManualTrackingJoint || s == S::ManualTrackingTask || s == S::Holding;
}

// The states in which each goal is a sample of its own (REFERENCE_STARTING opens a reference
// run that HOLDING and REFERENCE_TRACKING continue).
bool starts_sample(S s) {
  return s == S::RandomTracking || s == S::ReferenceStarting || s == S::ManualTrackingJoint ||
         s == S::ManualTrackingTask;
}

bool start_target(PcrUserCommand command, S* to) {
  switch (command) {
    case PcrUserCommand::StartReference: *to = S::ReferenceStarting; return true;
    case PcrUserCommand::StartRandomTracking: *to = S::RandomTracking; return true;
    case PcrUserCommand::StartManualJoint: *to = S::ManualTrackingJoint; return true;
    case PcrUserCommand::StartManualTask: *to = S::ManualTrackingTask; return true;
    default: return false;
  }
}

bool within(const PcrArmVector& a, const PcrArmVector& b, double tolerance) {
  return a.size() > 0 && a.size() == b.size() && ((a - b).cwiseAbs().array() <= tolerance).all();
}

}  // namespace

PcrCommander::PcrCommander(PcrCommanderParameters params) : params_(params) {
  const char* who = "pcr commander: ";
  require(finite_positive(params_.success_radius), std::string(who) + "success_radius must be > 0");
  require(finite_non_negative(params_.stall_speed), std::string(who) + "stall_speed must be >= 0");
  require(finite_positive(params_.stall_time), std::string(who) + "stall_time must be > 0");
  require(params_.tracker_lost_readings >= 1,
          std::string(who) + "tracker_lost_readings must be >= 1");
  require(finite_non_negative(params_.hold_period), std::string(who) + "hold_period must be >= 0");
  require(finite_non_negative(params_.home_tolerance),
          std::string(who) + "home_tolerance must be >= 0");
  require(finite_non_negative(params_.joint_tolerance),
          std::string(who) + "joint_tolerance must be >= 0");
  require(finite_positive(params_.recovery_timeout),
          std::string(who) + "recovery_timeout must be > 0");
  fill_output();
}

std::size_t PcrCommander::log_size() const {
  return std::min(total_transitions_, kLogCapacity);
}

const PcrTransition& PcrCommander::log(std::size_t i) const {
  const std::size_t first = total_transitions_ - log_size();
  return log_[(first + i) % kLogCapacity];
}

void PcrCommander::record(PcrCommanderState to, PcrTermination cause, double time) {
  if (cause != PcrTermination::None) {
    last_termination_ = cause;
    output_.terminated = true;
    output_.termination = cause;
  }
  PcrTransition& t = log_[total_transitions_ % kLogCapacity];
  t.time = time;
  t.from = state_;
  t.to = to;
  t.cause = cause;
  ++total_transitions_;
  if (callback_) callback_(t);
}

void PcrCommander::start_sample(const PcrCommanderInput& in) {
  sample_active_ = true;
  sample_goal_ = in.goal;
  sample_joint_goal_ = in.joint_goal;
  last_fast_time_ = in.time;
}

void PcrCommander::enter(PcrCommanderState to, PcrTermination cause, const PcrCommanderInput& in) {
  record(to, cause, in.time);
  state_ = to;
  state_entry_time_ = in.time;
  last_fast_time_ = in.time;
  hold_angles_ = in.motor_angles;
  if (starts_sample(to))
    start_sample(in);
  else if (!is_tracking(to))
    sample_active_ = false;
}

bool PcrCommander::uses_tracker() const {
  return is_tracking(state_) && state_ != S::ManualTrackingJoint;
}

bool PcrCommander::stall_monitored() const {
  return sample_active_ && uses_tracker() && state_ != S::Holding;
}

bool PcrCommander::home_reached() const {
  return motor_angles_.size() > 0 &&
         (motor_angles_.cwiseAbs().array() <= params_.home_tolerance).all();
}

bool PcrCommander::command_transition(const PcrCommanderInput& in) {
  const PcrUserCommand command = in.command;
  if (command == PcrUserCommand::None) return false;
  S target = S::Ready;
  const bool start = start_target(command, &target);
  if (state_ == S::Ready) {
    if (start)
      enter(target, PcrTermination::None, in);
    else if (command == PcrUserCommand::Stop)
      enter(S::Stopped, PcrTermination::None, in);
    else if (command == PcrUserCommand::Recover)
      enter(S::Recover, PcrTermination::None, in);
    else
      return false;
    return true;
  }
  if (state_ == S::Stopped) {
    if (command != PcrUserCommand::Release) return false;
    enter(S::Ready, PcrTermination::None, in);
    return true;
  }
  if (!is_tracking(state_)) return false;  // RECOVER (ERROR is handled before)
  if (start) {
    enter(target, sample_active_ ? PcrTermination::ModeSwitch : PcrTermination::None, in);
  } else if (command == PcrUserCommand::Stop) {
    enter(S::Stopped, sample_active_ ? PcrTermination::ModeSwitch : PcrTermination::None, in);
  } else if (command == PcrUserCommand::Terminate) {
    enter(S::Ready, sample_active_ ? PcrTermination::UserTerminated : PcrTermination::None, in);
  } else if (command == PcrUserCommand::Recover) {
    enter(S::Recover, sample_active_ ? PcrTermination::Recovery : PcrTermination::None, in);
  } else {
    return false;
  }
  return true;
}

void PcrCommander::automatic_transition(const PcrCommanderInput& in) {
  if (state_ == S::Recover) {
    if (home_reached())
      enter(S::Ready, PcrTermination::None, in);
    else if (in.time - state_entry_time_ > params_.recovery_timeout)
      enter(S::Error, PcrTermination::Error, in);
    return;
  }
  if (!is_tracking(state_)) return;
  if (uses_tracker() && missing_ >= params_.tracker_lost_readings) {
    enter(S::Recover, sample_active_ ? PcrTermination::TrackerLost : PcrTermination::None, in);
    return;
  }
  if (stall_monitored() && in.time - last_fast_time_ > params_.stall_time) {
    enter(S::Ready, PcrTermination::Stalled, in);
    return;
  }
  const bool valid = in.tracker == PcrTrackerReading::Valid;
  const bool at_goal = valid && (in.ee - in.goal).norm() < params_.success_radius;
  switch (state_) {
    case S::ReferenceStarting:
      if (at_goal) enter(S::Holding, PcrTermination::None, in);
      break;
    case S::Holding:
      if (in.time - state_entry_time_ >= params_.hold_period)
        enter(S::ReferenceTracking, PcrTermination::None, in);
      break;
    case S::ReferenceTracking:
      if (in.reference_finished) enter(S::Ready, PcrTermination::TrackingFinished, in);
      break;
    case S::RandomTracking:
    case S::ManualTrackingTask:
    case S::ManualTrackingJoint: {
      const bool joint = state_ == S::ManualTrackingJoint;
      if (!sample_active_) {
        const bool new_goal = joint ? !within(in.joint_goal, sample_joint_goal_, 1e-12)
                                    : (in.goal - sample_goal_).norm() > 1e-12;
        if (new_goal) start_sample(in);
        break;
      }
      sample_goal_ = in.goal;
      sample_joint_goal_ = in.joint_goal;
      const bool success =
          joint ? within(in.motor_angles, in.joint_goal, params_.joint_tolerance) : at_goal;
      if (success) {
        // The sample ends, the state stays (Table 3: left by the user): logged as a
        // self-transition; the robot holds where it is until the goal changes.
        record(state_, PcrTermination::Success, in.time);
        sample_active_ = false;
        hold_angles_ = in.motor_angles;
      }
      break;
    }
    default: break;
  }
}

const PcrCommanderOutput& PcrCommander::tick(const PcrCommanderInput& in) {
  output_.terminated = false;
  output_.termination = PcrTermination::None;
  motor_angles_ = in.motor_angles;
  if (!started_) {
    hold_angles_ = in.motor_angles;
    state_entry_time_ = in.time;
    last_fast_time_ = in.time;
    started_ = true;
  }

  if (state_ == S::Error) {
    if (in.command == PcrUserCommand::Reset && !in.fault) enter(S::Ready, PcrTermination::None, in);
    fill_output();
    return output_;
  }
  if (in.fault) {
    enter(S::Error, PcrTermination::Error, in);
    fill_output();
    return output_;
  }

  if (in.tracker == PcrTrackerReading::Valid) {
    if (has_ee_ && in.time > last_ee_time_) {
      const double speed = (in.ee - last_ee_).norm() / (in.time - last_ee_time_);
      if (speed >= params_.stall_speed) last_fast_time_ = in.time;
    }
    has_ee_ = true;
    last_ee_ = in.ee;
    last_ee_time_ = in.time;
    missing_ = 0;
  } else if (in.tracker == PcrTrackerReading::Missing) {
    ++missing_;
  }

  if (!command_transition(in)) automatic_transition(in);
  fill_output();
  return output_;
}

void PcrCommander::fill_output() {
  PcrCommanderOutput& o = output_;
  o.state = state_;
  o.sample_active = sample_active_;
  o.hold_angles = hold_angles_;
  switch (state_) {
    case S::Error:
      o.control = PcrRobotControl::None;
      o.motor_mode = PcrMotorMode::Off;
      break;
    case S::Stopped:
    case S::Ready:
    case S::Holding:
      o.control = PcrRobotControl::Hold;
      o.motor_mode = PcrMotorMode::Position;
      break;
    case S::RandomTracking:
    case S::ManualTrackingTask:
    case S::ReferenceStarting:
    case S::ReferenceTracking:
      o.control = sample_active_ ? PcrRobotControl::TaskSpace : PcrRobotControl::Hold;
      o.motor_mode = sample_active_ ? PcrMotorMode::Velocity : PcrMotorMode::Position;
      break;
    case S::ManualTrackingJoint:
      o.control = PcrRobotControl::JointPosition;
      o.motor_mode = PcrMotorMode::Position;
      break;
    case S::Recover:
      o.control = PcrRobotControl::Home;
      o.motor_mode = PcrMotorMode::Recovery;
      break;
  }
}

}  // namespace trajcal
