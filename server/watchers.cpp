#include "watchers.h"

#include <vector>

namespace quadcloud::server {

uint64_t WatcherRegistry::add(const std::string& id, WatchFn fn) {
  std::lock_guard lock(mu_);
  const uint64_t token = next_token_++;
  watchers_.emplace(id, std::make_pair(token, std::move(fn)));
  return token;
}

std::optional<std::string> WatcherRegistry::remove(uint64_t token) {
  std::lock_guard lock(mu_);
  for (auto it = watchers_.begin(); it != watchers_.end(); ++it) {
    if (it->second.first == token) {
      std::string id = it->first;
      watchers_.erase(it);
      return id;
    }
  }
  return std::nullopt;
}

bool WatcherRegistry::watched(const std::string& id) const {
  std::lock_guard lock(mu_);
  return watchers_.count(id) > 0;
}

void WatcherRegistry::notify(const std::string& id) const {
  std::vector<WatchFn> fns;
  {
    std::lock_guard lock(mu_);
    auto [first, last] = watchers_.equal_range(id);
    for (auto it = first; it != last; ++it) fns.push_back(it->second.second);
  }
  for (const WatchFn& fn : fns) fn();
}

void WatcherRegistry::notify_all() const {
  std::vector<WatchFn> fns;
  {
    std::lock_guard lock(mu_);
    for (const auto& [id, w] : watchers_) fns.push_back(w.second);
  }
  for (const WatchFn& fn : fns) fn();
}

}  // namespace quadcloud::server
