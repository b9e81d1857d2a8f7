#pragma once
// The request target: path and query split and percent-decoded, and the UTF-8 check the router
// applies to them. Apart from the router so that its fuzzer (tests/fuzz/fuzz_url.cpp) builds
// without the rest of the server.

#include <map>
#include <string>
#include <string_view>
#include <utility>

namespace quadcloud::server {

// Split "/a/b?x=1&y=%20" into the path and percent-decoded query parameters (last one wins).
// `+` is a space only in the query (form encoding); in the path it is a `+`.
std::pair<std::string, std::map<std::string, std::string>> split_target(std::string_view target);
std::string percent_decode(std::string_view text, bool plus_is_space = true);
// Well-formed UTF-8 (no overlong forms, no surrogates).
bool valid_utf8(std::string_view text);

}  // namespace quadcloud::server
