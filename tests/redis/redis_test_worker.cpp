// A worker process for the take-over test: takes one queue entry, starts its attempt, prints
//   took <entry> <job> <attempt>
// and then heartbeats every HEARTBEAT_MS until it is killed (the test SIGKILLs it) or loses the entry.
//   redis_test_worker URL STREAM GROUP CONSUMER HEARTBEAT_MS
#include <chrono>
#include <cstdio>
#include <string>
#include <thread>

#include "redis_client.h"
#include "redis_jobs.h"
#include "redis_queue.h"

int main(int argc, char** argv) {
  using namespace quadcloud::redis;
  if (argc != 6) {
    std::fprintf(stderr, "usage: %s URL STREAM GROUP CONSUMER HEARTBEAT_MS\n", argv[0]);
    return 2;
  }
  auto url = parse_redis_url(argv[1]);
  if (!url.is_ok()) {
    std::fprintf(stderr, "%s\n", url.status().to_string().c_str());
    return 2;
  }
  RedisClient client(*url);
  RedisJobQueue queue(client, QueueOptions{argv[2], argv[3], argv[4]});
  RedisJobRecords records(client);
  const auto heartbeat = std::chrono::milliseconds(std::stoi(argv[5]));
  auto taken = queue.take(1, std::chrono::milliseconds(10000));
  if (!taken.is_ok() || taken->empty()) {
    std::fprintf(stderr, "nothing taken: %s\n", taken.is_ok() ? "timeout" : taken.status().to_string().c_str());
    return 1;
  }
  const QueueEntry entry = taken->front();
  const auto now_ms = std::chrono::duration_cast<std::chrono::milliseconds>(
                          std::chrono::system_clock::now().time_since_epoch()).count();
  auto attempt = records.begin_attempt(entry.job_id, argv[4], entry.entry_id, now_ms);
  if (!attempt.is_ok()) {
    std::fprintf(stderr, "begin_attempt: %s\n", attempt.status().to_string().c_str());
    return 1;
  }
  std::printf("took %s %s %d\n", entry.entry_id.c_str(), entry.job_id.c_str(), attempt->attempt);
  std::fflush(stdout);
  for (;;) {
    std::this_thread::sleep_for(heartbeat);
    auto lost = queue.heartbeat({entry.entry_id});
    if (lost.is_ok() && !lost->empty()) {
      std::printf("lost %s\n", entry.entry_id.c_str());
      std::fflush(stdout);
      return 0;
    }
  }
}
