#pragma once
// Constant-curvature (CC) model of a planar parallel tendon-driven continuum robot (thesis
// §3.3, DESIGN.md "PCR constant-curvature model"). Immutable after construction (Model/Data
// split: nothing here keeps scratch state), every per-sample function allocates nothing.
//
// Conventions (SI):
//   - robot frame: the thesis's planar workspace frame [m];
//   - kappa_i [1/m], signed: kappa > 0 means arm i turns counter-clockwise from its base to its
//     tip (its tangent angle grows along the arm). The chord, and so the end-effector position,
//     depends on |kappa| only; the sign is the bend side (which way the arm bulges);
//   - motor angle q_i [rad] at the motor shaft (before the gearbox): q = kappa G l l_t / r_m;
//     tendon displacement dl = l l_t kappa [m] (Eq. 1, positive solution).
//   - each arm is pinned at its base O_i and at the end effector: its base tangent angle follows
//     from the chord direction, it is not a joint variable.
//   - the end effector lies on the "workspace side": to the left of the directed line O_1 -> O_2
//     (for the bundled presets, above the bases). Forward kinematics always returns that
//     branch of the circle intersection, so it is continuous along any motion.
#include <Eigen/Core>
#include <vector>

#include "problems/pcr_params.hpp"

namespace trajcal {

constexpr int kMaxPcrArms = 4;
// Per-arm vectors: dynamic size (num_arms) with fixed capacity, so they never allocate.
using PcrArmVector = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxPcrArms, 1>;
using PcrEeJacobian = Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxPcrArms>;

// Chord of a CC arc of length l: c(kappa) = 2 sin(l kappa / 2) / kappa (c(0) = l; a series is
// used near 0). Even in kappa, decreasing in |kappa| on l|kappa| in [0, 2 pi).
double cc_chord(double arm_length, double kappa);
// dc/dkappa (odd in kappa, 0 at kappa = 0).
double cc_chord_derivative(double arm_length, double kappa);
// h(kappa, d) = c(kappa)/l - d/l (thesis Eq. 3); d = |O_ee - O_i|.
double cc_h(double arm_length, double kappa, double distance);
// dh/dkappa = cos(kappa l / 2)/kappa - 2 sin(kappa l / 2)/(l kappa^2) (-> -l^2 kappa/12 -> 0 as
// kappa -> 0: the differential CC controller's singularity at straight arms).
double cc_dh_dkappa(double arm_length, double kappa);

enum class PcrReach {
  Ok,
  BeyondArmLength,  // |p - O_i| > l: an arm cannot stretch that far
  InsideExclusion,  // |p - O_i| < chord at max curvature: too close to the base
  NotFinite,
};
const char* to_string(PcrReach reach);

enum class PcrFkStatus {
  Ok,
  CurvatureOutOfRange,  // |kappa| > max_curvature, or not finite
  NoIntersection,       // the chord circles of the arms do not meet
  Inconsistent,         // more than two arms: the chord circles do not share one point (> 1e-9 m)
};
const char* to_string(PcrFkStatus status);

class PcrModel {
 public:
  // Validates the parameters (throws trajcal::Error naming the field); at most kMaxPcrArms,
  // bases 0 and 1 distinct and at most two arm lengths apart (the straight arms must meet).
  explicit PcrModel(PcrParameters params);

  const PcrParameters& params() const { return params_; }
  int num_arms() const { return params_.num_arms(); }
  double arm_length() const { return params_.arm_length; }
  const Eigen::Vector2d& base(int arm) const { return params_.bases[arm]; }

  // EI = E w t^3 / 12 [N m^2] of the beam cross-section.
  double bending_stiffness() const;

  // Tendon / motor model (Eqs. 1-2), nominal: the same map for every arm, no offset or band.
  double motor_angle(double kappa) const;      // q [rad]
  double curvature(double motor_angle) const;  // kappa [1/m]
  // Arm `arm`'s map with the robot file's tendon calibration (PcrTendonCalibration; the nominal
  // map without one). Inside the slack band every reading gives kappa = 0; motor_angle(arm, 0)
  // is the band's centre (the zero offset).
  double motor_angle(int arm, double kappa) const;
  double curvature(int arm, double motor_angle) const;
  double tendon_displacement(double kappa) const;  // dl [m]
  double max_motor_angle() const;                  // q at max_curvature

  // Reachability of a point by arm `arm`: exclusion radius <= |p - O_i| <= l, both ends with a
  // tolerance of 1e-12 l (straight arms, |p - O_i| = l, are reachable: kappa = 0).
  PcrReach reach(int arm, const Eigen::Vector2d& p) const;
  // All arms; on failure *failing_arm (if given) names the first arm that cannot reach p.
  PcrReach reach_all(const Eigen::Vector2d& p, int* failing_arm = nullptr) const;

  // Curvature magnitude |kappa| whose chord is `distance` (closed form is not available: a
  // safeguarded Newton iteration on c(k) = d, k in [0, max_curvature]). NaN when unreachable
  // (outside the interval of reach(); 0 for d >= l, max_curvature for d <= exclusion radius).
  double curvature_for_distance(double distance) const;

  // Forward kinematics: curvatures -> chord lengths -> end effector by circle intersection
  // (workspace-side branch; least squares over all arms beyond two). kappa.size() must be
  // num_arms() (else CurvatureOutOfRange). With Inconsistent, *ee is the least-squares point.
  PcrFkStatus forward(const PcrArmVector& kappa, Eigen::Vector2d* ee) const;
  // From motor readings through curvature(arm, q) (the calibrated map when there is one).
  PcrFkStatus forward_from_motor(const PcrArmVector& motor_angles, Eigen::Vector2d* ee) const;
  // d O_ee / d kappa (2 x num_arms) at a configuration where forward() is Ok; false when the
  // intersection is degenerate (chord circles tangent) or a curvature is out of range.
  bool ee_jacobian(const PcrArmVector& kappa, PcrEeJacobian* jacobian) const;

  // Arm shape: base tangent angle [rad] of arm `arm` with curvature kappa ending at ee, and
  // the point at arc length s in [0, l] (exact arc; straight line at kappa = 0).
  double base_angle(int arm, double kappa, const Eigen::Vector2d& ee) const;
  Eigen::Vector2d arm_point(int arm, double kappa, double base_angle, double s) const;
  // `samples` >= 2 points from base to tip (allocates: for output, not for loops).
  std::vector<Eigen::Vector2d> arm_shape(int arm, double kappa, const Eigen::Vector2d& ee,
                                         int samples) const;

  // Home: every arm straight (kappa = 0, motor angles 0). Beyond two arms, the least-squares
  // point when the straight arms do not meet in one point.
  Eigen::Vector2d home() const;
  // Default bend sides (+1 / -1 per arm): arms bulge outward, away from the other arms
  // (arm 0, the leftmost base along O_1 -> O_2, turns clockwise: -1; the last turns +1).
  PcrArmVector default_bend_signs() const;

 private:
  PcrParameters params_;
};

}  // namespace trajcal
