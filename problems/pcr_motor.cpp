#include "problems/pcr_motor.hpp"

#include <algorithm>
#include <string>

#include "problems/error.hpp"

namespace trajcal {

namespace {

void require(bool ok, const char* field, const char* what, double value) {
  if (!ok)
    throw Error(std::string("pcr motor: ") + field + " must be " + what + " (got " +
                std::to_string(value) + ")");
}

}  // namespace

void PcrMotorParameters::validate() const {
  auto finite = [](double v) { return std::isfinite(v); };
  require(finite(torque_constant) && torque_constant > 0, "torque_constant", "positive",
          torque_constant);
  require(finite(rotor_inertia) && rotor_inertia > 0, "rotor_inertia", "positive", rotor_inertia);
  require(finite(viscous_friction) && viscous_friction >= 0, "viscous_friction", "non-negative",
          viscous_friction);
  require(finite(coulomb_friction) && coulomb_friction >= 0, "coulomb_friction", "non-negative",
          coulomb_friction);
  require(finite(coulomb_velocity) && coulomb_velocity > 0, "coulomb_velocity", "positive",
          coulomb_velocity);
  require(finite(gear_ratio) && gear_ratio > 0, "gear_ratio", "positive", gear_ratio);
  require(finite(gearbox_efficiency) && gearbox_efficiency > 0 && gearbox_efficiency <= 1,
          "gearbox_efficiency", "in (0, 1]", gearbox_efficiency);
  require(finite(spindle_radius) && spindle_radius > 0, "spindle_radius", "positive",
          spindle_radius);
  require(finite(current_limit) && current_limit > 0, "current_limit", "positive", current_limit);
  require(encoder_counts_per_rev >= 0, "encoder_counts_per_rev", "non-negative",
          encoder_counts_per_rev);
  require(finite(tendon_deadband) && tendon_deadband >= 0, "tendon_deadband", "non-negative",
          tendon_deadband);
  require(finite(max_substep) && max_substep > 0, "max_substep", "positive", max_substep);
}

PcrMotorParameters pcr_motor_parameters(const PcrParameters& pcr) {
  PcrMotorParameters p;
  p.gear_ratio = pcr.gear_ratio;
  p.spindle_radius = pcr.spindle_radius;
  return p;
}

double PlayOperator::update(double input) {
  input_ = input;
  if (input - output_ > half_width_) {
    output_ = input - half_width_;
  } else if (input - output_ < -half_width_) {
    output_ = input + half_width_;
  }
  return output_;
}

PcrMotorPlant::PcrMotorPlant(PcrMotorParameters params, double initial_angle)
    : params_(params), play_(params.tendon_deadband) {
  params_.validate();
  if (!std::isfinite(initial_angle)) throw Error("pcr motor: initial angle is not finite");
  reset(initial_angle);
}

void PcrMotorPlant::reset(double angle, double velocity) {
  q_ = angle;
  v_ = velocity;
  current_ = 0.0;
  play_.reset(params_.spindle_radius * angle / params_.gear_ratio);
}

double PcrMotorPlant::acceleration(double v, double current, double load) const {
  const PcrMotorParameters& p = params_;
  const double torque = p.torque_constant * current - p.viscous_friction * v -
                        p.coulomb_friction * std::tanh(v / p.coulomb_velocity) -
                        load / (p.gear_ratio * p.gearbox_efficiency);
  return torque / p.rotor_inertia;
}

void PcrMotorPlant::step(double current_command, double load_torque_at_spindle, double dt) {
  if (!(dt > 0.0)) return;
  const double limit = params_.current_limit;
  current_ = std::isfinite(current_command) ? std::clamp(current_command, -limit, limit) : 0.0;
  const int substeps = std::max(1, static_cast<int>(std::ceil(dt / params_.max_substep - 1e-9)));
  const double h = dt / substeps;
  const double i = current_, load = load_torque_at_spindle;
  for (int k = 0; k < substeps; ++k) {
    const double k1q = v_, k1v = acceleration(v_, i, load);
    const double v2 = v_ + 0.5 * h * k1v;
    const double k2q = v2, k2v = acceleration(v2, i, load);
    const double v3 = v_ + 0.5 * h * k2v;
    const double k3q = v3, k3v = acceleration(v3, i, load);
    const double v4 = v_ + h * k3v;
    const double k4q = v4, k4v = acceleration(v4, i, load);
    q_ += h / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q);
    v_ += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
  }
  play_.update(params_.spindle_radius * q_ / params_.gear_ratio);
}

double PcrMotorPlant::measured_position() const {
  if (params_.encoder_counts_per_rev <= 0) return q_;
  const double resolution = pcr_units::rev_to_rad / params_.encoder_counts_per_rev;
  return std::round(q_ / resolution) * resolution;
}

double PcrMotorPlant::tendon_displacement() const {
  if (params_.tendon_slack == PcrMotorParameters::TendonSlack::Play) return play_.output();
  const double x = params_.spindle_radius * q_ / params_.gear_ratio;
  const double h = 0.5 * params_.tendon_deadband;
  return x > h ? x - h : (x < -h ? x + h : 0.0);
}

bool PcrMotorPlant::tendon_engaged() const {
  if (params_.tendon_slack == PcrMotorParameters::TendonSlack::Play) return play_.engaged();
  return params_.tendon_deadband == 0.0 ||
         std::abs(params_.spindle_radius * q_ / params_.gear_ratio) > 0.5 * params_.tendon_deadband;
}

double PcrMotorPlant::effective_motor_angle() const {
  return tendon_displacement() * params_.gear_ratio / params_.spindle_radius;
}

}  // namespace trajcal
