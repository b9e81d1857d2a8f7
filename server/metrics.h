// Prometheus metrics, written by hand in the text exposition format (version 0.0.4):
// http_requests_total{route,code}, jobs_total{state}, job_duration_seconds (histogram),
// queue_depth and jobs_running (gauges, read from the job manager when rendered).
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <mutex>
#include <string>
#include <utility>

namespace quadcloud::server {

class Metrics {
 public:
  void count_request(const std::string& route, int code);
  void count_job(const std::string& state);
  void observe_job_duration(double seconds);
  // events_total{event}: store_full (a write or an upload refused for space), store_error, ...
  void count_event(const std::string& event);
  void set_store_bytes(int64_t used, int64_t limit);
  // The exposition text, with the two gauges supplied by the caller.
  std::string render(int queue_depth, int jobs_running) const;

  // Bucket upper bounds of job_duration_seconds (plus +Inf).
  static constexpr std::array<double, 12> kBuckets = {0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 300, 900};

 private:
  mutable std::mutex mu_;
  std::map<std::pair<std::string, int>, uint64_t> requests_;
  std::map<std::string, uint64_t> jobs_;
  std::map<std::string, uint64_t> events_;
  int64_t store_bytes_ = 0;
  int64_t store_limit_ = 0;
  std::array<uint64_t, kBuckets.size() + 1> duration_counts_{};
  double duration_sum_ = 0;
  uint64_t duration_count_ = 0;
};

}  // namespace quadcloud::server
