#include "redis_service.h"

#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <random>
#include <sstream>

#include "digest.h"

namespace quadcloud::server {
namespace {

using proto::JobRecord;
using proto::JobState;
using Clock = std::chrono::steady_clock;
using std::chrono::milliseconds;

int64_t steady_ms() {
  return std::chrono::duration_cast<milliseconds>(Clock::now().time_since_epoch()).count();
}

Clock::duration secs(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

std::string default_consumer() {
  char host[256] = {0};
  if (::gethostname(host, sizeof host - 1) != 0) std::snprintf(host, sizeof host, "host");
  std::mt19937_64 rng{std::random_device{}()};
  char suffix[9];
  std::snprintf(suffix, sizeof suffix, "%08x", static_cast<unsigned>(rng()));
  return std::string(host) + "-" + std::to_string(::getpid()) + "-" + suffix;
}

// Mark a terminal job expired and give its keys a TTL of one more retention (then 404, as the
// embedded default prunes records one retention after their results). KEYS: job, events, [idem].
// ARGV: retention ms, id. Returns 1 when applied, 0 when the record is gone or not terminal.
redis::RedisScript expire_script(R"lua(
local st = redis.call('HMGET', KEYS[1], 'state', 'expires_ms')
if not st[1] then return 0 end
if st[1] ~= 'succeeded' and st[1] ~= 'failed' and st[1] ~= 'cancelled' then return 0 end
local at = (tonumber(st[2]) or 0) + tonumber(ARGV[1])
redis.call('HSET', KEYS[1], 'expired', '1')
redis.call('HINCRBY', KEYS[1], 'version', 1)
redis.call('PEXPIREAT', KEYS[1], at)
redis.call('PEXPIREAT', KEYS[2], at)
if KEYS[3] and redis.call('GET', KEYS[3]) == ARGV[2] then redis.call('PEXPIREAT', KEYS[3], at) end
return 1
)lua");

// Remove consumers idle longer than ARGV[2] ms with nothing pending (not ARGV[3], this process),
// atomically: a consumer cannot take an entry between the check and XGROUP DELCONSUMER (which
// would drop that entry from the group's pending list). KEYS: stream. ARGV: group, min idle, self.
redis::RedisScript prune_consumers_script(R"lua(
local removed = {}
local ok, consumers = pcall(redis.call, 'XINFO', 'CONSUMERS', KEYS[1], ARGV[1])
if not ok then return removed end
for _, c in ipairs(consumers) do
  local f = {}
  for i = 1, #c, 2 do f[c[i]] = c[i + 1] end
  if f['pending'] == 0 and f['idle'] > tonumber(ARGV[2]) and f['name'] ~= ARGV[3] then
    redis.call('XGROUP', 'DELCONSUMER', KEYS[1], ARGV[1], f['name'])
    removed[#removed + 1] = f['name']
  end
end
return removed
)lua");

// The embedded default answers a job past expires_ms as expired at once (410), sweep or not.
void mark_if_expired(JobRecord& r) {
  if (proto::is_terminal(r.state) && r.expires_ms > 0 && r.expires_ms <= now_unix_ms()) r.expired = true;
}

}  // namespace

RedisJobService::RedisJobService(redis::RedisUrl url, RedisServiceOptions options, JobStore& store, EngineFn engine,
                                 const Logger& logger, Metrics& metrics)
    : url_(std::move(url)),
      options_(std::move(options)),
      store_(store),
      engine_(std::move(engine)),
      logger_(logger),
      metrics_(metrics),
      consumer_(options_.consumer.empty() ? default_consumer() : options_.consumer) {
  redis::RedisClientOptions fast;  // HTTP answers: fail within ~1 s when Redis is gone
  fast.connect_timeout = milliseconds(500);
  fast.command_timeout = milliseconds(1000);
  api_client_ = std::make_unique<redis::RedisClient>(url_, fast);
  health_client_ = std::make_unique<redis::RedisClient>(url_, fast);
  watch_client_ = std::make_unique<redis::RedisClient>(url_, fast);
  run_client_ = std::make_unique<redis::RedisClient>(url_);
  sweep_client_ = std::make_unique<redis::RedisClient>(url_, fast);
  redis::JobRecordsOptions ro;
  ro.max_attempts = options_.jobs.max_attempts;
  ro.retention_ms = static_cast<int64_t>(options_.jobs.retention_s * 1000);
  redis::QueueOptions qo;
  qo.consumer = consumer_;
  api_records_ = std::make_unique<redis::RedisJobRecords>(*api_client_, ro);
  api_queue_ = std::make_unique<redis::RedisJobQueue>(*api_client_, qo);
  run_records_ = std::make_unique<redis::RedisJobRecords>(*run_client_, ro);
  run_queue_ = std::make_unique<redis::RedisJobQueue>(*run_client_, qo);
  if (has_workers()) {
    for (int i = 0; i < options_.jobs.workers; ++i) take_clients_.push_back(std::make_unique<redis::RedisClient>(url_));
  }
}

RedisJobService::~RedisJobService() { stop(); }

void RedisJobService::note_redis_error(const Status& s) const {
  if (!redis::is_redis_unavailable(s)) return;
  last_error_ms_ = steady_ms();
  auto* self = const_cast<RedisJobService*>(this);
  if (self->up_.exchange(false)) {
    std::lock_guard lock(health_mu_);
    self->down_reason_ = s.message();
    logger_.warn("redis unreachable", {{"error", s.message()}});
  }
}

Status RedisJobService::start() {
  // Redis may be down at start: the health loop retries; /readyz says 503 meanwhile.
  if (Status s = api_queue_->ensure_group(); s.is_ok()) {
    up_ = true;
  } else {
    note_redis_error(s);
    std::lock_guard lock(health_mu_);
    down_reason_ = s.message();
    logger_.warn("redis not reachable at start; retrying", {{"error", s.message()}, {"redis", url_.redacted()}});
  }
  logger_.info("redis backend", {{"role", options_.role}, {"redis", url_.redacted()}, {"consumer", consumer_},
                                 {"lease_s", options_.lease_s}, {"workers", has_workers() ? options_.jobs.workers : 0}});
  threads_.emplace_back([this] { health_loop(); });
  threads_.emplace_back([this] { watcher_loop(); });
  threads_.emplace_back([this] { sweeper_loop(); });
  if (has_workers()) {
    threads_.emplace_back([this] { reporter_loop(); });
    for (int i = 0; i < options_.jobs.workers; ++i) threads_.emplace_back([this, i] { worker_loop(i); });
  }
  return Status::ok();
}

bool RedisJobService::sleep_unless_stopping(milliseconds d) {
  std::unique_lock lock(mu_);
  cv_.wait_for(lock, d, [&] { return stopping_.load(); });
  return !stopping_;
}

void RedisJobService::health_loop() {
  redis::QueueOptions qo;
  qo.consumer = consumer_;
  redis::RedisJobQueue queue(*health_client_, qo);
  bool group_made = up_.load();
  while (!stopping_) {
    auto reply = health_client_->command({"PING"});
    Status pong = reply.is_ok() ? Status::ok() : reply.status();
    if (pong.is_ok() && !group_made) {
      pong = queue.ensure_group();
      group_made = pong.is_ok();
    }
    if (pong.is_ok()) {
      auto counts = queue.counts();
      if (counts.is_ok()) {
        stream_length_ = counts->length;
        pending_ = counts->pending;
        if (!up_.exchange(true)) logger_.info("redis reachable", {{"redis", url_.redacted()}});
      } else {
        note_redis_error(counts.status());
      }
    } else {
      note_redis_error(pong);
      std::lock_guard lock(health_mu_);
      down_reason_ = pong.message();
    }
    sleep_unless_stopping(milliseconds(250));
  }
}

std::string RedisJobService::unavailable_reason() const {
  if (up_) return "";
  std::lock_guard lock(health_mu_);
  return "redis: " + down_reason_;
}

// ---- watchers: one XREAD over the event streams of every job watched in this process ----

uint64_t RedisJobService::watch(const std::string& id, WatchFn fn) {
  const uint64_t token = watchers_.add(id, std::move(fn));
  {
    std::lock_guard lock(watch_mu_);
    watch_last_id_.emplace(id, "0-0");  // the first read returns the history: one spurious wake, none missed
  }
  watch_cv_.notify_all();
  return token;
}

void RedisJobService::unwatch(uint64_t token) {
  const std::optional<std::string> id = watchers_.remove(token);
  if (!id) return;
  // Checked under watch_mu_: a watch() of the same job adds its watcher before it takes the lock.
  std::lock_guard lock(watch_mu_);
  if (!watchers_.watched(*id)) watch_last_id_.erase(*id);
}

void RedisJobService::watcher_loop() {
  const redis::JobKeys keys;
  while (!stopping_) {
    std::vector<std::pair<std::string, std::string>> streams;
    {
      std::unique_lock lock(watch_mu_);
      watch_cv_.wait_for(lock, milliseconds(500), [&] { return stopping_ || !watch_last_id_.empty(); });
      if (stopping_) break;
      for (const auto& [id, last] : watch_last_id_) streams.emplace_back(id, last);
    }
    if (streams.empty()) continue;
    std::vector<std::string> cmd{"XREAD", "COUNT", "100", "BLOCK", "200", "STREAMS"};
    for (const auto& s : streams) cmd.push_back(keys.events(s.first));
    for (const auto& s : streams) cmd.push_back(s.second);
    auto r = watch_client_->command(cmd, milliseconds(200));
    if (!r.is_ok()) {
      note_redis_error(r.status());
      sleep_unless_stopping(milliseconds(200));
      continue;
    }
    if (r->is_nil() || !r->is_array()) continue;
    std::vector<std::string> changed;
    {
      std::lock_guard lock(watch_mu_);
      for (const redis::RedisReply& stream : r->elements) {
        if (stream.elements.size() != 2 || stream.elements[1].elements.empty()) continue;
        const std::string key = stream.elements[0].as_string();
        // "<prefix>job:<id>:events"
        const std::string id = key.substr(keys.prefix.size() + 4, key.size() - keys.prefix.size() - 4 - 7);
        auto it = watch_last_id_.find(id);
        if (it == watch_last_id_.end()) continue;
        it->second = stream.elements[1].elements.back().elements.empty()
                         ? it->second
                         : stream.elements[1].elements.back().elements[0].as_string();
        changed.push_back(id);
      }
    }
    for (const std::string& id : changed) watchers_.notify(id);
  }
}

// ---- the api side ----

JobService::SubmitResult RedisJobService::submit(Submission sub) {
  SubmitResult out;
  auto reject = [&](SubmitOutcome outcome, Status status) {
    std::error_code ec;
    const auto size = std::filesystem::file_size(sub.spool_path, ec);
    if (std::filesystem::remove(sub.spool_path, ec) && size > 0) store_.release(static_cast<int64_t>(size));
    out.outcome = outcome;
    out.status = std::move(status);
    return out;
  };
  if (draining()) return reject(SubmitOutcome::kDraining, Status::ok());
  StatusOr<std::string> format = check_upload(sub, options_.jobs.max_points);
  if (!format.is_ok()) return reject(SubmitOutcome::kRejected, format.status());
  if (!up_) return reject(SubmitOutcome::kUnavailable, Status(StatusCode::kIoError, "redis", unavailable_reason()));
  if (queue_full()) return reject(SubmitOutcome::kQueueFull, Status::ok());
  const std::string request_hash = sha256_hex(sub.sha256 + proto::to_json(sub.options).dump());

  auto existing = [&](const std::string& job_id) -> SubmitResult {
    auto record = api_records_->get(job_id);
    if (!record.is_ok()) {
      note_redis_error(record.status());
      return reject(SubmitOutcome::kUnavailable, record.status());
    }
    if (record->request_hash != request_hash) {
      return reject(SubmitOutcome::kKeyConflict,
                    Status(StatusCode::kInvalidArgument, "upload",
                           "Idempotency-Key '" + sub.idempotency_key + "' was used with another body or options (job " +
                               job_id + ")"));
    }
    out.record = *record;
    return reject(SubmitOutcome::kExisting, Status::ok());
  };
  if (!sub.idempotency_key.empty()) {
    auto found = api_records_->find_idempotency_key(sub.idempotency_key);
    if (!found.is_ok()) {
      note_redis_error(found.status());
      return reject(SubmitOutcome::kUnavailable, found.status());
    }
    if (found->has_value()) return existing(**found);
  }
  JobRecord r;
  r.id = new_random_job_id();
  r.state = JobState::kQueued;
  r.options = sub.options;
  r.created_ms = now_unix_ms();
  r.input_format = *format;
  r.input_bytes = sub.bytes;
  r.input_sha256 = sub.sha256;
  r.idempotency_key = sub.idempotency_key;
  r.request_hash = request_hash;
  // The input first (whole, by rename), then the record: a worker never sees a job without its input.
  if (Status s = store_.create(r, sub.spool_path); !s.is_ok()) return reject(SubmitOutcome::kRejected, s);
  auto created = api_records_->create(r, api_queue_.get());
  if (!created.is_ok()) {
    note_redis_error(created.status());
    // Not accepted. A create that timed out may still have run on Redis: then the input must stay
    // (the record names it); otherwise it is an unreferenced directory, deleted by the sweep after
    // --orphan-grace.
    if (!redis::is_redis_unavailable(created.status())) store_.remove(r.id);
    out.outcome = redis::is_redis_unavailable(created.status()) ? SubmitOutcome::kUnavailable : SubmitOutcome::kRejected;
    out.status = created.status();
    return out;
  }
  if (!created->created) {
    store_.remove(r.id);  // raced with the same key on another replica: that job stands
    return existing(created->job_id);
  }
  metrics_.count_job("queued");
  logger_.info("job accepted", {{"job_id", r.id}, {"request_id", sub.request_id}, {"input_format", r.input_format},
                                {"input_bytes", r.input_bytes}, {"entry", created->entry_id}});
  out.outcome = SubmitOutcome::kCreated;
  out.record = r;
  return out;
}

std::optional<JobRecord> RedisJobService::get(const std::string& id) const {
  auto r = api_records_->get(id);
  if (r.is_ok()) {
    mark_if_expired(*r);
    std::lock_guard lock(cache_mu_);
    if (last_seen_.size() > 10000) last_seen_.clear();
    last_seen_[id] = *r;
    return *r;
  }
  if (r.status().code() == StatusCode::kNotFound) {
    std::lock_guard lock(cache_mu_);
    last_seen_.erase(id);
    return std::nullopt;
  }
  note_redis_error(r.status());
  std::lock_guard lock(cache_mu_);
  auto it = last_seen_.find(id);
  if (it != last_seen_.end()) return it->second;
  return std::nullopt;
}

JobService::Page RedisJobService::list(std::optional<JobState> state, size_t limit, const std::string& after) const {
  Page page;
  auto ids = api_records_->list(5000);
  if (!ids.is_ok()) {
    note_redis_error(ids.status());
    return page;
  }
  size_t start = 0;
  if (!after.empty()) {
    while (start < ids->size() && (*ids)[start] != after) ++start;
    start = start < ids->size() ? start + 1 : ids->size();
  }
  const redis::JobKeys keys;
  size_t i = start;
  bool more = false;
  while (i < ids->size() && !more) {
    std::vector<std::vector<std::string>> cmds;
    const size_t batch_end = std::min(ids->size(), i + 100);
    for (size_t j = i; j < batch_end; ++j) cmds.push_back({"HGETALL", keys.job((*ids)[j])});
    auto replies = api_client_->pipeline(cmds);
    if (!replies.is_ok()) {
      note_redis_error(replies.status());
      break;
    }
    for (size_t j = 0; j < replies->size(); ++j, ++i) {
      const redis::RedisReply& reply = (*replies)[j];
      if (!reply.is_array() || reply.elements.empty()) continue;
      std::map<std::string, std::string> fields;
      for (size_t k = 0; k + 1 < reply.elements.size(); k += 2) fields[reply.elements[k].as_string()] = reply.elements[k + 1].as_string();
      auto record = redis::job_record_from_fields(fields);
      if (!record.is_ok() || (state && record->state != *state)) continue;
      mark_if_expired(*record);
      if (page.jobs.size() == limit) {
        more = true;
        break;
      }
      page.jobs.push_back(std::move(record).value());
    }
  }
  if (more && !page.jobs.empty()) page.next_cursor = page.jobs.back().id;
  return page;
}

JobService::CancelOutcome RedisJobService::cancel_or_delete(const std::string& id, JobRecord* record, Status* error) {
  auto current = api_records_->get(id);
  if (!current.is_ok()) {
    if (current.status().code() == StatusCode::kNotFound) return CancelOutcome::kNotFound;
    note_redis_error(current.status());
    if (error) *error = current.status();
    return CancelOutcome::kStoreError;
  }
  if (current->state == JobState::kQueued || current->state == JobState::kRunning) {
    auto t = api_records_->cancel(id, now_unix_ms());
    if (!t.is_ok()) {
      note_redis_error(t.status());
      if (error) *error = t.status();
      return CancelOutcome::kStoreError;
    }
    auto after = api_records_->get(id);
    *record = after.is_ok() ? *after : *current;
    if (!t->applied) return CancelOutcome::kCancelRequested;  // it ended meanwhile: the record says how
    metrics_.count_job("cancelled");
    if (current->state == JobState::kQueued) {
      store_.remove_input(id);  // its queue entry is dropped by the worker that takes it (terminal)
      logger_.info("job cancelled", {{"job_id", id}, {"while", "queued"}});
      return CancelOutcome::kCancelled;
    }
    logger_.info("job cancellation requested", {{"job_id", id}});
    return CancelOutcome::kCancelRequested;  // the worker sees it at its next report and stops
  }
  *record = *current;
  if (Status s = api_records_->remove(id); !s.is_ok()) {
    note_redis_error(s);
    if (error) *error = s;
    return CancelOutcome::kStoreError;
  }
  if (Status s = store_.remove(id); !s.is_ok()) logger_.error("job files not deleted", {{"job_id", id}, {"error", s.to_string()}});
  logger_.info("job deleted", {{"job_id", id}});
  return CancelOutcome::kDeleted;
}

StatusOr<std::string> RedisJobService::result_file(const std::string& id, std::string_view kind, proto::MeshFormat format) {
  return result_file_on_store(store_, id, kind, format);
}

int RedisJobService::queued_on_disk() const { return static_cast<int>(std::max<int64_t>(0, stream_length_ - pending_)); }
int RedisJobService::queue_depth() const { return queued_on_disk(); }
bool RedisJobService::queue_full() const { return queue_depth() >= options_.jobs.queue_length; }
int RedisJobService::running() const {
  if (!has_workers()) return static_cast<int>(pending_.load());
  std::lock_guard lock(mu_);
  return running_;
}

std::string RedisJobService::extra_metrics() const {
  uint64_t errors = 0, round_trips = 0, connects = 0;
  std::vector<const redis::RedisClient*> clients{api_client_.get(), health_client_.get(), watch_client_.get(), run_client_.get(),
                                                 sweep_client_.get()};
  for (const auto& c : take_clients_) clients.push_back(c.get());
  for (const redis::RedisClient* c : clients) {
    const redis::RedisClientStats s = c->stats();
    errors += s.errors;
    round_trips += s.round_trips;
    connects += s.connects;
  }
  std::ostringstream out;
  out << "# HELP server_role This process' role (--role) with the Redis backend.\n# TYPE server_role gauge\n"
      << "server_role{role=\"" << options_.role << "\"} 1\n"
      << "# HELP redis_up Redis reachable at the last health check (every 250 ms).\n# TYPE redis_up gauge\nredis_up "
      << (up_ ? 1 : 0) << "\n"
      << "# HELP queue_stream_length Entries in the job stream (queued + running), cluster-wide.\n"
         "# TYPE queue_stream_length gauge\nqueue_stream_length "
      << stream_length_.load() << "\n"
      << "# HELP queue_pending Entries delivered to a worker and not acknowledged (running), cluster-wide.\n"
         "# TYPE queue_pending gauge\nqueue_pending "
      << pending_.load() << "\n"
      << "# HELP takeovers_total Jobs this process took over from a worker whose lease ran out.\n"
         "# TYPE takeovers_total counter\ntakeovers_total "
      << takeovers_.load() << "\n"
      << "# HELP leases_lost_total Runs of this process stopped because another worker took their job over.\n"
         "# TYPE leases_lost_total counter\nleases_lost_total "
      << lost_leases_.load() << "\n"
      << "# HELP sweep_expired_total Ended jobs whose results this process expired (retention).\n"
         "# TYPE sweep_expired_total counter\nsweep_expired_total "
      << swept_expired_.load() << "\n"
      << "# HELP sweep_orphans_total Store directories and spools without a record this process deleted.\n"
         "# TYPE sweep_orphans_total counter\nsweep_orphans_total "
      << swept_orphans_.load() << "\n"
      << "# HELP consumers_pruned_total Dead worker consumer names this process removed from the group.\n"
         "# TYPE consumers_pruned_total counter\nconsumers_pruned_total "
      << pruned_consumers_.load() << "\n"
      << "# HELP redis_errors_total Redis calls of this process that failed (any kind).\n"
         "# TYPE redis_errors_total counter\nredis_errors_total "
      << errors << "\n"
      << "# HELP redis_round_trips_total Request/response exchanges with Redis of this process.\n"
         "# TYPE redis_round_trips_total counter\nredis_round_trips_total "
      << round_trips << "\n"
      << "# HELP redis_connects_total Successful Redis connections of this process.\n"
         "# TYPE redis_connects_total counter\nredis_connects_total "
      << connects << "\n";
  return out.str();
}

// ---- the worker side ----

void RedisJobService::worker_loop(int index) {
  redis::RedisClient& client = *take_clients_[static_cast<size_t>(index)];
  redis::QueueOptions qo;
  qo.consumer = consumer_;
  redis::RedisJobQueue queue(client, qo);
  redis::RedisJobRecords& records = *run_records_;
  const auto lease = milliseconds(static_cast<int64_t>(options_.lease_s * 1000));
  int64_t next_takeover_ms = steady_ms() + lease.count();  // after a start, owners renew first
  while (!stopping_ && !draining_) {
    std::vector<redis::QueueEntry> entries;
    const int64_t now = steady_ms();
    // Take-over only when Redis has been reachable for a lease: after an outage every entry looks
    // idle, and their owners renew within lease/3.
    if (now >= next_takeover_ms && now - last_error_ms_.load() >= lease.count()) {
      auto taken = queue.take_over(lease, 1);
      next_takeover_ms = now + std::max<int64_t>(lease.count() / 4, 100);
      if (taken.is_ok()) {
        entries = std::move(taken).value();
        for (const auto& e : entries) {
          ++takeovers_;
          logger_.warn("job taken over", {{"job_id", e.job_id}, {"entry", e.entry_id}, {"deliveries", e.deliveries},
                                          {"consumer", consumer_}});
        }
      } else {
        note_redis_error(taken.status());
      }
    }
    if (entries.empty()) {
      auto took = queue.take(1, milliseconds(500));
      if (!took.is_ok()) {
        note_redis_error(took.status());
        sleep_unless_stopping(milliseconds(250));
        continue;
      }
      entries = std::move(took).value();
    }
    for (const redis::QueueEntry& e : entries) {
      if (stopping_) break;
      run_entry(records, *run_queue_, e);
    }
  }
}

void RedisJobService::run_entry(redis::RedisJobRecords& records, redis::RedisJobQueue& queue,
                                const redis::QueueEntry& entry) {
  auto begun = records.begin_attempt(entry.job_id, consumer_, entry.entry_id, now_unix_ms());
  if (!begun.is_ok()) {
    // Not started: the entry stays pending for us without heartbeats; it is taken over after the lease.
    note_redis_error(begun.status());
    logger_.warn("job not started", {{"job_id", entry.job_id}, {"error", begun.status().message()}});
    return;
  }
  if (begun->outcome != redis::AttemptOutcome::kStarted) {
    if (begun->outcome == redis::AttemptOutcome::kExhausted) {
      metrics_.count_job("failed");
      store_.remove_input(entry.job_id);
      logger_.warn("job failed: interrupted too often", {{"job_id", entry.job_id}, {"attempts", begun->attempt}});
    }
    auto acked = queue.ack(entry.entry_id);
    if (!acked.is_ok()) note_redis_error(acked.status());
    return;
  }
  if (draining_ || stopping_) {
    // Taken just as the drain began: hand it back at once (not counted as an attempt).
    auto t = records.requeue(entry.job_id, begun->attempt, queue, entry.entry_id);
    if (!t.is_ok()) note_redis_error(t.status());  // else it is taken over after the lease
    logger_.info("job handed back", {{"job_id", entry.job_id}, {"applied", t.is_ok() && t->applied}, {"before_start", true}});
    return;
  }
  auto fetched = records.get(entry.job_id);
  if (!fetched.is_ok()) {
    note_redis_error(fetched.status());
    return;  // taken over after the lease
  }
  JobRecord record = std::move(fetched).value();
  const int attempt = begun->attempt;
  auto run = std::make_shared<Run>();
  run->job_id = entry.job_id;
  run->entry_id = entry.entry_id;
  run->attempt = attempt;
  run->progress = std::make_shared<RunProgress>(Clock::now() + secs(options_.jobs.job_deadline_s), record.progress.seq);
  run->sent_seq = record.progress.seq;
  int threads = 1;
  {
    std::lock_guard lock(mu_);
    runs_.push_back(run);
    ++running_;
    const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
    threads = options_.jobs.threads_per_job > 0 ? options_.jobs.threads_per_job : std::max(1, cores / running_);
  }
  logger_.info("job started", {{"job_id", entry.job_id}, {"attempt", attempt}, {"threads", threads},
                               {"deliveries", entry.deliveries}, {"consumer", consumer_}});
  const int64_t started_ms = now_unix_ms();
  JobRecord done = run_job_on_store(store_, options_.jobs, engine_, record, *run->progress, threads);
  {
    std::lock_guard lock(mu_);
    runs_.erase(std::remove(runs_.begin(), runs_.end(), run), runs_.end());
  }
  bool reported = false;
  if (run->lost) {
    logger_.warn("job result discarded: another worker runs it now", {{"job_id", entry.job_id}, {"attempt", attempt}});
  } else if (done.state == JobState::kQueued) {
    // Handed back (drain past --grace): queued again at once for another worker.
    for (int tries = 0; tries < 50; ++tries) {
      auto t = records.requeue(entry.job_id, attempt, queue, entry.entry_id);
      if (t.is_ok()) {
        logger_.info("job handed back", {{"job_id", entry.job_id}, {"applied", t->applied}});
        break;
      }
      note_redis_error(t.status());
      std::this_thread::sleep_for(milliseconds(200));
    }
  } else {
    // Report the end; while Redis is down, retry until it is back (the results are on the store).
    int backoff = 100;
    for (int tries = 0;; ++tries) {
      auto t = records.finish(entry.job_id, attempt, done.state, done.error, done.finished_ms, &queue, entry.entry_id);
      if (t.is_ok()) {
        const bool same = t->current.state == done.state && t->current.attempts == attempt;
        reported = t->applied || same;
        if (!reported) {
          // Cancelled meanwhile (the record says so already), or another attempt owns the job.
          auto acked = queue.ack(entry.entry_id);
          if (!acked.is_ok()) note_redis_error(acked.status());
          if (proto::is_terminal(t->current.state)) store_.remove_input(entry.job_id);
        }
        break;
      }
      note_redis_error(t.status());
      if (stopping_ && tries >= 10) {
        logger_.error("job end not reported: redis unreachable while stopping", {{"job_id", entry.job_id}});
        break;
      }
      std::this_thread::sleep_for(milliseconds(backoff));
      backoff = std::min(backoff * 2, 2000);
    }
  }
  if (reported) {
    metrics_.count_job(std::string(proto::job_state_name(done.state)));
    if (done.state != JobState::kCancelled) {
      metrics_.observe_job_duration(static_cast<double>(done.finished_ms - started_ms) / 1000.0);
    }
    store_.remove_input(entry.job_id);  // re-running is not a feature
  }
  logger_.info("job ended", {{"job_id", entry.job_id}, {"state", proto::job_state_name(done.state)},
                             {"attempt", attempt}, {"reported", reported}, {"lost", run->lost.load()},
                             {"seconds", static_cast<double>(now_unix_ms() - started_ms) / 1000.0},
                             {"error", done.error ? done.error->message : ""}});
  {
    std::lock_guard lock(mu_);
    --running_;
  }
  cv_.notify_all();
}

void RedisJobService::reporter_loop() {
  const auto interval = milliseconds(std::max<int64_t>(50, static_cast<int64_t>(options_.progress_interval_s * 1000)));
  const auto beat_every = milliseconds(std::max<int64_t>(100, static_cast<int64_t>(options_.lease_s * 1000 / 3)));
  auto next_beat = Clock::now();
  const redis::JobKeys keys;
  while (sleep_unless_stopping(interval)) {
    std::vector<std::shared_ptr<Run>> runs;
    {
      std::lock_guard lock(mu_);
      runs = runs_;
    }
    if (runs.empty()) continue;
    auto stop_run = [&](Run& run, const redis::JobVersion& current) {
      if (current.state == JobState::kCancelled) {
        run.progress->cancel_by_user();
      } else {
        run.lost = true;
        ++lost_leases_;
        run.progress->cancel_for_requeue();
      }
    };
    for (const auto& run : runs) {
      if (run->lost) continue;
      const proto::JobProgress p = run->progress->snapshot();
      if (p.seq > run->sent_seq) {
        auto t = run_records_->progress(run->job_id, run->attempt, p.stage, p.fraction);
        if (!t.is_ok()) {
          note_redis_error(t.status());
          continue;  // skipped; the next change is sent
        }
        run->sent_seq = p.seq;
        run->last_report = Clock::now();
        if (!t->applied) stop_run(*run, t->current);
      } else if (Clock::now() - run->last_report >= std::chrono::seconds(1)) {
        // Nothing to report: still ours? (a DELETE makes it cancelled; a take-over another attempt)
        auto st = run_client_->command({"HMGET", keys.job(run->job_id), "state", "attempts"});
        run->last_report = Clock::now();
        if (!st.is_ok()) {
          note_redis_error(st.status());
          continue;
        }
        if (st->elements.size() == 2) {
          const std::string state = st->elements[0].as_string();
          const int attempts = static_cast<int>(st->elements[1].as_integer(0));
          if (state != "running" || attempts != run->attempt) {
            redis::JobVersion v;
            v.state = proto::parse_job_state(state).value_or(JobState::kFailed);
            v.attempts = attempts;
            stop_run(*run, v);
          }
        }
      }
    }
    if (Clock::now() >= next_beat) {
      next_beat = Clock::now() + beat_every;
      std::vector<std::string> entries;
      for (const auto& run : runs) {
        if (!run->lost) entries.push_back(run->entry_id);
      }
      auto lost = run_queue_->heartbeat(entries);
      if (!lost.is_ok()) {
        note_redis_error(lost.status());
        continue;
      }
      for (const std::string& e : *lost) {
        for (const auto& run : runs) {
          if (run->entry_id == e && !run->lost) {
            logger_.warn("lease lost: the job was taken over", {{"job_id", run->job_id}, {"entry", e}});
            run->lost = true;
            ++lost_leases_;
            run->progress->cancel_for_requeue();
          }
        }
      }
    }
  }
}

// ---- retention, orphans, dead consumers: one process at a time ----

void RedisJobService::sweeper_loop() {
  const double period_s = std::clamp(options_.jobs.retention_s / 10, 0.05, 60.0);
  const auto period = milliseconds(static_cast<int64_t>(period_s * 1000));
  const redis::JobKeys keys;
  while (sleep_unless_stopping(period)) {
    if (!up_) continue;
    // The lock lives one period: whoever takes it sweeps, the others skip this round.
    auto got = sweep_client_->command({"SET", keys.prefix + "sweep", consumer_, "NX", "PX", std::to_string(period.count())});
    if (!got.is_ok()) {
      note_redis_error(got.status());
      continue;
    }
    if (got->is_nil()) continue;
    sweep();
  }
}

void RedisJobService::sweep() {
  const redis::JobKeys keys;
  redis::RedisClient& client = *sweep_client_;
  auto* shared = dynamic_cast<SharedJobStore*>(&store_);
  const int64_t now = now_unix_ms();
  const int64_t retention_ms = static_cast<int64_t>(options_.jobs.retention_s * 1000);

  // Every job Redis or the store knows of: the index (records, and ids whose record expired) and
  // the store's directories (a record's files, or an input whose create failed).
  std::map<std::string, double> dirs;  // id -> age s
  if (shared) {
    for (const auto& d : shared->job_dirs()) dirs.emplace(d.id, d.age_s);
  }
  auto indexed = client.command({"ZRANGE", keys.index(), "0", "-1"});
  if (!indexed.is_ok()) {
    note_redis_error(indexed.status());
    return;
  }
  std::map<std::string, bool> ids;  // id -> in the index
  for (const redis::RedisReply& e : indexed->elements) ids[e.as_string()] = true;
  for (const auto& [id, age] : dirs) ids.emplace(id, false);

  std::vector<std::string> order;
  for (const auto& [id, in_index] : ids) order.push_back(id);
  for (size_t i = 0; i < order.size(); i += 200) {
    const size_t end = std::min(order.size(), i + 200);
    std::vector<std::vector<std::string>> cmds;
    for (size_t j = i; j < end; ++j) {
      cmds.push_back({"HMGET", keys.job(order[j]), "state", "expires_ms", "expired", "idempotency_key"});
    }
    auto replies = client.pipeline(cmds);
    if (!replies.is_ok()) {
      note_redis_error(replies.status());
      return;
    }
    for (size_t j = i; j < end; ++j) {
      const std::string& id = order[j];
      const redis::RedisReply& f = (*replies)[j - i];
      if (!f.is_array() || f.elements.size() != 4) continue;
      const auto dir = dirs.find(id);
      if (f.elements[0].is_nil()) {
        // No record: expired (its TTL ran out) or deleted, or an input whose create never made one.
        if (ids[id]) {
          auto z = client.command({"ZREM", keys.index(), id});
          if (!z.is_ok()) note_redis_error(z.status());
        }
        if (dir != dirs.end() && dir->second > options_.orphan_grace_s) {
          if (store_.remove(id).is_ok()) {
            ++swept_orphans_;
            logger_.info("orphan store directory deleted", {{"job_id", id}, {"age_s", dir->second}});
          }
        }
        continue;
      }
      const auto state = proto::parse_job_state(f.elements[0].as_string());
      if (!state || !proto::is_terminal(*state)) continue;
      const int64_t expires_ms = f.elements[1].as_integer(0);
      const bool expired = f.elements[2].as_string() == "1";
      if (expires_ms <= 0 || (expires_ms > now && !expired)) continue;
      if (!expired) {
        std::vector<std::string> ks{keys.job(id), keys.events(id)};
        const std::string key = f.elements[3].is_nil() ? "" : f.elements[3].as_string();
        if (!key.empty()) ks.push_back(keys.idempotency(key));
        auto t = client.eval(expire_script, ks, {std::to_string(retention_ms), id});
        if (!t.is_ok()) {
          note_redis_error(t.status());
          return;
        }
        if (t->as_integer(0) != 1) continue;
        ++swept_expired_;
        logger_.info("job results expired", {{"job_id", id}});
      }
      // Marked expired first (the API answers 410 and serves no file), then the files go; a sweep
      // interrupted here finds the directory again next time.
      if (dir != dirs.end()) {
        Status s = shared ? store_.remove(id) : store_.remove_results(id);
        if (!s.is_ok()) logger_.error("expired job files not deleted", {{"job_id", id}, {"error", s.to_string()}});
      }
    }
  }
  if (shared) {
    if (int n = shared->remove_stale(options_.orphan_grace_s); n > 0) {
      swept_orphans_ += static_cast<uint64_t>(n);
      logger_.info("stale spools deleted", {{"count", n}});
    }
  }
  // Consumers of processes that are gone: idle for 3 leases with nothing pending. An idle live
  // worker can match too (a blocked XREADGROUP on an empty stream does not refresh its idle time):
  // it holds nothing, and Redis makes it again on its next delivery.
  redis::QueueOptions qo;
  const int64_t min_idle_ms = std::max<int64_t>(2000, static_cast<int64_t>(options_.lease_s * 3000));
  auto pruned = client.eval(prune_consumers_script, {qo.stream}, {qo.group, std::to_string(min_idle_ms), consumer_});
  if (!pruned.is_ok()) {
    note_redis_error(pruned.status());
    return;
  }
  for (const redis::RedisReply& name : pruned->elements) {
    ++pruned_consumers_;
    logger_.info("dead consumer removed from the group", {{"consumer", name.as_string()}});
  }
}

void RedisJobService::begin_drain() {
  draining_ = true;
  cv_.notify_all();
}

bool RedisJobService::drain(double grace_s, double requeue_wait_s) {
  begin_drain();
  std::unique_lock lock(mu_);
  const bool clean = wait_out_runs(lock, cv_, running_, grace_s, requeue_wait_s, [&] {
    logger_.warn("grace period over: handing running jobs back", {{"running", running_}});
    for (const auto& run : runs_) run->progress->cancel_for_requeue();
  });
  lock.unlock();
  if (clean) stop();
  closing_ = true;
  watchers_.notify_all();
  return clean;
}

void RedisJobService::stop() {
  {
    std::lock_guard lock(mu_);
    stopping_ = true;
    for (const auto& run : runs_) run->progress->cancel_for_requeue();
  }
  cv_.notify_all();
  watch_cv_.notify_all();
  for (std::thread& t : threads_) {
    if (t.joinable()) t.join();
  }
  threads_.clear();
}

}  // namespace quadcloud::server
