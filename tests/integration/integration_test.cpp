// Integration tests against real server processes on 127.0.0.1 port 0, through curl, the quadcloud
// client, an in-process HTTP client and raw sockets.
//
// Most tests run `quadcloud-test-server` (the real server program with the box test engine, see
// test_server_main.cpp). RealEngine.* runs `quadcloud-server` itself, with quadrangulate().
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <mutex>
#include <nlohmann/json.hpp>
#include <numeric>
#include <regex>
#include <set>

#include "harness.h"
#include "http_client.h"
#include "quadcloud/engine/io.h"
#include "support/shapes.h"

namespace quadcloud::testing {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using namespace std::chrono_literals;

// QUADCLOUD_TEST_SERVER_BIN in the environment overrides the test server (e.g. an ASan build of it).
const std::string kTestServer = std::getenv("QUADCLOUD_TEST_SERVER_BIN") ? std::getenv("QUADCLOUD_TEST_SERVER_BIN")
                                                                         : QUADCLOUD_TEST_SERVER_BIN;
// QUADCLOUD_SERVER_BIN and QUADCLOUD_CLIENT_BIN likewise (scripts/tsan.sh: the programs that link
// the engine come from the Release build, only the test server and this program are under TSan).
const std::string kRealServer = std::getenv("QUADCLOUD_SERVER_BIN") ? std::getenv("QUADCLOUD_SERVER_BIN")
                                                                     : QUADCLOUD_SERVER_BIN;
const std::string kClient = std::getenv("QUADCLOUD_CLIENT_BIN") ? std::getenv("QUADCLOUD_CLIENT_BIN")
                                                                 : QUADCLOUD_CLIENT_BIN;
const std::string kSourceDir = QUADCLOUD_SOURCE_DIR;

std::string ply_text(const PointCloud& cloud) {
  std::string out = "ply\nformat ascii 1.0\nelement vertex " + std::to_string(cloud.size()) +
                    "\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
  char line[96];
  for (const Vec3& p : cloud.positions) {
    std::snprintf(line, sizeof line, "%.6f %.6f %.6f\n", p.x(), p.y(), p.z());
    out += line;
  }
  return out;
}

class Service : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = make_temp_dir();
    ASSERT_FALSE(dir_.empty());
    data_dir_ = dir_ + "/data";
    log_ = dir_ + "/server.log";
    std::ofstream(dir_ + "/sphere.ply") << ply_text(sample_sphere(400, 1.0, 7));
    std::ofstream(dir_ + "/torus.ply") << ply_text(sample_torus(400, 1.0, 0.3, 8));
  }
  void TearDown() override {
    server_.kill_now();
    if (HasFailure()) std::fprintf(stderr, "--- server log (tail) ---\n%s\n", tail(slurp(log_), 4000).c_str());
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  static std::string tail(const std::string& s, size_t n) { return s.size() > n ? s.substr(s.size() - n) : s; }

  void start(std::vector<std::string> extra = {}, std::vector<std::string> env = {}, const std::string& binary = kTestServer) {
    std::vector<std::string> args = {"--listen", "127.0.0.1:0", "--data-dir", data_dir_, "--log-level", "info"};
    args.insert(args.end(), extra.begin(), extra.end());
    std::string error;
    ASSERT_TRUE(server_.start(binary, args, log_, env, &error)) << error;
    client_.emplace(*cli::parse_server_url(server_.url()));
  }

  cli::HttpResult http(const std::string& method, const std::string& target, const std::string& body = "",
                       std::map<std::string, std::string> headers = {}) {
    cli::HttpCall call;
    call.method = method;
    call.target = target;
    call.body = body;
    call.headers = std::move(headers);
    call.timeout_s = 30;
    auto r = client_->send(call);
    EXPECT_TRUE(r.is_ok()) << method << " " << target << ": " << r.status().to_string();
    return r.is_ok() ? *r : cli::HttpResult{};
  }

  std::string submit(const std::string& file, const std::string& query = "") {
    cli::HttpCall call;
    call.method = "POST";
    call.target = "/v1/jobs" + query;
    call.upload_path = file;
    auto r = client_->send(call);
    EXPECT_TRUE(r.is_ok() && r->status == 202) << (r.is_ok() ? r->body : r.status().to_string());
    return r.is_ok() ? json::parse(r->body, nullptr, false).value("id", "") : "";
  }

  json wait_end(const std::string& id, double timeout_s = 20) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    json job;
    while (std::chrono::steady_clock::now() < end) {
      job = json::parse(http("GET", "/v1/jobs/" + id + "?wait=2").body, nullptr, false);
      const std::string state = job.is_object() ? job.value("state", "") : "";
      if (state == "succeeded" || state == "failed" || state == "cancelled") return job;
    }
    return job;
  }

  // Polls the job until it is in `state` (asserting it gets there within `timeout_s`).
  void wait_state(const std::string& id, const std::string& state, double timeout_s = 30) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    std::string now;
    while (std::chrono::steady_clock::now() < end) {
      json job = json::parse(http("GET", "/v1/jobs/" + id).body, nullptr, false);
      now = job.is_object() ? job.value("state", "") : "";
      if (now == state) return;
      std::this_thread::sleep_for(10ms);
    }
    ADD_FAILURE() << "job " << id << " still " << now << ", not " << state << ", after " << timeout_s << " s";
  }

  // Polls `target` until it answers `status` (asserting it does within `timeout_s`).
  void wait_status(const std::string& target, int status, double timeout_s = 30) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    int now = 0;
    while (std::chrono::steady_clock::now() < end) {
      if ((now = http("GET", target).status) == status) return;
      std::this_thread::sleep_for(10ms);
    }
    ADD_FAILURE() << target << " still answers " << now << ", not " << status << ", after " << timeout_s << " s";
  }

  std::string curl(const std::string& args) {
    return run_command("curl -sS " + args, dir_ + "/curl.err").out;
  }

  std::string dir_, data_dir_, log_;
  ServerProcess server_;
  std::optional<cli::HttpClient> client_;
};

TEST_F(Service, CurlHappyPathPlyAndDracoEveryFormat) {
  start();
  // PLY uploads of two shapes, raw body; Draco upload encoded from a generated cylinder.
  std::vector<std::string> ids;
  for (const char* shape : {"sphere", "torus"}) {
    json job = json::parse(curl("--data-binary @" + dir_ + "/" + shape + ".ply '" + server_.url() +
                                "/v1/jobs?target_faces=300'"),
                           nullptr, false);
    ASSERT_TRUE(job.is_object() && job.contains("id")) << job.dump();
    ids.push_back(job["id"]);
  }
  StatusOr<std::vector<uint8_t>> drc = encode_point_cloud(sample_cylinder(500, 0.5, 1.0, 9), FileFormat::kDraco);
  ASSERT_TRUE(drc.is_ok()) << drc.status().to_string();
  std::ofstream(dir_ + "/cylinder.drc", std::ios::binary).write(reinterpret_cast<const char*>(drc->data()), drc->size());
  json draco_job = json::parse(curl("-T " + dir_ + "/cylinder.drc -X POST '" + server_.url() + "/v1/jobs'"), nullptr, false);
  ASSERT_TRUE(draco_job.contains("id")) << draco_job.dump();
  EXPECT_EQ(draco_job["input"]["format"], "draco");
  ids.push_back(draco_job["id"]);

  for (const std::string& id : ids) {
    json done = wait_end(id);
    ASSERT_EQ(done["state"], "succeeded") << done.dump();
    for (const char* fmt : {"ply", "obj", "draco"}) {
      for (const char* mesh : {"quads", "triangles"}) {
        const std::string out = dir_ + "/" + id + "-" + mesh + "." + fmt;
        const std::string headers = curl("-D - -o " + out + " '" + server_.url() + "/v1/jobs/" + id +
                                         "/result?format=" + fmt + "&mesh=" + mesh + "'");
        EXPECT_NE(headers.find("Content-Length: " + std::to_string(fs::file_size(out))), std::string::npos) << headers;
        StatusOr<Mesh> m = read_mesh_file(out);
        ASSERT_TRUE(m.is_ok()) << out << ": " << m.status().to_string();
        EXPECT_EQ(m->face_count(), std::string(mesh) == "quads" ? 6u : 12u) << out;
        if (std::string(mesh) == "quads") {
          for (size_t f = 0; f < m->face_count(); ++f) EXPECT_EQ(m->face_size(f), 4) << out << " face " << f;
        }
      }
    }
    json diag = json::parse(curl("'" + server_.url() + "/v1/jobs/" + id + "/diagnostics'"), nullptr, false);
    EXPECT_GT(diag["input"]["points"].get<int>(), 300) << diag.dump();
  }
}

TEST_F(Service, ClientSubmitWaitGetCancelAndExitCodes) {
  start();
  const std::string env = "QUADCLOUD_SERVER=" + server_.url() + " ";
  const std::string err = dir_ + "/client.err";
  CommandResult sub = run_command(env + kClient + " submit " + dir_ + "/sphere.ply --target-faces 300", err);
  ASSERT_EQ(sub.exit_code, 0) << slurp(err);
  const std::string id = trim_newline(sub.out);
  ASSERT_EQ(id.size(), 25u) << sub.out;
  CommandResult wait = run_command(env + kClient + " wait " + id, err);
  EXPECT_EQ(wait.exit_code, 0) << slurp(err);
  EXPECT_EQ(trim_newline(wait.out), "succeeded");
  CommandResult get = run_command(env + kClient + " get " + id + " --format obj -o " + dir_ + "/out.obj", err);
  ASSERT_EQ(get.exit_code, 0) << slurp(err);
  EXPECT_TRUE(read_mesh_file(dir_ + "/out.obj").is_ok());
  EXPECT_TRUE(fs::exists(dir_ + "/out.diagnostics.json"));
  CommandResult status = run_command(env + kClient + " status " + id, err);
  EXPECT_EQ(json::parse(status.out)["state"], "succeeded");
  // Distinct exit codes: usage 2, rejected input 3, unreachable 5.
  EXPECT_EQ(run_command(env + kClient + " submit", err).exit_code, 2);
  std::ofstream(dir_ + "/garbage.bin") << "not a point cloud";
  EXPECT_EQ(run_command(env + kClient + " submit " + dir_ + "/garbage.bin", err).exit_code, 3);
  EXPECT_EQ(run_command(env + kClient + " status jffffffffffffffffffffffff", err).exit_code, 3);
  EXPECT_EQ(run_command(kClient + " status " + id + " --retries 2 --server http://127.0.0.1:1", err).exit_code, 5);
  EXPECT_EQ(run_command(env + kClient + " cancel " + id, err).exit_code, 0);
  EXPECT_EQ(run_command(env + kClient + " status " + id, err).exit_code, 3);
}

TEST_F(Service, ClientWaitTimesOutAndFailedJobExitsOne) {
  // A 100 s job (5 steps of 20 s), cancelled at the end: still running whenever the test looks.
  start({}, {"QUADCLOUD_TEST_ENGINE_STEP_MS=20000"});
  const std::string env = "QUADCLOUD_SERVER=" + server_.url() + " ";
  const std::string err = dir_ + "/client.err";
  const std::string id = trim_newline(run_command(env + kClient + " submit " + dir_ + "/sphere.ply", err).out);
  EXPECT_EQ(run_command(env + kClient + " wait " + id + " --timeout 0.5", err).exit_code, 4);
  wait_state(id, "running");
  // Ctrl-C stops waiting, not the job; the message says how to resume. (2 s: the client has
  // started and installed its handler by then, even on a loaded machine.)
  EXPECT_EQ(run_command(env + "timeout --preserve-status -s INT 2 " + kClient + " wait " + id, err).exit_code, 130);
  EXPECT_NE(slurp(err).find("quadcloud wait " + id), std::string::npos) << slurp(err);
  EXPECT_EQ(json::parse(http("GET", "/v1/jobs/" + id).body)["state"], "running");
  EXPECT_EQ(run_command(env + kClient + " cancel " + id, err).out, "cancelling\n");
  EXPECT_EQ(run_command(env + kClient + " wait " + id, err).exit_code, 1);
}

TEST_F(Service, ClientWaitDrawsAProgressBarOnATerminal) {
  start({}, {"QUADCLOUD_TEST_ENGINE_STEP_MS=300"});
  const std::string env = "QUADCLOUD_SERVER=" + server_.url() + " ";
  const std::string id = submit(dir_ + "/sphere.ply");
  // script(1) gives the client a pseudo-terminal; plain pipes get one line per change instead.
  CommandResult tty = run_command("script -qec '" + env + kClient + " wait " + id + "' /dev/null");
  EXPECT_EQ(tty.exit_code, 0) << tty.out;
  EXPECT_NE(tty.out.find("\r"), std::string::npos) << tty.out;
  EXPECT_NE(tty.out.find("] 100%"), std::string::npos) << tty.out;
  EXPECT_NE(tty.out.find("#"), std::string::npos) << tty.out;
  const std::string err = dir_ + "/plain.err";
  CommandResult plain = run_command(env + kClient + " wait " + id, err);
  EXPECT_EQ(plain.exit_code, 0);
  EXPECT_EQ(slurp(err).find("\r"), std::string::npos);
  EXPECT_NE(slurp(err).find("succeeded done 100%"), std::string::npos) << slurp(err);
}

TEST_F(Service, ConcurrentJobsAllSucceed) {
  start({"--workers", "3"});
  std::vector<std::string> ids(8);
  std::vector<std::thread> threads;
  for (int i = 0; i < 8; ++i) {
    threads.emplace_back([&, i] { ids[i] = submit(dir_ + (i % 2 ? "/sphere.ply" : "/torus.ply"), "?target_faces=10" + std::to_string(i)); });
  }
  for (auto& t : threads) t.join();
  EXPECT_EQ(std::set<std::string>(ids.begin(), ids.end()).size(), 8u);
  for (const std::string& id : ids) EXPECT_EQ(wait_end(id)["state"], "succeeded") << id;
}

TEST_F(Service, FullQueueAnswers503WithRetryAfter) {
  // 100 s jobs: none ends while the six uploads are made, however slow they are.
  start({"--workers", "1", "--queue-length", "2"}, {"QUADCLOUD_TEST_ENGINE_STEP_MS=20000"});
  int accepted = 0, refused = 0;
  for (int i = 0; i < 6; ++i) {
    const std::string headers =
        curl("-o /dev/null -D - --data-binary @" + dir_ + "/sphere.ply '" + server_.url() + "/v1/jobs?target_faces=10" + std::to_string(i) + "'");
    if (headers.find("HTTP/1.1 202") != std::string::npos) ++accepted;
    if (headers.find("HTTP/1.1 503") != std::string::npos) {
      ++refused;
      EXPECT_NE(headers.find("Retry-After:"), std::string::npos) << headers;
    }
  }
  EXPECT_GE(refused, 3);
  EXPECT_EQ(accepted + refused, 6);
  EXPECT_NE(http("GET", "/metrics").body.find("http_requests_total{route=\"/v1/jobs\",code=\"503\"}"), std::string::npos);
}

TEST_F(Service, CancelReachesTheRunningEngine) {
  // Five steps of 20 s: a job that ends within wait_end's 30 s was stopped by the cancel.
  start({"--workers", "1"}, {"QUADCLOUD_TEST_ENGINE_STEP_MS=20000"});
  const std::string id = submit(dir_ + "/sphere.ply");
  wait_state(id, "running");
  EXPECT_EQ(http("DELETE", "/v1/jobs/" + id).status, 202);
  json done = wait_end(id, 30);
  EXPECT_EQ(done["state"], "cancelled");  // not after the engine's 100 s
}

TEST_F(Service, Kill9AndRestartLosesNothing) {
  const std::vector<std::string> args = {"--workers", "1"};
  const std::vector<std::string> slow = {"QUADCLOUD_TEST_ENGINE_STEP_MS=1000"};  // 5 s jobs
  start(args, slow);
  std::vector<std::string> ids;
  for (int i = 0; i < 4; ++i) ids.push_back(submit(dir_ + "/sphere.ply", "?target_faces=10" + std::to_string(i)));
  ASSERT_EQ(wait_end(ids[0])["state"], "succeeded");
  // Running and past its first step: the engine has started, so the record on disk says running
  // (the API shows "running" a moment before the record is written).
  const auto stepped_by = std::chrono::steady_clock::now() + 30s;
  json one;
  do {
    one = json::parse(http("GET", "/v1/jobs/" + ids[1]).body, nullptr, false);
  } while (!(one.is_object() && one.value("state", "") == "running" &&
             one.value("progress", json::object()).value("fraction", 0.0) > 0) &&
           std::chrono::steady_clock::now() < stepped_by && (std::this_thread::sleep_for(10ms), true));
  ASSERT_EQ(one.value("state", ""), "running") << one.dump();
  EXPECT_EQ(server_.stop(SIGKILL), 128 + SIGKILL);
  start(args);
  for (const std::string& id : ids) {
    json done = wait_end(id);
    EXPECT_EQ(done["state"], "succeeded") << done.dump();
  }
  EXPECT_EQ(json::parse(http("GET", "/v1/jobs/" + ids[1]).body)["attempts"], 2);
  EXPECT_EQ(http("GET", "/v1/jobs/" + ids[0] + "/result").status, 200);  // finished before the crash
}

TEST_F(Service, SigtermDrainsAndExitsZero) {
  // The running job takes 5 x 2 s: the server is still up, draining, while the test looks.
  start({"--workers", "1", "--grace", "30"}, {"QUADCLOUD_TEST_ENGINE_STEP_MS=2000"});
  const std::string running = submit(dir_ + "/sphere.ply", "?target_faces=101");
  const std::string queued = submit(dir_ + "/sphere.ply", "?target_faces=102");
  wait_state(running, "running");
  ::kill(server_.pid(), SIGTERM);
  wait_status("/readyz", 503, 8);
  EXPECT_EQ(http("POST", "/v1/jobs", slurp(dir_ + "/sphere.ply")).status, 503);
  EXPECT_EQ(server_.wait_exit(40), 0);
  // The running job finished within the grace period; the queued one waits on disk for the next start.
  start({"--workers", "1"});
  EXPECT_EQ(json::parse(http("GET", "/v1/jobs/" + running).body)["state"], "succeeded");
  EXPECT_EQ(wait_end(queued)["state"], "succeeded");
}

TEST_F(Service, SigtermPastGraceRequeuesTheRunningJob) {
  start({"--workers", "1", "--grace", "0.2"}, {"QUADCLOUD_TEST_ENGINE_STEP_MS=2000"});
  const std::string id = submit(dir_ + "/sphere.ply");
  wait_state(id, "running");
  EXPECT_EQ(server_.stop(SIGTERM), 0);
  start({"--workers", "1"});
  EXPECT_EQ(wait_end(id)["state"], "succeeded");
}

TEST_F(Service, OversizedContentLengthIs413BeforeTheBody) {
  start({"--max-upload-bytes", "100000"});
  RawConnection c(server_.port());
  ASSERT_TRUE(c.ok());
  c.send_all("POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Length: 999999999\r\n\r\n");
  const std::string answer = c.read_for(3, "\r\n\r\n");
  EXPECT_EQ(answer.rfind("HTTP/1.1 413", 0), 0u) << answer;
  // curl with Expect: 100-continue gets the 413 instead of a 100 and never sends the body.
  std::string big(2'000'000, 'x');  // over 1 MiB: curl sends Expect: 100-continue
  std::ofstream(dir_ + "/big.bin") << "ply\n" << big;
  EXPECT_NE(curl("-o /dev/null -w '%{http_code}' --data-binary @" + dir_ + "/big.bin '" + server_.url() + "/v1/jobs'").find("413"),
            std::string::npos);
}

TEST_F(Service, LargeUploadIsSpooledToDiskNotMemory) {
  start({"--max-upload-bytes", "100000000"});
  {
    std::ofstream big(dir_ + "/big.ply", std::ios::binary);
    big << "ply\n";
    std::string block(1 << 20, 'x');
    for (int i = 0; i < 64; ++i) big << block;
  }
  auto peak_kb = [&] {
    std::istringstream status(slurp("/proc/" + std::to_string(server_.pid()) + "/status"));
    for (std::string line; std::getline(status, line);) {
      if (line.rfind("VmHWM:", 0) == 0) return std::atol(line.c_str() + 6);
    }
    return -1L;
  };
  http("GET", "/livez");
  const long before = peak_kb();
  // A bad option is only noticed after the body: the whole 64 MiB goes through the spool.
  const std::string code = curl("-o /dev/null -w '%{http_code}' --data-binary @" + dir_ + "/big.ply '" + server_.url() +
                                "/v1/jobs?target_faces=1'");
  EXPECT_EQ(code, "400");
  const long after = peak_kb();
  std::printf("peak RSS of the server: %ld kB before, %ld kB after a 64 MiB upload\n", before, after);
  EXPECT_GT(before, 0);
  EXPECT_LT(after - before, 16 * 1024);  // far below the 64 MiB body
  EXPECT_TRUE(fs::is_empty(data_dir_ + "/tmp"));  // the spool file was removed
}

TEST_F(Service, ExpectContinueIsAnswered) {
  start();
  RawConnection c(server_.port());
  const std::string body = slurp(dir_ + "/sphere.ply");
  c.send_all("POST /v1/jobs HTTP/1.1\r\nHost: x\r\nExpect: 100-continue\r\nContent-Length: " + std::to_string(body.size()) + "\r\n\r\n");
  EXPECT_EQ(c.read_for(3, "\r\n\r\n"), "HTTP/1.1 100 Continue\r\n\r\n");
  c.send_all(body);
  EXPECT_EQ(c.read_for(5, "\r\n\r\n").rfind("HTTP/1.1 202", 0), 0u);
}

TEST_F(Service, MalformedFramingIsRejected) {
  start();
  {
    RawConnection c(server_.port());
    c.send_all("POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\nTransfer-Encoding: chunked\r\n\r\n0\r\n\r\n");
    EXPECT_EQ(c.read_for(3, "\r\n\r\n").rfind("HTTP/1.1 400", 0), 0u);
  }
  {
    RawConnection c(server_.port());
    c.send_all("POST /v1/jobs HTTP/1.1\r\nHost: x\r\nTransfer-Encoding: gzip\r\n\r\nabc");
    EXPECT_EQ(c.read_for(3, "\r\n\r\n").rfind("HTTP/1.1 400", 0), 0u);
  }
  {
    // Body shorter than Content-Length, then the client half-closes.
    RawConnection c(server_.port());
    c.send_all("POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Length: 1000\r\n\r\nply\nshort");
    c.shutdown_write();
    const std::string answer = c.read_for(5);
    EXPECT_EQ(answer.rfind("HTTP/1.1 400", 0), 0u) << answer;
    EXPECT_TRUE(c.closed());
  }
  {
    RawConnection c(server_.port());
    c.send_all("GARBAGE\r\n\r\n");
    EXPECT_EQ(c.read_for(3, "\r\n\r\n").rfind("HTTP/1.1 400", 0), 0u);
  }
  {
    RawConnection c(server_.port());
    c.send_all("GET /" + std::string(40000, 'a') + " HTTP/1.1\r\nHost: x\r\n\r\n");
    EXPECT_EQ(c.read_for(3, "\r\n\r\n").rfind("HTTP/1.1 431", 0), 0u);
  }
  EXPECT_EQ(http("GET", "/v2/nothing").status, 404);
  EXPECT_EQ(http("PATCH", "/v1/jobs").status, 405);
  EXPECT_EQ(http("POST", "/v1/jobs", "\x7f" "ELF garbage").status, 415);
  EXPECT_EQ(http("POST", "/v1/jobs", "").status, 400);
  // A truncated PLY is accepted (the header sniffs as PLY) and fails with a reason.
  cli::HttpResult truncated = http("POST", "/v1/jobs", "ply\nformat binary_little_endian 1.0\nelement vertex 1000\n"
                                                     "property float x\nproperty float y\nproperty float z\nend_header\n\x01\x02");
  ASSERT_EQ(truncated.status, 202);
  json done = wait_end(json::parse(truncated.body)["id"]);
  EXPECT_EQ(done["state"], "failed");
  EXPECT_EQ(done["error"]["code"], "parse_error") << done.dump();
  EXPECT_EQ(http("GET", "/livez").status, 200);  // and the server is still fine
}

TEST_F(Service, SlowUploaderTimesOutWhileOthersAreServed) {
  start({"--body-timeout", "1.5", "--idle-timeout", "1", "--header-timeout", "1"});
  RawConnection slow(server_.port());
  slow.send_all("POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Length: 100000\r\n\r\nply\n");
  RawConnection slow_header(server_.port());
  slow_header.send_all("GET /livez HTTP/1.1\r\n");
  const auto t0 = std::chrono::steady_clock::now();
  std::atomic<bool> stop{false};
  std::thread trickle([&] {
    while (!stop && slow.send_all("x")) std::this_thread::sleep_for(200ms);  // 5 bytes/s: never idle, too slow
  });
  // Others are served while the slow upload is still open (it lasts at least --body-timeout).
  int served = 0, tried = 0;
  while (served < 3 && std::chrono::steady_clock::now() - t0 < 1s) {
    ++tried;
    if (http("GET", "/livez").status == 200) ++served;
    std::this_thread::sleep_for(20ms);
  }
  EXPECT_EQ(served, tried);
  EXPECT_GE(served, 1);
  slow.read_for(15);
  EXPECT_TRUE(slow.closed());  // the 100000 bytes would take hours at this pace
  stop = true;
  trickle.join();
  slow_header.read_for(10);
  EXPECT_TRUE(slow_header.closed());  // an unfinished header is dropped after --header-timeout
}

TEST_F(Service, ClientThatNeverReadsIsDropped) {
  start({"--idle-timeout", "1"});
  // Pipeline many requests for a 20 KB document and never read: the server's write stalls, times out.
  RawConnection reader(server_.port(), 4096);
  std::string requests;
  for (int i = 0; i < 2000; ++i) requests += "GET /openapi.json HTTP/1.1\r\nHost: x\r\n\r\n";
  std::thread writer([&] { reader.send_all(requests); });
  std::this_thread::sleep_for(300ms);
  EXPECT_EQ(http("GET", "/livez").status, 200);  // others are served meanwhile
  std::this_thread::sleep_for(1500ms);
  // Now drain what the kernel buffered: the server must have closed the connection.
  std::string got = reader.read_for(5);
  EXPECT_TRUE(reader.closed());
  EXPECT_LT(got.size(), 2000u * 20000u);
  writer.join();
  EXPECT_EQ(http("GET", "/livez").status, 200);
}

TEST_F(Service, ProgressStreamsEndWithTheOutcome) {
  start({"--heartbeat", "0.2", "--workers", "1"}, {"QUADCLOUD_TEST_ENGINE_STEP_MS=150"});
  const std::string id = submit(dir_ + "/sphere.ply");
  const std::string ndjson = curl("-N '" + server_.url() + "/v1/jobs/" + id + "/events'");
  std::vector<json> lines;
  std::istringstream in(ndjson);
  for (std::string line; std::getline(in, line);) lines.push_back(json::parse(line));
  ASSERT_GE(lines.size(), 3u) << ndjson;
  EXPECT_EQ(lines.back()["type"], "end");
  EXPECT_EQ(lines.back()["state"], "succeeded");
  double last = -1;
  for (const json& l : lines) {
    if (l["type"] == "progress" && l["stage"] == "box") {
      EXPECT_GE(l["fraction"].get<double>(), last);
      last = l["fraction"];
    }
  }
  const std::string sse = curl("-N -H 'Accept: text/event-stream' -H 'Last-Event-ID: 3' '" + server_.url() + "/v1/jobs/" + id + "/events'");
  EXPECT_NE(sse.find("event: end\n"), std::string::npos) << sse;
  EXPECT_NE(sse.find("\"state\":\"succeeded\""), std::string::npos);
  // A heartbeat while nothing changes: the job waits in the queue behind another.
  submit(dir_ + "/sphere.ply", "?target_faces=101");
  const std::string slow_id = submit(dir_ + "/torus.ply");
  RawConnection c(server_.port());
  c.send_all("GET /v1/jobs/" + slow_id + "/events HTTP/1.1\r\nHost: x\r\nAccept: text/event-stream\r\n\r\n");
  const std::string stream = c.read_for(5, "event: end");
  EXPECT_NE(stream.find(": heartbeat"), std::string::npos) << stream;
}

TEST_F(Service, IdempotencyKeyThroughHttp) {
  start();
  const std::string body = slurp(dir_ + "/sphere.ply");
  cli::HttpResult a = http("POST", "/v1/jobs", body, {{"Idempotency-Key", "abc"}});
  cli::HttpResult b = http("POST", "/v1/jobs", body, {{"Idempotency-Key", "abc"}});
  cli::HttpResult c = http("POST", "/v1/jobs", slurp(dir_ + "/torus.ply"), {{"Idempotency-Key", "abc"}});
  EXPECT_EQ(a.status, 202);
  EXPECT_EQ(b.status, 200);
  EXPECT_EQ(json::parse(a.body)["id"], json::parse(b.body)["id"]);
  EXPECT_EQ(c.status, 422);
  EXPECT_EQ(c.header("content-type"), "application/problem+json");
}

TEST_F(Service, ExpiredResultsAre410AfterRestartToo) {
  start({"--retention", "0.5"});
  const std::string id = submit(dir_ + "/sphere.ply");
  ASSERT_EQ(wait_end(id)["state"], "succeeded");
  EXPECT_EQ(http("GET", "/v1/jobs/" + id + "/result").status, 200);
  wait_status("/v1/jobs/" + id + "/result", 410, 10);
  EXPECT_EQ(server_.stop(SIGTERM), 0);
  // The record itself goes one retention after its results: restarted with a longer retention the
  // server keeps it however long the restart takes (under ThreadSanitizer it took over the 0.5 s a
  // second 0.5 s retention would have left, and the record was pruned: 404).
  start({"--retention", "60"});
  EXPECT_EQ(http("GET", "/v1/jobs/" + id + "/result").status, 410);
}

TEST_F(Service, ConnectionLimitAnswers503) {
  start({"--max-connections", "2"});
  RawConnection a(server_.port()), b(server_.port());
  // Once b is answered, the server has accepted a too (the listen queue is in order): both count.
  b.send_all("GET /livez HTTP/1.1\r\nHost: x\r\n\r\n");
  ASSERT_EQ(b.read_for(10, "\r\n\r\n").rfind("HTTP/1.1 200", 0), 0u);
  RawConnection c(server_.port());
  const std::string refused = c.read_for(3, "\r\n\r\n");
  EXPECT_EQ(refused.rfind("HTTP/1.1 503", 0), 0u) << refused;
  EXPECT_NE(refused.find("Retry-After"), std::string::npos);
  a.send_all("GET /livez HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n");
  EXPECT_EQ(a.read_for(3).rfind("HTTP/1.1 200", 0), 0u);
}

TEST_F(Service, LongPollAnswersWhenTheJobEnds) {
  start({}, {"QUADCLOUD_TEST_ENGINE_STEP_MS=400"});
  const std::string id = submit(dir_ + "/sphere.ply");
  json before = json::parse(http("GET", "/v1/jobs/" + id).body);
  ASSERT_NE(before["state"], "succeeded") << "the 2 s job ended before the first look";
  const auto t0 = std::chrono::steady_clock::now();
  json job = json::parse(http("GET", "/v1/jobs/" + id + "?wait=60").body);
  EXPECT_EQ(job["state"], "succeeded");  // it waited for the end ...
  EXPECT_LT(std::chrono::steady_clock::now() - t0, 30s);  // ... and answered then, not after 60 s
  const auto t1 = std::chrono::steady_clock::now();
  EXPECT_EQ(http("GET", "/v1/jobs/" + id + "?wait=60").status, 200);
  EXPECT_LT(std::chrono::steady_clock::now() - t1, 30s);  // already done: no wait
}

TEST_F(Service, LogsAreJsonLinesWithRequestAndJobIds) {
  start();
  const std::string id = submit(dir_ + "/sphere.ply");
  wait_end(id);
  http("GET", "/livez", "", {{"X-Request-Id", "trace-42"}});
  EXPECT_EQ(server_.stop(SIGTERM), 0);
  std::istringstream in(slurp(log_));
  int lines = 0;
  bool request_with_id = false, job_line = false;
  for (std::string line; std::getline(in, line); ++lines) {
    json j = json::parse(line, nullptr, false);
    ASSERT_TRUE(j.is_object()) << line;
    EXPECT_TRUE(j.contains("ts") && j.contains("level") && j.contains("msg")) << line;
    if (j["msg"] == "request" && j.value("request_id", "") == "trace-42") request_with_id = true;
    if (j.value("job_id", "") == id && j["msg"] == "job ended") job_line = true;
  }
  EXPECT_GT(lines, 3);
  EXPECT_TRUE(request_with_id);
  EXPECT_TRUE(job_line);
}

// A canned HTTP server on 127.0.0.1: answers the i-th connection with responses[i] and closes.
class CannedServer {
 public:
  explicit CannedServer(std::vector<std::string> responses) : responses_(std::move(responses)) {
    fd_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    bind(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr);
    listen(fd_, 8);
    socklen_t len = sizeof addr;
    getsockname(fd_, reinterpret_cast<sockaddr*>(&addr), &len);
    port_ = ntohs(addr.sin_port);
    thread_ = std::thread([this] {
      for (const std::string& response : responses_) {
        int c = accept(fd_, nullptr, nullptr);
        if (c < 0) return;
        const auto accepted = std::chrono::steady_clock::now();
        char buf[65536];
        std::string request;
        while (request.find("\r\n\r\n") == std::string::npos) {
          ssize_t n = recv(c, buf, sizeof buf, 0);
          if (n <= 0) break;
          request.append(buf, static_cast<size_t>(n));
        }
        {
          std::lock_guard lock(mutex_);
          times_.push_back(accepted);
          requests_.push_back(request);
        }
        send(c, response.data(), response.size(), MSG_NOSIGNAL);
        close(c);
      }
    });
  }
  ~CannedServer() {
    shutdown(fd_, SHUT_RDWR);
    close(fd_);
    if (thread_.joinable()) thread_.join();
  }
  int port() const { return port_; }
  std::vector<std::chrono::steady_clock::time_point> times() const {
    std::lock_guard lock(mutex_);
    return times_;
  }
  std::vector<std::string> requests() const {
    std::lock_guard lock(mutex_);
    return requests_;
  }

 private:
  mutable std::mutex mutex_;  // the accept thread writes what the test reads
  std::vector<std::chrono::steady_clock::time_point> times_;
  std::vector<std::string> requests_;
  std::vector<std::string> responses_;
  int fd_ = -1;
  int port_ = 0;
  std::thread thread_;
};

TEST(Client, RetriesHonourRetryAfterAndKeepTheIdempotencyKey) {
  const std::string busy = "HTTP/1.1 503 Service Unavailable\r\nRetry-After: 1\r\nContent-Length: 0\r\nConnection: close\r\n\r\n";
  const std::string body = R"({"id":"j0123456789abcdef01234567","state":"queued"})";
  const std::string accepted = "HTTP/1.1 202 Accepted\r\nContent-Type: application/json\r\nContent-Length: " +
                               std::to_string(body.size()) + "\r\nConnection: close\r\n\r\n" + body;
  const std::string dir = make_temp_dir();
  std::ofstream(dir + "/s.ply") << ply_text(sample_sphere(50, 1.0, 3));
  {
    CannedServer fake({busy, busy, accepted});
    CommandResult r = run_command(kClient + " submit " + dir + "/s.ply --server http://127.0.0.1:" +
                                  std::to_string(fake.port()), dir + "/err");
    EXPECT_EQ(r.exit_code, 0) << slurp(dir + "/err");
    EXPECT_EQ(trim_newline(r.out), "j0123456789abcdef01234567");
    const auto times = fake.times();
    const auto requests = fake.requests();
    ASSERT_EQ(times.size(), 3u);
    EXPECT_GE(times[1] - times[0], 950ms);  // slept Retry-After, not the 0.5 s backoff
    // Every try carried the same Idempotency-Key.
    std::regex key("Idempotency-Key: ([0-9a-f-]+)");
    std::smatch m0, m2;
    ASSERT_TRUE(std::regex_search(requests[0], m0, key));
    ASSERT_TRUE(std::regex_search(requests[2], m2, key));
    EXPECT_EQ(m0[1], m2[1]);
  }
  {
    CannedServer fake({busy, busy});
    CommandResult r = run_command(kClient + " status j0123456789abcdef01234567 --retries 2 --server http://127.0.0.1:" +
                                  std::to_string(fake.port()), dir + "/err");
    EXPECT_EQ(r.exit_code, 5);  // overloaded after retries
  }
  std::error_code ec;
  fs::remove_all(dir, ec);
}

TEST(Client, ServerBeforeOrAfterTheCommand) {
  const std::string body = R"({"id":"j0123456789abcdef01234567","state":"queued"})";
  const std::string ok = "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: " +
                         std::to_string(body.size()) + "\r\nConnection: close\r\n\r\n" + body;
  const std::string dir = make_temp_dir();
  for (const std::string& form : {std::string("--server URL status ID"), std::string("--server=URL status ID"),
                                  std::string("status ID --server URL"), std::string("status --server URL ID")}) {
    CannedServer fake({ok});
    std::string args = std::regex_replace(form, std::regex("URL"), "http://127.0.0.1:" + std::to_string(fake.port()));
    args = std::regex_replace(args, std::regex("ID"), "j0123456789abcdef01234567");
    // An unreachable QUADCLOUD_SERVER: only the --server given reaches the canned server.
    CommandResult r = run_command("QUADCLOUD_SERVER=http://127.0.0.1:1 " + kClient + " " + args + " --retries 1",
                                  dir + "/err");
    EXPECT_EQ(r.exit_code, 0) << form << ": " << slurp(dir + "/err");
    EXPECT_NE(r.out.find("queued"), std::string::npos) << form << ": " << r.out;
    ASSERT_EQ(fake.requests().size(), 1u) << form;
    EXPECT_EQ(fake.requests()[0].rfind("GET /v1/jobs/j0123456789abcdef01234567 ", 0), 0u) << fake.requests()[0];
  }
  EXPECT_EQ(run_command(kClient + " --server", dir + "/err").exit_code, 2);
  std::error_code ec;
  fs::remove_all(dir, ec);
}

TEST(Client, EveryCommandChecksTheJobIdBeforeAnyRequest) {
  const std::string dir = make_temp_dir();
  for (const char* command : {"status", "wait", "get", "cancel"}) {
    for (const char* id : {"notanid", "j0123456789ABCDEF01234567", "j0123456789abcdef0123456", "..%2f"}) {
      CannedServer fake({"HTTP/1.1 500 No\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"});
      CommandResult r = run_command(kClient + " --server http://127.0.0.1:" + std::to_string(fake.port()) + " " +
                                        command + " '" + id + "' --retries 1",
                                    dir + "/err");
      EXPECT_EQ(r.exit_code, 2) << command << " " << id;
      EXPECT_TRUE(fake.requests().empty()) << command << " " << id << " reached the server";
    }
  }
  EXPECT_NE(slurp(dir + "/err").find("bad job id"), std::string::npos);
  std::error_code ec;
  fs::remove_all(dir, ec);
}

TEST(ServerProgram, BadCommandLinesExitTwo) {
  EXPECT_EQ(run_command(kTestServer + " --workers 0").exit_code, 2);
  EXPECT_EQ(run_command(kTestServer + " --listen nonsense").exit_code, 2);
  EXPECT_EQ(run_command(kTestServer + " --no-such-flag").exit_code, 2);
  EXPECT_EQ(run_command(kTestServer + " --help").exit_code, 0);
}

// The exact commands of README.md (its ```sh blocks), run in order against a real server.
TEST_F(Service, ReadmeCommandsRun) {
  start();
  std::string readme = slurp(kSourceDir + "/README.md");
  ASSERT_FALSE(readme.empty());
  std::string script = "set -euo pipefail\n";
  std::regex block("```sh\n([\\s\\S]*?)```");
  int blocks = 0;
  for (std::sregex_iterator it(readme.begin(), readme.end(), block), end; it != end; ++it, ++blocks) {
    script += (*it)[1].str() + "\n";
  }
  ASSERT_GE(blocks, 2);
  std::ofstream(dir_ + "/readme.sh") << script;
  fs::copy_file(dir_ + "/sphere.ply", dir_ + "/scan.ply");
  const std::string client_dir = fs::path(kClient).parent_path().string();
  CommandResult r = run_command("cd " + dir_ + " && PATH=" + client_dir + ":$PATH QUADCLOUD_SERVER=" + server_.url() +
                                    " bash readme.sh",
                                dir_ + "/readme.err");
  EXPECT_EQ(r.exit_code, 0) << "stdout:\n" << r.out << "\nstderr:\n" << slurp(dir_ + "/readme.err");
  EXPECT_TRUE(fs::exists(dir_ + "/scan-quads.ply"));
}

// A bounded load test: several concurrent clients, mixed status polls and small jobs. No errors but
// documented 503s, no leak in open files or memory. Scale with QUADCLOUD_LOAD_REQUESTS.
TEST_F(Service, LoadMixedPollsAndSmallJobs) {
  start({"--workers", "2", "--queue-length", "16"}, {"QUADCLOUD_TEST_ENGINE_STEPS=1", "QUADCLOUD_TEST_ENGINE_STEP_MS=5"});
  const char* env = std::getenv("QUADCLOUD_LOAD_REQUESTS");
  const int total = env ? std::atoi(env) : 400;
  const int clients = 6;
  const std::string body = slurp(dir_ + "/sphere.ply");
  const std::string seed_job = submit(dir_ + "/sphere.ply");
  wait_end(seed_job);
  http("GET", "/livez");
  const int fds_before = server_.open_fds();
  const long rss_before = server_.rss_kb();
  std::atomic<int> next{0}, ok{0}, refused{0}, errors{0};
  std::mutex mu;
  std::vector<double> latencies;
  std::vector<std::string> error_notes;
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<std::thread> threads;
  for (int c = 0; c < clients; ++c) {
    threads.emplace_back([&, c] {
      cli::HttpClient client(*cli::parse_server_url(server_.url()));
      std::vector<double> mine;
      for (int i; (i = next++) < total;) {
        cli::HttpCall call;
        const bool job = i % 10 == 0;
        if (job) {
          call.method = "POST";
          call.target = "/v1/jobs?target_faces=10" + std::to_string(i);
          call.body = body;
        } else {
          call.target = i % 3 == 0 ? "/v1/jobs?limit=5" : "/v1/jobs/" + seed_job;
        }
        const auto s = std::chrono::steady_clock::now();
        auto r = client.send(call);
        mine.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - s).count());
        if (!r.is_ok()) {
          ++errors;
          std::lock_guard lock(mu);
          error_notes.push_back(r.status().to_string());
        } else if (r->status == 503 && job) {
          ++refused;
        } else if (r->status == (job ? 202 : 200)) {
          ++ok;
        } else {
          ++errors;
          std::lock_guard lock(mu);
          error_notes.push_back(std::to_string(r->status) + " " + r->body.substr(0, 200));
        }
      }
      std::lock_guard lock(mu);
      latencies.insert(latencies.end(), mine.begin(), mine.end());
      (void)c;
    });
  }
  for (auto& t : threads) t.join();
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  // Let the jobs finish, then compare resources.
  const auto idle_by = std::chrono::steady_clock::now() + 60s;
  auto busy = [&] {
    const json r = json::parse(http("GET", "/readyz").body, nullptr, false);
    return !r.is_object() || r.value("jobs_running", 1) + r.value("queue_depth", 1) > 0;
  };
  while (busy() && std::chrono::steady_clock::now() < idle_by) std::this_thread::sleep_for(20ms);
  ASSERT_FALSE(busy()) << "jobs still running or queued after 60 s";
  const int fds_after = server_.open_fds();
  const long rss_after = server_.rss_kb();
  std::sort(latencies.begin(), latencies.end());
  auto pct = [&](double p) { return latencies[std::min(latencies.size() - 1, static_cast<size_t>(p * latencies.size()))]; };
  std::printf("load: %d requests, %d clients, %.2f s, %.0f req/s; latency ms p50 %.2f p90 %.2f p99 %.2f max %.2f; "
              "ok %d, 503 %d, errors %d; fds %d -> %d; rss %ld -> %ld kB\n",
              total, clients, seconds, total / seconds, pct(0.5), pct(0.9), pct(0.99), latencies.back(), ok.load(),
              refused.load(), errors.load(), fds_before, fds_after, rss_before, rss_after);
  EXPECT_EQ(errors.load(), 0) << (error_notes.empty() ? "" : error_notes.front());
  EXPECT_EQ(ok + refused, total);
  EXPECT_LE(fds_after, fds_before + 2);
  EXPECT_LT(rss_after - rss_before, 64 * 1024) << "RSS grew by more than 64 MB";
}

// REAL ENGINE: the shipped quadcloud-server with quadrangulate() on a small generated sphere.
// Passes once the engine (engine/src/quadrangulate.cpp) has landed.
// Adversarial 3: after one complete request, the next request's header is timed from its first
// byte by --header-timeout (and each stall by --idle-timeout), not by --keepalive-timeout.
TEST_F(Service, KeepAliveHeaderIsTimedFromItsFirstByte) {
  start({"--header-timeout", "1", "--idle-timeout", "30", "--keepalive-timeout", "30"});
  RawConnection c(server_.port());
  ASSERT_TRUE(c.ok());
  ASSERT_TRUE(c.send_all("GET /livez HTTP/1.1\r\nHost: x\r\n\r\n"));
  const std::string first = c.read_for(3, "\"ok\"");
  ASSERT_EQ(first.rfind("HTTP/1.1 200", 0), 0u) << first;
  const auto t0 = std::chrono::steady_clock::now();
  ASSERT_TRUE(c.send_all("GET /livez HTTP/1.1\r\nHo"));
  // Trickle bytes well within the idle timeout: only the header deadline can end this.
  for (int i = 0; i < 40 && !c.closed(); ++i) {
    c.send_all("o");
    c.read_for(0.1);
  }
  c.read_for(5);
  const double waited = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_TRUE(c.closed()) << "connection still open after " << waited << " s";
  EXPECT_LT(waited, 8.0);
}

// Adversarial 4: a second server on the same --data-dir refuses to start, with a clear message.
TEST_F(Service, SecondServerOnTheSameDataDirRefuses) {
  start();
  ServerProcess second;
  std::string error;
  EXPECT_FALSE(second.start(kTestServer, {"--listen", "127.0.0.1:0", "--data-dir", data_dir_}, dir_ + "/second.log", {}, &error));
  second.wait_exit(10);
  EXPECT_NE(slurp(dir_ + "/second.log").find("in use by another quadcloud-server"), std::string::npos)
      << slurp(dir_ + "/second.log");
  EXPECT_EQ(wait_end(submit(dir_ + "/sphere.ply"))["state"], "succeeded");  // the first one is unharmed
}

// Adversarial 8: RFC 9112 wants exactly one Host in HTTP/1.1; HEAD is answered wherever GET is.
TEST_F(Service, HostIsRequiredOnceAndHeadIsServed) {
  start();
  for (const std::string request : {"GET /livez HTTP/1.1\r\n\r\n", "GET /livez HTTP/1.1\r\nHost: a\r\nHost: b\r\n\r\n"}) {
    RawConnection c(server_.port());
    c.send_all(request);
    const std::string answer = c.read_for(3, "\r\n\r\n");
    EXPECT_EQ(answer.rfind("HTTP/1.1 400", 0), 0u) << answer;
  }
  RawConnection old(server_.port());
  old.send_all("GET /livez HTTP/1.0\r\n\r\n");
  EXPECT_EQ(old.read_for(3, "\r\n\r\n").rfind("HTTP/1.1 200", 0), 0u);
  RawConnection head(server_.port());
  head.send_all("HEAD /livez HTTP/1.1\r\nHost: x\r\n\r\nGET /livez HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n");
  const std::string both = head.read_for(3);
  EXPECT_EQ(both.rfind("HTTP/1.1 200", 0), 0u) << both;
  // The HEAD answer has the GET's Content-Length and no body: the next answer follows at once.
  const size_t second = both.find("HTTP/1.1 200", 10);
  ASSERT_NE(second, std::string::npos) << both;
  EXPECT_EQ(both.substr(second - 4, 4), "\r\n\r\n");
  EXPECT_NE(both.substr(0, second).find("Content-Length: "), std::string::npos);
}

// Results: Content-Length (no chunking), a Range resumes a download, HEAD on results.
TEST_F(Service, ResultsHaveContentLengthAndHonourRange) {
  start();
  const std::string id = submit(dir_ + "/sphere.ply", "?format=obj");
  ASSERT_EQ(wait_end(id)["state"], "succeeded");
  const std::string url = "'" + server_.url() + "/v1/jobs/" + id + "/result'";
  const std::string whole = curl(url);
  ASSERT_GT(whole.size(), 100u);
  const std::string headers = curl("-D - -o /dev/null " + url);
  EXPECT_NE(headers.find("Content-Length: " + std::to_string(whole.size())), std::string::npos) << headers;
  EXPECT_EQ(headers.find("chunked"), std::string::npos) << headers;
  EXPECT_NE(headers.find("Accept-Ranges: bytes"), std::string::npos);
  const std::string tail = curl("-H 'Range: bytes=100-' " + url);
  EXPECT_EQ(tail, whole.substr(100));
  const std::string part = curl("-D - -H 'Range: bytes=10-19' " + url);
  EXPECT_NE(part.find("206 Partial Content"), std::string::npos) << part;
  EXPECT_NE(part.find("Content-Range: bytes 10-19/" + std::to_string(whole.size())), std::string::npos) << part;
  EXPECT_EQ(part.substr(part.size() - 10), whole.substr(10, 10));
  EXPECT_NE(curl("-o /dev/null -w '%{http_code}' -H 'Range: bytes=999999-' " + url).find("416"), std::string::npos);
  const std::string head = curl("-I " + url);
  EXPECT_NE(head.find("HTTP/1.1 200"), std::string::npos) << head;
  EXPECT_NE(head.find("Content-Length: " + std::to_string(whole.size())), std::string::npos) << head;
}

// The connection limit is counted at accept: a burst of connections cannot overshoot it.
TEST_F(Service, ConnectionLimitHoldsUnderABurst) {
  start({"--max-connections", "4", "--io-threads", "4"});
  std::vector<std::unique_ptr<RawConnection>> burst;
  for (int i = 0; i < 200; ++i) burst.push_back(std::make_unique<RawConnection>(server_.port()));
  int served = 0, refused = 0;
  for (auto& c : burst) c->send_all("GET /livez HTTP/1.1\r\nHost: x\r\n\r\n");
  for (auto& c : burst) {
    const std::string answer = c->read_for(3, "\r\n\r\n");
    if (answer.rfind("HTTP/1.1 200", 0) == 0) ++served;
    if (answer.rfind("HTTP/1.1 503", 0) == 0) ++refused;
  }
  EXPECT_LE(served, 4);
  EXPECT_EQ(served + refused, 200);
}

// Adversarial 9: on a drain past its grace, open event streams get their end message, the log of a
// requeued job has a sane duration and "stopped" counts every job left queued on disk.
TEST_F(Service, DrainEndsStreamsAndCountsWhatIsLeft) {
  start({"--workers", "1", "--grace", "0"}, {"QUADCLOUD_TEST_ENGINE_STEPS=100", "QUADCLOUD_TEST_ENGINE_STEP_MS=100"});
  const std::string running = submit(dir_ + "/sphere.ply", "?target_faces=101");
  submit(dir_ + "/sphere.ply", "?target_faces=102");
  submit(dir_ + "/sphere.ply", "?target_faces=103");
  for (int i = 0; i < 500 && json::parse(http("GET", "/v1/jobs/" + running).body)["state"] != "running"; ++i) {
    std::this_thread::sleep_for(10ms);
  }
  RawConnection stream(server_.port());
  stream.send_all("GET /v1/jobs/" + running + "/events HTTP/1.1\r\nHost: x\r\n\r\n");
  ASSERT_NE(stream.read_for(5, "\"type\":\"progress\"").find("progress"), std::string::npos);
  ::kill(server_.pid(), SIGTERM);
  const std::string rest = stream.read_for(15, "0\r\n\r\n");
  EXPECT_NE(rest.find("\"type\":\"end\""), std::string::npos) << rest;
  EXPECT_NE(rest.find("server_stopping"), std::string::npos) << rest;
  EXPECT_EQ(server_.wait_exit(20), 0);
  const std::string log = slurp(log_);
  std::smatch m;
  ASSERT_TRUE(std::regex_search(log, m, std::regex("\"queued_on_disk\":(\\d+)"))) << log;
  EXPECT_EQ(m[1], "3");
  ASSERT_TRUE(std::regex_search(log, m, std::regex("\"msg\":\"job ended\"[^\\n]*\"seconds\":([0-9.e+]+)|\"seconds\":([0-9.e+]+)[^\\n]*job ended")))
      << log;
  const double seconds = std::stod(m[1].matched ? m[1].str() : m[2].str());
  EXPECT_LT(seconds, 60.0);
  EXPECT_GE(seconds, 0.0);
}

// The waiters are woken by the change, not by a poll: a long-poll answers within moments of the
// end, and an event stream carries every progress step of the job.
TEST_F(Service, EventStreamsCarryEveryStep) {
  start({}, {"QUADCLOUD_TEST_ENGINE_STEPS=20", "QUADCLOUD_TEST_ENGINE_STEP_MS=30"});
  const std::string id = submit(dir_ + "/sphere.ply");
  const std::string events = curl("-N '" + server_.url() + "/v1/jobs/" + id + "/events'");
  std::set<double> fractions;
  std::istringstream lines(events);
  for (std::string line; std::getline(lines, line);) {
    json e = json::parse(line, nullptr, false);
    if (e.is_object() && e.value("type", "") == "progress" && e.value("stage", "") == "box") fractions.insert(e.value("fraction", -1.0));
  }
  EXPECT_GE(fractions.size(), 15u) << events;  // 20 steps of 30 ms: a 100 ms poll would see about 6
  EXPECT_NE(events.find("\"type\":\"end\""), std::string::npos);
}

// Priority (a): two large uploads (one multipart) in flight with one I/O thread do not stall
// /livez or GET /v1/jobs/{id}: p99 over many samples under a generous bound (the goal is 50 ms; the
// bench script bench/upload_latency.py measures it with 400 MB uploads).
TEST_F(Service, LargeUploadsDoNotStallOtherRequests) {
  start({"--io-threads", "1", "--max-upload-bytes", "1000000000"});
  const std::string job = submit(dir_ + "/sphere.ply");
  wait_end(job);
  constexpr size_t kMiB = 1 << 20;
  constexpr size_t kUploadMiB = 160;
  const std::string header = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
  std::string block(kMiB, '\n');
  std::atomic<bool> done{false};
  auto upload = [&](bool multipart, std::string* answer) {
    RawConnection c(server_.port());
    const std::string pre = multipart ? "--BOUND\r\nContent-Disposition: form-data; name=\"file\"\r\n\r\n" + header : header;
    const std::string post = multipart ? "\r\n--BOUND--\r\n" : "";
    const size_t length = pre.size() + kUploadMiB * kMiB + post.size();
    c.send_all("POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Length: " + std::to_string(length) +
               (multipart ? "\r\nContent-Type: multipart/form-data; boundary=BOUND" : "") + "\r\n\r\n" + pre);
    for (size_t i = 0; i < kUploadMiB; ++i) c.send_all(block);
    c.send_all(post);
    *answer = c.read_for(60, "}");
  };
  std::string a1, a2;
  std::vector<double> ms;
  std::thread u1(upload, false, &a1), u2(upload, true, &a2);
  std::thread prober([&] {
    cli::HttpClient client(*cli::parse_server_url(server_.url()));
    for (int i = 0; !done; ++i) {
      cli::HttpCall call;
      call.method = "GET";
      call.target = i % 2 ? "/livez" : "/v1/jobs/" + job;
      const auto t0 = std::chrono::steady_clock::now();
      auto r = client.send(call);
      ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      if (!r.is_ok() || r->status != 200) ms.back() = 1e9;
      std::this_thread::sleep_for(5ms);
    }
  });
  u1.join();
  u2.join();
  done = true;
  prober.join();
  EXPECT_EQ(a1.rfind("HTTP/1.1 202", 0), 0u) << a1.substr(0, 300);
  EXPECT_EQ(a2.rfind("HTTP/1.1 202", 0), 0u) << a2.substr(0, 300);
  ASSERT_GE(ms.size(), 50u);
  std::sort(ms.begin(), ms.end());
  const double p99 = ms[ms.size() * 99 / 100], worst = ms.back();
  std::fprintf(stderr, "probes %zu, p50 %.1f ms, p99 %.1f ms, max %.1f ms\n", ms.size(), ms[ms.size() / 2], p99, worst);
  EXPECT_LT(p99, 250.0);
  // The old stall was one long block per upload (copy, rehash, fsync on the I/O thread): one probe.
  EXPECT_LT(worst, 1500.0);
}

// Adversarial 2 and the bounded store: on a full disk (a small tmpfs as --data-dir) an upload is
// 507 problem+json, counted, and leaves nothing; a job whose record cannot be written keeps its last
// durable state (what the API says is what a restart finds); freeing space recovers.
TEST_F(Service, FullDiskIs507AndRecovers) {
  if (geteuid() != 0) GTEST_SKIP() << "needs root to mount a small tmpfs as --data-dir";
  const std::string mnt = dir_ + "/small";
  fs::create_directories(mnt);
  if (run_command("mount -t tmpfs -o size=2m tmpfs '" + mnt + "'").exit_code != 0) {
    GTEST_SKIP() << "cannot mount a tmpfs here (no CAP_SYS_ADMIN?)";
  }
  struct Unmount {
    ServerProcess& server;
    std::string path;
    ~Unmount() {
      server.kill_now();
      run_command("umount '" + path + "'");
    }
  } unmount{server_, mnt};
  data_dir_ = mnt + "/data";
  auto fill = [&] {
    std::ofstream filler(mnt + "/filler", std::ios::binary);
    std::string block(4096, 'f');
    for (int i = 0; i < 4096 && filler.write(block.data(), block.size()); ++i) {
    }
  };
  auto job_on_disk = [&](const std::string& id) {
    return json::parse(slurp(data_dir_ + "/jobs/" + id + "/job.json"), nullptr, false).value("state", "?");
  };
  start({"--workers", "1"}, {"QUADCLOUD_TEST_ENGINE_STEPS=30", "QUADCLOUD_TEST_ENGINE_STEP_MS=50"});
  fill();
  const std::string refused = curl("-D - --data-binary @" + dir_ + "/sphere.ply '" + server_.url() + "/v1/jobs'");
  EXPECT_NE(refused.find("HTTP/1.1 507"), std::string::npos) << refused;
  EXPECT_NE(refused.find("application/problem+json"), std::string::npos);
  EXPECT_NE(curl("'" + server_.url() + "/metrics'").find("events_total{event=\"store_full\"} 1"), std::string::npos);
  EXPECT_TRUE(fs::is_empty(data_dir_ + "/tmp"));
  EXPECT_TRUE(fs::is_empty(data_dir_ + "/jobs"));
  fs::remove(mnt + "/filler");

  // A job that ends while the disk is full: its end cannot be recorded, so it is not reported.
  const std::string id = submit(dir_ + "/sphere.ply");
  for (int i = 0; i < 500 && json::parse(http("GET", "/v1/jobs/" + id).body)["state"] != "running"; ++i) {
    std::this_thread::sleep_for(10ms);
  }
  fill();
  // The 1.5 s run ends; its results and record do not fit (the log says so), or it got through.
  for (int i = 0; i < 1000; ++i) {
    const std::string log = slurp(log_);
    if (log.find("job record not saved") != std::string::npos || log.find("\"job ended\"") != std::string::npos) break;
    std::this_thread::sleep_for(10ms);
  }
  const std::string reported = json::parse(http("GET", "/v1/jobs/" + id).body).value("state", "");
  EXPECT_EQ(reported, job_on_disk(id));
  server_.kill_now();
  fs::remove(mnt + "/filler");
  start({"--workers", "1"}, {"QUADCLOUD_TEST_ENGINE_STEPS=2"});
  json after = wait_end(id);
  if (reported == "running") {
    EXPECT_EQ(after["state"], "succeeded") << after.dump();  // requeued, as the disk said, and run again
  } else {
    EXPECT_EQ(after["state"], reported) << after.dump();
  }
  EXPECT_EQ(wait_end(submit(dir_ + "/sphere.ply"))["state"], "succeeded");  // and new uploads are taken again
}

class RealEngine : public Service {};

TEST_F(RealEngine, SmallSphere) {
  start({"--workers", "1"}, {}, kRealServer);
  std::ofstream(dir_ + "/real.ply") << ply_text(sample_sphere(3000, 1.0, 11));
  const std::string id = submit(dir_ + "/real.ply", "?target_faces=300");
  json done = wait_end(id, 50);
  ASSERT_EQ(done["state"], "succeeded") << done.dump();
  const std::string out = dir_ + "/real-quads.ply";
  curl("-o " + out + " '" + server_.url() + "/v1/jobs/" + id + "/result?format=ply'");
  StatusOr<Mesh> m = read_mesh_file(out);
  ASSERT_TRUE(m.is_ok()) << m.status().to_string();
  EXPECT_GT(m->face_count(), 50u);
  const std::string drc = dir_ + "/real-quads.drc";
  curl("-o " + drc + " '" + server_.url() + "/v1/jobs/" + id + "/result?format=draco'");
  StatusOr<Mesh> d = read_mesh_file(drc);
  ASSERT_TRUE(d.is_ok()) << d.status().to_string();
  EXPECT_EQ(d->face_count(), m->face_count());  // quads survive Draco through added_edges
}

// The thread policy is the server's (--threads-per-job), and it does not change the bytes.
TEST_F(RealEngine, SameBytesAtOneAndTwoThreadsPerJob) {
  std::ofstream(dir_ + "/real.ply") << ply_text(sample_torus(3000, 1.0, 0.35, 5));
  std::vector<std::string> results;
  for (const char* threads : {"1", "2"}) {
    start({"--workers", "1", "--threads-per-job", threads}, {}, kRealServer);
    const std::string id = submit(dir_ + "/real.ply", "?target_faces=300");
    ASSERT_EQ(wait_end(id, 60)["state"], "succeeded");
    results.push_back(curl("'" + server_.url() + "/v1/jobs/" + id + "/result?format=ply'"));
    EXPECT_NE(slurp(log_).find("\"threads\":" + std::string(threads)), std::string::npos);
    EXPECT_EQ(server_.stop(SIGTERM), 0);
  }
  ASSERT_GT(results[0].size(), 1000u);
  EXPECT_TRUE(results[0] == results[1]) << "different meshes at 1 and 2 threads per job";
}

}  // namespace
}  // namespace quadcloud::testing
