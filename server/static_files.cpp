#include "static_files.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

#include "quadcloud/engine/io.h"
#include "quadcloud/engine/stream.h"
#include "digest.h"

namespace quadcloud::server {
namespace {

namespace fs = std::filesystem;

constexpr int64_t kMaxPreviewPoints = 5'000'000;
constexpr uintmax_t kMaxHtmlBytes = 1 << 20;

std::string executable_dir() {
  std::error_code ec;
  fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  return ec ? std::string() : exe.parent_path().string();
}

bool has_index(const fs::path& dir) {
  std::error_code ec;
  return fs::is_regular_file(dir / "index.html", ec);
}

std::string_view content_type(std::string_view ext) {
  static const std::array<std::pair<std::string_view, std::string_view>, 12> kTypes = {{
      {".html", "text/html; charset=utf-8"},
      {".js", "text/javascript; charset=utf-8"},
      {".mjs", "text/javascript; charset=utf-8"},
      {".css", "text/css; charset=utf-8"},
      {".json", "application/json"},
      {".wasm", "application/wasm"},
      {".svg", "image/svg+xml"},
      {".png", "image/png"},
      {".ico", "image/x-icon"},
      {".txt", "text/plain; charset=utf-8"},
      {".md", "text/plain; charset=utf-8"},
      {".map", "application/json"},
  }};
  for (const auto& [e, type] : kTypes) {
    if (e == ext) return type;
  }
  return "";
}

// Base64 of the bytes a lowercase hex string spells.
std::string hex_to_base64(const std::string& hex) {
  std::string bytes;
  for (size_t i = 0; i + 1 < hex.size(); i += 2) {
    bytes += static_cast<char>(std::stoi(hex.substr(i, 2), nullptr, 16));
  }
  static constexpr char kAlphabet[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  size_t i = 0;
  for (; i + 2 < bytes.size(); i += 3) {
    const uint32_t v = (static_cast<uint8_t>(bytes[i]) << 16) | (static_cast<uint8_t>(bytes[i + 1]) << 8) |
                       static_cast<uint8_t>(bytes[i + 2]);
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += kAlphabet[(v >> 6) & 63];
    out += kAlphabet[v & 63];
  }
  if (i < bytes.size()) {
    uint32_t v = static_cast<uint8_t>(bytes[i]) << 16;
    if (i + 1 < bytes.size()) v |= static_cast<uint8_t>(bytes[i + 1]) << 8;
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += i + 1 < bytes.size() ? kAlphabet[(v >> 6) & 63] : '=';
    out += '=';
  }
  return out;
}

// 'sha256-...' sources for every inline <script> of an HTML page (the import map), space separated.
std::string inline_script_hashes(const std::string& html) {
  std::string sources;
  size_t at = 0;
  for (;;) {
    size_t open = html.find("<script", at);
    if (open == std::string::npos) break;
    size_t close_tag = html.find('>', open);
    if (close_tag == std::string::npos) break;
    const std::string tag = html.substr(open, close_tag - open);
    size_t end = html.find("</script>", close_tag);
    if (end == std::string::npos) break;
    if (tag.find(" src=") == std::string::npos) {
      Sha256Stream h;
      h.update(std::string_view(html).substr(close_tag + 1, end - close_tag - 1));
      sources += " 'sha256-" + hex_to_base64(h.hex_digest()) + "'";
    }
    at = end + 9;
  }
  return sources;
}

std::string etag_of(const struct stat& st) {
  std::ostringstream s;
  s << '"' << std::hex << st.st_size << '-' << st.st_mtim.tv_sec << '-' << st.st_mtim.tv_nsec << '"';
  return s.str();
}

void add_page_headers(HttpResponse& r) {
  r.headers.emplace_back("X-Content-Type-Options", "nosniff");
  r.headers.emplace_back("Referrer-Policy", "no-referrer");
}

HttpResponse problem_at(int status, const std::string& code, const std::string& detail, const std::string& path) {
  return Router::problem(proto::make_problem(status, code, "", detail, path));
}

std::optional<double> number(std::string_view text) {
  double v = 0;
  auto [ptr, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc() || ptr != text.data() + text.size() || !std::isfinite(v)) return std::nullopt;
  return v;
}

}  // namespace

std::string resolve_web_dir(const std::string& configured) {
  if (!configured.empty()) return configured;
  const std::string exe_dir = executable_dir();
  if (exe_dir.empty()) return "";
  const fs::path candidate = fs::path(exe_dir) / ".." / "share" / "quadcloud" / "web";
  if (!has_index(candidate)) return "";
  std::error_code ec;
  fs::path canonical = fs::canonical(candidate, ec);
  return ec ? candidate.string() : canonical.string();
}

std::string page_security_policy(const std::string& inline_script_hashes) {
  // 'wasm-unsafe-eval' lets the Draco decoder compile its WebAssembly (it evaluates no script);
  // blob: workers are the ones DRACOLoader builds in the page from the decoder it fetched here.
  return "default-src 'none'; script-src 'self' 'wasm-unsafe-eval'" + inline_script_hashes +
         "; worker-src 'self' blob:; connect-src 'self'; img-src 'self'; style-src 'self'; font-src 'self'; "
         "manifest-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";
}

StaticFiles::StaticFiles(const std::string& configured_web_dir) : web_dir_(resolve_web_dir(configured_web_dir)) {}

std::optional<HttpResponse> StaticFiles::handle(const HttpRequest& request, const std::string& path) const {
  std::string relative;
  std::string route;
  if (path == "/" || path == "/index.html") {
    relative = "index.html";
    route = "/";
  } else if (path.rfind("/jobs/", 0) == 0) {
    relative = "index.html";
    route = "/jobs/{id}";
  } else if (path.rfind("/app/", 0) == 0 || path.rfind("/vendor/", 0) == 0) {
    relative = path.substr(1);
    route = path.rfind("/app/", 0) == 0 ? "/app/*" : "/vendor/*";
  } else {
    return std::nullopt;
  }
  HttpResponse r;
  if (request.method != "GET") {
    r = problem_at(405, "method_not_allowed", request.method + " is not allowed on " + route, path);
    r.headers.emplace_back("Allow", "GET");
  } else if (web_dir_.empty()) {
    r = problem_at(404, "not_found",
                   "the web page is not installed: build it (scripts/setup.sh) or pass --web-dir / QUADCLOUD_WEB_DIR",
                   path);
  } else {
    r = serve(request, relative, path);
  }
  r.route = route;
  return r;
}

HttpResponse StaticFiles::serve(const HttpRequest& request, const std::string& relative, const std::string& path) const {
  // No "..", no hidden files, no empty segments: the path stays inside the web directory.
  std::string_view rest = relative;
  while (!rest.empty()) {
    const size_t slash = rest.find('/');
    const std::string_view segment = rest.substr(0, slash);
    if (segment.empty() || segment.front() == '.' || segment.find('\\') != std::string_view::npos ||
        segment.find('\0') != std::string_view::npos) {
      return problem_at(404, "not_found", "no such file: " + path, path);
    }
    if (slash == std::string_view::npos) break;
    rest.remove_prefix(slash + 1);
  }
  const fs::path file = fs::path(web_dir_) / relative;
  const std::string_view type = content_type(file.extension().string());
  struct stat st {};
  if (type.empty() || ::stat(file.c_str(), &st) != 0 || !S_ISREG(st.st_mode)) {
    return problem_at(404, "not_found", "no such file: " + path, path);
  }
  HttpResponse r;
  r.status = 200;
  r.headers.emplace_back("Content-Type", std::string(type));
  add_page_headers(r);
  const bool immutable = relative.rfind("vendor/", 0) == 0;
  const std::string etag = etag_of(st);
  r.headers.emplace_back("Cache-Control", immutable ? "public, max-age=31536000, immutable" : "no-cache");
  r.headers.emplace_back("ETag", etag);
  if (file.extension() == ".html") {
    if (static_cast<uintmax_t>(st.st_size) > kMaxHtmlBytes) return problem_at(500, "internal", "page too large", path);
    std::ifstream in(file, std::ios::binary);
    std::string html((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    r.headers.emplace_back("Content-Security-Policy", page_security_policy(inline_script_hashes(html)));
    r.body = std::move(html);
  } else {
    r.kind = HttpResponse::Kind::kFile;
    r.file_path = file.string();
  }
  const std::string if_none_match = request.header("if-none-match");
  if (!if_none_match.empty() && if_none_match.find(etag) != std::string::npos) {
    r.kind = HttpResponse::Kind::kBody;
    r.status = 304;
    r.body.clear();
    r.file_path.clear();
  }
  return r;
}

HttpResponse limits_response(const ServerConfig& config) {
  HttpResponse r;
  r.status = 200;
  r.headers.emplace_back("Content-Type", "application/json");
  r.headers.emplace_back("Cache-Control", "no-cache");
  const nlohmann::json body{{"max_upload_bytes", config.max_upload_bytes},
                            {"max_points", config.max_points},
                            {"queue_length", config.queue_length},
                            {"job_deadline_s", config.job_deadline_s},
                            {"retention_s", config.retention_s},
                            {"input_formats", {"ply", "draco", "las", "pcd", "ptx", "e57"}},
                            {"result_formats", {"ply", "obj", "draco"}}};
  r.body = body.dump(2) + "\n";
  return r;
}

StatusOr<std::vector<uint8_t>> encode_input_preview(const PointCloud& cloud, int64_t max_points) {
  const std::vector<Vec3>& all = cloud.positions;
  const size_t n = all.size();
  if (n == 0) return Status(StatusCode::kParseError, "preview", "the input has no points");
  const size_t keep = std::min<size_t>(n, static_cast<size_t>(max_points));
  PointCloud sample;
  sample.positions.reserve(keep);
  // An even, deterministic subsample: point floor(i * n / keep) for i < keep.
  for (size_t i = 0; i < keep; ++i) {
    sample.positions.push_back(all[static_cast<size_t>((static_cast<unsigned __int128>(i) * n) / keep)]);
  }
  WriteOptions options;
  options.draco_position_bits = 14;
  return encode_point_cloud(sample, FileFormat::kDraco, options);
}

namespace {

constexpr int64_t kWholePreviewPoints = 8'000'000;  // inputs of more points are sampled as they stream

StatusOr<std::vector<uint8_t>> encode_input_file_preview(const std::string& input_path, int64_t max_points,
                                                         int64_t reader_max_points) {
  ReadLimits limits;  // a whole read within the reader's default, as a job's
  limits.max_points = std::min(reader_max_points, limits.max_points);
  if (StatusOr<int64_t> estimate = estimate_point_count(input_path); estimate.is_ok() && *estimate > kWholePreviewPoints) {
    // A large upload is not held whole for its preview: a uniform sample of it, streamed.
    StreamOptions options;
    options.max_points = 1000;  // the thinned cloud is not used
    options.probes = max_points;
    options.limits = limits;
    QC_ASSIGN_OR_RETURN(StreamedCloud streamed, stream_point_cloud_file(input_path, options));
    PointCloud sample;
    sample.positions = std::move(streamed.summary.probes);
    return encode_input_preview(sample, max_points);
  }
  QC_ASSIGN_OR_RETURN(LoadedCloud loaded, read_point_cloud_file(input_path, limits));
  return encode_input_preview(loaded.cloud, max_points);
}

std::string input_preview_path(const JobStore& store, const std::string& id) {
  return store.cache_path(id, "input-preview.drc");
}

}  // namespace

Status write_input_preview(JobStore& store, const std::string& id, const std::vector<uint8_t>& bytes) {
  const std::string preview = input_preview_path(store, id);
  std::error_code ec;
  fs::create_directories(fs::path(preview).parent_path(), ec);
  if (!store.try_charge(static_cast<int64_t>(bytes.size()))) {
    return Status(StatusCode::kIoError, "preview", "the job store is full (--max-store-bytes)");
  }
  store.release(static_cast<int64_t>(bytes.size()));
  QC_RETURN_IF_ERROR(write_file_durably(preview, std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size())));
  store.account_file(preview);
  return Status::ok();
}

HttpResponse input_preview(const JobService& jobs, JobStore& store, const ServerConfig& config,
                           const std::string& id, const std::map<std::string, std::string>& query,
                           const std::string& path) {
  int64_t max_points = kDefaultPreviewPoints;
  for (const auto& [key, value] : query) {
    if (key != "max_points") {
      return problem_at(400, "invalid_argument", key + ": unknown parameter (max_points)", path);
    }
    auto v = number(value);
    if (!v || *v < 1 || *v > static_cast<double>(kMaxPreviewPoints) || *v != std::floor(*v)) {
      return problem_at(400, "invalid_argument",
                        "max_points: an integer in [1, " + std::to_string(kMaxPreviewPoints) + "]", path);
    }
    max_points = static_cast<int64_t>(*v);
  }
  if (!jobs.get(id)) return problem_at(404, "not_found", "no job " + id, path);
  const std::string preview = input_preview_path(store, id);
  std::error_code ec;
  const bool have_input = fs::exists(store.input_path(id), ec);
  if (max_points != kDefaultPreviewPoints && have_input) {
    // Another size: made for this request only (one cached file per job keeps the store bounded).
    StatusOr<std::vector<uint8_t>> bytes = encode_input_file_preview(store.input_path(id), max_points, config.max_points);
    if (!bytes.is_ok()) {
      return problem_at(422, "unreadable_input", "the input of job " + id + " cannot be read: " + bytes.status().message(), path);
    }
    HttpResponse r;
    r.status = 200;
    r.body.assign(reinterpret_cast<const char*>(bytes->data()), bytes->size());
    r.headers.emplace_back("Content-Type", "application/vnd.google.draco");
    r.headers.emplace_back("Content-Disposition", "attachment; filename=\"" + id + "-input.drc\"");
    return r;
  }
  if (!fs::exists(preview, ec)) {
    // The input is deleted when the job ends; the job manager makes this preview first.
    if (!have_input) return problem_at(404, "not_found", "job " + id + " has no input any more", path);
    StatusOr<std::vector<uint8_t>> bytes = encode_input_file_preview(store.input_path(id), kDefaultPreviewPoints, config.max_points);
    Status s = bytes.is_ok() ? write_input_preview(store, id, *bytes) : bytes.status();
    if (s.code() == StatusCode::kIoError) {
      HttpResponse full = problem_at(507, "insufficient_storage", "cannot keep the preview: " + s.message(), path);
      full.headers.emplace_back("Retry-After", "30");
      return full;
    }
    if (!s.is_ok()) {
      return problem_at(422, "unreadable_input", "the input of job " + id + " cannot be read: " + s.message(), path);
    }
  }
  HttpResponse r;
  r.kind = HttpResponse::Kind::kFile;
  r.status = 200;
  r.file_path = preview;
  r.headers.emplace_back("Content-Type", "application/vnd.google.draco");
  r.headers.emplace_back("Content-Disposition", "attachment; filename=\"" + id + "-input.drc\"");
  return r;
}

}  // namespace quadcloud::server
