// Redis stopped (SIGKILL, then SIGTERM) and restarted on the same AOF: calls fail with a clean
// "unavailable" Status while it is down (no hang, no crash), the same clients reconnect by
// themselves afterwards, and nothing that was accepted is lost.
#include <gtest/gtest.h>
#include <signal.h>

#include <set>
#include <thread>

#include "redis_events.h"
#include "redis_fixture.h"

namespace quadcloud::redis {
namespace {

using redis_testing::eventually;
using redis_testing::find_redis_server;
using redis_testing::new_record;
using redis_testing::now_ms;
using redis_testing::RedisServerProcess;
using std::chrono::milliseconds;

TEST(RedisOutage, DownIsACleanErrorAndNothingAcceptedIsLost) {
  const std::string bin = find_redis_server();
  if (bin.empty()) GTEST_SKIP() << "redis-server is not installed (Debian: redis-server)";
  RedisServerProcess server(bin);
  ASSERT_TRUE(server.start().is_ok());
  auto url = *parse_redis_url(server.url());
  RedisClientOptions o;
  o.backoff_min = milliseconds(20);
  o.backoff_max = milliseconds(200);
  RedisClient api_conn(url, o), worker_conn(url, o), watch_conn(url, o);
  RedisJobRecords api(api_conn);
  RedisJobQueue api_queue(api_conn, QueueOptions{"qc:queue", "workers", "api"});
  RedisJobRecords worker(worker_conn);
  RedisJobQueue worker_queue(worker_conn, QueueOptions{"qc:queue", "workers", "w1"});
  RedisJobEvents events(watch_conn);
  ASSERT_TRUE(api_queue.ensure_group().is_ok());

  std::set<std::string> accepted;
  int next = 0;
  auto submit = [&]() -> Status {
    const std::string id = "job-" + std::to_string(next);
    auto r = api.create(new_record(id, "idem-" + std::to_string(next)), &api_queue);
    if (!r.is_ok()) return r.status();
    ++next;
    accepted.insert(id);
    return Status::ok();
  };
  for (int i = 0; i < 20; ++i) ASSERT_TRUE(submit().is_ok());
  // One job is running on the worker when Redis dies.
  auto first = worker_queue.take(1, milliseconds(100));
  ASSERT_EQ(first->size(), 1u);
  const int attempt = worker.begin_attempt(first->front().job_id, "w1", first->front().entry_id, now_ms())->attempt;

  // A watcher blocked on an event stream when Redis is killed gets an error, not a hang.
  StatusOr<std::vector<JobEvent>> blocked = std::vector<JobEvent>{};
  std::thread watcher([&] { blocked = events.read("no-such-job", "0-0", 10, milliseconds(20000)); });
  std::this_thread::sleep_for(milliseconds(100));  // let it block (the test holds either way)

  for (int signal : {SIGKILL, SIGTERM}) {
    SCOPED_TRACE(signal == SIGKILL ? "SIGKILL" : "SIGTERM");
    server.stop(signal);
    if (watcher.joinable()) {
      watcher.join();
      ASSERT_FALSE(blocked.is_ok());
      EXPECT_TRUE(is_redis_unavailable(blocked.status())) << blocked.status().to_string();
    }
    // Down: every kind of call answers with an unavailable Status.
    Status s = submit();
    EXPECT_TRUE(is_redis_unavailable(s)) << s.to_string();
    auto t = worker_queue.take(1, milliseconds(100));
    ASSERT_FALSE(t.is_ok());
    EXPECT_TRUE(is_redis_unavailable(t.status())) << t.status().to_string();
    auto hb = worker_queue.heartbeat({first->front().entry_id});
    EXPECT_TRUE(!hb.is_ok() && is_redis_unavailable(hb.status())) << hb.status().to_string();
    auto p = worker.progress(first->front().job_id, attempt, "normals", 0.5);
    EXPECT_TRUE(!p.is_ok() && is_redis_unavailable(p.status()));
    auto c = api_queue.counts();
    EXPECT_TRUE(!c.is_ok() && is_redis_unavailable(c.status()));
    auto g = api.get("job-0");
    EXPECT_TRUE(!g.is_ok() && is_redis_unavailable(g.status()));

    ASSERT_TRUE(server.start().is_ok());
    // The same clients reconnect by themselves (after their backoff).
    ASSERT_TRUE(eventually([&] { return submit().is_ok(); })) << "the API client did not reconnect";
    ASSERT_TRUE(eventually([&] { return worker_queue.heartbeat({first->front().entry_id}).is_ok(); }));
    auto still = worker_queue.heartbeat({first->front().entry_id});
    EXPECT_TRUE(still->empty()) << "the running job's entry was lost from the pending list";
    EXPECT_TRUE(worker.progress(first->front().job_id, attempt, "normals", 0.6)->applied);
    for (int i = 0; i < 5; ++i) ASSERT_TRUE(submit().is_ok());
    // Every accepted job is there, with its queue entry.
    for (const auto& id : accepted) {
      auto rec = api.get(id);
      ASSERT_TRUE(rec.is_ok()) << id << ": " << rec.status().to_string();
    }
    auto counts = api_queue.counts();
    ASSERT_TRUE(counts.is_ok()) << counts.status().to_string();
    EXPECT_EQ(counts->length, static_cast<int64_t>(accepted.size()));
    EXPECT_EQ(counts->pending, 1);
  }
  // Idempotency keys survived too: a retry of job-0 makes no new job.
  auto retry = api.create(new_record("job-retry", "idem-0"), &api_queue);
  ASSERT_TRUE(retry.is_ok());
  EXPECT_FALSE(retry->created);
  EXPECT_EQ(retry->job_id, "job-0");

  // The running job finishes and reports now that Redis is back; every queued job gets taken.
  EXPECT_TRUE(worker.finish(first->front().job_id, attempt, proto::JobState::kSucceeded, std::nullopt, now_ms(),
                            &worker_queue, first->front().entry_id)->applied);
  std::set<std::string> taken{first->front().job_id};
  for (;;) {
    auto batch = worker_queue.take(10, milliseconds(50));
    ASSERT_TRUE(batch.is_ok()) << batch.status().to_string();
    if (batch->empty()) break;
    for (const auto& e : *batch) {
      EXPECT_TRUE(taken.insert(e.job_id).second) << e.job_id << " delivered twice";
      EXPECT_TRUE(*worker_queue.ack(e.entry_id));
    }
  }
  EXPECT_EQ(taken, accepted);
  EXPECT_GE(api_conn.stats().connects, 3u);
}

// After a restart, the first read on a connection that went stale while idle is retried once on
// a fresh connection (so it succeeds); the first write fails cleanly (it might have run) and the
// next one reconnects.
TEST(RedisOutage, AStaleConnectionRetriesReadsButNotWrites) {
  const std::string bin = find_redis_server();
  if (bin.empty()) GTEST_SKIP() << "redis-server is not installed (Debian: redis-server)";
  RedisServerProcess server(bin);
  ASSERT_TRUE(server.start().is_ok());
  RedisClient c(*parse_redis_url(server.url()));
  ASSERT_TRUE(c.command({"SET", "k", "v"}).is_ok());
  server.stop(SIGTERM);
  ASSERT_TRUE(server.start().is_ok());
  auto read = c.command({"GET", "k"});
  ASSERT_TRUE(read.is_ok()) << read.status().to_string();
  EXPECT_EQ(read->str, "v");
  EXPECT_EQ(c.stats().retries, 1u);
  EXPECT_EQ(c.stats().connects, 2u);
  server.stop(SIGKILL);
  ASSERT_TRUE(server.start().is_ok());
  auto write = c.command({"INCR", "n"});
  ASSERT_FALSE(write.is_ok());
  EXPECT_TRUE(is_redis_unavailable(write.status())) << write.status().to_string();
  EXPECT_EQ(c.stats().retries, 1u);
  auto again = c.command({"INCR", "n"});
  ASSERT_TRUE(again.is_ok()) << again.status().to_string();
  EXPECT_EQ(again->integer, 1);  // the failed INCR never reached the restarted Redis
}

// A Redis that hangs (SIGSTOP) makes calls time out after the command timeout instead of blocking
// the caller, and the client reconnects once it resumes.
TEST(RedisOutage, AHungRedisTimesOutAndRecovers) {
  const std::string bin = find_redis_server();
  if (bin.empty()) GTEST_SKIP() << "redis-server is not installed (Debian: redis-server)";
  RedisServerProcess server(bin);
  ASSERT_TRUE(server.start().is_ok());
  RedisClientOptions o;
  o.connect_timeout = milliseconds(300);
  o.command_timeout = milliseconds(300);
  o.backoff_min = milliseconds(20);
  o.backoff_max = milliseconds(100);
  RedisClient c(*parse_redis_url(server.url()), o);
  RedisJobQueue q(c, QueueOptions{"qc:queue", "workers", "w1"});
  ASSERT_TRUE(q.ensure_group().is_ok());
  ASSERT_TRUE(q.enqueue("job-0").is_ok());
  server.signal(SIGSTOP);
  const auto t0 = std::chrono::steady_clock::now();
  auto r = q.enqueue("job-1");
  const auto waited = std::chrono::duration_cast<milliseconds>(std::chrono::steady_clock::now() - t0);
  server.signal(SIGCONT);
  ASSERT_FALSE(r.is_ok());
  EXPECT_TRUE(is_redis_unavailable(r.status())) << r.status().to_string();
  EXPECT_LT(waited.count(), 10000) << "the call waited far past its 300 ms timeout";
  // job-1 may or may not have been added (the command was sent before the timeout): the reason
  // submits carry an idempotency key. job-0 is there, and the client works again.
  ASSERT_TRUE(eventually([&] { return q.enqueue("job-2").is_ok(); }));
  auto counts = q.counts();
  ASSERT_TRUE(counts.is_ok()) << counts.status().to_string();
  EXPECT_GE(counts->length, 2);
}

}  // namespace
}  // namespace quadcloud::redis
