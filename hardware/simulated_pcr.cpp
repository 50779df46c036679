#include "hardware/simulated_pcr.hpp"

#include <algorithm>
#include <cmath>

#include "problems/error.hpp"

namespace trajcal::can {

SimulatedPcrRobot::SimulatedPcrRobot(const PcrModel& model, const PcrSimParameters& control,
                                     const PcrSimulatedBusOptions& options, VirtualBus& bus)
    : model_(model),
      control_(control),
      options_(options),
      bus_(bus),
      endpoint_(bus.open_endpoint("pcr-boards")),
      rod_(model, control.plant.rod),
      rng_(control.tracker.seed) {
  const int n = model.num_arms();
  if (options_.initial_motor_angles.size() != 0 && options_.initial_motor_angles.size() != n)
    throw Error("simulated PCR: initial_motor_angles has " +
                std::to_string(options_.initial_motor_angles.size()) + " entries for " +
                std::to_string(n) + " arms");
  if (!(control_.tracker.rate > 0)) throw Error("simulated PCR: tracker rate must be > 0");
  sink_.endpoint = endpoint_.get();
  PcrMotorParameters motor = control_.plant.motor;
  motor.gear_ratio = model.params().gear_ratio;
  motor.spindle_radius = model.params().spindle_radius;
  motor.tendon_deadband = control_.plant.tendon_deadband;
  for (int k = 0; k < (n + 1) / 2; ++k) {
    SimulatedOdriBoardConfig c;
    c.id_offset = odri::board_id_offset(k);
    c.motor = motor;
    for (int m = 0; m < 2; ++m) {
      const int arm = 2 * k + m;
      c.initial_angle[m] = arm < n && options_.initial_motor_angles.size() == n
                               ? options_.initial_motor_angles[arm]
                               : 0.0;
    }
    boards_.push_back(std::make_unique<SimulatedOdriBoard>(c));
    if (k == options_.faults.board)
      boards_.back()->drop_output_from(options_.faults.drop_feedback_time);
  }
  effective_.setZero(n);
  tension_.setZero(n);
  for (int i = 0; i < n; ++i)
    effective_[i] = std::clamp(boards_[i / 2]->motor(i % 2).effective_motor_angle(),
                               -model_.max_motor_angle(), model_.max_motor_angle());
  const PcrRodResult r = rod_.solve(effective_, PcrRodLoads{});
  if (!r.success()) throw Error("simulated PCR: the rod model fails at the start: " + r.message);
  ee_ = r.ee;
  for (int i = 0; i < n; ++i) tension_[i] = r.arms[i].tendon_tension;
}

double SimulatedPcrRobot::motor_load(int arm) const {
  return boards_[arm / 2]->motor(arm % 2).tendon_engaged()
             ? tension_[arm] * model_.params().spindle_radius
             : 0.0;
}

double SimulatedPcrRobot::motor_angle(int arm) const {
  return boards_[arm / 2]->motor(arm % 2).angle();
}

void SimulatedPcrRobot::step(double t, double dt) {
  const PcrSimulatedFaults& faults = options_.faults;
  if (t >= faults.bus_off_time && !bus_.bus_off()) bus_.set_bus_off(true);
  Frame in;
  while (endpoint_->receive(in, 0.0) == TransportStatus::Ok)
    for (auto& board : boards_) board->on_frame(in);
  if (t >= faults.board_error_time && !error_injected_ && faults.board >= 0 &&
      faults.board < boards()) {
    boards_[faults.board]->inject_error(faults.board_error);
    error_injected_ = true;
  }
  // The tendons load the motors with the tension of the last equilibrium (as pcr_sim does).
  const int n = model_.num_arms();
  for (int i = 0; i < n; ++i) boards_[i / 2]->set_load_torque(i % 2, motor_load(i));
  for (auto& board : boards_) board->step(t, dt, sink_);
  if (t >= faults.malformed_from) {
    Frame malformed;  // a position frame of board 0 with 3 bytes instead of 8
    malformed.id = odri::kPositionId;
    malformed.size = 3;
    endpoint_->send(malformed);
    Frame unknown;  // an id no ODRI board uses (another device on the bus)
    unknown.id = 0x7F0;
    unknown.size = 8;
    endpoint_->send(unknown);
  }
  // The arms at the motors' effective angles (after the tendon slack).
  for (int i = 0; i < n; ++i)
    effective_[i] = std::clamp(boards_[i / 2]->motor(i % 2).effective_motor_angle(),
                               -model_.max_motor_angle(), model_.max_motor_angle());
  if (t >= faults.ee_blocked_from) return;  // an obstacle holds the EE
  PcrRodLoads loads;
  if (control_.plant.friction_force > 0) {
    loads.friction_force = control_.plant.friction_force;
    loads.dt = dt;
    loads.previous_ee = ee_;
  }
  const PcrRodResult r = rod_.solve(effective_, loads);
  if (r.success()) {
    ee_ = r.ee;
    for (int i = 0; i < n; ++i) tension_[i] = r.arms[i].tendon_tension;
  } else {
    ++rod_failures_;
  }
}

PcrTrackerReading SimulatedPcrRobot::read(double t, Eigen::Vector2d& ee) {
  if (t + 1e-9 < next_tracker_sample_) return PcrTrackerReading::None;
  const double period = 1.0 / control_.tracker.rate;
  next_tracker_sample_ += period;
  if (next_tracker_sample_ < t) next_tracker_sample_ = t + period;
  if (t >= options_.faults.tracker_lost_from) return PcrTrackerReading::Missing;
  if (control_.tracker.dropout_probability > 0 &&
      std::uniform_real_distribution<double>(0.0, 1.0)(rng_) < control_.tracker.dropout_probability)
    return PcrTrackerReading::Missing;
  ee = ee_ + control_.tracker.noise * Eigen::Vector2d(normal_(rng_), normal_(rng_));
  return PcrTrackerReading::Valid;
}

}  // namespace trajcal::can
