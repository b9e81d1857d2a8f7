#include "redis_queue.h"

#include <gtest/gtest.h>
#include <signal.h>

#include <algorithm>
#include <mutex>
#include <set>
#include <sstream>
#include <thread>

#include "redis_fixture.h"

namespace quadcloud::redis {
namespace {

using redis_testing::ChildProcess;
using redis_testing::eventually;
using redis_testing::new_record;
using redis_testing::now_ms;
using redis_testing::RedisTest;
using std::chrono::milliseconds;

TEST_F(RedisTest, EnqueueTakeAck) {
  auto c = client();
  RedisJobQueue q(*c, queue_options("w1"));
  ASSERT_TRUE(q.ensure_group().is_ok());
  ASSERT_TRUE(q.ensure_group().is_ok());  // BUSYGROUP is fine
  auto e1 = q.enqueue("job-1");
  auto e2 = q.enqueue("job-2");
  ASSERT_TRUE(e1.is_ok() && e2.is_ok()) << e1.status().to_string();
  auto counts = q.counts();
  ASSERT_TRUE(counts.is_ok()) << counts.status().to_string();
  EXPECT_EQ(counts->length, 2);
  EXPECT_EQ(counts->pending, 0);

  auto taken = q.take(10, milliseconds(100));
  ASSERT_TRUE(taken.is_ok()) << taken.status().to_string();
  ASSERT_EQ(taken->size(), 2u);
  EXPECT_EQ((*taken)[0].job_id, "job-1");  // in order
  EXPECT_EQ((*taken)[0].entry_id, *e1);
  EXPECT_EQ((*taken)[0].deliveries, 1);
  EXPECT_EQ((*taken)[1].job_id, "job-2");
  EXPECT_EQ(q.counts()->pending, 2);

  auto acked = q.ack(*e1);
  ASSERT_TRUE(acked.is_ok()) << acked.status().to_string();
  EXPECT_TRUE(*acked);
  EXPECT_FALSE(*q.ack(*e1));  // not ours any more
  counts = q.counts();
  EXPECT_EQ(counts->length, 1);  // acked entries are deleted
  EXPECT_EQ(counts->pending, 1);

  // Nothing new: take() waits its block time and returns empty.
  auto none = q.take(1, milliseconds(50));
  ASSERT_TRUE(none.is_ok()) << none.status().to_string();
  EXPECT_TRUE(none->empty());
}

TEST_F(RedisTest, ABlockedTakeWakesOnEnqueueFromAnotherConnection) {
  auto reader = client();
  auto writer = client();
  RedisJobQueue qr(*reader, queue_options("w1"));
  RedisJobQueue qw(*writer, queue_options("api"));
  ASSERT_TRUE(qr.ensure_group().is_ok());
  StatusOr<std::vector<QueueEntry>> got = std::vector<QueueEntry>{};
  std::thread t([&] { got = qr.take(1, milliseconds(10000)); });
  std::this_thread::sleep_for(milliseconds(50));  // let it block (the test passes either way)
  ASSERT_TRUE(qw.enqueue("job-live").is_ok());
  t.join();
  ASSERT_TRUE(got.is_ok()) << got.status().to_string();
  ASSERT_EQ(got->size(), 1u);
  EXPECT_EQ(got->front().job_id, "job-live");
}

TEST_F(RedisTest, TwoConsumersNeverGetTheSameEntry) {
  constexpr int kJobs = 200;
  {
    auto c = client();
    RedisJobQueue q(*c, queue_options("api"));
    ASSERT_TRUE(q.ensure_group().is_ok());
    for (int i = 0; i < kJobs; ++i) ASSERT_TRUE(q.enqueue("job-" + std::to_string(i)).is_ok());
  }
  std::mutex mu;
  std::vector<std::string> seen[2];
  auto work = [&](int w) {
    auto c = client();
    RedisJobQueue q(*c, queue_options("w" + std::to_string(w)));
    for (;;) {
      auto taken = q.take(3, milliseconds(100));
      if (!taken.is_ok() || taken->empty()) return;
      for (const auto& e : *taken) {
        std::lock_guard lock(mu);
        seen[w].push_back(e.job_id);
      }
      for (const auto& e : *taken) ASSERT_TRUE(*q.ack(e.entry_id));
    }
  };
  std::thread a(work, 0), b(work, 1);
  a.join();
  b.join();
  std::set<std::string> s0(seen[0].begin(), seen[0].end()), s1(seen[1].begin(), seen[1].end());
  EXPECT_EQ(s0.size(), seen[0].size());
  EXPECT_EQ(s1.size(), seen[1].size());
  std::vector<std::string> both;
  std::set_intersection(s0.begin(), s0.end(), s1.begin(), s1.end(), std::back_inserter(both));
  EXPECT_TRUE(both.empty()) << both.size() << " entries went to both consumers, e.g. " << both.front();
  EXPECT_EQ(s0.size() + s1.size(), static_cast<size_t>(kJobs));
  auto c = client();
  RedisJobQueue q(*c, queue_options("api"));
  EXPECT_EQ(q.counts()->length, 0);
  EXPECT_EQ(q.counts()->pending, 0);
}

TEST_F(RedisTest, HeartbeatHoldsTheLeaseAndAStaleHeartbeatDoesNotStealItBack) {
  auto c1 = client();
  auto c2 = client();
  RedisJobQueue w1(*c1, queue_options("w1"));
  RedisJobQueue w2(*c2, queue_options("w2"));
  ASSERT_TRUE(w1.ensure_group().is_ok());
  auto entry = w1.enqueue("job-hb");
  ASSERT_TRUE(entry.is_ok());
  ASSERT_EQ(w1.take(1, milliseconds(100))->size(), 1u);
  const milliseconds lease(300);
  // While w1 heartbeats every 50 ms, w2 never takes it over (over 3 leases).
  const auto until = std::chrono::steady_clock::now() + 3 * lease;
  while (std::chrono::steady_clock::now() < until) {
    auto lost = w1.heartbeat({*entry});
    ASSERT_TRUE(lost.is_ok()) << lost.status().to_string();
    ASSERT_TRUE(lost->empty());
    auto stolen = w2.take_over(lease, 10);
    ASSERT_TRUE(stolen.is_ok()) << stolen.status().to_string();
    ASSERT_TRUE(stolen->empty()) << "taken over while its owner heartbeats";
    std::this_thread::sleep_for(milliseconds(50));
  }
  // w1 stops heartbeating: w2 takes it over after the lease.
  std::vector<QueueEntry> got;
  ASSERT_TRUE(eventually([&] {
    auto r = w2.take_over(lease, 10);
    if (r.is_ok() && !r->empty()) got = *r;
    return !got.empty();
  }));
  EXPECT_EQ(got.front().entry_id, *entry);
  EXPECT_EQ(got.front().deliveries, 2);
  // w1's heartbeat now reports the entry lost and does not take it back; its ack is refused.
  auto lost = w1.heartbeat({*entry});
  ASSERT_TRUE(lost.is_ok());
  ASSERT_EQ(lost->size(), 1u);
  EXPECT_FALSE(*w1.ack(*entry));
  EXPECT_TRUE(w2.heartbeat({*entry})->empty());
  EXPECT_TRUE(*w2.ack(*entry));
}

// A worker process SIGKILLed mid-job: after the lease another worker takes its entry over with
// XAUTOCLAIM, the delivery count and the record's attempt both say 2, and the dead worker's
// attempt can no longer finish the job.
TEST_F(RedisTest, AKilledWorkersJobIsTakenOverAfterTheLease) {
  // The helper uses the default key prefix for records: give this test a job id of its own.
  const std::string job = "takeover-" + prefix_;
  auto c = client();
  JobRecordsOptions ro;  // default prefix, as the helper
  RedisJobRecords records(*c, ro);
  RedisJobQueue q(*c, queue_options("w2"));
  ASSERT_TRUE(q.ensure_group().is_ok());
  auto created = records.create(new_record(job), &q);
  ASSERT_TRUE(created.is_ok()) << created.status().to_string();
  ASSERT_TRUE(created->created);

  ChildProcess worker;
  ASSERT_TRUE(worker.start({QUADCLOUD_REDIS_TEST_WORKER, server_->url(), stream_, "workers", "w1", "50"}).is_ok());
  auto line = worker.read_line(15000);
  ASSERT_TRUE(line.is_ok()) << line.status().to_string();
  std::istringstream in(*line);
  std::string word, entry, job_id;
  int attempt = 0;
  in >> word >> entry >> job_id >> attempt;
  ASSERT_EQ(word, "took") << *line;
  EXPECT_EQ(entry, created->entry_id);
  EXPECT_EQ(job_id, job);
  EXPECT_EQ(attempt, 1);

  const milliseconds lease(400);
  // Alive and heartbeating: not taken over during two leases.
  const auto until = std::chrono::steady_clock::now() + 2 * lease;
  while (std::chrono::steady_clock::now() < until) {
    auto r = q.take_over(lease, 10);
    ASSERT_TRUE(r.is_ok()) << r.status().to_string();
    ASSERT_TRUE(r->empty()) << "taken over from a live worker";
    std::this_thread::sleep_for(milliseconds(50));
  }
  const auto killed_at = std::chrono::steady_clock::now();
  worker.kill_and_wait(SIGKILL);
  std::vector<QueueEntry> got;
  ASSERT_TRUE(eventually([&] {
    auto r = q.take_over(lease, 10);
    if (r.is_ok() && !r->empty()) got = *r;
    return !got.empty();
  }));
  const auto takeover_ms = std::chrono::duration_cast<milliseconds>(std::chrono::steady_clock::now() - killed_at);
  // Idle time counts from the last heartbeat (at most one interval before the kill): no take-over
  // may come much sooner than a lease after the kill.
  EXPECT_GE(takeover_ms.count(), lease.count() / 2);
  std::printf("[ measure ] SIGKILL to take-over: %lld ms (lease %lld ms)\n", static_cast<long long>(takeover_ms.count()),
              static_cast<long long>(lease.count()));
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].entry_id, entry);
  EXPECT_EQ(got[0].job_id, job);
  EXPECT_EQ(got[0].deliveries, 2);

  auto second = records.begin_attempt(job, "w2", got[0].entry_id, now_ms());
  ASSERT_TRUE(second.is_ok()) << second.status().to_string();
  EXPECT_EQ(second->outcome, AttemptOutcome::kStarted);
  EXPECT_EQ(second->attempt, 2);
  // The dead worker's attempt 1 is fenced off.
  auto stale = records.finish(job, 1, proto::JobState::kSucceeded, std::nullopt, now_ms());
  ASSERT_TRUE(stale.is_ok()) << stale.status().to_string();
  EXPECT_FALSE(stale->applied);
  EXPECT_EQ(stale->current.attempts, 2);
  auto done = records.finish(job, 2, proto::JobState::kSucceeded, std::nullopt, now_ms(), &q, got[0].entry_id);
  ASSERT_TRUE(done.is_ok()) << done.status().to_string();
  EXPECT_TRUE(done->applied);
  EXPECT_EQ(records.get(job)->state, proto::JobState::kSucceeded);
  EXPECT_EQ(records.get(job)->attempts, 2);
  EXPECT_EQ(q.counts()->pending, 0);
  EXPECT_EQ(q.counts()->length, 0);
  EXPECT_TRUE(records.remove(job).is_ok());
}

}  // namespace
}  // namespace quadcloud::redis
