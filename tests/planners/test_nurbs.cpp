// NurbsCurve (basis, evaluation, arc length) and fit_nurbs (seed paper §3.2, DESIGN.md).
//
// Oracles: a naive recursive Cox-de Boor basis written here from the textbook definition
// (independent of Piegl & Tiller A2.3 in planners/nurbs.cpp), central finite differences,
// closed-form shapes (line, circle, sinusoid), dense polylines, and a dense LU/QR solution of
// the interpolation problem (independent of the O(n) Thomas solver).
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "planners/nurbs.hpp"
#include "problems/error.hpp"

namespace trajcal {
namespace {

constexpr double kPi = 3.14159265358979323846;

// ---- naive oracle -----------------------------------------------------------------------------

// N_{j,p}(u) by the recursive definition, half-open spans, with the last non-empty span closed
// at the right end (so that the clamped curve is defined at u_max).
double naive_basis(const std::vector<double>& U, int j, int p, double u) {
  if (p == 0) {
    const double umax = U.back();
    if (u == umax) {
      // Closed last non-empty span.
      int last = static_cast<int>(U.size()) - 2;
      while (last > 0 && !(U[last] < U[last + 1])) --last;
      return j == last ? 1.0 : 0.0;
    }
    return (U[j] <= u && u < U[j + 1]) ? 1.0 : 0.0;
  }
  double value = 0.0;
  const double d1 = U[j + p] - U[j];
  const double d2 = U[j + p + 1] - U[j + 1];
  if (d1 > 0) value += (u - U[j]) / d1 * naive_basis(U, j, p - 1, u);
  if (d2 > 0) value += (U[j + p + 1] - u) / d2 * naive_basis(U, j + 1, p - 1, u);
  return value;
}

// d^k N_{j,p}/du^k: N' = p/(u_{j+p}-u_j) N_{j,p-1} - p/(u_{j+p+1}-u_{j+1}) N_{j+1,p-1}.
double naive_basis_derivative(const std::vector<double>& U, int j, int p, int k, double u) {
  if (k == 0) return naive_basis(U, j, p, u);
  if (p == 0) return 0.0;
  double value = 0.0;
  const double d1 = U[j + p] - U[j];
  const double d2 = U[j + p + 1] - U[j + 1];
  if (d1 > 0) value += p / d1 * naive_basis_derivative(U, j, p - 1, k - 1, u);
  if (d2 > 0) value -= p / d2 * naive_basis_derivative(U, j + 1, p - 1, k - 1, u);
  return value;
}

// ---- random curves ----------------------------------------------------------------------------

std::vector<double> random_clamped_knots(int degree, int m, std::mt19937_64& rng,
                                         bool allow_repeats = true) {
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  std::vector<double> interior;
  const int count = m - degree - 1;
  while (static_cast<int>(interior.size()) < count) {
    const double x = 0.05 + 0.9 * unit(rng);
    interior.push_back(x);
    // Occasionally a double knot (multiplicity 2 <= degree) when the degree allows it.
    if (allow_repeats && degree >= 2 && static_cast<int>(interior.size()) < count &&
        unit(rng) < 0.2)
      interior.push_back(x);
  }
  std::sort(interior.begin(), interior.end());
  const double a = -0.5 + unit(rng), b = a + 0.5 + 2.0 * unit(rng);  // general [a, b]
  std::vector<double> U;
  for (int i = 0; i <= degree; ++i) U.push_back(a);
  for (double x : interior) U.push_back(a + (b - a) * x);
  for (int i = 0; i <= degree; ++i) U.push_back(b);
  return U;
}

NurbsCurve random_curve(int degree, int m, int dim, bool rational, std::mt19937_64& rng,
                        bool allow_repeats = true) {
  std::uniform_real_distribution<double> coord(-1.0, 1.0), weight(0.3, 3.0);
  Eigen::MatrixXd P(dim, m);
  for (int j = 0; j < m; ++j)
    for (int a = 0; a < dim; ++a) P(a, j) = coord(rng);
  Eigen::VectorXd w;
  if (rational) {
    w.resize(m);
    for (int j = 0; j < m; ++j) w[j] = weight(rng);
  }
  return NurbsCurve(degree, random_clamped_knots(degree, m, rng, allow_repeats), P, w);
}

double min_distance_to_knots(const NurbsCurve& c, double u) {
  double d = 1e300;
  for (double k : c.knots()) d = std::min(d, std::abs(u - k));
  return d;
}

Eigen::MatrixXd random_waypoints(int dim, int count, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> coord(-1.0, 1.0);
  Eigen::MatrixXd W(dim, count);
  for (int i = 0; i < count; ++i)
    for (int a = 0; a < dim; ++a) W(a, i) = coord(rng);
  return W;
}

template <class F>
void expect_error(F&& f, const std::string& substring) {
  try {
    f();
    ADD_FAILURE() << "expected trajcal::Error containing \"" << substring << "\"";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(substring), std::string::npos)
        << "message \"" << e.what() << "\" lacks \"" << substring << "\"";
  }
}

// ---- basis --------------------------------------------------------------------------------

TEST(NurbsBasis, MatchesNaiveCoxDeBoorAndDerivatives) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  using Ders = Eigen::Matrix<double, 4, 4>;
  for (int degree = 1; degree <= 3; ++degree) {
    for (int trial = 0; trial < 20; ++trial) {
      const NurbsCurve c = random_curve(degree, degree + 1 + trial % 6, 1, false, rng);
      const auto& U = c.knots();
      for (int s = 0; s < 20; ++s) {
        double u = c.u_min() + (c.u_max() - c.u_min()) * unit(rng);
        if (s == 0) u = c.u_min();
        if (s == 1) u = c.u_max();
        if (s == 2) u = U[degree + 1];  // exactly on a knot
        const int span = c.find_span(u);
        ASSERT_GE(span, degree);
        ASSERT_LT(span, c.num_control_points());
        ASSERT_LE(U[span], u);
        ASSERT_TRUE(u < U[span + 1] || (u == c.u_max() && u == U[span + 1]));
        Ders ders;
        c.basis(span, u, 3, ders);
        for (int k = 0; k <= 3; ++k) {
          double sum = 0.0;
          for (int i = 0; i <= degree; ++i) {
            const int j = span - degree + i;
            // On a knot the one-sided (right) derivative is what basis() gives; the naive
            // recursion uses the same half-open convention.
            EXPECT_NEAR(ders(k, i), naive_basis_derivative(U, j, degree, k, u),
                        1e-9 * (1.0 + std::abs(ders(k, i))))
                << "degree " << degree << " k " << k << " i " << i << " u " << u;
            sum += ders(k, i);
          }
          if (k == 0) {
            EXPECT_NEAR(sum, 1.0, 1e-14) << "partition of unity at u " << u;
          } else {
            EXPECT_NEAR(sum, 0.0, 1e-9 * (1.0 + ders.row(k).cwiseAbs().sum()))
                << "sum of derivative " << k << " at u " << u;
          }
        }
        for (int i = 0; i <= degree; ++i) EXPECT_GE(ders(0, i), 0.0);
        for (int k = degree + 1; k <= 3; ++k)
          for (int i = 0; i < 4; ++i) EXPECT_EQ(ders(k, i), 0.0);
        // The other basis functions vanish at u.
        for (int j = 0; j < c.num_control_points(); ++j) {
          if (j < span - degree || j > span) {
            EXPECT_EQ(naive_basis(U, j, degree, u), 0.0);
          }
        }
      }
    }
  }
}

TEST(NurbsBasis, FindSpanEnds) {
  const NurbsCurve c(3, {0, 0, 0, 0, 0.3, 0.3, 0.7, 1, 1, 1, 1}, Eigen::MatrixXd::Zero(2, 7));
  EXPECT_EQ(c.find_span(0.0), 3);
  EXPECT_EQ(c.find_span(-1.0), 3);
  EXPECT_EQ(c.find_span(0.29), 3);
  EXPECT_EQ(c.find_span(0.3), 5);  // double knot: span [u_5, u_6)
  EXPECT_EQ(c.find_span(0.69), 5);
  EXPECT_EQ(c.find_span(0.7), 6);
  EXPECT_EQ(c.find_span(1.0), 6);
  EXPECT_EQ(c.find_span(2.0), 6);
}

// ---- evaluation ------------------------------------------------------------------------------

// Rational evaluation matches the definition sum N w P / sum N w (with the naive basis).
TEST(NurbsEvaluate, MatchesDefinition) {
  std::mt19937_64 rng(12);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  for (int degree = 1; degree <= 3; ++degree)
    for (bool rational : {false, true})
      for (int trial = 0; trial < 10; ++trial) {
        const NurbsCurve c = random_curve(degree, degree + 2 + trial, 4, rational, rng);
        EXPECT_EQ(c.is_rational(), rational);
        for (int s = 0; s < 10; ++s) {
          const double u = c.u_min() + (c.u_max() - c.u_min()) * (s == 9 ? 1.0 : unit(rng));
          Eigen::VectorXd num = Eigen::VectorXd::Zero(4);
          double den = 0.0;
          for (int j = 0; j < c.num_control_points(); ++j) {
            const double nw = naive_basis(c.knots(), j, degree, u) * c.weights()[j];
            num += nw * c.control_points().col(j);
            den += nw;
          }
          EXPECT_LE((c.point(u) - num / den).norm(), 1e-12) << "u " << u;
        }
      }
}

// Derivative d equals the central finite difference of derivative d - 1 (away from knots).
TEST(NurbsEvaluate, DerivativesMatchFiniteDifferences) {
  std::mt19937_64 rng(13);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const double h = 1e-5;
  for (int degree = 1; degree <= 3; ++degree)
    for (bool rational : {false, true})
      for (int trial = 0; trial < 10; ++trial) {
        const int dim = trial % 2 ? 3 : 14;
        const NurbsCurve c = random_curve(degree, degree + 2 + trial, dim, rational, rng);
        Eigen::MatrixXd d0(dim, 4), dp(dim, 4), dm(dim, 4);
        int checked = 0;
        for (int s = 0; s < 200 && checked < 10; ++s) {
          const double u = c.u_min() + (c.u_max() - c.u_min()) * unit(rng);
          if (min_distance_to_knots(c, u) < 10 * h) continue;
          ++checked;
          c.evaluate(u, 3, d0);
          c.evaluate(u + h, 3, dp);
          c.evaluate(u - h, 3, dm);
          for (int d = 1; d <= 3; ++d) {
            const Eigen::VectorXd fd = (dp.col(d - 1) - dm.col(d - 1)) / (2 * h);
            const double scale = 1.0 + d0.col(d).norm() + dp.col(std::min(d + 1, 3)).norm();
            EXPECT_LE((fd - d0.col(d)).norm(), 1e-6 * scale)
                << "degree " << degree << (rational ? " rational" : "") << " derivative " << d
                << " at u " << u;
          }
          if (!rational) {
            for (int d = degree + 1; d <= 3; ++d) EXPECT_EQ(d0.col(d).norm(), 0.0);
          }
          // Lower orders give the same leading columns.
          Eigen::MatrixXd low(dim, 2);
          c.evaluate(u, 1, low);
          EXPECT_LE((low - d0.leftCols(2)).norm(), 1e-14 * (1 + d0.leftCols(2).norm()));
        }
        EXPECT_GE(checked, 5);
      }
}

TEST(NurbsEvaluate, ClampsParameterAndAcceptsWiderOutput) {
  std::mt19937_64 rng(14);
  const NurbsCurve c = random_curve(3, 7, 3, true, rng);
  EXPECT_EQ(c.point(c.u_max() + 1.0), c.point(c.u_max()));
  EXPECT_EQ(c.point(c.u_min() - 1.0), c.point(c.u_min()));
  EXPECT_LE((c.point(c.u_min()) - c.control_points().col(0)).norm(), 1e-15);
  EXPECT_LE((c.point(c.u_max()) - c.control_points().col(6)).norm(), 1e-15);
  Eigen::Matrix<double, 3, 4> fixed;  // fixed-size output binds to Ref<MatrixXd>
  c.evaluate(0.5 * (c.u_min() + c.u_max()), 3, fixed);
  Eigen::MatrixXd dynamic(3, 4);
  c.evaluate(0.5 * (c.u_min() + c.u_max()), 3, dynamic);
  EXPECT_EQ((fixed - dynamic).norm(), 0.0);
}

// ---- arc length ------------------------------------------------------------------------------

TEST(NurbsArcLength, QuarterCircle) {
  const double r = 0.37;
  const double s = std::sqrt(0.5);
  Eigen::MatrixXd P(2, 3);
  P << r, r, 0, 0, r, r;
  const NurbsCurve c(2, {0, 0, 0, 1, 1, 1}, P, Eigen::Vector3d(1, s, 1));
  EXPECT_TRUE(c.is_rational());
  for (int i = 0; i <= 10; ++i) EXPECT_NEAR(c.point(i / 10.0).norm(), r, 1e-15);
  EXPECT_NEAR(c.arc_length(), kPi / 2 * r, 1e-9);
  EXPECT_NEAR(c.arc_length(0.0, 1.0, 1e-13), kPi / 2 * r, 1e-13);
  // By symmetry the parameter 1/2 is the 45 degree point.
  EXPECT_NEAR(c.arc_length(0.0, 0.5), kPi / 4 * r, 1e-9);
  EXPECT_NEAR(c.arc_length(0.5, 0.0), -kPi / 4 * r, 1e-9);
  EXPECT_EQ(c.arc_length(0.3, 0.3), 0.0);
}

TEST(NurbsArcLength, StraightLineFitIsTheChord) {
  const Eigen::Vector3d a(0.1, -0.2, 0.3), b(0.9, 0.4, -0.5);
  Eigen::MatrixXd W(3, 2);
  W << a, b;
  const NurbsFitResult two = fit_nurbs(W);
  EXPECT_NEAR(two.curve.arc_length(), (b - a).norm(), 1e-14);
  EXPECT_LE((two.curve.point(0.5) - 0.5 * (a + b)).norm(), 1e-15);  // constant speed
  // Collinear, unevenly spaced waypoints: chord-length parameters and the Bessel tangents
  // reproduce the line at constant speed.
  Eigen::MatrixXd L(3, 5);
  const double t[5] = {0.0, 0.1, 0.35, 0.5, 1.0};
  for (int i = 0; i < 5; ++i) L.col(i) = a + t[i] * (b - a);
  const NurbsFitResult line = fit_nurbs(L);
  EXPECT_NEAR(line.curve.arc_length(), (b - a).norm(), 1e-14);
  for (int i = 0; i < 5; ++i) EXPECT_NEAR(line.parameters[i], t[i], 1e-15);
  Eigen::MatrixXd d(3, 3);
  line.curve.evaluate(0.77, 2, d);
  EXPECT_LE((d.col(1) - (b - a)).norm(), 1e-13);
  EXPECT_LE(d.col(2).norm(), 1e-12);
}

TEST(NurbsArcLength, RandomCurvesMatchDensePolyline) {
  std::mt19937_64 rng(15);
  for (int degree = 1; degree <= 3; ++degree)
    for (bool rational : {false, true}) {
      const NurbsCurve c = random_curve(degree, 8, 3, rational, rng);
      const double u0 = c.u_min(), u1 = c.u_max();
      const double length = c.arc_length();
      // Polyline with N and 2N segments, Richardson-extrapolated (error O(h^4)); segments are
      // aligned with the knots so the polyline's vertices include every knot.
      auto polyline = [&](int per_span) {
        double sum = 0.0;
        const auto& U = c.knots();
        for (std::size_t k = 0; k + 1 < U.size(); ++k) {
          if (!(U[k + 1] > U[k])) continue;
          Eigen::VectorXd prev = c.point(U[k]);
          for (int i = 1; i <= per_span; ++i) {
            const Eigen::VectorXd next = c.point(U[k] + (U[k + 1] - U[k]) * i / per_span);
            sum += (next - prev).norm();
            prev = next;
          }
        }
        return sum;
      };
      const double p1 = polyline(2000), p2 = polyline(4000);
      const double reference = (4 * p2 - p1) / 3;
      EXPECT_NEAR(length, reference, 1e-6 * reference)
          << "degree " << degree << (rational ? " rational" : "");
      EXPECT_LE(p2, length * (1 + 1e-12));  // a polyline is never longer than the curve
      // Additivity.
      const double um = u0 + 0.37 * (u1 - u0);
      EXPECT_NEAR(c.arc_length(u0, um) + c.arc_length(um, u1), length, 1e-9 * length);
    }
}

// ---- fit ------------------------------------------------------------------------------------

void expect_interpolates(const NurbsFitResult& fit, const Eigen::MatrixXd& W) {
  const int n = static_cast<int>(W.cols()) - 1;
  ASSERT_EQ(static_cast<int>(fit.parameters.size()), n + 1);
  EXPECT_EQ(fit.curve.degree(), 3);
  EXPECT_EQ(fit.curve.num_control_points(), n + 3);
  EXPECT_EQ(static_cast<int>(fit.curve.knots().size()), n + 7);
  EXPECT_EQ(fit.parameters.front(), 0.0);
  EXPECT_EQ(fit.parameters.back(), 1.0);
  // Eq. 10 parameters and Eq. 9 knots.
  double total = 0.0;
  for (int i = 1; i <= n; ++i) total += (W.col(i) - W.col(i - 1)).norm();
  double acc = 0.0;
  for (int i = 0; i <= n; ++i) {
    if (i > 0) acc += (W.col(i) - W.col(i - 1)).norm();
    EXPECT_NEAR(fit.parameters[i], acc / total, 1e-14);
    EXPECT_EQ(fit.curve.knots()[i + 3], fit.parameters[i]);
  }
  for (int i = 0; i < 3; ++i) EXPECT_EQ(fit.curve.knots()[i], 0.0);
  for (int i = n + 4; i <= n + 6; ++i) EXPECT_EQ(fit.curve.knots()[i], 1.0);
  // Control polygon [p_0, d_1 .. d_{n+1}, p_n] (Eq. 13).
  EXPECT_EQ(fit.curve.control_points().col(0), W.col(0));
  EXPECT_EQ(fit.curve.control_points().col(n + 2), W.col(n));
  double worst = 0.0;
  for (int i = 0; i <= n; ++i)
    worst = std::max(worst, (fit.curve.point(fit.parameters[i]) - W.col(i)).norm());
  EXPECT_LE(worst, 1e-9);
  EXPECT_LE(fit.max_waypoint_error, 1e-9);
  EXPECT_NEAR(fit.max_waypoint_error, worst, 1e-15);
}

TEST(FitNurbs, PassesThroughRandomWaypoints) {
  std::mt19937_64 rng(21);
  for (int dim : {1, 3, 14})
    for (int count : {2, 3, 4, 5, 12, 40, 500}) {
      SCOPED_TRACE("dim " + std::to_string(dim) + " count " + std::to_string(count));
      const Eigen::MatrixXd W = random_waypoints(dim, count, rng);
      expect_interpolates(fit_nurbs(W), W);
    }
}

TEST(FitNurbs, GivenEndTangentsAreMatchedExactly) {
  std::mt19937_64 rng(22);
  std::uniform_real_distribution<double> coord(-2.0, 2.0), weight(0.4, 2.5);
  for (int dim : {3, 14})
    for (int count : {2, 3, 7, 25})
      for (bool weighted : {false, true}) {
        SCOPED_TRACE("dim " + std::to_string(dim) + " count " + std::to_string(count) +
                     (weighted ? " weighted" : ""));
        const Eigen::MatrixXd W = random_waypoints(dim, count, rng);
        NurbsFitParams params;
        params.start_tangent = Eigen::VectorXd(dim);
        params.end_tangent = Eigen::VectorXd(dim);
        for (int a = 0; a < dim; ++a) {
          (*params.start_tangent)[a] = coord(rng);
          (*params.end_tangent)[a] = coord(rng);
        }
        if (weighted) {
          params.weights = Eigen::VectorXd(count + 2);
          for (int j = 0; j < count + 2; ++j) (*params.weights)[j] = weight(rng);
        }
        const NurbsFitResult fit = fit_nurbs(W, params);
        expect_interpolates(fit, W);
        EXPECT_EQ(fit.curve.is_rational(), weighted);
        Eigen::MatrixXd d(dim, 2);
        fit.curve.evaluate(0.0, 1, d);
        EXPECT_LE((d.col(1) - *params.start_tangent).norm(), 1e-9);
        fit.curve.evaluate(1.0, 1, d);
        EXPECT_LE((d.col(1) - *params.end_tangent).norm(), 1e-9);
      }
}

TEST(FitNurbs, EstimatedTangentsAreTheBesselParabola) {
  // Waypoints on a parabola in u with chord-length parameters: take points whose chord
  // parameters are known, i.e. any three points; the Bessel tangent is the derivative of the
  // interpolating parabola p(u) at u = 0 and u = 1.
  Eigen::MatrixXd W(2, 3);
  W << 0.0, 1.0, 3.0, 0.0, 1.0, 0.0;
  const NurbsFitResult fit = fit_nurbs(W);
  const double u1 = fit.parameters[1];
  // Parabola through (0, p0), (u1, p1), (1, p2): p(u) = p0 + b u + c u^2.
  const Eigen::Vector2d p0 = W.col(0), p1 = W.col(1), p2 = W.col(2);
  const Eigen::Vector2d c = ((p2 - p0) - (p1 - p0) / u1) / (1.0 - u1);
  const Eigen::Vector2d b = (p1 - p0) / u1 - c * u1;
  Eigen::MatrixXd d(2, 2);
  fit.curve.evaluate(0.0, 1, d);
  EXPECT_LE((d.col(1) - b).norm(), 1e-12);
  fit.curve.evaluate(1.0, 1, d);
  EXPECT_LE((d.col(1) - (b + 2 * c)).norm(), 1e-12);
}

// Independent check of the O(n) solver: the same interpolation problem written as a dense
// (n+3) x (n+3) linear system from the naive basis values (rows C(u_i) = p_i for all i and the
// end-derivative rows C'(0) = t_0, C'(1) = t_n, in the homogeneous form
// sum_j N_j w_j (P_j - p_i) = 0 and sum_j N_j' w_j (P_j - p_0) = w_0 t_0), solved with Eigen's
// partial-pivoting LU and with Householder QR. Nothing here shares code with fit_nurbs's
// parameter-to-tridiagonal reduction or its Thomas elimination, so agreement to 1e-9 checks
// the end-condition indexing (Δ_3, Δ_{n+2}), the row assembly and the elimination at once.
TEST(FitNurbs, ThomasSolutionEqualsDenseSolution) {
  std::mt19937_64 rng(23);
  std::uniform_real_distribution<double> weight(0.5, 2.0), coord(-1.0, 1.0);
  for (int count : {2, 3, 4, 9, 30})
    for (bool weighted : {false, true})
      for (bool given : {false, true}) {
        SCOPED_TRACE("count " + std::to_string(count) + (weighted ? " weighted" : "") +
                     (given ? " given tangents" : ""));
        const int dim = 3, n = count - 1, m = n + 3;
        const Eigen::MatrixXd W = random_waypoints(dim, count, rng);
        NurbsFitParams params;
        if (given) {
          params.start_tangent = Eigen::VectorXd(dim);
          params.end_tangent = Eigen::VectorXd(dim);
          for (int a = 0; a < dim; ++a) {
            (*params.start_tangent)[a] = coord(rng);
            (*params.end_tangent)[a] = coord(rng);
          }
        }
        Eigen::VectorXd w = Eigen::VectorXd::Ones(m);
        if (weighted) {
          for (int j = 0; j < m; ++j) w[j] = weight(rng);
          params.weights = w;
        }
        const NurbsFitResult fit = fit_nurbs(W, params);
        // The tangents the fit used (given, or its estimate): the dense system gets the same.
        Eigen::VectorXd t0, tn;
        if (given) {
          t0 = *params.start_tangent;
          tn = *params.end_tangent;
        } else {
          Eigen::MatrixXd d(dim, 2);
          fit.curve.evaluate(0.0, 1, d);
          t0 = d.col(1);
          fit.curve.evaluate(1.0, 1, d);
          tn = d.col(1);
        }
        const std::vector<double>& U = fit.curve.knots();
        const std::vector<double>& u = fit.parameters;
        Eigen::MatrixXd A = Eigen::MatrixXd::Zero(m, m);
        Eigen::MatrixXd B = Eigen::MatrixXd::Zero(m, dim);
        int row = 0;
        for (int i = 0; i <= n; ++i, ++row) {
          double sum = 0.0;
          for (int j = 0; j < m; ++j) {
            A(row, j) = naive_basis(U, j, 3, u[i]) * w[j];
            sum += A(row, j);
          }
          B.row(row) = sum * W.col(i).transpose();
        }
        for (int end = 0; end < 2; ++end, ++row) {
          const double ue = end == 0 ? 0.0 : 1.0;
          // Derivatives at the clamped ends: one-sided; at u = 1 the naive basis closes the last
          // span, and its derivative recursion follows the same convention.
          const Eigen::VectorXd p = end == 0 ? W.col(0) : W.col(n);
          const Eigen::VectorXd t = end == 0 ? t0 : tn;
          const double we = end == 0 ? w[0] : w[m - 1];
          double sum = 0.0;
          for (int j = 0; j < m; ++j) {
            A(row, j) = naive_basis_derivative(U, j, 3, 1, ue) * w[j];
            sum += A(row, j);
          }
          B.row(row) = (sum * p + we * t).transpose();
        }
        const Eigen::MatrixXd lu = A.partialPivLu().solve(B).transpose();
        const Eigen::MatrixXd qr = A.householderQr().solve(B).transpose();
        EXPECT_LE((lu - fit.curve.control_points()).cwiseAbs().maxCoeff(), 1e-9);
        EXPECT_LE((qr - fit.curve.control_points()).cwiseAbs().maxCoeff(), 1e-9);
      }
}

// The seed paper's own system (Eqs. 8, 11), written literally with its knot-span formulas:
// row 1 d_1 = e_1 = p_0 + Δ_3/3 p_0', rows i = 2..n a_i d_{i-1} + b_i d_i + c_i d_{i+1} = e_i,
// row n+1 d_{n+1} = e_{n+1} = p_n - Δ_{n+2}/3 p_n', with Δ_i = u_{i+1} - u_i on the knot
// vector. The OCR of the paper omits the interior right-hand side; the textbook form (these
// a, b, c are the basis values at u_{i+2} times Δ_{i+1} + Δ_{i+2}) is e_i = (Δ_{i+1} + Δ_{i+2})
// p_{i-1}. Solved densely here; fit_nurbs must give the same control points.
TEST(FitNurbs, EqualsThePapersTridiagonalSystem) {
  std::mt19937_64 rng(24);
  for (int count : {3, 4, 8, 20}) {
    SCOPED_TRACE("count " + std::to_string(count));
    const int dim = 3, n = count - 1;
    const Eigen::MatrixXd W = random_waypoints(dim, count, rng);
    NurbsFitParams params;
    params.start_tangent = Eigen::Vector3d(0.3, -1.0, 0.5);
    params.end_tangent = Eigen::Vector3d(-0.7, 0.2, 1.1);
    const NurbsFitResult fit = fit_nurbs(W, params);
    const std::vector<double>& u = fit.curve.knots();
    auto D = [&](int i) { return u[i + 1] - u[i]; };
    Eigen::MatrixXd A = Eigen::MatrixXd::Zero(n + 1, n + 1);  // unknowns d_1..d_{n+1}
    Eigen::MatrixXd E(n + 1, dim);
    A(0, 0) = 1.0;
    E.row(0) = (W.col(0) + D(3) / 3 * *params.start_tangent).transpose();
    for (int i = 2; i <= n; ++i) {
      const double a = D(i + 2) * D(i + 2) / (D(i) + D(i + 1) + D(i + 2));
      const double b = D(i + 2) * (D(i) + D(i + 1)) / (D(i) + D(i + 1) + D(i + 2)) +
                       D(i + 1) * (D(i + 2) + D(i + 3)) / (D(i + 1) + D(i + 2) + D(i + 3));
      const double c = D(i + 1) * D(i + 1) / (D(i + 1) + D(i + 2) + D(i + 3));
      A(i - 1, i - 2) = a;
      A(i - 1, i - 1) = b;
      A(i - 1, i) = c;
      E.row(i - 1) = ((D(i + 1) + D(i + 2)) * W.col(i - 1)).transpose();
    }
    A(n, n) = 1.0;
    E.row(n) = (W.col(n) - D(n + 2) / 3 * *params.end_tangent).transpose();
    const Eigen::MatrixXd d = A.partialPivLu().solve(E).transpose();
    // Eq. 13: control polygon [p_0, d_1 .. d_{n+1}, p_n].
    EXPECT_LE((d - fit.curve.control_points().middleCols(1, n + 1)).cwiseAbs().maxCoeff(), 1e-9);
  }
}

// Seed-paper test shape: y = A sin(x) sampled at 20 points.
TEST(FitNurbs, SinusoidStaysOnTheShape) {
  const double A = 0.05, x_end = 0.3;  // metres: 0.3 m long, 5 cm amplitude, one period
  const double k = 2 * kPi / x_end;
  const int count = 20;
  Eigen::MatrixXd W(2, count);
  for (int i = 0; i < count; ++i) {
    const double x = x_end * i / (count - 1);
    W(0, i) = x;
    W(1, i) = A * std::sin(k * x);
  }
  const NurbsFitResult fit = fit_nurbs(W);
  expect_interpolates(fit, W);
  // Distance from C(u) to the graph: Newton on d/dx |(x, A sin kx) - c|^2 / 2 = 0 from x = c_x.
  auto distance = [&](const Eigen::VectorXd& c) {
    double x = c[0];
    for (int it = 0; it < 20; ++it) {
      const double y = A * std::sin(k * x), dy = A * k * std::cos(k * x);
      const double ddy = -A * k * k * std::sin(k * x);
      const double g = (x - c[0]) + (y - c[1]) * dy;
      const double dg = 1.0 + dy * dy + (y - c[1]) * ddy;
      x -= g / dg;
    }
    return std::hypot(x - c[0], A * std::sin(k * x) - c[1]);
  };
  double worst = 0.0, worst_mid = 0.0;
  for (int i = 0; i + 1 < count; ++i)
    for (int s = 1; s < 8; ++s) {
      const double u = fit.parameters[i] + (fit.parameters[i + 1] - fit.parameters[i]) * s / 8;
      const double d = distance(fit.curve.point(u));
      worst = std::max(worst, d);
      if (s == 4) worst_mid = std::max(worst_mid, d);
    }
  // Worst in the two end spans (Bessel end tangents, O(h^3)): about 7e-5; inside ~1e-5.
  EXPECT_LE(worst_mid, 1e-4);
  EXPECT_LE(worst, 1e-4);
  RecordProperty("sinusoid_max_deviation", std::to_string(worst));
}

// Seed-paper test shape: a spatial circular arc (radius 0.1 m, 120 degrees, 15 points).
TEST(FitNurbs, SpatialCircularArcStaysOnTheCircle) {
  const double r = 0.1, angle = 2 * kPi / 3;
  const int count = 15;
  const Eigen::Vector3d centre(0.4, -0.1, 0.25);
  const Eigen::Vector3d e1 = Eigen::Vector3d(1, 1, 0).normalized();
  const Eigen::Vector3d normal = Eigen::Vector3d(-1, 1, 1.5).normalized();
  const Eigen::Vector3d e2 = normal.cross(e1).normalized();
  const Eigen::Vector3d e1p = e2.cross(normal);
  Eigen::MatrixXd W(3, count);
  for (int i = 0; i < count; ++i) {
    const double a = angle * i / (count - 1);
    W.col(i) = centre + r * (std::cos(a) * e1p + std::sin(a) * e2);
  }
  const NurbsFitResult fit = fit_nurbs(W);
  expect_interpolates(fit, W);
  double worst = 0.0;
  for (int i = 0; i + 1 < count; ++i)
    for (int s = 1; s < 8; ++s) {
      const double u = fit.parameters[i] + (fit.parameters[i + 1] - fit.parameters[i]) * s / 8;
      const Eigen::Vector3d v = fit.curve.point(u) - centre;
      const double off_plane = v.dot(normal);
      const double in_plane = (v - off_plane * normal).norm();
      worst = std::max(worst, std::hypot(off_plane, in_plane - r));
    }
  EXPECT_LE(worst, 1e-4);
  EXPECT_NEAR(fit.curve.arc_length(), r * angle, 1e-4);
  RecordProperty("arc_max_deviation", std::to_string(worst));
}

// ---- errors ---------------------------------------------------------------------------------

TEST(FitNurbs, InvalidInputs) {
  Eigen::MatrixXd W(3, 5);
  W << 0, 1, 2, 3, 4,  //
      0, 1, 0, 1, 0,   //
      0, 0, 1, 1, 2;
  expect_error([&] { fit_nurbs(W.leftCols(1)); }, "at least 2 waypoints, got 1");
  expect_error([&] { fit_nurbs(Eigen::MatrixXd(3, 0)); }, "at least 2 waypoints, got 0");
  expect_error([&] { fit_nurbs(Eigen::MatrixXd(0, 3)); }, "dimension 0");
  {
    Eigen::MatrixXd bad = W;
    bad(1, 2) = std::nan("");
    expect_error([&] { fit_nurbs(bad); }, "waypoint 2, axis 1 is not finite");
    bad = W;
    bad(2, 4) = -INFINITY;
    expect_error([&] { fit_nurbs(bad); }, "waypoint 4, axis 2 is not finite");
    bad = W;
    bad.col(4) = bad.col(3);
    expect_error([&] { fit_nurbs(bad); }, "waypoint 4 repeats waypoint 3");
    bad = W;
    bad.col(1) = bad.col(0);
    expect_error([&] { fit_nurbs(bad); }, "waypoint 1 repeats waypoint 0");
  }
  {
    NurbsFitParams p;
    p.start_tangent = Eigen::VectorXd::Ones(2);
    expect_error([&] { fit_nurbs(W, p); }, "start_tangent has size 2, expected 3");
  }
  {
    NurbsFitParams p;
    p.end_tangent = Eigen::VectorXd::Ones(4);
    expect_error([&] { fit_nurbs(W, p); }, "end_tangent has size 4, expected 3");
  }
  {
    NurbsFitParams p;
    p.end_tangent = Eigen::Vector3d(1, std::nan(""), 0);
    expect_error([&] { fit_nurbs(W, p); }, "end_tangent axis 1 is not finite");
  }
  {
    NurbsFitParams p;
    p.weights = Eigen::VectorXd::Ones(5);
    expect_error([&] { fit_nurbs(W, p); }, "weights has size 5, expected 7");
  }
  {
    NurbsFitParams p;
    p.weights = Eigen::VectorXd::Ones(7);
    (*p.weights)[3] = 0.0;
    expect_error([&] { fit_nurbs(W, p); }, "weight 3 must be finite and > 0");
  }
}

TEST(NurbsCurve, InvalidConstruction) {
  const Eigen::MatrixXd P = Eigen::MatrixXd::Zero(2, 4);
  expect_error(
      [&] {
        NurbsCurve(4, {0, 0, 0, 0, 0, 1, 1, 1, 1, 1}, Eigen::MatrixXd::Zero(2, 5));
      },
      "degree 4 is not supported");
  expect_error(
      [&] {
        NurbsCurve(0, {0, 1}, Eigen::MatrixXd::Zero(2, 1));
      },
      "degree 0 is not supported");
  expect_error([&] { NurbsCurve(3, {0, 0, 0, 0, 1, 1, 1}, P); }, "7 knots, expected 8");
  expect_error(
      [&] {
        NurbsCurve(3, {0, 0, 0, 0, 1, 1, 1, 1}, Eigen::MatrixXd::Zero(2, 3));
      },
      "at least 4 control points, got 3");
  expect_error([&] { NurbsCurve(2, {0, 0, 0.1, 0.5, 1, 1, 1}, P); }, "not clamped");
  expect_error([&] { NurbsCurve(2, {0, 0, 0, 0.5, 1, 1, 0.9}, P); }, "non-decreasing");
  expect_error(
      [&] {
        NurbsCurve(2, {0, 0, 0, 0.6, 0.4, 1, 1}, Eigen::MatrixXd::Zero(2, 4));
      },
      "knot 4 (0.40000000000000002) is smaller than knot 3");
  expect_error([&] { NurbsCurve(1, {0, 0, 0.5, 0.5, 1, 1}, P); }, "interior knot 2");
  expect_error([&] { NurbsCurve(2, {0, 0, 0, std::nan(""), 1, 1, 1}, P); }, "knot 3 is not finite");
  expect_error(
      [&] {
        NurbsCurve(2, {0, 0, 0, 0.5, 1, 1, 1}, P, Eigen::VectorXd::Ones(3));
      },
      "3 weights, expected 4");
  expect_error(
      [&] {
        NurbsCurve(2, {0, 0, 0, 0.5, 1, 1, 1}, P, Eigen::Vector4d(1, 1, -0.5, 1));
      },
      "weight 2 must be finite and > 0");
  Eigen::MatrixXd bad = P;
  bad(1, 3) = INFINITY;
  expect_error(
      [&] {
        NurbsCurve(2, {0, 0, 0, 0.5, 1, 1, 1}, bad);
      },
      "control point 3, axis 1 is not finite");

  const NurbsCurve c(2, {0, 0, 0, 0.5, 1, 1, 1}, P);
  Eigen::MatrixXd out(2, 5);
  expect_error([&] { c.evaluate(0.5, 4, out); }, "order 4");
  Eigen::MatrixXd small(3, 2);
  expect_error([&] { c.evaluate(0.5, 1, small); }, "output is 3 x 2, expected 2 x 2");
  expect_error([&] { c.evaluate(std::nan(""), 1, out); }, "not finite");
  Eigen::Matrix4d ders;
  expect_error([&] { c.basis(1, 0.5, 1, ders); }, "knot span 1");
  expect_error([&] { c.arc_length(0, 1, 0.0); }, "tolerance must be > 0");
  expect_error([&] { NurbsCurve().point(0.0); }, "empty curve");
  expect_error([&] { NurbsCurve().arc_length(); }, "empty curve");
}

}  // namespace
}  // namespace trajcal
