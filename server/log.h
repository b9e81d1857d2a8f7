// JSON Lines logging on stderr: one object per line with ts, level, msg and optional request_id /
// job_id plus any extra fields. Thread-safe; one write(2) per line so lines never interleave.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

namespace quadcloud::server {

enum class LogLevel { kDebug, kInfo, kWarn, kError };

class Logger {
 public:
  explicit Logger(LogLevel min_level = LogLevel::kInfo, int fd = 2) : min_level_(min_level), fd_(fd) {}

  // `fields` is an object merged into the line (request_id, job_id, route, status, ...).
  void log(LogLevel level, std::string_view msg, nlohmann::json fields = nlohmann::json::object()) const;
  void info(std::string_view msg, nlohmann::json fields = nlohmann::json::object()) const {
    log(LogLevel::kInfo, msg, std::move(fields));
  }
  void warn(std::string_view msg, nlohmann::json fields = nlohmann::json::object()) const {
    log(LogLevel::kWarn, msg, std::move(fields));
  }
  void error(std::string_view msg, nlohmann::json fields = nlohmann::json::object()) const {
    log(LogLevel::kError, msg, std::move(fields));
  }

 private:
  LogLevel min_level_;
  int fd_;
};

// Milliseconds since the Unix epoch (wall clock).
int64_t now_unix_ms();

}  // namespace quadcloud::server
