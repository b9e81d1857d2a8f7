// libFuzzer target: the request-target decoder (path and query, percent-decoding; server/request_target.h)
// on arbitrary bytes.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <string_view>

#include "request_target.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view target(reinterpret_cast<const char*>(data), size);
  // Decoding never grows the text.
  if (quadcloud::server::percent_decode(target).size() > target.size()) std::abort();
  auto [path, query] = quadcloud::server::split_target(target);
  if (path.size() > target.size()) std::abort();
  std::size_t total = 0;
  for (const auto& [key, value] : query) total += key.size() + value.size();
  if (total > target.size()) std::abort();
  return 0;
}
