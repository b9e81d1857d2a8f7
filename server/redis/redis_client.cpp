#include "redis_client.h"

#include <hiredis/hiredis.h>
#include <signal.h>
#include <sys/time.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <charconv>
#include <mutex>

namespace quadcloud::redis {
namespace {

constexpr std::string_view kStage = "redis";

Status unavailable(std::string message) { return Status(StatusCode::kIoError, std::string(kStage), std::move(message)); }

timeval to_timeval(std::chrono::milliseconds ms) {
  timeval tv{};
  tv.tv_sec = static_cast<time_t>(ms.count() / 1000);
  tv.tv_usec = static_cast<suseconds_t>((ms.count() % 1000) * 1000);
  return tv;
}

RedisReply copy_reply(const redisReply* r) {
  RedisReply out;
  if (r == nullptr) return out;
  switch (r->type) {
    case REDIS_REPLY_STRING:
      out.type = RedisReply::Type::kString;
      out.str.assign(r->str, r->len);
      break;
    case REDIS_REPLY_STATUS:
      out.type = RedisReply::Type::kStatus;
      out.str.assign(r->str, r->len);
      break;
    case REDIS_REPLY_ERROR:
      out.type = RedisReply::Type::kError;
      out.str.assign(r->str, r->len);
      break;
    case REDIS_REPLY_INTEGER:
      out.type = RedisReply::Type::kInteger;
      out.integer = r->integer;
      break;
    case REDIS_REPLY_ARRAY:
      out.type = RedisReply::Type::kArray;
      out.elements.reserve(r->elements);
      for (size_t i = 0; i < r->elements; ++i) out.elements.push_back(copy_reply(r->element[i]));
      break;
    default:
      out.type = RedisReply::Type::kNil;
  }
  return out;
}

// Percent-decoding of the user and password parts of a URL.
StatusOr<std::string> percent_decode(std::string_view s) {
  std::string out;
  for (size_t i = 0; i < s.size(); ++i) {
    if (s[i] != '%') {
      out.push_back(s[i]);
      continue;
    }
    int value = 0;
    if (i + 2 >= s.size()) {
      return Status(StatusCode::kInvalidArgument, std::string(kStage), "bad percent-encoding in the Redis URL");
    }
    auto [p, ec] = std::from_chars(s.data() + i + 1, s.data() + i + 3, value, 16);
    if (ec != std::errc() || p != s.data() + i + 3) {
      return Status(StatusCode::kInvalidArgument, std::string(kStage), "bad percent-encoding in the Redis URL");
    }
    out.push_back(static_cast<char>(value));
    i += 2;
  }
  return out;
}

// Commands that change nothing, safe to send twice.
bool is_read_only(const std::vector<std::string>& args) {
  static const char* const kReadOnly[] = {"PING", "GET", "HGET", "HGETALL", "HMGET", "EXISTS", "XLEN", "XPENDING",
                                          "XREAD", "XRANGE", "XINFO", "ZRANGE", "ZREVRANGE", "ZCARD"};
  if (args.empty()) return false;
  std::string name = args[0];
  for (char& ch : name) ch = static_cast<char>(std::toupper(static_cast<unsigned char>(ch)));
  if (name == "SCRIPT") return args.size() > 1 && (args[1] == "LOAD" || args[1] == "load");
  return std::any_of(std::begin(kReadOnly), std::end(kReadOnly), [&](const char* c) { return name == c; });
}

bool parse_int(std::string_view s, int lo, int hi, int* out) {
  int v = 0;
  auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || ec != std::errc() || p != s.data() + s.size() || v < lo || v > hi) return false;
  *out = v;
  return true;
}

Status bad_url(std::string why) {
  return Status(StatusCode::kInvalidArgument, std::string(kStage), "bad Redis URL: " + why);
}

}  // namespace

std::string RedisUrl::redacted() const {
  std::string auth;
  if (!user.empty() || !password.empty()) auth = user + (password.empty() ? "" : ":***") + "@";
  if (!socket_path.empty()) return "unix://" + socket_path + "?db=" + std::to_string(db);
  const bool v6 = host.find(':') != std::string::npos;
  return "redis://" + auth + (v6 ? "[" + host + "]" : host) + ":" + std::to_string(port) + "/" + std::to_string(db);
}

StatusOr<RedisUrl> parse_redis_url(std::string_view url) {
  RedisUrl out;
  if (url.starts_with("unix://")) {
    std::string_view rest = url.substr(7);
    if (auto q = rest.find('?'); q != std::string_view::npos) {
      std::string_view query = rest.substr(q + 1);
      rest = rest.substr(0, q);
      if (!query.starts_with("db=") || !parse_int(query.substr(3), 0, 1 << 20, &out.db)) {
        return bad_url("the only query a unix:// URL takes is ?db=N");
      }
    }
    if (!rest.starts_with("/")) return bad_url("unix:// needs an absolute socket path (unix:///run/redis.sock)");
    out.socket_path = std::string(rest);
    return out;
  }
  if (url.starts_with("rediss://")) return bad_url("TLS (rediss://) is not supported by this build");
  if (!url.starts_with("redis://")) return bad_url("expected redis://host:port/db or unix:///path");
  std::string_view rest = url.substr(8);
  std::string_view path;
  if (auto slash = rest.find('/'); slash != std::string_view::npos) {
    path = rest.substr(slash + 1);
    rest = rest.substr(0, slash);
  }
  if (auto at = rest.rfind('@'); at != std::string_view::npos) {
    std::string_view auth = rest.substr(0, at);
    rest = rest.substr(at + 1);
    std::string_view user = auth, pass;
    if (auto colon = auth.find(':'); colon != std::string_view::npos) {
      user = auth.substr(0, colon);
      pass = auth.substr(colon + 1);
    } else {
      // redis://secret@host: a lone userinfo is the password (as redis-cli and most clients read it).
      pass = auth;
      user = {};
    }
    QC_ASSIGN_OR_RETURN(out.user, percent_decode(user));
    QC_ASSIGN_OR_RETURN(out.password, percent_decode(pass));
  }
  std::string_view port;
  if (rest.starts_with("[")) {
    auto close = rest.find(']');
    if (close == std::string_view::npos) return bad_url("unclosed [ in the IPv6 host");
    out.host = std::string(rest.substr(1, close - 1));
    std::string_view after = rest.substr(close + 1);
    if (!after.empty()) {
      if (!after.starts_with(":")) return bad_url("expected :port after ]");
      port = after.substr(1);
    }
  } else if (auto colon = rest.rfind(':'); colon != std::string_view::npos) {
    out.host = std::string(rest.substr(0, colon));
    port = rest.substr(colon + 1);
  } else {
    out.host = std::string(rest);
  }
  if (out.host.empty()) return bad_url("no host");
  if (!port.empty() && !parse_int(port, 1, 65535, &out.port)) return bad_url("port must be 1..65535");
  if (!path.empty() && !parse_int(path, 0, 1 << 20, &out.db)) return bad_url("the path must be a database number");
  return out;
}

std::string RedisReply::as_string() const {
  switch (type) {
    case Type::kString:
    case Type::kStatus:
    case Type::kError: return str;
    case Type::kInteger: return std::to_string(integer);
    default: return {};
  }
}

int64_t RedisReply::as_integer(int64_t fallback) const {
  if (type == Type::kInteger) return integer;
  if (type != Type::kString && type != Type::kStatus) return fallback;
  int64_t v = 0;
  auto [p, ec] = std::from_chars(str.data(), str.data() + str.size(), v);
  return (str.empty() || ec != std::errc() || p != str.data() + str.size()) ? fallback : v;
}

bool is_redis_unavailable(const Status& status) {
  return status.code() == StatusCode::kIoError && status.stage() == kStage;
}

Status reply_status(const RedisReply& reply, std::string_view what) {
  if (reply.type != RedisReply::Type::kError) return Status::ok();
  const std::string& e = reply.str;
  if (e.starts_with("LOADING") || e.starts_with("BUSY ") || e.starts_with("MASTERDOWN") ||
      e.starts_with("TRYAGAIN")) {
    return unavailable(std::string(what) + ": " + e);
  }
  return Status(StatusCode::kInternal, std::string(kStage), std::string(what) + ": " + e);
}

RedisClient::RedisClient(RedisUrl url, RedisClientOptions options)
    : url_(std::move(url)), options_(options) {
  // hiredis writes with write(2): a write to a connection Redis closed must be an error, not a
  // SIGPIPE that ends the process.
  static std::once_flag ignore_sigpipe;
  std::call_once(ignore_sigpipe, [] { ::signal(SIGPIPE, SIG_IGN); });
}

RedisClient::~RedisClient() {
  if (ctx_ != nullptr) redisFree(ctx_);
}

bool RedisClient::connected() const {
  std::lock_guard lock(mu_);
  return ctx_ != nullptr;
}

RedisClientStats RedisClient::stats() const {
  std::lock_guard lock(mu_);
  return stats_;
}

Status RedisClient::connect() {
  std::lock_guard lock(mu_);
  if (ctx_ != nullptr) return Status::ok();
  return connect_locked();
}

void RedisClient::drop_locked(const std::string& why) {
  if (ctx_ != nullptr) redisFree(ctx_);
  ctx_ = nullptr;
  last_error_ = why;
}

Status RedisClient::connect_locked() {
  const auto now = std::chrono::steady_clock::now();
  const timeval tv = to_timeval(options_.connect_timeout);
  redisContext* c = url_.socket_path.empty() ? redisConnectWithTimeout(url_.host.c_str(), url_.port, tv)
                                             : redisConnectUnixWithTimeout(url_.socket_path.c_str(), tv);
  std::string error;
  if (c == nullptr) {
    error = "out of memory creating a hiredis context";
  } else if (c->err != 0) {
    error = c->errstr;
  }
  if (error.empty()) {
    // AUTH and SELECT go through the connection with the connect timeout.
    redisSetTimeout(c, tv);
    std::vector<std::vector<std::string>> setup;
    if (!url_.password.empty()) {
      if (url_.user.empty()) setup.push_back({"AUTH", url_.password});
      else setup.push_back({"AUTH", url_.user, url_.password});
    }
    if (url_.db != 0) setup.push_back({"SELECT", std::to_string(url_.db)});
    for (const auto& args : setup) {
      std::vector<const char*> argv;
      std::vector<size_t> lens;
      for (const auto& a : args) {
        argv.push_back(a.data());
        lens.push_back(a.size());
      }
      auto* r = static_cast<redisReply*>(redisCommandArgv(c, static_cast<int>(argv.size()), argv.data(), lens.data()));
      ++stats_.round_trips;
      ++stats_.commands;
      if (r == nullptr) {
        error = c->errstr;
        break;
      }
      RedisReply reply = copy_reply(r);
      freeReplyObject(r);
      if (reply.type == RedisReply::Type::kError) {
        error = args[0] + " refused: " + reply.str;
        break;
      }
    }
  }
  if (!error.empty()) {
    if (c != nullptr) redisFree(c);
    ++stats_.connect_failures;
    backoff_ = backoff_.count() == 0 ? options_.backoff_min : std::min(backoff_ * 2, options_.backoff_max);
    next_attempt_ = now + backoff_;
    last_error_ = "cannot connect to " + url_.redacted() + ": " + error;
    return unavailable(last_error_);
  }
  redisSetTimeout(c, to_timeval(options_.command_timeout));
  if (url_.socket_path.empty()) redisEnableKeepAlive(c);
  ctx_ = c;
  backoff_ = std::chrono::milliseconds{0};
  ++stats_.connects;
  return Status::ok();
}

Status RedisClient::ensure_connected_locked() {
  if (ctx_ != nullptr) return Status::ok();
  if (std::chrono::steady_clock::now() < next_attempt_) {
    return unavailable("Redis unavailable (" + last_error_ + "); next reconnect in " +
                       std::to_string(std::chrono::duration_cast<std::chrono::milliseconds>(
                                          next_attempt_ - std::chrono::steady_clock::now())
                                          .count()) +
                       " ms");
  }
  return connect_locked();
}

Status RedisClient::fail_locked(const std::string& what) {
  const int err = errno;
  last_failure_was_timeout_ =
      ctx_ != nullptr && ctx_->err == REDIS_ERR_IO &&
      (err == EAGAIN || err == EWOULDBLOCK || err == ETIMEDOUT ||
       std::string_view(ctx_->errstr).find("temporarily unavailable") != std::string_view::npos ||
       std::string_view(ctx_->errstr).find("timed out") != std::string_view::npos);
  const std::string why = what + " on " + url_.redacted() + ": " + (ctx_ != nullptr ? ctx_->errstr : "no connection");
  drop_locked(why);
  // Reconnect right away on the next call (a restarted Redis is usually back); backoff only
  // starts when that connect fails.
  next_attempt_ = std::chrono::steady_clock::now();
  return unavailable(why);
}

StatusOr<std::vector<RedisReply>> RedisClient::exchange_locked(const std::vector<std::vector<std::string>>& commands,
                                                               std::chrono::milliseconds extra_timeout) {
  const bool reused = ctx_ != nullptr;
  auto replies = exchange_once_locked(commands, extra_timeout);
  // A connection that went stale while idle (Redis restarted since) fails on its first use. For
  // commands that change nothing, one retry on a fresh connection hides that; the others fail, as
  // they may have run before the connection broke. A timeout is not retried (Redis is hung).
  if (!replies.is_ok() && reused && !last_failure_was_timeout_ &&
      std::all_of(commands.begin(), commands.end(), [](const auto& c) { return is_read_only(c); })) {
    ++stats_.retries;
    replies = exchange_once_locked(commands, extra_timeout);
  }
  return replies;
}

StatusOr<std::vector<RedisReply>> RedisClient::exchange_once_locked(const std::vector<std::vector<std::string>>& commands,
                                                                    std::chrono::milliseconds extra_timeout) {
  QC_RETURN_IF_ERROR(ensure_connected_locked());
  for (const auto& args : commands) {
    std::vector<const char*> argv;
    std::vector<size_t> lens;
    argv.reserve(args.size());
    lens.reserve(args.size());
    for (const auto& a : args) {
      argv.push_back(a.data());
      lens.push_back(a.size());
    }
    if (redisAppendCommandArgv(ctx_, static_cast<int>(argv.size()), argv.data(), lens.data()) != REDIS_OK) {
      return fail_locked("cannot queue a command");
    }
  }
  if (extra_timeout.count() > 0) redisSetTimeout(ctx_, to_timeval(options_.command_timeout + extra_timeout));
  ++stats_.round_trips;
  stats_.commands += commands.size();
  std::vector<RedisReply> replies;
  replies.reserve(commands.size());
  for (size_t i = 0; i < commands.size(); ++i) {
    void* raw = nullptr;
    if (redisGetReply(ctx_, &raw) != REDIS_OK || raw == nullptr) {
      return fail_locked("no reply to " + commands[i][0]);
    }
    replies.push_back(copy_reply(static_cast<redisReply*>(raw)));
    freeReplyObject(raw);
  }
  if (extra_timeout.count() > 0) redisSetTimeout(ctx_, to_timeval(options_.command_timeout));
  return replies;
}

StatusOr<RedisReply> RedisClient::command(const std::vector<std::string>& args, std::chrono::milliseconds extra_timeout) {
  if (args.empty()) return Status(StatusCode::kInvalidArgument, std::string(kStage), "empty command");
  std::lock_guard lock(mu_);
  auto replies = exchange_locked({args}, extra_timeout);
  if (!replies.is_ok()) {
    ++stats_.errors;
    return replies.status();
  }
  RedisReply reply = std::move(replies.value().front());
  if (Status s = reply_status(reply, args[0]); !s.is_ok()) {
    ++stats_.errors;
    return s;
  }
  return reply;
}

StatusOr<std::vector<RedisReply>> RedisClient::pipeline(const std::vector<std::vector<std::string>>& commands) {
  if (commands.empty()) return std::vector<RedisReply>{};
  for (const auto& c : commands) {
    if (c.empty()) return Status(StatusCode::kInvalidArgument, std::string(kStage), "empty command in a pipeline");
  }
  std::lock_guard lock(mu_);
  auto replies = exchange_locked(commands, std::chrono::milliseconds{0});
  if (!replies.is_ok()) ++stats_.errors;
  return replies;
}

StatusOr<RedisReply> RedisClient::eval(RedisScript& script, const std::vector<std::string>& keys,
                                       const std::vector<std::string>& args) {
  std::lock_guard lock(mu_);
  auto fail = [&](Status s) -> StatusOr<RedisReply> {
    ++stats_.errors;
    return s;
  };
  for (int attempt = 0; attempt < 2; ++attempt) {
    std::string sha;
    {
      std::lock_guard slock(script.mu_);
      sha = script.sha_;
    }
    if (sha.empty()) {
      auto loaded = exchange_locked({{"SCRIPT", "LOAD", script.source_}}, std::chrono::milliseconds{0});
      ++stats_.script_loads;
      if (!loaded.is_ok()) return fail(loaded.status());
      const RedisReply& r = loaded.value().front();
      if (Status s = reply_status(r, "SCRIPT LOAD"); !s.is_ok()) return fail(s);
      sha = r.str;
      std::lock_guard slock(script.mu_);
      script.sha_ = sha;
    }
    std::vector<std::string> cmd{"EVALSHA", sha, std::to_string(keys.size())};
    cmd.insert(cmd.end(), keys.begin(), keys.end());
    cmd.insert(cmd.end(), args.begin(), args.end());
    auto replies = exchange_locked({cmd}, std::chrono::milliseconds{0});
    if (!replies.is_ok()) return fail(replies.status());
    RedisReply reply = std::move(replies.value().front());
    if (reply.type == RedisReply::Type::kError && reply.str.starts_with("NOSCRIPT")) {
      std::lock_guard slock(script.mu_);
      script.sha_.clear();  // a restarted (or flushed) Redis: load it again
      continue;
    }
    if (Status s = reply_status(reply, "EVALSHA"); !s.is_ok()) return fail(s);
    return reply;
  }
  return fail(Status(StatusCode::kInternal, std::string(kStage), "script not loadable (NOSCRIPT twice)"));
}

}  // namespace quadcloud::redis
