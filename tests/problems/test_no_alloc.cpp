// The hot loops allocate nothing (Model/Data split, DESIGN.md): FK, frame poses and
// Jacobians, Chain::tip_pose / frames / jacobian / extract, DualArm poses.
//
// This binary replaces every global operator new / delete (plain, array, sized, aligned,
// nothrow) with counting versions. Eigen's dynamic matrices allocate through std::malloc,
// not operator new, so on glibc malloc / calloc / realloc / aligned variants are counted too.
// Under AddressSanitizer (which owns the allocator) the counters are off and the tests skip.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <new>
#include <random>

#include "problems/chain.hpp"
#include "problems/kinematics.hpp"
#include "problems/robot.hpp"
#include "tests/support/test_support.hpp"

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

namespace trajcal::test {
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

class NoAllocation : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!TRAJCAL_COUNT_ALLOCATIONS)
      GTEST_SKIP() << "allocation counting is off under AddressSanitizer";
  }
};

TEST_F(NoAllocation, CountersWork) {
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

TEST_F(NoAllocation, TreeKinematics) {
  const Robot robot = load_robot("medarm");
  const Model& model = *robot.model;
  KinematicsData data(model);
  std::mt19937_64 rng(1);
  std::vector<Eigen::VectorXd> qs;
  for (int i = 0; i < 16; ++i)
    qs.push_back(random_configuration(model.lower_limits(), model.upper_limits(), rng));
  Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, model.nq());
  const int tool = model.frame(robot.chains.front().chain.tip_frame());
  const int nframes = static_cast<int>(model.frames().size());
  double sink = 0;
  expect_no_allocation("forward_kinematics", [&](int i) {
    forward_kinematics(model, data, qs[i % qs.size()]);
    sink += data.link_pose.back().translation().x();
  });
  expect_no_allocation(
      "frame_pose", [&](int i) { sink += frame_pose(model, data, i % nframes).translation().y(); });
  expect_no_allocation("frame_jacobian", [&](int i) {
    frame_jacobian(model, data, (i % 2) ? tool : i % nframes, J);
    sink += J(0, 0);
  });
  EXPECT_TRUE(std::isfinite(sink));
}

TEST_F(NoAllocation, ChainKinematics) {
  for (const std::string name : {"seed-arm", "medarm"}) {
    SCOPED_TRACE(name);
    const Robot robot = load_robot(name);
    for (const NamedChain& named : robot.chains) {
      SCOPED_TRACE(named.name);
      const Chain& chain = named.chain;
      ChainData data(chain);
      std::mt19937_64 rng(2);
      std::vector<Eigen::VectorXd> qs;
      for (int i = 0; i < 16; ++i)
        qs.push_back(random_configuration(chain.lower_limits(), chain.upper_limits(), rng));
      const Eigen::VectorXd q_full = robot.model->neutral_configuration();
      Eigen::VectorXd q_chain(chain.dof());
      Eigen::Matrix<double, 6, Eigen::Dynamic> J(6, chain.dof());
      double sink = 0;
      expect_no_allocation("Chain::tip_pose", [&](int i) {
        sink += chain.tip_pose(qs[i % qs.size()]).translation().z();
      });
      expect_no_allocation("Chain::frames", [&](int i) {
        sink += chain.frames(data, qs[i % qs.size()]).translation().z();
      });
      expect_no_allocation("Chain::jacobian", [&](int i) {
        sink += chain.jacobian(data, qs[i % qs.size()], J).translation().z() + J(2, 0);
      });
      expect_no_allocation("Chain::extract", [&](int) {
        chain.extract(q_full, q_chain);
        sink += q_chain[0];
      });
      expect_no_allocation("Chain::tip_pose on a segment", [&](int) {
        sink += chain.tip_pose(q_full.head(chain.dof())).translation().x();
      });
      EXPECT_TRUE(std::isfinite(sink));
    }
  }
}

TEST_F(NoAllocation, DualArmPoses) {
  const Robot robot = load_robot("medarm");
  ASSERT_TRUE(robot.dual_arm.has_value());
  const DualArm& dual = *robot.dual_arm;
  std::mt19937_64 rng(3);
  std::vector<Eigen::VectorXd> qs;
  for (int i = 0; i < 16; ++i)
    qs.push_back(
        random_configuration(robot.model->lower_limits(), robot.model->upper_limits(), rng));
  Eigen::Isometry3d left, right;
  double sink = 0;
  expect_no_allocation("DualArm::poses", [&](int i) {
    dual.poses(qs[i % qs.size()], left, right);
    sink += left.translation().x() + right.translation().x();
  });
  expect_no_allocation("DualArm::left_pose/right_pose", [&](int i) {
    sink += dual.left_pose(qs[i % qs.size()]).translation().y() +
            dual.right_pose(qs[i % qs.size()]).translation().y();
  });
  EXPECT_TRUE(std::isfinite(sink));
}

}  // namespace
}  // namespace trajcal::test
