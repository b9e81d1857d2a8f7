#include "redis_server.h"

#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <thread>
#include <vector>

#include "redis_client.h"

namespace quadcloud::redis::redis_testing {
namespace {

int free_loopback_port() {
  int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return 0;
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  socklen_t len = sizeof addr;
  int port = 0;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0 &&
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len) == 0) {
    port = ntohs(addr.sin_port);
  }
  ::close(fd);
  return port;
}

Status error(std::string message) { return Status(StatusCode::kInternal, "test", std::move(message)); }

pid_t spawn_process(const std::vector<std::string>& argv, int stdout_fd, int stderr_fd) {
  std::vector<char*> args;
  for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  pid_t pid = ::fork();
  if (pid == 0) {
    if (stdout_fd >= 0) ::dup2(stdout_fd, 1);
    if (stderr_fd >= 0) ::dup2(stderr_fd, 2);
    ::execv(args[0], args.data());
    ::_exit(127);
  }
  return pid;
}

}  // namespace

std::string find_redis_server() {
  if (const char* env = std::getenv("QUADCLOUD_REDIS_SERVER"); env != nullptr && *env != '\0') {
    return ::access(env, X_OK) == 0 ? env : "";
  }
  const char* path = std::getenv("PATH");
  std::string p = path != nullptr ? path : "/usr/bin:/bin";
  p += ":/usr/sbin:/usr/local/bin";
  size_t start = 0;
  while (start <= p.size()) {
    size_t end = p.find(':', start);
    if (end == std::string::npos) end = p.size();
    std::string candidate = p.substr(start, end - start) + "/redis-server";
    if (end > start && ::access(candidate.c_str(), X_OK) == 0) return candidate;
    start = end + 1;
  }
  return "";
}

RedisServerProcess::RedisServerProcess(std::string binary) : binary_(std::move(binary)) {}

RedisServerProcess::~RedisServerProcess() {
  if (pid_ > 0) stop(SIGKILL);
  if (!dir_.empty()) {
    std::error_code ec;
    std::filesystem::remove_all(dir_, ec);
  }
}

Status RedisServerProcess::spawn() {
  const std::string log = dir_ + "/redis.log";
  int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0600);
  std::vector<std::string> argv{binary_,
                                "--port", std::to_string(port_),
                                "--bind", "127.0.0.1",
                                "--unixsocket", socket_path(),
                                "--unixsocketperm", "700",
                                "--dir", dir_,
                                "--appendonly", "yes",
                                "--appendfsync", "everysec",
                                "--save", "",
                                "--daemonize", "no",
                                "--protected-mode", "no",
                                "--loglevel", "warning"};
  pid_ = spawn_process(argv, fd, fd);
  if (fd >= 0) ::close(fd);
  if (pid_ < 0) return error("fork failed");
  return wait_ready();
}

Status RedisServerProcess::wait_ready() {
  auto url = parse_redis_url(this->url());
  if (!url.is_ok()) return url.status();
  RedisClientOptions o;
  o.connect_timeout = std::chrono::milliseconds(200);
  o.backoff_min = std::chrono::milliseconds(0);
  o.backoff_max = std::chrono::milliseconds(0);
  RedisClient client(*url, o);
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(15);
  while (std::chrono::steady_clock::now() < deadline) {
    int status = 0;
    if (::waitpid(pid_, &status, WNOHANG) == pid_) {
      pid_ = -1;
      return error("redis-server exited while starting (see " + dir_ + "/redis.log)");
    }
    auto r = client.command({"PING"});
    if (r.is_ok() && r->as_string() == "PONG") return Status::ok();
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return error("redis-server did not answer PING within 15 s");
}

Status RedisServerProcess::start() {
  if (pid_ > 0) return Status::ok();
  if (!dir_.empty()) return spawn();  // a restart: same directory, same port, same AOF
  const char* tmp = std::getenv("TMPDIR");
  std::string templ = std::string(tmp != nullptr && *tmp != '\0' ? tmp : "/tmp") + "/qc-redis-XXXXXX";
  if (::mkdtemp(templ.data()) == nullptr) return error("mkdtemp failed");
  dir_ = templ;
  Status last;
  for (int attempt = 0; attempt < 5; ++attempt) {  // the port may be taken between probe and bind
    port_ = free_loopback_port();
    last = spawn();
    if (last.is_ok()) return last;
  }
  return last;
}

void RedisServerProcess::stop(int signal) {
  if (pid_ <= 0) return;
  ::kill(pid_, signal);
  int status = 0;
  ::waitpid(pid_, &status, 0);
  pid_ = -1;
}

void RedisServerProcess::signal(int signal) {
  if (pid_ > 0) ::kill(pid_, signal);
}

ChildProcess::~ChildProcess() {
  kill_and_wait(SIGKILL);
  if (out_fd_ >= 0) ::close(out_fd_);
}

Status ChildProcess::start(const std::vector<std::string>& argv) {
  int fds[2];
  if (::pipe(fds) != 0) return error("pipe failed");
  pid_ = spawn_process(argv, fds[1], -1);
  ::close(fds[1]);
  out_fd_ = fds[0];
  if (pid_ < 0) return error("fork failed");
  return Status::ok();
}

StatusOr<std::string> ChildProcess::read_line(int timeout_ms) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  for (;;) {
    if (auto nl = buffer_.find('\n'); nl != std::string::npos) {
      std::string line = buffer_.substr(0, nl);
      buffer_.erase(0, nl + 1);
      return line;
    }
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return Status(StatusCode::kDeadlineExceeded, "test", "no line from the child");
    pollfd p{out_fd_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) continue;
    char buf[512];
    ssize_t n = ::read(out_fd_, buf, sizeof buf);
    if (n <= 0) return Status(StatusCode::kIoError, "test", "the child closed its stdout");
    buffer_.append(buf, static_cast<size_t>(n));
  }
}

void ChildProcess::kill_and_wait(int signal) {
  if (pid_ <= 0) return;
  ::kill(pid_, signal);
  int status = 0;
  ::waitpid(pid_, &status, 0);
  pid_ = -1;
}

}  // namespace quadcloud::redis::redis_testing
