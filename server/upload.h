// UploadSink: an upload spooled to disk as it arrives. The bytes of the geometry (the whole body,
// or the `file` part of a multipart body, parsed incrementally) are hashed (SHA-256, OpenSSL EVP)
// and written to a spool file in the same pass; the session calls write() and finish() on the
// blocking pool, never on an I/O thread. finish() fsyncs the file.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "digest.h"
#include "job_store.h"
#include "multipart.h"
#include "quadcloud/engine/status.h"

namespace quadcloud::server {

// What the router needs of a spooled upload.
struct UploadInfo {
  std::string path;         // the geometry, spooled
  int64_t bytes = 0;        // of the geometry
  std::string sha256;       // of the geometry
  std::string head;         // its first bytes (up to 64 KiB): format sniffing, declared counts
  std::string params_json;  // the multipart `params` part, "" if none
  bool multipart = false;
};

// Why a write failed: a full disk (or the store's --max-store-bytes) is 507, not the client's fault.
enum class UploadFailure { kNone, kClient, kNoSpace, kStoreFull, kIo };

class UploadSink {
 public:
  static constexpr size_t kHeadBytes = 64 * 1024;

  // The geometry's bytes are charged to `store` as they are written (refused past its limit).
  UploadSink(std::string spool_path, std::optional<std::string> boundary, JobStore* store);
  ~UploadSink();  // unless finish() succeeded: removes the spool file and releases its bytes
  UploadSink(const UploadSink&) = delete;
  UploadSink& operator=(const UploadSink&) = delete;

  Status open();
  Status write(std::string_view body_bytes);
  // Completes the multipart checks, fsyncs; the result's path belongs to the caller from then on.
  StatusOr<UploadInfo> finish();
  UploadFailure failure() const { return failure_; }

 private:
  Status write_file(std::string_view bytes);
  Status fail(UploadFailure why, Status status);

  std::string path_;
  JobStore* store_;
  int fd_ = -1;
  bool taken_ = false;
  UploadInfo info_;
  Sha256Stream sha_;
  std::unique_ptr<MultipartParser> multipart_;
  std::string current_part_;
  int file_parts_ = 0;
  UploadFailure failure_ = UploadFailure::kNone;
  Status error_;
};

}  // namespace quadcloud::server
