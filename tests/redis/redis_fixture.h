// The fixture of the Redis tests: one real redis-server per test suite (a test that stops Redis
// starts its own), each test on keys of its own (a unique prefix and stream).
#pragma once

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <memory>
#include <thread>
#include <unistd.h>
#include <string>

#include "redis_client.h"
#include "redis_jobs.h"
#include "redis_queue.h"
#include "redis_server.h"

namespace quadcloud::redis::redis_testing {

inline int64_t now_ms() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// Poll `pred` every 10 ms until it holds or `timeout` passes; whether it held.
template <typename Pred>
bool eventually(Pred pred, std::chrono::milliseconds timeout = std::chrono::milliseconds(10000)) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (pred()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return pred();
}

inline proto::JobRecord new_record(const std::string& id, const std::string& idempotency_key = "") {
  proto::JobRecord r;
  r.id = id;
  r.created_ms = now_ms();
  r.options.target_faces = 1234;
  r.options.pure_quad = true;
  r.input_format = "ply";
  r.input_bytes = 4096;
  r.input_sha256 = std::string(64, 'a');
  r.idempotency_key = idempotency_key;
  r.request_hash = std::string(64, 'b');
  return r;
}

class RedisTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const std::string bin = find_redis_server();
    if (bin.empty()) return;
    server_ = std::make_unique<RedisServerProcess>(bin);
    Status s = server_->start();
    if (!s.is_ok()) {
      start_error_ = s.to_string();
      server_.reset();
    }
  }
  static void TearDownTestSuite() { server_.reset(); }

  void SetUp() override {
    if (find_redis_server().empty()) GTEST_SKIP() << "redis-server is not installed (Debian: redis-server)";
    ASSERT_TRUE(server_) << "redis-server did not start: " << start_error_;
    static std::atomic<int> counter{0};
    const std::string n = std::to_string(::getpid()) + "-" + std::to_string(counter++);
    prefix_ = "t" + n + ":";
    stream_ = prefix_ + "queue";
  }

  std::unique_ptr<RedisClient> client(RedisClientOptions o = {}) const {
    return std::make_unique<RedisClient>(*parse_redis_url(server_->url()), o);
  }
  QueueOptions queue_options(const std::string& consumer) const { return QueueOptions{stream_, "workers", consumer}; }
  JobRecordsOptions records_options() const {
    JobRecordsOptions o;
    o.keys.prefix = prefix_;
    return o;
  }

  static inline std::unique_ptr<RedisServerProcess> server_;
  static inline std::string start_error_;
  std::string prefix_;
  std::string stream_;
};

}  // namespace quadcloud::redis::redis_testing
