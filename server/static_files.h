// The web page (web/, issue 15) as the server serves it, and the two small API routes it needs.
//
//   GET /                 index.html (the single-page viewer)
//   GET /jobs/{anything}  index.html too: a deep link to one job, read by the page's script
//   GET /app/...          the page's own modules and styles: Cache-Control no-cache + ETag (304)
//   GET /vendor/...       three.js, pinned: the version is in the directory name, so these are
//                         immutable (max-age one year)
//
// Every page response carries a Content-Security-Policy that allows only the server's own origin
// (plus the inline import map by its hash, WebAssembly compilation for the Draco decoder, and the
// decoder's blob: worker, which is created by the page itself), nosniff and no-referrer.
//
// The web directory: --web-dir / QUADCLOUD_WEB_DIR, else <the executable's directory>/../share/quadcloud/web,
// which is where the build lays it out (build/server/quadcloud-server -> build/share/quadcloud/web)
// and where it is installed (bin/quadcloud-server -> share/quadcloud/web).
#pragma once

#include <map>
#include <optional>
#include <string>

#include "config.h"
#include "job_manager.h"
#include "job_store.h"
#include "router.h"

namespace quadcloud::server {

// `configured` if not empty, else <exe>/../share/quadcloud/web when it holds an index.html; ""
// otherwise (the page routes then answer 404 saying so).
std::string resolve_web_dir(const std::string& configured);

// The Content-Security-Policy of an HTML page; `inline_script_hashes` are 'sha256-...' sources.
std::string page_security_policy(const std::string& inline_script_hashes);

class StaticFiles {
 public:
  explicit StaticFiles(const std::string& configured_web_dir);

  // The page's answer when `path` is one of the page's (/, /jobs/..., /app/..., /vendor/...);
  // nullopt for every other path (the API's).
  std::optional<HttpResponse> handle(const HttpRequest& request, const std::string& path) const;

  const std::string& web_dir() const { return web_dir_; }

 private:
  HttpResponse serve(const HttpRequest& request, const std::string& relative, const std::string& path) const;
  std::string web_dir_;
};

// GET /v1/limits: what a client should check before an upload (the page's size check).
HttpResponse limits_response(const ServerConfig& config);

// The input preview the page draws by default: an even subsample of at most this many points.
inline constexpr int64_t kDefaultPreviewPoints = 200'000;
// An even, deterministic subsample of at most `max_points` of `cloud`, positions only, as Draco.
StatusOr<std::vector<uint8_t>> encode_input_preview(const PointCloud& cloud, int64_t max_points);
// Keep `bytes` as the job's default-size preview (a cache entry of the store, in its byte count).
Status write_input_preview(JobStore& store, const std::string& id, const std::vector<uint8_t>& bytes);

// GET /v1/jobs/{id}/input?max_points=N: the job's input cloud, or an even subsample of at most N
// points (default 200000, at most 5000000), positions only, as a Draco point cloud. The default size
// is kept as a cache entry of the job (written with the results, since the input is deleted when the
// job ends; or on the first request before that); other sizes are made per request, not kept, while
// the input exists.
HttpResponse input_preview(const JobService& jobs, JobStore& store, const ServerConfig& config,
                           const std::string& id, const std::map<std::string, std::string>& query,
                           const std::string& path);

}  // namespace quadcloud::server
