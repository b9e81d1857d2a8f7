// Progress: how long-running engine work reports progress and learns it was cancelled.
//
// Every stage calls report() now and then and polls cancelled(); when cancelled() turns true the
// stage returns Status kCancelled at its next check. Implementations must be thread-safe: the engine
// may call from several worker threads, and the server reads from its I/O threads.
#pragma once

#include <string_view>

#include "quadcloud/engine/status.h"

namespace quadcloud {

class Progress {
 public:
  virtual ~Progress() = default;
  // `stage`: short stage name ("normals"); `fraction`: done within that stage, in [0, 1].
  virtual void report(std::string_view stage, double fraction) { (void)stage; (void)fraction; }
  // True once the caller wants the work stopped.
  virtual bool cancelled() const { return false; }
};

// Report progress and return kCancelled (with `stage`) if the caller asked to stop. `progress` may be null.
inline Status check_progress(Progress* progress, std::string_view stage, double fraction) {
  if (progress == nullptr) return Status::ok();
  progress->report(stage, fraction);
  if (progress->cancelled()) return Status(StatusCode::kCancelled, std::string(stage), "cancelled");
  return Status::ok();
}

}  // namespace quadcloud
