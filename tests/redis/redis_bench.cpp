// Latency of each Redis operation of a job's lifecycle on loopback, and the round trips a job
// costs, counted by RedisClient's instrumentation. Starts its own redis-server (appendonly yes,
// appendfsync everysec) in a temporary directory.
//   redis_bench [JOBS=500] [PROGRESS_REPORTS=10]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <vector>

#include "redis_events.h"
#include "redis_jobs.h"
#include "redis_queue.h"
#include "redis_server.h"

using namespace quadcloud;
using namespace quadcloud::redis;
using Clock = std::chrono::steady_clock;

namespace {

int64_t now_ms() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

struct Samples {
  std::vector<double> us;
  void add(Clock::time_point t0) { us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count()); }
  double pct(double p) {
    std::sort(us.begin(), us.end());
    return us.empty() ? 0 : us[std::min(us.size() - 1, static_cast<size_t>(p * static_cast<double>(us.size())))];
  }
};

bool check(const Status& s, const char* what) {
  if (s.is_ok()) return true;
  std::fprintf(stderr, "%s: %s\n", what, s.to_string().c_str());
  std::exit(1);
}

}  // namespace

int main(int argc, char** argv) {
  const int jobs = argc > 1 ? std::atoi(argv[1]) : 500;
  const int reports = argc > 2 ? std::atoi(argv[2]) : 10;
  const std::string bin = redis_testing::find_redis_server();
  if (bin.empty()) {
    std::fprintf(stderr, "redis-server is not installed\n");
    return 1;
  }
  redis_testing::RedisServerProcess server(bin);
  check(server.start(), "start redis-server");
  const RedisUrl url = *parse_redis_url(server.url());
  RedisClient api_conn(url), worker_conn(url), watch_conn(url);
  RedisJobRecords api(api_conn), worker(worker_conn), watcher(watch_conn);
  RedisJobQueue api_queue(api_conn, QueueOptions{"qc:queue", "workers", "api"});
  RedisJobQueue queue(worker_conn, QueueOptions{"qc:queue", "workers", "w1"});
  RedisJobEvents events(watch_conn);
  check(queue.ensure_group(), "ensure_group");

  // Warm up: load every script once on each connection, so the counts below are steady state.
  auto lifecycle = [&](const std::string& id, std::map<std::string, Samples>* lat) {
    proto::JobRecord r;
    r.id = id;
    r.created_ms = now_ms();
    r.idempotency_key = "k-" + id;
    r.input_format = "ply";
    auto t0 = Clock::now();
    auto created = api.create(r, &api_queue);
    if (lat) (*lat)["create (record + idempotency + XADD)"].add(t0);
    check(created.status(), "create");
    t0 = Clock::now();
    auto taken = queue.take(1, std::chrono::milliseconds(1000));
    if (lat) (*lat)["take (XREADGROUP)"].add(t0);
    check(taken.status(), "take");
    const QueueEntry e = taken->front();
    t0 = Clock::now();
    auto a = worker.begin_attempt(e.job_id, "w1", e.entry_id, now_ms());
    if (lat) (*lat)["begin_attempt"].add(t0);
    check(a.status(), "begin");
    for (int i = 0; i < reports; ++i) {
      t0 = Clock::now();
      auto p = worker.progress(e.job_id, a->attempt, "stage", i / static_cast<double>(reports));
      if (lat) (*lat)["progress (record + event)"].add(t0);
      check(p.status(), "progress");
    }
    t0 = Clock::now();
    auto hb = queue.heartbeat({e.entry_id});
    if (lat) (*lat)["heartbeat (XPENDING + XCLAIM JUSTID)"].add(t0);
    check(hb.status(), "heartbeat");
    t0 = Clock::now();
    auto f = worker.finish(e.job_id, a->attempt, proto::JobState::kSucceeded, std::nullopt, now_ms(), &queue, e.entry_id);
    if (lat) (*lat)["finish (CAS + event + XACK + XDEL)"].add(t0);
    check(f.status(), "finish");
    t0 = Clock::now();
    auto g = watcher.get(e.job_id);
    if (lat) (*lat)["get (HGETALL)"].add(t0);
    check(g.status(), "get");
    t0 = Clock::now();
    auto ev = events.read(e.job_id, "0-0", 100, std::chrono::milliseconds(0));
    if (lat) (*lat)["events read (XREAD, whole history)"].add(t0);
    check(ev.status(), "events");
    t0 = Clock::now();
    auto c = api_queue.counts();
    if (lat) (*lat)["counts (XLEN + XPENDING pipeline)"].add(t0);
    check(c.status(), "counts");
  };
  lifecycle("warmup", nullptr);

  const auto api0 = api_conn.stats(), worker0 = worker_conn.stats(), watch0 = watch_conn.stats();
  std::map<std::string, Samples> lat;
  const auto start = Clock::now();
  for (int i = 0; i < jobs; ++i) lifecycle("job-" + std::to_string(i), &lat);
  const double secs = std::chrono::duration<double>(Clock::now() - start).count();
  const auto api1 = api_conn.stats(), worker1 = worker_conn.stats(), watch1 = watch_conn.stats();

  std::printf("redis-server %s on loopback, appendonly yes (everysec); %d job lifecycles, %d progress reports each\n",
              server.url().c_str(), jobs, reports);
  std::printf("\n%-40s %10s %10s\n", "operation", "median us", "p95 us");
  for (auto& [name, s] : lat) std::printf("%-40s %10.1f %10.1f\n", name.c_str(), s.pct(0.5), s.pct(0.95));
  auto per = [&](uint64_t a, uint64_t b) { return static_cast<double>(b - a) / jobs; };
  std::printf("\nround trips per job (excluding the 1 metrics counts() per job the loop also makes):\n");
  std::printf("  api     %.2f (create)\n", per(api0.round_trips, api1.round_trips) - 1.0);
  std::printf("  worker  %.2f (take, begin_attempt, %d progress, 1 heartbeat, finish)\n",
              per(worker0.round_trips, worker1.round_trips), reports);
  std::printf("  watcher %.2f (get, one events read)\n", per(watch0.round_trips, watch1.round_trips));
  std::printf("  script loads during the measured loop: %llu\n",
              static_cast<unsigned long long>(api1.script_loads - api0.script_loads + worker1.script_loads -
                                              worker0.script_loads + watch1.script_loads - watch0.script_loads));
  std::printf("whole lifecycles: %.0f jobs/s sequential (%.2f ms each)\n", jobs / secs, secs * 1000 / jobs);
  return 0;
}
