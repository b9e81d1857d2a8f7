#include "config.h"

#include <CLI/CLI.hpp>
#include <charconv>
#include <cstdlib>
#include <iostream>

namespace quadcloud::server {

StatusOr<ServerConfig> parse_server_config(int argc, char** argv, int* exit_code) {
  ServerConfig c;
  CLI::App app{"quadcloud-server: point clouds in, quad meshes out, over HTTP"};
  app.option_defaults()->always_capture_default();
  app.add_option("--listen", c.listen, "HOST:PORT to listen on (port 0 picks a free one)")->envname("QUADCLOUD_LISTEN");
  app.add_option("--data-dir", c.data_dir, "durable job store directory")->envname("QUADCLOUD_DATA_DIR");
  app.add_option("--workers", c.workers, "engine worker threads")->envname("QUADCLOUD_WORKERS")->check(CLI::Range(1, 256));
  app.add_option("--io-threads", c.io_threads, "HTTP I/O threads")->envname("QUADCLOUD_IO_THREADS")->check(CLI::Range(1, 64));
  app.add_option("--threads-per-job", c.threads_per_job, "engine threads per job; 0 = cores / jobs running")
      ->envname("QUADCLOUD_THREADS_PER_JOB")->check(CLI::Range(0, 1024));
  app.add_option("--max-store-bytes", c.max_store_bytes,
                 "bytes the job store may hold (inputs, results, records); uploads past it get 507; 0 = no limit")
      ->envname("QUADCLOUD_MAX_STORE_BYTES")->check(CLI::NonNegativeNumber);
  app.add_option("--queue-length", c.queue_length, "queued jobs before POST answers 503")
      ->envname("QUADCLOUD_QUEUE_LENGTH")->check(CLI::Range(1, 1000000));
  app.add_option("--max-upload-bytes", c.max_upload_bytes, "request body limit (413 above)")
      ->envname("QUADCLOUD_MAX_UPLOAD_BYTES")->check(CLI::PositiveNumber);
  app.add_option("--max-header-bytes", c.max_header_bytes, "request header limit (431 above)")
      ->envname("QUADCLOUD_MAX_HEADER_BYTES")->check(CLI::Range(int64_t{1024}, int64_t{1} << 24));
  app.add_option("--max-points", c.max_points, "most points an input may declare (413 at upload for a PLY header, else the job fails too_large)")
      ->envname("QUADCLOUD_MAX_POINTS")->check(CLI::PositiveNumber);
  app.add_option("--stream-points", c.stream_points,
                 "an input of more points is streamed from its file and voxel-thinned to at most this many as it is "
                 "read; 0 = 64 per target quad, 1M to 8M (as quadcloud mesh --stream auto)")
      ->envname("QUADCLOUD_STREAM_POINTS")->check(CLI::NonNegativeNumber);
  app.add_option("--max-connections", c.max_connections, "open connections; more get 503 and are closed")
      ->envname("QUADCLOUD_MAX_CONNECTIONS")->check(CLI::Range(1, 1000000));
  app.add_option("--header-timeout", c.header_timeout_s, "seconds for a whole request header")
      ->envname("QUADCLOUD_HEADER_TIMEOUT")->check(CLI::PositiveNumber);
  app.add_option("--idle-timeout", c.idle_timeout_s, "seconds any single read or write may stall")
      ->envname("QUADCLOUD_IDLE_TIMEOUT")->check(CLI::PositiveNumber);
  app.add_option("--body-timeout", c.body_timeout_s, "seconds for a whole request body")
      ->envname("QUADCLOUD_BODY_TIMEOUT")->check(CLI::PositiveNumber);
  app.add_option("--keepalive-timeout", c.keepalive_timeout_s, "seconds an idle keep-alive connection stays open")
      ->envname("QUADCLOUD_KEEPALIVE_TIMEOUT")->check(CLI::PositiveNumber);
  app.add_option("--job-deadline", c.job_deadline_s, "seconds one job may run before it fails")
      ->envname("QUADCLOUD_JOB_DEADLINE")->check(CLI::PositiveNumber);
  app.add_option("--retention", c.retention_s, "seconds results are kept after a job ends (then 410)")
      ->envname("QUADCLOUD_RETENTION")->check(CLI::PositiveNumber);
  app.add_option("--grace", c.grace_s, "SIGTERM: seconds running jobs may finish before they are requeued")
      ->envname("QUADCLOUD_GRACE")->check(CLI::NonNegativeNumber);
  app.add_option("--heartbeat", c.heartbeat_s, "seconds between heartbeats on progress streams")
      ->envname("QUADCLOUD_HEARTBEAT")->check(CLI::PositiveNumber);
  app.add_option("--max-wait", c.max_wait_s, "cap of the ?wait= long-poll, seconds")
      ->envname("QUADCLOUD_MAX_WAIT")->check(CLI::NonNegativeNumber);
  app.add_option("--max-attempts", c.max_attempts, "runs a job may start (restarts mid-run) before it fails")
      ->envname("QUADCLOUD_MAX_ATTEMPTS")->check(CLI::Range(1, 100));
  app.add_option("--log-level", c.log_level, "debug, info, warn or error")
      ->envname("QUADCLOUD_LOG_LEVEL")->check(CLI::IsMember({"debug", "info", "warn", "error"}));
  app.add_option("--web-dir", c.web_dir, "the web page's files (default: ../share/quadcloud/web from the executable)")
      ->envname("QUADCLOUD_WEB_DIR");
  app.add_option("--role", c.role, "api (HTTP, no engine), worker (engine; /livez /readyz /metrics only) or all; api and worker need --redis")
      ->envname("QUADCLOUD_ROLE")->check(CLI::IsMember({"api", "worker", "all"}));
  app.add_option("--redis", c.redis_url, "redis://[user:pass@]host:port/db: records, queue and events in Redis, files in --store-dir (default: embedded)")
      ->envname("QUADCLOUD_REDIS_URL");
  app.add_option("--store-dir", c.store_dir, "with --redis: the directory every replica and worker shares (NFS, RWX volume); default --data-dir")
      ->envname("QUADCLOUD_STORE_DIR");
  app.add_option("--lease", c.lease_s, "with --redis: seconds a worker's claim lasts without a heartbeat before another worker takes the job over")
      ->envname("QUADCLOUD_LEASE")->check(CLI::Range(0.3, 3600.0));
  app.add_option("--orphan-grace", c.orphan_grace_s, "with --redis: seconds before the sweep deletes an input directory or spool on the store that no record names")
      ->envname("QUADCLOUD_ORPHAN_GRACE")->check(CLI::PositiveNumber);
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    *exit_code = app.exit(e);
    return Status(StatusCode::kCancelled, "config", "help printed");
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    *exit_code = 2;  // usage error
    return Status(StatusCode::kInvalidArgument, "config", e.what());
  }
  if (c.role != "all" && c.redis_url.empty()) {
    std::cerr << "--role " << c.role << " needs --redis URL (the embedded default is one process: --role all)\n";
    *exit_code = 2;
    return Status(StatusCode::kInvalidArgument, "config", "--role needs --redis");
  }
  std::string host;
  uint16_t port = 0;
  if (Status s = split_host_port(c.listen, &host, &port); !s.is_ok()) {
    std::cerr << s.message() << "\n";
    *exit_code = 2;
    return s;
  }
  return c;
}

Status split_host_port(const std::string& listen, std::string* host, uint16_t* port) {
  size_t colon = listen.rfind(':');
  if (colon == std::string::npos || colon + 1 >= listen.size()) {
    return Status(StatusCode::kInvalidArgument, "config", "--listen wants HOST:PORT, got '" + listen + "'");
  }
  std::string h = listen.substr(0, colon);
  if (h.size() >= 2 && h.front() == '[' && h.back() == ']') h = h.substr(1, h.size() - 2);
  if (h.empty()) return Status(StatusCode::kInvalidArgument, "config", "--listen: empty host in '" + listen + "'");
  unsigned value = 0;
  const char* first = listen.data() + colon + 1;
  const char* last = listen.data() + listen.size();
  auto [ptr, ec] = std::from_chars(first, last, value);
  if (ec != std::errc() || ptr != last || value > 65535) {
    return Status(StatusCode::kInvalidArgument, "config", "--listen: bad port in '" + listen + "'");
  }
  *host = h;
  *port = static_cast<uint16_t>(value);
  return Status::ok();
}

}  // namespace quadcloud::server
