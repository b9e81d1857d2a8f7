#include "upload.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

namespace quadcloud::server {

namespace {
constexpr size_t kMaxParams = 64 * 1024;
Status bad(std::string message) { return Status(StatusCode::kInvalidArgument, "multipart", std::move(message)); }
}  // namespace

UploadSink::UploadSink(std::string spool_path, std::optional<std::string> boundary, JobStore* store)
    : path_(std::move(spool_path)), store_(store) {
  info_.path = path_;
  if (boundary) {
    info_.multipart = true;
    MultipartParser::Handler h;
    h.part_begin = [this](std::string_view name) -> Status {
      current_part_ = std::string(name);
      if (current_part_ == "file" && ++file_parts_ > 1) return bad("two parts named \"file\"; send one");
      if (current_part_ == "params" && !info_.params_json.empty()) return bad("two parts named \"params\"; send one");
      return Status::ok();
    };
    h.part_data = [this](std::string_view bytes) -> Status {
      if (current_part_ == "file") return write_file(bytes);
      if (current_part_ == "params") {
        if (info_.params_json.size() + bytes.size() > kMaxParams) return bad("params part larger than 64 KiB");
        info_.params_json.append(bytes);
      }
      return Status::ok();
    };
    h.part_end = [this]() -> Status {
      current_part_.clear();
      return Status::ok();
    };
    multipart_ = std::make_unique<MultipartParser>(*boundary, std::move(h));
  }
}

UploadSink::~UploadSink() {
  if (fd_ >= 0) ::close(fd_);
  if (!taken_) {
    ::unlink(path_.c_str());
    if (store_) store_->release(info_.bytes);
  }
}

Status UploadSink::fail(UploadFailure why, Status status) {
  if (failure_ == UploadFailure::kNone) {
    failure_ = why;
    error_ = std::move(status);
  }
  return error_;
}

Status UploadSink::open() {
  fd_ = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd_ < 0) {
    const bool full = errno == ENOSPC || errno == EDQUOT;
    return fail(full ? UploadFailure::kNoSpace : UploadFailure::kIo,
                Status(StatusCode::kIoError, "upload", std::string("cannot spool the upload: ") + std::strerror(errno)));
  }
  return Status::ok();
}

Status UploadSink::write_file(std::string_view bytes) {
  if (store_ && !store_->try_charge(static_cast<int64_t>(bytes.size()))) {
    return fail(UploadFailure::kStoreFull, Status(StatusCode::kIoError, "upload", "the job store is full (--max-store-bytes)"));
  }
  sha_.update(bytes);
  if (info_.head.size() < kHeadBytes) info_.head.append(bytes.substr(0, kHeadBytes - info_.head.size()));
  info_.bytes += static_cast<int64_t>(bytes.size());
  while (!bytes.empty()) {
    ssize_t n = ::write(fd_, bytes.data(), bytes.size());
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const bool full = n < 0 && (errno == ENOSPC || errno == EDQUOT);
      return fail(full ? UploadFailure::kNoSpace : UploadFailure::kIo,
                  Status(StatusCode::kIoError, "upload", std::string("cannot spool the upload: ") + std::strerror(errno)));
    }
    bytes.remove_prefix(static_cast<size_t>(n));
  }
  return Status::ok();
}

Status UploadSink::write(std::string_view body_bytes) {
  if (!error_.is_ok()) return error_;
  if (fd_ < 0) return fail(UploadFailure::kIo, Status(StatusCode::kIoError, "upload", "spool file not open"));
  if (!multipart_) return write_file(body_bytes);
  Status s = multipart_->feed(body_bytes);
  if (!s.is_ok()) return fail(s.code() == StatusCode::kInvalidArgument ? UploadFailure::kClient : failure_, s);
  return s;
}

StatusOr<UploadInfo> UploadSink::finish() {
  if (!error_.is_ok()) return error_;
  if (multipart_) {
    Status s = multipart_->finish();
    if (s.is_ok() && file_parts_ == 0) s = bad("no part named \"file\"");
    if (!s.is_ok()) return fail(UploadFailure::kClient, s);
  }
  if (::fsync(fd_) != 0) {
    const bool full = errno == ENOSPC || errno == EDQUOT;
    return fail(full ? UploadFailure::kNoSpace : UploadFailure::kIo,
                Status(StatusCode::kIoError, "upload", std::string("fsync of the upload: ") + std::strerror(errno)));
  }
  ::close(fd_);
  fd_ = -1;
  info_.sha256 = sha_.hex_digest();
  taken_ = true;
  return info_;
}

}  // namespace quadcloud::server
