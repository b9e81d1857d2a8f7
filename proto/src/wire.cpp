#include "quadcloud/proto/wire.h"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <ctime>

namespace quadcloud::proto {
namespace {

using nlohmann::json;

Status invalid(std::string key, std::string message) {
  return Status(StatusCode::kInvalidArgument, "options", key + ": " + message);
}

std::optional<double> to_double(std::string_view text) {
  if (text.empty()) return std::nullopt;
  double v = 0;
  auto [ptr, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc() || ptr != text.data() + text.size() || !std::isfinite(v)) return std::nullopt;
  return v;
}

std::optional<int64_t> to_int(std::string_view text) {
  if (text.empty()) return std::nullopt;
  int64_t v = 0;
  auto [ptr, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc() || ptr != text.data() + text.size()) return std::nullopt;
  return v;
}

std::optional<bool> to_bool(std::string_view text) {
  if (text == "true" || text == "1" || text == "yes" || text.empty()) return true;
  if (text == "false" || text == "0" || text == "no") return false;
  return std::nullopt;
}

std::string_view title_for(int status) {
  switch (status) {
    case 400: return "Bad Request";
    case 404: return "Not Found";
    case 405: return "Method Not Allowed";
    case 408: return "Request Timeout";
    case 409: return "Conflict";
    case 410: return "Gone";
    case 413: return "Content Too Large";
    case 415: return "Unsupported Media Type";
    case 422: return "Unprocessable Content";
    case 431: return "Request Header Fields Too Large";
    case 500: return "Internal Server Error";
    case 503: return "Service Unavailable";
    case 504: return "Gateway Timeout";
    default: return "Error";
  }
}

}  // namespace

std::string_view job_state_name(JobState state) {
  switch (state) {
    case JobState::kQueued: return "queued";
    case JobState::kRunning: return "running";
    case JobState::kSucceeded: return "succeeded";
    case JobState::kFailed: return "failed";
    case JobState::kCancelled: return "cancelled";
  }
  return "failed";
}

std::optional<JobState> parse_job_state(std::string_view name) {
  for (JobState s : {JobState::kQueued, JobState::kRunning, JobState::kSucceeded, JobState::kFailed,
                     JobState::kCancelled}) {
    if (job_state_name(s) == name) return s;
  }
  return std::nullopt;
}

bool is_terminal(JobState state) {
  return state == JobState::kSucceeded || state == JobState::kFailed || state == JobState::kCancelled;
}

bool is_job_id(std::string_view id) {
  if (id.size() != 25 || id[0] != 'j') return false;
  for (char c : id.substr(1)) {
    if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) return false;
  }
  return true;
}

std::string_view mesh_format_name(MeshFormat format) {
  switch (format) {
    case MeshFormat::kPly: return "ply";
    case MeshFormat::kObj: return "obj";
    case MeshFormat::kDraco: return "draco";
  }
  return "ply";
}

std::string_view mesh_format_extension(MeshFormat format) {
  return format == MeshFormat::kDraco ? "drc" : mesh_format_name(format);
}

std::string_view mesh_format_media_type(MeshFormat format) {
  switch (format) {
    case MeshFormat::kPly: return "application/x-ply";
    case MeshFormat::kObj: return "model/obj";
    case MeshFormat::kDraco: return "application/vnd.google.draco";
  }
  return "application/octet-stream";
}

std::optional<MeshFormat> parse_mesh_format(std::string_view name) {
  if (name == "ply") return MeshFormat::kPly;
  if (name == "obj") return MeshFormat::kObj;
  if (name == "draco" || name == "drc") return MeshFormat::kDraco;
  return std::nullopt;
}

std::optional<MeshFormat> mesh_format_from_accept(std::string_view accept) {
  while (!accept.empty()) {
    size_t comma = accept.find(',');
    std::string_view item = accept.substr(0, comma);
    item = item.substr(0, item.find(';'));
    while (!item.empty() && item.front() == ' ') item.remove_prefix(1);
    while (!item.empty() && item.back() == ' ') item.remove_suffix(1);
    for (MeshFormat f : {MeshFormat::kPly, MeshFormat::kObj, MeshFormat::kDraco}) {
      if (item == mesh_format_media_type(f)) return f;
    }
    if (item == "text/plain" || item == "model/x-ply") return MeshFormat::kPly;
    if (comma == std::string_view::npos) break;
    accept.remove_prefix(comma + 1);
  }
  return std::nullopt;
}

QuadrangulateOptions JobOptions::to_engine() const {
  QuadrangulateOptions o;
  o.target_edge_length = target_edge_length;
  o.target_faces = target_faces;
  o.pure_quad = pure_quad;
  o.alignment = alignment;
  o.uniform_size = uniform_size;
  o.conformal_scale = conformal_scale;
  o.graded_refinement = graded_refinement;
  o.register_scans = register_scans;
  // No thread policy here: the server decides how many threads a job gets (--threads-per-job).
  return o;
}

Status apply_job_option(JobOptions& options, std::string_view key, std::string_view value) {
  const std::string k(key);
  const auto set_flag = [&](bool& out) {
    auto v = to_bool(value);
    if (!v) return invalid(k, "must be true or false, got '" + std::string(value) + "'");
    out = *v;
    return Status::ok();
  };
  // `range` as the message shows it: "[lo, hi]".
  const auto set_number_in = [&](double& out, double lo, double hi, const char* range) {
    auto v = to_double(value);
    if (!v || *v < lo || *v > hi) return invalid(k, std::string("must be a number in ") + range + ", got '" + std::string(value) + "'");
    out = *v;
    return Status::ok();
  };
  if (key == "target_edge_length") {
    auto v = to_double(value);
    if (!v || *v < 0) return invalid(k, "must be a finite number >= 0, got '" + std::string(value) + "'");
    options.target_edge_length = *v;
  } else if (key == "target_faces") {
    auto v = to_int(value);
    if (!v || *v < 10 || *v > 2'000'000) {
      return invalid(k, "must be an integer in [10, 2000000], got '" + std::string(value) + "'");
    }
    options.target_faces = static_cast<int>(*v);
  } else if (key == "pure_quad") {
    return set_flag(options.pure_quad);
  } else if (key == "uniform_size") {
    return set_flag(options.uniform_size);
  } else if (key == "alignment") {
    return set_number_in(options.alignment, 0, 10, "[0, 10]");
  } else if (key == "graded_refinement") {
    return set_flag(options.graded_refinement);
  } else if (key == "register_scans") {
    return set_flag(options.register_scans);
  } else if (key == "conformal_scale") {
    return set_number_in(options.conformal_scale, 0, 1, "[0, 1]");
  } else if (key == "format") {
    auto v = parse_mesh_format(value);
    if (!v) return invalid(k, "must be ply, obj or draco, got '" + std::string(value) + "'");
    options.format = *v;
  } else {
    return invalid(k, "unknown option (known: target_edge_length, target_faces, pure_quad, uniform_size, graded_refinement, register_scans, alignment, conformal_scale, format)");
  }
  return Status::ok();
}

StatusOr<JobOptions> parse_job_options(const std::map<std::string, std::string>& query) {
  JobOptions options;
  for (const auto& [key, value] : query) {
    QC_RETURN_IF_ERROR(apply_job_option(options, key, value));
  }
  return options;
}

StatusOr<JobOptions> parse_job_options_json(std::string_view json_text, JobOptions base) {
  json doc = json::parse(json_text, nullptr, /*allow_exceptions=*/false);
  if (doc.is_discarded() || !doc.is_object()) {
    return Status(StatusCode::kInvalidArgument, "options", "params: not a JSON object");
  }
  for (const auto& [key, value] : doc.items()) {
    std::string text;
    if (value.is_string()) {
      text = value.get<std::string>();
    } else if (value.is_boolean() || value.is_number()) {
      text = value.dump();
    } else {
      return invalid(key, "must be a string, number or boolean");
    }
    QC_RETURN_IF_ERROR(apply_job_option(base, key, text));
  }
  return base;
}

json to_json(const JobOptions& o) {
  return json{{"target_edge_length", o.target_edge_length},
              {"target_faces", o.target_faces},
              {"pure_quad", o.pure_quad},
              {"uniform_size", o.uniform_size},
              {"alignment", o.alignment},
              {"conformal_scale", o.conformal_scale},
              {"graded_refinement", o.graded_refinement},
              {"register_scans", o.register_scans},
              {"format", mesh_format_name(o.format)}};
}

std::string format_time_ms(int64_t unix_ms) {
  std::time_t secs = static_cast<std::time_t>(unix_ms / 1000);
  std::tm tm{};
  gmtime_r(&secs, &tm);
  char buf[64];
  std::snprintf(buf, sizeof buf, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900, tm.tm_mon + 1,
                tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, static_cast<int>(unix_ms % 1000));
  return buf;
}

std::optional<int64_t> parse_time_ms(std::string_view text) {
  std::tm tm{};
  int ms = 0;
  std::string s(text);
  if (std::sscanf(s.c_str(), "%4d-%2d-%2dT%2d:%2d:%2d.%3dZ", &tm.tm_year, &tm.tm_mon, &tm.tm_mday, &tm.tm_hour,
                  &tm.tm_min, &tm.tm_sec, &ms) != 7) {
    return std::nullopt;
  }
  tm.tm_year -= 1900;
  tm.tm_mon -= 1;
  return static_cast<int64_t>(timegm(&tm)) * 1000 + ms;
}

json to_json(const JobRecord& r, bool with_links) {
  json j{{"id", r.id},
         {"state", job_state_name(r.state)},
         {"options", to_json(r.options)},
         {"created_at", format_time_ms(r.created_ms)},
         {"progress", {{"stage", r.progress.stage}, {"fraction", r.progress.fraction}, {"seq", r.progress.seq}}},
         {"input", {{"format", r.input_format}, {"bytes", r.input_bytes}, {"sha256", r.input_sha256}}},
         {"attempts", r.attempts},
         {"expired", r.expired}};
  if (r.started_ms) j["started_at"] = format_time_ms(r.started_ms);
  if (r.finished_ms) {
    j["finished_at"] = format_time_ms(r.finished_ms);
    if (r.started_ms) j["run_seconds"] = static_cast<double>(r.finished_ms - r.started_ms) / 1000.0;
  }
  if (r.expires_ms) j["expires_at"] = format_time_ms(r.expires_ms);
  if (r.error) j["error"] = {{"code", r.error->code}, {"stage", r.error->stage}, {"message", r.error->message}};
  if (!r.idempotency_key.empty()) j["idempotency_key"] = r.idempotency_key;
  if (!r.request_hash.empty()) j["request_hash"] = r.request_hash;
  if (with_links) {
    const std::string self = "/v1/jobs/" + r.id;
    j["links"] = {{"self", self},
                  {"events", self + "/events"},
                  {"result", self + "/result"},
                  {"diagnostics", self + "/diagnostics"}};
  }
  return j;
}

StatusOr<JobRecord> job_record_from_json(const json& j) {
  auto bad = [](std::string what) { return Status(StatusCode::kParseError, "job_record", what); };
  if (!j.is_object()) return bad("not an object");
  try {
    JobRecord r;
    r.id = j.at("id").get<std::string>();
    auto state = parse_job_state(j.at("state").get<std::string>());
    if (!state) return bad("unknown state");
    r.state = *state;
    if (j.contains("options")) {
      json options = j.at("options");
      if (options.is_object()) options.erase("seed");  // records written before `seed` was removed
      auto opts = parse_job_options_json(options.dump(), JobOptions{});
      if (!opts.is_ok()) return opts.status();
      r.options = *opts;
    }
    auto time_of = [&](const char* key) -> int64_t {
      if (!j.contains(key)) return 0;
      return parse_time_ms(j.at(key).get<std::string>()).value_or(0);
    };
    r.created_ms = time_of("created_at");
    r.started_ms = time_of("started_at");
    r.finished_ms = time_of("finished_at");
    r.expires_ms = time_of("expires_at");
    r.expired = j.value("expired", false);
    if (j.contains("progress")) {
      const json& p = j.at("progress");
      r.progress.stage = p.value("stage", "");
      r.progress.fraction = p.value("fraction", 0.0);
      r.progress.seq = p.value("seq", uint64_t{0});
    }
    if (j.contains("error")) {
      const json& e = j.at("error");
      r.error = JobError{e.value("code", ""), e.value("stage", ""), e.value("message", "")};
    }
    if (j.contains("input")) {
      const json& in = j.at("input");
      r.input_format = in.value("format", "");
      r.input_bytes = in.value("bytes", int64_t{0});
      r.input_sha256 = in.value("sha256", "");
    }
    r.idempotency_key = j.value("idempotency_key", "");
    r.request_hash = j.value("request_hash", "");
    r.attempts = j.value("attempts", 0);
    return r;
  } catch (const json::exception& e) {
    return bad(e.what());
  }
}

json to_json(const Problem& p) {
  json j{{"type", p.type}, {"title", p.title}, {"status", p.status}, {"detail", p.detail}, {"instance", p.instance}};
  if (p.code) j["code"] = *p.code;
  return j;
}

StatusOr<Problem> problem_from_json(std::string_view text) {
  json j = json::parse(text, nullptr, false);
  if (j.is_discarded() || !j.is_object()) return Status(StatusCode::kParseError, "problem", "not a JSON object");
  Problem p;
  p.type = j.value("type", "about:blank");
  p.title = j.value("title", "");
  p.status = j.value("status", 0);
  p.detail = j.value("detail", "");
  p.instance = j.value("instance", "");
  if (j.contains("code") && j["code"].is_string()) p.code = j["code"].get<std::string>();
  return p;
}

int http_status_for(StatusCode code) {
  switch (code) {
    case StatusCode::kOk: return 200;
    case StatusCode::kInvalidArgument: return 400;
    case StatusCode::kParseError: return 400;
    case StatusCode::kUnsupported: return 415;
    case StatusCode::kTooLarge: return 413;
    case StatusCode::kDegenerateInput: return 422;
    case StatusCode::kCancelled: return 409;
    case StatusCode::kDeadlineExceeded: return 504;
    case StatusCode::kNotFound: return 404;
    case StatusCode::kIoError: return 500;
    case StatusCode::kInternal: return 500;
  }
  return 500;
}

Problem make_problem(int http_status, std::string code, std::string title, std::string detail,
                     std::string instance) {
  Problem p;
  p.type = "https://quadcloud.dev/problems/" + code;
  p.title = title.empty() ? std::string(title_for(http_status)) : std::move(title);
  p.status = http_status;
  p.detail = std::move(detail);
  p.instance = std::move(instance);
  p.code = std::move(code);
  return p;
}

Problem problem_from_status(const Status& status, std::string instance) {
  const int http = http_status_for(status.code());
  return make_problem(http, std::string(status_code_name(status.code())), std::string(title_for(http)),
                      status.to_string(), std::move(instance));
}

namespace {

json metrics_to_json(const MeshMetrics& m) {
  json hist = json::object();
  for (const auto& [degree, count] : m.face_degree_histogram) hist[std::to_string(degree)] = count;
  const TopologyReport& t = m.topology;
  json j{{"topology",
          {{"vertices", t.vertices},
           {"unreferenced_vertices", t.unreferenced_vertices},
           {"edges", t.edges},
           {"faces", t.faces},
           {"boundary_edges", t.boundary_edges},
           {"nonmanifold_edges", t.nonmanifold_edges},
           {"nonmanifold_vertices", t.nonmanifold_vertices},
           {"degenerate_faces", t.degenerate_faces},
           {"boundary_loops", t.boundary_loops},
           {"components", t.components},
           {"euler", t.euler},
           {"genus", t.genus},
           {"consistently_oriented", t.consistently_oriented}}},
         {"face_degree_histogram", hist},
         {"quad_fraction", m.quad_fraction},
         {"irregular_vertices", m.irregular_vertices},
         {"valence_defect_sum", m.valence_defect_sum},
         {"angle_rms_deviation_deg", m.angle_rms_deviation_deg},
         {"angle_min_deg", m.angle_min_deg},
         {"angle_max_deg", m.angle_max_deg},
         {"scaled_jacobian_mean", m.scaled_jacobian_mean},
         {"scaled_jacobian_min", m.scaled_jacobian_min},
         {"scaled_jacobian_below_half", m.scaled_jacobian_below_half},
         {"edge_length_mean", m.edge_length_mean},
         {"edge_length_cv", m.edge_length_cv}};
  auto opt = [&](const char* key, const std::optional<double>& v) {
    j[key] = v ? json(*v) : json(nullptr);
  };
  opt("points_to_mesh_rms", m.points_to_mesh_rms);
  opt("points_to_mesh_max", m.points_to_mesh_max);
  opt("mesh_to_points_rms", m.mesh_to_points_rms);
  opt("mesh_to_points_max", m.mesh_to_points_max);
  return j;
}

}  // namespace

json diagnostics_to_json(const Diagnostics& d) {
  json timings = json::array();
  double total = 0;
  for (const StageTiming& t : d.timings) {
    timings.push_back({{"stage", t.stage}, {"seconds", t.seconds}});
    total += t.seconds;
  }
  if (d.total_seconds > 0) total = d.total_seconds;  // stages may overlap: their sum overstates the run
  return json{{"cleaning",
               {{"points_in", d.cleaning.points_in},
                {"non_finite_dropped", d.cleaning.non_finite_dropped},
                {"duplicates_merged", d.cleaning.duplicates_merged},
                {"points_out", d.cleaning.points_out}}},
              {"timings", timings},
              {"total_seconds", total},
              {"warnings", d.warnings},
              {"counts", d.counts},
              {"quad_metrics", metrics_to_json(d.quad_metrics)},
              {"triangle_metrics", metrics_to_json(d.triangle_metrics)}};
}

}  // namespace quadcloud::proto
