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
#if defined(__SANITIZE_ADDRESS__)
#define TRAJCAL_COUNT_ALLOCATIONS 0
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define TRAJCAL_COUNT_ALLOCATIONS 0
#endif
#endif
#ifndef TRAJCAL_COUNT_ALLOCATIONS
#define TRAJCAL_COUNT_ALLOCATIONS 1
#endif

namespace {
std::atomic<long> g_new_calls{0};
std::atomic<long> g_malloc_calls{0};
}  // namespace

#if TRAJCAL_COUNT_ALLOCATIONS

#if defined(__GLIBC__)
#define TRAJCAL_COUNT_MALLOC 1
extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void* __libc_memalign(size_t, size_t);
void __libc_free(void*);

void* malloc(size_t size) {
  g_malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(size);
}
void* calloc(size_t n, size_t size) {
  g_malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_calloc(n, size);
}
void* realloc(void* p, size_t size) {
  g_malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_realloc(p, size);
}
void* memalign(size_t alignment, size_t size) {
  g_malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_memalign(alignment, size);
}
void* aligned_alloc(size_t alignment, size_t size) {
  g_malloc_calls.fetch_add(1, std::memory_order_relaxed);
  return __libc_memalign(alignment, size);
}
int posix_memalign(void** out, size_t alignment, size_t size) {
  g_malloc_calls.fetch_add(1, std::memory_order_relaxed);
  if (alignment < sizeof(void*) || (alignment & (alignment - 1)) != 0) return 22;  // EINVAL
  void* p = __libc_memalign(alignment, size);
  if (!p && size) return 12;  // ENOMEM
  *out = p;
  return 0;
}
void free(void* p) {
  __libc_free(p);
}
}
#else
#define TRAJCAL_COUNT_MALLOC 0
#endif

namespace {
void* counted_new(std::size_t size) {
  g_new_calls.fetch_add(1, std::memory_order_relaxed);
  if (size == 0) size = 1;
  if (void* p = std::malloc(size)) return p;
  throw std::bad_alloc();
}
void* counted_new_nothrow(std::size_t size) noexcept {
  g_new_calls.fetch_add(1, std::memory_order_relaxed);
  return std::malloc(size ? size : 1);
}
void* counted_new_aligned(std::size_t size, std::align_val_t al) {
  g_new_calls.fetch_add(1, std::memory_order_relaxed);
  std::size_t alignment = static_cast<std::size_t>(al);
  if (alignment < sizeof(void*)) alignment = sizeof(void*);
  void* p = nullptr;
  if (posix_memalign(&p, alignment, size ? size : 1) != 0) throw std::bad_alloc();
  return p;
}
void* counted_new_aligned_nothrow(std::size_t size, std::align_val_t al) noexcept {
  try {
    return counted_new_aligned(size, al);
  } catch (...) {
    return nullptr;
  }
}
}  // namespace

void* operator new(std::size_t size) {
  return counted_new(size);
}
void* operator new[](std::size_t size) {
  return counted_new(size);
}
void* operator new(std::size_t size, const std::nothrow_t&) noexcept {
  return counted_new_nothrow(size);
}
void* operator new[](std::size_t size, const std::nothrow_t&) noexcept {
  return counted_new_nothrow(size);
}
void* operator new(std::size_t size, std::align_val_t al) {
  return counted_new_aligned(size, al);
}
void* operator new[](std::size_t size, std::align_val_t al) {
  return counted_new_aligned(size, al);
}
void* operator new(std::size_t size, std::align_val_t al, const std::nothrow_t&) noexcept {
  return counted_new_aligned_nothrow(size, al);
}
void* operator new[](std::size_t size, std::align_val_t al, const std::nothrow_t&) noexcept {
  return counted_new_aligned_nothrow(size, al);
}
void operator delete(void* p) noexcept {
  std::free(p);
}
void operator delete[](void* p) noexcept {
  std::free(p);
}
void operator delete(void* p, std::size_t) noexcept {
  std::free(p);
}
void operator delete[](void* p, std::size_t) noexcept {
  std::free(p);
}
void operator delete(void* p, const std::nothrow_t&) noexcept {
  std::free(p);
}
void operator delete[](void* p, const std::nothrow_t&) noexcept {
  std::free(p);
}
void operator delete(void* p, std::align_val_t) noexcept {
  std::free(p);
}
void operator delete[](void* p, std::align_val_t) noexcept {
  std::free(p);
}
void operator delete(void* p, std::size_t, std::align_val_t) noexcept {
  std::free(p);
}
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept {
  std::free(p);
}
void operator delete(void* p, std::align_val_t, const std::nothrow_t&) noexcept {
  std::free(p);
}
void operator delete[](void* p, std::align_val_t, const std::nothrow_t&) noexcept {
  std::free(p);
}

#else
#define TRAJCAL_COUNT_MALLOC 0
#endif  // TRAJCAL_COUNT_ALLOCATIONS

namespace trajcal {
namespace {

constexpr int kCalls = 1000;

struct Counts {
  long news, mallocs;
};
Counts counts() {
  return {g_new_calls.load(), g_malloc_calls.load()};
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
    if (!TRAJCAL_COUNT_ALLOCATIONS)
      GTEST_SKIP() << "allocation counting is off under AddressSanitizer";
  }
};

TEST_F(NurbsNoAllocation, CountersWork) {
  const Counts before = counts();
  auto* p = new double[16];
  delete[] p;
  Eigen::VectorXd v(100);
  v.setZero();
  const Counts after = counts();
  EXPECT_GT(after.news - before.news, 0) << "operator new replacement inactive";
  if (TRAJCAL_COUNT_MALLOC) {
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
