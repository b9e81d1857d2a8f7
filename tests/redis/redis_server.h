// A real redis-server for tests: a temporary directory, a free loopback port (and a unix socket),
// appendonly yes, started, stopped with a signal and restarted on the same directory and port (so
// on the same AOF). Tests skip when redis-server is not installed.
#pragma once

#include <string>
#include <sys/types.h>

#include <vector>

#include "quadcloud/engine/status.h"

namespace quadcloud::redis::redis_testing {

// The redis-server binary on PATH (or $QUADCLOUD_REDIS_SERVER), "" when there is none.
std::string find_redis_server();

class RedisServerProcess {
 public:
  explicit RedisServerProcess(std::string binary);
  ~RedisServerProcess();  // SIGKILL if still running, then the directory is removed
  RedisServerProcess(const RedisServerProcess&) = delete;
  RedisServerProcess& operator=(const RedisServerProcess&) = delete;

  // Start (the first time on a fresh directory and a free port; later on the same ones) and wait
  // until it answers PING (it has loaded its AOF).
  Status start();
  // Send `signal` and wait for the process to exit.
  void stop(int signal);
  // Send `signal` without waiting (SIGSTOP / SIGCONT: a hung Redis).
  void signal(int signal);
  bool running() const { return pid_ > 0; }

  int port() const { return port_; }
  const std::string& dir() const { return dir_; }
  std::string url() const { return "redis://127.0.0.1:" + std::to_string(port_); }
  std::string socket_path() const { return dir_ + "/redis.sock"; }

 private:
  Status spawn();
  Status wait_ready();

  std::string binary_;
  std::string dir_;
  int port_ = 0;
  pid_t pid_ = -1;
};

// A child process with its stdout on a pipe (a test helper binary), SIGKILLed by the destructor.
class ChildProcess {
 public:
  ChildProcess() = default;
  ~ChildProcess();
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  Status start(const std::vector<std::string>& argv);
  // The next line of the child's stdout, waiting up to `timeout_ms`; kDeadlineExceeded if none.
  StatusOr<std::string> read_line(int timeout_ms);
  // Send `signal` and reap the child.
  void kill_and_wait(int signal);
  pid_t pid() const { return pid_; }

 private:
  pid_t pid_ = -1;
  int out_fd_ = -1;
  std::string buffer_;
};

}  // namespace quadcloud::redis::redis_testing
