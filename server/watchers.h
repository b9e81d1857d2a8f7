// WatcherRegistry: who watches which job (JobService::watch), for both backends: tokens for
// unwatch, and the calls on a change. Thread-safe; the callbacks run with no lock held (they may
// unwatch, or watch again).
#pragma once

#include <cstdint>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <utility>

#include "job_service.h"

namespace quadcloud::server {

class WatcherRegistry {
 public:
  // `fn` runs on every notify(id) and notify_all() until remove(token).
  uint64_t add(const std::string& id, WatchFn fn);
  // The job the watcher of `token` watched; nullopt when the token is unknown (removed already).
  std::optional<std::string> remove(uint64_t token);
  // Whether any watcher watches `id`.
  bool watched(const std::string& id) const;
  void notify(const std::string& id) const;
  void notify_all() const;

 private:
  mutable std::mutex mu_;
  std::multimap<std::string, std::pair<uint64_t, WatchFn>> watchers_;
  uint64_t next_token_ = 1;
};

}  // namespace quadcloud::server
