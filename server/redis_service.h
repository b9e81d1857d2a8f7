// RedisJobService: the scale-out backend of JobService (issue 12; design in server/redis/README.md).
// Records, the queue (a stream + consumer group) and per-job event streams live in Redis
// (quadcloud_redis); inputs and results on a SharedJobStore every process mounts. Any number of
// processes run it, each with a role:
//   api    HTTP: accepts uploads (file first, then one create script: record + idempotency key +
//          queue entry), serves records, results and events of every job; runs no engine
//   worker takes entries (XREADGROUP), renews its lease (heartbeat every lease/3), takes over the
//          entries of dead workers (XAUTOCLAIM, min-idle = lease), runs the engine, reports progress
//          and finishes fenced by its attempt number
//   all    both in one process
// Watchers of /v1/jobs/{id}/events and long polls are woken by one XREAD per process over the event
// streams of the jobs watched there, so a replica follows a job that runs on another machine live.
// Retention (every role, one process at a time by a lock key, qc:sweep SET NX PX one period): a
// terminal job past expires_ms is marked expired (410 for its results, as the embedded default),
// its files deleted, and its hash, events and idempotency key get a TTL of one more retention
// (then 404); store directories and spools that no record names are deleted after orphan_grace_s;
// consumers idle for 3 leases with nothing pending leave the group.
// Redis down: unavailable_reason() says so (/readyz 503, uploads and job routes 503 + Retry-After),
// running jobs go on and their finish() is retried until Redis is back.
#pragma once

#include <atomic>
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "job_manager.h"
#include "watchers.h"
#include "redis_client.h"
#include "redis_jobs.h"
#include "redis_queue.h"

namespace quadcloud::server {

struct RedisServiceOptions {
  std::string role = "all";   // api, worker, all
  JobManagerOptions jobs;     // workers (engine threads of a worker process), deadlines, attempts, ...
  double lease_s = 30;        // a claim without heartbeat for this long is taken over
  std::string consumer;       // this process' consumer name; "" = host-pid-random
  double progress_interval_s = 0.25;  // progress reports are sent at most this often per job
  double orphan_grace_s = 3600;       // the sweep deletes store directories no record names after this
};

class RedisJobService final : public JobService {
 public:
  RedisJobService(redis::RedisUrl url, RedisServiceOptions options, JobStore& store, EngineFn engine,
                  const Logger& logger, Metrics& metrics);
  ~RedisJobService() override;
  RedisJobService(const RedisJobService&) = delete;
  RedisJobService& operator=(const RedisJobService&) = delete;

  Status start() override;
  SubmitResult submit(Submission submission) override;
  std::optional<proto::JobRecord> get(const std::string& id) const override;
  Page list(std::optional<proto::JobState> state, size_t limit, const std::string& after) const override;
  CancelOutcome cancel_or_delete(const std::string& id, proto::JobRecord* record, Status* error = nullptr) override;
  StatusOr<std::string> result_file(const std::string& id, std::string_view kind, proto::MeshFormat format) override;
  uint64_t watch(const std::string& id, WatchFn fn) override;
  void unwatch(uint64_t token) override;
  bool closing() const override { return closing_.load(); }
  int queued_on_disk() const override;
  bool draining() const override { return draining_.load(); }
  bool queue_full() const override;
  int queue_depth() const override;
  int running() const override;
  void begin_drain() override;
  bool drain(double grace_s, double requeue_wait_s = 10) override;
  void stop() override;
  std::string unavailable_reason() const override;
  std::string extra_metrics() const override;

  const std::string& consumer() const { return consumer_; }

 private:
  struct Run {
    std::string job_id;
    std::string entry_id;
    int attempt = 0;
    std::shared_ptr<RunProgress> progress;
    uint64_t sent_seq = 0;
    std::chrono::steady_clock::time_point last_report{};
    std::atomic<bool> lost{false};  // lease lost / another attempt runs: the result is not reported
  };

  bool has_workers() const { return options_.role != "api"; }
  void note_redis_error(const Status& s) const;
  void health_loop();
  void watcher_loop();
  void worker_loop(int index);
  void reporter_loop();
  void sweeper_loop();
  void sweep();
  void run_entry(redis::RedisJobRecords& records, redis::RedisJobQueue& queue, const redis::QueueEntry& entry);
  bool sleep_unless_stopping(std::chrono::milliseconds d);

  const redis::RedisUrl url_;
  const RedisServiceOptions options_;
  JobStore& store_;
  EngineFn engine_;
  const Logger& logger_;
  Metrics& metrics_;
  std::string consumer_;

  // Clients: one per thread that blocks (XREAD, XREADGROUP), shared ones for short calls.
  std::unique_ptr<redis::RedisClient> api_client_;     // HTTP requests (serialized)
  std::unique_ptr<redis::RedisClient> health_client_;  // PING + counts
  std::unique_ptr<redis::RedisClient> watch_client_;   // the watchers' XREAD
  std::unique_ptr<redis::RedisClient> run_client_;     // begin/progress/finish/heartbeat of runs
  std::unique_ptr<redis::RedisClient> sweep_client_;   // the retention sweep
  std::vector<std::unique_ptr<redis::RedisClient>> take_clients_;  // one per worker thread
  std::unique_ptr<redis::RedisJobRecords> api_records_;
  std::unique_ptr<redis::RedisJobQueue> api_queue_;
  std::unique_ptr<redis::RedisJobRecords> run_records_;
  std::unique_ptr<redis::RedisJobQueue> run_queue_;

  // Health, refreshed by health_loop (every 250 ms).
  std::atomic<bool> up_{false};
  mutable std::mutex health_mu_;
  std::string down_reason_ = "not connected yet";
  std::atomic<int64_t> stream_length_{0};
  std::atomic<int64_t> pending_{0};
  mutable std::atomic<int64_t> last_error_ms_{0};  // steady ms of the last Redis failure seen
  std::atomic<uint64_t> takeovers_{0};
  std::atomic<uint64_t> lost_leases_{0};
  std::atomic<uint64_t> swept_expired_{0};     // jobs this process expired (results deleted)
  std::atomic<uint64_t> swept_orphans_{0};     // store directories / spools without a record deleted
  std::atomic<uint64_t> pruned_consumers_{0};  // dead consumer names removed from the group

  // Last record seen per job, answered while Redis is unreachable (streams do not end as "deleted").
  mutable std::mutex cache_mu_;
  mutable std::map<std::string, proto::JobRecord> last_seen_;

  std::atomic<bool> draining_{false};
  std::atomic<bool> stopping_{false};
  std::atomic<bool> closing_{false};
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::vector<std::shared_ptr<Run>> runs_;
  int running_ = 0;

  mutable std::mutex watch_mu_;
  std::condition_variable watch_cv_;
  std::map<std::string, std::string> watch_last_id_;  // job -> last event id read (under watch_mu_)
  WatcherRegistry watchers_;

  std::vector<std::thread> threads_;
};

}  // namespace quadcloud::server
