#include "planners/pcr_reference.hpp"

#include <algorithm>
#include <cmath>

#include "problems/error.hpp"

namespace trajcal {

namespace {

struct NamedKind {
  PcrReferenceKind kind;
  const char* name;
};
constexpr NamedKind kKinds[] = {
    {PcrReferenceKind::Circle, "circle"},      {PcrReferenceKind::Square, "square"},
    {PcrReferenceKind::Zigzag, "zigzag"},      {PcrReferenceKind::HorizontalLine, "hline"},
    {PcrReferenceKind::VerticalLine, "vline"}, {PcrReferenceKind::Repeat, "repeat"},
};

// n points evenly spaced in arc length along the closed polygon `corners` (starting at corners[0],
// the last point one spacing short of closing the loop).
std::vector<Eigen::Vector2d> along_closed_polygon(const std::vector<Eigen::Vector2d>& corners,
                                                  int n) {
  double perimeter = 0.0;
  for (size_t i = 0; i < corners.size(); ++i)
    perimeter += (corners[(i + 1) % corners.size()] - corners[i]).norm();
  const double spacing = perimeter / n;
  std::vector<Eigen::Vector2d> points;
  size_t edge = 0;
  double edge_start = 0.0;  // arc length at corners[edge]
  for (int k = 0; k < n; ++k) {
    const double s = k * spacing;
    for (;;) {
      const double len = (corners[(edge + 1) % corners.size()] - corners[edge]).norm();
      if (s <= edge_start + len + 1e-12 || edge + 1 == corners.size()) {
        const double f = len > 0 ? (s - edge_start) / len : 0.0;
        points.push_back(corners[edge] +
                         f * (corners[(edge + 1) % corners.size()] - corners[edge]));
        break;
      }
      edge_start += len;
      ++edge;
    }
  }
  return points;
}

std::vector<Eigen::Vector2d> line(const Eigen::Vector2d& a, const Eigen::Vector2d& b, int n) {
  std::vector<Eigen::Vector2d> points;
  for (int k = 0; k < n; ++k) points.push_back(a + (b - a) * (double(k) / (n - 1)));
  return points;
}

}  // namespace

const char* to_string(PcrReferenceKind kind) {
  for (const NamedKind& k : kKinds)
    if (k.kind == kind) return k.name;
  return "?";
}

PcrReferenceKind parse_pcr_reference(const std::string& name) {
  for (const NamedKind& k : kKinds)
    if (name == k.name) return k.kind;
  throw Error("unknown PCR reference '" + name +
              "' (expected circle, square, zigzag, hline, vline or repeat)");
}

double PcrReference::duration() const {
  return waypoints.size() < 2 ? 0.0 : (waypoints.size() - 1) * waypoint_period;
}

Eigen::Vector2d PcrReference::at(double t) const {
  if (waypoints.empty()) return Eigen::Vector2d::Zero();
  if (!(t > 0.0)) return waypoints.front();
  const double x = t / waypoint_period;
  const size_t i = static_cast<size_t>(std::floor(x));
  if (i + 1 >= waypoints.size()) return waypoints.back();
  const double f = x - static_cast<double>(i);
  return waypoints[i] + f * (waypoints[i + 1] - waypoints[i]);
}

double PcrReference::path_length() const {
  return polyline_length(waypoints);
}

PcrReference make_pcr_reference(PcrReferenceKind kind) {
  PcrReference ref;
  ref.name = to_string(kind);
  switch (kind) {
    case PcrReferenceKind::Circle: {
      // Centre (0.25, 0.25), radius 0.15, counter-clockwise from (0.25, 0.10), 50 points.
      const Eigen::Vector2d centre(0.25, 0.25);
      const double radius = 0.15;
      for (int k = 0; k < 50; ++k) {
        const double a = -M_PI / 2 + 2 * M_PI * k / 50.0;
        ref.waypoints.push_back(centre + radius * Eigen::Vector2d(std::cos(a), std::sin(a)));
      }
      break;
    }
    case PcrReferenceKind::Square:
      // (0.10, 0.05) to (0.40, 0.35), counter-clockwise, 54 points.
      ref.waypoints =
          along_closed_polygon({{0.10, 0.05}, {0.40, 0.05}, {0.40, 0.35}, {0.10, 0.35}}, 54);
      break;
    case PcrReferenceKind::Zigzag:
      // x 0.05 -> 0.44 while y alternates 0.05 <-> 0.35, two cycles, 52 points evenly in x.
      for (int k = 0; k < 52; ++k) {
        const double f = k / 51.0;                     // 0..1 along x
        const double phase = std::fmod(4.0 * f, 2.0);  // two cycles = four legs
        const double tri = phase <= 1.0 ? phase : 2.0 - phase;
        ref.waypoints.emplace_back(0.05 + 0.39 * f, 0.05 + 0.30 * tri);
      }
      break;
    case PcrReferenceKind::HorizontalLine:
      ref.waypoints = line({0.10, 0.10}, {0.40, 0.10}, 51);
      break;
    case PcrReferenceKind::VerticalLine:
      ref.waypoints = line({0.25, 0.10}, {0.25, 0.40}, 51);
      break;
    case PcrReferenceKind::Repeat:
      throw Error("'repeat' is the repetition task, not a single reference trajectory");
  }
  return ref;
}

double polyline_length(const std::vector<Eigen::Vector2d>& path) {
  double length = 0.0;
  for (size_t i = 1; i < path.size(); ++i) length += (path[i] - path[i - 1]).norm();
  return length;
}

double tracking_rmse(const std::vector<Eigen::Vector2d>& actual,
                     const std::vector<Eigen::Vector2d>& reference) {
  if (actual.size() != reference.size() || actual.empty())
    throw Error("tracking_rmse: " + std::to_string(actual.size()) + " samples against " +
                std::to_string(reference.size()) + " reference samples");
  double sum = 0.0;
  for (size_t i = 0; i < actual.size(); ++i) sum += (actual[i] - reference[i]).squaredNorm();
  return std::sqrt(sum / actual.size());
}

double discrete_frechet(const std::vector<Eigen::Vector2d>& a,
                        const std::vector<Eigen::Vector2d>& b) {
  if (a.empty() || b.empty()) throw Error("discrete_frechet: empty path");
  const std::vector<Eigen::Vector2d>& outer = a.size() >= b.size() ? a : b;
  const std::vector<Eigen::Vector2d>& inner = a.size() >= b.size() ? b : a;
  // Row-by-row dynamic programme: ca[j] = coupling distance of outer[0..i], inner[0..j].
  std::vector<double> previous(inner.size()), current(inner.size());
  for (size_t i = 0; i < outer.size(); ++i) {
    for (size_t j = 0; j < inner.size(); ++j) {
      const double d = (outer[i] - inner[j]).norm();
      double reach;
      if (i == 0 && j == 0)
        reach = 0.0;
      else if (i == 0)
        reach = current[j - 1];
      else if (j == 0)
        reach = previous[0];
      else
        reach = std::min({previous[j], previous[j - 1], current[j - 1]});
      current[j] = std::max(reach, d);
    }
    std::swap(previous, current);
  }
  return previous.back();
}

double max_pairwise_frechet(const std::vector<std::vector<Eigen::Vector2d>>& runs) {
  double worst = 0.0;
  for (size_t i = 0; i < runs.size(); ++i)
    for (size_t j = i + 1; j < runs.size(); ++j)
      worst = std::max(worst, discrete_frechet(runs[i], runs[j]));
  return worst;
}

}  // namespace trajcal
