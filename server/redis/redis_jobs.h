// RedisJobRecords: job records (proto::JobRecord) in Redis hashes, shared by every replica, with
// compare-and-set state transitions, global idempotency keys and a per-job event stream.
//
// Keys (prefix "qc:" by default; see README.md):
//   <p>job:<id>          hash: the record's fields, plus worker, entry, version
//   <p>job:<id>:events   stream: state and progress events (XADD MAXLEN ~), read by watchers
//   <p>idem:<key>        string: the job id an Idempotency-Key made (SET NX)
//   <p>jobs              sorted set: job ids by created_ms (listing)
//
// Every write is one Lua script, so a record, its event and (for create/finish) its queue entry
// change together or not at all. A run is fenced by its attempt number: begin_attempt() makes the
// job `running` with attempts+1 and returns that number; progress() and finish() of a run apply
// only while the record is still running that same attempt, so a worker whose job was taken over
// (or cancelled) cannot overwrite the record, and two workers cannot both finish a job.
#pragma once

#include <chrono>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "quadcloud/proto/wire.h"
#include "redis_client.h"
#include "redis_queue.h"

namespace quadcloud::redis {

struct JobKeys {
  std::string prefix = "qc:";
  std::string job(const std::string& id) const { return prefix + "job:" + id; }
  std::string events(const std::string& id) const { return prefix + "job:" + id + ":events"; }
  std::string idempotency(const std::string& key) const { return prefix + "idem:" + key; }
  std::string index() const { return prefix + "jobs"; }
};

struct JobRecordsOptions {
  JobKeys keys;
  int64_t events_maxlen = 1000;          // per job, approximate (MAXLEN ~)
  int64_t idempotency_ttl_ms = 86'400'000;  // how long an Idempotency-Key is remembered; 0 = until remove()
  int max_attempts = 3;                  // begin_attempt() past this fails the job as `interrupted`
  int64_t retention_ms = 86'400'000;     // expires_ms = finished_ms + this
};

// A record's state as a transition found it.
struct JobVersion {
  proto::JobState state = proto::JobState::kQueued;
  int attempts = 0;
};

struct CreateResult {
  bool created = false;   // false: the idempotency key already named a job
  std::string job_id;     // the new job, or the existing one
  std::string entry_id;   // the queue entry, when enqueued
};

enum class AttemptOutcome {
  kStarted,    // run it: `attempt` is this run's fencing number
  kTerminal,   // already succeeded/failed/cancelled (cancelled while queued): ack and drop
  kExhausted,  // attempts reached max_attempts: now failed with `interrupted`; ack and drop
  kMissing,    // no record (deleted): ack and drop
};
struct AttemptResult {
  AttemptOutcome outcome = AttemptOutcome::kMissing;
  int attempt = 0;
  proto::JobState state = proto::JobState::kQueued;
};

struct TransitionResult {
  bool applied = false;  // false: refused, `current` says why (another attempt, another state)
  JobVersion current;    // after the transition when applied, as found otherwise
};

class RedisJobRecords {
 public:
  RedisJobRecords(RedisClient& client, JobRecordsOptions options = {});

  // Store a new record (state queued) and, when `queue` is given, its queue entry, atomically.
  // With record.idempotency_key set, a key already used returns that job instead (created=false).
  StatusOr<CreateResult> create(const proto::JobRecord& record, const RedisJobQueue* queue);
  // kNotFound when there is no such job.
  StatusOr<proto::JobRecord> get(const std::string& id);
  // The job an Idempotency-Key made, if any.
  StatusOr<std::optional<std::string>> find_idempotency_key(const std::string& key);
  // Newest first, at most `limit`.
  StatusOr<std::vector<std::string>> list(int limit);

  // A worker starts a run of the job of a queue entry it took (or took over).
  StatusOr<AttemptResult> begin_attempt(const std::string& id, const std::string& worker,
                                        const std::string& entry_id, int64_t now_ms);
  // Progress of run `attempt`; not applied when the job is no longer running that attempt (the
  // worker must stop: cancelled, or taken over).
  StatusOr<TransitionResult> progress(const std::string& id, int attempt, const std::string& stage,
                                      double fraction);
  // End run `attempt`: succeeded, failed (with `error`) or cancelled. When `queue` and `entry_id`
  // are given, the entry is acked and deleted in the same script.
  StatusOr<TransitionResult> finish(const std::string& id, int attempt, proto::JobState state,
                                    const std::optional<proto::JobError>& error, int64_t now_ms,
                                    const RedisJobQueue* queue = nullptr, const std::string& entry_id = "");
  // Hand run `attempt` back (a draining worker): queued again, the attempt not counted, the old
  // entry acked and a new one added so that another worker takes it at once.
  StatusOr<TransitionResult> requeue(const std::string& id, int attempt, const RedisJobQueue& queue,
                                     const std::string& entry_id);
  // A user's cancel: a queued or running job becomes cancelled (a running worker sees it on its
  // next progress()).
  StatusOr<TransitionResult> cancel(const std::string& id, int64_t now_ms);
  // Delete the record, its events and its idempotency key.
  Status remove(const std::string& id);

  const JobRecordsOptions& options() const { return options_; }

 private:
  RedisClient& client_;
  JobRecordsOptions options_;
};

// Field/value pairs of a record as stored in its hash (exposed for tests and the README).
std::vector<std::string> job_record_fields(const proto::JobRecord& record);
StatusOr<proto::JobRecord> job_record_from_fields(const std::map<std::string, std::string>& fields);

}  // namespace quadcloud::redis
