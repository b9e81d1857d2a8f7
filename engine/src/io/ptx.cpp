#include "io/ptx.h"

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include "io/text.h"

namespace quadcloud::io {
namespace {

constexpr const char* kStage = "read_ptx";
constexpr std::size_t kBatch = 65536;

Status parse_error(const std::string& message) { return Status(StatusCode::kParseError, kStage, message); }

// Lines of a text, with the position of each, LF or CRLF.
class Cursor {
 public:
  explicit Cursor(std::string_view text) : text_(text) {}
  bool next(std::string_view* line) {
    if (pos_ >= text_.size()) return false;
    const std::size_t nl = text_.find('\n', pos_);
    const std::size_t end = nl == std::string_view::npos ? text_.size() : nl;
    *line = text_.substr(pos_, end - pos_);
    if (!line->empty() && line->back() == '\r') line->remove_suffix(1);
    pos_ = end == text_.size() ? end : end + 1;
    ++number_;
    return true;
  }
  // Skip `n` lines; false when the text ends first.
  bool skip(uint64_t n) {
    for (uint64_t k = 0; k < n; ++k) {
      if (pos_ >= text_.size()) return false;
      const void* nl = std::memchr(text_.data() + pos_, '\n', text_.size() - pos_);
      pos_ = nl == nullptr ? text_.size() : static_cast<std::size_t>(static_cast<const char*>(nl) - text_.data()) + 1;
      ++number_;
    }
    return true;
  }
  bool at_end() {
    // Only blank lines left?
    std::size_t p = pos_;
    while (p < text_.size() && is_space(text_[p])) ++p;
    return p >= text_.size();
  }
  std::size_t pos() const { return pos_; }
  void seek(std::size_t pos, int64_t number) { pos_ = pos, number_ = number; }
  int64_t number() const { return number_; }

 private:
  std::string_view text_;
  std::size_t pos_ = 0;
  int64_t number_ = 0;
};

// Up to `max` numbers of a line; returns how many, -1 for a token that is not a number.
int numbers(std::string_view line, double* out, int max) {
  Tokens tokens(line);
  std::string_view t;
  int n = 0;
  while (tokens.next(&t)) {
    if (n == max) return max + 1;
    if (!parse_double(t, &out[n])) return -1;
    ++n;
  }
  return n;
}

bool count_line(std::string_view line, uint64_t* value) {
  Tokens tokens(line);
  std::string_view t, extra;
  if (!tokens.next(&t) || tokens.next(&extra)) return false;
  const auto [p, ec] = std::from_chars(t.data(), t.data() + t.size(), *value);
  return ec == std::errc() && p == t.data() + t.size();
}

struct Scan {
  uint64_t columns = 0, rows = 0;
  double m[4][4] = {};
  std::size_t data_pos = 0;
  int64_t data_line = 0;
};

// One scan's ten header lines at the cursor.
Status parse_scan_header(Cursor& c, Scan* scan, int index) {
  std::string_view line;
  const std::string where = "PTX scan " + std::to_string(index + 1) + ", line ";
  if (!c.next(&line) || !count_line(line, &scan->columns)) return parse_error(where + std::to_string(c.number()) + ": expected the column count");
  if (!c.next(&line) || !count_line(line, &scan->rows)) return parse_error(where + std::to_string(c.number()) + ": expected the row count");
  double v[5];
  for (int k = 0; k < 4; ++k) {
    if (!c.next(&line) || numbers(line, v, 4) != 3) return parse_error(where + std::to_string(c.number()) + ": expected 3 numbers");
  }
  for (int r = 0; r < 4; ++r) {
    if (!c.next(&line) || numbers(line, v, 4) != 4) {
      return parse_error(where + std::to_string(c.number()) + ": expected 4 numbers of the transform");
    }
    for (int k = 0; k < 4; ++k) {
      if (!std::isfinite(v[k])) return parse_error(where + std::to_string(c.number()) + ": the transform is not finite");
      scan->m[r][k] = v[k];
    }
  }
  scan->data_pos = c.pos();
  scan->data_line = c.number();
  return Status::ok();
}

}  // namespace

bool looks_like_ptx(std::span<const uint8_t> head) {
  std::string_view text(reinterpret_cast<const char*>(head.data()), head.size());
  Cursor c(text);
  std::string_view line;
  uint64_t n = 0;
  double v[5];
  for (int k = 0; k < 2; ++k) {
    if (!c.next(&line) || !count_line(line, &n) || n == 0) return false;
  }
  for (int k = 0; k < 4; ++k) {
    if (!c.next(&line) || numbers(line, v, 4) != 3) return false;
  }
  // The first matrix line must be complete (followed by a newline) in the head.
  const std::size_t before = c.pos();
  if (!c.next(&line) || numbers(line, v, 4) != 4) return false;
  return c.pos() > before && text[c.pos() - 1] == '\n';
}

Status read_ptx(std::span<const uint8_t> bytes, const ReadLimits& limits, PointSink& sink) {
  const std::string_view text(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  // First pass: the scans' headers, each scan's lines skipped, so that the counts are known true.
  std::vector<Scan> scans;
  Cursor c(text);
  uint64_t total = 0;
  while (!c.at_end()) {
    if (scans.size() >= 100000) return parse_error("more than 100000 PTX scans");
    Scan scan;
    QC_RETURN_IF_ERROR(parse_scan_header(c, &scan, static_cast<int>(scans.size())));
    if (scan.columns > (uint64_t{1} << 31) || scan.rows > (uint64_t{1} << 31) ||
        scan.columns * scan.rows > static_cast<uint64_t>(limits.max_points) - total) {
      return Status(StatusCode::kTooLarge, kStage,
                    "PTX scan " + std::to_string(scans.size() + 1) + " declares " + std::to_string(scan.columns) + " x " +
                        std::to_string(scan.rows) + " points; with the scans before it that passes the limit of " +
                        std::to_string(limits.max_points));
    }
    const uint64_t n = scan.columns * scan.rows;
    if (!c.skip(n)) {
      return parse_error("PTX scan " + std::to_string(scans.size() + 1) + " declares " + std::to_string(n) +
                         " points, the file ends first");
    }
    total += n;
    scans.push_back(scan);
  }
  if (scans.empty()) return parse_error("the PTX file is empty");
  CloudHeader header;
  header.declared_points = static_cast<int64_t>(total);
  header.scans = static_cast<int>(scans.size());
  header.has_intensity = true;
  // Colours when the first point line of the first non-empty scan has them.
  for (const Scan& s : scans) {
    if (s.columns * s.rows == 0) continue;
    Cursor first(text);
    first.seek(s.data_pos, s.data_line);
    std::string_view line;
    double v[8];
    header.has_colors = first.next(&line) && numbers(line, v, 7) == 7;
    break;
  }
  QC_RETURN_IF_ERROR(sink.begin(header));
  std::vector<Vec3> positions;
  std::vector<std::array<uint8_t, 3>> colors;
  std::vector<float> intensities;
  std::vector<uint32_t> scan_numbers;  // several scans: each point's
  auto flush = [&]() -> Status {
    if (positions.empty()) return Status::ok();
    PointBatch b;
    b.positions = positions;
    b.intensities = intensities;
    if (header.has_colors) b.colors = colors;
    b.scans = scan_numbers;
    Status s = sink.add(b);
    positions.clear(), colors.clear(), intensities.clear(), scan_numbers.clear();
    return s;
  };
  const int columns_needed = header.has_colors ? 7 : 4;
  for (const Scan& s : scans) {
    c.seek(s.data_pos, s.data_line);
    const uint64_t n = s.columns * s.rows;
    for (uint64_t k = 0; k < n; ++k) {
      std::string_view line;
      c.next(&line);
      double v[8];
      const int got = numbers(line, v, 7);
      if (got < 3 || (got != 4 && got != 7) || got < columns_needed) {
        return parse_error("PTX line " + std::to_string(c.number()) + ": expected `x y z intensity" +
                           (header.has_colors ? " r g b`" : "`"));
      }
      if (v[0] == 0.0 && v[1] == 0.0 && v[2] == 0.0) continue;  // no return at this grid cell
      Vec3 p;
      for (int j = 0; j < 3; ++j) p[j] = v[0] * s.m[0][j] + v[1] * s.m[1][j] + v[2] * s.m[2][j] + s.m[3][j];
      positions.push_back(p);
      intensities.push_back(static_cast<float>(v[3]));
      if (scans.size() > 1) scan_numbers.push_back(static_cast<uint32_t>(&s - scans.data()));
      if (header.has_colors) {
        std::array<uint8_t, 3> col;
        for (int a = 0; a < 3; ++a) {
          const double x = std::isfinite(v[4 + a]) ? v[4 + a] : 0.0;
          col[a] = static_cast<uint8_t>(std::clamp(std::lround(x), 0L, 255L));
        }
        colors.push_back(col);
      }
      if (positions.size() >= kBatch) QC_RETURN_IF_ERROR(flush());
    }
  }
  return flush();
}

}  // namespace quadcloud::io
