#include "job_manager.h"

#include <algorithm>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <random>

#include "quadcloud/engine/io.h"
#include "sha256.h"

namespace quadcloud::server {
namespace {

using proto::JobRecord;
using proto::JobState;
using Clock = std::chrono::steady_clock;

constexpr proto::MeshFormat kAllFormats[] = {proto::MeshFormat::kPly, proto::MeshFormat::kObj,
                                             proto::MeshFormat::kDraco};

FileFormat to_file_format(proto::MeshFormat f) {
  switch (f) {
    case proto::MeshFormat::kPly: return FileFormat::kPly;
    case proto::MeshFormat::kObj: return FileFormat::kObj;
    case proto::MeshFormat::kDraco: return FileFormat::kDraco;
  }
  return FileFormat::kPly;
}

// The first bytes of a file, up to `n`.
std::vector<uint8_t> read_head(const std::string& path, size_t n) {
  std::vector<uint8_t> head(n);
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return {};
  head.resize(std::fread(head.data(), 1, n, f));
  std::fclose(f);
  return head;
}

}  // namespace

void RunProgress::report(std::string_view stage, double fraction) {
  std::lock_guard lock(mu_);
  if (stage == stage_ && std::abs(fraction - fraction_) < 1e-3) return;
  stage_.assign(stage);
  fraction_ = std::clamp(fraction, 0.0, 1.0);
  ++seq_;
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

std::string JobManager::new_job_id() {
  static thread_local std::mt19937_64 rng{std::random_device{}()};
  static constexpr char kHex[] = "0123456789abcdef";
  std::string id = "j";
  for (int i = 0; i < 24; ++i) id += kHex[rng() & 0xf];
  return id;
}

void JobManager::save_logged(const JobRecord& record) {
  Status s = store_.save(record);
  if (!s.is_ok()) logger_.error("job record not saved", {{"job_id", record.id}, {"error", s.to_string()}});
}

Status JobManager::start() {
  std::vector<std::string> problems;
  std::vector<JobRecord> records = store_.load_all(&problems);
  for (const std::string& p : problems) logger_.warn("unreadable job record skipped", {{"detail", p}});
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
  }
  logger_.info("job store recovered", {{"jobs", records.size()}, {"queued", queue_.size()},
                                       {"requeued_after_restart", requeued}, {"failed_after_restart", failed}});
  sweep_expired();
  for (int i = 0; i < options_.workers; ++i) workers_.emplace_back([this] { worker_loop(); });
  sweeper_ = std::thread([this] { sweeper_loop(); });
  return Status::ok();
}

JobManager::SubmitResult JobManager::submit(Submission sub) {
  SubmitResult out;
  auto reject = [&](SubmitOutcome outcome, Status status) {
    std::error_code ec;
    std::filesystem::remove(sub.spool_path, ec);
    out.outcome = outcome;
    out.status = std::move(status);
    return out;
  };
  if (draining()) return reject(SubmitOutcome::kDraining, Status::ok());
  std::error_code ec;
  const auto size = std::filesystem::file_size(sub.spool_path, ec);
  if (ec) return reject(SubmitOutcome::kRejected, Status(StatusCode::kIoError, "upload", "spooled upload missing"));
  if (size == 0) {
    return reject(SubmitOutcome::kRejected, Status(StatusCode::kInvalidArgument, "upload", "empty body: send a PLY or Draco file"));
  }
  // Recognised by content: PLY, Draco, LAS (LAZ is refused by its reader with a message), PCD, PTX, E57.
  const FileFormat format = sniff_format(read_head(sub.spool_path, kSniffBytes));
  if (format == FileFormat::kUnknown) {
    return reject(SubmitOutcome::kRejected,
                  Status(StatusCode::kUnsupported, "upload",
                         "the body is not PLY (starts with \"ply\"), Draco (\"DRACO\"), LAS (\"LASF\"), E57 "
                         "(\"ASTM-E57\"), PCD (a \"# .PCD\" or \"VERSION\" line) or PTX (its numeric header lines)"));
  }
  const std::string input_sha = sha256_file(sub.spool_path);
  Sha256 request_sha;
  request_sha.update(input_sha);
  request_sha.update(proto::to_json(sub.options).dump());
  const std::string request_hash = request_sha.hex_digest();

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
  r.input_format = std::string(file_format_name(format));
  r.input_bytes = static_cast<int64_t>(size);
  r.input_sha256 = input_sha;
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
  if (it->second.progress) r.progress = it->second.progress->snapshot();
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
    if (all[i]->progress) r.progress = all[i]->progress->snapshot();
    page.jobs.push_back(std::move(r));
  }
  if (start + page.jobs.size() < all.size() && !page.jobs.empty()) page.next_cursor = page.jobs.back().id;
  return page;
}

JobManager::CancelOutcome JobManager::cancel_or_delete(const std::string& id, JobRecord* record) {
  std::unique_lock lock(mu_);
  auto it = jobs_.find(id);
  if (it == jobs_.end()) return CancelOutcome::kNotFound;
  Entry& e = it->second;
  switch (e.record.state) {
    case JobState::kQueued: {
      queue_.erase(std::remove(queue_.begin(), queue_.end(), id), queue_.end());
      finish(e.record, JobState::kCancelled, proto::JobError{"cancelled", "", "cancelled by DELETE while queued"});
      *record = e.record;
      lock.unlock();
      save_logged(*record);
      logger_.info("job cancelled", {{"job_id", id}, {"while", "queued"}});
      return CancelOutcome::kCancelled;
    }
    case JobState::kRunning:
      if (e.progress) e.progress->cancel_by_user();
      *record = e.record;
      if (e.progress) record->progress = e.progress->snapshot();
      logger_.info("job cancellation requested", {{"job_id", id}});
      return CancelOutcome::kCancelRequested;
    default: {
      *record = e.record;
      if (!e.record.idempotency_key.empty()) idempotency_.erase(e.record.idempotency_key);
      jobs_.erase(it);
      lock.unlock();
      Status s = store_.remove(id);
      if (!s.is_ok()) logger_.error("job files not deleted", {{"job_id", id}, {"error", s.to_string()}});
      logger_.info("job deleted", {{"job_id", id}});
      return CancelOutcome::kDeleted;
    }
  }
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
  const auto grace_end = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(grace_s));
  cv_.wait_until(lock, grace_end, [&] { return running_ == 0; });
  if (running_ > 0) {
    logger_.warn("grace period over: requeueing running jobs", {{"running", running_}});
    for (auto& [id, e] : jobs_) {
      if (e.progress) e.progress->cancel_for_requeue();
    }
    const auto end = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(requeue_wait_s));
    cv_.wait_until(lock, end, [&] { return running_ == 0; });
  }
  const bool clean = running_ == 0;
  lock.unlock();
  if (clean) stop();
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
  std::vector<JobRecord> expired;
  {
    std::lock_guard lock(mu_);
    for (auto& [id, e] : jobs_) {
      JobRecord& r = e.record;
      if (proto::is_terminal(r.state) && !r.expired && r.expires_ms != 0 && r.expires_ms <= now) {
        r.expired = true;
        expired.push_back(r);
      }
    }
  }
  for (const JobRecord& r : expired) {
    store_.remove_results(r.id);
    save_logged(r);
    logger_.info("job results expired", {{"job_id", r.id}});
  }
}

void JobManager::sweeper_loop() {
  const auto period = std::chrono::duration<double>(std::clamp(options_.retention_s / 10, 0.05, 60.0));
  std::unique_lock lock(mu_);
  while (!stopping_) {
    cv_.wait_for(lock, period, [&] { return stopping_; });
    if (stopping_) break;
    lock.unlock();
    sweep_expired();
    lock.lock();
  }
}

void JobManager::finish(JobRecord& r, JobState state, std::optional<proto::JobError> error) {
  r.state = state;
  r.error = std::move(error);
  r.finished_ms = now_unix_ms();
  r.expires_ms = r.finished_ms + static_cast<int64_t>(options_.retention_s * 1000);
  ++r.progress.seq;
  metrics_.count_job(std::string(proto::job_state_name(state)));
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
    Entry& e = it->second;
    e.record.state = JobState::kRunning;
    e.record.started_ms = now_unix_ms();
    e.record.finished_ms = 0;
    e.record.error.reset();
    ++e.record.attempts;
    ++e.record.progress.seq;
    const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                             std::chrono::duration<double>(options_.job_deadline_s));
    auto progress = std::make_shared<RunProgress>(deadline, e.record.progress.seq);
    e.progress = progress;
    JobRecord record = e.record;
    ++running_;
    lock.unlock();

    save_logged(record);
    logger_.info("job started", {{"job_id", id}, {"attempt", record.attempts}});
    JobRecord done = run_job(record, *progress);
    save_logged(done);
    if (proto::is_terminal(done.state) && done.started_ms && done.state != JobState::kCancelled) {
      metrics_.observe_job_duration(static_cast<double>(done.finished_ms - done.started_ms) / 1000.0);
    }
    logger_.info("job ended", {{"job_id", id},
                               {"state", proto::job_state_name(done.state)},
                               {"seconds", static_cast<double>(now_unix_ms() - done.started_ms) / 1000.0},
                               {"error", done.error ? done.error->message : ""}});

    lock.lock();
    auto again = jobs_.find(id);
    if (again != jobs_.end()) {
      again->second.record = done;
      again->second.progress.reset();
      // A requeued job (drain) stays on disk as queued for the next start; not rerun in this process.
    }
    --running_;
    cv_.notify_all();
  }
}

JobRecord JobManager::run_job(JobRecord r, RunProgress& progress) {
  auto fail = [&](const Status& s) {
    r.progress = progress.snapshot();
    finish(r, JobState::kFailed,
           proto::JobError{std::string(status_code_name(s.code())), s.stage(), s.message()});
    return r;
  };
  auto stopped = [&](const Status& s) {
    r.progress = progress.snapshot();
    if (progress.requeue_requested() && !progress.user_cancelled()) {
      r.state = JobState::kQueued;
      r.started_ms = 0;
      --r.attempts;  // a graceful checkpoint is not a failed attempt
      ++r.progress.seq;
      return r;
    }
    if (progress.user_cancelled()) {
      finish(r, JobState::kCancelled, proto::JobError{"cancelled", s.stage(), "cancelled by DELETE while running"});
      return r;
    }
    return fail(Status(StatusCode::kDeadlineExceeded, s.stage(),
                       "the job ran past its deadline of " + std::to_string(options_.job_deadline_s) + " s"));
  };

  progress.report("load", 0);
  ReadLimits limits;
  limits.max_points = options_.max_points;
  StatusOr<LoadedCloud> loaded = read_point_cloud_file(store_.input_path(r.id), limits);
  if (!loaded.is_ok()) return fail(loaded.status());
  progress.report("load", 1);
  if (progress.cancelled()) return stopped(Status(StatusCode::kCancelled, "load", "cancelled"));

  StatusOr<QuadrangulateResult> result = Status(StatusCode::kInternal, "engine", "not run");
  try {
    result = engine_(loaded->cloud, r.options.to_engine(), &progress);
  } catch (const std::exception& e) {
    result = Status(StatusCode::kInternal, "engine", std::string("exception: ") + e.what());
  } catch (...) {
    result = Status(StatusCode::kInternal, "engine", "unknown exception");
  }
  if (!result.is_ok()) {
    if (result.status().code() == StatusCode::kCancelled || progress.cancelled()) return stopped(result.status());
    return fail(result.status());
  }
  if (result->diagnostics.cleaning.points_in == 0) result->diagnostics.cleaning = loaded->cleaning;
  const nlohmann::json input_info{{"format", file_format_name(loaded->format)},
                                  {"bytes", r.input_bytes},
                                  {"points", loaded->cloud.size()},
                                  {"has_normals", loaded->cloud.has_normals()},
                                  {"has_colors", loaded->cloud.has_colors()},
                                  {"faces_in_file", loaded->faces_in_file}};
  progress.report("write", 0);
  Status written = write_results(r, *result, input_info);
  if (!written.is_ok()) return fail(written);
  progress.report("write", 1);
  r.progress = progress.snapshot();
  r.progress.stage = "done";
  r.progress.fraction = 1;
  finish(r, JobState::kSucceeded, std::nullopt);
  return r;
}

Status JobManager::write_results(const JobRecord& r, const QuadrangulateResult& result, const nlohmann::json& input_info) {
  for (proto::MeshFormat f : kAllFormats) {
    QC_RETURN_IF_ERROR(write_mesh_file(result.quads, store_.result_path(r.id, "quads", f), to_file_format(f)));
    QC_RETURN_IF_ERROR(write_mesh_file(result.triangles, store_.result_path(r.id, "triangles", f), to_file_format(f)));
  }
  nlohmann::json diag = proto::diagnostics_to_json(result.diagnostics);
  diag["input"] = input_info;
  diag["job_id"] = r.id;
  diag["output"] = {{"quads", {{"vertices", result.quads.vertex_count()}, {"faces", result.quads.face_count()}}},
                    {"triangles", {{"vertices", result.triangles.vertex_count()}, {"faces", result.triangles.face_count()}}}};
  return write_file_durably(store_.diagnostics_path(r.id), diag.dump(2));
}

}  // namespace quadcloud::server
