// Router: HTTP request -> response as a pure function of the request and the job manager's state,
// testable without sockets. Responses that need time (long-poll, progress streams) or bytes from
// disk (results) are described, and the session carries them out.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "config.h"
#include "job_manager.h"
#include "metrics.h"
#include "quadcloud/proto/wire.h"
#include "request_target.h"
#include "upload.h"

namespace quadcloud::server {

struct HttpRequest {
  std::string method;                          // "GET", "POST", ...
  std::string target;                          // path and query, as sent: "/v1/jobs?target_faces=500"
  std::map<std::string, std::string> headers;  // names lowercased
  std::string body_file;                       // a raw body of POST /v1/jobs on disk, not yet parsed; or ""
  std::string request_id;
  std::optional<UploadInfo> upload;            // the body of POST /v1/jobs as the session spooled it
  UploadFailure upload_failure = UploadFailure::kNone;  // why spooling failed (then upload_error)
  Status upload_error;

  // Header value or "" (name in lowercase).
  std::string header(std::string_view name) const;
};

struct HttpResponse {
  enum class Kind {
    kBody,      // `body` as is
    kFile,      // stream `file_path` chunked
    kEvents,    // progress stream of `job_id` (SSE or NDJSON) until the job ends
    kLongPoll,  // wait up to `wait_s` for `job_id` to end, then answer like GET /v1/jobs/{id}
  };
  Kind kind = Kind::kBody;
  int status = 200;
  std::vector<std::pair<std::string, std::string>> headers;  // Content-Type included
  std::string body;
  std::string file_path;
  std::string job_id;
  bool ndjson = false;
  uint64_t last_event_id = 0;
  double wait_s = 0;
  std::string route;  // matched route template ("/v1/jobs/{id}"), "unmatched" for 404s; metrics label

  std::string header(std::string_view name) const;
};

struct RouteInfo {
  std::string method;  // "GET"
  std::string path;    // template, as in the OpenAPI description: "/v1/jobs/{id}"
};

// Requests whose answer needs the disk (uploads, deletes, results: conversion, stat) are handled on
// the blocking pool; the rest (job status, health, metrics) inline on the I/O thread.
bool needs_blocking_pool(const HttpRequest& request);

class StaticFiles;  // static_files.h: the web page

class Router {
 public:
  Router(JobService& jobs, JobStore& store, Metrics& metrics, const ServerConfig& config);

  HttpResponse handle(const HttpRequest& request) const;

  // Checked once the header of a request is in, before its body is read: a response (400 for a
  // target or Idempotency-Key that is not UTF-8, 503 queue full or draining, 507 store full) when
  // the request cannot be served anyway; nullopt otherwise.
  std::optional<HttpResponse> admit(const HttpRequest& header_only) const;

  // GET /v1/jobs/{id} as it stands now (the end of a long-poll).
  HttpResponse job_status(const std::string& id) const;

  // Every route the router serves (the OpenAPI description must list exactly these).
  static const std::vector<RouteInfo>& routes();

  // One message of a progress stream. `end`: the last message, saying how the job ended.
  static std::string format_event(const proto::JobRecord& record, bool ndjson, bool end);
  static std::string format_heartbeat(bool ndjson);
  // The last message of a stream cut by the server's shutdown: the job's state as left on disk.
  static std::string format_stop_event(const proto::JobRecord& record, bool ndjson);

  // A problem+json response.
  static HttpResponse problem(const proto::Problem& problem);

 private:
  HttpResponse submit(const HttpRequest& request, const std::map<std::string, std::string>& query) const;
  HttpResponse list(const std::map<std::string, std::string>& query, const std::string& path) const;
  HttpResponse get_job(const std::string& id, const std::map<std::string, std::string>& query,
                       const std::string& path) const;
  HttpResponse events(const HttpRequest& request, const std::string& id,
                      const std::map<std::string, std::string>& query, const std::string& path) const;
  HttpResponse result(const HttpRequest& request, const std::string& id,
                      const std::map<std::string, std::string>& query, const std::string& path) const;
  HttpResponse diagnostics(const std::string& id, const std::string& path) const;
  // The spooled upload: the session's, or (tests, raw body_file) parsed from body_file now.
  StatusOr<UploadInfo> take_upload(const HttpRequest& request, UploadFailure* failure) const;
  HttpResponse remove(const std::string& id, const std::string& path) const;
  // 409 / 410 / 404 for result and diagnostics of a job that has none (yet, any more); nullopt if ready.
  std::optional<HttpResponse> result_unavailable(const std::optional<proto::JobRecord>& job, const std::string& id,
                                                 const std::string& path) const;

  JobService& jobs_;
  JobStore& store_;
  Metrics& metrics_;
  const ServerConfig& config_;
  std::shared_ptr<const StaticFiles> static_files_;
};

}  // namespace quadcloud::server
