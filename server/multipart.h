// multipart/form-data uploads (RFC 7578), parsed from the spooled request body on disk: the `file`
// part becomes the job input, the optional `params` part (JSON) the job options.
#pragma once

#include <optional>
#include <string>
#include <string_view>

#include "quadcloud/engine/status.h"

namespace quadcloud::server {

// The boundary parameter of a multipart/form-data Content-Type; nullopt if it is not one.
std::optional<std::string> multipart_boundary(std::string_view content_type);

struct MultipartUpload {
  std::string params_json;  // "" when there was no params part
};

// Split the body at `body_path`: the `file` part is written to `file_out_path`. kInvalidArgument
// when the body is not well-formed multipart or has no `file` part.
StatusOr<MultipartUpload> extract_multipart(const std::string& body_path, const std::string& boundary,
                                            const std::string& file_out_path);

}  // namespace quadcloud::server
