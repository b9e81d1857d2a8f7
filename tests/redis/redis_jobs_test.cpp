#include "redis_jobs.h"

#include <gtest/gtest.h>

#include <atomic>
#include <thread>

#include "redis_events.h"
#include "redis_fixture.h"

namespace quadcloud::redis {
namespace {

using redis_testing::eventually;
using redis_testing::new_record;
using redis_testing::now_ms;
using redis_testing::RedisTest;
using std::chrono::milliseconds;

TEST(RedisJobFields, RoundTripEveryField) {
  proto::JobRecord r = new_record("job-f");
  r.state = proto::JobState::kFailed;
  r.started_ms = 11;
  r.finished_ms = 12;
  r.expires_ms = 13;
  r.expired = true;
  r.progress = proto::JobProgress{"cross_field", 0.375, 9};
  r.error = proto::JobError{"degenerate_input", "normals", "flat"};
  r.options.alignment = 2.5;
  r.options.format = proto::MeshFormat::kDraco;
  r.attempts = 2;
  auto flat = job_record_fields(r);
  std::map<std::string, std::string> m;
  for (size_t i = 0; i + 1 < flat.size(); i += 2) m[flat[i]] = flat[i + 1];
  auto back = job_record_from_fields(m);
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_EQ(proto::to_json(*back, false), proto::to_json(r, false));
}

TEST_F(RedisTest, CreateStoresTheRecordAndItsQueueEntryTogether) {
  auto c = client();
  RedisJobRecords records(*c, records_options());
  RedisJobQueue q(*c, queue_options("api"));
  ASSERT_TRUE(q.ensure_group().is_ok());
  const proto::JobRecord in = new_record("job-c");
  auto created = records.create(in, &q);
  ASSERT_TRUE(created.is_ok()) << created.status().to_string();
  EXPECT_TRUE(created->created);
  EXPECT_FALSE(created->entry_id.empty());
  auto got = records.get("job-c");
  ASSERT_TRUE(got.is_ok()) << got.status().to_string();
  EXPECT_EQ(proto::to_json(*got, false), proto::to_json(in, false));
  EXPECT_EQ(q.counts()->length, 1);
  EXPECT_EQ(records.get("nope").status().code(), StatusCode::kNotFound);
  auto again = records.create(in, &q);  // same id twice is a bug of the caller: an error, no second entry
  EXPECT_FALSE(again.is_ok());
  EXPECT_EQ(q.counts()->length, 1);
  auto listed = records.list(10);
  ASSERT_TRUE(listed.is_ok());
  EXPECT_EQ(*listed, std::vector<std::string>{"job-c"});
}

TEST_F(RedisTest, IdempotencyKeyIsGlobalAcrossConnections) {
  // Two replicas (two connections) submit the same Idempotency-Key at the same time, each with a
  // fresh job id: exactly one job is made, and both learn its id.
  constexpr int kRounds = 20;
  for (int round = 0; round < kRounds; ++round) {
    auto ca = client();
    auto cb = client();
    RedisJobRecords ra(*ca, records_options()), rb(*cb, records_options());
    RedisJobQueue qa(*ca, queue_options("api-a")), qb(*cb, queue_options("api-b"));
    const std::string key = "key-" + std::to_string(round);
    StatusOr<CreateResult> res_a = CreateResult{}, res_b = CreateResult{};
    std::atomic<bool> go{false};
    std::thread ta([&] { while (!go) {} res_a = ra.create(new_record("a-" + std::to_string(round), key), &qa); });
    std::thread tb([&] { while (!go) {} res_b = rb.create(new_record("b-" + std::to_string(round), key), &qb); });
    go = true;
    ta.join();
    tb.join();
    ASSERT_TRUE(res_a.is_ok()) << res_a.status().to_string();
    ASSERT_TRUE(res_b.is_ok()) << res_b.status().to_string();
    EXPECT_NE(res_a->created, res_b->created) << "round " << round;
    EXPECT_EQ(res_a->job_id, res_b->job_id);
    EXPECT_EQ(*ra.find_idempotency_key(key), std::optional<std::string>(res_a->job_id));
    // The loser made no record.
    const std::string loser = res_a->created ? "b-" + std::to_string(round) : "a-" + std::to_string(round);
    EXPECT_EQ(ra.get(loser).status().code(), StatusCode::kNotFound);
  }
  auto c = client();
  RedisJobQueue q(*c, queue_options("x"));
  EXPECT_EQ(q.counts()->length, kRounds);  // one entry per key
}

TEST_F(RedisTest, CompareAndSetRefusesAStaleWriter) {
  auto c1 = client();
  auto c2 = client();
  JobRecordsOptions o = records_options();
  o.max_attempts = 3;
  RedisJobRecords w1(*c1, o), w2(*c2, o);
  ASSERT_TRUE(w1.create(new_record("job-cas"), nullptr).is_ok());

  auto a1 = w1.begin_attempt("job-cas", "w1", "1-0", now_ms());
  ASSERT_TRUE(a1.is_ok()) << a1.status().to_string();
  ASSERT_EQ(a1->outcome, AttemptOutcome::kStarted);
  EXPECT_EQ(a1->attempt, 1);
  EXPECT_TRUE(w1.progress("job-cas", 1, "normals", 0.5)->applied);
  // w2 took the job over (w1 looked dead): attempt 2.
  auto a2 = w2.begin_attempt("job-cas", "w2", "1-0", now_ms());
  ASSERT_EQ(a2->outcome, AttemptOutcome::kStarted);
  EXPECT_EQ(a2->attempt, 2);
  // w1 is back: its progress and its finish are refused, and say why.
  auto p = w1.progress("job-cas", 1, "cross_field", 0.9);
  ASSERT_TRUE(p.is_ok());
  EXPECT_FALSE(p->applied);
  EXPECT_EQ(p->current.attempts, 2);
  auto f1 = w1.finish("job-cas", 1, proto::JobState::kFailed, proto::JobError{"internal", "x", "stale"}, now_ms());
  ASSERT_TRUE(f1.is_ok());
  EXPECT_FALSE(f1->applied);
  EXPECT_EQ(f1->current.state, proto::JobState::kRunning);
  // Both race to finish attempt 2 (a duplicate of the same attempt): one wins.
  auto f2 = w2.finish("job-cas", 2, proto::JobState::kSucceeded, std::nullopt, now_ms());
  auto f3 = w1.finish("job-cas", 2, proto::JobState::kFailed, proto::JobError{"internal", "", "late"}, now_ms());
  ASSERT_TRUE(f2.is_ok() && f3.is_ok());
  EXPECT_TRUE(f2->applied);
  EXPECT_FALSE(f3->applied);
  EXPECT_EQ(f3->current.state, proto::JobState::kSucceeded);
  auto rec = w1.get("job-cas");
  EXPECT_EQ(rec->state, proto::JobState::kSucceeded);
  EXPECT_FALSE(rec->error.has_value());
  EXPECT_EQ(rec->progress.stage, "normals");
  EXPECT_GT(rec->expires_ms, rec->finished_ms);
  // A finished job is not started again (a duplicate delivery): terminal.
  EXPECT_EQ(w2.begin_attempt("job-cas", "w3", "1-0", now_ms())->outcome, AttemptOutcome::kTerminal);
}

TEST_F(RedisTest, ConcurrentFinishersOnlyOneWins) {
  auto c = client();
  RedisJobRecords r(*c, records_options());
  for (int round = 0; round < 20; ++round) {
    const std::string id = "race-" + std::to_string(round);
    ASSERT_TRUE(r.create(new_record(id), nullptr).is_ok());
    const int attempt = r.begin_attempt(id, "w", "1-0", now_ms())->attempt;
    std::atomic<int> wins{0};
    std::atomic<bool> go{false};
    std::vector<std::thread> ts;
    for (int t = 0; t < 4; ++t) {
      ts.emplace_back([&, t] {
        auto cc = client();
        RedisJobRecords rr(*cc, records_options());
        while (!go) {}
        auto f = rr.finish(id, attempt, t % 2 ? proto::JobState::kSucceeded : proto::JobState::kFailed,
                           t % 2 ? std::nullopt : std::optional(proto::JobError{"internal", "", "t"}), now_ms());
        if (f.is_ok() && f->applied) ++wins;
      });
    }
    go = true;
    for (auto& t : ts) t.join();
    EXPECT_EQ(wins.load(), 1) << id;
  }
}

TEST_F(RedisTest, AttemptsPastTheLimitFailAsInterrupted) {
  auto c = client();
  JobRecordsOptions o = records_options();
  o.max_attempts = 2;
  RedisJobRecords r(*c, o);
  ASSERT_TRUE(r.create(new_record("job-x"), nullptr).is_ok());
  EXPECT_EQ(r.begin_attempt("job-x", "w1", "1-0", now_ms())->attempt, 1);
  EXPECT_EQ(r.begin_attempt("job-x", "w2", "1-0", now_ms())->attempt, 2);
  auto third = r.begin_attempt("job-x", "w3", "1-0", now_ms());
  ASSERT_TRUE(third.is_ok());
  EXPECT_EQ(third->outcome, AttemptOutcome::kExhausted);
  auto rec = r.get("job-x");
  EXPECT_EQ(rec->state, proto::JobState::kFailed);
  ASSERT_TRUE(rec->error.has_value());
  EXPECT_EQ(rec->error->code, "interrupted");
  EXPECT_EQ(rec->attempts, 2);
}

TEST_F(RedisTest, CancelStopsARunningWorkerAndRequeueHandsBack) {
  auto c = client();
  RedisJobRecords r(*c, records_options());
  RedisJobQueue q(*c, queue_options("w1"));
  ASSERT_TRUE(q.ensure_group().is_ok());
  ASSERT_TRUE(r.create(new_record("job-k"), &q).is_ok());
  auto e = q.take(1, milliseconds(100));
  ASSERT_EQ(e->size(), 1u);
  const int attempt = r.begin_attempt("job-k", "w1", e->front().entry_id, now_ms())->attempt;
  // A draining worker hands the job back: queued, the attempt not counted, a fresh entry.
  auto back = r.requeue("job-k", attempt, q, e->front().entry_id);
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_TRUE(back->applied);
  EXPECT_EQ(r.get("job-k")->state, proto::JobState::kQueued);
  EXPECT_EQ(r.get("job-k")->attempts, 0);
  EXPECT_EQ(q.counts()->pending, 0);
  auto again = q.take(1, milliseconds(100));
  ASSERT_EQ(again->size(), 1u);
  EXPECT_NE(again->front().entry_id, e->front().entry_id);
  const int a2 = r.begin_attempt("job-k", "w1", again->front().entry_id, now_ms())->attempt;
  EXPECT_EQ(a2, 1);
  // The user cancels: the worker's next progress is refused (it stops the engine).
  auto cancelled = r.cancel("job-k", now_ms());
  ASSERT_TRUE(cancelled.is_ok());
  EXPECT_TRUE(cancelled->applied);
  auto p = r.progress("job-k", a2, "normals", 0.1);
  EXPECT_FALSE(p->applied);
  EXPECT_EQ(p->current.state, proto::JobState::kCancelled);
  EXPECT_FALSE(r.cancel("job-k", now_ms())->applied);  // already cancelled
  EXPECT_EQ(r.get("job-k")->error->code, "cancelled");
}

TEST_F(RedisTest, AWatcherOnAnotherConnectionSeesEventsLiveAndResumes) {
  auto worker_conn = client();
  auto watcher_conn = client();
  RedisJobRecords worker(*worker_conn, records_options());
  RedisJobQueue q(*worker_conn, queue_options("w1"));
  ASSERT_TRUE(q.ensure_group().is_ok());
  ASSERT_TRUE(worker.create(new_record("job-e"), &q).is_ok());
  RedisJobEvents events(*watcher_conn, records_options().keys);

  // The watcher follows from the start in its own thread, blocking on the stream, until the
  // terminal event.
  std::vector<JobEvent> seen;
  std::string last = "0-0";
  std::thread watcher([&] {
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
    while (std::chrono::steady_clock::now() < deadline) {
      auto got = events.read("job-e", last, 100, milliseconds(500));
      if (!got.is_ok()) return;
      for (auto& ev : *got) {
        last = ev.id;
        seen.push_back(ev);
        if (ev.type() == "state" && ev.field("state") == "succeeded") return;
      }
    }
  });
  auto e = q.take(1, milliseconds(100));
  ASSERT_EQ(e->size(), 1u);
  const int attempt = worker.begin_attempt("job-e", "w1", e->front().entry_id, now_ms())->attempt;
  for (int i = 1; i <= 5; ++i) ASSERT_TRUE(worker.progress("job-e", attempt, "stage" + std::to_string(i), i / 5.0)->applied);
  ASSERT_TRUE(worker.finish("job-e", attempt, proto::JobState::kSucceeded, std::nullopt, now_ms(), &q,
                            e->front().entry_id)->applied);
  watcher.join();
  ASSERT_EQ(seen.size(), 8u);  // queued, running, 5 progress, succeeded
  EXPECT_EQ(seen[0].field("state"), "queued");
  EXPECT_EQ(seen[1].field("state"), "running");
  EXPECT_EQ(seen[1].field("attempt"), "1");
  for (int i = 1; i <= 5; ++i) {
    EXPECT_EQ(seen[1 + i].type(), "progress");
    EXPECT_EQ(seen[1 + i].field("stage"), "stage" + std::to_string(i));
    EXPECT_EQ(seen[1 + i].field("seq"), std::to_string(i));
  }
  EXPECT_EQ(seen[7].field("state"), "succeeded");
  for (size_t i = 1; i < seen.size(); ++i) EXPECT_LT(seen[i - 1].id, seen[i].id);
  // The ack happened with the finish.
  EXPECT_EQ(q.counts()->pending, 0);

  // Resuming from a Last-Event-ID gives only what came after it.
  auto tail = events.read("job-e", seen[5].id, 100, milliseconds(0));
  ASSERT_TRUE(tail.is_ok());
  ASSERT_EQ(tail->size(), 2u);
  EXPECT_EQ((*tail)[0].id, seen[6].id);
  EXPECT_TRUE(events.read("job-e", seen[7].id, 100, milliseconds(0))->empty());
  EXPECT_EQ(events.read("job-e", "garbage", 1, milliseconds(0)).status().code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE(is_stream_id("1734420000000-12"));
  EXPECT_FALSE(is_stream_id("12"));
}

TEST_F(RedisTest, EventStreamIsTrimmed) {
  auto c = client();
  JobRecordsOptions o = records_options();
  o.events_maxlen = 50;
  RedisJobRecords r(*c, o);
  ASSERT_TRUE(r.create(new_record("job-t"), nullptr).is_ok());
  const int attempt = r.begin_attempt("job-t", "w", "1-0", now_ms())->attempt;
  for (int i = 0; i < 1000; ++i) ASSERT_TRUE(r.progress("job-t", attempt, "s", i / 1000.0)->applied);
  auto len = c->command({"XLEN", o.keys.events("job-t")});
  ASSERT_TRUE(len.is_ok());
  EXPECT_LE(len->integer, 50 + 100);  // MAXLEN ~ trims whole macro nodes (100 entries each by default)
  EXPECT_GE(len->integer, 50);
  EXPECT_EQ(r.get("job-t")->progress.seq, 1000u);
}

}  // namespace
}  // namespace quadcloud::redis
