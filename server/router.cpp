#include "router.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <filesystem>

#include "multipart.h"
#include "static_files.h"

namespace quadcloud::server {
namespace {

using nlohmann::json;
using proto::JobRecord;
using proto::JobState;

constexpr std::string_view kJson = "application/json";

HttpResponse json_response(int status, const json& body) {
  HttpResponse r;
  r.status = status;
  r.headers.emplace_back("Content-Type", std::string(kJson));
  r.body = body.dump(2, ' ', false, json::error_handler_t::replace) + "\n";
  return r;
}

HttpResponse insufficient_storage(const std::string& detail, const std::string& path) {
  HttpResponse r = Router::problem(proto::make_problem(507, "insufficient_storage", "Insufficient Storage", detail, path));
  r.headers.emplace_back("Retry-After", "30");
  return r;
}

std::optional<double> number(std::string_view text) {
  double v = 0;
  auto [ptr, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc() || ptr != text.data() + text.size() || !std::isfinite(v)) return std::nullopt;
  return v;
}

std::vector<std::string_view> split_path(std::string_view path) {
  std::vector<std::string_view> parts;
  while (!path.empty()) {
    if (path.front() == '/') {
      path.remove_prefix(1);
      continue;
    }
    size_t slash = path.find('/');
    parts.push_back(path.substr(0, slash));
    if (slash == std::string_view::npos) break;
    path.remove_prefix(slash);
  }
  return parts;
}

// The template a path matches (with {id} filled in `id`), or "".
std::string match_route(std::string_view path, std::string* id) {
  for (const RouteInfo& route : Router::routes()) {
    std::vector<std::string_view> want = split_path(route.path);
    std::vector<std::string_view> have = split_path(path);
    if (want.size() != have.size() || (path.size() > 1 && path.back() == '/')) continue;
    bool ok = true;
    std::string_view captured;
    for (size_t i = 0; i < want.size() && ok; ++i) {
      if (want[i] == "{id}") {
        captured = have[i];
        ok = !captured.empty();
      } else {
        ok = want[i] == have[i];
      }
    }
    if (ok) {
      *id = std::string(captured);
      return route.path;
    }
  }
  return "";
}

bool valid_job_id(std::string_view id) {
  return id.size() == 25 && id[0] == 'j' &&
         std::all_of(id.begin() + 1, id.end(), [](char c) { return std::isxdigit(static_cast<unsigned char>(c)) && !std::isupper(static_cast<unsigned char>(c)); });
}

}  // namespace

std::string HttpRequest::header(std::string_view name) const {
  auto it = headers.find(std::string(name));
  return it == headers.end() ? "" : it->second;
}

std::string HttpResponse::header(std::string_view name) const {
  for (const auto& [k, v] : headers) {
    if (k.size() == name.size() && std::equal(k.begin(), k.end(), name.begin(), [](char a, char b) {
          return std::tolower(static_cast<unsigned char>(a)) == std::tolower(static_cast<unsigned char>(b));
        })) {
      return v;
    }
  }
  return "";
}

bool needs_blocking_pool(const HttpRequest& request) {
  if (request.method == "POST" || request.method == "DELETE") return true;
  const std::string path = split_target(request.target).first;
  auto ends_with = [&](std::string_view tail) {
    return path.size() >= tail.size() && path.compare(path.size() - tail.size(), tail.size(), tail) == 0;
  };
  return ends_with("/result") || ends_with("/diagnostics") || ends_with("/input");
}


Router::Router(JobService& jobs, JobStore& store, Metrics& metrics, const ServerConfig& config)
    : jobs_(jobs), store_(store), metrics_(metrics), config_(config),
      static_files_(std::make_shared<const StaticFiles>(config.web_dir)) {}

const std::vector<RouteInfo>& Router::routes() {
  static const std::vector<RouteInfo> kRoutes = {
      {"POST", "/v1/jobs"},
      {"GET", "/v1/jobs"},
      {"GET", "/v1/jobs/{id}"},
      {"DELETE", "/v1/jobs/{id}"},
      {"GET", "/v1/jobs/{id}/events"},
      {"GET", "/v1/jobs/{id}/result"},
      {"GET", "/v1/jobs/{id}/diagnostics"},
      {"GET", "/v1/jobs/{id}/input"},
      {"GET", "/v1/limits"},
      {"GET", "/livez"},
      {"GET", "/readyz"},
      {"GET", "/metrics"},
      {"GET", "/openapi.json"},
  };
  return kRoutes;
}

HttpResponse Router::problem(const proto::Problem& p) {
  HttpResponse r;
  r.status = p.status;
  r.headers.emplace_back("Content-Type", std::string(proto::kProblemMediaType));
  r.body = proto::to_json(p).dump(2, ' ', false, json::error_handler_t::replace) + "\n";
  return r;
}

std::optional<HttpResponse> Router::admit(const HttpRequest& request) const {
  auto [path, query] = split_target(request.target);
  // Text that ends up in JSON (paths, option values, the key) must be UTF-8: refused before any body.
  std::string not_utf8;
  if (!valid_utf8(path)) not_utf8 = "the path";
  for (const auto& [key, value] : query) {
    if (not_utf8.empty() && (!valid_utf8(key) || !valid_utf8(value))) not_utf8 = "a query parameter";
  }
  if (not_utf8.empty() && !valid_utf8(request.header("idempotency-key"))) not_utf8 = "the Idempotency-Key header";
  if (!not_utf8.empty()) {
    HttpResponse r = problem(proto::make_problem(400, "invalid_argument", "", not_utf8 + " is not valid UTF-8", ""));
    r.route = "unmatched";
    return r;
  }
  if (request.method != "POST" || path != "/v1/jobs") return std::nullopt;
  if (jobs_.draining()) {
    HttpResponse r = problem(proto::make_problem(503, "draining", "", "the server is shutting down; retry on another instance", path));
    r.headers.emplace_back("Retry-After", "10");
    r.route = "/v1/jobs";
    return r;
  }
  if (std::string why = jobs_.unavailable_reason(); !why.empty()) {
    HttpResponse r = problem(proto::make_problem(503, "unavailable", "", "the job backend cannot be reached (" + why +
                                                     "); nothing was stored, retry later", path));
    r.headers.emplace_back("Retry-After", "2");
    r.route = "/v1/jobs";
    return r;
  }
  if (jobs_.queue_full()) {
    HttpResponse r = problem(proto::make_problem(503, "queue_full", "",
                                                 "the job queue is full (" + std::to_string(config_.queue_length) +
                                                     " jobs); retry later",
                                                 path));
    r.headers.emplace_back("Retry-After", "5");
    r.route = "/v1/jobs";
    return r;
  }
  const std::string length = request.header("content-length");
  if (store_.max_bytes() > 0 && !length.empty()) {
    auto n = number(length);
    if (n && store_.bytes_used() + static_cast<int64_t>(*n) > store_.max_bytes()) {
      metrics_.count_event("store_full");
      HttpResponse r = insufficient_storage("the job store is full (" + std::to_string(store_.bytes_used()) + " of " +
                                                std::to_string(store_.max_bytes()) +
                                                " bytes, --max-store-bytes); retry when jobs have expired",
                                            path);
      r.route = "/v1/jobs";
      return r;
    }
  }
  return std::nullopt;
}

HttpResponse Router::handle(const HttpRequest& request) const {
  if (request.method != "POST") {
    if (auto refused = admit(request)) return *refused;  // UTF-8 (admit is the session's too)
  }
  auto [path, query] = split_target(request.target);
  if (!valid_utf8(path)) return *admit(request);
  // --role worker serves its health and metrics only (static_files_ is not consulted either).
  const bool worker_only = config_.role == "worker";
  if (!worker_only) {
    if (auto page = static_files_->handle(request, path)) return *page;  // the web page (static_files.h)
  }
  std::string id;
  const std::string route = match_route(path, &id);
  HttpResponse r;
  if (worker_only && route != "/livez" && route != "/readyz" && route != "/metrics") {
    r = problem(proto::make_problem(404, "not_found", "", "a worker (--role worker) serves /livez, /readyz and /metrics only", path));
    r.route = "unmatched";
    return r;
  }
  if (route.empty()) {
    r = problem(proto::make_problem(404, "not_found", "", "no such resource: " + path, path));
    r.route = "unmatched";
    return r;
  }
  bool method_ok = false;
  std::string allow;
  for (const RouteInfo& info : routes()) {
    if (info.path != route) continue;
    allow += (allow.empty() ? "" : ", ") + info.method;
    if (info.method == "GET") allow += ", HEAD";
    if (info.method == request.method || (request.method == "HEAD" && info.method == "GET")) method_ok = true;
  }
  if (!method_ok) {
    r = problem(proto::make_problem(405, "method_not_allowed", "", request.method + " is not allowed on " + route, path));
    r.headers.emplace_back("Allow", allow);
    r.route = route;
    return r;
  }
  std::string unavailable;
  if (route.rfind("/v1/jobs", 0) == 0) unavailable = jobs_.unavailable_reason();
  if (!id.empty() && !valid_job_id(id)) {
    r = problem(proto::make_problem(404, "not_found", "", "no job " + id, path));
  } else if (!unavailable.empty()) {
    r = problem(proto::make_problem(503, "unavailable", "", "the job backend cannot be reached (" + unavailable + "); retry later", path));
    r.headers.emplace_back("Retry-After", "2");
    if (!request.body_file.empty()) {
      std::error_code ec;
      std::filesystem::remove(request.body_file, ec);
    }
    if (request.upload) {
      std::error_code ec;
      const auto size = std::filesystem::file_size(request.upload->path, ec);
      if (std::filesystem::remove(request.upload->path, ec) && size > 0) store_.release(static_cast<int64_t>(size));
    }
  } else if (route == "/v1/jobs") {
    r = request.method == "POST" ? submit(request, query) : list(query, path);
    if (request.method == "POST") {
      r.route = route;
      return r;
    }
  } else if (route == "/v1/jobs/{id}") {
    r = request.method == "DELETE" ? remove(id, path) : get_job(id, query, path);
  } else if (route == "/v1/jobs/{id}/events") {
    r = events(request, id, query, path);
  } else if (route == "/v1/jobs/{id}/result") {
    r = result(request, id, query, path);
  } else if (route == "/v1/jobs/{id}/diagnostics") {
    r = diagnostics(id, path);
  } else if (route == "/v1/jobs/{id}/input") {
    r = input_preview(jobs_, store_, config_, id, query, path);
  } else if (route == "/v1/limits") {
    r = limits_response(config_);
  } else if (route == "/livez") {
    r = json_response(200, {{"status", "ok"}});
  } else if (route == "/readyz") {
    if (jobs_.draining()) {
      r = problem(proto::make_problem(503, "draining", "", "the server is draining", path));
    } else if (std::string why = jobs_.unavailable_reason(); !why.empty()) {
      r = problem(proto::make_problem(503, "unavailable", "", "the job backend cannot be reached: " + why, path));
    } else {
      r = json_response(200, {{"status", "ready"}, {"queue_depth", jobs_.queue_depth()}, {"jobs_running", jobs_.running()}});
    }
  } else if (route == "/metrics") {
    r.status = 200;
    r.headers.emplace_back("Content-Type", "text/plain; version=0.0.4; charset=utf-8");
    metrics_.set_store_bytes(store_.bytes_used(), store_.max_bytes());
    r.body = metrics_.render(jobs_.queue_depth(), jobs_.running()) + jobs_.extra_metrics();
  } else if (route == "/openapi.json") {
    r.status = 200;
    r.headers.emplace_back("Content-Type", std::string(kJson));
    r.body = std::string(proto::openapi_json());
  }
  r.route = route;
  return r;
}

HttpResponse Router::submit(const HttpRequest& request, const std::map<std::string, std::string>& query) const {
  const std::string path = "/v1/jobs";
  // The spooled geometry is released (file removed, bytes uncounted) on every path but a new job.
  std::string input;
  auto discard = [&] {
    std::error_code ec;
    if (input.empty()) return;
    const auto size = std::filesystem::file_size(input, ec);
    if (std::filesystem::remove(input, ec) && size > 0) store_.release(static_cast<int64_t>(size));
  };
  if (request.upload) input = request.upload->path;
  if (auto early = admit(request)) {
    discard();
    std::error_code ec;
    if (!request.body_file.empty()) std::filesystem::remove(request.body_file, ec);
    return *early;
  }
  UploadFailure failure = request.upload_failure;
  StatusOr<UploadInfo> upload = request.upload_error.is_ok() ? take_upload(request, &failure) : StatusOr<UploadInfo>(request.upload_error);
  if (!upload.is_ok()) {
    if (failure == UploadFailure::kNoSpace || failure == UploadFailure::kStoreFull) {
      metrics_.count_event("store_full");
      return insufficient_storage(upload.status().message(), path);
    }
    if (failure == UploadFailure::kIo) return problem(proto::make_problem(500, "io_error", "", upload.status().message(), path));
    return problem(proto::problem_from_status(upload.status(), path));
  }
  input = upload->path;
  StatusOr<proto::JobOptions> options = proto::parse_job_options(query);
  if (!options.is_ok()) {
    discard();
    return problem(proto::problem_from_status(options.status(), path));
  }
  if (!upload->params_json.empty()) {
    options = proto::parse_job_options_json(upload->params_json, *options);
    if (!options.is_ok()) {
      discard();
      return problem(proto::problem_from_status(options.status(), path));
    }
  }
  const std::string key = request.header("idempotency-key");
  if (key.size() > 200) {
    discard();
    return problem(proto::make_problem(400, "invalid_argument", "", "Idempotency-Key longer than 200 characters", path));
  }
  JobService::Submission submission;
  submission.spool_path = input;
  submission.bytes = upload->bytes;
  submission.sha256 = upload->sha256;
  submission.head = std::move(upload->head);
  submission.options = *options;
  submission.idempotency_key = key;
  submission.request_id = request.request_id;
  JobService::SubmitResult s = jobs_.submit(std::move(submission));
  using O = JobService::SubmitOutcome;
  switch (s.outcome) {
    case O::kCreated: {
      HttpResponse r = json_response(202, proto::to_json(s.record));
      r.headers.emplace_back("Location", "/v1/jobs/" + s.record.id);
      r.headers.emplace_back("Retry-After", "1");
      return r;
    }
    case O::kExisting: {
      HttpResponse r = json_response(200, proto::to_json(s.record));
      r.headers.emplace_back("Location", "/v1/jobs/" + s.record.id);
      return r;
    }
    case O::kQueueFull:
    case O::kDraining: {
      auto early = admit(request);
      if (early) return *early;
      HttpResponse r = problem(proto::make_problem(503, "queue_full", "", "the job queue is full; retry later", path));
      r.headers.emplace_back("Retry-After", "5");
      return r;
    }
    case O::kUnavailable: {
      HttpResponse r = problem(proto::make_problem(503, "unavailable", "",
                                                   "the job backend cannot be reached (" + s.status.message() +
                                                       "); nothing was stored, retry later",
                                                   path));
      r.headers.emplace_back("Retry-After", "2");
      return r;
    }
    case O::kKeyConflict:
      return problem(proto::make_problem(422, "idempotency_key_reused", "", s.status.message(), path));
    case O::kRejected:
      if (is_no_space(s.status)) {
        metrics_.count_event("store_full");
        return insufficient_storage(s.status.message(), path);
      }
      return problem(proto::problem_from_status(s.status, path));
  }
  return problem(proto::make_problem(500, "internal", "", "unhandled submit outcome", path));
}

StatusOr<UploadInfo> Router::take_upload(const HttpRequest& request, UploadFailure* failure) const {
  if (request.upload) return *request.upload;
  if (request.body_file.empty()) {
    *failure = UploadFailure::kClient;
    return Status(StatusCode::kInvalidArgument, "upload", "empty body: send a PLY or Draco file");
  }
  // A raw body on disk (the router's tests): through the same sink as the session's uploads.
  UploadSink sink(store_.new_spool_path(), multipart_boundary(request.header("content-type")), &store_);
  Status s = sink.open();
  std::FILE* in = std::fopen(request.body_file.c_str(), "rb");
  std::vector<char> buf(1 << 20);
  size_t n = 0;
  while (s.is_ok() && in && (n = std::fread(buf.data(), 1, buf.size(), in)) > 0) s = sink.write(std::string_view(buf.data(), n));
  if (in) std::fclose(in);
  std::error_code ec;
  std::filesystem::remove(request.body_file, ec);
  StatusOr<UploadInfo> info = s.is_ok() ? sink.finish() : StatusOr<UploadInfo>(s);
  *failure = sink.failure();
  return info;
}

HttpResponse Router::list(const std::map<std::string, std::string>& query, const std::string& path) const {
  std::optional<JobState> state;
  size_t limit = 100;
  std::string after;
  for (const auto& [key, value] : query) {
    if (key == "state") {
      state = proto::parse_job_state(value);
      if (!state) return problem(proto::make_problem(400, "invalid_argument", "", "state: unknown state '" + value + "'", path));
    } else if (key == "limit") {
      auto v = number(value);
      if (!v || *v < 1 || *v > 1000 || *v != std::floor(*v)) {
        return problem(proto::make_problem(400, "invalid_argument", "", "limit: an integer in [1, 1000]", path));
      }
      limit = static_cast<size_t>(*v);
    } else if (key == "after") {
      after = value;
    } else {
      return problem(proto::make_problem(400, "invalid_argument", "", key + ": unknown parameter (state, limit, after)", path));
    }
  }
  JobService::Page page = jobs_.list(state, limit, after);  // (after: any text; a non-id matches nothing)
  json jobs = json::array();
  for (const JobRecord& r : page.jobs) jobs.push_back(proto::to_json(r));
  return json_response(200, {{"jobs", jobs}, {"next_cursor", page.next_cursor.empty() ? json(nullptr) : json(page.next_cursor)}});
}

HttpResponse Router::job_status(const std::string& id) const {
  std::optional<JobRecord> job = jobs_.get(id);
  const std::string path = "/v1/jobs/" + id;
  if (!job) return problem(proto::make_problem(404, "not_found", "", "no job " + id, path));
  HttpResponse r = json_response(200, proto::to_json(*job));
  if (!proto::is_terminal(job->state)) r.headers.emplace_back("Retry-After", "1");
  r.route = "/v1/jobs/{id}";
  return r;
}

HttpResponse Router::get_job(const std::string& id, const std::map<std::string, std::string>& query,
                             const std::string& path) const {
  std::optional<JobRecord> job = jobs_.get(id);
  if (!job) return problem(proto::make_problem(404, "not_found", "", "no job " + id, path));
  auto wait = query.find("wait");
  if (wait != query.end()) {
    auto seconds = number(wait->second);
    if (!seconds || *seconds < 0) {
      return problem(proto::make_problem(400, "invalid_argument", "", "wait: a number of seconds >= 0", path));
    }
    if (*seconds > 0 && !proto::is_terminal(job->state)) {
      HttpResponse r;
      r.kind = HttpResponse::Kind::kLongPoll;
      r.job_id = id;
      r.wait_s = std::min(*seconds, config_.max_wait_s);
      return r;
    }
  }
  return job_status(id);
}

std::string Router::format_event(const JobRecord& record, bool ndjson, bool end) {
  json data{{"id", record.id},
            {"state", proto::job_state_name(record.state)},
            {"stage", record.progress.stage},
            {"fraction", record.progress.fraction},
            {"seq", record.progress.seq}};
  if (end) {
    if (record.error) data["error"] = {{"code", record.error->code}, {"stage", record.error->stage}, {"message", record.error->message}};
    if (record.state == JobState::kSucceeded) {
      data["result"] = "/v1/jobs/" + record.id + "/result";
      data["diagnostics"] = "/v1/jobs/" + record.id + "/diagnostics";
    }
  }
  if (ndjson) {
    data["type"] = end ? "end" : "progress";
    return data.dump() + "\n";
  }
  return "id: " + std::to_string(record.progress.seq) + "\nevent: " + (end ? "end" : "progress") + "\ndata: " + data.dump() +
         "\n\n";
}

std::string Router::format_stop_event(const JobRecord& record, bool ndjson) {
  json data{{"id", record.id},
            {"state", proto::job_state_name(record.state)},
            {"stage", record.progress.stage},
            {"fraction", record.progress.fraction},
            {"seq", record.progress.seq},
            {"reason", "server_stopping"},
            {"message", "the server is shutting down; the job is kept and runs after the next start "
                        "(watch it again then, or on another instance)"}};
  if (ndjson) {
    data["type"] = "end";
    return data.dump() + "\n";
  }
  return "id: " + std::to_string(record.progress.seq) + "\nevent: end\ndata: " + data.dump() + "\n\n";
}

std::string Router::format_heartbeat(bool ndjson) {
  return ndjson ? std::string("{\"type\":\"heartbeat\"}\n") : std::string(": heartbeat\n\n");
}

HttpResponse Router::events(const HttpRequest& request, const std::string& id,
                            const std::map<std::string, std::string>& query, const std::string& path) const {
  if (!jobs_.get(id)) return problem(proto::make_problem(404, "not_found", "", "no job " + id, path));
  HttpResponse r;
  r.kind = HttpResponse::Kind::kEvents;
  r.job_id = id;
  auto format = query.find("format");
  if (format != query.end()) {
    if (format->second != "sse" && format->second != "ndjson") {
      return problem(proto::make_problem(400, "invalid_argument", "", "format: sse or ndjson", path));
    }
    r.ndjson = format->second == "ndjson";
  } else {
    r.ndjson = request.header("accept").find("text/event-stream") == std::string::npos;
  }
  r.headers.emplace_back("Content-Type", r.ndjson ? "application/x-ndjson" : "text/event-stream");
  r.headers.emplace_back("Cache-Control", "no-cache");
  const std::string last = request.header("last-event-id");
  if (!last.empty()) {
    auto v = number(last);
    if (v && *v >= 0) r.last_event_id = static_cast<uint64_t>(*v);
  }
  return r;
}

std::optional<HttpResponse> Router::result_unavailable(const std::optional<JobRecord>& job, const std::string& id,
                                                       const std::string& path) const {
  if (!job) return problem(proto::make_problem(404, "not_found", "", "no job " + id, path));
  if (!proto::is_terminal(job->state)) {
    HttpResponse r = problem(proto::make_problem(409, "not_ready", "",
                                                 "job " + id + " is " + std::string(proto::job_state_name(job->state)) +
                                                     "; poll /v1/jobs/" + id + " or stream its events",
                                                 path));
    r.headers.emplace_back("Retry-After", "1");
    return r;
  }
  if (job->state != JobState::kSucceeded) {
    std::string why = job->error ? job->error->code + ": " + job->error->message : "";
    return problem(proto::make_problem(409, "job_" + std::string(proto::job_state_name(job->state)), "",
                                       "job " + id + " " + std::string(proto::job_state_name(job->state)) +
                                           (why.empty() ? "" : " (" + why + ")"),
                                       path));
  }
  if (job->expired) {
    return problem(proto::make_problem(410, "expired", "",
                                       "the results of job " + id + " expired at " + proto::format_time_ms(job->expires_ms),
                                       path));
  }
  return std::nullopt;
}

HttpResponse Router::result(const HttpRequest& request, const std::string& id,
                            const std::map<std::string, std::string>& query, const std::string& path) const {
  std::optional<JobRecord> job = jobs_.get(id);
  if (auto unavailable = result_unavailable(job, id, path)) return *unavailable;
  proto::MeshFormat format = job->options.format;
  auto fq = query.find("format");
  const std::string accept = request.header("accept");
  if (fq != query.end()) {
    auto f = proto::parse_mesh_format(fq->second);
    if (!f) return problem(proto::make_problem(400, "invalid_argument", "", "format: ply, obj or draco", path));
    format = *f;
  } else if (auto accepted = proto::mesh_format_from_accept(accept)) {
    format = *accepted;
  } else if (!accept.empty() && accept.find("*/*") == std::string::npos && accept.find("application/*") == std::string::npos &&
             accept.find("model/*") == std::string::npos) {
    return problem(proto::make_problem(406, "not_acceptable", "",
                                       "Accept: " + accept + " — results are application/x-ply, model/obj or "
                                       "application/vnd.google.draco (or ask with ?format=)",
                                       path));
  }
  std::string kind = "quads";
  auto mq = query.find("mesh");
  if (mq != query.end()) {
    if (mq->second != "quads" && mq->second != "triangles") {
      return problem(proto::make_problem(400, "invalid_argument", "", "mesh: quads or triangles", path));
    }
    kind = mq->second;
  }
  HttpResponse r;
  r.kind = HttpResponse::Kind::kFile;
  StatusOr<std::string> file = jobs_.result_file(id, kind, format);
  if (!file.is_ok()) {
    if (is_no_space(file.status())) return insufficient_storage(file.status().message(), path);
    const std::string code = file.status().code() == StatusCode::kNotFound ? "store_missing_file" : "internal";
    return problem(proto::make_problem(500, code, "", file.status().message(), path));
  }
  r.file_path = *file;
  r.headers.emplace_back("Content-Type", std::string(proto::mesh_format_media_type(format)));
  r.headers.emplace_back("Content-Disposition", "attachment; filename=\"" + id + "-" + kind + "." +
                                                    std::string(proto::mesh_format_extension(format)) + "\"");
  return r;
}

HttpResponse Router::diagnostics(const std::string& id, const std::string& path) const {
  std::optional<JobRecord> job = jobs_.get(id);
  if (auto unavailable = result_unavailable(job, id, path)) return *unavailable;
  HttpResponse r;
  r.kind = HttpResponse::Kind::kFile;
  r.file_path = store_.diagnostics_path(id);
  std::error_code ec;
  if (!std::filesystem::exists(r.file_path, ec)) {
    return problem(proto::make_problem(500, "store_missing_file", "",
                                       "the stored diagnostics of job " + id + " are missing", path));
  }
  r.headers.emplace_back("Content-Type", std::string(kJson));
  return r;
}

HttpResponse Router::remove(const std::string& id, const std::string& path) const {
  JobRecord record;
  Status error;
  using O = JobService::CancelOutcome;
  switch (jobs_.cancel_or_delete(id, &record, &error)) {
    case O::kStoreError:
      if (is_no_space(error)) return insufficient_storage("the cancellation could not be recorded: " + error.message(), path);
      return problem(proto::make_problem(500, "io_error", "", "the cancellation could not be recorded: " + error.message(), path));
    case O::kNotFound: return problem(proto::make_problem(404, "not_found", "", "no job " + id, path));
    case O::kCancelled: return json_response(200, proto::to_json(record));
    case O::kCancelRequested: {
      HttpResponse r = json_response(202, proto::to_json(record));
      r.headers.emplace_back("Retry-After", "1");
      return r;
    }
    case O::kDeleted: {
      HttpResponse r;
      r.status = 204;
      return r;
    }
  }
  return problem(proto::make_problem(500, "internal", "", "unhandled cancel outcome", path));
}

}  // namespace quadcloud::server
