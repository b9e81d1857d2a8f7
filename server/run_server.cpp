#include "run_server.h"

#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <chrono>
#include <thread>

#include "config.h"
#include "http_server.h"
#include "router.h"
#ifdef QUADCLOUD_HAVE_REDIS
#include "redis_service.h"
#endif

namespace quadcloud::server {
namespace {

LogLevel parse_level(const std::string& name) {
  if (name == "debug") return LogLevel::kDebug;
  if (name == "warn") return LogLevel::kWarn;
  if (name == "error") return LogLevel::kError;
  return LogLevel::kInfo;
}

}  // namespace

int run_server(int argc, char** argv, EngineFn engine) {
  int exit_code = 0;
  StatusOr<ServerConfig> parsed = parse_server_config(argc, argv, &exit_code);
  if (!parsed.is_ok()) return exit_code;
  const ServerConfig config = *parsed;
  Logger logger(parse_level(config.log_level));
  std::signal(SIGPIPE, SIG_IGN);

  JobManagerOptions job_options;
  job_options.workers = config.workers;
  job_options.threads_per_job = config.threads_per_job;
  job_options.queue_length = config.queue_length;
  job_options.job_deadline_s = config.job_deadline_s;
  job_options.retention_s = config.retention_s;
  job_options.max_attempts = config.max_attempts;
  job_options.max_points = config.max_points;
  job_options.stream_points = config.stream_points;
  Metrics metrics;
  // Embedded default: LocalJobStore + JobManager. With --redis: SharedJobStore + RedisJobService.
  std::unique_ptr<JobStore> store_owner;
  std::unique_ptr<JobService> jobs_owner;
  if (config.redis_url.empty()) {
    auto local = std::make_unique<LocalJobStore>(config.data_dir, config.max_store_bytes);
    if (Status s = local->init(); !s.is_ok()) {
      logger.error("cannot open the data directory", {{"error", s.to_string()}});
      std::fprintf(stderr, "quadcloud-server: %s\n", s.message().c_str());
      return 1;
    }
    jobs_owner = std::make_unique<JobManager>(*local, job_options, std::move(engine), logger, metrics);
    store_owner = std::move(local);
  } else {
#ifdef QUADCLOUD_HAVE_REDIS
    StatusOr<redis::RedisUrl> url = redis::parse_redis_url(config.redis_url);
    if (!url.is_ok()) {
      std::fprintf(stderr, "quadcloud-server: --redis: %s\n", url.status().message().c_str());
      return 2;
    }
    const std::string dir = config.store_dir.empty() ? config.data_dir : config.store_dir;
    auto shared = std::make_unique<SharedJobStore>(dir, config.max_store_bytes, config.orphan_grace_s);
    if (Status s = shared->init(); !s.is_ok()) {
      logger.error("cannot open the store directory", {{"error", s.to_string()}});
      std::fprintf(stderr, "quadcloud-server: %s\n", s.message().c_str());
      return 1;
    }
    RedisServiceOptions redis_options;
    redis_options.role = config.role;
    redis_options.jobs = job_options;
    redis_options.lease_s = config.lease_s;
    redis_options.orphan_grace_s = config.orphan_grace_s;
    jobs_owner = std::make_unique<RedisJobService>(*url, redis_options, *shared, std::move(engine), logger, metrics);
    store_owner = std::move(shared);
#else
    std::fprintf(stderr, "quadcloud-server: --redis: this build has no Redis backend (libhiredis-dev was not found)\n");
    return 2;
#endif
  }
  JobStore& store = *store_owner;
  JobService& jobs = *jobs_owner;

  boost::asio::io_context io(config.io_threads);
  Router router(jobs, store, metrics, config);
  HttpServer http(io, config, router, jobs, store, metrics, logger);
  std::string host;
  uint16_t port = 0;
  split_host_port(config.listen, &host, &port);
  if (Status s = http.listen(host, port); !s.is_ok()) {
    logger.error("cannot listen", {{"error", s.to_string()}});
    return 1;
  }
  if (Status s = jobs.start(); !s.is_ok()) {
    logger.error("cannot start the job manager", {{"error", s.to_string()}});
    return 1;
  }
  http.start();
  const auto endpoint = http.local_endpoint();
  const std::string address = endpoint.address().is_v6() ? "[" + endpoint.address().to_string() + "]"
                                                          : endpoint.address().to_string();
  std::printf("listening on http://%s:%u\n", address.c_str(), static_cast<unsigned>(endpoint.port()));
  std::fflush(stdout);
  logger.info("listening", {{"address", address + ":" + std::to_string(endpoint.port())},
                            {"data_dir", config.redis_url.empty() || config.store_dir.empty() ? config.data_dir : config.store_dir},
                            {"workers", config.workers},
                            {"queue_length", config.queue_length},
                            {"max_upload_bytes", config.max_upload_bytes},
                            {"max_store_bytes", config.max_store_bytes},
                            {"threads_per_job", config.threads_per_job}});

  // SIGTERM/SIGINT: drain on a separate thread while the I/O threads keep answering (readyz 503).
  std::thread drainer;
  bool clean_drain = true;
  boost::asio::signal_set signals(io, SIGTERM, SIGINT);
  auto on_signal = [&](const boost::system::error_code& ec, int signal_number) {
    if (ec) return;
    logger.info("draining", {{"signal", signal_number}, {"grace_s", config.grace_s}, {"running", jobs.running()},
                             {"queued", jobs.queue_depth()}});
    jobs.begin_drain();
    auto drain = [&] {
      clean_drain = jobs.drain(config.grace_s);
      http.stop_accepting();
      // Open progress streams and long-polls were woken by the drain's end: give them a moment to
      // write their last message before the I/O threads stop.
      const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(3);
      while (http.open_streams() > 0 && std::chrono::steady_clock::now() < end) {
        std::this_thread::sleep_for(std::chrono::milliseconds(10));
      }
      io.stop();
    };
    drainer = std::thread(drain);
  };
  signals.async_wait(on_signal);

  std::vector<std::thread> io_threads;
  for (int i = 1; i < config.io_threads; ++i) io_threads.emplace_back([&io] { io.run(); });
  io.run();
  for (std::thread& t : io_threads) t.join();
  if (drainer.joinable()) drainer.join();
  logger.info("stopped", {{"clean", clean_drain}, {"queued_on_disk", jobs.queued_on_disk()}});
  if (!clean_drain) {
    // A run did not stop in time; its record says "running" and the next start requeues it.
    std::fflush(nullptr);
    std::_Exit(0);
  }
  return 0;
}

}  // namespace quadcloud::server
