// quadrangulate() turns std::bad_alloc into a Status, wherever it is thrown: on the calling thread,
// in a parallel_for body on a pool worker, or on the thread that runs stages 4-6 beside stage 7.
// This test program (only this one) replaces operator new to fail the N-th allocation.
#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <new>
#include <string>
#include <thread>

#include "quadcloud/engine/quadrangulate.h"
#include "support/shapes.h"

namespace {

std::atomic<long> g_countdown{-1};  // allocations left before one fails; < 0: off
std::atomic<bool> g_other_threads_only{false};
std::atomic<bool> g_fired{false};
std::thread::id g_test_thread;

void* allocate(std::size_t size) {
  if (g_countdown.load(std::memory_order_relaxed) >= 0 &&
      (!g_other_threads_only.load(std::memory_order_relaxed) || std::this_thread::get_id() != g_test_thread) &&
      g_countdown.fetch_sub(1) == 0) {
    g_fired.store(true);
    throw std::bad_alloc();
  }
  void* p = std::malloc(size == 0 ? 1 : size);
  if (p == nullptr) throw std::bad_alloc();
  return p;
}

}  // namespace

void* operator new(std::size_t size) { return allocate(size); }
void* operator new[](std::size_t size) { return allocate(size); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }

namespace quadcloud {
namespace {

struct Outcome {
  int ok = 0;
  int out_of_memory = 0;
};

// Runs the pipeline with the N-th allocation failing, for N spread over a run's allocations.
Outcome run_with_failures(bool other_threads_only) {
  PointCloud cloud = testing::sample_sphere(4000, 1.0, 5);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_faces = 300;
  options.threads = 2;
  g_test_thread = std::this_thread::get_id();
  g_other_threads_only = other_threads_only;
  Outcome outcome;
  for (long n : {0L, 3L, 30L, 300L, 1000L, 3000L, 10000L, 30000L}) {
    g_fired = false;
    g_countdown = n;
    StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
    g_countdown = -1;
    if (r.is_ok()) {
      EXPECT_FALSE(g_fired.load()) << "N = " << n << ": an allocation failed, yet the run succeeded";
      ++outcome.ok;
    } else {
      EXPECT_TRUE(g_fired.load()) << "N = " << n << ": " << r.status().to_string();
      EXPECT_EQ(r.status().code(), StatusCode::kTooLarge) << "N = " << n << ": " << r.status().to_string();
      ++outcome.out_of_memory;
    }
  }
  return outcome;
}

TEST(AllocationFailure, OnAnyThreadGivesTooLarge) {
  const Outcome o = run_with_failures(false);
  EXPECT_GE(o.out_of_memory, 4);
}

TEST(AllocationFailure, OnAWorkerThreadGivesTooLarge) {
  if (std::thread::hardware_concurrency() < 2) GTEST_SKIP() << "one core: no worker threads";
  const Outcome o = run_with_failures(true);
  EXPECT_GE(o.out_of_memory, 1);
}

TEST(AllocationFailure, TheEngineStillWorksAfterwards) {
  PointCloud cloud = testing::sample_sphere(4000, 1.0, 5);
  cloud.normals.clear();
  QuadrangulateOptions options;
  options.target_faces = 300;
  options.threads = 2;
  StatusOr<QuadrangulateResult> r = quadrangulate(cloud, options);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_GT(r->quads.face_count(), 100u);
}

}  // namespace
}  // namespace quadcloud
