// parallel_for (engine/src/parallel.h): one pool for the process, the caller's worker limit,
// exceptions back to the caller, nested loops.
#include "parallel.h"

#include <gtest/gtest.h>

#include <atomic>
#include <mutex>
#include <new>
#include <set>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace quadcloud {
namespace {

std::set<std::thread::id> threads_of_loop(int64_t n) {
  std::mutex mutex;
  std::set<std::thread::id> seen;
  parallel_for(
      n,
      [&](int64_t) {
        std::lock_guard lock(mutex);
        seen.insert(std::this_thread::get_id());
      },
      1);
  return seen;
}

TEST(ParallelFor, EveryIndexOnceAndTheSameThreadsEveryTime) {
  std::vector<int> hits(100000, 0);
  parallel_for(static_cast<int64_t>(hits.size()), [&](int64_t i) { ++hits[i]; });
  for (int h : hits) ASSERT_EQ(h, 1);
  // A persistent pool: many loops never start more threads than the pool has, plus the caller.
  std::set<std::thread::id> all;
  for (int round = 0; round < 200; ++round) {
    for (std::thread::id id : threads_of_loop(4096)) all.insert(id);
  }
  EXPECT_LE(static_cast<int>(all.size()), detail::pool_threads() + 1);
}

TEST(ParallelFor, RespectsTheCallersWorkerLimit) {
  ScopedWorkerLimit one(1);
  const std::set<std::thread::id> seen = threads_of_loop(100000);
  ASSERT_EQ(seen.size(), 1u);
  EXPECT_EQ(*seen.begin(), std::this_thread::get_id());
}

TEST(ParallelFor, AnExceptionInABodyReachesTheCaller) {
  for (int64_t bad : {int64_t{0}, int64_t{4999}, int64_t{99999}}) {
    std::atomic<int64_t> ran{0};
    try {
      parallel_for(100000, [&](int64_t i) {
        ran.fetch_add(1);
        if (i == bad) throw std::runtime_error("body failed at " + std::to_string(i));
      });
      ADD_FAILURE() << "no exception";
    } catch (const std::runtime_error& e) {
      EXPECT_EQ(std::string(e.what()), "body failed at " + std::to_string(bad));
    }
    EXPECT_GE(ran.load(), 1);
  }
  // bad_alloc too (the engine's allocations), on whichever thread ran the chunk.
  EXPECT_THROW(parallel_for(100000, [](int64_t i) {
                 if (i % 1000 == 999) throw std::bad_alloc();
               }),
               std::bad_alloc);
  // The pool is still usable afterwards.
  std::atomic<int64_t> sum{0};
  parallel_for(10000, [&](int64_t i) { sum.fetch_add(i); });
  EXPECT_EQ(sum.load(), int64_t{10000} * 9999 / 2);
}

TEST(ParallelFor, NestedLoopsAndLoopsFromManyThreadsFinish) {
  // Every body starts a loop of its own; several threads do this at once. A pool that waited for
  // queued helpers would deadlock here (ctest's timeout would end the test).
  std::atomic<int64_t> total{0};
  auto nested = [&] {
    parallel_for(
        64,
        [&](int64_t) {
          parallel_for(
              2048, [&](int64_t) { total.fetch_add(1, std::memory_order_relaxed); }, 16);
        },
        1);
  };
  std::vector<std::thread> callers;
  for (int t = 0; t < 4; ++t) callers.emplace_back(nested);
  for (std::thread& t : callers) t.join();
  EXPECT_EQ(total.load(), int64_t{4} * 64 * 2048);
}

TEST(ParallelFor, NestedLoopsKeepTheOuterLimit) {
  ScopedWorkerLimit one(1);
  std::mutex mutex;
  std::set<std::thread::id> seen;
  parallel_for(
      8,
      [&](int64_t) {
        parallel_for(
            4096,
            [&](int64_t) {
              std::lock_guard lock(mutex);
              seen.insert(std::this_thread::get_id());
            },
            1);
      },
      1);
  EXPECT_EQ(seen.size(), 1u);
}

}  // namespace
}  // namespace quadcloud
