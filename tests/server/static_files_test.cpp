// The web page's routes (server/static_files.h) through the router, without sockets: a web
// directory made here, the Content-Type, Cache-Control, ETag and Content-Security-Policy of each
// kind of file, paths that must not leave the directory, and the two API routes the page uses.
#include "static_files.h"

#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <memory>
#include <thread>

#include "quadcloud/engine/io.h"
#include "support/shapes.h"
#include "test_clouds.h"
#include "test_engine.h"

namespace quadcloud::server {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using namespace std::chrono_literals;

std::string make_temp_dir() {
  std::string tmpl = (fs::temp_directory_path() / "qc-static-XXXXXX").string();
  char* dir = mkdtemp(tmpl.data());
  return dir ? std::string(dir) : std::string();
}

// The import map of the page below and the 'sha256-...' source of it (computed with
// Python's hashlib and base64, not the server's code).
constexpr const char* kImportMap = "\n{\"imports\": {\"three\": \"/vendor/three-1.0.0/build/three.module.js\"}}\n";
constexpr const char* kImportMapHash = "'sha256-QT3VTSfLVNqR2s9W31SZ8ZVOcRnhYL2j6Tbu+EB5hBw='";

class StaticFilesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = make_temp_dir();
    web_ = dir_ + "/web";
    fs::create_directories(web_ + "/app");
    fs::create_directories(web_ + "/vendor/three-1.0.0/build");
    testing::write_text_file(web_ + "/index.html", std::string("<!doctype html><script type=\"importmap\">") + kImportMap +
                                                       "</script><script type=\"module\" src=\"/app/app.js\"></script>");
    testing::write_text_file(web_ + "/app/app.js", "export const x = 1;\n");
    testing::write_text_file(web_ + "/app/style.css", "body{}\n");
    testing::write_text_file(web_ + "/app/.secret.js", "no\n");
    testing::write_text_file(web_ + "/app/notes.exe", "no\n");
    testing::write_text_file(web_ + "/vendor/three-1.0.0/build/three.module.js", "export {};\n");
    testing::write_text_file(web_ + "/vendor/three-1.0.0/build/decoder.wasm", std::string("\0asm", 4));
    testing::write_text_file(dir_ + "/outside.js", "secret\n");
  }
  void TearDown() override {
    router_.reset();
    jobs_.reset();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  void start(const std::string& web_dir, std::chrono::milliseconds engine_step = 1ms) {
    store_ = std::make_unique<LocalJobStore>(dir_ + "/data");
    ASSERT_TRUE(store_->init().is_ok());
    config_.web_dir = web_dir;
    config_.max_upload_bytes = 123456;
    auto engine = [engine_step](const PointCloud& c, const QuadrangulateOptions& o, Progress* p) {
      return testing::box_engine(c, o, p, {2, engine_step});
    };
    jobs_ = std::make_unique<JobManager>(*store_, JobManagerOptions{}, engine, logger_, metrics_);
    ASSERT_TRUE(jobs_->start().is_ok());
    router_ = std::make_unique<Router>(*jobs_, *store_, metrics_, config_);
  }

  HttpResponse get(const std::string& target, std::map<std::string, std::string> headers = {}, std::string method = "GET") {
    HttpRequest r;
    r.method = std::move(method);
    r.target = target;
    r.headers = std::move(headers);
    r.request_id = "test";
    return router_->handle(r);
  }

  std::string dir_, web_;
  ServerConfig config_;
  Logger logger_{LogLevel::kError};
  Metrics metrics_;
  std::unique_ptr<LocalJobStore> store_;
  std::unique_ptr<JobManager> jobs_;
  std::unique_ptr<Router> router_;
};

TEST_F(StaticFilesTest, PageAtRootAndDeepLinkWithOwnOriginPolicy) {
  start(web_);
  for (const std::string target : {"/", "/jobs/j0123456789abcdef01234567", "/jobs/anything?x=1"}) {
    HttpResponse r = get(target);
    ASSERT_EQ(r.status, 200) << target << " " << r.body;
    EXPECT_EQ(r.header("Content-Type"), "text/html; charset=utf-8");
    EXPECT_EQ(r.header("Cache-Control"), "no-cache");
    EXPECT_NE(r.body.find("importmap"), std::string::npos);
    const std::string csp = r.header("Content-Security-Policy");
    EXPECT_NE(csp.find("default-src 'none'"), std::string::npos) << csp;
    EXPECT_NE(csp.find("script-src 'self' 'wasm-unsafe-eval' " + std::string(kImportMapHash)), std::string::npos) << csp;
    EXPECT_NE(csp.find("connect-src 'self'"), std::string::npos) << csp;
    EXPECT_EQ(csp.find("http"), std::string::npos) << "no other origin: " << csp;
    EXPECT_EQ(r.header("X-Content-Type-Options"), "nosniff");
  }
  EXPECT_EQ(get("/").route, "/");
  EXPECT_EQ(get("/jobs/x").route, "/jobs/{id}");
}

TEST_F(StaticFilesTest, ContentTypesCachingAndRevalidation) {
  start(web_);
  HttpResponse js = get("/app/app.js");
  ASSERT_EQ(js.status, 200);
  EXPECT_EQ(js.kind, HttpResponse::Kind::kFile);
  EXPECT_EQ(js.header("Content-Type"), "text/javascript; charset=utf-8");
  EXPECT_EQ(js.header("Cache-Control"), "no-cache");
  ASSERT_FALSE(js.header("ETag").empty());
  HttpResponse again = get("/app/app.js", {{"if-none-match", js.header("ETag")}});
  EXPECT_EQ(again.status, 304);
  EXPECT_EQ(again.kind, HttpResponse::Kind::kBody);
  EXPECT_TRUE(again.body.empty());
  EXPECT_EQ(get("/app/app.js", {{"if-none-match", "\"stale\""}}).status, 200);
  EXPECT_EQ(get("/app/style.css").header("Content-Type"), "text/css; charset=utf-8");
  HttpResponse vendor = get("/vendor/three-1.0.0/build/three.module.js");
  EXPECT_EQ(vendor.status, 200);
  EXPECT_EQ(vendor.header("Cache-Control"), "public, max-age=31536000, immutable");
  EXPECT_EQ(get("/vendor/three-1.0.0/build/decoder.wasm").header("Content-Type"), "application/wasm");
}

TEST_F(StaticFilesTest, NothingOutsideTheDirectoryNorHiddenNorUnknown) {
  start(web_);
  for (const std::string target : {"/app/../../outside.js", "/app/%2e%2e/%2e%2e/outside.js", "/app/.secret.js",
                                   "/app/notes.exe", "/app/missing.js", "/app//app.js", "/app/", "/vendor/three-1.0.0"}) {
    HttpResponse r = get(target);
    EXPECT_EQ(r.status, 404) << target;
    EXPECT_EQ(r.header("Content-Type"), "application/problem+json") << target;
  }
  HttpResponse post = get("/", {}, "POST");
  EXPECT_EQ(post.status, 405);
  EXPECT_EQ(post.header("Allow"), "GET");
  // The API is untouched: still its own 404s and routes.
  EXPECT_EQ(get("/v1/nothing").status, 404);
  EXPECT_EQ(get("/livez").status, 200);
}

TEST_F(StaticFilesTest, MissingWebDirectoryIsA404NotACrash) {
  EXPECT_EQ(resolve_web_dir(dir_ + "/none"), dir_ + "/none");  // a configured directory is taken as is
  start(dir_ + "/none");
  HttpResponse r = get("/");
  EXPECT_EQ(r.status, 404);
  EXPECT_EQ(r.header("Content-Type"), "application/problem+json");
  EXPECT_EQ(get("/app/app.js").status, 404);
}

TEST_F(StaticFilesTest, LimitsForTheUploadCheck) {
  start(web_);
  HttpResponse r = get("/v1/limits");
  ASSERT_EQ(r.status, 200);
  json j = json::parse(r.body);
  EXPECT_EQ(j["max_upload_bytes"], 123456);
  EXPECT_EQ(j["max_points"], config_.max_points);
}

TEST_F(StaticFilesTest, InputPreviewIsAnEvenSubsampleAsDraco) {
  start(web_, 2s);  // the job runs (its input is there) while the previews are asked
  const PointCloud cloud = testing::sample_sphere(2000, 1.0, 3);
  HttpRequest submit;
  submit.method = "POST";
  submit.target = "/v1/jobs?target_faces=100";
  submit.body_file = store_->new_spool_path();
  testing::write_text_file(submit.body_file, testing::ascii_ply(cloud));
  HttpResponse created = router_->handle(submit);
  ASSERT_EQ(created.status, 202) << created.body;
  const std::string id = json::parse(created.body)["id"];

  // Another size than the default, while the job's input is there: made for the request, not kept.
  HttpResponse r = get("/v1/jobs/" + id + "/input?max_points=500");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(r.header("Content-Type"), "application/vnd.google.draco");
  StatusOr<LoadedCloud> preview = read_point_cloud(
      std::span<const uint8_t>(reinterpret_cast<const uint8_t*>(r.body.data()), r.body.size()));
  ASSERT_TRUE(preview.is_ok()) << preview.status().to_string();
  EXPECT_EQ(preview->format, FileFormat::kDraco);
  EXPECT_EQ(preview->cloud.size(), 500u);
  for (const Vec3& p : preview->cloud.positions) EXPECT_NEAR(p.norm(), 1.0, 1e-3);  // 14-bit positions on the sphere
  // Asked again: the same bytes.
  EXPECT_EQ(get("/v1/jobs/" + id + "/input?max_points=500").body, r.body);
  // The default size (more than there are: all of them) is a file kept with the job.
  HttpResponse all = get("/v1/jobs/" + id + "/input");
  ASSERT_EQ(all.status, 200);
  ASSERT_EQ(all.kind, HttpResponse::Kind::kFile);
  EXPECT_EQ(read_point_cloud_file(all.file_path)->cloud.size(), cloud.size());
  // After the job's end its input is deleted; the default preview stays.
  const auto end = std::chrono::steady_clock::now() + 60s;
  while (std::chrono::steady_clock::now() < end && !proto::is_terminal(jobs_->get(id)->state)) {
    std::this_thread::sleep_for(10ms);
  }
  ASSERT_TRUE(proto::is_terminal(jobs_->get(id)->state));
  HttpResponse kept = get("/v1/jobs/" + id + "/input");
  ASSERT_EQ(kept.status, 200) << kept.body;
  EXPECT_EQ(read_point_cloud_file(kept.file_path)->cloud.size(), cloud.size());

  EXPECT_EQ(get("/v1/jobs/" + id + "/input?max_points=0").status, 400);
  EXPECT_EQ(get("/v1/jobs/" + id + "/input?max_points=1.5").status, 400);
  EXPECT_EQ(get("/v1/jobs/" + id + "/input?points=5").status, 400);
  EXPECT_EQ(get("/v1/jobs/j0123456789abcdef01234567/input").status, 404);
  EXPECT_EQ(get("/v1/jobs/" + id + "/input", {}, "DELETE").status, 405);
}

}  // namespace
}  // namespace quadcloud::server
