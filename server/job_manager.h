// JobManager: admission, the bounded job queue, the engine worker pool, cancellation, deadlines,
// retention and recovery after a restart. Engine work runs only on its own worker threads, never on
// the HTTP I/O threads. All public functions are thread-safe.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <type_traits>
#include <vector>

#include "job_service.h"
#include "job_store.h"
#include "log.h"
#include "metrics.h"
#include "watchers.h"
#include "quadcloud/engine/quadrangulate.h"
#include "quadcloud/proto/wire.h"

namespace quadcloud::server {

// The engine as the job runner sees it; the server binary passes quadcloud::quadrangulate. `input`
// is what a streamed input kept of the whole cloud (null when it was read whole); an engine that
// takes no summary (the tests' box engine) is accepted too.
class EngineFn {
 public:
  using Fn = std::function<StatusOr<QuadrangulateResult>(const PointCloud&, const QuadrangulateOptions&, Progress*,
                                                         const InputSummary*)>;
  EngineFn() = default;
  template <class F>
    requires(!std::is_same_v<std::decay_t<F>, EngineFn> &&
             std::is_invocable_r_v<StatusOr<QuadrangulateResult>, F&, const PointCloud&, const QuadrangulateOptions&,
                                   Progress*, const InputSummary*>)
  EngineFn(F f) : fn_(std::move(f)) {}  // NOLINT(google-explicit-constructor): a lambda converts
  template <class F>
    requires(!std::is_invocable_v<F&, const PointCloud&, const QuadrangulateOptions&, Progress*, const InputSummary*> &&
             std::is_invocable_r_v<StatusOr<QuadrangulateResult>, F&, const PointCloud&, const QuadrangulateOptions&,
                                   Progress*>)
  EngineFn(F f)  // NOLINT(google-explicit-constructor)
      : fn_([f = std::move(f)](const PointCloud& c, const QuadrangulateOptions& o, Progress* p,
                               const InputSummary*) mutable { return f(c, o, p); }) {}
  StatusOr<QuadrangulateResult> operator()(const PointCloud& cloud, const QuadrangulateOptions& options,
                                           Progress* progress, const InputSummary* input = nullptr) const {
    return fn_(cloud, options, progress, input);
  }
  explicit operator bool() const { return static_cast<bool>(fn_); }

 private:
  Fn fn_;
};

struct JobManagerOptions {
  int workers = 2;              // jobs run at once (one worker thread each)
  int threads_per_job = 0;      // engine threads per job; 0 = cores / jobs running (at the job's start)
  int queue_length = 64;        // queued jobs; one more is kQueueFull
  double job_deadline_s = 900;  // a run past this is cancelled and fails with deadline_exceeded
  double retention_s = 86400;   // results deleted this long after the job ends (then 410)
  int max_attempts = 3;         // a job found "running" after this many starts fails as interrupted
  int64_t max_points = 200'000'000;  // checked from the header at upload, and by the reader (kTooLarge)
  // Inputs of more points than this (estimate_point_count) are streamed and voxel-thinned to at most
  // this many as they are read (quadcloud/engine/stream.h); 0: the CLI's `--stream auto` policy for
  // the job's target (64 points per quad, 1M to 8M).
  int64_t stream_points = 0;
};

// Progress of one run: what the engine reports, and whether it must stop (user cancel, drain
// requeue, deadline). Thread-safe; the engine polls it from any thread.
class RunProgress final : public Progress {
 public:
  RunProgress(std::chrono::steady_clock::time_point deadline, uint64_t first_seq, std::function<void()> on_change = {})
      : deadline_(deadline), on_change_(std::move(on_change)), seq_(first_seq) {}
  void report(std::string_view stage, double fraction) override;
  bool cancelled() const override;

  proto::JobProgress snapshot() const;
  void cancel_by_user() { user_cancel_ = true; }
  void cancel_for_requeue() { requeue_ = true; }
  bool user_cancelled() const { return user_cancel_; }
  bool requeue_requested() const { return requeue_; }
  bool deadline_passed() const { return std::chrono::steady_clock::now() >= deadline_; }

 private:
  const std::chrono::steady_clock::time_point deadline_;
  const std::function<void()> on_change_;
  std::atomic<bool> user_cancel_{false};
  std::atomic<bool> requeue_{false};
  mutable std::mutex mu_;
  std::string stage_;
  double fraction_ = 0;
  uint64_t seq_;
};

class JobManager final : public JobService {
 public:
  JobManager(JobStore& store, JobManagerOptions options, EngineFn engine, const Logger& logger, Metrics& metrics);
  ~JobManager() override;
  JobManager(const JobManager&) = delete;
  JobManager& operator=(const JobManager&) = delete;

  // Recover the store (queued and interrupted jobs run again, or fail after max_attempts), expire
  // old results, start the workers and the retention sweeper.
  Status start() override;

  // Durable before it returns kCreated: the input and the record are fsynced in the job directory.
  // The spool file is consumed (moved or deleted) in every case.
  SubmitResult submit(Submission submission) override;

  // The job with its live progress merged in; nullopt if unknown.
  std::optional<proto::JobRecord> get(const std::string& id) const override;

  Page list(std::optional<proto::JobState> state, size_t limit, const std::string& after) const override;

  // Queued: cancelled now. Running: cancellation requested (the engine stops at its next check).
  // Finished: the job and its files deleted. kStoreError: the cancellation could not be recorded
  // durably (the job stays queued; `error` says why).
  CancelOutcome cancel_or_delete(const std::string& id, proto::JobRecord* record, Status* error = nullptr) override;

  // The file of a succeeded job's result: the canonical PLY, or another format converted from it
  // on first request and cached in the store. Blocking (disk, conversion): not on an I/O thread.
  // kNotFound "store_missing_file" when the canonical file is gone while the record says it is there.
  StatusOr<std::string> result_file(const std::string& id, std::string_view kind, proto::MeshFormat format) override;

  // Watch a job: `fn` runs after every change of it, and once when the manager shuts down.
  uint64_t watch(const std::string& id, WatchFn fn) override;
  void unwatch(uint64_t token) override;
  // True once the drain is over (streams end with a message saying the server stops).
  bool closing() const override { return closing_.load(); }
  // Jobs whose record on disk says queued (after a drain: the ones the next start runs).
  int queued_on_disk() const override;

  bool draining() const override;
  bool queue_full() const override;
  int queue_depth() const override;
  int running() const override;

  // SIGTERM: refuse new jobs, workers take no more from the queue.
  void begin_drain() override;
  // Wait up to `grace_s` for running jobs; then cancel them for requeue (they go back to "queued"
  // on disk) and wait up to `requeue_wait_s` more. Joins the workers. False if a run did not stop.
  bool drain(double grace_s, double requeue_wait_s = 10) override;

  // Delete results of jobs past retention (marks them expired), and the records (and every file)
  // of jobs expired for one more retention period. Run periodically and at start.
  void sweep_expired();

  // Stop the workers and the sweeper (after drain, or in tests). Running jobs are cancelled for requeue.
  void stop() override;

 private:
  struct Entry {
    proto::JobRecord record;
    std::shared_ptr<RunProgress> progress;  // set from when a worker claims the job until it ends
    bool corrupt = false;                   // its record on disk is unreadable (shown as failed/store_corrupt)
  };

  void worker_loop();
  void sweeper_loop();
  // Run one job to its end state (or back to queued when requeued); returns the final record.
  proto::JobRecord run_job(proto::JobRecord record, RunProgress& progress, int threads);
  Status write_results(const proto::JobRecord& record, const QuadrangulateResult& result,
                       const nlohmann::json& input_info);
  void finish(proto::JobRecord& record, proto::JobState state, std::optional<proto::JobError> error);
  Status save_logged(const proto::JobRecord& record);
  // Save until it succeeds or the manager stops (a full disk): a state is reported only once durable.
  bool save_until_durable(const proto::JobRecord& record);
  int threads_for_next_job() const;
  std::string new_job_id();

  JobStore& store_;
  const JobManagerOptions options_;
  EngineFn engine_;
  const Logger& logger_;
  Metrics& metrics_;

  mutable std::mutex mu_;
  std::condition_variable cv_;          // queue changes, stop, running count changes
  std::map<std::string, Entry> jobs_;
  std::deque<std::string> queue_;
  std::map<std::string, std::string> idempotency_;  // key -> job id
  int running_ = 0;
  bool draining_ = false;
  bool stopping_ = false;

  std::atomic<bool> closing_{false};
  WatcherRegistry watchers_;

  std::mutex submit_mu_;  // serializes admission (idempotency check + durable create)
  std::vector<std::thread> workers_;
  std::thread sweeper_;
};

// Shared by the embedded JobManager and the Redis backend (redis_service.h): the same checks, the
// same engine run and the same files, whichever process runs the job.
// An upload's checks before it becomes a job (empty, format by content, a PLY header past
// max_points); the input format's name.
StatusOr<std::string> check_upload(const JobService::Submission& submission, int64_t max_points);
// Run job `record` on the store's input: engine, results, preview. The record at its end state
// (succeeded/failed/cancelled), or queued with the attempt given back when requeue was requested.
proto::JobRecord run_job_on_store(JobStore& store, const JobManagerOptions& options, const EngineFn& engine,
                                  proto::JobRecord record, RunProgress& progress, int threads);
Status write_job_results(JobStore& store, const proto::JobRecord& record, const QuadrangulateResult& result,
                         const nlohmann::json& input_info);
StatusOr<std::string> result_file_on_store(JobStore& store, const std::string& id, std::string_view kind,
                                           proto::MeshFormat format);
// End state, error, finished/expires times, seq + 1.
void finish_record(proto::JobRecord& record, double retention_s, proto::JobState state,
                   std::optional<proto::JobError> error);
// "j" + 24 random hex digits.
std::string new_random_job_id();

}  // namespace quadcloud::server
