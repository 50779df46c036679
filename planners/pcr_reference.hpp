#pragma once
// The thesis's PCR test references (DESIGN.md "PCR constant-curvature model"): five reference
// trajectories (robot frame, metres, one waypoint every 0.2 s, ~10 s each) and the repetition
// task, plus the metrics its results table uses: run time, path length, RMSE against the
// reference, and the maximal (discrete) Fréchet distance between repeated runs.
//
// A reference is a timed polyline: the goal point moves linearly from one waypoint to the next
// in `waypoint_period` seconds, the way the thesis's commander progresses the goal in time.
#include <Eigen/Core>
#include <string>
#include <vector>

namespace trajcal {

enum class PcrReferenceKind { Circle, Square, Zigzag, HorizontalLine, VerticalLine, Repeat };
// "circle", "square", "zigzag", "hline", "vline", "repeat".
const char* to_string(PcrReferenceKind kind);
// Throws trajcal::Error listing the valid names.
PcrReferenceKind parse_pcr_reference(const std::string& name);

struct PcrReference {
  std::string name;
  std::vector<Eigen::Vector2d> waypoints;  // [m], robot frame
  double waypoint_period = 0.2;            // [s] between consecutive waypoints

  double duration() const;  // (n - 1) * waypoint_period
  // Goal at time t (clamped to [0, duration]); allocation-free.
  Eigen::Vector2d at(double t) const;
  double path_length() const;  // polyline length [m]
};

// The five thesis trajectories (waypoint counts 50, 54, 52, 51, 51; path lengths 0.923, 1.178,
// 1.241, 0.300, 0.300 m). Throws for Repeat (a task, not one trajectory: see below).
PcrReference make_pcr_reference(PcrReferenceKind kind);

// Repetition task: home -> target, `repetitions` times (the thesis: (0.15, 0.20), 10 times).
struct PcrRepetitionTask {
  Eigen::Vector2d target{0.15, 0.20};
  int repetitions = 10;
  double success_radius = 0.02;  // point tracking succeeds within 2 cm (thesis §3.2.1)
};

// Metrics of a run (the thesis's results table).
double polyline_length(const std::vector<Eigen::Vector2d>& path);
// Root-mean-square of |actual_k - reference_k| over paired samples (equal sizes, > 0).
double tracking_rmse(const std::vector<Eigen::Vector2d>& actual,
                     const std::vector<Eigen::Vector2d>& reference);
// Discrete Fréchet distance (Eiter & Mannila) between two polylines [m]. O(n m) time and
// O(min(n, m)) memory.
double discrete_frechet(const std::vector<Eigen::Vector2d>& a,
                        const std::vector<Eigen::Vector2d>& b);
// Largest discrete Fréchet distance over all pairs of runs (0 for fewer than two runs).
double max_pairwise_frechet(const std::vector<std::vector<Eigen::Vector2d>>& runs);

}  // namespace trajcal
