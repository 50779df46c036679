#pragma once
// Parameters of a planar parallel tendon-driven continuum robot (thesis, DESIGN.md "pcr").
// Only the parameter set and its loader live here; the CC model comes with the PCR issue.
#include <Eigen/Core>
#include <string>
#include <vector>

namespace trajcal {

struct PcrBeam {
  std::string material = "1095 spring steel";
  double thickness = 0.000508;    // m (0.020 in)
  double width = 0.01905;         // m (0.75 in)
  double youngs_modulus = 200e9;  // Pa
};

// Per-arm corrections of the motor-reading -> curvature map, as `trajcal calibrate tendons`
// identifies them (calibration/tendon_calibration.hpp). Arm i's reading q_i [rad] maps to
//   kappa_i = dz(r_m (q_i - zero_offset_i) / (G ratio_i), deadband_i / 2) / (l l_t)
// with dz(x, h) = x - h sign(x) for |x| > h, else 0 (the slack band around straight). Each
// vector is empty (nominal: ratio 1, offset 0 rad, no band) or has one entry per arm.
struct PcrTendonCalibration {
  std::vector<double> ratio;        // effective (l_t / r_m)_i over the file's [1]
  std::vector<double> zero_offset;  // reading at straight arm [rad]
  std::vector<double> deadband;     // total width of the slack band, as tendon length [m]
  bool empty() const { return ratio.empty() && zero_offset.empty() && deadband.empty(); }
};

struct PcrParameters {
  std::string name = "pcr";
  double arm_length = 0.80;            // l [m]
  std::vector<Eigen::Vector2d> bases;  // O_i in the robot frame [m]
  double tendon_offset = 0.011;        // l_t [m]
  double gear_ratio = 64.0;            // G
  double spindle_radius = 0.011;       // r_m [m]
  double max_curvature = 7.39;         // [1/m]
  PcrBeam beam;
  PcrTendonCalibration
      tendon_calibration;  // used by PcrModel::motor_angle(arm, .) / curvature(arm, .)

  int num_arms() const { return static_cast<int>(bases.size()); }
  // Motor angle [rad] per unit curvature [1/m]: q = kappa * G * l * l_t / r_m.
  double motor_angle_per_curvature() const {
    return gear_ratio * arm_length * tendon_offset / spindle_radius;
  }
  // Smallest reachable base distance: the chord at maximal curvature [m].
  double exclusion_radius() const;
  // Throws trajcal::Error naming the bad field.
  void validate(const std::string& source) const;
};

}  // namespace trajcal
