#include "redis_queue.h"

#include <algorithm>

namespace quadcloud::redis {
namespace {

// KEYS[1] stream; ARGV[1] group, ARGV[2] consumer, ARGV[3..] entry ids.
// An entry still pending for this consumer gets its idle time reset (XCLAIM JUSTID does not count a
// delivery); the ids no longer ours are returned.
RedisScript heartbeat_script(R"lua(
local lost = {}
for i = 3, #ARGV do
  local p = redis.call('XPENDING', KEYS[1], ARGV[1], ARGV[i], ARGV[i], 1)
  if #p == 1 and p[1][2] == ARGV[2] then
    redis.call('XCLAIM', KEYS[1], ARGV[1], ARGV[2], 0, ARGV[i], 'JUSTID')
  else
    lost[#lost + 1] = ARGV[i]
  end
end
return lost
)lua");

// KEYS[1] stream; ARGV[1] group, ARGV[2] consumer, ARGV[3] min idle ms, ARGV[4] cursor, ARGV[5] count.
// Returns {next cursor, {{id, job, deliveries}, ...}}.
RedisScript take_over_script(R"lua(
local r = redis.call('XAUTOCLAIM', KEYS[1], ARGV[1], ARGV[2], ARGV[3], ARGV[4], 'COUNT', ARGV[5])
local out = {}
for _, e in ipairs(r[2]) do
  if e then
    local job = ''
    local fields = e[2] or {}
    for j = 1, #fields, 2 do
      if fields[j] == 'job' then job = fields[j + 1] end
    end
    local p = redis.call('XPENDING', KEYS[1], ARGV[1], e[1], e[1], 1)
    local n = 0
    if #p == 1 then n = p[1][4] end
    out[#out + 1] = {e[1], job, n}
  end
end
return {r[1], out}
)lua");

// KEYS[1] stream; ARGV[1] group, ARGV[2] consumer, ARGV[3] entry id. 1 = acked and deleted.
RedisScript ack_script(R"lua(
local p = redis.call('XPENDING', KEYS[1], ARGV[1], ARGV[3], ARGV[3], 1)
if #p ~= 1 or p[1][2] ~= ARGV[2] then return 0 end
redis.call('XACK', KEYS[1], ARGV[1], ARGV[3])
redis.call('XDEL', KEYS[1], ARGV[3])
return 1
)lua");

Status bad_reply(std::string_view what) {
  return Status(StatusCode::kInternal, "redis", "unexpected reply to " + std::string(what));
}

bool is_nogroup(const Status& s) { return s.message().find("NOGROUP") != std::string::npos; }

}  // namespace

RedisJobQueue::RedisJobQueue(RedisClient& client, QueueOptions options)
    : client_(client), options_(std::move(options)) {}

Status RedisJobQueue::ensure_group() {
  auto r = client_.command({"XGROUP", "CREATE", options_.stream, options_.group, "0", "MKSTREAM"});
  if (!r.is_ok() && r.status().message().find("BUSYGROUP") == std::string::npos) return r.status();
  return Status::ok();
}

StatusOr<std::string> RedisJobQueue::enqueue(const std::string& job_id) {
  QC_ASSIGN_OR_RETURN(RedisReply r, client_.command({"XADD", options_.stream, "*", "job", job_id}));
  return r.as_string();
}

StatusOr<std::vector<QueueEntry>> RedisJobQueue::take(int count, std::chrono::milliseconds block) {
  std::vector<std::string> cmd{"XREADGROUP", "GROUP", options_.group, options_.consumer,
                               "COUNT", std::to_string(std::max(count, 1))};
  if (block.count() > 0) {
    cmd.push_back("BLOCK");
    cmd.push_back(std::to_string(block.count()));
  }
  cmd.insert(cmd.end(), {"STREAMS", options_.stream, ">"});
  auto r = client_.command(cmd, block);
  if (!r.is_ok() && is_nogroup(r.status())) {
    // Redis lost the stream (restarted without its AOF, or flushed): make the group again.
    QC_RETURN_IF_ERROR(ensure_group());
    r = client_.command(cmd, block);
  }
  if (!r.is_ok()) return r.status();
  std::vector<QueueEntry> out;
  if (r->is_nil()) return out;  // timed out
  // [[stream, [[id, [field, value, ...]], ...]]]
  if (!r->is_array() || r->elements.empty() || r->elements[0].elements.size() != 2) return bad_reply("XREADGROUP");
  for (const RedisReply& e : r->elements[0].elements[1].elements) {
    if (e.elements.size() != 2) return bad_reply("XREADGROUP");
    QueueEntry q;
    q.entry_id = e.elements[0].as_string();
    const auto& fields = e.elements[1].elements;
    for (size_t i = 0; i + 1 < fields.size(); i += 2) {
      if (fields[i].str == "job") q.job_id = fields[i + 1].as_string();
    }
    out.push_back(std::move(q));
  }
  return out;
}

StatusOr<std::vector<std::string>> RedisJobQueue::heartbeat(const std::vector<std::string>& entry_ids) {
  if (entry_ids.empty()) return std::vector<std::string>{};
  std::vector<std::string> args{options_.group, options_.consumer};
  args.insert(args.end(), entry_ids.begin(), entry_ids.end());
  QC_ASSIGN_OR_RETURN(RedisReply r, client_.eval(heartbeat_script, {options_.stream}, args));
  std::vector<std::string> lost;
  for (const RedisReply& e : r.elements) lost.push_back(e.as_string());
  return lost;
}

StatusOr<std::vector<QueueEntry>> RedisJobQueue::take_over(std::chrono::milliseconds min_idle, int count) {
  auto r = client_.eval(take_over_script, {options_.stream},
                        {options_.group, options_.consumer, std::to_string(min_idle.count()), autoclaim_cursor_,
                         std::to_string(std::max(count, 1))});
  if (!r.is_ok() && is_nogroup(r.status())) {
    QC_RETURN_IF_ERROR(ensure_group());
    return std::vector<QueueEntry>{};
  }
  if (!r.is_ok()) return r.status();
  if (!r->is_array() || r->elements.size() != 2) return bad_reply("XAUTOCLAIM");
  autoclaim_cursor_ = r->elements[0].as_string();
  if (autoclaim_cursor_.empty()) autoclaim_cursor_ = "0-0";
  std::vector<QueueEntry> out;
  for (const RedisReply& e : r->elements[1].elements) {
    if (e.elements.size() != 3) return bad_reply("XAUTOCLAIM");
    out.push_back(QueueEntry{e.elements[0].as_string(), e.elements[1].as_string(), e.elements[2].as_integer()});
  }
  return out;
}

StatusOr<bool> RedisJobQueue::ack(const std::string& entry_id) {
  QC_ASSIGN_OR_RETURN(RedisReply r,
                      client_.eval(ack_script, {options_.stream}, {options_.group, options_.consumer, entry_id}));
  return r.as_integer() == 1;
}

StatusOr<QueueCounts> RedisJobQueue::counts() {
  QC_ASSIGN_OR_RETURN(auto replies, client_.pipeline({{"XLEN", options_.stream},
                                                      {"XPENDING", options_.stream, options_.group}}));
  QueueCounts c;
  QC_RETURN_IF_ERROR(reply_status(replies[0], "XLEN"));
  c.length = replies[0].as_integer();
  if (replies[1].type == RedisReply::Type::kError) {
    if (replies[1].str.starts_with("NOGROUP")) return c;  // no group yet: nothing pending
    QC_RETURN_IF_ERROR(reply_status(replies[1], "XPENDING"));
  }
  // [count, min id, max id, [[consumer, count], ...]]
  if (!replies[1].is_array() || replies[1].elements.size() != 4) return bad_reply("XPENDING");
  c.pending = replies[1].elements[0].as_integer();
  c.consumers_with_pending = static_cast<int64_t>(replies[1].elements[3].elements.size());
  return c;
}

}  // namespace quadcloud::redis
