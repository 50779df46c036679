// Constant-curvature model of the planar parallel continuum robot (see pcr_model.hpp).
#include "problems/pcr_model.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <string>
#include <utility>

#include "problems/error.hpp"

namespace trajcal {
namespace {

constexpr double kEps = std::numeric_limits<double>::epsilon();
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Below this |u| = |l kappa| / 2 the chord uses its Taylor series (sin(u)/u itself has no
// cancellation; the series only keeps u = 0 and subnormal u exact).
constexpr double kChordSeriesLimit = 5e-4;
// u cos u - sin u cancels like u^3 / 3: below |u| = 1 the derivative uses the series of
// g(u) = (sin u - u cos u) / u^3 (exact to ~1e-18 relative there); above it the closed form
// loses at most a few ulps.
constexpr double kDerivativeSeriesLimit = 1.0;

// g(u) = sum_{n >= 1} (-1)^(n+1) 2n / (2n+1)! u^(2n-2), as a polynomial in u^2.
double sin_minus_u_cos_over_u3(double u) {
  static constexpr double c[] = {1.0 / 3.0,
                                 -1.0 / 30.0,
                                 1.0 / 840.0,
                                 -1.0 / 45360.0,
                                 1.0 / 3991680.0,
                                 -1.0 / 518918400.0,
                                 1.0 / 93405312000.0,
                                 -1.0 / 22230464256000.0,
                                 1.0 / 6758061133824000.0};
  const double u2 = u * u;
  double g = 0.0;
  for (int i = 8; i >= 0; --i) g = g * u2 + c[i];
  return g;
}

// sin(u) for u = |l kappa| / 2 >= 0, accurate near u = pi too (the chord of an almost closed
// arc), where sin(fl(u)) would lose the rounding of l kappa times u / |tan u|: there sin u =
// sin(pi - u), with pi - u formed exactly from l kappa = p + e (fma) and pi = pi_hi + pi_lo.
double sin_half_turn(double l, double k) {
  const double p = l * k;
  const double u = 0.5 * p;
  if (!(u > 0.5 * M_PI && u < 2.0 * M_PI)) return std::sin(u);
  constexpr double kPiLo = 1.2246467991473532e-16;  // pi - M_PI
  const double ue = 0.5 * std::fma(l, k, -p);
  return std::sin((M_PI - u) + (kPiLo - ue));  // M_PI - u is exact (Sterbenz)
}

// Relative tolerance (of l) on the reachable distance interval [exclusion radius, l]: straight
// arms (home) put the end effector at l from the bases up to rounding.
constexpr double kReachTolerance = 1e-12;
// Relative tolerance on |kappa| <= max_curvature.
constexpr double kCurvatureTolerance = 1e-12;
// More than two arms: the largest chord residual || p - O_i | - c_i| of a consistent pose.
constexpr double kConsistencyTolerance = 1e-9;

Eigen::Vector2d left_normal(const Eigen::Vector2d& v) {
  return Eigen::Vector2d(-v.y(), v.x());
}

}  // namespace

double cc_chord(double arm_length, double kappa) {
  const double u = 0.5 * arm_length * kappa;
  if (std::abs(u) < kChordSeriesLimit) {
    const double u2 = u * u;
    return arm_length * (1.0 - u2 / 6.0 * (1.0 - u2 / 20.0 * (1.0 - u2 / 42.0)));
  }
  return arm_length * sin_half_turn(arm_length, std::abs(kappa)) / std::abs(u);
}

double cc_chord_derivative(double arm_length, double kappa) {
  const double l = arm_length;
  const double u = 0.5 * l * kappa;
  // dc/dkappa = (l^2 / 2) d/du [sin(u) / u] = -(l^2 / 2) u g(u).
  if (std::abs(u) < kDerivativeSeriesLimit) return -0.5 * l * l * u * sin_minus_u_cos_over_u3(u);
  const double a = std::abs(u);
  const double magnitude =
      0.5 * l * l * (a * std::cos(a) - sin_half_turn(l, std::abs(kappa))) / (a * a);
  return kappa < 0.0 ? -magnitude : magnitude;
}

double cc_h(double arm_length, double kappa, double distance) {
  return (cc_chord(arm_length, kappa) - distance) / arm_length;
}

double cc_dh_dkappa(double arm_length, double kappa) {
  return cc_chord_derivative(arm_length, kappa) / arm_length;
}

const char* to_string(PcrReach reach) {
  switch (reach) {
    case PcrReach::Ok: return "ok";
    case PcrReach::BeyondArmLength: return "beyond_arm_length";
    case PcrReach::InsideExclusion: return "inside_exclusion";
    case PcrReach::NotFinite: return "not_finite";
  }
  return "unknown";
}

const char* to_string(PcrFkStatus status) {
  switch (status) {
    case PcrFkStatus::Ok: return "ok";
    case PcrFkStatus::CurvatureOutOfRange: return "curvature_out_of_range";
    case PcrFkStatus::NoIntersection: return "no_intersection";
    case PcrFkStatus::Inconsistent: return "inconsistent";
  }
  return "unknown";
}

PcrModel::PcrModel(PcrParameters params) : params_(std::move(params)) {
  const std::string source = "pcr model '" + params_.name + "'";
  params_.validate(source);
  if (params_.num_arms() > kMaxPcrArms) {
    throw Error(source + ": pcr.bases has " + std::to_string(params_.num_arms()) +
                " arms, at most " + std::to_string(kMaxPcrArms) + " are supported");
  }
  const double separation = (params_.bases[1] - params_.bases[0]).norm();
  if (!(separation > 0.0)) throw Error(source + ": pcr.bases[0] and pcr.bases[1] coincide");
  if (separation > 2.0 * params_.arm_length) {
    std::ostringstream msg;
    msg << source << ": pcr.bases[0] and pcr.bases[1] are " << separation
        << " m apart, more than two arm lengths (2 x " << params_.arm_length
        << " m): the arms cannot meet";
    throw Error(msg.str());
  }
}

double PcrModel::bending_stiffness() const {
  const PcrBeam& b = params_.beam;
  return b.youngs_modulus * b.width * b.thickness * b.thickness * b.thickness / 12.0;
}

double PcrModel::motor_angle(double kappa) const {
  return kappa * params_.motor_angle_per_curvature();
}

double PcrModel::curvature(double motor_angle) const {
  return motor_angle / params_.motor_angle_per_curvature();
}

double PcrModel::motor_angle(int arm, double kappa) const {
  const PcrTendonCalibration& c = params_.tendon_calibration;
  if (c.empty()) return motor_angle(kappa);
  const double ratio = c.ratio.empty() ? 1.0 : c.ratio[arm];
  const double offset = c.zero_offset.empty() ? 0.0 : c.zero_offset[arm];
  const double half_band = c.deadband.empty() ? 0.0 : 0.5 * c.deadband[arm];
  // Tendon length wound past straight: the displacement plus half the band on its side.
  const double dl = tendon_displacement(kappa);
  const double wound = dl + (dl > 0 ? half_band : dl < 0 ? -half_band : 0.0);
  return offset + wound * params_.gear_ratio * ratio / params_.spindle_radius;
}

double PcrModel::curvature(int arm, double motor_angle) const {
  const PcrTendonCalibration& c = params_.tendon_calibration;
  if (c.empty()) return curvature(motor_angle);
  const double ratio = c.ratio.empty() ? 1.0 : c.ratio[arm];
  const double offset = c.zero_offset.empty() ? 0.0 : c.zero_offset[arm];
  const double half_band = c.deadband.empty() ? 0.0 : 0.5 * c.deadband[arm];
  const double wound =
      params_.spindle_radius * (motor_angle - offset) / (params_.gear_ratio * ratio);
  const double dl = std::abs(wound) > half_band ? wound - std::copysign(half_band, wound) : 0.0;
  return dl / (params_.arm_length * params_.tendon_offset);
}

double PcrModel::tendon_displacement(double kappa) const {
  return params_.arm_length * params_.tendon_offset * kappa;
}

double PcrModel::max_motor_angle() const {
  return motor_angle(params_.max_curvature);
}

PcrReach PcrModel::reach(int arm, const Eigen::Vector2d& p) const {
  if (!p.allFinite()) return PcrReach::NotFinite;
  const double d = (p - params_.bases[arm]).norm();
  const double tol = kReachTolerance * params_.arm_length;
  if (d > params_.arm_length + tol) return PcrReach::BeyondArmLength;
  if (d < params_.exclusion_radius() - tol) return PcrReach::InsideExclusion;
  return PcrReach::Ok;
}

PcrReach PcrModel::reach_all(const Eigen::Vector2d& p, int* failing_arm) const {
  for (int i = 0; i < num_arms(); ++i) {
    const PcrReach r = reach(i, p);
    if (r != PcrReach::Ok) {
      if (failing_arm) *failing_arm = i;
      return r;
    }
  }
  if (failing_arm) *failing_arm = -1;
  return PcrReach::Ok;
}

double PcrModel::curvature_for_distance(double distance) const {
  const double l = params_.arm_length, kmax = params_.max_curvature;
  const double tol = kReachTolerance * l;
  const double d_min = params_.exclusion_radius();
  if (!std::isfinite(distance) || distance > l + tol || distance < d_min - tol) return kNaN;
  if (distance >= l) return 0.0;
  if (distance <= d_min) return kmax;

  // f(k) = c(k) - d is decreasing on [0, kmax], f(0) > 0 > f(kmax).
  double lo = 0.0, hi = kmax;
  // Small-curvature inversion of c = l (1 - (l k)^2 / 24).
  double k = std::clamp(std::sqrt(24.0 * (1.0 - distance / l)) / l, 0.5 * kEps * kmax, kmax);
  for (int iter = 0; iter < 200; ++iter) {
    const double f = cc_chord(l, k) - distance;
    if (std::abs(f) <= 2.0 * kEps * l) return k;  // at the rounding level of c
    if (f > 0.0)
      lo = k;
    else
      hi = k;
    const double df = cc_chord_derivative(l, k);
    double next = df < 0.0 ? k - f / df : lo - 1.0;
    if (!(next > lo && next < hi)) next = 0.5 * (lo + hi);
    if (std::abs(next - k) <= 1e-15 * next || hi - lo <= 2.0 * kEps * hi) return next;
    k = next;
  }
  return k;
}

PcrFkStatus PcrModel::forward(const PcrArmVector& kappa, Eigen::Vector2d* ee) const {
  const int n = num_arms();
  const double l = params_.arm_length;
  const double kmax = params_.max_curvature * (1.0 + kCurvatureTolerance);
  if (kappa.size() != n) return PcrFkStatus::CurvatureOutOfRange;
  for (int i = 0; i < n; ++i)
    if (!(std::abs(kappa[i]) <= kmax)) return PcrFkStatus::CurvatureOutOfRange;

  // Circles |p - O_0| = c_0, |p - O_1| = c_1: p = O_0 + a e + h e_perp, h >= 0.
  const Eigen::Vector2d& o0 = params_.bases[0];
  const Eigen::Vector2d& o1 = params_.bases[1];
  const double c0 = cc_chord(l, kappa[0]), c1 = cc_chord(l, kappa[1]);
  const Eigen::Vector2d e = (o1 - o0).normalized();
  const double D = (o1 - o0).norm();
  const double a = 0.5 * ((c0 - c1) * (c0 + c1) / D + D);
  const double h2 = (c0 - a) * (c0 + a);
  if (h2 < -8.0 * kEps * c0 * c0) return PcrFkStatus::NoIntersection;
  Eigen::Vector2d p = o0 + a * e + std::sqrt(std::max(h2, 0.0)) * left_normal(e);

  if (n > 2) {
    // Gauss-Newton on r_i = |p - O_i| - c_i over all arms.
    for (int iter = 0; iter < 20; ++iter) {
      Eigen::Matrix2d JtJ = Eigen::Matrix2d::Zero();
      Eigen::Vector2d Jtr = Eigen::Vector2d::Zero();
      for (int i = 0; i < n; ++i) {
        const Eigen::Vector2d v = p - params_.bases[i];
        const double dist = v.norm();
        if (!(dist > 0.0)) continue;
        const Eigen::Vector2d g = v / dist;
        JtJ += g * g.transpose();
        Jtr += g * (dist - cc_chord(l, kappa[i]));
      }
      const double det = JtJ.determinant();
      if (!(std::abs(det) > 1e-14)) break;
      const Eigen::Vector2d step = -JtJ.inverse() * Jtr;
      p += step;
      if (step.norm() <= 1e-15 * (1.0 + p.norm())) break;
    }
    if (ee) *ee = p;
    for (int i = 0; i < n; ++i) {
      const double r = (p - params_.bases[i]).norm() - cc_chord(l, kappa[i]);
      if (!(std::abs(r) <= kConsistencyTolerance)) return PcrFkStatus::Inconsistent;
    }
    return PcrFkStatus::Ok;
  }
  if (ee) *ee = p;
  return PcrFkStatus::Ok;
}

PcrFkStatus PcrModel::forward_from_motor(const PcrArmVector& motor_angles,
                                         Eigen::Vector2d* ee) const {
  PcrArmVector kappa(motor_angles.size());
  for (int i = 0; i < motor_angles.size(); ++i) kappa[i] = curvature(i, motor_angles[i]);
  return forward(kappa, ee);
}

bool PcrModel::ee_jacobian(const PcrArmVector& kappa, PcrEeJacobian* jacobian) const {
  Eigen::Vector2d p;
  if (forward(kappa, &p) != PcrFkStatus::Ok) return false;
  const int n = num_arms();
  const double l = params_.arm_length;
  // Each arm: g_i^T dp = c_i'(kappa_i) dkappa_i with g_i = (p - O_i) / |p - O_i| (the implicit
  // derivative of |p - O_i| = c_i); least squares over the arms, exact for two.
  Eigen::Matrix2d JtJ = Eigen::Matrix2d::Zero();
  Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxPcrArms> Gt(2, n);
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector2d v = p - params_.bases[i];
    const double dist = v.norm();
    if (!(dist > 0.0)) return false;
    Gt.col(i) = v / dist;
    JtJ += Gt.col(i) * Gt.col(i).transpose();
  }
  // For two arms det = sin^2 of the angle between them: tangent chord circles.
  if (!(JtJ.determinant() > 1e-14)) return false;
  const Eigen::Matrix2d inv = JtJ.inverse();
  if (jacobian) {
    jacobian->resize(2, n);
    for (int i = 0; i < n; ++i)
      jacobian->col(i) = inv * Gt.col(i) * cc_chord_derivative(l, kappa[i]);
  }
  return true;
}

double PcrModel::base_angle(int arm, double kappa, const Eigen::Vector2d& ee) const {
  const Eigen::Vector2d chord = ee - params_.bases[arm];
  // The chord of a CC arc points along the mean of its end tangents: th0 + kappa l / 2.
  return std::atan2(chord.y(), chord.x()) - 0.5 * kappa * params_.arm_length;
}

Eigen::Vector2d PcrModel::arm_point(int arm, double kappa, double base_angle, double s) const {
  // O + [sin(th0 + k s) - sin th0, cos th0 - cos(th0 + k s)] / k, written as the chord of the
  // partial arc (no cancellation, exact at k = 0).
  const double chord = cc_chord(s, kappa);
  const double angle = base_angle + 0.5 * kappa * s;
  return params_.bases[arm] + chord * Eigen::Vector2d(std::cos(angle), std::sin(angle));
}

std::vector<Eigen::Vector2d> PcrModel::arm_shape(int arm, double kappa, const Eigen::Vector2d& ee,
                                                 int samples) const {
  samples = std::max(samples, 2);
  const double th0 = base_angle(arm, kappa, ee);
  std::vector<Eigen::Vector2d> points;
  points.reserve(samples);
  for (int j = 0; j < samples; ++j) {
    const double s = params_.arm_length * j / (samples - 1);
    points.push_back(arm_point(arm, kappa, th0, s));
  }
  return points;
}

Eigen::Vector2d PcrModel::home() const {
  Eigen::Vector2d p = Eigen::Vector2d::Zero();
  forward(PcrArmVector::Zero(num_arms()), &p);
  return p;
}

PcrArmVector PcrModel::default_bend_signs() const {
  const Eigen::Vector2d e = (params_.bases[1] - params_.bases[0]).normalized();
  const Eigen::Vector2d p = home();
  PcrArmVector signs(num_arms());
  for (int i = 0; i < num_arms(); ++i) signs[i] = (params_.bases[i] - p).dot(e) < 0.0 ? -1.0 : 1.0;
  return signs;
}

}  // namespace trajcal
