#pragma once
// Allocation counters of the test binaries that link tests/support/allocation_counter.cpp,
// and the shared checks of the no-allocation tests.
#include <gtest/gtest.h>

#include <Eigen/Core>

namespace trajcal::test {

// False under AddressSanitizer (it owns the allocator): no-allocation tests then skip.
bool allocation_counting_enabled();
// malloc-family counting (glibc only); operator new is always counted when enabled.
bool malloc_counting_enabled();
long operator_new_calls();
long malloc_calls();

struct AllocationCounts {
  long news, mallocs;
};
inline AllocationCounts allocation_counts() {
  return {operator_new_calls(), malloc_calls()};
}

// Runs f(0) once to warm up, then f(i) `calls` times, and expects no allocation in the loop.
template <class F>
void expect_no_allocation(const char* what, F&& f, int calls = 1000) {
  f(0);
  const AllocationCounts before = allocation_counts();
  for (int i = 0; i < calls; ++i) f(i);
  const AllocationCounts after = allocation_counts();
  EXPECT_EQ(after.news - before.news, 0) << what << ": operator new calls in " << calls << " calls";
  EXPECT_EQ(after.mallocs - before.mallocs, 0) << what << ": malloc calls in " << calls << " calls";
}

// Fixture: skips when counting is off.
class NoAllocationTest : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!allocation_counting_enabled())
      GTEST_SKIP() << "allocation counting is off under AddressSanitizer";
  }
};

// The counters see a real operator new and a real malloc (Eigen) allocation. The barriers keep
// the compiler from eliding the pairs (the replacements live in another translation unit).
inline void expect_counters_work() {
  const AllocationCounts before = allocation_counts();
  auto* p = new double[16];
  asm volatile("" : : "g"(p) : "memory");
  delete[] p;
  Eigen::VectorXd v(100);
  v.setZero();
  asm volatile("" : : "g"(v.data()) : "memory");
  const AllocationCounts after = allocation_counts();
  EXPECT_GT(after.news - before.news, 0) << "operator new replacement inactive";
  if (malloc_counting_enabled()) {
    EXPECT_GT(after.mallocs - before.mallocs, 1) << "malloc counting inactive";
  }
}

}  // namespace trajcal::test
