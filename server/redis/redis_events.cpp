#include "redis_events.h"

#include <algorithm>

namespace quadcloud::redis {

const std::string& JobEvent::type() const {
  static const std::string kEmpty;
  auto it = fields.find("type");
  return it == fields.end() ? kEmpty : it->second;
}

std::string JobEvent::field(const std::string& name) const {
  auto it = fields.find(name);
  return it == fields.end() ? std::string() : it->second;
}

bool is_stream_id(const std::string& text) {
  auto dash = text.find('-');
  if (dash == std::string::npos || dash == 0 || dash + 1 == text.size() || text.size() > 41) return false;
  auto digits = [](std::string_view s) { return std::all_of(s.begin(), s.end(), [](char c) { return c >= '0' && c <= '9'; }); };
  return digits(std::string_view(text).substr(0, dash)) && digits(std::string_view(text).substr(dash + 1));
}

RedisJobEvents::RedisJobEvents(RedisClient& client, JobKeys keys) : client_(client), keys_(std::move(keys)) {}

StatusOr<std::vector<JobEvent>> RedisJobEvents::read(const std::string& id, const std::string& after_id, int count,
                                                     std::chrono::milliseconds block) {
  if (!is_stream_id(after_id)) {
    return Status(StatusCode::kInvalidArgument, "redis", "event id must look like 1734420000000-0");
  }
  std::vector<std::string> cmd{"XREAD", "COUNT", std::to_string(std::max(count, 1))};
  if (block.count() > 0) cmd.insert(cmd.end(), {"BLOCK", std::to_string(block.count())});
  cmd.insert(cmd.end(), {"STREAMS", keys_.events(id), after_id});
  QC_ASSIGN_OR_RETURN(RedisReply r, client_.command(cmd, block));
  std::vector<JobEvent> out;
  if (r.is_nil()) return out;
  // [[key, [[id, [field, value, ...]], ...]]]
  if (!r.is_array() || r.elements.empty() || r.elements[0].elements.size() != 2) {
    return Status(StatusCode::kInternal, "redis", "unexpected reply to XREAD");
  }
  for (const RedisReply& e : r.elements[0].elements[1].elements) {
    if (e.elements.size() != 2) continue;
    JobEvent ev;
    ev.id = e.elements[0].as_string();
    const auto& f = e.elements[1].elements;
    for (size_t i = 0; i + 1 < f.size(); i += 2) ev.fields[f[i].as_string()] = f[i + 1].as_string();
    out.push_back(std::move(ev));
  }
  return out;
}

}  // namespace quadcloud::redis
