#include "planners/pcr_sim.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>

#include "problems/error.hpp"
#include "problems/text_files.hpp"

namespace trajcal {

namespace {

using Clock = std::chrono::steady_clock;

double microseconds_since(Clock::time_point start) {
  return std::chrono::duration<double, std::micro>(Clock::now() - start).count();
}

std::string format_point(const Eigen::Vector2d& p) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "(%.4f, %.4f)", p.x(), p.y());
  return buf;
}

}  // namespace

// --- PcrModelBasedController ------------------------------------------------------------------

PcrModelBasedController::PcrModelBasedController(const PcrModel& model,
                                                 PcrModelBasedParameters params)
    : model_(model), params_(std::move(params)), rod_(model, params_.rod) {
  if (model.num_arms() != 2)
    throw Error("the model-based PCR controller needs exactly two arms (rod IK is square)");
  if (!(params_.ki >= 0) || !(params_.kp >= 0) || !(params_.integral_limit >= 0) ||
      !(params_.max_target_speed > 0) || !(params_.deadband_compensation >= 0))
    throw Error("model-based PCR controller: gains and limits must be >= 0 (speed > 0)");
  result_.position.setZero(model.num_arms());
  result_.velocity.setZero(model.num_arms());
}

void PcrModelBasedController::reset(const PcrArmVector& motor_angles, const Eigen::Vector2d& ee) {
  integral_.setZero();
  target_ = ee;
  target_velocity_.setZero();
  time_since_reading_ = 0.0;
  result_.position = motor_angles;
  result_.velocity.setZero(model_.num_arms());
  result_.target = ee;
  result_.ik_failed = false;
  rod_.reset();
  // Seed the rod model at the robot's state so the first inverse solve is warm.
  PcrArmVector q = motor_angles;
  for (int i = 0; i < q.size(); ++i)
    q[i] = std::clamp(q[i], -model_.max_motor_angle(), model_.max_motor_angle());
  rod_.solve(q, params_.assumed_loads);
  initialised_ = true;
}

const PcrModelBasedResult& PcrModelBasedController::update(const Eigen::Vector2d& ee,
                                                           bool new_reading,
                                                           const Eigen::Vector2d& goal, double dt) {
  if (!initialised_) reset(result_.position, ee);
  time_since_reading_ += dt;
  if (new_reading) {
    integral_ += (goal - ee) * time_since_reading_;
    time_since_reading_ = 0.0;
    if (params_.ki > 0) {
      const double limit = params_.integral_limit / params_.ki;
      const double n = integral_.norm();
      if (n > limit) integral_ *= limit / n;
    }
  }
  const Eigen::Vector2d wanted = goal + params_.kp * (goal - ee) + params_.ki * integral_;
  const Eigen::Vector2d step = wanted - target_;
  const double max_step = params_.max_target_speed * dt;
  const Eigen::Vector2d moved =
      step.norm() > max_step ? (step * (max_step / step.norm())).eval() : step;
  target_ += moved;
  // Low-pass the target's velocity (tracker noise makes the raw difference jittery).
  const double alpha = std::min(1.0, dt / 0.05);
  target_velocity_ += alpha * (moved / dt - target_velocity_);

  PcrRodLoads loads = params_.assumed_loads;
  if (params_.friction_force > 0) {
    const double speed = target_velocity_.norm();
    loads.ee_force -= params_.friction_force * target_velocity_ /
                      std::sqrt(speed * speed + params_.friction_speed * params_.friction_speed);
  }
  const Clock::time_point start = Clock::now();
  PcrArmVector q = result_.position;
  const PcrRodResult ik = rod_.solve_inverse(target_, loads, &q);
  result_.ik_time_us = microseconds_since(start);
  result_.ik_failed = !ik.success();
  result_.target = target_;
  if (result_.ik_failed) {
    result_.velocity.setZero(model_.num_arms());
    return result_;  // hold the previous set points
  }
  if (params_.deadband_compensation > 0) {
    const double shift = 0.5 * params_.deadband_compensation * model_.params().gear_ratio /
                         model_.params().spindle_radius;
    for (int i = 0; i < q.size(); ++i) q[i] += q[i] > 0 ? shift : (q[i] < 0 ? -shift : 0.0);
  }
  result_.velocity = (q - result_.position) / dt;
  result_.position = q;
  return result_;
}

// --- names --------------------------------------------------------------------------------------

const char* to_string(PcrControllerKind kind) {
  switch (kind) {
    case PcrControllerKind::DifferentialCc: return "cc";
    case PcrControllerKind::PrismaticPid: return "pid";
    case PcrControllerKind::ModelBased: return "model";
  }
  return "?";
}

PcrControllerKind parse_pcr_controller(const std::string& name) {
  if (name == "cc") return PcrControllerKind::DifferentialCc;
  if (name == "pid") return PcrControllerKind::PrismaticPid;
  if (name == "model") return PcrControllerKind::ModelBased;
  throw Error("unknown PCR controller '" + name + "' (expected cc, pid or model)");
}

void check_pcr_reference_reachable(const PcrModel& model, const PcrReference& reference) {
  for (size_t k = 0; k < reference.waypoints.size(); ++k) {
    const Eigen::Vector2d& p = reference.waypoints[k];
    int arm = -1;
    const PcrReach reach = model.reach_all(p, &arm);
    if (reach == PcrReach::Ok) continue;
    std::string why = to_string(reach);
    if (reach == PcrReach::BeyondArmLength || reach == PcrReach::InsideExclusion) {
      char buf[160];
      const double d = (p - model.base(arm)).norm();
      if (reach == PcrReach::BeyondArmLength)
        std::snprintf(buf, sizeof buf, "%.4f m from its base, beyond the arm length %.4f m", d,
                      model.arm_length());
      else
        std::snprintf(buf, sizeof buf, "%.4f m from its base, inside the exclusion radius %.4f m",
                      d, model.params().exclusion_radius());
      why = buf;
    }
    throw Error("reference '" + reference.name + "': waypoint " + std::to_string(k) + " " +
                format_point(p) + " is out of reach of arm " + std::to_string(arm) + ": " + why);
  }
}

// --- the system controller (commander, robot controller, motor loops)
// -----------------------------

PcrSystemController::PcrSystemController(const PcrModel& model, const PcrSimParameters& params)
    : model_(model),
      controller_(params.controller),
      max_joint_speed_(params.pid.max_motor_speed),
      n_(model.num_arms()),
      cc_(model, params.cc),
      pid_(model, params.pid),
      commander_(params.commander) {
  for (int i = 0; i < n_; ++i) motor_control_.emplace_back(params.motor_control);
  if (controller_ == PcrControllerKind::ModelBased) {
    PcrModelBasedParameters control = params.model;
    if (control.friction_force < 0) control.friction_force = params.plant.friction_force;
    model_control_ = std::make_unique<PcrModelBasedController>(model, control);
  }
  setpoint_position_.setZero(n_);
  setpoint_velocity_.setZero(n_);
  joint_ramp_.setZero(n_);
  currents_.setZero(n_);
}

const PcrCommanderOutput& PcrSystemController::tick(const PcrCommanderInput& in,
                                                    const PcrArmVector& measured_velocity,
                                                    double dt) {
  // 1. Commander.
  const PcrCommanderOutput& out = commander_.tick(in);
  // 2. Robot controller -> motor set points.
  const bool entering = out.control != last_control_;
  const bool new_reading = in.tracker == PcrTrackerReading::Valid;
  const Eigen::Vector2d& ee = in.ee;
  const Eigen::Vector2d& goal = in.goal;
  motor_mode_ = out.motor_mode;
  PcrArmVector kappa(n_);
  for (int i = 0; i < n_; ++i) kappa[i] = model_.curvature(in.motor_angles[i]);
  const Clock::time_point start = Clock::now();
  bool timed = false;
  switch (out.control) {
    case PcrRobotControl::TaskSpace:
      timed = true;
      if (controller_ == PcrControllerKind::ModelBased) {
        if (entering) model_control_->reset(in.motor_angles, ee);
        const PcrModelBasedResult& r = model_control_->update(ee, new_reading, goal, dt);
        setpoint_position_ = r.position;
        setpoint_velocity_ = r.velocity;
        motor_mode_ = PcrMotorMode::Position;
      } else {
        if (entering) pid_.reset();
        const PcrArmVector& q_dot = controller_ == PcrControllerKind::DifferentialCc
                                        ? cc_.update(ee, goal, kappa, dt).q_dot
                                        : pid_.update(ee, goal, kappa, dt).q_dot;
        setpoint_velocity_ = q_dot;
        setpoint_position_ = in.motor_angles;
        motor_mode_ = PcrMotorMode::Velocity;
      }
      break;
    case PcrRobotControl::Hold:
      setpoint_position_ = out.hold_angles;
      setpoint_velocity_.setZero(n_);
      break;
    case PcrRobotControl::JointPosition: {
      // Ramp the set point to the joint goal at the controllers' motor-speed bound.
      if (entering) joint_ramp_ = in.motor_angles;
      const double max_step = max_joint_speed_ * dt;
      for (int i = 0; i < n_; ++i) {
        const double d = std::clamp(in.joint_goal[i] - joint_ramp_[i], -max_step, max_step);
        joint_ramp_[i] += d;
        setpoint_velocity_[i] = d / dt;
      }
      setpoint_position_ = joint_ramp_;
      break;
    }
    case PcrRobotControl::Home:
      setpoint_position_.setZero(n_);
      setpoint_velocity_.setZero(n_);
      break;
    case PcrRobotControl::None:
      setpoint_position_ = in.motor_angles;
      setpoint_velocity_.setZero(n_);
      break;
  }
  if (timed) {
    controller_us_ += microseconds_since(start);
    ++controller_calls_;
  }
  last_control_ = out.control;
  // 3. Motor loops -> current commands.
  PcrMotorSetpoint sp;
  sp.mode = motor_mode_;
  for (int i = 0; i < n_; ++i) {
    sp.position = setpoint_position_[i];
    sp.velocity = setpoint_velocity_[i];
    currents_[i] = motor_control_[i].update(sp, in.motor_angles[i], measured_velocity[i], dt);
  }
  return out;
}

double PcrSystemController::controller_update_us() const {
  return controller_calls_ ? controller_us_ / controller_calls_ : 0.0;
}

// --- the simulated robot and its system controller -----------------------------------------------

namespace {

class Simulation {
 public:
  Simulation(const PcrModel& model, const PcrSimParameters& params)
      : model_(model),
        p_(params),
        n_(model.num_arms()),
        rod_(model, params.plant.rod),
        system_(model, params),
        rng_(params.tracker.seed) {
    if (!(p_.control_period > 0) || !(p_.tracker.rate > 0) || !(p_.log_rate > 0))
      throw Error("PCR simulation: control period, tracker rate and log rate must be > 0");
    if (!(p_.plant.friction_force >= 0) || !(p_.plant.tendon_deadband >= 0))
      throw Error("PCR simulation: friction force and tendon dead-band must be >= 0");
    PcrMotorParameters motor = p_.plant.motor;
    motor.gear_ratio = model.params().gear_ratio;
    motor.spindle_radius = model.params().spindle_radius;
    motor.tendon_deadband = p_.plant.tendon_deadband;
    for (int i = 0; i < n_; ++i) plants_.emplace_back(motor, 0.0);
    tracker_every_ = std::max(1L, std::lround(1.0 / (p_.tracker.rate * p_.control_period)));
    log_every_ = std::max(1L, std::lround(1.0 / (p_.log_rate * p_.control_period)));
    tension_.setZero(n_);
    effective_.setZero(n_);
    velocity_.setZero(n_);
    // The robot starts at rest at home.
    const PcrRodResult r = rod_.solve(effective_, PcrRodLoads{});
    if (!r.success()) throw Error("PCR simulation: the rod model fails at home: " + r.message);
    ee_ = r.ee;
    ee_measured_ = ee_;
    result_.controller = p_.controller;
  }

  double time() const { return tick_ * p_.control_period; }
  const Eigen::Vector2d& ee() const { return ee_; }
  PcrCommanderState state() const { return system_.commander().state(); }
  PcrTrackResult& result() { return result_; }

  // One control period. Returns the commander's output of this tick.
  const PcrCommanderOutput& step(PcrUserCommand command, const Eigen::Vector2d& goal,
                                 const PcrArmVector& joint_goal, bool reference_finished) {
    const double t = time();
    const double dt = p_.control_period;
    // 1. Tracker.
    PcrCommanderInput in;
    in.time = t;
    if (tick_ % tracker_every_ == 0) {
      if (p_.tracker.dropout_probability > 0 && uniform_(rng_) < p_.tracker.dropout_probability) {
        in.tracker = PcrTrackerReading::Missing;
      } else {
        ee_measured_ = ee_ + p_.tracker.noise * Eigen::Vector2d(normal_(rng_), normal_(rng_));
        in.tracker = PcrTrackerReading::Valid;
      }
    }
    in.ee = ee_measured_;
    in.goal = goal;
    in.joint_goal = joint_goal;
    in.motor_angles.resize(n_);
    for (int i = 0; i < n_; ++i) in.motor_angles[i] = plants_[i].measured_position();
    in.reference_finished = reference_finished;
    in.command = command;
    // 2-4. Commander, robot controller, motor loops.
    for (int i = 0; i < n_; ++i) velocity_[i] = plants_[i].velocity();
    const PcrCommanderOutput& out = system_.tick(in, velocity_, dt);
    // 5. Plants. The load is the tendon tension of the last equilibrium.
    const double rm = model_.params().spindle_radius;
    for (int i = 0; i < n_; ++i) {
      plants_[i].step(system_.currents()[i], plants_[i].tendon_engaged() ? tension_[i] * rm : 0.0,
                      dt);
      effective_[i] = std::clamp(plants_[i].effective_motor_angle(), -model_.max_motor_angle(),
                                 model_.max_motor_angle());
    }
    // 6. Equilibrium of the arms.
    PcrRodLoads loads;
    if (p_.plant.friction_force > 0) {
      // Backward-Euler friction: its velocity is this step's EE motion (see PcrRodLoads::dt).
      loads.friction_force = p_.plant.friction_force;
      loads.dt = dt;
      loads.previous_ee = ee_;
    }
    const PcrRodResult r = rod_.solve(effective_, loads);
    plant_us_ += r.time_us;
    ++plant_calls_;
    if (r.success()) {
      ee_ = r.ee;
      for (int i = 0; i < n_; ++i) tension_[i] = r.arms[i].tendon_tension;
    } else {
      ++result_.plant_failures;
    }
    // 7. Log.
    if (tick_ % log_every_ == 0) {
      PcrSimSample s;
      s.t = t;
      s.goal = goal;
      s.ee = ee_;
      s.ee_measured = ee_measured_;
      s.motor_angle.resize(n_);
      s.motor_velocity.resize(n_);
      s.current.resize(n_);
      for (int i = 0; i < n_; ++i) {
        s.motor_angle[i] = plants_[i].angle();
        s.motor_velocity[i] = plants_[i].velocity();
        s.current[i] = plants_[i].current();
      }
      s.setpoint_position = system_.setpoint_position();
      s.setpoint_velocity = system_.setpoint_velocity();
      s.tendon_tension = tension_;
      s.state = out.state;
      s.motor_mode = system_.motor_mode();
      result_.log.push_back(s);
    }
    ++tick_;
    return out;
  }

  void finish(Clock::time_point wall_start) {
    result_.ticks = tick_;
    result_.controller_update_us = system_.controller_update_us();
    result_.plant_solve_us = plant_calls_ ? plant_us_ / plant_calls_ : 0.0;
    result_.wall_time_s = std::chrono::duration<double>(Clock::now() - wall_start).count();
    const PcrCommander& commander = system_.commander();
    for (std::size_t i = 0; i < commander.log_size(); ++i)
      result_.transitions.push_back(commander.log(i));
  }

 private:
  const PcrModel& model_;
  PcrSimParameters p_;
  int n_;
  PcrRodModel rod_;
  PcrSystemController system_;
  std::vector<PcrMotorPlant> plants_;
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};
  std::uniform_real_distribution<double> uniform_{0.0, 1.0};
  long tick_ = 0, tracker_every_ = 1, log_every_ = 1;
  Eigen::Vector2d ee_ = Eigen::Vector2d::Zero(), ee_measured_ = Eigen::Vector2d::Zero();
  PcrArmVector tension_, effective_, velocity_;
  double plant_us_ = 0.0;
  long plant_calls_ = 0;
  PcrTrackResult result_;
};

}  // namespace

// --- tasks --------------------------------------------------------------------------------------

PcrTrackResult run_pcr_reference(const PcrModel& model, const PcrReference& reference,
                                 const PcrSimParameters& params) {
  if (reference.waypoints.size() < 2)
    throw Error("reference '" + reference.name + "' needs at least two waypoints");
  if (!(reference.waypoint_period > 0))
    throw Error("reference '" + reference.name + "': waypoint period must be > 0");
  check_pcr_reference_reachable(model, reference);
  const Clock::time_point wall_start = Clock::now();
  Simulation sim(model, params);
  PcrTrackResult& result = sim.result();
  result.task = reference.name;
  result.reference_length = reference.path_length();
  const PcrArmVector no_joint_goal = PcrArmVector::Zero(model.num_arms());

  double track_start = -1.0;
  const double limit =
      params.start_timeout + params.commander.hold_period + reference.duration() + 5.0;
  PcrUserCommand command = PcrUserCommand::StartReference;
  bool finished = false;
  while (sim.time() < limit) {
    const bool tracking = track_start >= 0.0;
    const double local = tracking ? sim.time() - track_start : 0.0;
    const Eigen::Vector2d goal = reference.at(local);
    const bool reference_finished = tracking && local >= reference.duration();
    const PcrCommanderOutput& out = sim.step(command, goal, no_joint_goal, reference_finished);
    command = PcrUserCommand::None;
    if (out.state == PcrCommanderState::ReferenceTracking && !tracking)
      track_start = sim.time();  // the goal starts moving on the next tick
    if (out.terminated) {
      if (out.termination == PcrTermination::TrackingFinished) {
        finished = true;
        break;
      }
      result.message = std::string("the commander ended the run: ") + to_string(out.termination) +
                       " in " + to_string(out.state) + " at t = " + std::to_string(sim.time()) +
                       " s";
      break;
    }
    if (!tracking && sim.time() > params.start_timeout + params.commander.hold_period) {
      result.message = "did not reach the reference's start " +
                       format_point(reference.waypoints.front()) + " within " +
                       std::to_string(params.start_timeout) + " s (EE at " +
                       format_point(sim.ee()) + ")";
      break;
    }
  }
  if (!finished && result.message.empty()) result.message = "the run timed out";
  sim.finish(wall_start);

  // Metrics over the tracking phase.
  std::vector<Eigen::Vector2d> actual, wanted;
  for (const PcrSimSample& s : result.log)
    if (s.state == PcrCommanderState::ReferenceTracking && track_start >= 0 && s.t >= track_start) {
      actual.push_back(s.ee);
      wanted.push_back(s.goal);
    }
  if (!actual.empty()) {
    result.rmse = tracking_rmse(actual, wanted);
    for (size_t i = 0; i < actual.size(); ++i)
      result.max_error = std::max(result.max_error, (actual[i] - wanted[i]).norm());
    result.path_length = polyline_length(actual);
    result.duration = (actual.size() - 1) / params.log_rate;
  }
  result.ok = finished && result.plant_failures == 0;
  if (finished && result.plant_failures > 0)
    result.message = std::to_string(result.plant_failures) + " rod-model solves did not converge";
  return result;
}

PcrTrackResult run_pcr_repetition(const PcrModel& model, const PcrRepetitionTask& task,
                                  const PcrSimParameters& params) {
  if (task.repetitions < 1) throw Error("repetition task: repetitions must be >= 1");
  PcrReference single;
  single.name = "repeat";
  single.waypoints = {task.target, task.target};
  check_pcr_reference_reachable(model, single);
  PcrSimParameters p = params;
  p.commander.success_radius = task.success_radius;
  const Clock::time_point wall_start = Clock::now();
  Simulation sim(model, p);
  PcrTrackResult& result = sim.result();
  result.task = "repeat";
  result.repetitions = task.repetitions;
  const PcrArmVector home = PcrArmVector::Zero(model.num_arms());
  const long log_every = std::max(1L, std::lround(1.0 / (p.log_rate * p.control_period)));

  std::vector<std::vector<Eigen::Vector2d>> paths;
  for (int rep = 0; rep < task.repetitions; ++rep) {
    // Out: point tracking in task space.
    std::vector<Eigen::Vector2d> path;
    const double t0 = sim.time();
    bool reached = false;
    PcrUserCommand command = PcrUserCommand::StartManualTask;
    long k = 0;
    while (sim.time() - t0 < p.start_timeout) {
      const PcrCommanderOutput& out = sim.step(command, task.target, home, false);
      command = PcrUserCommand::None;
      if (k++ % log_every == 0) path.push_back(sim.ee());
      if (out.terminated) {
        reached = out.termination == PcrTermination::Success;
        if (!reached)
          result.message =
              "repetition " + std::to_string(rep + 1) + " ended " + to_string(out.termination);
        break;
      }
    }
    path.push_back(sim.ee());
    if (!reached) {
      if (result.message.empty())
        result.message = "repetition " + std::to_string(rep + 1) + " did not reach " +
                         format_point(task.target) + " within " + std::to_string(p.start_timeout) +
                         " s";
      break;
    }
    ++result.repetitions_succeeded;
    result.repetition_times.push_back(sim.time() - t0);
    paths.push_back(std::move(path));
    // Back: joint-space move home (the commander's MANUAL_TRACKING_JOINT), then READY.
    command = PcrUserCommand::StartManualJoint;
    const double t1 = sim.time();
    bool home_reached = false;
    while (sim.time() - t1 < p.start_timeout) {
      const PcrCommanderOutput& out = sim.step(command, task.target, home, false);
      command = PcrUserCommand::None;
      if (out.terminated && out.termination == PcrTermination::Success) {
        home_reached = true;
        break;
      }
    }
    // Leave the joint move (user terminated: it has ended) and settle 0.5 s at home.
    sim.step(PcrUserCommand::Terminate, task.target, home, false);
    for (int i = 0; i < 500; ++i) sim.step(PcrUserCommand::None, task.target, home, false);
    if (!home_reached) {
      result.message = "repetition " + std::to_string(rep + 1) + " did not return home";
      break;
    }
  }
  sim.finish(wall_start);
  result.max_frechet = max_pairwise_frechet(paths);
  result.ok = result.repetitions_succeeded == task.repetitions && result.plant_failures == 0;
  if (result.repetitions_succeeded == task.repetitions && result.plant_failures > 0)
    result.message = std::to_string(result.plant_failures) + " rod-model solves did not converge";
  return result;
}

// --- CSV log
// --------------------------------------------------------------------------------------

void write_pcr_log_csv(const PcrTrackResult& result, const std::string& path) {
  {
    std::ostringstream out;
    const int n = result.log.empty() ? 0 : static_cast<int>(result.log.front().motor_angle.size());
    out << "t_s,state,motor_mode,goal_x_m,goal_y_m,ee_x_m,ee_y_m,ee_measured_x_m,ee_measured_y_m";
    for (int i = 0; i < n; ++i)
      out << ",q" << i << "_rad,qdot" << i << "_rad_s,current" << i << "_A,setpoint_q" << i
          << "_rad,setpoint_qdot" << i << "_rad_s,tension" << i << "_N";
    out << "\n";
    char buf[64];
    auto num = [&](double v) {
      std::snprintf(buf, sizeof buf, "%.9g", v);
      return buf;
    };
    for (const PcrSimSample& s : result.log) {
      out << num(s.t) << "," << to_string(s.state) << "," << to_string(s.motor_mode);
      for (double v :
           {s.goal.x(), s.goal.y(), s.ee.x(), s.ee.y(), s.ee_measured.x(), s.ee_measured.y()})
        out << "," << num(v);
      for (int i = 0; i < n; ++i)
        for (double v : {s.motor_angle[i], s.motor_velocity[i], s.current[i],
                         s.setpoint_position[i], s.setpoint_velocity[i], s.tendon_tension[i]})
          out << "," << num(v);
      out << "\n";
    }
    write_file_atomically(path, out.str());
  }
}

}  // namespace trajcal
