// Feed-rate planning and 1 kHz interpolation along a NURBS curve (feedrate.hpp, DESIGN.md
// "NURBS trajectory", dual-arm paper §3.2).
//
// Algorithm
// 1. Look-ahead grid. Every non-empty knot span is cut into n_sub equal parameter intervals
//    (about 4000 intervals in all, 16..256 per span); arc length s(u) at the nodes by 5-point
//    Gauss-Legendre of |C'| per interval. At each node, with σ = |C'| and the arc-length
//    derivatives x_s, x_ss, x_sss (chain rule through u_s = 1/σ, u_ss, u_sss):
//      κ = sqrt(|C'|²|C''|² − (C'·C'')²) / |C'|³ (n-D),
//      V_lim = min( max_feed,
//                   chord bound (2/T) sqrt(ρ² − (ρ − δ)²), ρ = 1/κ (2ρ/T when ρ <= δ),
//                   v_i / |x_s,i|                           per-axis velocity,
//                   sqrt(0.7 a_i / |x_ss,i|)                70 % of a_i centripetal,
//                   cbrt(0.4 j_i / |x_sss,i|), 0.4 j_i / (3 |x_ss,i| A)   80 % of j_i ),
//    times (1 − 1e-6). The tangential parts get the other 30 % / 20 % through global path
//    limits A = min(max_path_acceleration, min_i 0.3 a_i / max|x_s,i|) and
//    J = min(max_path_jerk, min_i 0.2 j_i / max|x_s,i|) (kAccTangential, ...), because
//      ẍ_i = x_ss,i V² + x_s,i V̇,   x⃛_i = x_sss,i V³ + 3 x_ss,i V V̇ + x_s,i V̈.
//    Corners: prominent (10 %) local minima, below max_feed, of the curvature-caused part of
//    V_lim (chord, centripetal acceleration and jerk terms).
// 2. Profile. V_lim is eroded by one period and one grid interval (sliding minimum over
//    ±(2 T V_max + 2 Δs) in s); forward/backward passes on V² with |dV²/ds| <= 2A give the
//    time-optimal acceleration-limited profile (piecewise constant acceleration in time, 0 at
//    both ends); it is then filtered in time by a moving average of width τ = 2A/J. The
//    filtered profile has |V̇| <= A, |V̈| <= 2A/τ = J, the same length, rest at both ends and
//    duration + τ. V_f(t) is the mean of V over [t − τ, t], whose positions lie around s_f(t);
//    V_f(t) <= V_lim(s_f(t)) is enforced by checking the filtered profile and lowering the
//    bound on the window's positions where it fails, then redoing the passes (build_profile;
//    fallback: erosion by τ V_max, which guarantees it outright). The filtered profile is
//    stored exactly as piecewise constant-jerk segments (breakpoints t_i and t_i + τ), then
//    uniformly slowed by α = N T / duration >= 1 (N = ceil(duration / T)) so that the end is
//    reached exactly at t = N T; slowing only lowers V, V̇, V̈.
// 3. Interpolation (NurbsInterpolator): Taylor predictor + Newton on the arc length, chain rule
//    for the derivatives (see feedrate.hpp).
// 4. Verification: per-axis limits and the chord error are checked on the samples; where a
//    sample exceeds a limit by more than 1e-6 relative (the grid can miss a narrow curvature
//    peak), V_lim is lowered around it and the plan is redone (at most 6 times), else
//    Infeasible with a message.
// Feed fluctuation |ΔS/(V T) − 1|: ΔS is the arc length between consecutive samples (5-point
// Gauss-Legendre, independent of the interpolator's 3-point rule) and V T is the profile's own
// increment s(t_{k+1}) − s(t_k) (= V T at constant feed). Excluded: the last step (which snaps
// onto u_max) and steps whose V T is below max(1e-9 max_feed T, 1e-10 L), where it is at the
// level of the double rounding of s itself (only in the first/last milliseconds, at rest).
#include "planners/feedrate.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <limits>
#include <sstream>

#include "problems/error.hpp"

namespace trajcal {
namespace {

template <typename... Args>
std::string cat(const Args&... args) {
  std::ostringstream os;
  os.precision(10);
  (os << ... << args);
  return os.str();
}

void check_positive(double value, const char* name) {
  if (!std::isfinite(value) || !(value > 0.0))
    throw Error(cat("FeedrateParams.", name, " must be finite and > 0, got ", value));
}

void check_axis(const Eigen::VectorXd& v, const char* name, int dim) {
  if (v.size() == 0) return;
  if (v.size() != dim)
    throw Error(cat("FeedrateParams.", name, " has size ", v.size(),
                    ", expected the curve dimension ", dim, " (or empty for no limit)"));
  for (int i = 0; i < dim; ++i)
    if (!std::isfinite(v[i]) || !(v[i] > 0.0))
      throw Error(cat("FeedrateParams.", name, "[", i, "] must be finite and > 0, got ", v[i]));
}

constexpr double kGauss3X[3] = {-0.7745966692414834, 0.0, 0.7745966692414834};
constexpr double kGauss3W[3] = {5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0};
constexpr double kGauss5X[5] = {-0.9061798459386640, -0.5384693101056831, 0.0, 0.5384693101056831,
                                0.9061798459386640};
constexpr double kGauss5W[5] = {0.2369268850561891, 0.4786286704993665, 0.5688888888888889,
                                0.4786286704993665, 0.2369268850561891};

// 5-point Gauss-Legendre of |C'| over [u0, u1], split at the knots in between (the curve
// is only C^(p-multiplicity) there).
double gauss5_length(const NurbsCurve& c, double u0, double u1, Eigen::MatrixXd& buf) {
  const std::vector<double>& knots = c.knots();
  std::size_t idx = static_cast<std::size_t>(c.find_span(u0));
  double total = 0.0, a = u0;
  for (;;) {
    const double b = std::min(u1, knots[idx + 1]);
    const double h = 0.5 * (b - a), m = 0.5 * (a + b);
    double sum = 0.0;
    for (int g = 0; g < 5; ++g) {
      c.evaluate(m + h * kGauss5X[g], 1, buf);
      sum += kGauss5W[g] * buf.col(1).norm();
    }
    total += sum * h;
    if (b >= u1 || idx + 2 >= knots.size()) break;
    a = b;
    ++idx;
  }
  return total;
}

// Acceleration-limited (unfiltered) profile: piecewise constant acceleration in time.
struct RawProfile {
  std::vector<double> t, s, v, a;  // segment starts (+ final node for t, s, v)
  double t_end = 0.0, length = 0.0;

  void eval(double time, std::size_t& c, double& S, double& V, double& A) const {
    if (time <= 0.0) {
      S = 0.0, V = 0.0, A = 0.0;
      return;
    }
    if (time >= t_end) {
      S = length, V = 0.0, A = 0.0;
      return;
    }
    const std::size_t n = a.size();
    if (c >= n || t[c] > time) c = 0;
    while (c + 1 < n && t[c + 1] <= time) ++c;
    const double dt = time - t[c];
    S = s[c] + v[c] * dt + 0.5 * a[c] * dt * dt;
    V = v[c] + a[c] * dt;
    A = a[c];
  }
};

struct Grid {
  std::vector<double> u, s;
  std::vector<double> vlim;   // all bounds
  std::vector<double> vcurv;  // curvature-caused bounds only (corners)
  double A = 0.0, J = 0.0;    // effective path acceleration / jerk
  double max_ds = 0.0;
};

// Shares of the per-axis limits: ẍ_i = x_ss V² + x_s V̇ (tangential share kAccTangential,
// the centripetal part the rest), x⃛_i = x_sss V³ + 3 x_ss V V̇ + x_s V̈ (shares kJerkCubic,
// the rest, kJerkTangential). Any split in (0, 1) is safe; this one was the fastest of a
// small sweep on the 14-D benchmark paths (benches/bench_trajectory.cpp).
constexpr double kAccTangential = 0.3, kJerkCubic = 0.4, kJerkTangential = 0.2;

Grid build_grid(const NurbsCurve& curve, const FeedrateParams& P) {
  const int dim = curve.dimension();
  const int p = curve.degree();
  const std::vector<double>& knots = curve.knots();
  std::vector<std::pair<double, double>> spans;
  for (std::size_t i = p; i + 1 < knots.size() - p; ++i)
    if (knots[i + 1] > knots[i]) spans.emplace_back(knots[i], knots[i + 1]);
  if (spans.empty()) throw Error("plan_trajectory: curve has no non-empty knot span");
  const int n_sub = std::clamp(static_cast<int>(std::ceil(4000.0 / spans.size())), 16, 256);

  Grid g;
  g.u.reserve(spans.size() * n_sub + 1);
  for (const auto& [a, b] : spans)
    for (int k = 0; k < n_sub; ++k) g.u.push_back(a + (b - a) * k / n_sub);
  g.u.push_back(spans.back().second);
  const std::size_t n = g.u.size();

  Eigen::MatrixXd d(dim, 4), buf(dim, 2);
  g.s.assign(n, 0.0);
  for (std::size_t i = 1; i < n; ++i) {
    const double ds = gauss5_length(curve, g.u[i - 1], g.u[i], buf);
    g.s[i] = g.s[i - 1] + ds;
    g.max_ds = std::max(g.max_ds, ds);
  }

  // Arc-length derivatives at every node.
  Eigen::MatrixXd xs(dim, n), xss(dim, n), xsss(dim, n);
  std::vector<double> kappa(n, 0.0);
  std::vector<bool> degenerate(n, false);
  // |C'| can vanish at isolated parameters (e.g. a repeated end control point): such nodes
  // take the bounds of their nearest regular neighbour (the geometry in s is well defined
  // there, only the parametrisation is singular).
  const double sigma_ref = g.s.back() / (curve.u_max() - curve.u_min());
  for (std::size_t i = 0; i < n; ++i) {
    curve.evaluate(g.u[i], 3, d);
    const auto c1 = d.col(1), c2 = d.col(2), c3 = d.col(3);
    const double sig = c1.norm();
    if (!(sig > 1e-6 * sigma_ref) || !std::isfinite(sig)) {
      degenerate[i] = true;
      xs.col(i).setZero(), xss.col(i).setZero(), xsss.col(i).setZero();
      continue;
    }
    const double d12 = c1.dot(c2);
    const double sig1 = d12 / sig;
    const double sig2 = (c2.squaredNorm() + c1.dot(c3) - sig1 * sig1) / sig;
    const double us = 1.0 / sig, uss = -sig1 / (sig * sig * sig),
                 usss = -sig2 / std::pow(sig, 4) + 3.0 * sig1 * sig1 / std::pow(sig, 5);
    xs.col(i) = c1 * us;
    xss.col(i) = c2 * (us * us) + c1 * uss;
    xsss.col(i) = c3 * (us * us * us) + c2 * (3.0 * us * uss) + c1 * usss;
    // κ = sqrt(|C'|²|C''|² − (C'·C'')²) / |C'|³ = |x_ss| (computed as the norm of the part of
    // C'' normal to C', which avoids the cancellation of the first form on straight parts).
    kappa[i] = xss.col(i).norm();
  }

  const bool has_v = P.axis_velocity.size() > 0, has_a = P.axis_acceleration.size() > 0,
             has_j = P.axis_jerk.size() > 0;
  g.A = P.max_path_acceleration;
  g.J = P.max_path_jerk;
  for (int ax = 0; ax < dim; ++ax) {
    const double m = xs.row(ax).cwiseAbs().maxCoeff();
    if (!(m > 0.0)) continue;
    if (has_a) g.A = std::min(g.A, P.axis_acceleration[ax] * kAccTangential / m);
    if (has_j) g.J = std::min(g.J, P.axis_jerk[ax] * kJerkTangential / m);
  }

  const double T = P.sample_period, delta = P.chord_tolerance;
  const double margin = 1.0 - 1e-6;
  const double floor = 1e-9 * P.max_feed;
  g.vlim.assign(n, P.max_feed);
  g.vcurv.assign(n, P.max_feed);
  for (std::size_t i = 0; i < n; ++i) {
    if (degenerate[i]) continue;  // filled below
    double vc = P.max_feed;
    if (kappa[i] > 0.0) {
      const double rho = 1.0 / kappa[i];
      const double chord =
          rho > delta ? (2.0 / T) * std::sqrt(2.0 * rho * delta - delta * delta) : 2.0 * rho / T;
      vc = std::min(vc, chord);
    }
    double vl = vc;
    for (int ax = 0; ax < dim; ++ax) {
      const double a1 = std::abs(xs(ax, i)), a2 = std::abs(xss(ax, i)), a3 = std::abs(xsss(ax, i));
      if (has_v && a1 > 0.0) vl = std::min(vl, P.axis_velocity[ax] / a1);
      if (has_a && a2 > 0.0)
        vc = std::min(vc, std::sqrt(P.axis_acceleration[ax] * (1.0 - kAccTangential) / a2));
      if (has_j) {
        if (a3 > 0.0) vc = std::min(vc, std::cbrt(P.axis_jerk[ax] * kJerkCubic / a3));
        if (a2 > 0.0)
          vc = std::min(vc,
                        P.axis_jerk[ax] * (1.0 - kJerkCubic - kJerkTangential) / (3.0 * a2 * g.A));
      }
    }
    g.vcurv[i] = std::max(floor, vc * margin);
    g.vlim[i] = std::max(floor, std::min(vl, vc) * margin);
  }
  // Degenerate nodes: nearest regular neighbour (floor when the whole curve is degenerate).
  for (std::size_t i = 0; i < n; ++i) {
    if (!degenerate[i]) continue;
    std::size_t best = n;
    for (std::size_t dist = 1; dist < n && best == n; ++dist) {
      if (i >= dist && !degenerate[i - dist])
        best = i - dist;
      else if (i + dist < n && !degenerate[i + dist])
        best = i + dist;
    }
    g.vlim[i] = best < n ? g.vlim[best] : floor;
    g.vcurv[i] = best < n ? g.vcurv[best] : floor;
  }
  return g;
}

int count_corners(const std::vector<double>& v, double max_feed) {
  const double p = 1.10;  // prominence: 10 % on both sides
  int corners = 0;
  bool seeking_min = false;
  double hi = v.empty() ? 0.0 : v[0], lo = hi;
  for (double x : v) {
    if (!seeking_min) {
      hi = std::max(hi, x);
      if (x * p <= hi) seeking_min = true, lo = x;
    } else {
      lo = std::min(lo, x);
      if (x >= lo * p) {
        if (lo < max_feed * (1.0 - 1e-6)) ++corners;
        seeking_min = false, hi = x;
      }
    }
  }
  return corners;
}

// Sliding minimum of v over |s_j − s_i| <= R.
std::vector<double> erode(const std::vector<double>& s, const std::vector<double>& v, double R) {
  const std::size_t n = v.size();
  std::vector<double> out(n);
  std::deque<std::size_t> q;  // indices with increasing values
  std::size_t r = 0;
  for (std::size_t i = 0; i < n; ++i) {
    while (r < n && s[r] <= s[i] + R) {
      while (!q.empty() && v[q.back()] >= v[r]) q.pop_back();
      q.push_back(r++);
    }
    while (s[q.front()] < s[i] - R) q.pop_front();
    out[i] = v[q.front()];
  }
  return out;
}

// Step 2a: forward/backward passes on V² (|dV²/ds| <= 2A) under `lim`, rest at both ends;
// the result as piecewise constant-acceleration segments in time.
RawProfile raw_profile(const Grid& g, const std::vector<double>& lim) {
  const std::size_t n = g.s.size();
  const double A = g.A;
  std::vector<double> V(n);
  V[0] = 0.0;
  for (std::size_t i = 1; i < n; ++i)
    V[i] = std::min(lim[i], std::sqrt(V[i - 1] * V[i - 1] + 2.0 * A * (g.s[i] - g.s[i - 1])));
  V[n - 1] = 0.0;
  for (std::size_t i = n - 1; i-- > 0;)
    V[i] = std::min(V[i], std::sqrt(V[i + 1] * V[i + 1] + 2.0 * A * (g.s[i + 1] - g.s[i])));
  V[0] = 0.0;

  RawProfile raw;
  raw.length = g.s.back();
  double t = 0.0;
  for (std::size_t i = 0; i + 1 < n; ++i) {
    const double ds = g.s[i + 1] - g.s[i];
    if (!(ds > 0.0)) continue;
    const double vsum = V[i] + V[i + 1];
    if (!(vsum > 0.0)) throw Error("plan_trajectory: feed profile stalls (zero feed bound)");
    const double dt = 2.0 * ds / vsum;
    raw.t.push_back(t);
    raw.s.push_back(g.s[i]);
    raw.v.push_back(V[i]);
    raw.a.push_back((V[i + 1] - V[i]) / dt);
    t += dt;
  }
  raw.t_end = t;
  return raw;
}

// Step 2b: moving average of width τ (exact, as constant-jerk segments with breakpoints t_i
// and t_i + τ), then the uniform slow-down α >= 1 that puts the end at t = N T.
FeedProfile filter_profile(const RawProfile& raw, double tau, double T, long max_samples,
                           double& alpha_out) {
  std::vector<double> bp;
  {
    std::vector<double> b1 = raw.t, b2 = raw.t;
    b1.push_back(raw.t_end);
    b2.push_back(raw.t_end);
    for (double& x : b2) x += tau;
    bp.resize(b1.size() + b2.size());
    std::merge(b1.begin(), b1.end(), b2.begin(), b2.end(), bp.begin());
  }
  const double total = raw.t_end + tau;
  const long N = std::max(1L, static_cast<long>(std::ceil(total / T)));
  if (N + 1 > max_samples)
    throw Error(cat("plan_trajectory: the trajectory would need ", N + 1, " samples (duration ",
                    total, " s); raise the limits or the sample period"));
  const double alpha = N * T / total;
  alpha_out = alpha;

  FeedProfile prof;
  prof.length = raw.length;
  prof.duration = N * T;
  prof.segments.reserve(bp.size());
  std::size_t c0 = 0, c1 = 0, c2 = 0, c3 = 0;
  double sf = 0.0;
  for (std::size_t m = 0; m + 1 < bp.size(); ++m) {
    const double b0 = bp[m], b1 = bp[m + 1];
    if (!(b1 - b0 > 1e-15 * total)) continue;
    double S0, V0, A0, S1, V1, A1;
    raw.eval(b0, c0, S0, V0, A0);
    raw.eval(b0 - tau, c1, S1, V1, A1);
    const double vf = (S0 - S1) / tau, af = (V0 - V1) / tau;
    const double mid = 0.5 * (b0 + b1);
    raw.eval(mid, c2, S0, V0, A0);
    raw.eval(mid - tau, c3, S1, V1, A1);
    const double jf = (A0 - A1) / tau;
    if (!prof.segments.empty()) {
      // propagate s along the previous (exact cubic) segment
      const FeedProfile::Segment& q = prof.segments.back();
      const double dt = b0 * alpha - q.t0;  // scaled time
      sf = q.s0 + dt * (q.v0 + dt * (0.5 * q.a0 + dt * q.j / 6.0));
    }
    prof.segments.push_back(
        {b0 * alpha, sf, vf / alpha, af / (alpha * alpha), jf / (alpha * alpha * alpha)});
  }
  if (prof.segments.empty()) prof.segments.push_back({0.0, 0.0, 0.0, 0.0, 0.0});
  prof.segments.front().t0 = 0.0;
  return prof;
}

// Step 2. The moving average lags: V_f(t) is the mean of V over [t − τ, t], whose positions
// lie in [s(t − τ), s(t)] around s_f(t). Rather than eroding V_lim by the worst-case τ V_max
// everywhere (correct but slow around every corner), the filtered profile is checked at the
// start and middle of every segment against V_lim(s_f) (the smaller of the two neighbouring
// grid values); where it is exceeded, the bound used by the passes is lowered to
// 0.999 V_lim(s_f) on the raw window [s(t − τ), s(t)] and the profile rebuilt (at most 60
// rounds; then the uniform erosion, which needs no check, is the fallback).
FeedProfile build_profile(const Grid& g, const std::vector<double>& vlim, double T,
                          long max_samples) {
  const std::size_t n = g.s.size();
  const double tau = 2.0 * g.A / g.J;
  const double vmax = *std::max_element(vlim.begin(), vlim.end());
  // Within one period and one grid interval the bound must hold too.
  std::vector<double> lim0 = erode(g.s, vlim, 2.0 * T * vmax + 2.0 * g.max_ds);
  std::vector<double> lim = lim0;
  for (int round = 0; round < 60; ++round) {
    const RawProfile raw = raw_profile(g, lim);
    double alpha = 1.0;
    FeedProfile prof = filter_profile(raw, tau, T, max_samples, alpha);
    bool ok = true;
    std::size_t j = 0, cur = 0, cr0 = 0, cr1 = 0;
    for (std::size_t m = 0; m < prof.segments.size(); ++m) {
      const FeedProfile::Segment& sg = prof.segments[m];
      const double t_next = m + 1 < prof.segments.size() ? prof.segments[m + 1].t0 : prof.duration;
      for (double t : {sg.t0, 0.5 * (sg.t0 + t_next)}) {
        double sf, vf, af, jf;
        prof.evaluate(t, cur, sf, vf, af, jf);
        while (j + 2 < n && g.s[j + 1] <= sf) ++j;
        const double bound = std::min(lim0[j], lim0[j + 1]);
        if (vf <= bound * (1.0 + 1e-12)) continue;
        ok = false;
        double s_lo, s_hi, v_, a_;
        raw.eval(t / alpha - tau, cr0, s_lo, v_, a_);
        raw.eval(t / alpha, cr1, s_hi, v_, a_);
        const auto lo = std::upper_bound(g.s.begin(), g.s.end(), s_lo) - g.s.begin();
        const auto hi = std::lower_bound(g.s.begin(), g.s.end(), s_hi) - g.s.begin();
        for (auto i = std::max<std::ptrdiff_t>(0, lo - 1);
             i <= std::min<std::ptrdiff_t>(static_cast<std::ptrdiff_t>(n) - 1, hi); ++i)
          lim[i] = std::min(lim[i], 0.999 * bound);
      }
    }
    if (ok) return prof;
  }
  const double R = tau * vmax + 2.0 * T * vmax + 2.0 * g.max_ds;
  double alpha = 1.0;
  return filter_profile(raw_profile(g, erode(g.s, vlim, R)), tau, T, max_samples, alpha);
}

}  // namespace

// ---------------------------------------------------------------------------------------

void FeedProfile::evaluate(double t, std::size_t& cursor, double& s, double& v, double& a,
                           double& j) const {
  const std::size_t n = segments.size();
  t = std::clamp(t, 0.0, duration);
  if (cursor >= n || segments[cursor].t0 > t) {
    cursor = static_cast<std::size_t>(
        std::upper_bound(segments.begin(), segments.end(), t,
                         [](double x, const Segment& sg) { return x < sg.t0; }) -
        segments.begin());
    cursor = cursor == 0 ? 0 : cursor - 1;
  }
  while (cursor + 1 < n && segments[cursor + 1].t0 <= t) ++cursor;
  const Segment& g = segments[cursor];
  const double dt = t - g.t0;
  j = g.j;
  a = g.a0 + g.j * dt;
  v = std::max(0.0, g.v0 + dt * (g.a0 + 0.5 * g.j * dt));
  s = std::clamp(g.s0 + dt * (g.v0 + dt * (0.5 * g.a0 + dt * g.j / 6.0)), 0.0, length);
}

NurbsInterpolator::NurbsInterpolator(const NurbsCurve& curve, const FeedProfile& profile,
                                     double period, double tolerance)
    : curve_(&curve),
      profile_(&profile),
      period_(period),
      tolerance_(tolerance),
      d_(curve.dimension(), 4),
      d1_(curve.dimension(), 2) {
  if (!std::isfinite(period) || !(period > 0.0))
    throw Error(cat("NurbsInterpolator: period must be finite and > 0, got ", period));
  if (!std::isfinite(tolerance) || !(tolerance > 0.0))
    throw Error(cat("NurbsInterpolator: tolerance must be finite and > 0, got ", tolerance));
  num_samples_ = std::lround(profile.duration / period) + 1;
  sigma_ref_ = profile.length / (curve.u_max() - curve.u_min());
  reset();
}

void NurbsInterpolator::reset() {
  k_ = 0;
  u_ = curve_->u_min();
  s_ = 0.0;
  cursor_ = 0;
  span_ = static_cast<std::size_t>(curve_->degree());
  newton_iterations_ = 0;
}

double NurbsInterpolator::arc_length_step(double u0, double u1) {
  // Split at the knots inside (u0, u1): |C'| is only piecewise smooth. span_ caches the knot
  // span of u_ (= u0), so this is O(1) per step.
  const std::vector<double>& knots = curve_->knots();
  const std::size_t last = knots.size() - static_cast<std::size_t>(curve_->degree()) - 2;
  while (span_ < last && knots[span_ + 1] <= u0) ++span_;
  std::size_t idx = span_;
  double total = 0.0, a = u0;
  for (;;) {
    const double b = idx < last ? std::min(u1, knots[idx + 1]) : u1;
    const double h = 0.5 * (b - a), m = 0.5 * (a + b);
    double sum = 0.0;
    for (int g = 0; g < 3; ++g) {
      curve_->evaluate(m + h * kGauss3X[g], 1, d1_);
      sum += kGauss3W[g] * d1_.col(1).norm();
    }
    total += sum * h;
    if (b >= u1) break;
    a = b;
    ++idx;
  }
  return total;  // d1_ holds C' at the last node (near u1)
}

bool NurbsInterpolator::step(TrajectorySample& out) {
  if (k_ >= num_samples_) return false;
  const int dim = curve_->dimension();
  if (out.position.size() != dim) {
    out.position.resize(dim);
    out.velocity.resize(dim);
    out.acceleration.resize(dim);
    out.jerk.resize(dim);
  }
  const bool last = k_ == num_samples_ - 1;
  const double t = static_cast<double>(k_) * period_;
  const double u_end = curve_->u_max();
  double sp, V, A, Jt;
  profile_->evaluate(t, cursor_, sp, V, A, Jt);
  if (last) {
    u_ = u_end;
    s_ = profile_->length;
    V = 0.0;
    A = 0.0;
  }
  curve_->evaluate(u_, 3, d_);
  const auto c1 = d_.col(1), c2 = d_.col(2), c3 = d_.col(3);
  const double sig = c1.norm();
  const double d12 = c1.dot(c2);
  out.t = t;
  out.u = u_;
  out.s = s_;
  out.feed = V;
  out.position = d_.col(0);
  const bool singular = !(sig > 1e-9 * sigma_ref_);
  if (!singular) {
    const double sig1 = d12 / sig;
    const double sig2 = (c2.squaredNorm() + c1.dot(c3) - sig1 * sig1) / sig;
    const double ud = V / sig;
    const double udd = (A - sig1 * ud * ud) / sig;
    const double uddd = (Jt - sig2 * ud * ud * ud - 3.0 * sig1 * ud * udd) / sig;
    out.velocity.noalias() = c1 * ud;
    out.acceleration.noalias() = c2 * (ud * ud) + c1 * udd;
    out.jerk.noalias() = c3 * (ud * ud * ud) + c2 * (3.0 * ud * udd) + c1 * uddd;
  } else {
    // |C'| = 0 (a repeated end control point): the unit tangent is the limit of C'/|C'|,
    // ±C''/|C''| (or C'''/|C'''|); only reached at rest (V ~ 0), where ẋ = t̂ V, ẍ = t̂ V̇,
    // x⃛ = t̂ V̈.
    const bool at_end = u_ > 0.5 * (curve_->u_min() + u_end);
    const double n2 = c2.norm(), n3 = c3.norm();
    const double scale = n2 > 0.0 ? (at_end ? -1.0 : 1.0) / n2 : (n3 > 0.0 ? 1.0 / n3 : 0.0);
    const auto tangent = n2 > 0.0 ? c2 : c3;
    out.velocity.noalias() = tangent * (scale * V);
    out.acceleration.noalias() = tangent * (scale * A);
    out.jerk.noalias() = tangent * (scale * Jt);
  }

  if (!last) {
    if (k_ + 1 == num_samples_ - 1) {
      u_ = u_end;  // the next (last) sample snaps onto the end
      s_ = profile_->length;
    } else {
      double s1, v1, a1, j1;
      std::size_t c = cursor_;
      profile_->evaluate(t + period_, c, s1, v1, a1, j1);
      const double dS = s1 - s_;
      if (dS > 0.0) {
        // Second-order Taylor predictor (dual-arm paper §3.2).
        double du;
        if (!singular) {
          du = dS / sig - dS * dS * d12 / (2.0 * sig * sig * sig * sig);
          if (!(du > 0.0)) du = dS / sig;
        } else {  // s − s_k ≈ |C''| Δu² / 2 (or |C'''| Δu³ / 6)
          const double n2 = c2.norm(), n3 = c3.norm();
          du = n2 > 0.0 ? std::sqrt(2.0 * dS / n2)
                        : (n3 > 0.0 ? std::cbrt(6.0 * dS / n3) : u_end - u_);
        }
        double u1 = std::min(u_ + du, u_end);
        double G = 0.0;
        bool converged = false;
        for (int it = 0; it < 3; ++it) {
          G = arc_length_step(u_, u1);
          const double F = G - dS;
          if (std::abs(F) <= tolerance_ * dS) {
            converged = true;
            break;
          }
          ++newton_iterations_;
          const double sg = d1_.col(1).norm();  // |C'| near u1 (last Gauss node)
          u1 = std::clamp(u1 - F / sg, u_, u_end);
        }
        s_ = converged ? s_ + G : s1;
        u_ = u1;
      }
    }
  }
  ++k_;
  return true;
}

// ---------------------------------------------------------------------------------------

TrajectoryResult plan_trajectory(const NurbsCurve& curve, const FeedrateParams& P) {
  const auto start = std::chrono::steady_clock::now();
  if (curve.knots().empty() || curve.num_control_points() == 0)
    throw Error("plan_trajectory: curve is empty");
  const int dim = curve.dimension();
  check_positive(P.sample_period, "sample_period");
  check_positive(P.max_feed, "max_feed");
  check_positive(P.max_path_acceleration, "max_path_acceleration");
  check_positive(P.max_path_jerk, "max_path_jerk");
  check_positive(P.chord_tolerance, "chord_tolerance");
  check_positive(P.feed_fluctuation_tolerance, "feed_fluctuation_tolerance");
  check_axis(P.axis_velocity, "axis_velocity", dim);
  check_axis(P.axis_acceleration, "axis_acceleration", dim);
  check_axis(P.axis_jerk, "axis_jerk", dim);

  const double T = P.sample_period;
  constexpr long kMaxSamples = 20'000'000;
  constexpr double kRel = 1e-6;
  constexpr int kMaxReplans = 6;

  Grid g = build_grid(curve, P);
  const double L = g.s.back();
  TrajectoryResult r;
  r.path_length = L;
  r.corners = count_corners(g.vcurv, P.max_feed);
  std::vector<double> vlim = g.vlim;
  if (!(L > 0.0)) throw Error("plan_trajectory: curve has zero length");

  Eigen::MatrixXd buf(dim, 2), mid(dim, 1);
  for (int attempt = 0;; ++attempt) {
    FeedProfile prof;
    try {
      prof = build_profile(g, vlim, T, kMaxSamples);
    } catch (const Error& e) {
      r.status = TrajectoryStatus::Infeasible;
      r.message = e.what();
      break;
    }
    NurbsInterpolator ip(curve, prof, T, std::min(1e-6, 0.01 * P.feed_fluctuation_tolerance));
    const long n = ip.num_samples();
    r.samples.assign(static_cast<std::size_t>(n), TrajectorySample{});
    for (long k = 0; k < n; ++k) ip.step(r.samples[k]);
    r.duration = prof.duration;

    // Metrics.
    r.max_velocity = Eigen::VectorXd::Zero(dim);
    r.max_acceleration = Eigen::VectorXd::Zero(dim);
    r.max_jerk = Eigen::VectorXd::Zero(dim);
    r.max_chord_error = 0.0;
    r.max_feed_fluctuation = 0.0;
    std::vector<std::pair<double, double>> violations;  // (s, factor)
    std::string first_violation;
    const double skip = std::max(1e-9 * P.max_feed * T, 1e-10 * L);
    std::size_t cur = 0;
    double s_prev = 0.0, sv, vv, av, jv;
    for (long k = 0; k < n; ++k) {
      const TrajectorySample& x = r.samples[k];
      r.max_velocity = r.max_velocity.cwiseMax(x.velocity.cwiseAbs());
      r.max_acceleration = r.max_acceleration.cwiseMax(x.acceleration.cwiseAbs());
      r.max_jerk = r.max_jerk.cwiseMax(x.jerk.cwiseAbs());
      double ratio = 0.0;  // worst limit ratio, in feed-scaling terms
      int worst_axis = -1;
      const char* worst_what = "";
      for (int ax = 0; ax < dim; ++ax) {
        auto upd = [&](double q, const char* what) {
          if (q > ratio) ratio = q, worst_axis = ax, worst_what = what;
        };
        if (P.axis_velocity.size()) upd(std::abs(x.velocity[ax]) / P.axis_velocity[ax], "velocity");
        if (P.axis_acceleration.size())
          upd(std::sqrt(std::abs(x.acceleration[ax]) / P.axis_acceleration[ax]), "acceleration");
        if (P.axis_jerk.size()) upd(std::cbrt(std::abs(x.jerk[ax]) / P.axis_jerk[ax]), "jerk");
      }
      if (k + 1 < n) {
        const TrajectorySample& y = r.samples[k + 1];
        curve.evaluate(0.5 * (x.u + y.u), 0, mid);
        const Eigen::VectorXd dvec = y.position - x.position;
        const Eigen::VectorXd w = mid.col(0) - x.position;
        const double dd = dvec.squaredNorm();
        const double lam = dd > 0.0 ? std::clamp(w.dot(dvec) / dd, 0.0, 1.0) : 0.0;
        const double e = (w - lam * dvec).norm();
        r.max_chord_error = std::max(r.max_chord_error, e);
        if (e > P.chord_tolerance * (1.0 + kRel) && std::sqrt(e / P.chord_tolerance) > ratio) {
          ratio = std::sqrt(e / P.chord_tolerance), worst_axis = -1, worst_what = "chord error";
        }
        // feed fluctuation
        prof.evaluate(y.t, cur, sv, vv, av, jv);
        const double dS_cmd = sv - s_prev;
        s_prev = sv;
        if (k + 2 < n && dS_cmd > skip) {
          const double dS = gauss5_length(curve, x.u, y.u, buf);
          r.max_feed_fluctuation = std::max(r.max_feed_fluctuation, std::abs(dS / dS_cmd - 1.0));
        }
      }
      const double thr = worst_axis < 0 ? std::sqrt(1.0 + kRel) : 1.0 + kRel / 3.0;
      if (ratio > thr) {
        violations.emplace_back(x.s, 0.97 / ratio * std::max(x.feed, 1e-300));
        if (first_violation.empty())
          first_violation = worst_axis < 0
                                ? cat(worst_what, " at t = ", x.t, " s")
                                : cat("axis ", worst_axis, " ", worst_what, " at t = ", x.t, " s (",
                                      ratio, "x the limit in feed terms)");
      }
    }
    if (violations.empty()) {
      r.profile = std::move(prof);
      r.status = TrajectoryStatus::Success;
      r.message = "";
      if (r.max_feed_fluctuation > P.feed_fluctuation_tolerance) {
        r.status = TrajectoryStatus::Infeasible;
        r.message = cat("feed fluctuation ", r.max_feed_fluctuation, " exceeds ",
                        P.feed_fluctuation_tolerance);
      }
      break;
    }
    if (attempt >= kMaxReplans) {
      r.status = TrajectoryStatus::Infeasible;
      r.message = cat("limits still exceeded after ", kMaxReplans, " re-plans: ", first_violation);
      break;
    }
    // Lower the feed bound around every violation and re-plan.
    const double vtop = *std::max_element(vlim.begin(), vlim.end());
    const double R = 2.0 * T * vtop + 2.0 * g.max_ds;
    for (const auto& [s, cap] : violations) {
      auto lo = std::lower_bound(g.s.begin(), g.s.end(), s - R) - g.s.begin();
      auto hi = std::upper_bound(g.s.begin(), g.s.end(), s + R) - g.s.begin();
      for (auto i = lo; i < hi; ++i) vlim[i] = std::min(vlim[i], cap);
    }
  }
  r.planning_time_us =
      std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - start).count();
  return r;
}

}  // namespace trajcal
