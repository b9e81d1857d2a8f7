#include "io/pcd.h"

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include "io/binary.h"
#include "io/text.h"

namespace quadcloud::io {
namespace {

constexpr const char* kStage = "read_pcd";
constexpr std::size_t kBatch = 65536;
constexpr int kMaxFields = 4096;

Status parse_error(const std::string& message) { return Status(StatusCode::kParseError, kStage, message); }

struct Field {
  std::string name;
  int size = 4;
  char type = 'F';
  int count = 1;
  uint64_t offset = 0;  // in a binary record (sum of the sizes * counts before it)
  int token = 0;        // index of its first value on an ascii line
};

enum class Data { kAscii, kBinary, kCompressed };

struct Header {
  std::vector<Field> fields;
  uint64_t width = 0, height = 1, points = 0;
  bool have_points = false;
  Data data = Data::kAscii;
  uint64_t record_size = 0;
  int tokens = 0;
  std::size_t data_offset = 0;
};

bool parse_u64(std::string_view t, uint64_t* out) {
  const auto [p, ec] = std::from_chars(t.data(), t.data() + t.size(), *out);
  return ec == std::errc() && p == t.data() + t.size();
}

std::vector<std::string_view> split(std::string_view line) {
  std::vector<std::string_view> out;
  Tokens tokens(line);
  std::string_view t;
  while (out.size() <= kMaxFields && tokens.next(&t)) out.push_back(t);
  return out;
}

Status parse_header(std::string_view text, Header* h) {
  std::size_t pos = 0;
  bool have[4] = {false, false, false, false};  // FIELDS SIZE TYPE COUNT
  std::vector<std::string_view> sizes, types, counts;
  for (int line_no = 1;; ++line_no) {
    if (pos >= text.size()) return parse_error("the PCD header has no DATA line");
    const std::size_t nl = text.find('\n', pos);
    if (nl == std::string_view::npos && text.size() - pos > 65536) return parse_error("PCD header line too long");
    const std::size_t end = nl == std::string_view::npos ? text.size() : nl;
    std::string_view line = text.substr(pos, end - pos);
    pos = nl == std::string_view::npos ? text.size() : nl + 1;
    if (line_no > 1000) return parse_error("the PCD header has no DATA line in its first 1000 lines");
    const std::vector<std::string_view> t = split(line);
    if (t.empty() || t[0][0] == '#') continue;
    if (t.size() > kMaxFields) return parse_error("more than " + std::to_string(kMaxFields) + " PCD fields");
    const std::string_view key = t[0];
    const std::vector<std::string_view> args(t.begin() + 1, t.end());
    auto one_number = [&](uint64_t* v) -> Status {
      if (args.size() != 1 || !parse_u64(args[0], v)) {
        return parse_error("PCD header line " + std::to_string(line_no) + ": " + std::string(key) + " needs one number");
      }
      return Status::ok();
    };
    if (key == "VERSION" || key == "VIEWPOINT") continue;
    if (key == "FIELDS" || key == "COLUMNS") {
      h->fields.assign(args.size(), Field{});
      for (std::size_t i = 0; i < args.size(); ++i) h->fields[i].name = std::string(args[i]);
      have[0] = true;
    } else if (key == "SIZE") {
      sizes = args, have[1] = true;
    } else if (key == "TYPE") {
      types = args, have[2] = true;
    } else if (key == "COUNT") {
      counts = args, have[3] = true;
    } else if (key == "WIDTH") {
      QC_RETURN_IF_ERROR(one_number(&h->width));
    } else if (key == "HEIGHT") {
      QC_RETURN_IF_ERROR(one_number(&h->height));
    } else if (key == "POINTS") {
      QC_RETURN_IF_ERROR(one_number(&h->points));
      h->have_points = true;
    } else if (key == "DATA") {
      if (args.size() != 1) return parse_error("PCD DATA needs one word");
      if (args[0] == "ascii") h->data = Data::kAscii;
      else if (args[0] == "binary") h->data = Data::kBinary;
      else if (args[0] == "binary_compressed") h->data = Data::kCompressed;
      else return Status(StatusCode::kUnsupported, kStage, "PCD DATA '" + std::string(args[0].substr(0, 40)) + "'");
      h->data_offset = pos;
      break;
    } else {
      return parse_error("PCD header line " + std::to_string(line_no) + ": unknown key '" + std::string(key.substr(0, 40)) + "'");
    }
  }
  if (!have[0] || h->fields.empty()) return parse_error("the PCD header has no FIELDS");
  const std::size_t n = h->fields.size();
  if (!have[1] || sizes.size() != n) return parse_error("PCD SIZE must give one size per field");
  if (!have[2] || types.size() != n) return parse_error("PCD TYPE must give one type per field");
  if (have[3] && counts.size() != n) return parse_error("PCD COUNT must give one count per field");
  uint64_t offset = 0;
  int tokens = 0;
  for (std::size_t i = 0; i < n; ++i) {
    Field& f = h->fields[i];
    uint64_t size = 0, count = 1;
    if (!parse_u64(sizes[i], &size) || types[i].size() != 1 || (have[3] && !parse_u64(counts[i], &count))) {
      return parse_error("PCD field '" + f.name + "': bad SIZE, TYPE or COUNT");
    }
    f.type = types[i][0];
    f.size = static_cast<int>(size);
    const bool ok = (f.type == 'F' && (size == 4 || size == 8)) ||
                    ((f.type == 'I' || f.type == 'U') && (size == 1 || size == 2 || size == 4 || size == 8));
    if (!ok) return parse_error("PCD field '" + f.name + "': TYPE " + std::string(types[i]) + " of SIZE " + std::string(sizes[i]));
    if (count < 1 || count > 100000) return parse_error("PCD field '" + f.name + "': COUNT " + std::string(counts[i]));
    f.count = static_cast<int>(count);
    f.offset = offset;
    f.token = tokens;
    offset += size * count;
    tokens += static_cast<int>(count);
    if (tokens > 1'000'000) return parse_error("PCD records of more than a million values");
  }
  h->record_size = offset;
  h->tokens = tokens;
  if (h->width == 0 && h->have_points) h->width = h->points;
  if (!h->have_points) h->points = h->width * h->height;
  if (h->height == 0 || h->width > (uint64_t{1} << 32) || h->height > (uint64_t{1} << 32) ||
      h->width * h->height != h->points) {
    return parse_error("PCD WIDTH " + std::to_string(h->width) + " x HEIGHT " + std::to_string(h->height) +
                       " does not match POINTS " + std::to_string(h->points));
  }
  return Status::ok();
}

// A field's value as a double (integers exactly up to 2^53).
double load_value(const Field& f, const uint8_t* p) {
  switch (f.type) {
    case 'F': return f.size == 4 ? load_le<float>(p) : load_le<double>(p);
    case 'I':
      switch (f.size) {
        case 1: return static_cast<int8_t>(p[0]);
        case 2: return load_le<int16_t>(p);
        case 4: return load_le<int32_t>(p);
        default: return static_cast<double>(load_le<int64_t>(p));
      }
    default:
      switch (f.size) {
        case 1: return p[0];
        case 2: return load_le<uint16_t>(p);
        case 4: return load_le<uint32_t>(p);
        default: return static_cast<double>(load_le<uint64_t>(p));
      }
  }
}

// The packed colour's bits (0x00RRGGBB in the low 32 bits).
uint32_t load_rgb_bits(const Field& f, const uint8_t* p) {
  if (f.size >= 4) return load_le<uint32_t>(p);
  return static_cast<uint32_t>(load_value(f, p));
}

std::array<uint8_t, 3> unpack_rgb(uint32_t bits) {
  return {static_cast<uint8_t>(bits >> 16), static_cast<uint8_t>(bits >> 8), static_cast<uint8_t>(bits)};
}

// Which fields the reader uses (-1: absent).
struct Roles {
  int xyz[3] = {-1, -1, -1};
  int normal[3] = {-1, -1, -1};
  int rgb = -1;
  int intensity = -1;
};

Roles find_roles(const std::vector<Field>& fields) {
  Roles r;
  for (int i = 0; i < static_cast<int>(fields.size()); ++i) {
    const std::string& n = fields[i].name;
    if (fields[i].count != 1) continue;
    for (int a = 0; a < 3; ++a) {
      if (n == std::string(1, static_cast<char>('x' + a))) r.xyz[a] = i;
      if (n == std::string("normal_") + static_cast<char>('x' + a)) r.normal[a] = i;
    }
    if (n == "rgb" || n == "rgba") r.rgb = i;
    if (n == "intensity") r.intensity = i;
  }
  return r;
}

// Batches of decoded points for the sink.
class Batcher {
 public:
  Batcher(PointSink& sink, bool normals, bool colors, bool intensity)
      : sink_(sink), normals_(normals), colors_(colors), intensity_(intensity) {}
  void push(const Vec3& p, const Vec3& n, std::array<uint8_t, 3> c, float i) {
    positions_.push_back(p);
    if (normals_) normal_values_.push_back(n);
    if (colors_) colors_values_.push_back(c);
    if (intensity_) intensities_.push_back(i);
  }
  Status flush_if_full() { return positions_.size() >= kBatch ? flush() : Status::ok(); }
  Status flush() {
    if (positions_.empty()) return Status::ok();
    PointBatch b;
    b.positions = positions_;
    b.normals = normal_values_;
    b.colors = colors_values_;
    b.intensities = intensities_;
    Status s = sink_.add(b);
    positions_.clear(), normal_values_.clear(), colors_values_.clear(), intensities_.clear();
    return s;
  }

 private:
  PointSink& sink_;
  bool normals_, colors_, intensity_;
  std::vector<Vec3> positions_, normal_values_;
  std::vector<std::array<uint8_t, 3>> colors_values_;
  std::vector<float> intensities_;
};

Status read_ascii(std::string_view text, const Header& h, const Roles& roles, Batcher& out) {
  LineReader lines(text);
  std::string_view line;
  uint64_t done = 0;
  std::vector<std::string_view> values(static_cast<std::size_t>(h.tokens));
  while (done < h.points && lines.next(&line)) {
    Tokens tokens(line);
    int n = 0;
    std::string_view t;
    while (n < h.tokens && tokens.next(&t)) values[static_cast<std::size_t>(n++)] = t;
    if (n == 0) continue;
    if (n < h.tokens) {
      return parse_error("PCD data line " + std::to_string(lines.number()) + ": " + std::to_string(n) + " values, " +
                         std::to_string(h.tokens) + " expected");
    }
    auto number = [&](int field, double* v) -> Status {
      const Field& f = h.fields[static_cast<std::size_t>(field)];
      const std::string_view token = values[static_cast<std::size_t>(f.token)];
      if (!parse_double(token, v)) {
        return parse_error("PCD data line " + std::to_string(lines.number()) + ": bad number '" +
                           std::string(token.substr(0, 40)) + "'");
      }
      if (f.type == 'F' && f.size == 4) *v = static_cast<float>(*v);  // the field's declared precision
      return Status::ok();
    };
    Vec3 p, nrm = Vec3::Zero();
    for (int a = 0; a < 3; ++a) QC_RETURN_IF_ERROR(number(roles.xyz[a], &p[a]));
    if (roles.normal[0] >= 0) {
      for (int a = 0; a < 3; ++a) QC_RETURN_IF_ERROR(number(roles.normal[a], &nrm[a]));
    }
    std::array<uint8_t, 3> c{};
    if (roles.rgb >= 0) {
      double v = 0;
      QC_RETURN_IF_ERROR(number(roles.rgb, &v));
      uint32_t bits = 0;
      const std::string_view token = values[static_cast<std::size_t>(h.fields[static_cast<std::size_t>(roles.rgb)].token)];
      const bool digits_only = token.find_first_not_of("0123456789") == std::string_view::npos;
      // PCL writes a float rgb field in ascii as the integer of its bits (older writers: the float).
      if (h.fields[static_cast<std::size_t>(roles.rgb)].type == 'F' && !digits_only) {
        const float f = static_cast<float>(v);
        std::memcpy(&bits, &f, 4);
      } else if (digits_only && v < 4294967296.0) {
        bits = static_cast<uint32_t>(std::stoull(std::string(token)));
      } else if (v >= 0 && v < 4294967296.0) {
        bits = static_cast<uint32_t>(v);
      }
      c = unpack_rgb(bits);
    }
    double intensity = 0;
    if (roles.intensity >= 0) QC_RETURN_IF_ERROR(number(roles.intensity, &intensity));
    out.push(p, nrm, c, static_cast<float>(intensity));
    QC_RETURN_IF_ERROR(out.flush_if_full());
    ++done;
  }
  if (done < h.points) {
    return parse_error("the PCD header declares " + std::to_string(h.points) + " points, the data has " + std::to_string(done));
  }
  return Status::ok();
}

// Binary records: the value of field f of point i is at base + i * stride[f] + start[f].
Status read_records(const uint8_t* base, const Header& h, const Roles& roles, const std::vector<uint64_t>& start,
                    const std::vector<uint64_t>& stride, Batcher& out) {
  auto at = [&](int f, uint64_t i) {
    return base + start[static_cast<std::size_t>(f)] + i * stride[static_cast<std::size_t>(f)];
  };
  for (uint64_t i = 0; i < h.points; ++i) {
    Vec3 p, n = Vec3::Zero();
    for (int a = 0; a < 3; ++a) p[a] = load_value(h.fields[static_cast<std::size_t>(roles.xyz[a])], at(roles.xyz[a], i));
    if (roles.normal[0] >= 0) {
      for (int a = 0; a < 3; ++a) {
        n[a] = load_value(h.fields[static_cast<std::size_t>(roles.normal[a])], at(roles.normal[a], i));
      }
    }
    std::array<uint8_t, 3> c{};
    if (roles.rgb >= 0) c = unpack_rgb(load_rgb_bits(h.fields[static_cast<std::size_t>(roles.rgb)], at(roles.rgb, i)));
    float intensity = 0;
    if (roles.intensity >= 0) {
      intensity = static_cast<float>(load_value(h.fields[static_cast<std::size_t>(roles.intensity)], at(roles.intensity, i)));
    }
    out.push(p, n, c, intensity);
    QC_RETURN_IF_ERROR(out.flush_if_full());
  }
  return Status::ok();
}

}  // namespace

bool lzf_decompress(std::span<const uint8_t> in, std::span<uint8_t> out) {
  std::size_t ip = 0, op = 0;
  const std::size_t in_end = in.size(), out_end = out.size();
  while (ip < in_end) {
    const unsigned ctrl = in[ip++];
    if (ctrl < 32) {
      // A literal run of ctrl + 1 bytes.
      const std::size_t len = ctrl + 1;
      if (len > in_end - ip || len > out_end - op) return false;
      std::memcpy(out.data() + op, in.data() + ip, len);
      ip += len;
      op += len;
      continue;
    }
    // A back reference: length (3 bits, 7 = more in the next byte) + 2, distance (13 bits) + 1.
    std::size_t len = ctrl >> 5;
    if (len == 7) {
      if (ip >= in_end) return false;
      len += in[ip++];
    }
    len += 2;
    if (ip >= in_end) return false;
    const std::size_t distance = ((ctrl & 0x1f) << 8) + in[ip++] + 1;
    if (distance > op || len > out_end - op) return false;
    // Byte by byte: the source may overlap what this copy writes.
    for (std::size_t k = 0; k < len; ++k, ++op) out[op] = out[op - distance];
  }
  return op == out_end;
}

Status read_pcd(std::span<const uint8_t> bytes, const ReadLimits& limits, PointSink& sink) {
  const std::string_view text(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  Header h;
  QC_RETURN_IF_ERROR(parse_header(text, &h));
  const Roles roles = find_roles(h.fields);
  if (roles.xyz[0] < 0 || roles.xyz[1] < 0 || roles.xyz[2] < 0) return parse_error("the PCD file has no x, y and z fields");
  if (h.points > static_cast<uint64_t>(limits.max_points)) {
    return Status(StatusCode::kTooLarge, kStage, "the PCD header declares " + std::to_string(h.points) +
                                                     " points, over the limit of " + std::to_string(limits.max_points));
  }
  const bool normals = roles.normal[0] >= 0 && roles.normal[1] >= 0 && roles.normal[2] >= 0;
  Roles used = roles;
  if (!normals) used.normal[0] = -1;
  const uint64_t left = bytes.size() - h.data_offset;
  const uint8_t* data = bytes.data() + h.data_offset;
  // What the data must hold at least, checked before the sink reserves the declared count.
  const uint64_t record = std::max<uint64_t>(h.record_size, 1);
  if (h.data == Data::kAscii && h.points > 0 && h.points > (left + 1) / (2 * static_cast<uint64_t>(h.tokens))) {
    return parse_error("the PCD header declares " + std::to_string(h.points) + " points of " + std::to_string(h.tokens) +
                       " values, more than the " + std::to_string(left) + " bytes of data can hold");
  }
  if (h.data == Data::kBinary && h.points > left / record) {
    return parse_error("the PCD header declares " + std::to_string(h.points) + " points of " + std::to_string(h.record_size) +
                       " bytes, the data has " + std::to_string(left) + " bytes");
  }
  std::vector<uint8_t> decompressed;
  if (h.data == Data::kCompressed) {
    if (left < 8) return parse_error("truncated PCD binary_compressed data (no sizes)");
    const uint32_t compressed = load_le<uint32_t>(data);
    const uint32_t raw = load_le<uint32_t>(data + 4);
    if (compressed > left - 8) {
      return parse_error("PCD compressed size " + std::to_string(compressed) + " is more than the " +
                         std::to_string(left - 8) + " bytes left");
    }
    if (raw != h.points * h.record_size) {
      return parse_error("PCD uncompressed size " + std::to_string(raw) + " is not POINTS x the record size (" +
                         std::to_string(h.points * h.record_size) + ")");
    }
    // An LZF back reference makes at most 264 bytes from 3: bound the output by the input.
    if (raw > uint64_t{compressed} * 88 + 64) {
      return parse_error("PCD uncompressed size " + std::to_string(raw) + " cannot come from " + std::to_string(compressed) +
                         " bytes of LZF");
    }
    if (static_cast<int64_t>(raw) > limits.max_decoder_bytes) {
      return Status(StatusCode::kTooLarge, kStage, "PCD data decompresses to " + std::to_string(raw) + " bytes, over the limit");
    }
    decompressed.resize(raw);
    if (!lzf_decompress({data + 8, compressed}, decompressed)) {
      return parse_error("PCD binary_compressed data: the LZF stream is corrupt");
    }
  }
  CloudHeader header;
  header.declared_points = static_cast<int64_t>(h.points);
  header.has_normals = normals;
  header.has_colors = roles.rgb >= 0;
  header.has_intensity = roles.intensity >= 0;
  QC_RETURN_IF_ERROR(sink.begin(header));
  Batcher out(sink, normals, roles.rgb >= 0, roles.intensity >= 0);
  if (h.data == Data::kAscii) {
    QC_RETURN_IF_ERROR(read_ascii(text.substr(h.data_offset), h, used, out));
  } else {
    std::vector<uint64_t> start(h.fields.size()), stride(h.fields.size());
    uint64_t field_start = 0;
    for (std::size_t f = 0; f < h.fields.size(); ++f) {
      const uint64_t width = static_cast<uint64_t>(h.fields[f].size) * static_cast<uint64_t>(h.fields[f].count);
      if (h.data == Data::kBinary) {
        start[f] = h.fields[f].offset, stride[f] = h.record_size;
      } else {
        // Field-major: all points' values of field 0, then of field 1, ...
        start[f] = field_start, stride[f] = width;
        field_start += width * h.points;
      }
    }
    QC_RETURN_IF_ERROR(read_records(h.data == Data::kBinary ? data : decompressed.data(), h, used, start, stride, out));
  }
  return out.flush();
}

}  // namespace quadcloud::io
