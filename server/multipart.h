// multipart/form-data uploads (RFC 7578), parsed incrementally as the body arrives: the `file`
// part becomes the job input, the optional `params` part (JSON) the job options. The parser keeps
// at most one part header (16 KiB) and one delimiter's worth of bytes; part contents are handed on.
#pragma once

#include <functional>
#include <optional>
#include <string>
#include <string_view>

#include "quadcloud/engine/status.h"

namespace quadcloud::server {

// The boundary parameter of a multipart/form-data Content-Type; nullopt if it is not one.
std::optional<std::string> multipart_boundary(std::string_view content_type);

// Incremental parser: feed() the body in pieces of any size, then finish().
class MultipartParser {
 public:
  struct Handler {
    std::function<Status(std::string_view name)> part_begin;
    std::function<Status(std::string_view bytes)> part_data;
    std::function<Status()> part_end;
  };
  MultipartParser(std::string boundary, Handler handler);

  // kInvalidArgument when the body cannot be well-formed multipart; errors of the handler as they are.
  Status feed(std::string_view data);
  // The closing delimiter must have been seen.
  Status finish();

 private:
  enum class State { kPreamble, kAfterDelimiter, kHeaders, kBody, kDone };
  Status step();

  std::string delimiter_;       // "--boundary"
  std::string next_delimiter_;  // "\r\n--boundary"
  Handler handler_;
  State state_ = State::kPreamble;
  std::string pending_;
  size_t preamble_seen_ = 0;
  Status error_;
};

struct MultipartUpload {
  std::string params_json;  // "" when there was no params part
};

// Split the body at `body_path`: the `file` part is written to `file_out_path`. kInvalidArgument
// when the body is not well-formed multipart, has no `file` part or more than one.
StatusOr<MultipartUpload> extract_multipart(const std::string& body_path, const std::string& boundary,
                                            const std::string& file_out_path);

}  // namespace quadcloud::server
