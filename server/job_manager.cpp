#include "job_manager.h"

#include <algorithm>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <random>

#include "digest.h"
#include "static_files.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/stream.h"

namespace quadcloud::server {
namespace {

using proto::JobRecord;
using proto::JobState;
using Clock = std::chrono::steady_clock;

FileFormat to_file_format(proto::MeshFormat f) {
  switch (f) {
    case proto::MeshFormat::kPly: return FileFormat::kPly;
    case proto::MeshFormat::kObj: return FileFormat::kObj;
    case proto::MeshFormat::kDraco: return FileFormat::kDraco;
  }
  return FileFormat::kPly;
}

// The vertex count a PLY header declares ("element vertex N" before "end_header"); -1 if the
// header is not complete within `head` or declares none.
int64_t ply_declared_vertices(std::string_view head) {
  const size_t end = head.find("end_header");
  if (end == std::string_view::npos) return -1;
  head = head.substr(0, end);
  size_t at = 0;
  while ((at = head.find("element", at)) != std::string_view::npos) {
    const bool line_start = at == 0 || head[at - 1] == '\n' || head[at - 1] == '\r';
    size_t p = at + 7;
    at = p;
    if (!line_start) continue;
    while (p < head.size() && (head[p] == ' ' || head[p] == '\t')) ++p;
    if (head.substr(p, 6) != "vertex") continue;
    p += 6;
    if (p >= head.size() || (head[p] != ' ' && head[p] != '\t')) continue;
    while (p < head.size() && (head[p] == ' ' || head[p] == '\t')) ++p;
    int64_t n = 0;
    bool any = false;
    while (p < head.size() && head[p] >= '0' && head[p] <= '9') {
      n = n > (int64_t{1} << 58) ? n : n * 10 + (head[p] - '0');
      ++p;
      any = true;
    }
    return any ? n : -1;
  }
  return -1;
}

Clock::duration secs(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

}  // namespace

void RunProgress::report(std::string_view stage, double fraction) {
  {
    std::lock_guard lock(mu_);
    if (stage == stage_ && std::abs(fraction - fraction_) < 1e-3) return;
    stage_.assign(stage);
    fraction_ = std::clamp(fraction, 0.0, 1.0);
    ++seq_;
  }
  if (on_change_) on_change_();
}

bool RunProgress::cancelled() const { return user_cancel_ || requeue_ || deadline_passed(); }

proto::JobProgress RunProgress::snapshot() const {
  std::lock_guard lock(mu_);
  return proto::JobProgress{stage_, fraction_, seq_};
}

JobManager::JobManager(JobStore& store, JobManagerOptions options, EngineFn engine, const Logger& logger,
                       Metrics& metrics)
    : store_(store), options_(options), engine_(std::move(engine)), logger_(logger), metrics_(metrics) {}

JobManager::~JobManager() { stop(); }

std::string JobManager::new_job_id() { return new_random_job_id(); }

std::string new_random_job_id() {
  static thread_local std::mt19937_64 rng{std::random_device{}()};
  static constexpr char kHex[] = "0123456789abcdef";
  std::string id = "j";
  for (int i = 0; i < 24; ++i) id += kHex[rng() & 0xf];
  return id;
}

Status JobManager::save_logged(const JobRecord& record) {
  Status s = store_.save(record);
  if (!s.is_ok()) {
    metrics_.count_event(is_no_space(s) ? "store_full" : "store_error");
    logger_.error("job record not saved", {{"job_id", record.id}, {"error", s.to_string()}});
  }
  return s;
}

bool JobManager::save_until_durable(const JobRecord& record) {
  for (int attempt = 0;; ++attempt) {
    if (save_logged(record).is_ok()) return true;
    std::unique_lock lock(mu_);
    if (stopping_) return false;
    cv_.wait_for(lock, std::chrono::milliseconds(std::min(2000, 100 << std::min(attempt, 4))), [&] { return stopping_; });
    if (stopping_) return false;
  }
}

uint64_t JobManager::watch(const std::string& id, WatchFn fn) { return watchers_.add(id, std::move(fn)); }

void JobManager::unwatch(uint64_t token) { watchers_.remove(token); }

Status JobManager::start() {
  std::vector<UnreadableJob> unreadable;
  std::vector<JobRecord> records = store_.load_all(&unreadable);
  std::sort(records.begin(), records.end(),
            [](const JobRecord& a, const JobRecord& b) { return a.created_ms < b.created_ms; });
  int requeued = 0, failed = 0;
  {
    std::lock_guard lock(mu_);
    for (JobRecord& r : records) {
      if (r.state == JobState::kRunning) {
        if (r.attempts >= options_.max_attempts) {
          finish(r, JobState::kFailed,
                 proto::JobError{"interrupted", r.progress.stage,
                                 "the server stopped during the job " + std::to_string(r.attempts) +
                                     " times; not retried again"});
          ++failed;
        } else {
          r.state = JobState::kQueued;
          ++requeued;
        }
        save_logged(r);
        logger_.warn("job interrupted by a restart", {{"job_id", r.id}, {"state", proto::job_state_name(r.state)},
                                                      {"attempts", r.attempts}});
      }
      if (r.state == JobState::kQueued) queue_.push_back(r.id);
      if (!r.idempotency_key.empty()) idempotency_[r.idempotency_key] = r.id;
      jobs_[r.id] = Entry{r, nullptr};
    }
    // Unreadable records stay visible as failed jobs (reason store_corrupt); their files are freed
    // after retention. The record on disk is left as it is (evidence), never rewritten.
    for (const UnreadableJob& u : unreadable) {
      logger_.error("unreadable job record quarantined", {{"job_id", u.id}, {"reason", u.reason}});
      if (u.id.size() != 25 || u.id[0] != 'j') continue;
      JobRecord r;
      r.id = u.id;
      r.created_ms = u.modified_ms;
      r.state = JobState::kFailed;
      r.error = proto::JobError{"store_corrupt", "store", u.reason};
      r.finished_ms = u.modified_ms ? u.modified_ms : now_unix_ms();
      r.expires_ms = r.finished_ms + static_cast<int64_t>(options_.retention_s * 1000);
      jobs_[r.id] = Entry{r, nullptr, true};
    }
  }
  logger_.info("job store recovered", {{"jobs", records.size()}, {"queued", queue_.size()},
                                       {"requeued_after_restart", requeued}, {"failed_after_restart", failed},
                                       {"unreadable", unreadable.size()}, {"store_bytes", store_.bytes_used()}});
  sweep_expired();
  for (int i = 0; i < options_.workers; ++i) workers_.emplace_back([this] { worker_loop(); });
  sweeper_ = std::thread([this] { sweeper_loop(); });
  return Status::ok();
}

JobManager::SubmitResult JobManager::submit(Submission sub) {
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
  StatusOr<std::string> checked = check_upload(sub, options_.max_points);
  if (!checked.is_ok()) return reject(SubmitOutcome::kRejected, checked.status());
  const std::string request_hash = sha256_hex(sub.sha256 + proto::to_json(sub.options).dump());

  std::lock_guard admission(submit_mu_);
  {
    std::lock_guard lock(mu_);
    if (!sub.idempotency_key.empty()) {
      auto it = idempotency_.find(sub.idempotency_key);
      if (it != idempotency_.end()) {
        auto job = jobs_.find(it->second);
        if (job != jobs_.end()) {
          if (job->second.record.request_hash != request_hash) {
            return reject(SubmitOutcome::kKeyConflict,
                          Status(StatusCode::kInvalidArgument, "upload",
                                 "Idempotency-Key '" + sub.idempotency_key + "' was used with another body or options (job " +
                                     it->second + ")"));
          }
          out.record = job->second.record;
          if (job->second.progress) out.record.progress = job->second.progress->snapshot();
          return reject(SubmitOutcome::kExisting, Status::ok());
        }
      }
    }
    if (static_cast<int>(queue_.size()) >= options_.queue_length) return reject(SubmitOutcome::kQueueFull, Status::ok());
  }
  JobRecord r;
  r.id = new_job_id();
  r.state = JobState::kQueued;
  r.options = sub.options;
  r.created_ms = now_unix_ms();
  r.input_format = *checked;
  r.input_bytes = sub.bytes;
  r.input_sha256 = sub.sha256;
  r.idempotency_key = sub.idempotency_key;
  r.request_hash = request_hash;
  Status s = store_.create(r, sub.spool_path);
  if (!s.is_ok()) return reject(SubmitOutcome::kRejected, s);
  {
    std::lock_guard lock(mu_);
    jobs_[r.id] = Entry{r, nullptr};
    queue_.push_back(r.id);
    if (!r.idempotency_key.empty()) idempotency_[r.idempotency_key] = r.id;
  }
  cv_.notify_all();
  metrics_.count_job("queued");
  logger_.info("job accepted", {{"job_id", r.id}, {"request_id", sub.request_id}, {"input_format", r.input_format},
                                {"input_bytes", r.input_bytes}});
  out.outcome = SubmitOutcome::kCreated;
  out.record = r;
  return out;
}

std::optional<JobRecord> JobManager::get(const std::string& id) const {
  std::lock_guard lock(mu_);
  auto it = jobs_.find(id);
  if (it == jobs_.end()) return std::nullopt;
  JobRecord r = it->second.record;
  if (it->second.progress && r.state == JobState::kRunning) r.progress = it->second.progress->snapshot();
  return r;
}

JobManager::Page JobManager::list(std::optional<JobState> state, size_t limit, const std::string& after) const {
  std::lock_guard lock(mu_);
  std::vector<const Entry*> all;
  for (const auto& [id, e] : jobs_) {
    if (!state || e.record.state == *state) all.push_back(&e);
  }
  // Newest first; ties by id so the cursor order is total.
  std::sort(all.begin(), all.end(), [](const Entry* a, const Entry* b) {
    if (a->record.created_ms != b->record.created_ms) return a->record.created_ms > b->record.created_ms;
    return a->record.id > b->record.id;
  });
  size_t start = 0;
  if (!after.empty()) {
    while (start < all.size() && all[start]->record.id != after) ++start;
    start = start < all.size() ? start + 1 : all.size();
  }
  Page page;
  for (size_t i = start; i < all.size() && page.jobs.size() < limit; ++i) {
    JobRecord r = all[i]->record;
    if (all[i]->progress && r.state == JobState::kRunning) r.progress = all[i]->progress->snapshot();
    page.jobs.push_back(std::move(r));
  }
  if (start + page.jobs.size() < all.size() && !page.jobs.empty()) page.next_cursor = page.jobs.back().id;
  return page;
}

JobManager::CancelOutcome JobManager::cancel_or_delete(const std::string& id, JobRecord* record, Status* error) {
  std::unique_lock lock(mu_);
  auto it = jobs_.find(id);
  if (it == jobs_.end()) return CancelOutcome::kNotFound;
  Entry& e = it->second;
  // A job a worker has claimed (progress set) is as good as running: the engine stops at its first check.
  if (e.record.state == JobState::kRunning || (e.record.state == JobState::kQueued && e.progress)) {
    if (e.progress) e.progress->cancel_by_user();
    *record = e.record;
    if (e.progress && e.record.state == JobState::kRunning) record->progress = e.progress->snapshot();
    logger_.info("job cancellation requested", {{"job_id", id}});
    return CancelOutcome::kCancelRequested;
  }
  if (e.record.state == JobState::kQueued) {
    queue_.erase(std::remove(queue_.begin(), queue_.end(), id), queue_.end());
    JobRecord cancelled = e.record;
    finish(cancelled, JobState::kCancelled, proto::JobError{"cancelled", "", "cancelled by DELETE while queued"});
    lock.unlock();
    // Durable first, then visible: a cancellation that is not on disk is not reported.
    Status s = save_logged(cancelled);
    // The input goes before the record says cancelled, so whoever sees the end sees it gone.
    if (s.is_ok()) store_.remove_input(id);
    lock.lock();
    auto again = jobs_.find(id);
    if (!s.is_ok()) {
      if (again != jobs_.end() && again->second.record.state == JobState::kQueued) queue_.push_front(id);
      lock.unlock();
      cv_.notify_all();
      if (error) *error = s;
      return CancelOutcome::kStoreError;
    }
    metrics_.count_job("cancelled");
    if (again != jobs_.end()) again->second.record = cancelled;
    *record = cancelled;
    lock.unlock();
    watchers_.notify(id);
    logger_.info("job cancelled", {{"job_id", id}, {"while", "queued"}});
    return CancelOutcome::kCancelled;
  }
  *record = e.record;
  if (!e.record.idempotency_key.empty()) idempotency_.erase(e.record.idempotency_key);
  jobs_.erase(it);
  lock.unlock();
  Status s = store_.remove(id);
  if (!s.is_ok()) logger_.error("job files not deleted", {{"job_id", id}, {"error", s.to_string()}});
  watchers_.notify(id);
  logger_.info("job deleted", {{"job_id", id}});
  return CancelOutcome::kDeleted;
}

StatusOr<std::string> JobManager::result_file(const std::string& id, std::string_view kind, proto::MeshFormat format) {
  return result_file_on_store(store_, id, kind, format);
}

bool JobManager::draining() const {
  std::lock_guard lock(mu_);
  return draining_;
}

bool JobManager::queue_full() const {
  std::lock_guard lock(mu_);
  return static_cast<int>(queue_.size()) >= options_.queue_length;
}

int JobManager::queue_depth() const {
  std::lock_guard lock(mu_);
  return static_cast<int>(queue_.size());
}

int JobManager::queued_on_disk() const {
  std::lock_guard lock(mu_);
  int n = 0;
  for (const auto& [id, e] : jobs_) n += e.record.state == JobState::kQueued ? 1 : 0;
  return n;
}

int JobManager::running() const {
  std::lock_guard lock(mu_);
  return running_;
}

void JobManager::begin_drain() {
  {
    std::lock_guard lock(mu_);
    draining_ = true;
  }
  cv_.notify_all();
}

bool JobManager::drain(double grace_s, double requeue_wait_s) {
  begin_drain();
  std::unique_lock lock(mu_);
  const bool clean = wait_out_runs(lock, cv_, running_, grace_s, requeue_wait_s, [&] {
    logger_.warn("grace period over: requeueing running jobs", {{"running", running_}});
    for (auto& [id, e] : jobs_) {
      if (e.progress) e.progress->cancel_for_requeue();
    }
  });
  lock.unlock();
  if (clean) stop();
  closing_ = true;
  watchers_.notify_all();
  return clean;
}

void JobManager::stop() {
  {
    std::lock_guard lock(mu_);
    if (stopping_ && workers_.empty() && !sweeper_.joinable()) return;
    stopping_ = true;
    for (auto& [id, e] : jobs_) {
      if (e.progress) e.progress->cancel_for_requeue();
    }
  }
  cv_.notify_all();
  for (std::thread& t : workers_) {
    if (t.joinable()) t.join();
  }
  workers_.clear();
  if (sweeper_.joinable()) sweeper_.join();
}

void JobManager::sweep_expired() {
  const int64_t now = now_unix_ms();
  const int64_t retention_ms = static_cast<int64_t>(options_.retention_s * 1000);
  std::vector<JobRecord> expired;
  std::vector<std::string> pruned;
  {
    std::lock_guard lock(mu_);
    for (auto it = jobs_.begin(); it != jobs_.end();) {
      JobRecord& r = it->second.record;
      const bool ended = proto::is_terminal(r.state) && r.expires_ms != 0;
      // Records go one retention period after their results (410 meanwhile); unreadable jobs at once.
      if (ended && (it->second.corrupt ? r.expires_ms <= now : r.expired && r.expires_ms + retention_ms <= now)) {
        if (!r.idempotency_key.empty()) idempotency_.erase(r.idempotency_key);
        pruned.push_back(r.id);
        it = jobs_.erase(it);
        continue;
      }
      if (ended && !r.expired && !it->second.corrupt && r.expires_ms <= now) expired.push_back(r);
      ++it;
    }
  }
  for (JobRecord r : expired) {
    r.expired = true;
    store_.remove_results(r.id);
    if (!save_logged(r).is_ok()) continue;  // stays unexpired in memory; the next sweep retries
    {
      std::lock_guard lock(mu_);
      auto it = jobs_.find(r.id);
      if (it != jobs_.end()) it->second.record.expired = true;
    }
    watchers_.notify(r.id);
    logger_.info("job results expired", {{"job_id", r.id}});
  }
  for (const std::string& id : pruned) {
    Status s = store_.remove(id);
    if (!s.is_ok()) logger_.error("expired job not removed", {{"job_id", id}, {"error", s.to_string()}});
    watchers_.notify(id);
    logger_.info("expired job record pruned", {{"job_id", id}});
  }
}

void JobManager::sweeper_loop() {
  const auto period = std::chrono::duration<double>(std::clamp(options_.retention_s / 10, 0.05, 60.0));
  std::unique_lock lock(mu_);
  int rounds = 0;
  while (!stopping_) {
    cv_.wait_for(lock, period, [&] { return stopping_; });
    if (stopping_) break;
    lock.unlock();
    sweep_expired();
    if (++rounds % 20 == 0) store_.recount();
    lock.lock();
  }
}

void JobManager::finish(JobRecord& r, JobState state, std::optional<proto::JobError> error) {
  finish_record(r, options_.retention_s, state, std::move(error));
}

void finish_record(JobRecord& r, double retention_s, JobState state, std::optional<proto::JobError> error) {
  r.state = state;
  r.error = std::move(error);
  r.finished_ms = now_unix_ms();
  r.expires_ms = r.finished_ms + static_cast<int64_t>(retention_s * 1000);
  ++r.progress.seq;
}

int JobManager::threads_for_next_job() const {
  if (options_.threads_per_job > 0) return options_.threads_per_job;
  const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  return std::max(1, cores / std::max(1, running_));
}

void JobManager::worker_loop() {
  std::unique_lock lock(mu_);
  for (;;) {
    cv_.wait(lock, [&] { return stopping_ || draining_ || !queue_.empty(); });
    if (stopping_ || draining_) return;
    const std::string id = queue_.front();
    queue_.pop_front();
    auto it = jobs_.find(id);
    if (it == jobs_.end() || it->second.record.state != JobState::kQueued) continue;
    JobRecord record = it->second.record;
    record.state = JobState::kRunning;
    record.started_ms = now_unix_ms();
    record.finished_ms = 0;
    record.error.reset();
    ++record.attempts;
    ++record.progress.seq;
    auto progress = std::make_shared<RunProgress>(Clock::now() + secs(options_.job_deadline_s), record.progress.seq,
                                                  [this, id] { watchers_.notify(id); });
    it->second.progress = progress;  // claimed: a DELETE now cancels through it
    ++running_;
    const int threads = threads_for_next_job();
    lock.unlock();

    // Durable, then reported: "running" is visible only once it is on disk.
    if (!save_logged(record).is_ok()) {
      lock.lock();
      auto back = jobs_.find(id);
      if (back != jobs_.end()) {
        back->second.progress.reset();
        queue_.push_front(id);  // still queued on disk; a DELETE meanwhile is answered 202 and retried
      }
      --running_;
      cv_.notify_all();
      cv_.wait_for(lock, std::chrono::seconds(1), [&] { return stopping_ || draining_; });
      continue;
    }
    lock.lock();
    if (auto now = jobs_.find(id); now != jobs_.end()) now->second.record = record;
    lock.unlock();
    watchers_.notify(id);
    logger_.info("job started", {{"job_id", id}, {"attempt", record.attempts}, {"threads", threads}});
    const int64_t started_ms = record.started_ms;
    JobRecord done = run_job(record, *progress, threads);
    const bool durable = save_until_durable(done);
    if (durable && proto::is_terminal(done.state)) {
      metrics_.count_job(std::string(proto::job_state_name(done.state)));
      if (done.state != JobState::kCancelled) {
        metrics_.observe_job_duration(static_cast<double>(done.finished_ms - started_ms) / 1000.0);
      }
    }
    logger_.info("job ended", {{"job_id", id},
                               {"state", proto::job_state_name(done.state)},
                               {"durable", durable},
                               {"seconds", static_cast<double>(now_unix_ms() - started_ms) / 1000.0},
                               {"error", done.error ? done.error->message : ""}});

    // The input goes before the record says the job ended, so whoever sees the end sees the input
    // gone (re-running is not a feature).
    if (durable && proto::is_terminal(done.state)) store_.remove_input(id);
    lock.lock();
    auto again = jobs_.find(id);
    if (again != jobs_.end()) {
      // Not durable (the manager stopped while the disk was full): the record on disk says running,
      // and so does this process until it exits; the next start runs the job again.
      if (durable) again->second.record = done;
      again->second.progress.reset();
      // A requeued job (drain) stays on disk as queued for the next start; not rerun in this process.
    }
    --running_;
    cv_.notify_all();
    lock.unlock();
    watchers_.notify(id);
    lock.lock();
  }
}

JobRecord JobManager::run_job(JobRecord r, RunProgress& progress, int threads) {
  return run_job_on_store(store_, options_, engine_, std::move(r), progress, threads);
}

Status JobManager::write_results(const JobRecord& r, const QuadrangulateResult& result, const nlohmann::json& input_info) {
  return write_job_results(store_, r, result, input_info);
}

Status write_job_results(JobStore& store_, const JobRecord& r, const QuadrangulateResult& result, const nlohmann::json& input_info) {
  // One canonical encoding (binary PLY, float64: bit-exact); OBJ and Draco are made on request.
  for (const auto& [kind, mesh] : {std::pair<const char*, const Mesh*>{"quads", &result.quads},
                                   std::pair<const char*, const Mesh*>{"triangles", &result.triangles}}) {
    QC_ASSIGN_OR_RETURN(const std::vector<uint8_t> bytes, encode_mesh(*mesh, FileFormat::kPly));
    if (!store_.try_charge(static_cast<int64_t>(bytes.size()))) {
      return Status(StatusCode::kIoError, "write", "the job store is full (--max-store-bytes)");
    }
    store_.release(static_cast<int64_t>(bytes.size()));
    const std::string path = store_.result_path(r.id, kind, proto::MeshFormat::kPly);
    QC_RETURN_IF_ERROR(write_file_durably(path, std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size())));
    store_.account_file(path);
  }
  nlohmann::json diag = proto::diagnostics_to_json(result.diagnostics);
  diag["input"] = input_info;
  diag["job_id"] = r.id;
  diag["output"] = {{"quads", {{"vertices", result.quads.vertex_count()}, {"faces", result.quads.face_count()}}},
                    {"triangles", {{"vertices", result.triangles.vertex_count()}, {"faces", result.triangles.face_count()}}}};
  const std::string path = store_.diagnostics_path(r.id);
  QC_RETURN_IF_ERROR(write_file_durably(path, diag.dump(2, ' ', false, nlohmann::json::error_handler_t::replace)));
  store_.account_file(path);
  return Status::ok();
}

JobRecord run_job_on_store(JobStore& store_, const JobManagerOptions& options_, const EngineFn& engine_, JobRecord r,
                           RunProgress& progress, int threads) {
  auto fail = [&](const Status& s) {
    r.progress = progress.snapshot();
    finish_record(r, options_.retention_s, JobState::kFailed,
           proto::JobError{is_no_space(s) ? "insufficient_storage" : std::string(status_code_name(s.code())), s.stage(),
                           s.message()});
    return r;
  };
  auto stopped = [&](const Status& s) {
    r.progress = progress.snapshot();
    if (progress.requeue_requested() && !progress.user_cancelled()) {
      r.state = JobState::kQueued;
      --r.attempts;  // a graceful checkpoint is not a failed attempt
      ++r.progress.seq;
      return r;
    }
    if (progress.user_cancelled()) {
      finish_record(r, options_.retention_s, JobState::kCancelled, proto::JobError{"cancelled", s.stage(), "cancelled by DELETE while running"});
      return r;
    }
    return fail(Status(StatusCode::kDeadlineExceeded, s.stage(),
                       "the job ran past its deadline of " + std::to_string(options_.job_deadline_s) + " s"));
  };

  if (progress.cancelled()) return stopped(Status(StatusCode::kCancelled, "load", "cancelled"));
  progress.report("load", 0);
  // An input read whole (one not streamed, or a Draco stream: libdraco decodes it whole) stays
  // within the reader's default of 50M points whatever --max-points allows a streamed one.
  ReadLimits limits;
  limits.max_points = std::min(options_.max_points, limits.max_points);
  QuadrangulateOptions engine_options = r.options.to_engine();
  engine_options.threads = threads;  // the server's thread policy, not the wire's
  // A cloud denser than the target needs is streamed from the file and voxel-thinned as it is read
  // (the CLI's --stream auto): its memory follows the target, not the upload.
  const std::string input_path = store_.input_path(r.id);
  StreamOptions stream_options = stream_options_for(engine_options, options_.stream_points);
  stream_options.limits = limits;
  LoadedCloud input;
  std::optional<InputSummary> summary;
  double stream_cell = 0;
  bool has_colors = false;  // a streamed cloud keeps none
  if (should_stream(input_path, stream_options)) {
    StatusOr<StreamedCloud> s = stream_point_cloud_file(input_path, stream_options, [&](int64_t done, int64_t total) {
      progress.report("load", total > 0 ? static_cast<double>(done) / static_cast<double>(total) : 1.0);
      return progress.cancelled() ? Status(StatusCode::kCancelled, "load", "cancelled") : Status::ok();
    });
    if (!s.is_ok()) {
      if (s.status().code() == StatusCode::kCancelled) return stopped(s.status());
      return fail(s.status());
    }
    input.cloud = std::move(s->cloud);
    input.format = s->format;
    input.cleaning = s->cleaning;
    input.faces_in_file = s->faces_in_file;
    has_colors = s->has_colors;
    stream_cell = s->cell;
    summary = std::move(s->summary);
  } else {
    StatusOr<LoadedCloud> loaded = read_point_cloud_file(input_path, limits);
    if (!loaded.is_ok()) return fail(loaded.status());
    input = std::move(*loaded);
    has_colors = input.cloud.has_colors();
  }
  progress.report("load", 1);
  if (progress.cancelled()) return stopped(Status(StatusCode::kCancelled, "load", "cancelled"));

  StatusOr<QuadrangulateResult> result = Status(StatusCode::kInternal, "engine", "not run");
  try {
    result = engine_(input.cloud, engine_options, &progress, summary ? &*summary : nullptr);
  } catch (const std::exception& e) {
    result = Status(StatusCode::kInternal, "engine", std::string("exception: ") + e.what());
  } catch (...) {
    result = Status(StatusCode::kInternal, "engine", "unknown exception");
  }
  if (!result.is_ok()) {
    if (result.status().code() == StatusCode::kCancelled || progress.cancelled()) return stopped(result.status());
    return fail(result.status());
  }
  if (result->diagnostics.cleaning.points_in == 0 || summary) result->diagnostics.cleaning = input.cleaning;
  nlohmann::json input_info{{"format", file_format_name(input.format)},
                            {"bytes", r.input_bytes},
                            {"points", input.cloud.size()},
                            {"has_normals", input.cloud.has_normals()},
                            {"has_colors", has_colors},
                            {"faces_in_file", input.faces_in_file},
                            {"streamed", summary.has_value()}};
  if (summary) {
    input_info["points_read"] = summary->points;
    result->diagnostics.counts["stream_points_read"] = static_cast<double>(summary->points);
    result->diagnostics.counts["stream_points_kept"] = static_cast<double>(input.cloud.size());
    result->diagnostics.counts["stream_voxel_edge"] = stream_cell;
  }
  // The page draws the input over the result, and the input is deleted when the job ends: its
  // preview is kept with the results (a cache entry, deleted with them).
  StatusOr<std::vector<uint8_t>> preview = encode_input_preview(input.cloud, kDefaultPreviewPoints);
  input = LoadedCloud{};  // free the cloud before writing
  summary.reset();
  progress.report("write", 0);
  Status written = write_job_results(store_, r, *result, input_info);
  if (written.is_ok() && preview.is_ok()) written = write_input_preview(store_, r.id, *preview);
  if (!written.is_ok()) {
    store_.remove_results(r.id);  // no half-written results, and room for the record that says so
    return fail(written);
  }
  progress.report("write", 1);
  r.progress = progress.snapshot();
  r.progress.stage = "done";
  r.progress.fraction = 1;
  finish_record(r, options_.retention_s, JobState::kSucceeded, std::nullopt);
  return r;
}

StatusOr<std::string> check_upload(const JobService::Submission& sub, int64_t max_points) {
  if (sub.bytes == 0) {
    return Status(StatusCode::kInvalidArgument, "upload", "empty body: send a PLY or Draco file");
  }
  // Recognised by content: PLY, Draco, LAS (LAZ is refused by its reader with a message), PCD, PTX, E57.
  const std::span<const uint8_t> head(reinterpret_cast<const uint8_t*>(sub.head.data()),
                                      std::min<size_t>(sub.head.size(), kSniffBytes));
  const FileFormat format = sniff_format(head);
  if (format == FileFormat::kUnknown) {
    return Status(StatusCode::kUnsupported, "upload",
                         "the body is not PLY (starts with \"ply\"), Draco (\"DRACO\"), LAS (\"LASF\"), E57 "
                         "(\"ASTM-E57\"), PCD (a \"# .PCD\" or \"VERSION\" line) or PTX (its numeric header lines)");
  }
  if (format == FileFormat::kPly) {
    const int64_t declared = ply_declared_vertices(sub.head);
    if (declared > max_points) {
      return Status(StatusCode::kTooLarge, "upload",
                           "the PLY header declares " + std::to_string(declared) + " points; the limit is " +
                               std::to_string(max_points) + " (--max-points)");
    }
  }
  return std::string(file_format_name(format));
}

StatusOr<std::string> result_file_on_store(JobStore& store_, const std::string& id, std::string_view kind, proto::MeshFormat format) {
  const std::string canonical = store_.result_path(id, kind, proto::MeshFormat::kPly);
  std::error_code ec;
  if (!std::filesystem::exists(canonical, ec)) {
    return Status(StatusCode::kNotFound, "store_missing_file",
                  "the stored result " + std::string(kind) + ".ply of job " + id + " is missing");
  }
  if (format == proto::MeshFormat::kPly) return canonical;
  const std::string cached = store_.result_path(id, kind, format);
  if (std::filesystem::exists(cached, ec)) return cached;
  // Convert on first request; the cache entry is published by rename, so a concurrent request
  // either sees it whole or converts too.
  std::filesystem::create_directories(std::filesystem::path(cached).parent_path(), ec);
  QC_ASSIGN_OR_RETURN(Mesh mesh, read_mesh_file(canonical));
  QC_ASSIGN_OR_RETURN(const std::vector<uint8_t> bytes, encode_mesh(mesh, to_file_format(format)));
  if (store_.max_bytes() > 0 && store_.bytes_used() + static_cast<int64_t>(bytes.size()) > store_.max_bytes()) {
    return Status(StatusCode::kIoError, "store", "the job store is full (--max-store-bytes); ask for format=ply");
  }
  QC_RETURN_IF_ERROR(write_file_durably(cached, std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size())));
  store_.account_file(cached);
  return cached;
}

}  // namespace quadcloud::server
