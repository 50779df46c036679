// NURBS curves and the seed paper's interpolating cubic fit (dual-arm paper §3.2, Eqs. 8-15;
// DESIGN.md "NURBS trajectory"). See nurbs.hpp for the contract.
#include "planners/nurbs.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <utility>

#include "problems/error.hpp"

namespace trajcal {
namespace {

template <class... Args>
std::string cat(Args&&... args) {
  std::ostringstream os;
  os.precision(17);
  (os << ... << std::forward<Args>(args));
  return os.str();
}

using Ders = Eigen::Matrix<double, NurbsCurve::kMaxDerivative + 1, NurbsCurve::kMaxDegree + 1>;

// binom(k, i) for 0 <= i <= k <= 3.
constexpr double kBinom[4][4] = {{1, 0, 0, 0}, {1, 1, 0, 0}, {1, 2, 1, 0}, {1, 3, 3, 1}};

// 7-point Gauss-Legendre rule on [-1, 1] (exact for polynomials of degree <= 13).
constexpr int kGaussPoints = 7;
constexpr double kGaussNodes[kGaussPoints] = {
    -0.9491079123427585245261897, -0.7415311855993944398638648, -0.4058451513773971669066064, 0.0,
    0.4058451513773971669066064,  0.7415311855993944398638648,  0.9491079123427585245261897};
constexpr double kGaussWeights[kGaussPoints] = {
    0.1294849661688696932706114, 0.2797053914892766679014678, 0.3818300505051189449503698,
    0.4179591836734693877551020, 0.3818300505051189449503698, 0.2797053914892766679014678,
    0.1294849661688696932706114};

}  // namespace

// ---------------------------------------------------------------------------------------------
// NurbsCurve

NurbsCurve::NurbsCurve(int degree, std::vector<double> knots, Eigen::MatrixXd control_points,
                       Eigen::VectorXd weights)
    : degree_(degree),
      knots_(std::move(knots)),
      control_points_(std::move(control_points)),
      weights_(std::move(weights)) {
  const int p = degree_;
  if (p < 1 || p > kMaxDegree)
    throw Error(cat("NURBS degree ", p, " is not supported (1..", kMaxDegree, ")"));
  const int m = static_cast<int>(control_points_.cols());
  if (control_points_.rows() < 1) throw Error("NURBS control points have dimension 0");
  if (m < p + 1)
    throw Error(cat("NURBS of degree ", p, " needs at least ", p + 1, " control points, got ", m));
  if (static_cast<int>(knots_.size()) != m + p + 1)
    throw Error(cat("NURBS knot vector has ", knots_.size(), " knots, expected ", m + p + 1,
                    " (control points ", m, " + degree ", p, " + 1)"));
  for (std::size_t i = 0; i < knots_.size(); ++i) {
    if (!std::isfinite(knots_[i])) throw Error(cat("NURBS knot ", i, " is not finite"));
    if (i > 0 && knots_[i] < knots_[i - 1])
      throw Error(cat("NURBS knot ", i, " (", knots_[i], ") is smaller than knot ", i - 1, " (",
                      knots_[i - 1], "): knots must be non-decreasing"));
  }
  for (int i = 1; i <= p; ++i) {
    if (knots_[i] != knots_[0])
      throw Error(cat("NURBS knot vector is not clamped: the first ", p + 1,
                      " knots must be equal (knot ", i, " differs)"));
    if (knots_[m + p - i] != knots_[m + p])
      throw Error(cat("NURBS knot vector is not clamped: the last ", p + 1,
                      " knots must be equal (knot ", m + p - i, " differs)"));
  }
  if (!(knots_[p + 1] > knots_[p]))
    throw Error(cat("NURBS knot vector: the first knot has multiplicity > ", p + 1));
  if (!(knots_[m] > knots_[m - 1]))
    throw Error(cat("NURBS knot vector: the last knot has multiplicity > ", p + 1));
  // Interior knots: multiplicity <= p (multiplicity p + 1 would break the curve apart).
  for (int i = p + 1; i + p < m; ++i) {
    if (knots_[i + p] == knots_[i])
      throw Error(cat("NURBS interior knot ", i, " (", knots_[i], ") has multiplicity > ", p));
  }
  for (int j = 0; j < m; ++j)
    for (int a = 0; a < control_points_.rows(); ++a)
      if (!std::isfinite(control_points_(a, j)))
        throw Error(cat("NURBS control point ", j, ", axis ", a, " is not finite"));
  if (weights_.size() == 0) {
    weights_ = Eigen::VectorXd::Ones(m);
    rational_ = false;
  } else {
    if (weights_.size() != m)
      throw Error(
          cat("NURBS has ", weights_.size(), " weights, expected ", m, " (one per control point)"));
    for (int j = 0; j < m; ++j)
      if (!std::isfinite(weights_[j]) || !(weights_[j] > 0.0))
        throw Error(cat("NURBS weight ", j, " must be finite and > 0, got ", weights_[j]));
    // Equal weights cancel: the curve is the non-rational one.
    rational_ = (weights_.array() != weights_[0]).any();
  }
}

int NurbsCurve::find_span(double u) const {
  const int p = degree_;
  const int m = num_control_points();
  if (m == 0) throw Error("NurbsCurve::find_span on an empty curve");
  if (u >= knots_[m]) return m - 1;  // u_max: last non-empty span
  if (u <= knots_[p]) return p;
  int low = p, high = m;
  int mid = (low + high) / 2;
  // Invariant: knots_[low] <= u < knots_[high].
  while (u < knots_[mid] || u >= knots_[mid + 1]) {
    if (u < knots_[mid])
      high = mid;
    else
      low = mid;
    mid = (low + high) / 2;
  }
  return mid;
}

// Piegl & Tiller A2.3 with fixed-size storage.
void NurbsCurve::basis(int span, double u, int order,
                       Eigen::Matrix<double, kMaxDerivative + 1, kMaxDegree + 1>& ders) const {
  const int p = degree_;
  const int m = num_control_points();
  if (order < 0 || order > kMaxDerivative)
    throw Error(cat("NURBS basis derivative order ", order, " is not in 0..", kMaxDerivative));
  if (span < p || span >= m || !(knots_[span] < knots_[span + 1]))
    throw Error(cat("NURBS knot span ", span, " is not a non-empty span in ", p, "..", m - 1));
  const double* U = knots_.data();
  double ndu[kMaxDegree + 1][kMaxDegree + 1];
  double left[kMaxDegree + 1], right[kMaxDegree + 1];
  ndu[0][0] = 1.0;
  for (int j = 1; j <= p; ++j) {
    left[j] = u - U[span + 1 - j];
    right[j] = U[span + j] - u;
    double saved = 0.0;
    for (int r = 0; r < j; ++r) {
      ndu[j][r] = right[r + 1] + left[j - r];  // lower triangle: knot differences (> 0)
      const double temp = ndu[r][j - 1] / ndu[j][r];
      ndu[r][j] = saved + right[r + 1] * temp;  // upper triangle: basis values
      saved = left[j - r] * temp;
    }
    ndu[j][j] = saved;
  }
  ders.setZero();
  for (int j = 0; j <= p; ++j) ders(0, j) = ndu[j][p];
  const int n = std::min(order, p);  // derivatives above the degree vanish
  double a[2][kMaxDegree + 1];
  for (int r = 0; r <= p; ++r) {
    int s1 = 0, s2 = 1;
    a[0][0] = 1.0;
    for (int k = 1; k <= n; ++k) {
      double d = 0.0;
      const int rk = r - k, pk = p - k;
      if (r >= k) {
        a[s2][0] = a[s1][0] / ndu[pk + 1][rk];
        d = a[s2][0] * ndu[rk][pk];
      }
      const int j1 = rk >= -1 ? 1 : -rk;
      const int j2 = (r - 1 <= pk) ? k - 1 : p - r;
      for (int j = j1; j <= j2; ++j) {
        a[s2][j] = (a[s1][j] - a[s1][j - 1]) / ndu[pk + 1][rk + j];
        d += a[s2][j] * ndu[rk + j][pk];
      }
      if (r <= pk) {
        a[s2][k] = -a[s1][k - 1] / ndu[pk + 1][r];
        d += a[s2][k] * ndu[r][pk];
      }
      ders(k, r) = d;
      std::swap(s1, s2);
    }
  }
  double factor = p;
  for (int k = 1; k <= n; ++k) {
    for (int j = 0; j <= p; ++j) ders(k, j) *= factor;
    factor *= (p - k);
  }
}

void NurbsCurve::evaluate(double u, int order, Eigen::Ref<Eigen::MatrixXd> out) const {
  const int p = degree_;
  const int m = num_control_points();
  if (m == 0) throw Error("NurbsCurve::evaluate on an empty curve");
  if (order < 0 || order > kMaxDerivative)
    throw Error(cat("NURBS derivative order ", order, " is not in 0..", kMaxDerivative));
  if (out.rows() != control_points_.rows() || out.cols() < order + 1)
    throw Error(cat("NurbsCurve::evaluate: output is ", out.rows(), " x ", out.cols(),
                    ", expected ", control_points_.rows(), " x ", order + 1));
  if (!std::isfinite(u)) throw Error("NurbsCurve::evaluate: parameter is not finite");
  u = std::min(std::max(u, u_min()), u_max());
  const int span = find_span(u);
  Ders ders;
  basis(span, u, order, ders);
  const int first = span - p;
  for (int d = 0; d <= order; ++d) out.col(d).setZero();
  if (!rational_) {
    for (int i = 0; i <= p; ++i)
      for (int d = 0; d <= order; ++d)
        out.col(d).noalias() += ders(d, i) * control_points_.col(first + i);
    return;
  }
  // Homogeneous curve: out.col(d) accumulates A^(d) = sum N_j^(d) w_j P_j, wd[d] = W^(d).
  double wd[kMaxDerivative + 1] = {0.0, 0.0, 0.0, 0.0};
  for (int i = 0; i <= p; ++i) {
    const double w = weights_[first + i];
    for (int d = 0; d <= order; ++d) {
      const double c = ders(d, i) * w;
      out.col(d).noalias() += c * control_points_.col(first + i);
      wd[d] += c;
    }
  }
  // Quotient rule in place, low to high order: when column k is processed it still holds
  // A^(k) and columns 0..k-1 already hold C^(0..k-1).
  //   C^(k) = (A^(k) - sum_{i=1..k} binom(k, i) W^(i) C^(k-i)) / W.
  const double inv_w = 1.0 / wd[0];
  for (int k = 0; k <= order; ++k) {
    for (int i = 1; i <= k; ++i) out.col(k) -= (kBinom[k][i] * wd[i]) * out.col(k - i);
    out.col(k) *= inv_w;
  }
}

Eigen::VectorXd NurbsCurve::point(double u) const {
  Eigen::VectorXd c(dimension());
  evaluate(u, 0, c);
  return c;
}

double NurbsCurve::arc_length(double u0, double u1, double tolerance) const {
  if (num_control_points() == 0) throw Error("NurbsCurve::arc_length on an empty curve");
  if (!std::isfinite(u0) || !std::isfinite(u1))
    throw Error("NurbsCurve::arc_length: parameter is not finite");
  if (!(tolerance > 0.0) || !std::isfinite(tolerance))
    throw Error(cat("NurbsCurve::arc_length: tolerance must be > 0, got ", tolerance));
  if (u1 < u0) return -arc_length(u1, u0, tolerance);
  u0 = std::min(std::max(u0, u_min()), u_max());
  u1 = std::min(std::max(u1, u_min()), u_max());
  if (u1 <= u0) return 0.0;
  tolerance = std::max(tolerance, 8.0 * std::numeric_limits<double>::epsilon());

  Eigen::MatrixXd buffer(dimension(), 2);
  auto speed = [&](double u) {
    evaluate(u, 1, buffer);
    return buffer.col(1).norm();
  };
  auto gauss = [&](double a, double b) {
    const double half = 0.5 * (b - a), mid = 0.5 * (a + b);
    double sum = 0.0;
    for (int i = 0; i < kGaussPoints; ++i)
      sum += kGaussWeights[i] * speed(mid + half * kGaussNodes[i]);
    return sum * half;
  };

  // Knot spans overlapping [u0, u1]: |C'| is smooth inside each span.
  const int p = degree_;
  const int m = num_control_points();
  const int first = find_span(u0), last = find_span(u1);
  struct Piece {
    double a, b, coarse;
  };
  std::vector<Piece> pieces;
  pieces.reserve(last - first + 1);
  double coarse_total = 0.0;
  for (int k = first; k <= last; ++k) {
    const double a = std::max(u0, knots_[k]);
    const double b = std::min(u1, knots_[k + 1]);
    if (k < p || k >= m || !(b > a)) continue;
    const double c = gauss(a, b);
    pieces.push_back({a, b, c});
    coarse_total += c;
  }
  const double span_u = u1 - u0;

  // Adaptive bisection: accept a piece when the two halves agree with the whole to the
  // relative tolerance (relative to the piece, with a floor proportional to the piece's share
  // of the whole range so that near-zero speed does not recurse forever).
  constexpr int kMaxDepth = 40;
  double total = 0.0;
  // Explicit stack (depth-first), no recursion.
  struct Item {
    double a, b, whole;
    int depth;
  };
  Item stack[kMaxDepth + 2];
  for (const Piece& piece : pieces) {
    int top = 0;
    stack[top++] = {piece.a, piece.b, piece.coarse, 0};
    while (top > 0) {
      const Item it = stack[--top];
      const double mid = 0.5 * (it.a + it.b);
      const double left = gauss(it.a, mid), right = gauss(mid, it.b);
      const double both = left + right;
      const double floor = coarse_total * (it.b - it.a) / span_u;
      if (std::abs(both - it.whole) <= tolerance * std::max(std::abs(both), floor) ||
          it.depth >= kMaxDepth || !(mid > it.a && mid < it.b)) {
        total += both;
        continue;
      }
      stack[top++] = {mid, it.b, right, it.depth + 1};
      stack[top++] = {it.a, mid, left, it.depth + 1};
    }
  }
  return total;
}

// ---------------------------------------------------------------------------------------------
// fit_nurbs

namespace {

void check_tangent(const std::optional<Eigen::VectorXd>& t, const char* name, int dim) {
  if (!t) return;
  if (t->size() != dim)
    throw Error(cat("fit_nurbs: ", name, " has size ", t->size(), ", expected ", dim,
                    " (the waypoint dimension)"));
  for (int a = 0; a < dim; ++a)
    if (!std::isfinite((*t)[a]))
      throw Error(cat("fit_nurbs: ", name, " axis ", a, " is not finite"));
}

}  // namespace

NurbsFitResult fit_nurbs(const Eigen::MatrixXd& waypoints, const NurbsFitParams& params) {
  const int dim = static_cast<int>(waypoints.rows());
  const int count = static_cast<int>(waypoints.cols());
  if (count < 2) throw Error(cat("fit_nurbs needs at least 2 waypoints, got ", count));
  if (dim < 1) throw Error("fit_nurbs: waypoints have dimension 0");
  for (int i = 0; i < count; ++i)
    for (int a = 0; a < dim; ++a)
      if (!std::isfinite(waypoints(a, i)))
        throw Error(cat("fit_nurbs: waypoint ", i, ", axis ", a, " is not finite"));
  check_tangent(params.start_tangent, "start_tangent", dim);
  check_tangent(params.end_tangent, "end_tangent", dim);
  const int n = count - 1;  // waypoints p_0..p_n
  const int m = n + 3;      // control points P_0..P_{n+2} = [p_0, d_1 .. d_{n+1}, p_n]

  // Eq. 10: cumulative chord-length parameters.
  std::vector<double> chord(count, 0.0);
  double total = 0.0;
  for (int i = 1; i <= n; ++i) {
    chord[i] = (waypoints.col(i) - waypoints.col(i - 1)).norm();
    total += chord[i];
  }
  for (int i = 1; i <= n; ++i) {
    if (!(chord[i] > 1e-12 * total))
      throw Error(cat("fit_nurbs: waypoint ", i, " repeats waypoint ", i - 1, " (chord length ",
                      chord[i], ")"));
  }
  std::vector<double> u(count);
  u[0] = 0.0;
  double acc = 0.0;
  for (int i = 1; i < n; ++i) {
    acc += chord[i];
    u[i] = acc / total;
  }
  u[n] = 1.0;

  // Eq. 9 knots: u_0..u_3 = 0, u_{i+3} = u_i (waypoint parameters), u_{n+3}..u_{n+6} = 1.
  std::vector<double> knots(m + 4);
  for (int i = 0; i <= 3; ++i) knots[i] = 0.0;
  for (int i = 1; i < n; ++i) knots[i + 3] = u[i];
  for (int i = n + 3; i <= n + 6; ++i) knots[i] = 1.0;

  Eigen::VectorXd w = Eigen::VectorXd::Ones(m);
  if (params.weights) {
    if (params.weights->size() != m)
      throw Error(cat("fit_nurbs: weights has size ", params.weights->size(), ", expected ", m,
                      " (one per control point: waypoints + 2)"));
    for (int j = 0; j < m; ++j)
      if (!std::isfinite((*params.weights)[j]) || !((*params.weights)[j] > 0.0))
        throw Error(
            cat("fit_nurbs: weight ", j, " must be finite and > 0, got ", (*params.weights)[j]));
    w = *params.weights;
  }

  // End tangents (dC/du): given, or the Bessel estimate (derivative of the parabola through
  // the first / last three waypoints at their chord-length parameters); for two waypoints the
  // chord p_1 - p_0 (u runs over [0, 1], so this is the straight line at constant speed).
  Eigen::VectorXd t0, tn;
  if (params.start_tangent) {
    t0 = *params.start_tangent;
  } else if (n == 1) {
    t0 = waypoints.col(1) - waypoints.col(0);
  } else {
    const double h0 = u[1] - u[0], h1 = u[2] - u[1];
    const Eigen::VectorXd q1 = (waypoints.col(1) - waypoints.col(0)) / h0;
    const Eigen::VectorXd q2 = (waypoints.col(2) - waypoints.col(1)) / h1;
    t0 = q1 * ((2.0 * h0 + h1) / (h0 + h1)) - q2 * (h0 / (h0 + h1));
  }
  if (params.end_tangent) {
    tn = *params.end_tangent;
  } else if (n == 1) {
    tn = waypoints.col(1) - waypoints.col(0);
  } else {
    const double h0 = u[n - 1] - u[n - 2], h1 = u[n] - u[n - 1];
    const Eigen::VectorXd q1 = (waypoints.col(n - 1) - waypoints.col(n - 2)) / h0;
    const Eigen::VectorXd q2 = (waypoints.col(n) - waypoints.col(n - 1)) / h1;
    tn = q2 * ((2.0 * h1 + h0) / (h0 + h1)) - q1 * (h1 / (h0 + h1));
  }

  // Tridiagonal system (Eq. 11) in the unknowns x_r = d_{r+1} = P_{r+1}, r = 0..n.
  //  Row 0:   C'(0) = 3/(u_4 - u_1) (w_1/w_0)(P_1 - P_0)  =>  P_1 = p_0 + Δ_3 w_0/(3 w_1) p_0'
  //           (Δ_3 = u_4 - u_3 = u_4, the first knot span; with w = 1 this is e_1 of the paper).
  //  Row n:   C'(1) = 3/(u_{n+5} - u_{n+2}) (w_{n+1}/w_{n+2})(P_{n+2} - P_{n+1})
  //           =>  P_{n+1} = p_n - Δ_{n+2} w_{n+2}/(3 w_{n+1}) p_n'  (Δ_{n+2} = 1 - u_{n+2}).
  //  Row r, 1 <= r <= n-1 (waypoint p_r at its simple knot u_{r+3}): only N_r, N_{r+1},
  //           N_{r+2} are non-zero there, so sum_j N_j w_j (P_j - p_r) = 0 reads
  //           a_r x_{r-1} + b_r x_r + c_r x_{r+1} = (sum_j N_j w_j) p_r,
  //           a_r = N_r w_r, b_r = N_{r+1} w_{r+1}, c_r = N_{r+2} w_{r+2}.
  // The matrix is (column-scaled) totally positive, so elimination without pivoting (Thomas)
  // is stable.
  Eigen::MatrixXd control(dim, m);
  control.col(0) = waypoints.col(0);
  control.col(m - 1) = waypoints.col(n);
  std::vector<double> sub(n + 1, 0.0), diag(n + 1, 1.0), sup(n + 1, 0.0);
  Eigen::MatrixXd rhs(dim, n + 1);
  rhs.col(0) = waypoints.col(0) + (knots[4] * w[0] / (3.0 * w[1])) * t0;
  rhs.col(n) = waypoints.col(n) - ((1.0 - knots[n + 2]) * w[n + 2] / (3.0 * w[n + 1])) * tn;
  {
    // Basis values at the interior knots; a temporary curve supplies the basis routine.
    const NurbsCurve basis_curve(3, knots, Eigen::MatrixXd::Zero(1, m));
    Ders ders;
    for (int r = 1; r < n; ++r) {
      const int span = r + 3;  // u_{r+3} <= u < u_{r+4}
      basis_curve.basis(span, knots[r + 3], 0, ders);
      // ders(0, i) = N_{r+i}; N_{r+3}(u_{r+3}) = 0.
      sub[r] = ders(0, 0) * w[r];
      diag[r] = ders(0, 1) * w[r + 1];
      sup[r] = ders(0, 2) * w[r + 2];
      rhs.col(r) = (sub[r] + diag[r] + sup[r]) * waypoints.col(r);
    }
  }
  // Thomas algorithm: forward elimination, back substitution.
  for (int r = 1; r <= n; ++r) {
    const double factor = sub[r] / diag[r - 1];
    diag[r] -= factor * sup[r - 1];
    rhs.col(r) -= factor * rhs.col(r - 1);
  }
  control.col(n + 1) = rhs.col(n) / diag[n];
  for (int r = n - 1; r >= 0; --r)
    control.col(r + 1) = (rhs.col(r) - sup[r] * control.col(r + 2)) / diag[r];

  NurbsFitResult result;
  result.curve = params.weights ? NurbsCurve(3, std::move(knots), std::move(control), w)
                                : NurbsCurve(3, std::move(knots), std::move(control));
  result.parameters = u;
  Eigen::VectorXd c(dim);
  for (int i = 0; i <= n; ++i) {
    result.curve.evaluate(u[i], 0, c);
    result.max_waypoint_error = std::max(result.max_waypoint_error, (c - waypoints.col(i)).norm());
  }
  return result;
}

}  // namespace trajcal
