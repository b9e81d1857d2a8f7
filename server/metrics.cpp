#include "metrics.h"

#include <sstream>

namespace quadcloud::server {

void Metrics::count_request(const std::string& route, int code) {
  std::lock_guard lock(mu_);
  ++requests_[{route, code}];
}

void Metrics::count_job(const std::string& state) {
  std::lock_guard lock(mu_);
  ++jobs_[state];
}

void Metrics::count_event(const std::string& event) {
  std::lock_guard lock(mu_);
  ++events_[event];
}

void Metrics::set_store_bytes(int64_t used, int64_t limit) {
  std::lock_guard lock(mu_);
  store_bytes_ = used;
  store_limit_ = limit;
}

void Metrics::observe_job_duration(double seconds) {
  std::lock_guard lock(mu_);
  size_t i = 0;
  while (i < kBuckets.size() && seconds > kBuckets[i]) ++i;
  ++duration_counts_[i];
  duration_sum_ += seconds;
  ++duration_count_;
}

std::string Metrics::render(int queue_depth, int jobs_running) const {
  std::lock_guard lock(mu_);
  std::ostringstream out;
  out << "# HELP http_requests_total HTTP requests answered, by route template and status code.\n"
         "# TYPE http_requests_total counter\n";
  for (const auto& [key, n] : requests_) {
    out << "http_requests_total{route=\"" << key.first << "\",code=\"" << key.second << "\"} " << n << "\n";
  }
  out << "# HELP jobs_total Jobs that entered each state (queued on submit, terminal states on end).\n"
         "# TYPE jobs_total counter\n";
  for (const char* state : {"queued", "succeeded", "failed", "cancelled"}) {
    auto it = jobs_.find(state);
    out << "jobs_total{state=\"" << state << "\"} " << (it == jobs_.end() ? 0 : it->second) << "\n";
  }
  out << "# HELP job_duration_seconds Wall time of job runs that ended (succeeded or failed).\n"
         "# TYPE job_duration_seconds histogram\n";
  uint64_t cumulative = 0;
  for (size_t i = 0; i < kBuckets.size(); ++i) {
    cumulative += duration_counts_[i];
    out << "job_duration_seconds_bucket{le=\"" << kBuckets[i] << "\"} " << cumulative << "\n";
  }
  cumulative += duration_counts_[kBuckets.size()];
  out << "job_duration_seconds_bucket{le=\"+Inf\"} " << cumulative << "\n"
      << "job_duration_seconds_sum " << duration_sum_ << "\n"
      << "job_duration_seconds_count " << duration_count_ << "\n";
  out << "# HELP events_total Service events: store_full (refused or failed for disk space), store_error.\n"
         "# TYPE events_total counter\n";
  for (const char* event : {"store_full", "store_error"}) {
    auto it = events_.find(event);
    out << "events_total{event=\"" << event << "\"} " << (it == events_.end() ? 0 : it->second) << "\n";
  }
  out << "# HELP store_bytes Bytes the job store holds; store_limit_bytes is --max-store-bytes (0: none).\n"
         "# TYPE store_bytes gauge\nstore_bytes " << store_bytes_ << "\n# TYPE store_limit_bytes gauge\nstore_limit_bytes "
      << store_limit_ << "\n";
  out << "# HELP queue_depth Jobs waiting for a worker.\n# TYPE queue_depth gauge\nqueue_depth " << queue_depth
      << "\n# HELP jobs_running Jobs running on a worker now.\n# TYPE jobs_running gauge\njobs_running "
      << jobs_running << "\n";
  return out.str();
}

}  // namespace quadcloud::server
