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

using trajcal::test::allocation_counting_enabled;
using trajcal::test::malloc_calls;
using trajcal::test::malloc_counting_enabled;
using trajcal::test::operator_new_calls;

namespace trajcal {
namespace {

constexpr int kCalls = 1000;

struct Counts {
  long news, mallocs;
};
Counts counts() {
  return {operator_new_calls(), malloc_calls()};
}

// Runs f once to warm up, then kCalls times, and expects no allocation in the loop.
template <class F>
void expect_no_allocation(const char* what, F&& f) {
  f(0);
  const Counts before = counts();
  for (int i = 0; i < kCalls; ++i) f(i);
  const Counts after = counts();
  EXPECT_EQ(after.news - before.news, 0)
      << what << ": operator new calls in " << kCalls << " calls";
  EXPECT_EQ(after.mallocs - before.mallocs, 0)
      << what << ": malloc calls in " << kCalls << " calls";
}

class NurbsNoAllocation : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!allocation_counting_enabled())
      GTEST_SKIP() << "allocation counting is off under AddressSanitizer";
  }
};

TEST_F(NurbsNoAllocation, CountersWork) {
  const Counts before = counts();
  // The barriers keep the compiler from eliding the allocation pairs (the counting
  // replacements live in another translation unit, so new/delete pairs may be optimised out).
  auto* p = new double[16];
  asm volatile("" : : "g"(p) : "memory");
  delete[] p;
  Eigen::VectorXd v(100);
  v.setZero();
  asm volatile("" : : "g"(v.data()) : "memory");
  const Counts after = counts();
  EXPECT_GT(after.news - before.news, 0) << "operator new replacement inactive";
  if (malloc_counting_enabled()) {
    EXPECT_GT(after.mallocs - before.mallocs, 1) << "malloc counting inactive";
  }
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
