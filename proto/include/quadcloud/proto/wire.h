// Wire types of the quadcloud HTTP API, shared by the server and the client.
//
// Everything that crosses the wire as JSON is defined here once: job states, job options (from query
// parameters or a JSON `params` part), the job record, RFC 9457 problem details, the mapping from
// engine StatusCode to HTTP status (the ONE table), and the diagnostics document. The OpenAPI 3.1
// description (proto/openapi.json) documents the same shapes; tests check they agree.
#pragma once

#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>

#include "quadcloud/engine/diagnostics.h"
#include "quadcloud/engine/quadrangulate.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::proto {

// The OpenAPI 3.1 description, embedded at build time from proto/openapi.json.
std::string_view openapi_json();

enum class JobState { kQueued, kRunning, kSucceeded, kFailed, kCancelled };

std::string_view job_state_name(JobState state);  // "queued", "running", ...
std::optional<JobState> parse_job_state(std::string_view name);
bool is_terminal(JobState state);  // succeeded, failed, cancelled

// A job id as the server makes them: "j" and 24 lowercase hex digits. Clients check ids with this
// before sending them, so every command rejects a malformed id the same way.
bool is_job_id(std::string_view id);

// Result encodings: PLY (binary), OBJ, Draco (quads kept through `added_edges`).
enum class MeshFormat { kPly, kObj, kDraco };

std::string_view mesh_format_name(MeshFormat format);       // "ply", "obj", "draco"
std::string_view mesh_format_extension(MeshFormat format);  // "ply", "obj", "drc"
std::string_view mesh_format_media_type(MeshFormat format); // "application/x-ply", "model/obj", ...
std::optional<MeshFormat> parse_mesh_format(std::string_view name);  // also accepts "drc"
// A format from an Accept header (first supported media type, q-values ignored); nullopt if none.
std::optional<MeshFormat> mesh_format_from_accept(std::string_view accept);

// What a user may set per job. Units and defaults as in QuadrangulateOptions.
struct JobOptions {
  double target_edge_length = 0;        // input units, >= 0; 0 = derive from target_faces
  int target_faces = 5000;              // wanted quads, 10 .. 2,000,000; used when edge length is 0
  bool pure_quad = false;               // every face a quad
  double alignment = 1.0;               // 0 .. 10, principal-direction alignment weight
  bool uniform_size = false;            // keep the asked edge even where it loses the cloud's topology
  double conformal_scale = 0;           // 0 .. 1, how far the edge may follow the conformal factor
  bool graded_refinement = true;        // refine only near thin parts (false: the finer edge everywhere)
  bool register_scans = true;           // a file of several scans (PTX, E57): register them to each other first
  MeshFormat format = MeshFormat::kPly; // default format of GET .../result

  QuadrangulateOptions to_engine() const;
};

// Apply `key=value` (a query parameter or a JSON member rendered as text) to `options`.
// kInvalidArgument with a message naming the key for unknown keys or bad values.
Status apply_job_option(JobOptions& options, std::string_view key, std::string_view value);
// Options from the query parameters of POST /v1/jobs (already percent-decoded).
StatusOr<JobOptions> parse_job_options(const std::map<std::string, std::string>& query);
// Apply a JSON object (the multipart `params` part) on top of `base`.
StatusOr<JobOptions> parse_job_options_json(std::string_view json_text, JobOptions base);
nlohmann::json to_json(const JobOptions& options);

struct JobProgress {
  std::string stage;    // "" before the first report
  double fraction = 0;  // within the stage, [0, 1]
  uint64_t seq = 0;     // increases with every change; the SSE event id
};

struct JobError {
  std::string code;     // status_code_name(): "parse_error", "deadline_exceeded", "interrupted", ...
  std::string stage;
  std::string message;
};

// The job resource (GET /v1/jobs/{id}) and the durable record on disk: one shape.
struct JobRecord {
  std::string id;
  JobState state = JobState::kQueued;
  JobOptions options;
  int64_t created_ms = 0;   // Unix time, milliseconds
  int64_t started_ms = 0;   // 0 = not started
  int64_t finished_ms = 0;  // 0 = not finished
  int64_t expires_ms = 0;   // results deleted after; 0 = not finished
  bool expired = false;     // results already deleted (GET result -> 410)
  JobProgress progress;
  std::optional<JobError> error;  // failed / cancelled jobs
  std::string input_format;       // "ply", "draco"
  int64_t input_bytes = 0;
  std::string input_sha256;           // of the uploaded geometry bytes
  std::string idempotency_key;        // "" = none
  std::string request_hash;           // sha256 over input and options, for Idempotency-Key
  int attempts = 0;                   // runs started (a restart mid-run starts another)
};

// The JSON of a job; `with_links` adds `links` {self, events, result, diagnostics}.
nlohmann::json to_json(const JobRecord& record, bool with_links = true);
StatusOr<JobRecord> job_record_from_json(const nlohmann::json& json);

// RFC 3339 UTC with milliseconds ("2026-12-13T20:31:00.123Z") and back; parse gives nullopt if bad.
std::string format_time_ms(int64_t unix_ms);
std::optional<int64_t> parse_time_ms(std::string_view text);

// RFC 9457 problem details (application/problem+json).
struct Problem {
  std::string type;   // URI reference, "https://quadcloud.dev/problems/<code>" style ("about:blank" ok)
  std::string title;
  int status = 500;
  std::string detail;
  std::string instance;  // the request path, or the job URL
  std::optional<std::string> code;  // our status code name, an extension member
};

inline constexpr std::string_view kProblemMediaType = "application/problem+json";

nlohmann::json to_json(const Problem& problem);
StatusOr<Problem> problem_from_json(std::string_view text);

// THE table from engine status codes to HTTP: 400 invalid/parse, 415 unsupported, 413 too large,
// 422 degenerate, 404 not found, 504 deadline, 409 cancelled, 500 internal / I/O.
int http_status_for(StatusCode code);
// A problem for a non-ok status, titled after the code.
Problem problem_from_status(const Status& status, std::string instance);
// A problem from a status number and text, for HTTP-level errors (404, 405, 413, 503 ...).
Problem make_problem(int http_status, std::string code, std::string title, std::string detail,
                     std::string instance);

// GET /v1/jobs/{id}/diagnostics: input statistics, cleaning, stage timings, quality metrics.
nlohmann::json diagnostics_to_json(const Diagnostics& diagnostics);

}  // namespace quadcloud::proto
