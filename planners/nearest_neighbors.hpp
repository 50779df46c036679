#pragma once
// Nearest neighbours for OMPL tree planners over a RealVectorStateSpace, with the coordinates
// kept in one contiguous array.
//
// Why: OMPL's structures (GNAT, NearestNeighborsSqrtApprox) call the distance through a
// std::function and the state space's virtual distance, reading each state from its own heap
// block. On the 14-D Baxter problems that was a fifth of the whole planning time. Here a query
// reads a contiguous block of doubles and stops summing a candidate once its partial distance
// exceeds the best so far, so an exact scan over a few thousand nodes costs a few microseconds.
//
// Two policies:
// - Exact: every element is a candidate (same answers as GNAT, up to ties).
// - SqrtApproximate: OMPL's NearestNeighborsSqrtApprox sampling (1 + floor(sqrt(n)) elements
//   at a rotating offset) on the same storage; for the large trees of hard problems.
// A query repeating the previous one (same coordinates, nothing removed since) only scans the
// elements added since: RRT-Connect asks that at every step of its connect loop.
//
// Distances are Euclidean over the state's values, which is RealVectorStateSpace::distance;
// do not use it with weighted or compound spaces. `values(item)` gives an element's
// coordinates; for RRT-style motions: [](Motion* m) { return m->state->as<...>()->values; }.
#include <ompl/datastructures/NearestNeighbors.h>
#include <ompl/util/Exception.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <functional>
#include <limits>
#include <utility>
#include <vector>

namespace trajcal {

enum class NeighborSearch { Exact, SqrtApproximate };

template <typename T>
class ContiguousNearestNeighbors final : public ompl::NearestNeighbors<T> {
 public:
  using ValuesOf = std::function<const double*(const T&)>;

  ContiguousNearestNeighbors(int dimension, ValuesOf values, NeighborSearch policy)
      : dimension_(static_cast<std::size_t>(dimension)),
        values_(std::move(values)),
        policy_(policy) {}

  bool reportsSortedResults() const override { return true; }
  void clear() override {
    items_.clear();
    coordinates_.clear();
    offset_ = 0;
    repeat_valid_ = false;
  }
  void add(const T& item) override {
    const double* v = values_(item);
    coordinates_.insert(coordinates_.end(), v, v + dimension_);
    items_.push_back(item);
  }
  bool remove(const T& item) override {
    repeat_valid_ = false;  // indices move
    for (std::size_t i = items_.size(); i-- > 0;)
      if (items_[i] == item) {
        const std::size_t last = items_.size() - 1;
        if (i != last) {
          items_[i] = items_[last];
          std::copy_n(coordinates_.begin() + last * dimension_, dimension_,
                      coordinates_.begin() + i * dimension_);
        }
        items_.pop_back();
        coordinates_.resize(last * dimension_);
        return true;
      }
    return false;
  }
  T nearest(const T& query) const override {
    const std::size_t n = items_.size();
    if (n == 0) throw ompl::Exception("No elements found in nearest neighbors data structure");
    const double* q = values_(query);
    double best = std::numeric_limits<double>::infinity();
    std::size_t best_index = 0;
    if (repeat_valid_ && std::equal(q, q + dimension_, repeat_query_.begin())) {
      // The same query again (RRT-Connect's connect loop grows toward one target): only the
      // elements added since can be nearer. Exact for the exact policy.
      best = repeat_best_;
      best_index = repeat_index_;
      for (std::size_t i = repeat_count_; i < n; ++i) consider(q, i, best, best_index);
    } else if (policy_ == NeighborSearch::Exact) {
      for (std::size_t i = 0; i < n; ++i) consider(q, i, best, best_index);
    } else {
      const std::size_t checks = 1 + static_cast<std::size_t>(std::sqrt(static_cast<double>(n)));
      for (std::size_t j = 0; j < checks; ++j)
        consider(q, (j * checks + offset_) % n, best, best_index);
      offset_ = (offset_ + 1) % checks;
    }
    repeat_query_.assign(q, q + dimension_);
    repeat_valid_ = true;
    repeat_count_ = n;
    repeat_index_ = best_index;
    repeat_best_ = best;
    return items_[best_index];
  }
  // Exact, sorted by distance (the approximate policy only affects nearest()).
  void nearestK(const T& query, std::size_t k, std::vector<T>& out) const override {
    out.clear();
    if (k == 0 || items_.empty()) return;
    sorted_by_distance(query, std::numeric_limits<double>::infinity(), out);
    if (out.size() > k) out.resize(k);
  }
  void nearestR(const T& query, double radius, std::vector<T>& out) const override {
    out.clear();
    sorted_by_distance(query, radius, out);
  }
  std::size_t size() const override { return items_.size(); }
  void list(std::vector<T>& out) const override { out = items_; }

 private:
  // Squared distance with an early exit once it cannot beat `best` (squared).
  void consider(const double* q, std::size_t i, double& best, std::size_t& best_index) const {
    const double* x = coordinates_.data() + i * dimension_;
    double sum = 0.0;
    std::size_t d = 0;
    while (d < dimension_) {
      const std::size_t block_end = std::min(dimension_, d + 4);
      for (; d < block_end; ++d) {
        const double diff = x[d] - q[d];
        sum += diff * diff;
      }
      if (sum >= best) return;
    }
    best = sum;
    best_index = i;
  }
  void sorted_by_distance(const T& query, double radius, std::vector<T>& out) const {
    const double* q = values_(query);
    std::vector<std::pair<double, std::size_t>> found;
    for (std::size_t i = 0; i < items_.size(); ++i) {
      const double* x = coordinates_.data() + i * dimension_;
      double sum = 0.0;
      for (std::size_t d = 0; d < dimension_; ++d) sum += (x[d] - q[d]) * (x[d] - q[d]);
      if (std::sqrt(sum) <= radius) found.emplace_back(sum, i);
    }
    std::sort(found.begin(), found.end());
    for (const auto& [distance, i] : found) out.push_back(items_[i]);
  }

  std::size_t dimension_;
  ValuesOf values_;
  NeighborSearch policy_;
  std::vector<T> items_;
  std::vector<double> coordinates_;  // items_[i] at [i * dimension_, (i + 1) * dimension_)
  mutable std::size_t offset_ = 0;
  // The last nearest() query, its answer (squared distance) and the size then.
  mutable std::vector<double> repeat_query_;
  mutable bool repeat_valid_ = false;
  mutable std::size_t repeat_count_ = 0, repeat_index_ = 0;
  mutable double repeat_best_ = 0.0;
};

}  // namespace trajcal
