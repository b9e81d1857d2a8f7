// The remote subcommands of `quadcloud`: submit, status, wait, get, cancel against a quadcloud server.
//
// Exit codes (commands.h): 0 ok; 1 the job failed or was cancelled; 2 usage; 3 input rejected
// (4xx: bad file, bad options, unknown job); 4 gave up waiting; 5 server unreachable or overloaded
// after retries; 130 interrupted (wait: run it again to resume).
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "commands.h"
#include "http_client.h"
#include "quadcloud/proto/wire.h"

namespace quadcloud::cli {
namespace {

using nlohmann::json;

std::atomic<bool> g_interrupted{false};

void on_sigint(int) { g_interrupted = true; }

struct Common {
  std::string server;
  bool quiet = false;
  int retries = 5;
};

void add_common(CLI::App& app, Common& common) {
  const char* env = std::getenv("QUADCLOUD_SERVER");
  common.server = env && *env ? env : "http://127.0.0.1:8080";
  app.add_option("--server", common.server, "server URL (env QUADCLOUD_SERVER)")->capture_default_str();
  app.add_option("--retries", common.retries, "attempts on connection errors and 503")->capture_default_str();
  app.add_flag("-q,--quiet", common.quiet, "no progress or retry messages on stderr");
}

// Parse argv with CLI11; returns an exit code when the program should end now.
std::optional<int> parse(CLI::App& app, int argc, char** argv) {
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    return kExitUsage;
  }
  return std::nullopt;
}

RetryPolicy retry_policy(const Common& common) {
  RetryPolicy policy;
  policy.attempts = std::max(1, common.retries);
  if (!common.quiet) {
    policy.on_retry = [](int attempt, double seconds, const std::string& why) {
      std::fprintf(stderr, "quadcloud: %s; retry %d in %.1f s\n", why.c_str(), attempt, seconds);
    };
  }
  return policy;
}

std::optional<HttpClient> make_client(const Common& common, int* exit_code) {
  StatusOr<ServerUrl> url = parse_server_url(common.server);
  if (!url.is_ok()) {
    std::fprintf(stderr, "quadcloud: %s\n", url.status().message().c_str());
    *exit_code = kExitUsage;
    return std::nullopt;
  }
  return HttpClient(*url);
}

// Report a failed exchange or an error status; returns the exit code for it.
int report_failure(const StatusOr<HttpResult>& r, const std::string& what) {
  if (!r.is_ok()) {
    std::fprintf(stderr, "quadcloud: %s: %s\n", what.c_str(), r.status().message().c_str());
    return r.status().code() == StatusCode::kNotFound ? kExitBadInput : kExitUnavailable;
  }
  std::string detail = r->body;
  if (auto problem = proto::problem_from_json(r->body); problem.is_ok() && !problem->title.empty()) {
    detail = problem->title + (problem->detail.empty() ? "" : ": " + problem->detail);
  }
  std::fprintf(stderr, "quadcloud: %s: HTTP %d %s\n", what.c_str(), r->status, detail.c_str());
  if (r->status >= 500) return kExitUnavailable;
  if (r->status == 409 || r->status == 410) return kExitFailure;
  return kExitBadInput;
}

// Every command that takes a job id checks it here, before any request.
std::optional<int> bad_id(const std::string& id) {
  if (proto::is_job_id(id)) return std::nullopt;
  std::fprintf(stderr, "quadcloud: bad job id '%s' (a job id is 'j' and 24 lowercase hex digits)\n", id.c_str());
  return kExitUsage;
}

std::string state_line(const json& job) {
  const std::string state = job.value("state", "?");
  const json progress = job.value("progress", json::object());
  char buf[160];
  std::snprintf(buf, sizeof buf, "%s %s %3.0f%%", state.c_str(), progress.value("stage", "").c_str(),
                100.0 * progress.value("fraction", 0.0));
  return buf;
}

void draw_bar(const json& job) {
  const json progress = job.value("progress", json::object());
  const double fraction = progress.value("fraction", 0.0);
  constexpr int kWidth = 30;
  const int filled = static_cast<int>(fraction * kWidth + 0.5);
  std::string bar(static_cast<size_t>(std::clamp(filled, 0, kWidth)), '#');
  bar.resize(kWidth, '.');
  std::fprintf(stderr, "\r%-9s %-14s [%s] %3.0f%%", job.value("state", "?").c_str(),
               progress.value("stage", "").substr(0, 14).c_str(), bar.c_str(), 100 * fraction);
  std::fflush(stderr);
}

// Exit code for a job in a terminal state.
int exit_for_state(const json& job) {
  const std::string state = job.value("state", "");
  if (state == "succeeded") return kExitOk;
  return kExitFailure;
}

}  // namespace

int run_submit(int argc, char** argv) {
  CLI::App app{"submit a point cloud (PLY or Draco) as a job; prints the job id"};
  Common common;
  add_common(app, common);
  std::string file, key, format;
  double edge_length = -1, alignment = -1, conformal_scale = -1;
  int target_faces = 0;
  bool pure_quad = false, uniform_size = false, uniform_refinement = false, no_register = false, print_json = false;
  app.add_option("file", file, "point cloud file (.ply or .drc)")->required();
  app.add_option("--faces,--target-faces", target_faces, "wanted number of quads (as in quadcloud mesh)");
  app.add_option("--edge-length", edge_length, "wanted edge length in input units (overrides --target-faces)");
  app.add_flag("--pure-quad", pure_quad, "every face a quad");
  app.add_flag("--uniform-size", uniform_size, "keep the asked edge length even where it loses the cloud's topology");
  app.add_flag("--uniform-refinement", uniform_refinement, "where the engine meshes finer, use the finer edge everywhere");
  app.add_flag("--no-register", no_register, "mesh the scans of a PTX or E57 file as given, not registered to each other");
  app.add_option("--alignment", alignment, "principal-direction alignment weight, 0..10");
  app.add_option("--conformal-scale", conformal_scale, "0..1: let the edge follow the conformal factor (squarer quads)");
  app.add_option("--format", format, "default result format: ply, obj or draco");
  app.add_option("--idempotency-key", key, "key that makes a resubmit safe (default: a fresh one per run)");
  app.add_flag("--json", print_json, "print the whole job record instead of the id");
  if (auto code = parse(app, argc, argv)) return *code;
  if (!std::filesystem::is_regular_file(file)) {
    std::fprintf(stderr, "quadcloud: %s: no such file\n", file.c_str());
    return kExitBadInput;
  }
  int exit_code = 0;
  auto client = make_client(common, &exit_code);
  if (!client) return exit_code;
  std::string query;
  auto add = [&](const std::string& k, const std::string& v) { query += (query.empty() ? "?" : "&") + k + "=" + v; };
  if (target_faces > 0) add("target_faces", std::to_string(target_faces));
  if (edge_length >= 0) add("target_edge_length", std::to_string(edge_length));
  if (pure_quad) add("pure_quad", "true");
  if (uniform_size) add("uniform_size", "true");
  if (uniform_refinement) add("graded_refinement", "false");
  if (no_register) add("register_scans", "false");
  if (alignment >= 0) add("alignment", std::to_string(alignment));
  if (conformal_scale >= 0) add("conformal_scale", std::to_string(conformal_scale));
  if (!format.empty()) add("format", format);
  HttpCall call;
  call.method = "POST";
  call.target = "/v1/jobs" + query;
  call.upload_path = file;
  call.headers["Content-Type"] = "application/octet-stream";
  call.headers["Idempotency-Key"] = key.empty() ? new_idempotency_key() : key;
  call.timeout_s = 600;
  StatusOr<HttpResult> r = client->send_with_retry(call, retry_policy(common));
  if (!r.is_ok() || (r->status != 202 && r->status != 200)) return report_failure(r, "submit " + file);
  json job = json::parse(r->body, nullptr, false);
  if (job.is_discarded() || !job.contains("id")) {
    std::fprintf(stderr, "quadcloud: submit: unexpected answer: %s\n", r->body.c_str());
    return kExitUnavailable;
  }
  if (print_json) {
    std::printf("%s\n", job.dump(2).c_str());
  } else {
    std::printf("%s\n", job["id"].get<std::string>().c_str());
  }
  return kExitOk;
}

int run_status(int argc, char** argv) {
  CLI::App app{"print a job's state and progress as JSON"};
  Common common;
  add_common(app, common);
  std::string id;
  app.add_option("id", id, "job id")->required();
  if (auto code = parse(app, argc, argv)) return *code;
  if (auto code = bad_id(id)) return *code;
  int exit_code = 0;
  auto client = make_client(common, &exit_code);
  if (!client) return exit_code;
  HttpCall call;
  call.target = "/v1/jobs/" + id;
  StatusOr<HttpResult> r = client->send_with_retry(call, retry_policy(common));
  if (!r.is_ok() || r->status != 200) return report_failure(r, "status " + id);
  json job = json::parse(r->body, nullptr, false);
  std::printf("%s\n", job.is_discarded() ? r->body.c_str() : job.dump(2).c_str());
  return kExitOk;
}

int run_wait(int argc, char** argv) {
  CLI::App app{"wait for a job to end, showing its progress; Ctrl-C stops waiting (run again to resume)"};
  Common common;
  add_common(app, common);
  std::string id;
  double timeout_s = 0;
  app.add_option("id", id, "job id")->required();
  app.add_option("--timeout", timeout_s, "give up after this many seconds (exit 4); 0 = never");
  if (auto code = parse(app, argc, argv)) return *code;
  if (auto code = bad_id(id)) return *code;
  int exit_code = 0;
  auto client = make_client(common, &exit_code);
  if (!client) return exit_code;
  std::signal(SIGINT, on_sigint);
  const bool tty = isatty(STDERR_FILENO) && !common.quiet;
  const auto start = std::chrono::steady_clock::now();
  std::string last_line;
  for (;;) {
    HttpCall call;
    call.target = "/v1/jobs/" + id + "?wait=1";
    call.timeout_s = 30;
    StatusOr<HttpResult> r = client->send_with_retry(call, retry_policy(common));
    if (g_interrupted) {
      if (tty) std::fprintf(stderr, "\n");
      std::fprintf(stderr, "quadcloud: interrupted; the job goes on. Resume with: quadcloud wait %s\n", id.c_str());
      return kExitInterrupted;
    }
    if (!r.is_ok() || r->status != 200) {
      if (tty) std::fprintf(stderr, "\n");
      return report_failure(r, "wait " + id);
    }
    json job = json::parse(r->body, nullptr, false);
    if (job.is_discarded()) return report_failure(r, "wait " + id);
    const std::string state = job.value("state", "");
    const bool done = proto::parse_job_state(state) && proto::is_terminal(*proto::parse_job_state(state));
    if (tty) {
      draw_bar(job);
    } else if (!common.quiet) {
      std::string line = state_line(job);
      if (line != last_line) std::fprintf(stderr, "%s\n", line.c_str());
      last_line = line;
    }
    if (done) {
      if (tty) std::fprintf(stderr, "\n");
      if (job.contains("error")) {
        std::fprintf(stderr, "quadcloud: job %s %s: %s\n", id.c_str(), state.c_str(),
                     job["error"].value("message", "").c_str());
      }
      std::printf("%s\n", state.c_str());
      return exit_for_state(job);
    }
    const double waited = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (timeout_s > 0 && waited >= timeout_s) {
      if (tty) std::fprintf(stderr, "\n");
      std::fprintf(stderr, "quadcloud: gave up after %.0f s; job %s is %s\n", waited, id.c_str(), state.c_str());
      return kExitTimeout;
    }
  }
}

int run_get(int argc, char** argv) {
  CLI::App app{"download a finished job's mesh and diagnostics"};
  Common common;
  add_common(app, common);
  std::string id, out, format = "ply", diagnostics;
  bool triangles = false, no_diagnostics = false;
  app.add_option("id", id, "job id")->required();
  app.add_option("-o,--output", out, "mesh file (default: <id>.<ext>)");
  app.add_option("--format", format, "ply, obj or draco")->capture_default_str();
  app.add_flag("--triangles", triangles, "the triangle mesh instead of the quad mesh");
  app.add_option("--diagnostics", diagnostics, "diagnostics file (default: <output stem>.diagnostics.json)");
  app.add_flag("--no-diagnostics", no_diagnostics, "do not download the diagnostics");
  if (auto code = parse(app, argc, argv)) return *code;
  if (auto code = bad_id(id)) return *code;
  auto fmt = proto::parse_mesh_format(format);
  if (!fmt) return std::fprintf(stderr, "quadcloud: --format: ply, obj or draco\n"), kExitUsage;
  int exit_code = 0;
  auto client = make_client(common, &exit_code);
  if (!client) return exit_code;
  if (out.empty()) out = id + (triangles ? "-triangles." : ".") + std::string(proto::mesh_format_extension(*fmt));
  if (diagnostics.empty()) diagnostics = std::filesystem::path(out).replace_extension("").string() + ".diagnostics.json";
  HttpCall call;
  call.target = "/v1/jobs/" + id + "/result?format=" + std::string(proto::mesh_format_name(*fmt)) +
                (triangles ? "&mesh=triangles" : "");
  call.download_path = out;
  call.timeout_s = 600;
  StatusOr<HttpResult> r = client->send_with_retry(call, retry_policy(common));
  if (!r.is_ok() || r->status != 200) return report_failure(r, "get " + id);
  std::printf("%s\n", out.c_str());
  if (!no_diagnostics) {
    HttpCall d;
    d.target = "/v1/jobs/" + id + "/diagnostics";
    d.download_path = diagnostics;
    StatusOr<HttpResult> dr = client->send_with_retry(d, retry_policy(common));
    if (!dr.is_ok() || dr->status != 200) return report_failure(dr, "get diagnostics " + id);
    std::printf("%s\n", diagnostics.c_str());
  }
  return kExitOk;
}

int run_cancel(int argc, char** argv) {
  CLI::App app{"cancel a queued or running job, or delete a finished one"};
  Common common;
  add_common(app, common);
  std::string id;
  app.add_option("id", id, "job id")->required();
  if (auto code = parse(app, argc, argv)) return *code;
  if (auto code = bad_id(id)) return *code;
  int exit_code = 0;
  auto client = make_client(common, &exit_code);
  if (!client) return exit_code;
  HttpCall call;
  call.method = "DELETE";
  call.target = "/v1/jobs/" + id;
  StatusOr<HttpResult> r = client->send_with_retry(call, retry_policy(common));
  if (!r.is_ok() || (r->status != 200 && r->status != 202 && r->status != 204)) return report_failure(r, "cancel " + id);
  if (r->status == 204) {
    std::printf("deleted\n");
  } else if (r->status == 202) {
    std::printf("cancelling\n");
  } else {
    std::printf("cancelled\n");
  }
  return kExitOk;
}

}  // namespace quadcloud::cli
