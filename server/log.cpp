#include "log.h"

#include <unistd.h>

#include <chrono>

#include "quadcloud/proto/wire.h"

namespace quadcloud::server {

int64_t now_unix_ms() {
  using namespace std::chrono;
  return duration_cast<milliseconds>(system_clock::now().time_since_epoch()).count();
}

void Logger::log(LogLevel level, std::string_view msg, nlohmann::json fields) const {
  if (level < min_level_) return;
  static constexpr const char* kNames[] = {"debug", "info", "warn", "error"};
  nlohmann::json line{{"ts", proto::format_time_ms(now_unix_ms())},
                      {"level", kNames[static_cast<int>(level)]},
                      {"msg", msg}};
  if (fields.is_object()) {
    for (auto& [k, v] : fields.items()) line[k] = v;
  }
  std::string text = line.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  text += '\n';
  const char* p = text.data();
  size_t left = text.size();
  while (left > 0) {
    ssize_t n = ::write(fd_, p, left);
    if (n <= 0) return;
    p += n;
    left -= static_cast<size_t>(n);
  }
}

}  // namespace quadcloud::server
