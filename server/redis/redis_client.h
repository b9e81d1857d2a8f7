// RedisClient: one synchronous hiredis connection, RAII, with URL parsing, connect and command
// timeouts, reconnection with exponential backoff, typed replies and round-trip counters.
//
// Nothing here throws or crashes when Redis is down: every call returns a Status. Connection
// failures (refused, reset, timed out, Redis still loading its AOF) are StatusCode::kIoError with
// stage "redis" (is_redis_unavailable() tells them apart); a reply of type error is kInternal with
// Redis' message. A failed connection is dropped; the next call reconnects once the backoff since
// the last failed attempt has passed (before that it fails fast, without touching the network).
// A read-only command (GET, HGETALL, XLEN, XPENDING, XREAD, ...) that fails on a connection which
// went stale (Redis restarted since its last use) is sent once more on a fresh connection; a
// command that writes is not (it may have run), and neither is one that timed out.
//
// The first RedisClient sets SIGPIPE to ignored for the process (hiredis writes with write(2)).
// One connection, one thread at a time: calls are serialized by a mutex, and a blocking read
// (XREADGROUP BLOCK) holds it for its whole block time, so give blocking readers their own client.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <vector>

#include "quadcloud/engine/status.h"

struct redisContext;

namespace quadcloud::redis {

// redis://[[user]:password@]host[:port][/db]  (port 6379, db 0 by default; [::1] for IPv6)
// unix:///path/to/redis.sock[?db=N]           (password as unix://:pw@/path is not supported)
struct RedisUrl {
  std::string host;         // "" for a unix socket
  int port = 6379;
  std::string socket_path;  // set for unix:// URLs
  std::string user;         // "" = the default user (AUTH password alone)
  std::string password;     // "" = no AUTH
  int db = 0;               // SELECT db when not 0

  // The URL without its password, for logs ("redis://user:***@host:6379/0").
  std::string redacted() const;
};

// kInvalidArgument naming what is wrong (scheme, port, db, percent-encoding).
StatusOr<RedisUrl> parse_redis_url(std::string_view url);

struct RedisClientOptions {
  std::chrono::milliseconds connect_timeout{1000};  // TCP/unix connect and the AUTH/SELECT after it
  std::chrono::milliseconds command_timeout{2000};  // one round trip (blocking reads add their block)
  std::chrono::milliseconds backoff_min{50};        // after the first failed connect
  std::chrono::milliseconds backoff_max{2000};      // doubling up to this
};

// A reply, copied out of hiredis' tree.
struct RedisReply {
  enum class Type { kNil, kString, kStatus, kInteger, kArray, kError };
  Type type = Type::kNil;
  std::string str;                  // kString, kStatus, kError
  int64_t integer = 0;              // kInteger
  std::vector<RedisReply> elements; // kArray

  bool is_nil() const { return type == Type::kNil; }
  bool is_array() const { return type == Type::kArray; }
  // The reply as text: strings and statuses as they are, integers in decimal, "" otherwise.
  std::string as_string() const;
  // An integer reply, or a string that holds a decimal integer; `fallback` otherwise.
  int64_t as_integer(int64_t fallback = 0) const;
};

// Whether a Status means "Redis cannot be reached now" (retry later) rather than a bad command.
bool is_redis_unavailable(const Status& status);

// Counters since construction (monotonic, thread-safe to read through stats()).
struct RedisClientStats {
  uint64_t round_trips = 0;   // request/response exchanges on the socket (a pipeline counts once)
  uint64_t commands = 0;      // commands sent (a pipeline of 3 counts 3)
  uint64_t connects = 0;      // successful connections (the first one included)
  uint64_t connect_failures = 0;
  uint64_t errors = 0;        // calls that returned a non-ok Status (any kind)
  uint64_t script_loads = 0;  // SCRIPT LOAD round trips (also counted in round_trips)
  uint64_t retries = 0;       // read-only commands sent again after a stale connection broke
};

// A Lua script run by EVALSHA; loaded on first use and again after NOSCRIPT (a restarted Redis).
class RedisScript {
 public:
  explicit RedisScript(std::string source) : source_(std::move(source)) {}
  const std::string& source() const { return source_; }

 private:
  friend class RedisClient;
  std::string source_;
  std::mutex mu_;
  std::string sha_;  // "" until loaded
};

class RedisClient {
 public:
  RedisClient(RedisUrl url, RedisClientOptions options = {});
  ~RedisClient();
  RedisClient(const RedisClient&) = delete;
  RedisClient& operator=(const RedisClient&) = delete;

  // Connect now (otherwise the first command does). kIoError when Redis cannot be reached.
  Status connect();
  bool connected() const;

  // Send one command (each argument binary-safe) and wait for its reply. `extra_timeout` is added
  // to the command timeout for this call (a blocking read's block time).
  StatusOr<RedisReply> command(const std::vector<std::string>& args,
                               std::chrono::milliseconds extra_timeout = std::chrono::milliseconds{0});
  // Several commands in one round trip; one reply each, in order (error replies included as
  // Type::kError: the call itself fails only when the connection does).
  StatusOr<std::vector<RedisReply>> pipeline(const std::vector<std::vector<std::string>>& commands);
  // EVALSHA `script` with `keys` and `args` (loading it first when this Redis lacks it).
  StatusOr<RedisReply> eval(RedisScript& script, const std::vector<std::string>& keys,
                            const std::vector<std::string>& args);

  RedisClientStats stats() const;
  const RedisUrl& url() const { return url_; }

 private:
  Status ensure_connected_locked();
  Status connect_locked();
  void drop_locked(const std::string& why);
  Status fail_locked(const std::string& what);
  StatusOr<std::vector<RedisReply>> exchange_locked(const std::vector<std::vector<std::string>>& commands,
                                                    std::chrono::milliseconds extra_timeout);
  StatusOr<std::vector<RedisReply>> exchange_once_locked(const std::vector<std::vector<std::string>>& commands,
                                                         std::chrono::milliseconds extra_timeout);

  const RedisUrl url_;
  const RedisClientOptions options_;
  mutable std::mutex mu_;
  redisContext* ctx_ = nullptr;
  std::chrono::steady_clock::time_point next_attempt_{};
  std::chrono::milliseconds backoff_{0};
  std::string last_error_;
  bool last_failure_was_timeout_ = false;
  RedisClientStats stats_;
};

// Convenience: the reply as an error Status when it is an error reply (kInternal, or kIoError for
// LOADING/BUSY/MASTERDOWN, which mean "not now"), ok otherwise.
Status reply_status(const RedisReply& reply, std::string_view what);

}  // namespace quadcloud::redis
