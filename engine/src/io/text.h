// Small text helpers shared by the ascii readers (PLY ascii, OBJ, XYZ).
#pragma once

#include <cctype>
#include <charconv>
#include <cstdint>
#include <limits>
#include <string_view>
#include <system_error>

namespace quadcloud::io {

// Whether s ends with suffix (given in lower case), ignoring case: file extensions.
inline bool ends_with_nocase(std::string_view s, std::string_view suffix) {
  if (s.size() < suffix.size()) return false;
  for (std::size_t i = 0; i < suffix.size(); ++i) {
    const char c = s[s.size() - suffix.size() + i];
    if (std::tolower(static_cast<unsigned char>(c)) != suffix[i]) return false;
  }
  return true;
}

inline bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\f' || c == '\v'; }

// A whole token as a double ("1e-3", "+2", "nan", "inf" accepted; "0x1p3" and trailing junk are not).
inline bool parse_double(std::string_view token, double* out) {
  if (!token.empty() && token[0] == '+') token.remove_prefix(1);
  if (token.empty() || token[0] == '+') return false;
  const auto [ptr, ec] = std::from_chars(token.data(), token.data() + token.size(), *out);
  // Out-of-range values (1e999) are reported as errors by from_chars; treat them as infinite so that
  // cleaning drops them like other non-finite coordinates.
  if (ec == std::errc::result_out_of_range && ptr == token.data() + token.size()) {
    *out = (token[0] == '-') ? -std::numeric_limits<double>::infinity() : std::numeric_limits<double>::infinity();
    return true;
  }
  return ec == std::errc() && ptr == token.data() + token.size();
}

// Splits text into lines (LF or CRLF), without allocating.
class LineReader {
 public:
  explicit LineReader(std::string_view text) : text_(text) {}
  bool next(std::string_view* line) {
    if (pos_ >= text_.size()) return false;
    const std::size_t nl = text_.find('\n', pos_);
    const std::size_t end = nl == std::string_view::npos ? text_.size() : nl;
    *line = text_.substr(pos_, end - pos_);
    if (!line->empty() && line->back() == '\r') line->remove_suffix(1);
    pos_ = end + 1;
    ++number_;
    return true;
  }
  int64_t number() const { return number_; }  // 1-based number of the last line returned

 private:
  std::string_view text_;
  std::size_t pos_ = 0;
  int64_t number_ = 0;
};

// Splits a line on blanks; `next` returns false when no token is left.
class Tokens {
 public:
  explicit Tokens(std::string_view line) : line_(line) {}
  bool next(std::string_view* token) {
    while (pos_ < line_.size() && is_space(line_[pos_])) ++pos_;
    const std::size_t start = pos_;
    while (pos_ < line_.size() && !is_space(line_[pos_])) ++pos_;
    if (pos_ == start) return false;
    *token = line_.substr(start, pos_ - start);
    return true;
  }

 private:
  std::string_view line_;
  std::size_t pos_ = 0;
};

}  // namespace quadcloud::io
