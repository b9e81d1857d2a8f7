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

// The default-size preview of a job's input as a cache entry of the store (accounted in its bytes).
Status make_input_preview(JobStore& store, const std::string& id, int64_t reader_max_points);

// GET /v1/jobs/{id}/input?max_points=N: the job's input cloud, or an even subsample of at most N
// points (default 200000, at most 5000000), positions only, as a Draco point cloud. The default size
// is kept as a cache entry of the job (made by make_input_preview before the input is deleted at the
// job's end, or on the first request); other sizes are made per request while the input exists.
HttpResponse input_preview(const JobManager& jobs, JobStore& store, const ServerConfig& config,
                           const std::string& id, const std::map<std::string, std::string>& query,
                           const std::string& path);

}  // namespace quadcloud::server
