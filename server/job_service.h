// JobService: what the HTTP side (Router, HttpServer) asks of the jobs, behind one seam.
// JobManager (job_manager.h) is the embedded default: an in-process queue and worker pool over a
// LocalJobStore. RedisJobService (redis_service.h, issue 12) is the scale-out backend: records,
// queue and events in Redis, files on a shared --store-dir, any number of api/worker processes.
// All functions are thread-safe.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "quadcloud/engine/status.h"
#include "quadcloud/proto/wire.h"

namespace quadcloud::server {

// Called on every change of a watched job (state, progress), from any thread, with no lock held;
// it must be cheap (post to an executor).
using WatchFn = std::function<void()>;

class JobService {
 public:
  virtual ~JobService() = default;

  // Start what runs in the background (workers, sweeper; recovery of the embedded store).
  virtual Status start() = 0;

  struct Submission {
    std::string spool_path;       // the uploaded geometry, spooled (and fsynced) by the store's spool
    int64_t bytes = 0;            // its size
    std::string sha256;           // its digest, computed while spooling
    std::string head;             // its first bytes (format, declared point count)
    proto::JobOptions options;
    std::string idempotency_key;  // "" = none
    std::string request_id;       // for the logs
  };
  // kUnavailable: the backend (Redis) cannot be reached now; nothing was made (503 + Retry-After).
  enum class SubmitOutcome { kCreated, kExisting, kQueueFull, kKeyConflict, kDraining, kRejected, kUnavailable };
  struct SubmitResult {
    SubmitOutcome outcome = SubmitOutcome::kRejected;
    proto::JobRecord record;  // kCreated, kExisting
    Status status;            // kRejected: why (sniffing, empty body, store failure)
  };
  // Durable before it returns kCreated. The spool file is consumed (moved or deleted) in every case.
  virtual SubmitResult submit(Submission submission) = 0;

  // The job with its live progress merged in; nullopt if unknown.
  virtual std::optional<proto::JobRecord> get(const std::string& id) const = 0;

  struct Page {
    std::vector<proto::JobRecord> jobs;  // newest first
    std::string next_cursor;             // "" on the last page
  };
  virtual Page list(std::optional<proto::JobState> state, size_t limit, const std::string& after) const = 0;

  enum class CancelOutcome { kNotFound, kCancelled, kCancelRequested, kDeleted, kStoreError };
  // Queued: cancelled now. Running: cancellation requested (the engine stops at its next check).
  // Finished: the job and its files deleted. kStoreError: the cancellation could not be recorded
  // durably (`error` says why).
  virtual CancelOutcome cancel_or_delete(const std::string& id, proto::JobRecord* record, Status* error = nullptr) = 0;

  // The file of a succeeded job's result (the canonical PLY, or a cached conversion). Blocking.
  virtual StatusOr<std::string> result_file(const std::string& id, std::string_view kind, proto::MeshFormat format) = 0;

  // Watch a job: `fn` runs after every change of it, and once when the service shuts down.
  virtual uint64_t watch(const std::string& id, WatchFn fn) = 0;
  virtual void unwatch(uint64_t token) = 0;
  // True once the drain is over (streams end with a message saying the server stops).
  virtual bool closing() const = 0;
  // Jobs whose record says queued (after a drain: the ones the next start runs).
  virtual int queued_on_disk() const = 0;

  virtual bool draining() const = 0;
  virtual bool queue_full() const = 0;
  virtual int queue_depth() const = 0;
  virtual int running() const = 0;

  // SIGTERM: refuse new jobs, workers take no more from the queue.
  virtual void begin_drain() = 0;
  // Wait up to `grace_s` for running jobs; then hand them back. False if a run did not stop.
  virtual bool drain(double grace_s, double requeue_wait_s = 10) = 0;
  // Stop the background threads.
  virtual void stop() = 0;

  // The backend cannot be reached (Redis down): a reason for /readyz and the 503s; "" when fine.
  // The embedded default is always reachable.
  virtual std::string unavailable_reason() const { return ""; }
  // Extra Prometheus lines for /metrics (role, stream length, ...); "" for the embedded default.
  virtual std::string extra_metrics() const { return ""; }
};

// The wait of a drain, the same for both backends: up to `grace_s` for `running` to reach 0; past
// it `hand_back()` (called under `lock`) asks every run to stop for requeueing, and up to
// `requeue_wait_s` more is given. `lock` holds the mutex that guards `running`; `cv` is notified
// when it changes. True when no run is left.
inline bool wait_out_runs(std::unique_lock<std::mutex>& lock, std::condition_variable& cv, const int& running,
                          double grace_s, double requeue_wait_s, const std::function<void()>& hand_back) {
  using Clock = std::chrono::steady_clock;
  const auto after = [](double s) {
    return Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
  };
  cv.wait_until(lock, after(grace_s), [&] { return running == 0; });
  if (running > 0) {
    hand_back();
    cv.wait_until(lock, after(requeue_wait_s), [&] { return running == 0; });
  }
  return running == 0;
}

}  // namespace quadcloud::server
