// libFuzzer target: the multipart/form-data upload parser (server/multipart.h) on arbitrary bytes.
// The input's first line is the Content-Type, the rest the request body (spooled to a file, as the
// server does).
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <string_view>

#include "multipart.h"

namespace {

const std::string& scratch_dir() {
  static const std::string dir = [] {
    std::string d = (std::filesystem::temp_directory_path() / ("fuzz_multipart_" + std::to_string(::getpid()))).string();
    std::filesystem::create_directories(d);
    return d;
  }();
  return dir;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  const std::size_t eol = input.find('\n');
  const std::string_view content_type = input.substr(0, eol);
  const std::string_view body = eol == std::string_view::npos ? std::string_view() : input.substr(eol + 1);
  const std::optional<std::string> boundary = quadcloud::server::multipart_boundary(content_type);
  if (!boundary) return 0;
  const std::string body_path = scratch_dir() + "/body", file_path = scratch_dir() + "/file";
  std::FILE* f = std::fopen(body_path.c_str(), "wb");
  if (f == nullptr) std::abort();
  if (!body.empty() && std::fwrite(body.data(), 1, body.size(), f) != body.size()) std::abort();
  std::fclose(f);
  std::error_code ec;
  std::filesystem::remove(file_path, ec);
  auto r = quadcloud::server::extract_multipart(body_path, *boundary, file_path);
  if (r.is_ok()) {
    // The file part and the params come out of the body: never larger than it.
    const auto file_size = std::filesystem::file_size(file_path, ec);
    if (ec || file_size > body.size() || r->params_json.size() > body.size()) std::abort();
  }
  return 0;
}
