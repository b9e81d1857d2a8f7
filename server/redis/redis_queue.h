// RedisJobQueue: the job queue on a Redis Stream read by a consumer group.
//
//   enqueue   XADD <stream> * job <id>                       a new entry (usually done by
//                                                            RedisJobRecords::create, atomically)
//   take      XREADGROUP GROUP <group> <consumer> BLOCK ms   new entries, delivered to one consumer
//   heartbeat XCLAIM ... 0 <id> JUSTID  (only if still ours) resets the entry's idle time: the lease
//   take_over XAUTOCLAIM <min-idle>                          entries idle past the lease (a dead
//                                                            worker's) move to this consumer; their
//                                                            delivery count comes from XPENDING
//   ack       XACK + XDEL  (only if still ours)              done: the entry leaves the stream
//
// Lease: an entry is held while its owner heartbeats more often than the lease; one idle longer is
// taken over by the next worker that calls take_over(lease). Acked entries are deleted, so the
// stream's length is queued + in flight, and the group's pending count is in flight.
// Every call is one round trip (the multi-command ones are Lua scripts).
#pragma once

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include "redis_client.h"

namespace quadcloud::redis {

struct QueueOptions {
  std::string stream = "qc:queue";  // the stream's key
  std::string group = "workers";    // the consumer group every worker reads through
  std::string consumer;             // this worker's name, unique per process (host-pid-random)
};

struct QueueEntry {
  std::string entry_id;  // the stream id ("1734420000000-0")
  std::string job_id;
  int64_t deliveries = 1;  // times delivered: 1 from take(), 2+ after take-overs
};

struct QueueCounts {
  int64_t length = 0;   // entries in the stream: queued + in flight
  int64_t pending = 0;  // delivered to a consumer and not acked (in flight)
  int64_t consumers_with_pending = 0;
};

class RedisJobQueue {
 public:
  // `client` must outlive the queue; give take() with a block its own client (see RedisClient).
  RedisJobQueue(RedisClient& client, QueueOptions options);

  // Create the stream and the group (reading from the start) if missing; BUSYGROUP is fine.
  Status ensure_group();
  // Append a job; its stream entry id.
  StatusOr<std::string> enqueue(const std::string& job_id);
  // Up to `count` entries nobody has been given yet, waiting up to `block` (0 = do not wait) when
  // there are none. Re-creates the group when Redis lost it (NOGROUP).
  StatusOr<std::vector<QueueEntry>> take(int count, std::chrono::milliseconds block);
  // Renew the lease of entries this consumer holds; returns those it no longer holds (taken over
  // by another worker, or acked): their jobs must stop.
  StatusOr<std::vector<std::string>> heartbeat(const std::vector<std::string>& entry_ids);
  // Claim up to `count` entries idle for at least `min_idle` (their worker died or hangs).
  StatusOr<std::vector<QueueEntry>> take_over(std::chrono::milliseconds min_idle, int count);
  // Acknowledge and delete an entry this consumer holds; false when it no longer held it.
  StatusOr<bool> ack(const std::string& entry_id);
  // Length and pending count, for /metrics and autoscaling (one round trip, a pipeline).
  StatusOr<QueueCounts> counts();

  const QueueOptions& options() const { return options_; }

 private:
  RedisClient& client_;
  QueueOptions options_;
  std::string autoclaim_cursor_ = "0-0";
};

}  // namespace quadcloud::redis
