#include "multipart.h"

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <vector>

namespace quadcloud::server {
namespace {

constexpr size_t kMaxPartHeader = 16 * 1024;
constexpr size_t kMaxPreamble = 64 * 1024;
constexpr size_t kMaxParams = 64 * 1024;

Status bad(std::string message) { return Status(StatusCode::kInvalidArgument, "multipart", std::move(message)); }

std::string lower(std::string_view s) {
  std::string out(s);
  for (char& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

// The value of `name="..."` in a Content-Disposition header.
std::string disposition_name(std::string_view headers) {
  std::string lowered = lower(headers);
  size_t at = lowered.find("content-disposition:");
  if (at == std::string::npos) return "";
  size_t end = lowered.find("\r\n", at);
  std::string_view line = std::string_view(headers).substr(at, end == std::string::npos ? std::string::npos : end - at);
  size_t n = line.find("name=\"");
  while (n != std::string::npos && n > 0 && line[n - 1] != ' ' && line[n - 1] != ';') n = line.find("name=\"", n + 1);
  if (n == std::string::npos) return "";
  n += 6;
  size_t close = line.find('"', n);
  return close == std::string_view::npos ? "" : std::string(line.substr(n, close - n));
}

}  // namespace

std::optional<std::string> multipart_boundary(std::string_view content_type) {
  std::string ct = lower(content_type);
  if (ct.rfind("multipart/form-data", 0) != 0) return std::nullopt;
  size_t at = ct.find("boundary=");
  if (at == std::string::npos) return std::string();
  std::string_view b = content_type.substr(at + 9);
  b = b.substr(0, b.find(';'));
  if (b.size() >= 2 && b.front() == '"' && b.back() == '"') b = b.substr(1, b.size() - 2);
  while (!b.empty() && b.back() == ' ') b.remove_suffix(1);
  return std::string(b);
}

MultipartParser::MultipartParser(std::string boundary, Handler handler)
    : delimiter_("--" + boundary), next_delimiter_("\r\n--" + boundary), handler_(std::move(handler)) {
  if (boundary.empty() || boundary.size() > 70) error_ = bad("missing or invalid boundary in Content-Type");
}

Status MultipartParser::feed(std::string_view data) {
  if (!error_.is_ok()) return error_;
  if (state_ == State::kDone) return Status::ok();  // the epilogue is ignored
  pending_.append(data);
  error_ = step();
  return error_;
}

Status MultipartParser::step() {
  for (;;) {
    switch (state_) {
      case State::kPreamble: {
        size_t at = pending_.find(delimiter_);
        if (at == std::string::npos) {
          const size_t keep = std::min(pending_.size(), delimiter_.size() - 1);
          preamble_seen_ += pending_.size() - keep;
          pending_.erase(0, pending_.size() - keep);
          if (preamble_seen_ > kMaxPreamble) return bad("boundary not found in the body");
          return Status::ok();
        }
        pending_.erase(0, at + delimiter_.size());
        state_ = State::kAfterDelimiter;
        break;
      }
      case State::kAfterDelimiter: {
        if (pending_.size() < 2) return Status::ok();
        if (pending_.compare(0, 2, "--") == 0) {
          state_ = State::kDone;
          pending_.clear();
          return Status::ok();
        }
        if (pending_.compare(0, 2, "\r\n") != 0) return bad("malformed delimiter line");
        pending_.erase(0, 2);
        state_ = State::kHeaders;
        break;
      }
      case State::kHeaders: {
        size_t end = pending_.find("\r\n\r\n");
        if (end == std::string::npos) {
          if (pending_.size() > kMaxPartHeader) return bad("part headers larger than 16 KiB");
          return Status::ok();
        }
        if (end > kMaxPartHeader) return bad("part headers larger than 16 KiB");
        const std::string name = disposition_name(std::string_view(pending_).substr(0, end));
        pending_.erase(0, end + 4);
        if (handler_.part_begin) QC_RETURN_IF_ERROR(handler_.part_begin(name));
        state_ = State::kBody;
        break;
      }
      case State::kBody: {
        const std::boyer_moore_horspool_searcher searcher(next_delimiter_.begin(), next_delimiter_.end());
        auto found = std::search(pending_.begin(), pending_.end(), searcher);
        if (found == pending_.end()) {
          const size_t keep = std::min(pending_.size(), next_delimiter_.size() - 1);
          const size_t emit = pending_.size() - keep;
          if (emit > 0) {
            if (handler_.part_data) QC_RETURN_IF_ERROR(handler_.part_data(std::string_view(pending_).substr(0, emit)));
            pending_.erase(0, emit);
          }
          return Status::ok();
        }
        const size_t at = static_cast<size_t>(found - pending_.begin());
        if (at > 0 && handler_.part_data) QC_RETURN_IF_ERROR(handler_.part_data(std::string_view(pending_).substr(0, at)));
        if (handler_.part_end) QC_RETURN_IF_ERROR(handler_.part_end());
        pending_.erase(0, at + next_delimiter_.size());
        state_ = State::kAfterDelimiter;
        break;
      }
      case State::kDone:
        return Status::ok();
    }
  }
}

Status MultipartParser::finish() {
  if (!error_.is_ok()) return error_;
  switch (state_) {
    case State::kDone: return Status::ok();
    case State::kPreamble: return bad("boundary not found in the body");
    case State::kAfterDelimiter: return bad("malformed delimiter line");
    case State::kHeaders: return bad("part headers not terminated");
    case State::kBody: return bad("part not terminated by the boundary (truncated body?)");
  }
  return bad("unreachable");
}

StatusOr<MultipartUpload> extract_multipart(const std::string& body_path, const std::string& boundary,
                                            const std::string& file_out_path) {
  MultipartUpload out;
  std::string current;
  int file_parts = 0;
  std::FILE* file_out = nullptr;
  struct Closer {
    std::FILE*& f;
    ~Closer() {
      if (f) std::fclose(f);
    }
  } closer{file_out};
  MultipartParser::Handler h;
  h.part_begin = [&](std::string_view name) -> Status {
    current = std::string(name);
    if (current == "file") {
      if (++file_parts > 1) return bad("two parts named \"file\"; send one");
      file_out = std::fopen(file_out_path.c_str(), "wb");
      if (!file_out) return Status(StatusCode::kIoError, "multipart", "cannot create " + file_out_path);
    } else if (current == "params") {
      if (!out.params_json.empty()) return bad("two parts named \"params\"; send one");
    }
    return Status::ok();
  };
  h.part_data = [&](std::string_view bytes) -> Status {
    if (current == "file") {
      if (std::fwrite(bytes.data(), 1, bytes.size(), file_out) != bytes.size()) {
        return Status(StatusCode::kIoError, "multipart", "cannot write " + file_out_path);
      }
    } else if (current == "params") {
      if (out.params_json.size() + bytes.size() > kMaxParams) return bad("params part larger than 64 KiB");
      out.params_json.append(bytes);
    }
    return Status::ok();
  };
  MultipartParser parser(boundary, h);
  std::FILE* in = std::fopen(body_path.c_str(), "rb");
  if (!in) return Status(StatusCode::kIoError, "multipart", "cannot read " + body_path);
  std::vector<char> buf(1 << 20);
  size_t n;
  Status s;
  while (s.is_ok() && (n = std::fread(buf.data(), 1, buf.size(), in)) > 0) s = parser.feed(std::string_view(buf.data(), n));
  std::fclose(in);
  QC_RETURN_IF_ERROR(s);
  QC_RETURN_IF_ERROR(parser.finish());
  if (file_out && std::fclose(file_out) != 0) {
    file_out = nullptr;
    return Status(StatusCode::kIoError, "multipart", "cannot write " + file_out_path);
  }
  file_out = nullptr;
  if (file_parts == 0) return bad("no part named \"file\"");
  return out;
}

}  // namespace quadcloud::server
