// The router and job manager without sockets: requests in, responses out, jobs run by a test engine.
#include "router.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <memory>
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
  void start(JobManagerOptions options = {}, std::chrono::milliseconds step_delay = 5ms) {
    router_.reset();
    jobs_.reset();
    store_ = std::make_unique<JobStore>(dir_);
    ASSERT_TRUE(store_->init().is_ok());
    config_.queue_length = options.queue_length;
    auto engine = [step_delay](const PointCloud& c, const QuadrangulateOptions& o, Progress* p) {
      return testing::box_engine(c, o, p, {4, step_delay});
    };
    jobs_ = std::make_unique<JobManager>(*store_, options, engine, logger_, metrics_);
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
  std::unique_ptr<JobStore> store_;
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
  EXPECT_EQ(r.header("allow"), "POST, GET");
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
  // Durable before the 202: the record and input are on disk.
  EXPECT_TRUE(fs::exists(store_->input_path(id)));
  EXPECT_TRUE(fs::exists(store_->job_dir(id) + "/job.json"));

  json done = wait_for_end(id);
  ASSERT_EQ(done["state"], "succeeded") << done.dump();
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
  HttpResponse other_options = call("POST", "/v1/jobs?seed=5", key, sphere_ply(300, 1));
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
    HttpResponse r = call("POST", "/v1/jobs?seed=" + std::to_string(i), {}, sphere_ply());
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
  HttpRequest header_only{"POST", "/v1/jobs", {}, "", "t"};
  EXPECT_TRUE(router_->admit(header_only).has_value());
}

TEST_F(RouterTest, CancelQueuedAndRunningJobs) {
  JobManagerOptions options;
  options.workers = 1;
  start(options, 300ms);
  const std::string running = submit(sphere_ply(), "?seed=1");
  const std::string queued = submit(sphere_ply(), "?seed=2");
  for (int i = 0; i < 200 && json::parse(call("GET", "/v1/jobs/" + running).body)["state"] != "running"; ++i) {
    std::this_thread::sleep_for(5ms);
  }
  HttpResponse q = call("DELETE", "/v1/jobs/" + queued);
  EXPECT_EQ(q.status, 200);
  EXPECT_EQ(json::parse(q.body)["state"], "cancelled");
  const auto t0 = std::chrono::steady_clock::now();
  HttpResponse r = call("DELETE", "/v1/jobs/" + running);
  EXPECT_EQ(r.status, 202);
  json done = wait_for_end(running);
  EXPECT_EQ(done["state"], "cancelled");
  // The engine stopped at its next check, not after its remaining ~1 s of steps.
  EXPECT_LT(std::chrono::steady_clock::now() - t0, 600ms);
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
  for (int i = 0; i < 300 && call("GET", "/v1/jobs/" + id + "/result").status != 410; ++i) std::this_thread::sleep_for(10ms);
  EXPECT_EQ(call("GET", "/v1/jobs/" + id + "/result").status, 410);
  EXPECT_EQ(call("GET", "/v1/jobs/" + id + "/diagnostics").status, 410);
  EXPECT_FALSE(fs::exists(store_->result_path(id, "quads", proto::MeshFormat::kPly)));
  EXPECT_EQ(json::parse(call("GET", "/v1/jobs/" + id).body)["expired"], true);
}

TEST_F(RouterTest, RestartRerunsInterruptedJobsAndKeepsFinishedOnes) {
  start();
  const std::string finished = submit(sphere_ply(), "?seed=1");
  ASSERT_EQ(wait_for_end(finished)["state"], "succeeded");
  const std::string interrupted = submit(sphere_ply(), "?seed=2");
  ASSERT_EQ(wait_for_end(interrupted)["state"], "succeeded");
  const std::string poisoned = submit(sphere_ply(), "?seed=3");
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
  };
  rewrite(interrupted, 1);
  rewrite(poisoned, 3);
  start();
  json rerun = wait_for_end(interrupted);
  EXPECT_EQ(rerun["state"], "succeeded");
  EXPECT_EQ(rerun["attempts"], 2);
  EXPECT_TRUE(fs::exists(store_->result_path(interrupted, "quads", proto::MeshFormat::kDraco)));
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
  for (int i = 0; i < 5; ++i) ids.insert(submit(sphere_ply(), "?seed=" + std::to_string(i)));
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
                           "job_duration_seconds_bucket{le=\"+Inf\"}", "queue_depth ", "jobs_running "}) {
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

}  // namespace
}  // namespace quadcloud::server
