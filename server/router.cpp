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
  r.body = body.dump(2) + "\n";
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

std::string percent_decode(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (size_t i = 0; i < text.size(); ++i) {
    char c = text[i];
    if (c == '+') {
      out += ' ';
    } else if (c == '%' && i + 2 < text.size() &&
               std::isxdigit(static_cast<unsigned char>(text[i + 1])) &&
               std::isxdigit(static_cast<unsigned char>(text[i + 2]))) {
      out += static_cast<char>(std::stoi(std::string(text.substr(i + 1, 2)), nullptr, 16));
      i += 2;
    } else {
      out += c;
    }
  }
  return out;
}

std::pair<std::string, std::map<std::string, std::string>> split_target(std::string_view target) {
  std::map<std::string, std::string> query;
  size_t q = target.find('?');
  std::string path = percent_decode(target.substr(0, q));
  if (q != std::string_view::npos) {
    std::string_view rest = target.substr(q + 1);
    while (!rest.empty()) {
      size_t amp = rest.find('&');
      std::string_view item = rest.substr(0, amp);
      if (!item.empty()) {
        size_t eq = item.find('=');
        query[percent_decode(item.substr(0, eq))] = eq == std::string_view::npos ? "" : percent_decode(item.substr(eq + 1));
      }
      if (amp == std::string_view::npos) break;
      rest.remove_prefix(amp + 1);
    }
  }
  return {path, query};
}

Router::Router(JobManager& jobs, JobStore& store, Metrics& metrics, const ServerConfig& config)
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
  r.body = proto::to_json(p).dump(2) + "\n";
  return r;
}

std::optional<HttpResponse> Router::admit(const HttpRequest& request) const {
  auto [path, query] = split_target(request.target);
  if (request.method != "POST" || path != "/v1/jobs") return std::nullopt;
  if (jobs_.draining()) {
    HttpResponse r = problem(proto::make_problem(503, "draining", "", "the server is shutting down; retry on another instance", path));
    r.headers.emplace_back("Retry-After", "10");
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
  return std::nullopt;
}

HttpResponse Router::handle(const HttpRequest& request) const {
  auto [path, query] = split_target(request.target);
  if (auto page = static_files_->handle(request, path)) return *page;  // the web page (static_files.h)
  std::string id;
  const std::string route = match_route(path, &id);
  HttpResponse r;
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
    if (info.method == request.method) method_ok = true;
  }
  if (!method_ok) {
    r = problem(proto::make_problem(405, "method_not_allowed", "", request.method + " is not allowed on " + route, path));
    r.headers.emplace_back("Allow", allow);
    r.route = route;
    return r;
  }
  if (!id.empty() && !valid_job_id(id)) {
    r = problem(proto::make_problem(404, "not_found", "", "no job " + id, path));
  } else if (route == "/v1/jobs") {
    r = request.method == "POST" ? submit(request, query) : list(query, path);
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
    } else {
      r = json_response(200, {{"status", "ready"}, {"queue_depth", jobs_.queue_depth()}, {"jobs_running", jobs_.running()}});
    }
  } else if (route == "/metrics") {
    r.status = 200;
    r.headers.emplace_back("Content-Type", "text/plain; version=0.0.4; charset=utf-8");
    r.body = metrics_.render(jobs_.queue_depth(), jobs_.running());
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
  auto discard = [&](const std::string& file) {
    std::error_code ec;
    if (!file.empty()) std::filesystem::remove(file, ec);
  };
  if (auto early = admit(request)) {
    discard(request.body_file);
    return *early;
  }
  StatusOr<proto::JobOptions> options = proto::parse_job_options(query);
  if (!options.is_ok()) {
    discard(request.body_file);
    return problem(proto::problem_from_status(options.status(), path));
  }
  std::string input = request.body_file;
  if (input.empty()) {
    return problem(proto::make_problem(400, "invalid_argument", "", "empty body: send a PLY or Draco file", path));
  }
  if (auto boundary = multipart_boundary(request.header("content-type"))) {
    input = store_.new_spool_path();
    StatusOr<MultipartUpload> parts = extract_multipart(request.body_file, *boundary, input);
    discard(request.body_file);
    if (!parts.is_ok()) {
      discard(input);
      return problem(proto::problem_from_status(parts.status(), path));
    }
    if (!parts->params_json.empty()) {
      options = proto::parse_job_options_json(parts->params_json, *options);
      if (!options.is_ok()) {
        discard(input);
        return problem(proto::problem_from_status(options.status(), path));
      }
    }
  }
  const std::string key = request.header("idempotency-key");
  if (key.size() > 200) {
    discard(input);
    return problem(proto::make_problem(400, "invalid_argument", "", "Idempotency-Key longer than 200 characters", path));
  }
  JobManager::SubmitResult s = jobs_.submit({input, *options, key, request.request_id});
  using O = JobManager::SubmitOutcome;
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
    case O::kKeyConflict:
      return problem(proto::make_problem(422, "idempotency_key_reused", "", s.status.message(), path));
    case O::kRejected:
      return problem(proto::problem_from_status(s.status, path));
  }
  return problem(proto::make_problem(500, "internal", "", "unhandled submit outcome", path));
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
  JobManager::Page page = jobs_.list(state, limit, after);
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
  if (fq != query.end()) {
    auto f = proto::parse_mesh_format(fq->second);
    if (!f) return problem(proto::make_problem(400, "invalid_argument", "", "format: ply, obj or draco", path));
    format = *f;
  } else if (auto accepted = proto::mesh_format_from_accept(request.header("accept"))) {
    format = *accepted;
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
  r.file_path = store_.result_path(id, kind, format);
  std::error_code ec;
  if (!std::filesystem::exists(r.file_path, ec)) {
    return problem(proto::make_problem(500, "internal", "", "result file missing for job " + id, path));
  }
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
  r.headers.emplace_back("Content-Type", std::string(kJson));
  return r;
}

HttpResponse Router::remove(const std::string& id, const std::string& path) const {
  JobRecord record;
  using O = JobManager::CancelOutcome;
  switch (jobs_.cancel_or_delete(id, &record)) {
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
