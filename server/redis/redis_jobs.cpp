#include "redis_jobs.h"

#include <charconv>
#include <cstdio>

namespace quadcloud::redis {
namespace {

// Shared by the scripts: append an event to the job's stream (KEYS[2]), trimmed to about maxlen.
constexpr const char* kEmit = R"lua(
local function emit(maxlen, ...)
  return redis.call('XADD', KEYS[2], 'MAXLEN', '~', maxlen, '*', ...)
end
local function terminal(s) return s == 'succeeded' or s == 'failed' or s == 'cancelled' end
)lua";

std::string with_prelude(const char* body) { return std::string(kEmit) + body; }

// KEYS: job, events, index, queue stream, [idempotency key]
// ARGV: id, created_ms, idempotency ttl ms (0 = none), enqueue '1'/'0', maxlen, field, value, ...
RedisScript create_script(with_prelude(R"lua(
if KEYS[5] then
  local ok
  if tonumber(ARGV[3]) > 0 then
    ok = redis.call('SET', KEYS[5], ARGV[1], 'NX', 'PX', ARGV[3])
  else
    ok = redis.call('SET', KEYS[5], ARGV[1], 'NX')
  end
  if not ok then return {'existing', redis.call('GET', KEYS[5]), ''} end
end
if redis.call('EXISTS', KEYS[1]) == 1 then return redis.error_reply('ERR job ' .. ARGV[1] .. ' exists') end
redis.call('HSET', KEYS[1], unpack(ARGV, 6))
redis.call('HSET', KEYS[1], 'version', 1, 'worker', '', 'entry', '')
redis.call('ZADD', KEYS[3], ARGV[2], ARGV[1])
local entry = ''
if ARGV[4] == '1' then
  entry = redis.call('XADD', KEYS[4], '*', 'job', ARGV[1])
  redis.call('HSET', KEYS[1], 'entry', entry)
end
emit(ARGV[5], 'type', 'state', 'state', 'queued', 'attempt', 0)
return {'created', ARGV[1], entry}
)lua"));

// KEYS: job, events. ARGV: worker, entry, max attempts, now ms, retention ms, maxlen.
RedisScript begin_script(with_prelude(R"lua(
local st = redis.call('HMGET', KEYS[1], 'state', 'attempts', 'progress_stage')
if not st[1] then return {'missing', '', 0} end
local attempts = tonumber(st[2] or '0') or 0
if terminal(st[1]) then return {'terminal', st[1], attempts} end
if attempts >= tonumber(ARGV[3]) then
  local msg = 'the job was interrupted ' .. attempts .. ' times (its worker stopped or lost its lease)'
  redis.call('HSET', KEYS[1], 'state', 'failed', 'finished_ms', ARGV[4],
             'expires_ms', tonumber(ARGV[4]) + tonumber(ARGV[5]), 'worker', '',
             'error_code', 'interrupted', 'error_stage', st[3] or '', 'error_message', msg)
  redis.call('HINCRBY', KEYS[1], 'version', 1)
  emit(ARGV[6], 'type', 'state', 'state', 'failed', 'attempt', attempts,
       'error_code', 'interrupted', 'error_message', msg)
  return {'exhausted', 'failed', attempts}
end
attempts = attempts + 1
redis.call('HSET', KEYS[1], 'state', 'running', 'attempts', attempts, 'worker', ARGV[1],
           'entry', ARGV[2], 'started_ms', ARGV[4])
redis.call('HINCRBY', KEYS[1], 'version', 1)
emit(ARGV[6], 'type', 'state', 'state', 'running', 'attempt', attempts)
return {'started', 'running', attempts}
)lua"));

// KEYS: job, events. ARGV: attempt, stage, fraction, maxlen.
RedisScript progress_script(with_prelude(R"lua(
local st = redis.call('HMGET', KEYS[1], 'state', 'attempts')
if not st[1] then return {'missing', '', 0} end
if st[1] ~= 'running' or st[2] ~= ARGV[1] then return {'refused', st[1], tonumber(st[2] or '0')} end
local seq = redis.call('HINCRBY', KEYS[1], 'progress_seq', 1)
redis.call('HSET', KEYS[1], 'progress_stage', ARGV[2], 'progress_fraction', ARGV[3])
redis.call('HINCRBY', KEYS[1], 'version', 1)
emit(ARGV[4], 'type', 'progress', 'stage', ARGV[2], 'fraction', ARGV[3], 'seq', seq, 'attempt', ARGV[1])
return {'applied', 'running', tonumber(ARGV[1])}
)lua"));

// KEYS: job, events, [queue stream]
// ARGV: allowed states (comma list), attempt ('' = any), new state, maxlen, group ('' = no ack),
//       consumer, entry, field, value, ... (set with the state)
// The event carries the new state and the error fields when they are among the pairs.
RedisScript transition_script(with_prelude(R"lua(
local st = redis.call('HMGET', KEYS[1], 'state', 'attempts')
if not st[1] then return {'missing', '', 0} end
local allowed = false
for s in string.gmatch(ARGV[1], '[^,]+') do
  if s == st[1] then allowed = true end
end
if allowed and ARGV[2] ~= '' and st[2] ~= ARGV[2] then allowed = false end
if not allowed then return {'refused', st[1], tonumber(st[2] or '0')} end
redis.call('HSET', KEYS[1], 'state', ARGV[3], 'worker', '')
local ev = {'type', 'state', 'state', ARGV[3], 'attempt', st[2] or '0'}
for i = 8, #ARGV, 2 do
  redis.call('HSET', KEYS[1], ARGV[i], ARGV[i + 1])
  if ARGV[i] == 'error_code' or ARGV[i] == 'error_message' then
    ev[#ev + 1] = ARGV[i]
    ev[#ev + 1] = ARGV[i + 1]
  end
end
if terminal(ARGV[3]) then redis.call('HDEL', KEYS[1], 'entry') end
redis.call('HINCRBY', KEYS[1], 'version', 1)
emit(ARGV[4], unpack(ev))
if KEYS[3] and ARGV[5] ~= '' then
  redis.call('XACK', KEYS[3], ARGV[5], ARGV[7])
  redis.call('XDEL', KEYS[3], ARGV[7])
end
return {'applied', ARGV[3], tonumber(st[2] or '0')}
)lua"));

// KEYS: job, events, queue stream. ARGV: attempt, group, entry, maxlen.
RedisScript requeue_script(with_prelude(R"lua(
local st = redis.call('HMGET', KEYS[1], 'state', 'attempts')
if not st[1] then return {'missing', '', 0} end
if st[1] ~= 'running' or st[2] ~= ARGV[1] then return {'refused', st[1], tonumber(st[2] or '0')} end
local attempts = tonumber(ARGV[1]) - 1
redis.call('XACK', KEYS[3], ARGV[2], ARGV[3])
redis.call('XDEL', KEYS[3], ARGV[3])
local entry = redis.call('XADD', KEYS[3], '*', 'job', redis.call('HGET', KEYS[1], 'id'))
redis.call('HSET', KEYS[1], 'state', 'queued', 'attempts', attempts, 'worker', '', 'entry', entry)
redis.call('HINCRBY', KEYS[1], 'version', 1)
emit(ARGV[4], 'type', 'state', 'state', 'queued', 'attempt', attempts)
return {'applied', 'queued', attempts}
)lua"));

std::string format_double(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

int64_t to_int(const std::map<std::string, std::string>& f, const char* key) {
  auto it = f.find(key);
  if (it == f.end()) return 0;
  int64_t v = 0;
  std::from_chars(it->second.data(), it->second.data() + it->second.size(), v);
  return v;
}

std::string get(const std::map<std::string, std::string>& f, const char* key) {
  auto it = f.find(key);
  return it == f.end() ? std::string() : it->second;
}

Status bad_reply(std::string_view what) {
  return Status(StatusCode::kInternal, "redis", "unexpected reply to " + std::string(what));
}

// {'applied'|'refused'|'missing', state, attempts}
StatusOr<TransitionResult> transition_result(const RedisReply& r, std::string_view what) {
  if (!r.is_array() || r.elements.size() != 3) return bad_reply(what);
  const std::string outcome = r.elements[0].as_string();
  if (outcome == "missing") return Status(StatusCode::kNotFound, "redis", "no such job");
  TransitionResult t;
  t.applied = outcome == "applied";
  t.current.state = proto::parse_job_state(r.elements[1].as_string()).value_or(proto::JobState::kQueued);
  t.current.attempts = static_cast<int>(r.elements[2].as_integer());
  return t;
}

}  // namespace

std::vector<std::string> job_record_fields(const proto::JobRecord& r) {
  std::vector<std::string> f{
      "id", r.id,
      "state", std::string(proto::job_state_name(r.state)),
      "options", proto::to_json(r.options).dump(),
      "created_ms", std::to_string(r.created_ms),
      "started_ms", std::to_string(r.started_ms),
      "finished_ms", std::to_string(r.finished_ms),
      "expires_ms", std::to_string(r.expires_ms),
      "expired", r.expired ? "1" : "0",
      "progress_stage", r.progress.stage,
      "progress_fraction", format_double(r.progress.fraction),
      "progress_seq", std::to_string(r.progress.seq),
      "input_format", r.input_format,
      "input_bytes", std::to_string(r.input_bytes),
      "input_sha256", r.input_sha256,
      "idempotency_key", r.idempotency_key,
      "request_hash", r.request_hash,
      "attempts", std::to_string(r.attempts),
  };
  if (r.error) {
    f.insert(f.end(), {"error_code", r.error->code, "error_stage", r.error->stage, "error_message", r.error->message});
  }
  return f;
}

StatusOr<proto::JobRecord> job_record_from_fields(const std::map<std::string, std::string>& f) {
  proto::JobRecord r;
  r.id = get(f, "id");
  auto state = proto::parse_job_state(get(f, "state"));
  if (r.id.empty() || !state) return Status(StatusCode::kInternal, "redis", "job hash without id or state");
  r.state = *state;
  if (auto o = f.find("options"); o != f.end()) {
    QC_ASSIGN_OR_RETURN(r.options, proto::parse_job_options_json(o->second, proto::JobOptions{}));
  }
  r.created_ms = to_int(f, "created_ms");
  r.started_ms = to_int(f, "started_ms");
  r.finished_ms = to_int(f, "finished_ms");
  r.expires_ms = to_int(f, "expires_ms");
  r.expired = get(f, "expired") == "1";
  r.progress.stage = get(f, "progress_stage");
  r.progress.fraction = std::strtod(get(f, "progress_fraction").c_str(), nullptr);
  r.progress.seq = static_cast<uint64_t>(to_int(f, "progress_seq"));
  if (f.count("error_code") != 0) {
    r.error = proto::JobError{get(f, "error_code"), get(f, "error_stage"), get(f, "error_message")};
  }
  r.input_format = get(f, "input_format");
  r.input_bytes = to_int(f, "input_bytes");
  r.input_sha256 = get(f, "input_sha256");
  r.idempotency_key = get(f, "idempotency_key");
  r.request_hash = get(f, "request_hash");
  r.attempts = static_cast<int>(to_int(f, "attempts"));
  return r;
}

RedisJobRecords::RedisJobRecords(RedisClient& client, JobRecordsOptions options)
    : client_(client), options_(std::move(options)) {}

StatusOr<CreateResult> RedisJobRecords::create(const proto::JobRecord& record, const RedisJobQueue* queue) {
  if (record.id.empty()) return Status(StatusCode::kInvalidArgument, "redis", "a job record needs an id");
  const JobKeys& k = options_.keys;
  std::vector<std::string> keys{k.job(record.id), k.events(record.id), k.index(),
                                queue != nullptr ? queue->options().stream : k.prefix + "unused"};
  if (!record.idempotency_key.empty()) keys.push_back(k.idempotency(record.idempotency_key));
  std::vector<std::string> args{record.id, std::to_string(record.created_ms), std::to_string(options_.idempotency_ttl_ms),
                                queue != nullptr ? "1" : "0", std::to_string(options_.events_maxlen)};
  proto::JobRecord queued = record;
  queued.state = proto::JobState::kQueued;
  auto fields = job_record_fields(queued);
  args.insert(args.end(), fields.begin(), fields.end());
  QC_ASSIGN_OR_RETURN(RedisReply r, client_.eval(create_script, keys, args));
  if (!r.is_array() || r.elements.size() != 3) return bad_reply("create");
  return CreateResult{r.elements[0].as_string() == "created", r.elements[1].as_string(), r.elements[2].as_string()};
}

StatusOr<proto::JobRecord> RedisJobRecords::get(const std::string& id) {
  QC_ASSIGN_OR_RETURN(RedisReply r, client_.command({"HGETALL", options_.keys.job(id)}));
  if (!r.is_array()) return bad_reply("HGETALL");
  if (r.elements.empty()) return Status(StatusCode::kNotFound, "redis", "no job " + id);
  std::map<std::string, std::string> fields;
  for (size_t i = 0; i + 1 < r.elements.size(); i += 2) fields[r.elements[i].str] = r.elements[i + 1].str;
  return job_record_from_fields(fields);
}

StatusOr<std::optional<std::string>> RedisJobRecords::find_idempotency_key(const std::string& key) {
  QC_ASSIGN_OR_RETURN(RedisReply r, client_.command({"GET", options_.keys.idempotency(key)}));
  if (r.is_nil()) return std::optional<std::string>{};
  return std::optional<std::string>{r.as_string()};
}

StatusOr<std::vector<std::string>> RedisJobRecords::list(int limit) {
  QC_ASSIGN_OR_RETURN(RedisReply r, client_.command({"ZREVRANGE", options_.keys.index(), "0",
                                                     std::to_string(std::max(limit, 1) - 1)}));
  std::vector<std::string> ids;
  for (const RedisReply& e : r.elements) ids.push_back(e.as_string());
  return ids;
}

StatusOr<AttemptResult> RedisJobRecords::begin_attempt(const std::string& id, const std::string& worker,
                                                       const std::string& entry_id, int64_t now_ms) {
  QC_ASSIGN_OR_RETURN(RedisReply r,
                      client_.eval(begin_script, {options_.keys.job(id), options_.keys.events(id)},
                                   {worker, entry_id, std::to_string(options_.max_attempts), std::to_string(now_ms),
                                    std::to_string(options_.retention_ms), std::to_string(options_.events_maxlen)}));
  if (!r.is_array() || r.elements.size() != 3) return bad_reply("begin_attempt");
  const std::string outcome = r.elements[0].as_string();
  AttemptResult a;
  a.outcome = outcome == "started"    ? AttemptOutcome::kStarted
              : outcome == "terminal" ? AttemptOutcome::kTerminal
              : outcome == "exhausted" ? AttemptOutcome::kExhausted
                                       : AttemptOutcome::kMissing;
  a.state = proto::parse_job_state(r.elements[1].as_string()).value_or(proto::JobState::kQueued);
  a.attempt = static_cast<int>(r.elements[2].as_integer());
  return a;
}

StatusOr<TransitionResult> RedisJobRecords::progress(const std::string& id, int attempt, const std::string& stage,
                                                     double fraction) {
  QC_ASSIGN_OR_RETURN(RedisReply r,
                      client_.eval(progress_script, {options_.keys.job(id), options_.keys.events(id)},
                                   {std::to_string(attempt), stage, format_double(fraction),
                                    std::to_string(options_.events_maxlen)}));
  return transition_result(r, "progress");
}

StatusOr<TransitionResult> RedisJobRecords::finish(const std::string& id, int attempt, proto::JobState state,
                                                   const std::optional<proto::JobError>& error, int64_t now_ms,
                                                   const RedisJobQueue* queue, const std::string& entry_id) {
  if (!proto::is_terminal(state)) {
    return Status(StatusCode::kInvalidArgument, "redis", "finish() takes succeeded, failed or cancelled");
  }
  std::vector<std::string> keys{options_.keys.job(id), options_.keys.events(id)};
  const bool ack = queue != nullptr && !entry_id.empty();
  if (ack) keys.push_back(queue->options().stream);
  std::vector<std::string> args{"running", std::to_string(attempt), std::string(proto::job_state_name(state)),
                                std::to_string(options_.events_maxlen), ack ? queue->options().group : "",
                                ack ? queue->options().consumer : "", entry_id,
                                "finished_ms", std::to_string(now_ms),
                                "expires_ms", std::to_string(now_ms + options_.retention_ms)};
  if (state == proto::JobState::kSucceeded) args.insert(args.end(), {"progress_fraction", "1"});
  if (error) {
    args.insert(args.end(), {"error_code", error->code, "error_stage", error->stage, "error_message", error->message});
  }
  QC_ASSIGN_OR_RETURN(RedisReply r, client_.eval(transition_script, keys, args));
  return transition_result(r, "finish");
}

StatusOr<TransitionResult> RedisJobRecords::requeue(const std::string& id, int attempt, const RedisJobQueue& queue,
                                                    const std::string& entry_id) {
  QC_ASSIGN_OR_RETURN(RedisReply r,
                      client_.eval(requeue_script,
                                   {options_.keys.job(id), options_.keys.events(id), queue.options().stream},
                                   {std::to_string(attempt), queue.options().group, entry_id,
                                    std::to_string(options_.events_maxlen)}));
  return transition_result(r, "requeue");
}

StatusOr<TransitionResult> RedisJobRecords::cancel(const std::string& id, int64_t now_ms) {
  std::vector<std::string> args{"queued,running", "", "cancelled", std::to_string(options_.events_maxlen), "", "", "",
                                "finished_ms", std::to_string(now_ms),
                                "expires_ms", std::to_string(now_ms + options_.retention_ms),
                                "error_code", "cancelled", "error_stage", "", "error_message", "cancelled by the user"};
  QC_ASSIGN_OR_RETURN(RedisReply r,
                      client_.eval(transition_script, {options_.keys.job(id), options_.keys.events(id)}, args));
  return transition_result(r, "cancel");
}

Status RedisJobRecords::remove(const std::string& id) {
  auto record = get(id);
  if (!record.is_ok()) return record.status();
  std::vector<std::vector<std::string>> cmds{{"DEL", options_.keys.job(id), options_.keys.events(id)},
                                             {"ZREM", options_.keys.index(), id}};
  if (!record->idempotency_key.empty()) cmds.push_back({"DEL", options_.keys.idempotency(record->idempotency_key)});
  QC_ASSIGN_OR_RETURN(auto replies, client_.pipeline(cmds));
  for (const auto& r : replies) QC_RETURN_IF_ERROR(reply_status(r, "remove"));
  return Status::ok();
}

}  // namespace quadcloud::redis
