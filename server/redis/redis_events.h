// RedisJobEvents: the reader of a job's event stream (<prefix>job:<id>:events), written by the
// RedisJobRecords scripts with every state change and progress report. A watcher on any replica
// reads from the last id it saw (an SSE Last-Event-ID, or "0-0" for the whole history), blocking
// until something new arrives, so it follows a job that runs on another machine live.
//
// Events: type=state  {state, attempt[, error_code, error_message]}
//         type=progress {stage, fraction, seq, attempt}
// The stream is trimmed to about JobRecordsOptions::events_maxlen entries (XADD MAXLEN ~): a watcher
// that fell further behind reads from the oldest kept event (and should read the record first).
#pragma once

#include <chrono>
#include <map>
#include <string>
#include <vector>

#include "redis_client.h"
#include "redis_jobs.h"

namespace quadcloud::redis {

struct JobEvent {
  std::string id;  // stream id, increasing ("1734420000000-3"): the SSE event id
  std::map<std::string, std::string> fields;

  const std::string& type() const;  // "state" or "progress"
  std::string field(const std::string& name) const;  // "" when absent
};

class RedisJobEvents {
 public:
  // Give the reader its own client: a blocking read holds its connection for the block time.
  RedisJobEvents(RedisClient& client, JobKeys keys = {});

  // Events of job `id` after `after_id` ("0-0" = from the first kept), at most `count`, waiting up
  // to `block` for the first one (0 = do not wait). Empty when nothing came.
  StatusOr<std::vector<JobEvent>> read(const std::string& id, const std::string& after_id, int count,
                                       std::chrono::milliseconds block);

 private:
  RedisClient& client_;
  JobKeys keys_;
};

// Whether an SSE Last-Event-ID is a stream id ("ms-seq"); anything else should read from "0-0".
bool is_stream_id(const std::string& text);

}  // namespace quadcloud::redis
