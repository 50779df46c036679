// NurbsCurve::evaluate / basis / find_span allocate nothing (the feed-rate interpolator calls
// evaluate at 1 kHz). Allocation counting as in tests/problems/test_no_alloc.cpp: every global
// operator new / delete and, on glibc, malloc / calloc / realloc / aligned variants are
// replaced by counting versions (Eigen's dynamic matrices allocate through malloc).
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <new>
#include <random>
#include <vector>

#include "planners/nurbs.hpp"
#include "tests/support/allocation_counter.hpp"

using namespace trajcal::test;

namespace trajcal {
namespace {

using NurbsNoAllocation = NoAllocationTest;

TEST_F(NurbsNoAllocation, CountersWork) {
  expect_counters_work();
}

TEST_F(NurbsNoAllocation, Evaluate) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> coord(-1.0, 1.0), weight(0.5, 2.0);
  for (int dim : {3, 14}) {
    const int count = 12;
    Eigen::MatrixXd W(dim, count);
    for (int i = 0; i < count; ++i)
      for (int a = 0; a < dim; ++a) W(a, i) = coord(rng);
    NurbsFitParams params;
    const NurbsCurve plain = fit_nurbs(W, params).curve;
    params.weights = Eigen::VectorXd(count + 2);
    for (int j = 0; j < count + 2; ++j) (*params.weights)[j] = weight(rng);
    const NurbsCurve rational = fit_nurbs(W, params).curve;
    ASSERT_FALSE(plain.is_rational());
    ASSERT_TRUE(rational.is_rational());
    std::vector<double> us;
    for (int i = 0; i < 97; ++i) us.push_back(i / 96.0);
    Eigen::MatrixXd out(dim, 4);
    Eigen::Matrix<double, 4, 4> ders;
    double sink = 0.0;
    for (const NurbsCurve* c : {&plain, &rational}) {
      for (int order = 0; order <= 3; ++order) {
        expect_no_allocation("evaluate", [&](int i) {
          c->evaluate(us[i % us.size()], order, out);
          sink += out(0, order);
        });
        expect_no_allocation("evaluate into a column block", [&](int i) {
          c->evaluate(us[i % us.size()], order, out.leftCols(order + 1));
          sink += out(0, 0);
        });
      }
      expect_no_allocation("find_span + basis", [&](int i) {
        const double u = us[i % us.size()];
        c->basis(c->find_span(u), u, 3, ders);
        sink += ders(1, 1);
      });
    }
    EXPECT_TRUE(std::isfinite(sink));
  }
}

}  // namespace
}  // namespace trajcal
