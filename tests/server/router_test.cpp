// The router and job manager without sockets: requests in, responses out, jobs run by a test engine.
#include "router.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <mutex>
#include <set>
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
  std::string tmpl = (fs::temp_directory_path() / "qc-router-XXXXXX").string();
  char* dir = mkdtemp(tmpl.data());
  return dir ? std::string(dir) : std::string();
}

class RouterTest : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = make_temp_dir(); }
  void TearDown() override {
    router_.reset();
    jobs_.reset();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  // (Re)start the service on dir_ with these options and engine step delay.
  void start(JobManagerOptions options = {}, std::chrono::milliseconds step_delay = 5ms, EngineFn engine = {}) {
    router_.reset();
    jobs_.reset();
    store_ = std::make_unique<LocalJobStore>(dir_);
    ASSERT_TRUE(store_->init().is_ok());
    config_.queue_length = options.queue_length;
    if (!engine) {
      engine = [step_delay](const PointCloud& c, const QuadrangulateOptions& o, Progress* p) {
        return testing::box_engine(c, o, p, {4, step_delay});
      };
    }
    jobs_ = std::make_unique<JobManager>(*store_, options, std::move(engine), logger_, metrics_);
    ASSERT_TRUE(jobs_->start().is_ok());
    router_ = std::make_unique<Router>(*jobs_, *store_, metrics_, config_);
  }

  HttpResponse call(std::string method, std::string target, std::map<std::string, std::string> headers = {},
                    std::optional<std::string> body = std::nullopt) {
    HttpRequest r;
    r.method = std::move(method);
    r.target = std::move(target);
    r.headers = std::move(headers);
    r.request_id = "test";
    if (body) {
      r.body_file = store_->new_spool_path();
      testing::write_text_file(r.body_file, *body);
    }
    return router_->handle(r);
  }

  std::string sphere_ply(int n = 300, uint64_t seed = 1) {
    return testing::ascii_ply(testing::sample_sphere(n, 1.0, seed));
  }

  // Submit and return the job id (asserting 202).
  std::string submit(const std::string& body, const std::string& query = "") {
    HttpResponse r = call("POST", "/v1/jobs" + query, {}, body);
    EXPECT_EQ(r.status, 202) << r.body;
    return json::parse(r.body).value("id", "");
  }

  json wait_for_end(const std::string& id, std::chrono::milliseconds timeout = 10s) {
    const auto end = std::chrono::steady_clock::now() + timeout;
    for (;;) {
      HttpResponse r = call("GET", "/v1/jobs/" + id);
      json j = json::parse(r.body);
      auto state = proto::parse_job_state(j.value("state", ""));
      if ((state && proto::is_terminal(*state)) || std::chrono::steady_clock::now() > end) return j;
      std::this_thread::sleep_for(10ms);
    }
  }

  std::string dir_;
  Logger logger_{LogLevel::kError};
  Metrics metrics_;
  ServerConfig config_;
  std::unique_ptr<LocalJobStore> store_;
  std::unique_ptr<JobManager> jobs_;
  std::unique_ptr<Router> router_;
};

TEST_F(RouterTest, UnknownRouteIs404ProblemJson) {
  start();
  HttpResponse r = call("GET", "/nope");
  EXPECT_EQ(r.status, 404);
  EXPECT_EQ(r.header("content-type"), "application/problem+json");
  json p = json::parse(r.body);
  for (const char* key : {"type", "title", "status", "detail", "instance"}) EXPECT_TRUE(p.contains(key)) << key;
  EXPECT_EQ(p["status"], 404);
  EXPECT_EQ(p["instance"], "/nope");
  EXPECT_EQ(call("GET", "/v1/jobs/jffffffffffffffffffffffff").status, 404);
  EXPECT_EQ(call("GET", "/v1/jobs/../../etc/passwd").status, 404);
}

TEST_F(RouterTest, WrongMethodIs405WithAllow) {
  start();
  HttpResponse r = call("PUT", "/v1/jobs");
  EXPECT_EQ(r.status, 405);
  EXPECT_EQ(r.header("allow"), "POST, GET, HEAD");
  EXPECT_EQ(call("POST", "/livez").status, 405);
}

TEST_F(RouterTest, SubmitRunsToSuccessAndServesEveryFormat) {
  start();
  HttpResponse r = call("POST", "/v1/jobs?target_faces=200&format=obj", {}, sphere_ply());
  ASSERT_EQ(r.status, 202) << r.body;
  json job = json::parse(r.body);
  const std::string id = job["id"];
  EXPECT_EQ(r.header("location"), "/v1/jobs/" + id);
  EXPECT_FALSE(r.header("retry-after").empty());
  EXPECT_EQ(job["state"], "queued");
  EXPECT_EQ(job["options"]["target_faces"], 200);
  EXPECT_EQ(job["input"]["format"], "ply");
  // Durable before the 202: the record is on disk (the input too, until the job ends).
  EXPECT_TRUE(fs::exists(store_->job_dir(id) + "/job.json"));

  json done = wait_for_end(id);
  ASSERT_EQ(done["state"], "succeeded") << done.dump();
  // One canonical result (PLY), the diagnostics and the input's preview for the page (a cache
  // entry); the input is gone with the job's end.
  std::set<std::string> files;
  for (const auto& e : fs::directory_iterator(store_->job_dir(id))) files.insert(e.path().filename().string());
  EXPECT_EQ(files, (std::set<std::string>{"job.json", "quads.ply", "triangles.ply", "diagnostics.json", "cache"}));
  std::set<std::string> cached;
  for (const auto& e : fs::directory_iterator(store_->job_dir(id) + "/cache")) cached.insert(e.path().filename().string());
  EXPECT_EQ(cached, (std::set<std::string>{"input-preview.drc"}));
  EXPECT_EQ(done["progress"]["fraction"], 1.0);

  HttpResponse result = call("GET", "/v1/jobs/" + id + "/result");
  ASSERT_EQ(result.kind, HttpResponse::Kind::kFile);
  EXPECT_EQ(result.header("content-type"), "model/obj");  // the job's default format
  for (auto [query, type] : std::vector<std::pair<std::string, std::string>>{
           {"?format=ply", "application/x-ply"}, {"?format=draco", "application/vnd.google.draco"},
           {"?format=obj&mesh=triangles", "model/obj"}}) {
    HttpResponse f = call("GET", "/v1/jobs/" + id + "/result" + query);
    ASSERT_EQ(f.kind, HttpResponse::Kind::kFile) << query << " " << f.body;
    EXPECT_EQ(f.header("content-type"), type);
    EXPECT_GT(fs::file_size(f.file_path), 0u);
  }
  HttpResponse accept = call("GET", "/v1/jobs/" + id + "/result", {{"accept", "application/vnd.google.draco"}});
  EXPECT_EQ(accept.header("content-type"), "application/vnd.google.draco");
  StatusOr<Mesh> quads = read_mesh_file(store_->result_path(id, "quads", proto::MeshFormat::kPly));
  ASSERT_TRUE(quads.is_ok()) << quads.status().to_string();
  EXPECT_EQ(quads->face_count(), 6u);
  StatusOr<Mesh> tris = read_mesh_file(store_->result_path(id, "triangles", proto::MeshFormat::kObj));
  ASSERT_TRUE(tris.is_ok()) << tris.status().to_string();
  EXPECT_EQ(tris->face_count(), 12u);
  // Converted on request, then served from the cache (the same file, not converted again).
  const auto converted_at = fs::last_write_time(store_->result_path(id, "triangles", proto::MeshFormat::kObj));
  EXPECT_EQ(call("GET", "/v1/jobs/" + id + "/result?format=obj&mesh=triangles").file_path,
            store_->result_path(id, "triangles", proto::MeshFormat::kObj));
  EXPECT_EQ(fs::last_write_time(store_->result_path(id, "triangles", proto::MeshFormat::kObj)), converted_at);

  HttpResponse diag = call("GET", "/v1/jobs/" + id + "/diagnostics");
  ASSERT_EQ(diag.kind, HttpResponse::Kind::kFile);
  json d = json::parse(testing::read_text_file(diag.file_path));
  EXPECT_EQ(d["input"]["points"], 300);
  EXPECT_EQ(d["output"]["quads"]["faces"], 6);
  EXPECT_EQ(d["timings"][0]["stage"], "box");
}

TEST_F(RouterTest, RejectsBadUploadsWithClearProblems) {
  start();
  HttpResponse garbage = call("POST", "/v1/jobs", {}, std::string("\x01\x02garbage bytes"));
  EXPECT_EQ(garbage.status, 415) << garbage.body;
  HttpResponse empty = call("POST", "/v1/jobs", {}, std::string());
  EXPECT_EQ(empty.status, 400);
  EXPECT_NE(json::parse(empty.body)["detail"].get<std::string>().find("empty"), std::string::npos);
  HttpResponse unknown = call("POST", "/v1/jobs?colour=red", {}, sphere_ply());
  EXPECT_EQ(unknown.status, 400);
  EXPECT_NE(json::parse(unknown.body)["detail"].get<std::string>().find("colour"), std::string::npos);
  HttpResponse faces = call("POST", "/v1/jobs?target_faces=-3", {}, sphere_ply());
  EXPECT_EQ(faces.status, 400);
  EXPECT_NE(json::parse(faces.body)["detail"].get<std::string>().find("target_faces"), std::string::npos);
  EXPECT_EQ(call("POST", "/v1/jobs?format=stl", {}, sphere_ply()).status, 400);
  // Nothing was created, and no spool file is left behind.
  EXPECT_TRUE(json::parse(call("GET", "/v1/jobs").body)["jobs"].empty());
  EXPECT_TRUE(fs::is_empty(dir_ + "/tmp"));
}

// The scanners' formats are recognised by content: a PCD and a PTX upload run like a PLY one, and
// LAZ fails its job with the reason (convert it first).
TEST_F(RouterTest, ScannerFormatsAreRecognisedByContent) {
  start();
  const PointCloud sphere = testing::sample_sphere(300, 1.0, 3);
  std::string pcd = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 300\nHEIGHT 1\n"
                    "POINTS 300\nDATA ascii\n";
  std::string ptx = "300\n1\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n5 0 0 1\n";
  for (const Vec3& p : sphere.positions) {
    const std::string xyz = std::to_string(p.x()) + " " + std::to_string(p.y()) + " " + std::to_string(p.z());
    pcd += xyz + "\n";
    ptx += xyz + " 0.5\n";
  }
  for (const auto& [body, format] : {std::pair{pcd, "pcd"}, std::pair{ptx, "ptx"}}) {
    HttpResponse r = call("POST", "/v1/jobs?target_faces=200", {}, body);
    ASSERT_EQ(r.status, 202) << format << ": " << r.body;
    json job = json::parse(r.body);
    EXPECT_EQ(job["input"]["format"], format);
    json done = wait_for_end(job["id"]);
    EXPECT_EQ(done["state"], "succeeded") << format << ": " << done.dump();
  }
  std::string laz = "LASF" + std::string(223, '\0');
  laz[24] = 1, laz[25] = 2, laz[94] = static_cast<char>(227), laz[96] = static_cast<char>(227);
  laz[104] = static_cast<char>(0x83);
  const std::string id = submit(laz);
  json done = wait_for_end(id);
  EXPECT_EQ(done["state"], "failed");
  EXPECT_EQ(done["error"]["code"], "unsupported") << done.dump();
  EXPECT_NE(done.dump().find("laszip"), std::string::npos) << done.dump();
}

TEST_F(RouterTest, TruncatedPlyFailsTheJobWithAParseError) {
  start();
  const std::string id = submit("ply\nformat ascii 1.0\nelement vertex 100\nproperty float x\n");
  json done = wait_for_end(id);
  EXPECT_EQ(done["state"], "failed");
  EXPECT_EQ(done["error"]["code"], "parse_error") << done.dump();
  HttpResponse result = call("GET", "/v1/jobs/" + id + "/result");
  EXPECT_EQ(result.status, 409);
  EXPECT_NE(result.body.find("parse_error"), std::string::npos);
}

TEST_F(RouterTest, DegenerateInputFailsWithItsCode) {
  start();
  const std::string id = submit("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                                "property float z\nend_header\n0 0 0\n1 1 1\n");
  json done = wait_for_end(id);
  EXPECT_EQ(done["state"], "failed");
  EXPECT_EQ(done["error"]["code"], "degenerate_input") << done.dump();
}

TEST_F(RouterTest, MultipartWithParams) {
  start();
  const std::string body = "--XyZ\r\nContent-Disposition: form-data; name=\"params\"\r\n\r\n"
                           "{\"target_faces\": 321, \"pure_quad\": true}\r\n"
                           "--XyZ\r\nContent-Disposition: form-data; name=\"file\"; filename=\"s.ply\"\r\n"
                           "Content-Type: application/octet-stream\r\n\r\n" +
                           sphere_ply() + "\r\n--XyZ--\r\n";
  HttpResponse r = call("POST", "/v1/jobs", {{"content-type", "multipart/form-data; boundary=XyZ"}}, body);
  ASSERT_EQ(r.status, 202) << r.body;
  json job = json::parse(r.body);
  EXPECT_EQ(job["options"]["target_faces"], 321);
  EXPECT_EQ(job["options"]["pure_quad"], true);
  EXPECT_EQ(wait_for_end(job["id"])["state"], "succeeded");
  HttpResponse no_file = call("POST", "/v1/jobs", {{"content-type", "multipart/form-data; boundary=XyZ"}},
                              std::string("--XyZ\r\nContent-Disposition: form-data; name=\"params\"\r\n\r\n{}\r\n--XyZ--\r\n"));
  EXPECT_EQ(no_file.status, 400);
  HttpResponse bad_params = call("POST", "/v1/jobs", {{"content-type", "multipart/form-data; boundary=XyZ"}},
                                 "--XyZ\r\nContent-Disposition: form-data; name=\"params\"\r\n\r\n{\"seed\": \"x\"}\r\n"
                                 "--XyZ\r\nContent-Disposition: form-data; name=\"file\"\r\n\r\n" + sphere_ply() +
                                     "\r\n--XyZ--\r\n");
  EXPECT_EQ(bad_params.status, 400);
}

TEST_F(RouterTest, IdempotencyKeySameBodySameJobOtherBody422) {
  start();
  const std::map<std::string, std::string> key{{"idempotency-key", "k-123"}};
  HttpResponse first = call("POST", "/v1/jobs", key, sphere_ply(300, 1));
  ASSERT_EQ(first.status, 202);
  HttpResponse again = call("POST", "/v1/jobs", key, sphere_ply(300, 1));
  EXPECT_EQ(again.status, 200);
  EXPECT_EQ(json::parse(again.body)["id"], json::parse(first.body)["id"]);
  HttpResponse other = call("POST", "/v1/jobs", key, sphere_ply(300, 2));
  EXPECT_EQ(other.status, 422);
  HttpResponse other_options = call("POST", "/v1/jobs?target_faces=105", key, sphere_ply(300, 1));
  EXPECT_EQ(other_options.status, 422);
  EXPECT_EQ(json::parse(call("GET", "/v1/jobs").body)["jobs"].size(), 1u);
}

TEST_F(RouterTest, FullQueueIs503WithRetryAfter) {
  JobManagerOptions options;
  options.workers = 1;
  options.queue_length = 2;
  start(options, 200ms);
  int accepted = 0, refused = 0;
  for (int i = 0; i < 6; ++i) {
    HttpResponse r = call("POST", "/v1/jobs?target_faces=10" + std::to_string(i), {}, sphere_ply());
    if (r.status == 202) ++accepted;
    if (r.status == 503) {
      ++refused;
      EXPECT_FALSE(r.header("retry-after").empty());
      EXPECT_EQ(json::parse(r.body)["code"], "queue_full");
    }
  }
  // One running (maybe), two queued: at most 3 accepted, the rest refused.
  EXPECT_GE(accepted, 2);
  EXPECT_LE(accepted, 3);
  EXPECT_EQ(accepted + refused, 6);
  HttpRequest header_only;
  header_only.method = "POST";
  header_only.target = "/v1/jobs";
  EXPECT_TRUE(router_->admit(header_only).has_value());
}

TEST_F(RouterTest, CancelQueuedAndRunningJobs) {
  JobManagerOptions options;
  options.workers = 1;
  // Four steps of 20 s: a job that ends within wait_for_end's 30 s was stopped by the cancel.
  start(options, 20s);
  const std::string running = submit(sphere_ply(), "?target_faces=101");
  const std::string queued = submit(sphere_ply(), "?target_faces=102");
  const auto running_by = std::chrono::steady_clock::now() + 30s;
  while (json::parse(call("GET", "/v1/jobs/" + running).body)["state"] != "running" &&
         std::chrono::steady_clock::now() < running_by) {
    std::this_thread::sleep_for(5ms);
  }
  ASSERT_EQ(json::parse(call("GET", "/v1/jobs/" + running).body)["state"], "running");
  HttpResponse q = call("DELETE", "/v1/jobs/" + queued);
  EXPECT_EQ(q.status, 200);
  EXPECT_EQ(json::parse(q.body)["state"], "cancelled");
  HttpResponse r = call("DELETE", "/v1/jobs/" + running);
  EXPECT_EQ(r.status, 202);
  // The engine stopped at its next check (it polls within a step), not after its ~80 s of steps.
  json done = wait_for_end(running, 30s);
  EXPECT_EQ(done["state"], "cancelled");
  EXPECT_EQ(call("GET", "/v1/jobs/" + running + "/result").status, 409);
  // Deleting a finished job removes it.
  EXPECT_EQ(call("DELETE", "/v1/jobs/" + running).status, 204);
  EXPECT_EQ(call("GET", "/v1/jobs/" + running).status, 404);
  EXPECT_FALSE(fs::exists(store_->job_dir(running)));
}

TEST_F(RouterTest, DeadlineFailsTheJob) {
  JobManagerOptions options;
  options.job_deadline_s = 0.1;
  start(options, 200ms);
  json done = wait_for_end(submit(sphere_ply()));
  EXPECT_EQ(done["state"], "failed");
  EXPECT_EQ(done["error"]["code"], "deadline_exceeded") << done.dump();
}

TEST_F(RouterTest, ResultBeforeDoneIs409ThenExpiredIs410) {
  JobManagerOptions options;
  options.workers = 1;
  options.retention_s = 0.3;
  start(options, 100ms);
  const std::string id = submit(sphere_ply());
  HttpResponse early = call("GET", "/v1/jobs/" + id + "/result");
  EXPECT_EQ(early.status, 409);
  EXPECT_EQ(early.header("retry-after"), "1");
  ASSERT_EQ(wait_for_end(id)["state"], "succeeded");
  for (int i = 0; i < 3000 && call("GET", "/v1/jobs/" + id + "/result").status != 410; ++i) std::this_thread::sleep_for(10ms);
  EXPECT_EQ(call("GET", "/v1/jobs/" + id + "/result").status, 410);
  EXPECT_EQ(call("GET", "/v1/jobs/" + id + "/diagnostics").status, 410);
  EXPECT_FALSE(fs::exists(store_->result_path(id, "quads", proto::MeshFormat::kPly)));
  EXPECT_EQ(json::parse(call("GET", "/v1/jobs/" + id).body)["expired"], true);
}

TEST_F(RouterTest, RestartRerunsInterruptedJobsAndKeepsFinishedOnes) {
  start();
  const std::string finished = submit(sphere_ply(), "?target_faces=101");
  ASSERT_EQ(wait_for_end(finished)["state"], "succeeded");
  const std::string interrupted = submit(sphere_ply(), "?target_faces=102");
  ASSERT_EQ(wait_for_end(interrupted)["state"], "succeeded");
  const std::string poisoned = submit(sphere_ply(), "?target_faces=103");
  ASSERT_EQ(wait_for_end(poisoned)["state"], "succeeded");
  jobs_->stop();
  // What a kill -9 mid-run leaves on disk: the record says "running".
  auto rewrite = [&](const std::string& id, int attempts) {
    StatusOr<proto::JobRecord> r =
        proto::job_record_from_json(json::parse(testing::read_text_file(store_->job_dir(id) + "/job.json")));
    ASSERT_TRUE(r.is_ok());
    r->state = proto::JobState::kRunning;
    r->attempts = attempts;
    r->finished_ms = 0;
    ASSERT_TRUE(store_->save(*r).is_ok());
    store_->remove_results(id);
    testing::write_text_file(store_->input_path(id), sphere_ply());  // the input is kept until a job ends
  };
  rewrite(interrupted, 1);
  rewrite(poisoned, 3);
  start();
  json rerun = wait_for_end(interrupted);
  EXPECT_EQ(rerun["state"], "succeeded");
  EXPECT_EQ(rerun["attempts"], 2);
  EXPECT_TRUE(fs::exists(store_->result_path(interrupted, "quads", proto::MeshFormat::kPly)));
  json gave_up = wait_for_end(poisoned);
  EXPECT_EQ(gave_up["state"], "failed");
  EXPECT_EQ(gave_up["error"]["code"], "interrupted");
  EXPECT_EQ(call("GET", "/v1/jobs/" + finished + "/result").kind, HttpResponse::Kind::kFile);
}

TEST_F(RouterTest, StartRemovesHalfWrittenLeftovers) {
  fs::create_directories(dir_ + "/jobs/.new-j0000000000000000000000000");
  fs::create_directories(dir_ + "/tmp");
  testing::write_text_file(dir_ + "/tmp/upload-1234", "ply\n");
  fs::create_directories(dir_ + "/jobs/jbad");
  testing::write_text_file(dir_ + "/jobs/jbad/job.json", "{not json");
  start();
  EXPECT_FALSE(fs::exists(dir_ + "/jobs/.new-j0000000000000000000000000"));
  EXPECT_FALSE(fs::exists(dir_ + "/tmp/upload-1234"));
  EXPECT_TRUE(json::parse(call("GET", "/v1/jobs").body)["jobs"].empty());  // the unreadable record is skipped
  EXPECT_EQ(wait_for_end(submit(sphere_ply()))["state"], "succeeded");
}

TEST_F(RouterTest, ListFiltersAndPaginates) {
  start();
  std::set<std::string> ids;
  for (int i = 0; i < 5; ++i) ids.insert(submit(sphere_ply(), "?target_faces=10" + std::to_string(i)));
  for (const std::string& id : ids) wait_for_end(id);
  std::set<std::string> seen;
  std::string cursor;
  for (int page = 0; page < 5; ++page) {
    json j = json::parse(call("GET", "/v1/jobs?state=succeeded&limit=2" + (cursor.empty() ? "" : "&after=" + cursor)).body);
    for (const json& job : j["jobs"]) seen.insert(job["id"].get<std::string>());
    if (j["next_cursor"].is_null()) break;
    cursor = j["next_cursor"];
  }
  EXPECT_EQ(seen, ids);
  EXPECT_TRUE(json::parse(call("GET", "/v1/jobs?state=running").body)["jobs"].empty());
  EXPECT_EQ(call("GET", "/v1/jobs?state=bogus").status, 400);
}

TEST_F(RouterTest, LongPollAndEventsAreDescribedForTheSession) {
  start({}, 50ms);
  const std::string id = submit(sphere_ply());
  HttpResponse poll = call("GET", "/v1/jobs/" + id + "?wait=5");
  EXPECT_EQ(poll.kind, HttpResponse::Kind::kLongPoll);
  EXPECT_EQ(poll.wait_s, 5);
  HttpResponse sse = call("GET", "/v1/jobs/" + id + "/events", {{"accept", "text/event-stream"}, {"last-event-id", "7"}});
  EXPECT_EQ(sse.kind, HttpResponse::Kind::kEvents);
  EXPECT_FALSE(sse.ndjson);
  EXPECT_EQ(sse.last_event_id, 7u);
  EXPECT_EQ(sse.header("content-type"), "text/event-stream");
  HttpResponse nd = call("GET", "/v1/jobs/" + id + "/events");
  EXPECT_TRUE(nd.ndjson);
  json done = wait_for_end(id);
  StatusOr<proto::JobRecord> record = proto::job_record_from_json(done);
  ASSERT_TRUE(record.is_ok());
  std::string end_sse = Router::format_event(*record, false, true);
  EXPECT_EQ(end_sse.rfind("id: ", 0), 0u);
  EXPECT_NE(end_sse.find("event: end\n"), std::string::npos);
  EXPECT_NE(end_sse.find("\"state\":\"succeeded\""), std::string::npos);
  json end_nd = json::parse(Router::format_event(*record, true, true));
  EXPECT_EQ(end_nd["type"], "end");
  EXPECT_EQ(end_nd["result"], "/v1/jobs/" + id + "/result");
  EXPECT_EQ(call("GET", "/v1/jobs/" + id + "?wait=5").kind, HttpResponse::Kind::kBody);  // done: answers now
}

TEST_F(RouterTest, HealthMetricsAndOpenApi) {
  start();
  EXPECT_EQ(call("GET", "/livez").status, 200);
  EXPECT_EQ(call("GET", "/readyz").status, 200);
  metrics_.count_request("/v1/jobs", 202);
  const std::string text = call("GET", "/metrics").body;
  for (const char* name : {"http_requests_total{route=\"/v1/jobs\",code=\"202\"} 1", "jobs_total{state=\"succeeded\"}",
                           "job_duration_seconds_bucket{le=\"+Inf\"}", "queue_depth ", "jobs_running ",
                           "events_total{event=\"store_full\"} 0", "store_bytes ", "store_limit_bytes 0"}) {
    EXPECT_NE(text.find(name), std::string::npos) << name;
  }
  HttpResponse spec = call("GET", "/openapi.json");
  EXPECT_EQ(json::parse(spec.body)["openapi"], "3.1.0");
  jobs_->begin_drain();
  EXPECT_EQ(call("GET", "/readyz").status, 503);
  EXPECT_EQ(call("POST", "/v1/jobs", {}, sphere_ply()).status, 503);
}

// The OpenAPI description and the router serve the same (method, path) pairs.
TEST(OpenApi, RoutesAndDescriptionAgree) {
  json spec = json::parse(proto::openapi_json());
  std::set<std::pair<std::string, std::string>> described, served;
  for (const auto& [path, item] : spec["paths"].items()) {
    for (const auto& [method, op] : item.items()) {
      std::string upper = method;
      for (char& c : upper) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
      described.emplace(upper, path);
      EXPECT_TRUE(op.contains("responses")) << method << " " << path;
    }
  }
  for (const RouteInfo& r : Router::routes()) served.emplace(r.method, r.path);
  EXPECT_EQ(described, served);
}

TEST(Wire, UniformSizeOptionReachesTheEngine) {
  auto options = proto::parse_job_options({{"uniform_size", "true"}});
  ASSERT_TRUE(options.is_ok()) << options.status().to_string();
  EXPECT_TRUE(options->to_engine().uniform_size);
  EXPECT_FALSE(proto::parse_job_options({}).value().to_engine().uniform_size);
  EXPECT_FALSE(proto::parse_job_options({{"uniform_size", "maybe"}}).is_ok());
  EXPECT_EQ(proto::to_json(*options)["uniform_size"], true);
}

TEST(Wire, ConformalScaleOptionReachesTheEngine) {
  auto options = proto::parse_job_options({{"conformal_scale", "0.5"}});
  ASSERT_TRUE(options.is_ok()) << options.status().to_string();
  EXPECT_EQ(options->to_engine().conformal_scale, 0.5);
  EXPECT_EQ(proto::parse_job_options({}).value().to_engine().conformal_scale, 0.0);
  for (const char* bad : {"-0.1", "1.5", "nan", "half"}) {
    EXPECT_FALSE(proto::parse_job_options({{"conformal_scale", bad}}).is_ok()) << bad;
  }
  EXPECT_EQ(proto::to_json(*options)["conformal_scale"], 0.5);
  // A record keeps it (the Redis workers read the options back from the record).
  auto back = proto::parse_job_options_json(proto::to_json(*options).dump(), proto::JobOptions{});
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_EQ(back->conformal_scale, 0.5);
}

TEST(Wire, GradedRefinementOptionReachesTheEngine) {
  EXPECT_TRUE(proto::parse_job_options({}).value().to_engine().graded_refinement);
  auto options = proto::parse_job_options({{"graded_refinement", "false"}});
  ASSERT_TRUE(options.is_ok()) << options.status().to_string();
  EXPECT_FALSE(options->to_engine().graded_refinement);
  EXPECT_FALSE(proto::parse_job_options({{"graded_refinement", "sometimes"}}).is_ok());
  auto back = proto::parse_job_options_json(proto::to_json(*options).dump(), proto::JobOptions{});
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_FALSE(back->graded_refinement);
}

TEST(Wire, RegisterScansOptionReachesTheEngine) {
  EXPECT_TRUE(proto::parse_job_options({}).value().to_engine().register_scans);
  auto options = proto::parse_job_options({{"register_scans", "false"}});
  ASSERT_TRUE(options.is_ok()) << options.status().to_string();
  EXPECT_FALSE(options->to_engine().register_scans);
  EXPECT_FALSE(proto::parse_job_options({{"register_scans", "maybe"}}).is_ok());
  auto back = proto::parse_job_options_json(proto::to_json(*options).dump(), proto::JobOptions{});
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_FALSE(back->register_scans);
}

TEST(Wire, OptionsAndRecordRoundTrip) {
  auto options = proto::parse_job_options({{"target_faces", "800"}, {"pure_quad", "true"}, {"format", "drc"}});
  ASSERT_TRUE(options.is_ok()) << options.status().to_string();
  EXPECT_EQ(options->target_faces, 800);
  EXPECT_TRUE(options->pure_quad);
  EXPECT_EQ(options->format, proto::MeshFormat::kDraco);
  EXPECT_FALSE(proto::parse_job_options({{"target_edge_length", "nan"}}).is_ok());
  EXPECT_FALSE(proto::parse_job_options({{"target_faces", "12abc"}}).is_ok());
  EXPECT_FALSE(proto::parse_job_options({{"alignment", "11"}}).is_ok());
  proto::JobRecord r;
  r.id = "j0123456789abcdef01234567";
  r.state = proto::JobState::kFailed;
  r.options = *options;
  r.created_ms = 1765657860123;
  r.finished_ms = 1765657861456;
  r.error = proto::JobError{"parse_error", "load", "bad"};
  r.attempts = 2;
  r.progress = {"normals", 0.5, 17};
  StatusOr<proto::JobRecord> back = proto::job_record_from_json(proto::to_json(r));
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_EQ(back->created_ms, r.created_ms);
  EXPECT_EQ(back->finished_ms, r.finished_ms);
  EXPECT_EQ(back->error->code, "parse_error");
  EXPECT_EQ(back->progress.seq, 17u);
  EXPECT_EQ(back->options.target_faces, 800);
  EXPECT_EQ(proto::to_json(*back), proto::to_json(r));
}

TEST(Wire, OneTableFromStatusToHttp) {
  EXPECT_EQ(proto::http_status_for(StatusCode::kParseError), 400);
  EXPECT_EQ(proto::http_status_for(StatusCode::kInvalidArgument), 400);
  EXPECT_EQ(proto::http_status_for(StatusCode::kUnsupported), 415);
  EXPECT_EQ(proto::http_status_for(StatusCode::kTooLarge), 413);
  EXPECT_EQ(proto::http_status_for(StatusCode::kDegenerateInput), 422);
  EXPECT_EQ(proto::http_status_for(StatusCode::kInternal), 500);
  proto::Problem p = proto::problem_from_status(Status(StatusCode::kTooLarge, "ply", "too many"), "/v1/jobs");
  EXPECT_EQ(p.status, 413);
  EXPECT_EQ(p.code, "too_large");
  EXPECT_EQ(p.detail, "ply: too many");
}

TEST(Target, SplitsAndDecodes) {
  auto [path, query] = split_target("/v1/jobs?target_faces=5%30&x=a+b&flag");
  EXPECT_EQ(path, "/v1/jobs");
  EXPECT_EQ(query["target_faces"], "50");
  EXPECT_EQ(query["x"], "a b");
  EXPECT_EQ(query["flag"], "");
  EXPECT_EQ(percent_decode("%zz%4"), "%zz%4");
}

// Only a query may decode `+` as a space (form encoding); in a path it is a plus.
TEST(Target, PlusInThePathIsAPlus) {
  auto [path, query] = split_target("/files/a+b%2Bc?q=a+b");
  EXPECT_EQ(path, "/files/a+b+c");
  EXPECT_EQ(query["q"], "a b");
}

TEST(Target, Utf8Validation) {
  EXPECT_TRUE(valid_utf8("caf\xc3\xa9 \xe2\x82\xac \xf0\x9f\x99\x82"));
  EXPECT_FALSE(valid_utf8("caf\xe9"));
  EXPECT_FALSE(valid_utf8("\xc0\xaf"));          // overlong '/'
  EXPECT_FALSE(valid_utf8("\xed\xa0\x80"));      // a surrogate
  EXPECT_FALSE(valid_utf8("\xff"));
}

// Invalid UTF-8 in a path, a query value or the Idempotency-Key: 400 problem+json, nothing left.
TEST_F(RouterTest, InvalidUtf8Is400AndLeavesNothingBehind) {
  start();
  for (const std::string target : {"/v1/jobs/%ff", "/v1/jobs?state=%ff", "/livez%c0%af"}) {
    HttpResponse r = call("GET", target);
    EXPECT_EQ(r.status, 400) << target;
    EXPECT_EQ(r.header("content-type"), "application/problem+json");
    EXPECT_TRUE(json::parse(r.body, nullptr, false).is_object()) << r.body;
  }
  HttpResponse key = call("POST", "/v1/jobs", {{"idempotency-key", "caf\xe9"}}, sphere_ply());
  EXPECT_EQ(key.status, 400);
  EXPECT_NE(key.body.find("Idempotency-Key"), std::string::npos);
  HttpResponse option = call("POST", "/v1/jobs?format=%ff", {}, sphere_ply());
  EXPECT_EQ(option.status, 400);
  EXPECT_TRUE(json::parse(option.body, nullptr, false).is_object());
  EXPECT_TRUE(fs::is_empty(dir_ + "/tmp"));
  EXPECT_TRUE(fs::is_empty(dir_ + "/jobs"));
  EXPECT_TRUE(json::parse(call("GET", "/v1/jobs").body)["jobs"].empty());
}

TEST_F(RouterTest, TwoFilePartsAre400) {
  start();
  const std::string part = "--B\r\nContent-Disposition: form-data; name=\"file\"\r\n\r\n" + sphere_ply() + "\r\n";
  HttpResponse r = call("POST", "/v1/jobs", {{"content-type", "multipart/form-data; boundary=B"}}, part + part + "--B--\r\n");
  EXPECT_EQ(r.status, 400) << r.body;
  EXPECT_NE(r.body.find("two parts named"), std::string::npos) << r.body;
  EXPECT_TRUE(fs::is_empty(dir_ + "/tmp"));
  EXPECT_TRUE(fs::is_empty(dir_ + "/jobs"));
}

// The multipart parser is incremental: any split of the body gives the same file and params.
TEST(Multipart, IncrementalParseIsIndependentOfTheSplit) {
  const std::string file = "ply\n--B not a delimiter\r\n-\r\n--\r\n-B\r--B";
  const std::string body = "preamble\r\n--B\r\nContent-Disposition: form-data; name=\"params\"\r\n\r\n{\"a\":1}\r\n"
                           "--B\r\nContent-Disposition: form-data; name=\"file\"; filename=\"x\"\r\n\r\n" + file +
                           "\r\n--B--\r\nepilogue";
  for (size_t piece : {size_t{1}, size_t{2}, size_t{3}, size_t{7}, body.size()}) {
    std::string got_file, got_params, current;
    MultipartParser::Handler h;
    h.part_begin = [&](std::string_view name) { current = std::string(name); return Status::ok(); };
    h.part_data = [&](std::string_view b) { (current == "file" ? got_file : got_params).append(b); return Status::ok(); };
    h.part_end = [] { return Status::ok(); };
    MultipartParser parser("B", h);
    for (size_t at = 0; at < body.size(); at += piece) ASSERT_TRUE(parser.feed(body.substr(at, piece)).is_ok()) << piece;
    ASSERT_TRUE(parser.finish().is_ok()) << piece;
    EXPECT_EQ(got_file, file) << piece;
    EXPECT_EQ(got_params, "{\"a\":1}") << piece;
  }
  MultipartParser truncated("B", {});
  ASSERT_TRUE(truncated.feed("--B\r\nContent-Disposition: form-data; name=\"file\"\r\n\r\nabc").is_ok());
  EXPECT_FALSE(truncated.finish().is_ok());
}

// --max-points: a PLY header that declares more is refused at upload (413), not failed later.
TEST_F(RouterTest, MaxPointsIsCheckedFromTheHeaderAtUpload) {
  JobManagerOptions options;
  options.max_points = 100;
  start(options);
  HttpResponse r = call("POST", "/v1/jobs", {}, sphere_ply(300));
  EXPECT_EQ(r.status, 413) << r.body;
  EXPECT_NE(r.body.find("--max-points"), std::string::npos);
  EXPECT_TRUE(fs::is_empty(dir_ + "/jobs"));
  EXPECT_EQ(wait_for_end(submit(sphere_ply(50)))["state"], "succeeded");
}

// An input of more points than --stream-points is streamed from the file and voxel-thinned as it
// is read (the CLI's --stream auto): the engine gets the thinned cloud and the whole input's summary,
// and the diagnostics say so. A smaller one is read whole, as before.
TEST_F(RouterTest, LargeInputIsStreamedAndThinnedBeforeTheEngine) {
  struct Seen {
    std::mutex mu;
    std::vector<std::pair<size_t, int64_t>> runs;  // kept points, summary's points read (-1: no summary)
    size_t probes = 0;
  };
  auto seen = std::make_shared<Seen>();
  EngineFn engine = [seen](const PointCloud& c, const QuadrangulateOptions& o, Progress* p, const InputSummary* in) {
    {
      std::lock_guard lock(seen->mu);
      seen->runs.emplace_back(c.size(), in ? in->points : -1);
      if (in) seen->probes = in->probes.size();
    }
    return testing::box_engine(c, o, p, {1, 1ms});
  };
  JobManagerOptions options;
  options.stream_points = 2000;
  start(options, 1ms, engine);

  const std::string big = submit(sphere_ply(20000, 3));
  ASSERT_EQ(wait_for_end(big, 60s)["state"], "succeeded");
  json d = json::parse(testing::read_text_file(store_->diagnostics_path(big)));
  EXPECT_EQ(d["input"]["streamed"], true);
  EXPECT_EQ(d["input"]["points_read"], 20000);
  EXPECT_EQ(d["counts"]["stream_points_read"], 20000);
  const double kept = d["counts"]["stream_points_kept"];
  EXPECT_GT(kept, 100);
  EXPECT_LE(kept, 2000);
  EXPECT_EQ(d["input"]["points"], kept);
  EXPECT_GT(d["counts"]["stream_voxel_edge"].get<double>(), 0);
  EXPECT_EQ(d["cleaning"]["points_in"], 20000);
  EXPECT_EQ(d["cleaning"]["points_out"], kept);

  const std::string small = submit(sphere_ply(1500, 4));
  ASSERT_EQ(wait_for_end(small, 60s)["state"], "succeeded");
  json ds = json::parse(testing::read_text_file(store_->diagnostics_path(small)));
  EXPECT_EQ(ds["input"]["streamed"], false);
  EXPECT_FALSE(ds["counts"].contains("stream_points_read"));
  EXPECT_EQ(ds["input"]["points"], 1500);

  std::lock_guard lock(seen->mu);
  ASSERT_EQ(seen->runs.size(), 2u);
  EXPECT_EQ(seen->runs[0].first, static_cast<size_t>(kept));
  EXPECT_EQ(seen->runs[0].second, 20000);  // the engine measured against the whole input's summary
  EXPECT_EQ(seen->probes, 20000u);         // every point, fewer than the 50k reservoir
  EXPECT_EQ(seen->runs[1], (std::pair<size_t, int64_t>{1500, -1}));
}

TEST_F(RouterTest, HeadWhereverGetAndUnservableAcceptIs406) {
  start();
  for (const char* target : {"/livez", "/readyz", "/metrics", "/openapi.json", "/v1/jobs"}) {
    EXPECT_EQ(call("HEAD", target).status, 200) << target;
  }
  const std::string id = submit(sphere_ply());
  ASSERT_EQ(wait_for_end(id)["state"], "succeeded");
  EXPECT_EQ(call("HEAD", "/v1/jobs/" + id + "/result").kind, HttpResponse::Kind::kFile);
  EXPECT_EQ(call("HEAD", "/v1/jobs/" + id).status, 200);
  HttpResponse bad = call("GET", "/v1/jobs/" + id + "/result", {{"accept", "image/png"}});
  EXPECT_EQ(bad.status, 406) << bad.body;
  EXPECT_EQ(bad.header("content-type"), "application/problem+json");
  EXPECT_EQ(call("GET", "/v1/jobs/" + id + "/result", {{"accept", "*/*"}}).kind, HttpResponse::Kind::kFile);
  EXPECT_EQ(call("GET", "/v1/jobs/" + id + "/result", {{"accept", "model/obj"}}).header("content-type"), "model/obj");
}

// A corrupt or missing job.json: the job stays visible as failed/store_corrupt (not a 404), its
// files are freed after retention; a missing diagnostics file is a 500 that says so.
TEST_F(RouterTest, UnreadableRecordsAreQuarantinedVisibly) {
  JobManagerOptions options;
  options.retention_s = 3600;
  start(options);
  const std::string corrupt = submit(sphere_ply(), "?target_faces=101");
  const std::string missing = submit(sphere_ply(), "?target_faces=102");
  const std::string no_diag = submit(sphere_ply(), "?target_faces=103");
  for (const auto& id : {corrupt, missing, no_diag}) ASSERT_EQ(wait_for_end(id)["state"], "succeeded");
  jobs_->stop();
  testing::write_text_file(store_->job_dir(corrupt) + "/job.json", "{\"id\": tru");
  fs::remove(store_->job_dir(missing) + "/job.json");
  fs::remove(store_->diagnostics_path(no_diag));
  start(options);
  for (const auto& id : {corrupt, missing}) {
    HttpResponse r = call("GET", "/v1/jobs/" + id);
    ASSERT_EQ(r.status, 200) << id;
    json job = json::parse(r.body);
    EXPECT_EQ(job["state"], "failed");
    EXPECT_EQ(job["error"]["code"], "store_corrupt");
    EXPECT_EQ(call("GET", "/v1/jobs/" + id + "/result").status, 409);
  }
  HttpResponse diag = call("GET", "/v1/jobs/" + no_diag + "/diagnostics");
  EXPECT_EQ(diag.status, 500);
  EXPECT_NE(diag.body.find("store_missing_file"), std::string::npos) << diag.body;
  fs::remove(store_->result_path(no_diag, "quads", proto::MeshFormat::kPly));
  EXPECT_EQ(call("GET", "/v1/jobs/" + no_diag + "/result").status, 500);
  // Past retention their files go.
  jobs_->stop();
  JobManagerOptions short_retention;
  short_retention.retention_s = 0.2;
  start(short_retention);
  for (int i = 0; i < 500 && (fs::exists(store_->job_dir(corrupt)) || fs::exists(store_->job_dir(missing))); ++i) {
    std::this_thread::sleep_for(10ms);
  }
  EXPECT_FALSE(fs::exists(store_->job_dir(corrupt)));
  EXPECT_FALSE(fs::exists(store_->job_dir(missing)));
}

// Bounded disk: inputs go when a job ends, results after retention, records one retention later.
TEST_F(RouterTest, FiftyJobsWithShortRetentionLeaveTheStoreAtItsInitialSize) {
  JobManagerOptions options;
  options.retention_s = 0.2;
  options.queue_length = 100;
  start(options, 1ms);
  const int64_t initial = store_->bytes_used();
  std::vector<std::string> ids;
  for (int i = 0; i < 50; ++i) ids.push_back(submit(sphere_ply(200, static_cast<uint64_t>(i + 1))));
  for (const std::string& id : ids) ASSERT_NE(id, "");
  EXPECT_GT(store_->bytes_used(), initial);
  auto disk_bytes = [&] {
    int64_t n = 0;
    for (const auto& e : fs::recursive_directory_iterator(dir_ + "/jobs")) n += e.is_regular_file() ? static_cast<int64_t>(e.file_size()) : 0;
    return n;
  };
  const auto end = std::chrono::steady_clock::now() + 30s;
  while (std::chrono::steady_clock::now() < end && !(fs::is_empty(dir_ + "/jobs") && store_->bytes_used() == initial)) {
    std::this_thread::sleep_for(20ms);
  }
  EXPECT_TRUE(fs::is_empty(dir_ + "/jobs"));
  EXPECT_EQ(disk_bytes(), 0);
  EXPECT_EQ(store_->bytes_used(), initial);
  EXPECT_EQ(call("GET", "/v1/jobs/" + ids[0]).status, 404);
}

// --max-store-bytes: an upload past it is 507 problem+json (before its body is read when the
// length is declared), and nothing is written.
TEST_F(RouterTest, StoreLimitIs507) {
  router_.reset();
  jobs_.reset();
  store_ = std::make_unique<LocalJobStore>(dir_, 20000);
  ASSERT_TRUE(store_->init().is_ok());
  auto engine = [](const PointCloud& c, const QuadrangulateOptions& o, Progress* p) { return testing::box_engine(c, o, p, {2, 1ms}); };
  jobs_ = std::make_unique<JobManager>(*store_, JobManagerOptions{}, engine, logger_, metrics_);
  ASSERT_TRUE(jobs_->start().is_ok());
  router_ = std::make_unique<Router>(*jobs_, *store_, metrics_, config_);
  HttpResponse admitted = call("POST", "/v1/jobs", {{"content-length", "30000"}});
  EXPECT_EQ(admitted.status, 507) << admitted.body;  // refused on the declared length, before any body
  HttpResponse big = call("POST", "/v1/jobs", {}, sphere_ply(3000));
  EXPECT_EQ(big.status, 507) << big.body;
  EXPECT_EQ(big.header("content-type"), "application/problem+json");
  EXPECT_NE(big.body.find("insufficient_storage"), std::string::npos);
  EXPECT_TRUE(fs::is_empty(dir_ + "/tmp"));
  EXPECT_TRUE(fs::is_empty(dir_ + "/jobs"));
  EXPECT_EQ(wait_for_end(submit(sphere_ply(100)))["state"], "succeeded");
  EXPECT_NE(call("GET", "/metrics").body.find("events_total{event=\"store_full\"} 2"), std::string::npos);
}

// One server per data directory.
TEST(Store, ASecondStoreOnTheSameDirectoryIsRefused) {
  const std::string dir = make_temp_dir();
  {
    LocalJobStore first(dir);
    ASSERT_TRUE(first.init().is_ok());
    LocalJobStore second(dir);
    Status s = second.init();
    EXPECT_FALSE(s.is_ok());
    EXPECT_NE(s.message().find("in use by another quadcloud-server"), std::string::npos) << s.message();
  }
  LocalJobStore after(dir);
  EXPECT_TRUE(after.init().is_ok());  // the lock goes with its process (here: its store)
  fs::remove_all(dir);
}

}  // namespace
}  // namespace quadcloud::server
