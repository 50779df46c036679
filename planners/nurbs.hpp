#pragma once
// Non-uniform rational B-spline curves in any dimension (joint space n-D, Cartesian 3-D) and
// the seed paper's interpolating fit (dual-arm paper §3.2, Eqs. 8-15; DESIGN.md).
//
// A curve of degree p has control points P_j (columns of a dim x m matrix), weights w_j > 0
// and a non-decreasing knot vector u_0..u_{m+p}. C(u) = sum N_j,p(u) w_j P_j / sum N_j,p(u) w_j
// (Cox-de Boor basis, Eq. 14; rational through homogeneous coordinates, Eq. 15). Derivatives
// up to third order come from the homogeneous curve's derivatives by the quotient rule
// (Piegl & Tiller A4.4). Evaluation allocates nothing.
#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

namespace trajcal {

class NurbsCurve {
 public:
  static constexpr int kMaxDegree = 3;
  static constexpr int kMaxDerivative = 3;

  NurbsCurve() = default;
  // Throws trajcal::Error when sizes, knots (clamped, non-decreasing) or weights (> 0) are bad.
  // The end knots must have multiplicity exactly p + 1 and interior knots at most p (so every
  // span used by find_span is non-empty and the curve is continuous). Empty weights: all 1;
  // is_rational() is false when all weights are equal (they cancel).
  NurbsCurve(int degree, std::vector<double> knots, Eigen::MatrixXd control_points,
             Eigen::VectorXd weights = Eigen::VectorXd());

  int degree() const { return degree_; }
  int dimension() const { return static_cast<int>(control_points_.rows()); }
  int num_control_points() const { return static_cast<int>(control_points_.cols()); }
  const std::vector<double>& knots() const { return knots_; }
  const Eigen::MatrixXd& control_points() const { return control_points_; }
  const Eigen::VectorXd& weights() const { return weights_; }
  bool is_rational() const { return rational_; }
  // Parameter range (0, 0 for a default-constructed, empty curve).
  double u_min() const { return knots_.empty() ? 0.0 : knots_[degree_]; }
  double u_max() const { return knots_.empty() ? 0.0 : knots_[knots_.size() - degree_ - 1]; }

  // Knot span index k with u_k <= u < u_{k+1} (u_max maps to the last non-empty span; u below
  // u_min / above u_max map to the first / last span). On an interior knot the span to its
  // right is chosen, so derivatives there are right-sided (left-sided at u_max).
  int find_span(double u) const;
  // Basis functions N_{k-p..k, p}(u) and their derivatives up to `order`:
  // ders(d, i) = d^d N_{k-p+i}/du^d. Allocation-free (fixed-size storage). Entries with
  // d > order, d > p or i > p are zero. Throws for order outside 0..3 or a span that is not a
  // non-empty span p..m-1.
  void basis(int span, double u, int order,
             Eigen::Matrix<double, kMaxDerivative + 1, kMaxDegree + 1>& ders) const;

  // C(u) and its derivatives: out.col(d) = d^d C / du^d for d = 0..order (order <= 3).
  // `out` must have dimension() rows and at least order + 1 columns (further columns are left
  // untouched; a fixed-size Eigen matrix or a column block binds too). u is clamped to
  // [u_min, u_max]. Throws trajcal::Error for a non-finite u, a bad order or a bad `out` size.
  // Allocation-free (tests/planners/test_nurbs_no_alloc.cpp).
  void evaluate(double u, int order, Eigen::Ref<Eigen::MatrixXd> out) const;
  Eigen::VectorXd point(double u) const;

  // Arc length between parameters (adaptive 7-point Gauss-Legendre on |C'(u)| with bisection,
  // per knot span), in the curve's units, to a relative tolerance (> 0). u0, u1 are clamped to
  // [u_min, u_max]; u1 < u0 gives the negative length. Allocates one dimension() x 2 buffer:
  // for planning, not for the 1 kHz loop (about 10 us per knot span at the default tolerance).
  double arc_length(double u0, double u1, double tolerance = 1e-10) const;
  double arc_length() const { return arc_length(u_min(), u_max()); }

 private:
  int degree_ = 3;
  std::vector<double> knots_;
  Eigen::MatrixXd control_points_;  // dim x m
  Eigen::VectorXd weights_;         // m (all 1 for a non-rational curve)
  bool rational_ = false;
};

// Interpolation through waypoints exactly as the seed paper's §3.2: cumulative chord-length
// parameters (Eq. 10), clamped cubic knots (u_0..u_3 = 0, u_{n+3}..u_{n+6} = 1, interior
// knots at the waypoint parameters), the tridiagonal system of Eqs. 8, 11, 12 with the end
// conditions e_1 = p_0 + Δ_3/3 p_0', e_{n+1} = p_n − Δ_{n+2}/3 p_n', solved in O(n) (Thomas
// algorithm), and the control polygon [p_0, d_1 ... d_{n+1}, p_n] (Eq. 13).
struct NurbsFitParams {
  // dC/du at u = 0 / u = 1 (curve units per unit u; u runs over [0, 1], so a tangent of
  // length ~ the polygon length gives roughly unit-speed ends). Default: the Bessel estimate,
  // i.e. the derivative of the parabola through the first (last) three waypoints at their
  // chord-length parameters; for two waypoints the chord p_1 - p_0 (a straight line at
  // constant speed).
  std::optional<Eigen::VectorXd> start_tangent;
  std::optional<Eigen::VectorXd> end_tangent;
  // One weight per control point (n + 3); default all 1 (a non-rational cubic B-spline).
  std::optional<Eigen::VectorXd> weights;
};

struct NurbsFitResult {
  NurbsCurve curve;
  std::vector<double> parameters;   // u_i of each waypoint
  double max_waypoint_error = 0.0;  // max |C(u_i) - p_i|
};

// waypoints: dim x (n + 1), n >= 1. Throws trajcal::Error for fewer than 2 points, NaN/inf,
// repeated consecutive points (chord <= 1e-12 of the polygon length), tangents of the wrong
// size or not finite, weights of the wrong size or not > 0.
// Result: curve of degree 3 with n + 3 control points and knots of size n + 7; C(u_i) = p_i;
// given end tangents are matched exactly (also for weighted curves: the end conditions use
// C'(0) = 3/u_4 · w_1/w_0 · (P_1 - P_0)).
NurbsFitResult fit_nurbs(const Eigen::MatrixXd& waypoints, const NurbsFitParams& params = {});

}  // namespace trajcal
