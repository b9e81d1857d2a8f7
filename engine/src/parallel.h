// A tiny parallel_for over an index range on std::thread, for the engine's per-point loops.
//
// Work is split into contiguous chunks handed out dynamically, so results written per index are
// deterministic regardless of scheduling. The body must be thread-safe for distinct indices and must
// not throw (engine code does not throw; exceptions inside a worker would terminate).
#pragma once

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <thread>
#include <vector>

namespace quadcloud {

// Cap on the workers parallel loops started from this thread may use; 0 = no cap. Set through
// ScopedWorkerLimit (quadrangulate() does, from QuadrangulateOptions::threads).
inline thread_local int t_worker_limit = 0;

// Number of worker threads to use: hardware concurrency, at least 1, at most `cap` and the limit.
inline int worker_count(int cap = 64) {
  const unsigned hw = std::thread::hardware_concurrency();
  if (t_worker_limit > 0) cap = std::min(cap, t_worker_limit);
  return std::clamp(static_cast<int>(hw == 0 ? 1 : hw), 1, std::max(1, cap));
}

// Limits the workers of the parallel loops this thread starts, for the guard's lifetime.
class ScopedWorkerLimit {
 public:
  explicit ScopedWorkerLimit(int limit) : saved_(t_worker_limit) { t_worker_limit = limit; }
  ~ScopedWorkerLimit() { t_worker_limit = saved_; }
  ScopedWorkerLimit(const ScopedWorkerLimit&) = delete;
  ScopedWorkerLimit& operator=(const ScopedWorkerLimit&) = delete;

 private:
  int saved_;
};

// Calls body(begin, end) on disjoint sub-ranges of [0, n) from up to worker_count() threads.
// Ranges smaller than `min_chunk` run on the calling thread.
template <typename Body>
void parallel_for_chunks(int64_t n, Body&& body, int64_t min_chunk = 1024) {
  if (n <= 0) return;
  const int threads = worker_count();
  if (threads <= 1 || n <= min_chunk) {
    body(int64_t{0}, n);
    return;
  }
  const int64_t chunk = std::max<int64_t>(min_chunk / 4 + 1, n / (threads * 16) + 1);
  std::atomic<int64_t> next{0};
  auto worker = [&]() {
    for (;;) {
      const int64_t begin = next.fetch_add(chunk);
      if (begin >= n) return;
      body(begin, std::min(n, begin + chunk));
    }
  };
  std::vector<std::thread> pool;
  pool.reserve(threads - 1);
  for (int t = 1; t < threads; ++t) pool.emplace_back(worker);
  worker();
  for (std::thread& t : pool) t.join();
}

// Calls body(i) for every i in [0, n), in parallel.
template <typename Body>
void parallel_for(int64_t n, Body&& body, int64_t min_chunk = 1024) {
  parallel_for_chunks(
      n, [&](int64_t begin, int64_t end) {
        for (int64_t i = begin; i < end; ++i) body(i);
      },
      min_chunk);
}

}  // namespace quadcloud
