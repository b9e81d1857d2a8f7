// Server configuration: every limit with its default, settable by flag and by QUADCLOUD_* env var
// (the flag wins). `quadcloud-server --help` prints the table.
#pragma once

#include <cstdint>
#include <string>

#include "quadcloud/engine/status.h"

namespace quadcloud::server {

struct ServerConfig {
  std::string listen = "127.0.0.1:8080";     // HOST:PORT; port 0 picks a free one  (QUADCLOUD_LISTEN)
  std::string data_dir = "./quadcloud-data"; // job store root                     (QUADCLOUD_DATA_DIR)
  int workers = 2;                           // engine worker threads             (QUADCLOUD_WORKERS)
  int io_threads = 2;                        // HTTP I/O threads                  (QUADCLOUD_IO_THREADS)
  int threads_per_job = 0;                   // engine threads per job, 0 = cores / running jobs (QUADCLOUD_THREADS_PER_JOB)
  int64_t max_store_bytes = 0;               // job store limit, 507 above; 0 = none (QUADCLOUD_MAX_STORE_BYTES)
  int queue_length = 64;                     // queued jobs before 503            (QUADCLOUD_QUEUE_LENGTH)
  int64_t max_upload_bytes = 2048ll << 20;   // request body limit, 413 above     (QUADCLOUD_MAX_UPLOAD_BYTES)
  int64_t max_header_bytes = 16 << 10;       // request header limit, 431 above   (QUADCLOUD_MAX_HEADER_BYTES)
  int64_t max_points = 200'000'000;          // declared points, 413 above        (QUADCLOUD_MAX_POINTS)
  int64_t stream_points = 0;                 // inputs over this streamed and thinned to it; 0 = from the target (QUADCLOUD_STREAM_POINTS)
  int max_connections = 512;                 // open connections; more get 503    (QUADCLOUD_MAX_CONNECTIONS)
  double header_timeout_s = 10;              // whole request header              (QUADCLOUD_HEADER_TIMEOUT)
  double idle_timeout_s = 30;                // any single read or write          (QUADCLOUD_IDLE_TIMEOUT)
  double body_timeout_s = 300;               // whole request body                (QUADCLOUD_BODY_TIMEOUT)
  double keepalive_timeout_s = 60;           // between requests on a connection  (QUADCLOUD_KEEPALIVE_TIMEOUT)
  double job_deadline_s = 900;               // one job run, then failed          (QUADCLOUD_JOB_DEADLINE)
  double retention_s = 86400;                // results kept after the job ends   (QUADCLOUD_RETENTION)
  double grace_s = 30;                       // SIGTERM: running jobs may finish  (QUADCLOUD_GRACE)
  double heartbeat_s = 15;                   // SSE/NDJSON heartbeat interval     (QUADCLOUD_HEARTBEAT)
  double max_wait_s = 60;                    // cap of ?wait=                     (QUADCLOUD_MAX_WAIT)
  int max_attempts = 3;                      // runs interrupted by restarts      (QUADCLOUD_MAX_ATTEMPTS)
  std::string log_level = "info";            // debug, info, warn, error          (QUADCLOUD_LOG_LEVEL)
  // Scale-out (issue 12): without --redis nothing below changes anything.
  std::string role = "all";                  // api, worker or all                (QUADCLOUD_ROLE)
  std::string redis_url;                     // redis://host:port/db; "" = embedded (QUADCLOUD_REDIS_URL)
  std::string store_dir;                     // shared files with --redis; "" = --data-dir (QUADCLOUD_STORE_DIR)
  double lease_s = 30;                       // a worker's claim on a job; renewed every lease/3 (QUADCLOUD_LEASE)
  double orphan_grace_s = 3600;              // store dirs/spools without a record older than this are swept (QUADCLOUD_ORPHAN_GRACE)
  std::string web_dir;                       // the page; "" = <exe dir>/../share/quadcloud/web (QUADCLOUD_WEB_DIR)
};

// Parse flags and environment. Returns kInvalidArgument with CLI11's message on a bad command line;
// `exit_code` is set (0) when --help was printed and the program should just exit.
StatusOr<ServerConfig> parse_server_config(int argc, char** argv, int* exit_code);

// Split "HOST:PORT" ("[::1]:0" too). kInvalidArgument when malformed.
Status split_host_port(const std::string& listen, std::string* host, uint16_t* port);

}  // namespace quadcloud::server
