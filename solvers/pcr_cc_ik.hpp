#pragma once
// Constant-curvature inverse kinematics of the planar parallel continuum robot (thesis §3.3.2,
// Eq. 3): for a target end-effector position, each arm's curvature is the root of
//   h(kappa_i) = 2 sin(l kappa_i / 2) / (l kappa_i) - |O_ee - O_i| / l = 0,
// solved for |kappa_i| in [0, max_curvature] with Ceres (the thesis used scipy's fsolve); the
// bend side (sign) is a separate choice. The arms are independent: one parameter per arm.
#include <Eigen/Core>
#include <string>

#include "problems/pcr_model.hpp"

namespace trajcal {

enum class PcrIkStatus {
  Success,         // every |h_i| <= tolerance
  Unreachable,     // the target is beyond an arm's length from its base
  TooCloseToBase,  // the target is inside an arm's exclusion radius (chord at max curvature)
  NotConverged,    // iteration limit reached with some |h_i| > tolerance; kappa is the best effort
  InvalidInput,    // non-finite target, or options of the wrong size / bad values; see message
};

const char* to_string(PcrIkStatus status);

struct PcrIkOptions {
  PcrArmVector bend_signs;   // +1 / -1 per arm; empty: model.default_bend_signs()
  PcrArmVector warm_start;   // curvatures [1/m] (their magnitudes are used); empty: none
  double tolerance = 1e-12;  // on |h_i| (dimensionless); the solve stops once all arms meet it
  int max_iterations = 50;   // Ceres iterations, all arms together
};

struct PcrIkResult {
  PcrIkStatus status = PcrIkStatus::InvalidInput;
  PcrArmVector kappa;         // signed curvatures [1/m]
  PcrArmVector motor_angles;  // q_i [rad]
  PcrArmVector residual;      // h_i at the solution
  int failing_arm = -1;       // Unreachable / TooCloseToBase / NotConverged: the (first) arm
  int iterations = 0;         // Ceres iterations (0 when every arm had a closed-form answer)
  double time_us = 0.0;
  std::string message;  // failures: names the arm, the distance and the limit

  bool success() const { return status == PcrIkStatus::Success; }
};

PcrIkResult solve_pcr_cc_ik(const PcrModel& model, const Eigen::Vector2d& target,
                            const PcrIkOptions& options = {});

}  // namespace trajcal
