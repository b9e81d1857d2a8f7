#include "multipart.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <functional>

namespace quadcloud::server {
namespace {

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

// A read-only mapping of a whole file, unmapped on destruction.
class MappedFile {
 public:
  explicit MappedFile(const std::string& path) {
    int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) return;
    struct stat st {};
    if (::fstat(fd, &st) == 0 && st.st_size > 0) {
      void* p = ::mmap(nullptr, static_cast<size_t>(st.st_size), PROT_READ, MAP_PRIVATE, fd, 0);
      if (p != MAP_FAILED) {
        data_ = static_cast<const char*>(p);
        size_ = static_cast<size_t>(st.st_size);
      }
    }
    ::close(fd);
  }
  ~MappedFile() {
    if (data_) ::munmap(const_cast<char*>(data_), size_);
  }
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;
  std::string_view view() const { return {data_ ? data_ : "", size_}; }

 private:
  const char* data_ = nullptr;
  size_t size_ = 0;
};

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

StatusOr<MultipartUpload> extract_multipart(const std::string& body_path, const std::string& boundary,
                                            const std::string& file_out_path) {
  if (boundary.empty() || boundary.size() > 70) return bad("missing or invalid boundary in Content-Type");
  MappedFile file(body_path);
  std::string_view body = file.view();
  const std::string delimiter = "--" + boundary;
  size_t pos = body.find(delimiter);
  if (pos == std::string_view::npos) return bad("boundary not found in the body");
  MultipartUpload out;
  bool have_file = false;
  const std::string next_delimiter = "\r\n" + delimiter;
  const std::boyer_moore_horspool_searcher searcher(next_delimiter.begin(), next_delimiter.end());
  for (;;) {
    pos += delimiter.size();
    if (body.substr(pos, 2) == "--") break;  // closing delimiter
    if (body.substr(pos, 2) != "\r\n") return bad("malformed delimiter line");
    pos += 2;
    size_t headers_end = body.find("\r\n\r\n", pos);
    if (headers_end == std::string_view::npos) return bad("part headers not terminated");
    std::string name = disposition_name(body.substr(pos, headers_end - pos));
    size_t content = headers_end + 4;
    auto found = std::search(body.begin() + static_cast<std::ptrdiff_t>(content), body.end(), searcher);
    if (found == body.end()) return bad("part not terminated by the boundary (truncated body?)");
    size_t content_end = static_cast<size_t>(found - body.begin());
    std::string_view part = body.substr(content, content_end - content);
    if (name == "file") {
      std::FILE* f = std::fopen(file_out_path.c_str(), "wb");
      if (!f) return Status(StatusCode::kIoError, "multipart", "cannot create " + file_out_path);
      const bool ok = std::fwrite(part.data(), 1, part.size(), f) == part.size();
      if (std::fclose(f) != 0 || !ok) return Status(StatusCode::kIoError, "multipart", "cannot write " + file_out_path);
      have_file = true;
    } else if (name == "params") {
      if (part.size() > 65536) return bad("params part larger than 64 KiB");
      out.params_json.assign(part);
    }
    pos = content_end + 2;  // at the delimiter
  }
  if (!have_file) return bad("no part named \"file\"");
  return out;
}

}  // namespace quadcloud::server
