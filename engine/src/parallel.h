// parallel_for over an index range, for the engine's per-point loops, on one pool of threads that
// the whole process shares (started on first use, hardware concurrency - 1 workers; the caller is
// the last worker).
//
// Work is split into contiguous chunks handed out dynamically, so results written per index are
// deterministic regardless of scheduling (the chunk size depends only on n and the worker count).
// The body must be thread-safe for distinct indices. If it throws, no new chunk is started, the
// loop waits for the chunks already running and rethrows the first exception on the calling thread
// (std::bad_alloc included, which quadrangulate() turns into a Status).
//
// Nested loops (a body that calls parallel_for) and loops started from several threads at once
// cannot deadlock: a caller never waits for a helper that has not started; it runs every chunk no
// helper took itself, and helpers that arrive after the loop ended do nothing.
#pragma once

#include <algorithm>
#include <cstdint>
#include <thread>

namespace quadcloud {

// Cap on the workers parallel loops started from this thread may use; 0 = no cap. Set through
// ScopedWorkerLimit (quadrangulate() does, from QuadrangulateOptions::threads). Pool workers run a
// loop's chunks under the limit of the thread that started it, so nested loops respect it too.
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

namespace detail {

// A non-owning reference to a callable taking (begin, end).
struct ChunkFn {
  void* object;
  void (*call)(void* object, int64_t begin, int64_t end);
  void operator()(int64_t begin, int64_t end) const { call(object, begin, end); }
};

// Runs fn over [0, n) in chunks of `chunk` on the calling thread and up to `helpers` pool workers;
// rethrows the first exception a chunk threw (parallel.cpp).
void run_on_pool(int64_t n, int64_t chunk, int helpers, ChunkFn fn);

// Threads the process pool has started (for tests).
int pool_threads();

}  // namespace detail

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
  using B = std::remove_reference_t<Body>;
  detail::ChunkFn fn{const_cast<void*>(static_cast<const void*>(&body)), [](void* object, int64_t begin, int64_t end) {
                       (*static_cast<B*>(object))(begin, end);
                     }};
  detail::run_on_pool(n, chunk, threads - 1, fn);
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
