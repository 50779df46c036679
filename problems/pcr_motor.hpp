#pragma once
// Plant of one PCR motor unit (thesis §3.1, Fig. 7; DESIGN.md "CAN"): a brushless motor with an
// ideal current loop (the ODRI micro-driver's FOC), a gearbox of ratio G and a spindle of radius
// r_m winding the tendon, plus encoder quantisation and the tendon's slack dead-band (backlash).
// Used by the simulator and by the simulated CAN drives.
//
// Units: SI throughout (rad, rad/s, A, N m, m, s). The ODRI board speaks motor revolutions and
// 10^3 rev/min (krpm); `pcr_units` holds the named conversions, applied once where thesis
// values in board units enter (planners/pcr_control.hpp).
//
// Sign conventions:
//   - motor angle q [rad] at the motor shaft (before the gearbox), 0 at home (arms straight);
//     the spindle turns q / G and winds r_m q / G of tendon (problems/pcr_model.hpp);
//   - load_torque_at_spindle [N m] is the torque the tendon applies to the spindle, positive
//     when it opposes positive motor rotation: at rest it is held by k_t i = load / (G eta).
#include <cmath>

#include "problems/pcr_params.hpp"

namespace trajcal {

namespace pcr_units {
inline constexpr double pi = 3.14159265358979323846;
inline constexpr double rev_to_rad = 2.0 * pi;                         // [rad / rev]
inline constexpr double krpm_to_rad_per_s = 1000.0 * 2.0 * pi / 60.0;  // [(rad/s) / krpm]
}  // namespace pcr_units

struct PcrMotorParameters {
  double torque_constant = 0.025;     // k_t [N m / A] (T-Motor Antigravity-class, ODRI)
  double rotor_inertia = 1e-5;        // J [kg m^2], motor side, gearbox input included
  double viscous_friction = 1e-5;     // b [N m s / rad], motor side
  double coulomb_friction = 2e-4;     // tau_c [N m], motor side: tau_c tanh(v / v_eps)
  double coulomb_velocity = 0.05;     // v_eps [rad/s] of the tanh smoothing
  double gear_ratio = 64.0;           // G
  double gearbox_efficiency = 1.0;    // eta in (0, 1]: the load reaches the motor as load/(G eta)
  double spindle_radius = 0.011;      // r_m [m]
  double current_limit = 2.5;         // |i| <= limit [A]
  int encoder_counts_per_rev = 4096;  // measured position resolution; 0 = exact
  double tendon_deadband = 0.0;       // total width of the tendon slack band [m]; 0 = none
  // How the slack shows: DeadZone — the elastic arm keeps the tendon on its bent side taut, so
  // the slack is a band around straight where neither tendon pulls (tendon displacement
  // dz(r_m q / G, w/2)); Play — backlash with memory (the PlayOperator below), for
  // transmissions whose load does not pull back.
  enum class TendonSlack { DeadZone, Play };
  TendonSlack tendon_slack = TendonSlack::DeadZone;
  double max_substep = 2.5e-4;  // RK4 substep bound [s]

  // Throws trajcal::Error naming the bad field.
  void validate() const;
};

// Defaults with the robot's G and r_m.
PcrMotorParameters pcr_motor_parameters(const PcrParameters& pcr);

// Play (backlash) operator of total width w: the output stays put while the input moves
// inside [y - w/2, y + w/2] and is dragged along at the edge beyond it. Stateful; starts
// centred (output == input).
class PlayOperator {
 public:
  explicit PlayOperator(double width = 0.0, double initial = 0.0)
      : half_width_(0.5 * width), input_(initial), output_(initial) {}
  double update(double input);
  void reset(double value) { input_ = output_ = value; }
  double output() const { return output_; }
  // True when the input sits at an edge of the band (the tendon is taut: it follows and can
  // carry load), false strictly inside it. Always true for width 0.
  bool engaged() const { return std::abs(input_ - output_) >= half_width_ * (1.0 - 1e-9); }
  double width() const { return 2.0 * half_width_; }

 private:
  double half_width_;
  double input_, output_;
};

class PcrMotorPlant {
 public:
  // Throws trajcal::Error for invalid parameters. Starts at rest at `initial_angle` [rad] with
  // the tendon play centred there.
  explicit PcrMotorPlant(PcrMotorParameters params = {}, double initial_angle = 0.0);

  const PcrMotorParameters& params() const { return params_; }

  // Advances by dt [s] with the current command [A] (clamped to +-current_limit; the current
  // loop is ideal) and the tendon's load torque at the spindle [N m] held constant over the
  // step: J q'' = k_t i - b q' - tau_c tanh(q' / v_eps) - load / (G eta). RK4 with
  // ceil(dt / max_substep) substeps; then the tendon play is updated. Allocation-free.
  void step(double current_command, double load_torque_at_spindle, double dt);

  // Rest at `angle` [rad] with velocity [rad/s]; zero current; play centred.
  void reset(double angle = 0.0, double velocity = 0.0);

  double angle() const { return q_; }          // true motor angle q [rad]
  double velocity() const { return v_; }       // true motor velocity [rad/s]
  double current() const { return current_; }  // applied (clamped) current of the last step [A]
  double motor_torque() const { return params_.torque_constant * current_; }  // [N m]
  // Encoder reading: q rounded to the nearest count (2 pi / counts_per_rev) [rad].
  double measured_position() const;
  // Tendon displacement at the spindle after the slack: dz(r_m q / G) or play(r_m q / G) [m].
  double tendon_displacement() const;
  // The play output as a motor angle, G / r_m * tendon_displacement() [rad]: what the rod
  // model takes (without play it equals angle()).
  double effective_motor_angle() const;
  // False while the motor moves inside the tendon's dead-band (the tendon is slack).
  bool tendon_engaged() const;

 private:
  double acceleration(double v, double current, double load) const;

  PcrMotorParameters params_;
  double q_ = 0.0, v_ = 0.0, current_ = 0.0;
  PlayOperator play_;
};

}  // namespace trajcal
