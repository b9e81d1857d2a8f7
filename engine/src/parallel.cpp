#include "parallel.h"

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <deque>
#include <exception>
#include <memory>
#include <mutex>
#include <thread>
#include <utility>

namespace quadcloud::detail {
namespace {

// One parallel loop: chunks are claimed from `next`; helpers enter while the loop is open, and the
// caller closes it once every chunk has been claimed, then waits for the helpers inside.
struct Loop {
  Loop(int64_t n, int64_t chunk, ChunkFn fn, int limit) : n(n), chunk(chunk), fn(fn), limit(limit) {}

  const int64_t n;
  const int64_t chunk;
  const ChunkFn fn;  // valid while the loop is open or a helper is inside
  const int limit;   // the caller's worker limit, for nested loops
  std::atomic<int64_t> next{0};

  std::mutex mutex;
  std::condition_variable left;
  int inside = 0;
  bool closed = false;
  std::exception_ptr error;

  void work() {
    for (;;) {
      const int64_t begin = next.fetch_add(chunk, std::memory_order_relaxed);
      if (begin >= n) return;
      try {
        fn(begin, std::min(n, begin + chunk));
      } catch (...) {
        next.store(n, std::memory_order_relaxed);  // no new chunks
        std::lock_guard lock(mutex);
        if (!error) error = std::current_exception();
        return;
      }
    }
  }
  bool enter() {
    std::lock_guard lock(mutex);
    if (closed) return false;
    ++inside;
    return true;
  }
  void leave() {
    std::lock_guard lock(mutex);
    if (--inside == 0 && closed) left.notify_all();
  }
  void close_and_wait() {
    std::unique_lock lock(mutex);
    closed = true;
    left.wait(lock, [&] { return inside == 0; });
  }
};

class Pool {
 public:
  explicit Pool(int threads) : threads_(threads) {
    for (int t = 0; t < threads; ++t) std::thread([this] { serve(); }).detach();
  }
  int threads() const { return threads_; }

  void submit(const std::shared_ptr<Loop>& loop, int copies) {
    {
      std::lock_guard lock(mutex_);
      for (int c = 0; c < copies; ++c) queue_.push_back(loop);
    }
    if (copies == 1) {
      wake_.notify_one();
    } else {
      wake_.notify_all();
    }
  }
  // Drops the copies of a closed loop no worker has picked up.
  void withdraw(const Loop* loop) {
    std::lock_guard lock(mutex_);
    std::erase_if(queue_, [&](const std::shared_ptr<Loop>& l) { return l.get() == loop; });
  }

 private:
  void serve() {
    for (;;) {
      std::shared_ptr<Loop> loop;
      {
        std::unique_lock lock(mutex_);
        wake_.wait(lock, [&] { return !queue_.empty(); });
        loop = std::move(queue_.front());
        queue_.pop_front();
      }
      if (!loop->enter()) continue;
      {
        ScopedWorkerLimit limit(loop->limit);
        loop->work();
      }
      loop->leave();
    }
  }

  const int threads_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<std::shared_ptr<Loop>> queue_;
};

// Started on first use and never destroyed: its workers are detached and idle between loops, so
// exiting the process while another thread still runs a loop cannot hang on joining them.
Pool& pool() {
  static Pool* const instance = [] {
    const unsigned hw = std::thread::hardware_concurrency();
    return new Pool(std::clamp(static_cast<int>(hw) - 1, 1, 63));
  }();
  return *instance;
}

}  // namespace

void run_on_pool(int64_t n, int64_t chunk, int helpers, ChunkFn fn) {
  Pool& p = pool();
  auto loop = std::make_shared<Loop>(n, chunk, fn, t_worker_limit);
  const int copies = std::min(helpers, p.threads());
  if (copies > 0) p.submit(loop, copies);
  loop->work();
  loop->close_and_wait();
  if (copies > 0) p.withdraw(loop.get());
  // The caller takes the error out of the loop, so that the exception is released on this thread:
  // a helper may still hold the loop and destroy it after this returns, and libstdc++'s exception
  // reference count is not visible to ThreadSanitizer (it reported that release as a race with the
  // caller's catch block).
  if (std::exception_ptr error = std::exchange(loop->error, nullptr)) std::rethrow_exception(error);
}

int pool_threads() { return pool().threads(); }

}  // namespace quadcloud::detail
