#pragma once
// Closed-loop simulation of the planar parallel continuum robot at 1 kHz: the thesis's system
// controller (commander state machine, robot controller, per-motor current loop; thesis §3.2)
// running against a simulated robot — the motor/gearbox plants (problems/pcr_motor.hpp), the
// tendons with their slack dead-band, and the quasi-static Kirchhoff-rod model of the arms
// (solvers/pcr_rod.hpp) with optional end-effector friction against the table — observed by a
// simulated tracker (the thesis's NDI Aurora: a slower rate, noise, dropouts).
//
// Robot controllers: the thesis's differential CC (Eqs. 4-7) and prismatic PID (Eqs. 8-9)
// (planners/pcr_control.hpp), and ours, PcrModelBasedController: rod-model inverse
// kinematics as feed-forward (motor position set points with their rates) plus an integral
// correction of the task-space error measured by the tracker.
//
// One tick, in this order: tracker sample -> commander -> robot controller -> motor current
// loops -> motor plants (load = tendon tension of the last equilibrium) -> rod equilibrium at
// the effective (post-dead-band) motor angles. Units SI; time in s.
#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "planners/pcr_control.hpp"
#include "planners/pcr_reference.hpp"
#include "problems/pcr_model.hpp"
#include "problems/pcr_motor.hpp"
#include "solvers/pcr_rod.hpp"

namespace trajcal {

// --- Our model-based controller ---------------------------------------------------------------

struct PcrModelBasedParameters {
  // Task-space correction of the rod-IK target from the tracker's error e = goal - ee:
  // target = goal + kp e + ki int e dt (the integral removes friction and model error).
  double kp = 0.0;
  double ki = 6.0;                 // [1/s]
  double integral_limit = 0.03;    // |ki int e| <= limit [m]
  double max_target_speed = 0.25;  // the commanded target moves at most this fast [m/s]
  // Compensation of a known tendon dead-band [m] (0 = none): the motor set point is pushed
  // out by half the width on the side of the arm's bend.
  double deadband_compensation = 0.0;
  PcrRodOptions rod = [] {
    PcrRodOptions o;
    o.integrator = PcrRodOptions::Integrator::FixedStep;
    o.fixed_steps = 40;
    o.residual_tol = 1e-9;
    return o;
  }();
  PcrRodLoads assumed_loads;  // a known constant EE load the controller's model includes
  // Friction feed-forward: the EE friction mu N [N] the controller expects (from calibration;
  // < 0: use the simulated plant's value, 0: none). The IK then includes the friction force
  // opposing the target's motion, -mu N v / sqrt(|v|^2 + friction_speed^2).
  double friction_force = -1.0;
  double friction_speed = 0.01;  // [m/s]
};

struct PcrModelBasedResult {
  PcrArmVector position;                             // motor position set points [rad]
  PcrArmVector velocity;                             // their rates [rad/s]
  Eigen::Vector2d target = Eigen::Vector2d::Zero();  // the corrected, rate-limited IK target [m]
  bool ik_failed = false;  // this tick's rod IK failed: the previous set points are held
  double ik_time_us = 0.0;
};

class PcrModelBasedController {
 public:
  PcrModelBasedController(const PcrModel& model, PcrModelBasedParameters params = {});

  // Start from the robot's current state (motor angles, EE estimate).
  void reset(const PcrArmVector& motor_angles, const Eigen::Vector2d& ee);
  // ee: latest tracker reading; new_reading: it arrived on this tick (the integral only
  // advances on new readings); goal [m]; dt [s].
  const PcrModelBasedResult& update(const Eigen::Vector2d& ee, bool new_reading,
                                    const Eigen::Vector2d& goal, double dt);
  const PcrModelBasedResult& result() const { return result_; }
  const PcrModelBasedParameters& params() const { return params_; }

 private:
  const PcrModel& model_;
  PcrModelBasedParameters params_;
  PcrRodModel rod_;
  PcrModelBasedResult result_;
  Eigen::Vector2d integral_ = Eigen::Vector2d::Zero();
  Eigen::Vector2d target_ = Eigen::Vector2d::Zero();
  Eigen::Vector2d target_velocity_ = Eigen::Vector2d::Zero();
  double time_since_reading_ = 0.0;
  bool initialised_ = false;
};

// --- Simulation ---------------------------------------------------------------------------------

enum class PcrControllerKind { DifferentialCc, PrismaticPid, ModelBased };
// "cc", "pid", "model".
const char* to_string(PcrControllerKind kind);
PcrControllerKind parse_pcr_controller(const std::string& name);  // throws trajcal::Error

struct PcrTrackerParameters {
  double rate = 40.0;                // samples per second (NDI Aurora: up to 40 Hz)
  double noise = 0.0005;             // standard deviation per axis [m] (Aurora: ~0.5 mm RMS)
  double dropout_probability = 0.0;  // a sample is reported Missing with this probability
  std::uint64_t seed = 1;
};

struct PcrPlantParameters {
  PcrMotorParameters motor;  // gear ratio and spindle radius are taken from the robot
  // Coulomb friction of the EE puck on the table, mu N [N] (0 = none): ~20 g at mu ~ 0.25. Keep
  // it near or below EI / l^2 (0.065 N for pcr): beyond, the loaded arms have several
  // equilibria (buckled branches) and the quasi-static model may jump between them.
  double friction_force = 0.05;
  double tendon_deadband = 0.0;  // total width of the tendons' slack band [m]
  PcrRodOptions rod = [] {
    PcrRodOptions o;
    o.integrator = PcrRodOptions::Integrator::FixedStep;
    o.fixed_steps = 100;
    o.residual_tol = 1e-10;
    o.friction_eps = 2e-3;
    return o;
  }();
};

struct PcrSimParameters {
  double control_period = 1e-3;  // [s] (1 kHz)
  PcrControllerKind controller = PcrControllerKind::PrismaticPid;
  DifferentialCcParameters cc;
  PrismaticPidParameters pid;
  PcrModelBasedParameters model;
  PcrMotorControllerParameters motor_control;
  PcrCommanderParameters commander = [] {
    PcrCommanderParameters c;
    c.hold_period = 1.0;  // the thesis's hold gave time to set up video; 1 s suffices here
    return c;
  }();
  PcrPlantParameters plant;
  PcrTrackerParameters tracker;
  double log_rate = 100.0;      // log samples per second (the thesis logs motors at 100 Hz)
  double start_timeout = 30.0;  // reaching the start of a reference / a point goal [s]
};

// The thesis's system controller without the robot (thesis §3.2): per control period the
// commander (Tables 3 and 5), the robot controller of its state (differential CC, prismatic PID
// or the model-based one, Velocity / Position motor set points) and the per-motor current loops
// (Table 2). Shared by the simulator below and the PCR executor on the ODRI boards
// (hardware/pcr_executor.hpp), so both run exactly the same control. Uses params.controller,
// cc, pid, model (friction_force < 0: params.plant.friction_force), motor_control and
// commander. Allocation-free per tick.
class PcrSystemController {
 public:
  PcrSystemController(const PcrModel& model, const PcrSimParameters& params);

  // in.ee: the latest tracker reading (held between readings; in.tracker == Valid marks a new
  // one); in.motor_angles: measured [rad]; measured_velocity [rad/s] per motor; dt [s].
  // Returns the commander's output; currents() then holds the motor current commands [A].
  const PcrCommanderOutput& tick(const PcrCommanderInput& in, const PcrArmVector& measured_velocity,
                                 double dt);

  const PcrArmVector& currents() const { return currents_; }
  const PcrArmVector& setpoint_position() const { return setpoint_position_; }  // [rad]
  const PcrArmVector& setpoint_velocity() const { return setpoint_velocity_; }  // [rad/s]
  PcrMotorMode motor_mode() const { return motor_mode_; }
  const PcrCommander& commander() const { return commander_; }
  PcrControllerKind controller() const { return controller_; }
  double controller_update_us() const;  // mean robot-controller update (TaskSpace ticks)

 private:
  const PcrModel& model_;
  PcrControllerKind controller_;
  double max_joint_speed_;
  int n_;
  DifferentialCcController cc_;
  PrismaticPidController pid_;
  std::unique_ptr<PcrModelBasedController> model_control_;
  PcrCommander commander_;
  std::vector<PcrMotorController> motor_control_;
  PcrArmVector setpoint_position_, setpoint_velocity_, joint_ramp_, currents_;
  PcrMotorMode motor_mode_ = PcrMotorMode::Off;
  PcrRobotControl last_control_ = PcrRobotControl::None;
  double controller_us_ = 0.0;
  long controller_calls_ = 0;
};

// One logged instant.
struct PcrSimSample {
  double t = 0.0;
  Eigen::Vector2d goal = Eigen::Vector2d::Zero();
  Eigen::Vector2d ee = Eigen::Vector2d::Zero();           // true (simulated) EE [m]
  Eigen::Vector2d ee_measured = Eigen::Vector2d::Zero();  // last tracker reading [m]
  PcrArmVector motor_angle, motor_velocity, current;      // [rad], [rad/s], [A]
  PcrArmVector setpoint_position, setpoint_velocity;      // motor set points [rad], [rad/s]
  PcrArmVector tendon_tension;                            // [N]
  PcrCommanderState state = PcrCommanderState::Ready;
  PcrMotorMode motor_mode = PcrMotorMode::Off;
};

struct PcrTrackResult {
  bool ok = false;      // the task ran to its end (every phase reached); see message
  std::string message;  // why not
  std::string task;     // reference name or "repeat"
  PcrControllerKind controller = PcrControllerKind::PrismaticPid;
  // Trajectories: the tracking phase only (REFERENCE_TRACKING).
  double duration = 0.0;          // [s]
  double path_length = 0.0;       // EE path travelled [m]
  double reference_length = 0.0;  // [m]
  double rmse = 0.0;              // |EE(t) - reference(t)| over the log samples [m]
  double max_error = 0.0;         // [m]
  // Repetition task.
  int repetitions = 0, repetitions_succeeded = 0;
  double max_frechet = 0.0;              // between the repeated home -> target paths [m]
  std::vector<double> repetition_times;  // [s] to success
  // Cost.
  double controller_update_us = 0.0;  // mean robot-controller update (the thesis's figure)
  double plant_solve_us = 0.0;        // mean rod equilibrium solve of the simulated robot
  int plant_failures = 0;             // rod solves that did not converge (held the last state)
  long ticks = 0;
  double wall_time_s = 0.0;
  std::vector<PcrTransition> transitions;  // the commander's
  std::vector<PcrSimSample> log;           // at log_rate over the whole run
};

// Runs a reference trajectory: from home, REFERENCE_STARTING to its first point, HOLDING,
// REFERENCE_TRACKING until it is finished. Throws trajcal::Error when a waypoint is out of
// reach (naming the waypoint, the arm and why) — nothing is clipped.
PcrTrackResult run_pcr_reference(const PcrModel& model, const PcrReference& reference,
                                 const PcrSimParameters& params);
// The repetition task: home -> target by point tracking (success within the commander's
// radius), then RECOVER to home, `repetitions` times; max pairwise Fréchet distance of the
// paths. Each repetition sees fresh tracker noise.
PcrTrackResult run_pcr_repetition(const PcrModel& model, const PcrRepetitionTask& task,
                                  const PcrSimParameters& params);

// Every waypoint reachable by every arm, else trajcal::Error naming the first bad one.
void check_pcr_reference_reachable(const PcrModel& model, const PcrReference& reference);

// CSV log of a run (one row per sample; header names every column with its unit), written
// to a temporary file and renamed.
void write_pcr_log_csv(const PcrTrackResult& result, const std::string& path);

}  // namespace trajcal
