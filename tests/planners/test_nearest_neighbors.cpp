// ContiguousNearestNeighbors against brute force: exact answers, the repeated-query shortcut
// after additions, removal, nearestK / nearestR order, and the approximate policy's bound.
#include "planners/nearest_neighbors.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <deque>
#include <random>
#include <vector>

namespace trajcal {
namespace {

struct Point {
  std::vector<double> x;
};

double distance(const Point* a, const Point* b) {
  double sum = 0.0;
  for (size_t d = 0; d < a->x.size(); ++d) sum += (a->x[d] - b->x[d]) * (a->x[d] - b->x[d]);
  return std::sqrt(sum);
}

const Point* brute_nearest(const std::vector<const Point*>& in, const Point* q) {
  const Point* best = nullptr;
  for (const Point* p : in)
    if (!best || distance(p, q) < distance(best, q)) best = p;
  return best;
}

class NearestNeighbors : public ::testing::Test {
 protected:
  static constexpr int kDim = 14;
  std::mt19937_64 rng{5};
  std::deque<Point> storage;
  const Point* make() {
    std::uniform_real_distribution<double> u(-3.0, 3.0);
    Point p;
    for (int d = 0; d < kDim; ++d) p.x.push_back(u(rng));
    storage.push_back(p);
    return &storage.back();
  }
  static const double* values(const Point* const& p) { return p->x.data(); }
};

TEST_F(NearestNeighbors, ExactEqualsBruteForceIncludingRepeatedQueries) {
  ContiguousNearestNeighbors<const Point*> nn(kDim, values, NeighborSearch::Exact);
  std::vector<const Point*> in;
  for (int i = 0; i < 50; ++i) {
    in.push_back(make());
    nn.add(in.back());
  }
  for (int round = 0; round < 200; ++round) {
    const Point* target = make();
    // The connect-loop pattern: the same target, with elements added between the queries
    // (some nearer the target than anything before).
    for (int step = 0; step < 4; ++step) {
      ASSERT_EQ(nn.nearest(target), brute_nearest(in, target)) << round << "/" << step;
      Point p = *target;
      for (double& v : p.x) v += std::uniform_real_distribution<double>(-0.3, 0.3)(rng);
      storage.push_back(p);
      in.push_back(&storage.back());
      nn.add(in.back());
    }
  }
  EXPECT_EQ(nn.size(), in.size());
}

TEST_F(NearestNeighbors, RemoveKeepsAnswersExact) {
  ContiguousNearestNeighbors<const Point*> nn(kDim, values, NeighborSearch::Exact);
  std::vector<const Point*> in;
  for (int i = 0; i < 300; ++i) {
    in.push_back(make());
    nn.add(in.back());
  }
  const Point* target = make();
  const Point* first = nn.nearest(target);
  ASSERT_EQ(first, brute_nearest(in, target));
  EXPECT_TRUE(nn.remove(first));
  EXPECT_FALSE(nn.remove(first));
  in.erase(std::find(in.begin(), in.end(), first));
  EXPECT_EQ(nn.nearest(target), brute_nearest(in, target));  // same query after a removal
  std::vector<const Point*> listed;
  nn.list(listed);
  EXPECT_EQ(listed.size(), in.size());
  nn.clear();
  EXPECT_EQ(nn.size(), 0u);
  EXPECT_THROW(nn.nearest(target), ompl::Exception);
}

TEST_F(NearestNeighbors, NearestKAndRadiusAreSortedAndComplete) {
  ContiguousNearestNeighbors<const Point*> nn(kDim, values, NeighborSearch::Exact);
  std::vector<const Point*> in;
  for (int i = 0; i < 200; ++i) {
    in.push_back(make());
    nn.add(in.back());
  }
  const Point* q = make();
  std::vector<const Point*> sorted = in;
  std::sort(sorted.begin(), sorted.end(),
            [&](const Point* a, const Point* b) { return distance(a, q) < distance(b, q); });
  std::vector<const Point*> k;
  nn.nearestK(q, 7, k);
  ASSERT_EQ(k.size(), 7u);
  for (int i = 0; i < 7; ++i) EXPECT_EQ(k[i], sorted[i]);
  const double radius = distance(sorted[20], q);
  std::vector<const Point*> r;
  nn.nearestR(q, radius, r);
  ASSERT_EQ(r.size(), 21u);
  for (size_t i = 0; i < r.size(); ++i) EXPECT_EQ(r[i], sorted[i]);
}

TEST_F(NearestNeighbors, ApproximatePolicyReturnsAnElementNoWorseThanItsSample) {
  ContiguousNearestNeighbors<const Point*> nn(kDim, values, NeighborSearch::SqrtApproximate);
  std::vector<const Point*> in;
  for (int i = 0; i < 400; ++i) {
    in.push_back(make());
    nn.add(in.back());
  }
  int exact = 0;
  double ratio_sum = 0.0;
  for (int round = 0; round < 100; ++round) {
    const Point* q = make();
    const Point* got = nn.nearest(q);
    ASSERT_NE(std::find(in.begin(), in.end(), got), in.end());
    const double best = distance(brute_nearest(in, q), q);
    EXPECT_GE(distance(got, q), best - 1e-12);
    ratio_sum += distance(got, q) / best;
    exact += got == brute_nearest(in, q);
  }
  // 21 of 400 sampled per query: close to, but not always, the nearest.
  EXPECT_LT(ratio_sum / 100.0, 1.5);
  EXPECT_LT(exact, 100);
}

}  // namespace
}  // namespace trajcal
