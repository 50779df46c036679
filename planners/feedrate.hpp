#pragma once
// Feed-rate planning and real-time interpolation along a NURBS curve (dual-arm paper §3.2,
// DESIGN.md): a look-ahead pass finds sharp corners (curvature peaks) and bounds the feed by
// the chord-error tolerance, the maximum feed and per-axis velocity / acceleration / jerk
// limits; a jerk-limited (S-curve) profile over arc length respects those bounds from rest to
// rest; the interpolator advances u each period T by the second-order Taylor step
//   u(k+1) = u(k) + V T / |C'| - (V T)^2 (C' . C'') / (2 |C'|^4)
// plus a correction so that the feed fluctuation |ΔS / (V T) - 1| stays <= 1e-4.
//
// Units: curve units (m for Cartesian curves, rad for joint curves) and seconds.
#include <Eigen/Core>
#include <cstddef>
#include <string>
#include <vector>

#include "planners/nurbs.hpp"

namespace trajcal {

struct FeedrateParams {
  double sample_period = 1e-3;         // T [s]
  double max_feed = 0.1;               // path speed bound [units/s]
  double max_path_acceleration = 1.0;  // tangential [units/s^2]
  double max_path_jerk = 10.0;         // tangential [units/s^3]
  double chord_tolerance = 1e-5;       // δ [units]: V <= (2/T) sqrt(ρ² − (ρ − δ)²)
  // Per-axis limits (size = curve dimension, or empty for none): |ẋ_i| <= v, |ẍ_i| <= a,
  // |x⃛_i| <= j.
  Eigen::VectorXd axis_velocity, axis_acceleration, axis_jerk;
  double feed_fluctuation_tolerance = 1e-4;
};

struct TrajectorySample {
  double t = 0.0;                                          // s
  double u = 0.0;                                          // curve parameter
  double s = 0.0;                                          // arc length travelled
  double feed = 0.0;                                       // commanded path speed V
  Eigen::VectorXd position, velocity, acceleration, jerk;  // per axis
};

// The planned feed profile: path position s(t), feed V = ds/dt, V', V'' as a piecewise
// constant-jerk function of time (C^2 in s), from rest at s = 0 (t = 0) to rest at s = length
// (t = duration = N T exactly). Built by plan_trajectory (feedrate.cpp documents how).
struct FeedProfile {
  struct Segment {
    double t0, s0, v0, a0, j;  // state at the segment start, constant jerk on the segment
  };
  std::vector<Segment> segments;  // sorted by t0, segments.front().t0 == 0
  double duration = 0.0;
  double length = 0.0;

  // State at time t (clamped to [0, duration]); `cursor` is a segment hint that makes
  // sequential evaluation O(1). Allocation-free.
  void evaluate(double t, std::size_t& cursor, double& s, double& v, double& a, double& j) const;
};

enum class TrajectoryStatus { Success, Infeasible };

struct TrajectoryResult {
  TrajectoryStatus status = TrajectoryStatus::Success;
  std::string message;
  std::vector<TrajectorySample> samples;  // at exactly t = k T, last at the end point at rest
  double duration = 0.0;                  // s
  double path_length = 0.0;               // arc length
  Eigen::VectorXd max_velocity, max_acceleration, max_jerk;  // per axis, over the samples
  double max_chord_error = 0.0;                              // between consecutive samples
  double max_feed_fluctuation = 0.0;  // max |ΔS / (V T) - 1| over the cruise samples
  int corners = 0;                    // curvature peaks that lowered the feed
  double planning_time_us = 0.0;
  // The feed profile the samples follow: NurbsInterpolator(curve, profile, T) replays them
  // online, one allocation-free step() per period.
  FeedProfile profile;
};

// Throws trajcal::Error for non-positive periods or limits, or limit vectors of the wrong size.
TrajectoryResult plan_trajectory(const NurbsCurve& curve, const FeedrateParams& params);

// Real-time interpolation along `curve` with `profile` (both must outlive the interpolator):
// sample k is at t = k T; u advances by the second-order Taylor step
//   Δu = ΔS / |C'| − ΔS² (C'·C'') / (2 |C'|⁴),   ΔS = s(t_{k+1}) − s_k,
// and Newton iterations on the arc length ∫|C'|du (3-point Gauss-Legendre over [u_k, u_{k+1}],
// split at knots)
// then make the step's arc length match ΔS (to `tolerance` relative, default 1e-6, i.e. 1 % of
// the default 1e-4 feed-fluctuation budget; at most 3 iterations). Velocity,
// acceleration and jerk come from the chain rule with u̇, ü, u⃛ (from V, V̇, V̈ and |C'|).
// step() allocates nothing once `out` has the curve's dimension (the first call may size it).
class NurbsInterpolator {
 public:
  NurbsInterpolator(const NurbsCurve& curve, const FeedProfile& profile, double period,
                    double tolerance = 1e-6);
  void reset();
  // Writes sample k and prepares k + 1; returns false (and leaves `out` alone) when the last
  // sample (at the curve end, at rest) has already been produced.
  bool step(TrajectorySample& out);
  long num_samples() const { return num_samples_; }             // N + 1
  int newton_iterations() const { return newton_iterations_; }  // total, since reset()

 private:
  double arc_length_step(double u0, double u1);  // 3-point Gauss-Legendre of |C'|

  const NurbsCurve* curve_;
  const FeedProfile* profile_;
  double period_;
  double tolerance_;
  long num_samples_ = 0;
  long k_ = 0;
  double u_ = 0.0, s_ = 0.0;
  double sigma_ref_ = 1.0;  // mean |C'| (L / parameter range): scale for singular points
  std::size_t cursor_ = 0;
  std::size_t span_ = 0;  // knot span of u_
  int newton_iterations_ = 0;
  Eigen::MatrixXd d_;   // dim x 4: C, C', C'', C''' at u_k
  Eigen::MatrixXd d1_;  // dim x 2: scratch for |C'| evaluations
};

}  // namespace trajcal
