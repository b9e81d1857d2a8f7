#include "io/ply.h"

#include <algorithm>
#include <array>
#include <bit>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <functional>
#include <limits>
#include <optional>
#include <string>
#include <string_view>

#include "io/text.h"
#include "parallel.h"

namespace quadcloud::io {
namespace {

constexpr const char* kStage = "read_ply";

enum class Encoding { kAscii, kBinaryLittle, kBinaryBig };
enum class Scalar : uint8_t { kInt8, kUint8, kInt16, kUint16, kInt32, kUint32, kFloat32, kFloat64 };

struct Property {
  std::string name;
  bool is_list = false;
  Scalar count_type = Scalar::kUint8;  // lists only
  Scalar type = Scalar::kFloat32;      // the value type (the items' type for a list)
};

struct Element {
  std::string name;
  int64_t count = 0;
  std::vector<Property> properties;
};

struct Header {
  Encoding encoding = Encoding::kAscii;
  std::vector<Element> elements;
  std::size_t data_offset = 0;  // first byte after the end_header line
};

Status parse_error(std::string message) { return Status(StatusCode::kParseError, kStage, std::move(message)); }

int scalar_size(Scalar s) {
  switch (s) {
    case Scalar::kInt8:
    case Scalar::kUint8: return 1;
    case Scalar::kInt16:
    case Scalar::kUint16: return 2;
    case Scalar::kInt32:
    case Scalar::kUint32:
    case Scalar::kFloat32: return 4;
    case Scalar::kFloat64: return 8;
  }
  return 1;
}

bool is_integral(Scalar s) { return s != Scalar::kFloat32 && s != Scalar::kFloat64; }

std::optional<Scalar> parse_scalar(std::string_view name) {
  if (name == "char" || name == "int8") return Scalar::kInt8;
  if (name == "uchar" || name == "uint8") return Scalar::kUint8;
  if (name == "short" || name == "int16") return Scalar::kInt16;
  if (name == "ushort" || name == "uint16") return Scalar::kUint16;
  if (name == "int" || name == "int32") return Scalar::kInt32;
  if (name == "uint" || name == "uint32") return Scalar::kUint32;
  if (name == "float" || name == "float32") return Scalar::kFloat32;
  if (name == "double" || name == "float64") return Scalar::kFloat64;
  return std::nullopt;
}

std::string quoted(std::string_view s) {
  constexpr std::size_t kMax = 40;
  std::string out = "'";
  for (char c : s.substr(0, kMax)) out += (c >= 32 && c < 127) ? c : '?';
  if (s.size() > kMax) out += "...";
  return out + "'";
}

// Split a header line on spaces and tabs.
std::vector<std::string_view> split_words(std::string_view line) {
  std::vector<std::string_view> words;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    std::size_t j = i;
    while (j < line.size() && line[j] != ' ' && line[j] != '\t') ++j;
    if (j > i) words.push_back(line.substr(i, j - i));
    i = j;
  }
  return words;
}

// An element count: decimal digits only, at most 2^62.
StatusOr<int64_t> parse_count(std::string_view element, std::string_view text) {
  const bool digits = !text.empty() && std::all_of(text.begin(), text.end(), [](char c) { return c >= '0' && c <= '9'; });
  if (!digits) {
    return parse_error("element '" + std::string(element) + "' has count " + quoted(text) +
                       ", which is not a non-negative integer");
  }
  int64_t value = 0;
  auto [ptr, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (ec != std::errc() || ptr != text.data() + text.size() || value > (int64_t{1} << 62)) {
    return parse_error("element '" + std::string(element) + "' has count " + quoted(text) + ", which is out of range");
  }
  return value;
}

StatusOr<Header> parse_header(std::span<const uint8_t> bytes) {
  const std::string_view text(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  Header header;
  bool have_format = false;
  std::size_t pos = 0;
  int line_number = 0;
  while (true) {
    if (pos >= text.size()) return parse_error("the header has no end_header line");
    const std::size_t nl = text.find('\n', pos);
    std::string_view line = text.substr(pos, nl == std::string_view::npos ? std::string_view::npos : nl - pos);
    pos = nl == std::string_view::npos ? text.size() : nl + 1;
    ++line_number;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    if (line_number == 1) {
      if (line != "ply") return parse_error("not a PLY file: the first line is not 'ply'");
      continue;
    }
    const std::vector<std::string_view> words = split_words(line);
    if (words.empty()) continue;
    const std::string_view key = words[0];
    if (key == "comment" || key == "obj_info") continue;
    if (key == "end_header") {
      if (!have_format) return parse_error("the header has no format line");
      header.data_offset = pos;
      return header;
    }
    const std::string where = " (header line " + std::to_string(line_number) + ")";
    if (key == "format") {
      if (words.size() != 3) return parse_error("malformed format line" + where);
      if (words[1] == "ascii") {
        header.encoding = Encoding::kAscii;
      } else if (words[1] == "binary_little_endian") {
        header.encoding = Encoding::kBinaryLittle;
      } else if (words[1] == "binary_big_endian") {
        header.encoding = Encoding::kBinaryBig;
      } else {
        return Status(StatusCode::kUnsupported, kStage, "unknown PLY format " + quoted(words[1]));
      }
      if (words[2] != "1.0" && words[2] != "1") {
        return Status(StatusCode::kUnsupported, kStage, "PLY format version " + quoted(words[2]) + " (only 1.0 is read)");
      }
      have_format = true;
    } else if (key == "element") {
      if (words.size() != 3) return parse_error("malformed element line" + where);
      Element element;
      element.name = std::string(words[1]);
      QC_ASSIGN_OR_RETURN(element.count, parse_count(words[1], words[2]));
      header.elements.push_back(std::move(element));
    } else if (key == "property") {
      if (header.elements.empty()) return parse_error("a property before any element" + where);
      Property property;
      if (words.size() >= 2 && words[1] == "list") {
        if (words.size() != 5) return parse_error("malformed list property" + where);
        const auto count_type = parse_scalar(words[2]);
        const auto item_type = parse_scalar(words[3]);
        if (!count_type || !item_type) return parse_error("unknown property type" + where);
        if (!is_integral(*count_type)) return parse_error("a list count must be of an integer type" + where);
        property.is_list = true;
        property.count_type = *count_type;
        property.type = *item_type;
        property.name = std::string(words[4]);
      } else {
        if (words.size() != 3) return parse_error("malformed property line" + where);
        const auto type = parse_scalar(words[1]);
        if (!type) return parse_error("unknown property type " + quoted(words[1]) + where);
        property.type = *type;
        property.name = std::string(words[2]);
      }
      header.elements.back().properties.push_back(std::move(property));
    } else {
      return parse_error("unknown header keyword " + quoted(key) + where);
    }
  }
}

// Reads values of the data section, binary or ascii, never past its end.
class DataReader {
 public:
  DataReader(std::span<const uint8_t> data, Encoding encoding) : data_(data), encoding_(encoding) {}

  std::size_t remaining() const { return data_.size() - pos_; }
  bool ascii() const { return encoding_ == Encoding::kAscii; }
  bool swapped() const { return (encoding_ == Encoding::kBinaryLittle) != (std::endian::native == std::endian::little); }
  std::size_t position() const { return pos_; }
  const uint8_t* here() const { return data_.data() + pos_; }
  void advance(std::size_t bytes) { pos_ += bytes; }

  // One scalar as a double. False at the end of data or (ascii) on a malformed number.
  bool read_value(Scalar type, double* out) {
    if (ascii()) {
      std::string_view token;
      if (!next_token(&token)) return false;
      return parse_double(token, out);
    }
    const int size = scalar_size(type);
    if (remaining() < static_cast<std::size_t>(size)) return false;
    uint8_t raw[8];
    std::memcpy(raw, data_.data() + pos_, size);
    pos_ += size;
    const bool file_little = encoding_ == Encoding::kBinaryLittle;
    if (file_little != (std::endian::native == std::endian::little)) std::reverse(raw, raw + size);
    switch (type) {
      case Scalar::kInt8: *out = static_cast<int8_t>(raw[0]); break;
      case Scalar::kUint8: *out = raw[0]; break;
      case Scalar::kInt16: *out = load<int16_t>(raw); break;
      case Scalar::kUint16: *out = load<uint16_t>(raw); break;
      case Scalar::kInt32: *out = load<int32_t>(raw); break;
      case Scalar::kUint32: *out = load<uint32_t>(raw); break;
      case Scalar::kFloat32: *out = load<float>(raw); break;
      case Scalar::kFloat64: *out = load<double>(raw); break;
    }
    return true;
  }

  // One integer (a list count or an index). False at the end or on a non-integer.
  bool read_integer(Scalar type, int64_t* out) {
    if (ascii()) {
      std::string_view token;
      if (!next_token(&token)) return false;
      if (!token.empty() && token[0] == '+') token.remove_prefix(1);
      auto [ptr, ec] = std::from_chars(token.data(), token.data() + token.size(), *out);
      return ec == std::errc() && ptr == token.data() + token.size();
    }
    double value = 0;
    if (!read_value(type, &value)) return false;
    if (!is_integral(type)) return false;
    *out = static_cast<int64_t>(value);
    return true;
  }

  // Skip `count` values of `type`. False if the data ends first.
  bool skip(Scalar type, int64_t count) {
    if (ascii()) {
      std::string_view token;
      for (int64_t i = 0; i < count; ++i) {
        if (!next_token(&token)) return false;
      }
      return true;
    }
    const std::size_t size = scalar_size(type);
    if (static_cast<uint64_t>(count) > remaining() / size) return false;
    pos_ += static_cast<std::size_t>(count) * size;
    return true;
  }

  // Smallest number of bytes `count` values can take: a binary value its size, an ascii one a
  // character and a separator (the very last needs no separator).
  bool may_hold(int64_t count, std::size_t bytes_each) const {
    if (count <= 0 || bytes_each == 0) return true;
    const uint64_t room = ascii() ? (remaining() + 1) : remaining();
    return static_cast<uint64_t>(count) <= room / bytes_each;
  }
  std::size_t min_bytes(Scalar type) const { return ascii() ? 2 : scalar_size(type); }

 private:
  template <typename T>
  static T load(const uint8_t* raw) {
    T value;
    std::memcpy(&value, raw, sizeof(T));
    return value;
  }

  bool next_token(std::string_view* token) {
    const char* base = reinterpret_cast<const char*>(data_.data());
    while (pos_ < data_.size() && is_space(base[pos_])) ++pos_;
    const std::size_t start = pos_;
    while (pos_ < data_.size() && !is_space(base[pos_])) ++pos_;
    if (pos_ == start) return false;
    *token = std::string_view(base + start, pos_ - start);
    return true;
  }

  std::span<const uint8_t> data_;
  Encoding encoding_;
  std::size_t pos_ = 0;
};

uint8_t to_color_channel(double v, Scalar type) {
  if (!std::isfinite(v)) return 0;
  if (!is_integral(type)) v *= 255.0;  // float colours are 0..1
  return static_cast<uint8_t>(std::clamp(std::lround(v), 0L, 255L));
}

// Which vertex properties feed which attribute (-1: not present).
struct VertexLayout {
  int position[3] = {-1, -1, -1};
  int normal[3] = {-1, -1, -1};
  int color[3] = {-1, -1, -1};
  bool has_normals() const { return normal[0] >= 0 && normal[1] >= 0 && normal[2] >= 0; }
  bool has_colors() const { return color[0] >= 0 && color[1] >= 0 && color[2] >= 0; }
};

StatusOr<VertexLayout> vertex_layout(const Element& element) {
  VertexLayout layout;
  auto assign = [](int* slot, int index) {
    if (*slot < 0) *slot = index;
  };
  for (int i = 0; i < static_cast<int>(element.properties.size()); ++i) {
    const Property& p = element.properties[i];
    const std::string& n = p.name;
    int* slot = nullptr;
    if (n == "x") slot = &layout.position[0];
    else if (n == "y") slot = &layout.position[1];
    else if (n == "z") slot = &layout.position[2];
    else if (n == "nx" || n == "normal_x") slot = &layout.normal[0];
    else if (n == "ny" || n == "normal_y") slot = &layout.normal[1];
    else if (n == "nz" || n == "normal_z") slot = &layout.normal[2];
    else if (n == "red" || n == "diffuse_red") slot = &layout.color[0];
    else if (n == "green" || n == "diffuse_green") slot = &layout.color[1];
    else if (n == "blue" || n == "diffuse_blue") slot = &layout.color[2];
    if (slot == nullptr) continue;
    if (p.is_list) return parse_error("vertex property '" + n + "' is a list, not a scalar");
    assign(slot, i);
  }
  if (layout.position[0] < 0 || layout.position[1] < 0 || layout.position[2] < 0) {
    return parse_error("the vertex element has no x, y and z properties");
  }
  return layout;
}

// Bytes an item of `element` takes at least (lists counted as empty).
std::size_t min_item_bytes(const Element& element, const DataReader& reader) {
  std::size_t bytes = 0;
  for (const Property& p : element.properties) bytes += reader.min_bytes(p.is_list ? p.count_type : p.type);
  return bytes;
}

// One scalar of a binary record as a double, as DataReader::read_value gives it.
inline double load_binary(const uint8_t* at, Scalar type, bool swap) {
  uint8_t raw[8];
  const int size = scalar_size(type);
  std::memcpy(raw, at, size);
  if (swap) std::reverse(raw, raw + size);
  auto load = [&raw](auto value) {
    std::memcpy(&value, raw, sizeof value);
    return static_cast<double>(value);
  };
  switch (type) {
    case Scalar::kInt8: return static_cast<int8_t>(raw[0]);
    case Scalar::kUint8: return raw[0];
    case Scalar::kInt16: return load(int16_t{});
    case Scalar::kUint16: return load(uint16_t{});
    case Scalar::kInt32: return load(int32_t{});
    case Scalar::kUint32: return load(uint32_t{});
    case Scalar::kFloat32: return load(float{});
    case Scalar::kFloat64: return load(double{});
  }
  return 0;
}

// Property index -> (attribute, axis): 0 position, 1 normal, 2 colour; -1 skipped.
std::vector<std::pair<int, int>> vertex_targets(const Element& element, const VertexLayout& layout) {
  std::vector<std::pair<int, int>> target(element.properties.size(), {-1, 0});
  for (int axis = 0; axis < 3; ++axis) {
    target[layout.position[axis]] = {0, axis};
    if (layout.has_normals()) target[layout.normal[axis]] = {1, axis};
    if (layout.has_colors()) target[layout.color[axis]] = {2, axis};
  }
  return target;
}

// Binary vertices of fixed size (no list property): the fields wanted, at their byte offsets in a
// record. Read without a bounds check per value once the whole run is known to fit.
struct FixedRecord {
  std::size_t bytes = 0;
  struct Field {
    std::size_t offset;
    Scalar type;
    int attribute, axis;
  };
  std::vector<Field> fields;
};

std::optional<FixedRecord> fixed_record(const Element& element, const std::vector<std::pair<int, int>>& target,
                                        const DataReader& reader) {
  if (reader.ascii()) return std::nullopt;
  FixedRecord r;
  for (std::size_t i = 0; i < element.properties.size(); ++i) {
    const Property& p = element.properties[i];
    if (p.is_list) return std::nullopt;
    if (target[i].first >= 0) r.fields.push_back({r.bytes, p.type, target[i].first, target[i].second});
    r.bytes += scalar_size(p.type);
  }
  if (r.bytes == 0) return std::nullopt;
  return r;
}

// Vertices [first, first + count) of a fixed-size binary run starting at `data` into the outputs
// (normals, colours null when not read).
void decode_fixed(const FixedRecord& r, const uint8_t* data, bool swap, std::size_t count, Vec3* positions,
                  Vec3* normals, std::array<uint8_t, 3>* colors) {
  for (std::size_t v = 0; v < count; ++v) {
    const uint8_t* rec = data + v * r.bytes;
    for (const FixedRecord::Field& f : r.fields) {
      const double value = load_binary(rec + f.offset, f.type, swap);
      if (f.attribute == 0) positions[v][f.axis] = value;
      else if (f.attribute == 1) normals[v][f.axis] = value;
      else colors[v][f.axis] = to_color_channel(value, f.type);
    }
  }
}

// Vertices [first, first + count) of n, value by value (ascii, or records with lists), into the
// outputs (normals, colours null when not read).
Status read_vertices_generic(const Element& element, const std::vector<std::pair<int, int>>& target, DataReader& reader,
                             std::size_t first, std::size_t count, std::size_t n, Vec3* positions, Vec3* normals,
                             std::array<uint8_t, 3>* colors) {
  for (std::size_t k = 0; k < count; ++k) {
    const std::size_t v = first + k;
    for (std::size_t i = 0; i < element.properties.size(); ++i) {
      const Property& p = element.properties[i];
      if (p.is_list) {
        int64_t list_count = 0;
        if (!reader.read_integer(p.count_type, &list_count) || list_count < 0 ||
            !reader.may_hold(list_count, reader.min_bytes(p.type)) || !reader.skip(p.type, list_count)) {
          return parse_error("vertex " + std::to_string(v) + ": list '" + p.name + "' is malformed or runs past the end");
        }
        continue;
      }
      double value = 0;
      if (!reader.read_value(p.type, &value)) {
        return parse_error("vertex " + std::to_string(v) + " of " + std::to_string(n) + ": property '" + p.name +
                           "' is missing or not a number (file truncated?)");
      }
      const auto [attribute, axis] = target[i];
      if (attribute == 0) positions[k][axis] = value;
      else if (attribute == 1) normals[k][axis] = value;
      else if (attribute == 2) colors[k][axis] = to_color_channel(value, p.type);
    }
  }
  return Status::ok();
}

Status read_vertices(const Element& element, const VertexLayout& layout, DataReader& reader, PointCloud& cloud) {
  const std::size_t n = static_cast<std::size_t>(element.count);
  cloud.positions.assign(n, Vec3::Zero());
  if (layout.has_normals()) cloud.normals.assign(n, Vec3::Zero());
  if (layout.has_colors()) cloud.colors.assign(n, {0, 0, 0});
  const std::vector<std::pair<int, int>> target = vertex_targets(element, layout);
  Vec3* normals = layout.has_normals() ? cloud.normals.data() : nullptr;
  std::array<uint8_t, 3>* colors = layout.has_colors() ? cloud.colors.data() : nullptr;
  // Binary records of one size: decoded in parallel, without a check per value.
  if (const std::optional<FixedRecord> fixed = fixed_record(element, target, reader);
      fixed && n <= reader.remaining() / fixed->bytes) {
    const uint8_t* data = reader.here();
    const bool swap = reader.swapped();
    parallel_for_chunks(static_cast<int64_t>(n), [&](int64_t begin, int64_t end) {
      decode_fixed(*fixed, data + begin * fixed->bytes, swap, static_cast<std::size_t>(end - begin),
                   cloud.positions.data() + begin, normals ? normals + begin : nullptr, colors ? colors + begin : nullptr);
    }, 1 << 16);
    reader.advance(n * fixed->bytes);
    return Status::ok();
  }
  return read_vertices_generic(element, target, reader, 0, n, n, cloud.positions.data(), normals, colors);
}

// The same in batches to a sink; `on_batch` is told the data bytes read after each.
Status stream_vertices(const Element& element, const VertexLayout& layout, DataReader& reader, PointSink& sink,
                       const std::function<Status(std::size_t)>& on_batch) {
  constexpr std::size_t kBatch = std::size_t{1} << 16;
  const std::size_t n = static_cast<std::size_t>(element.count);
  const std::vector<std::pair<int, int>> target = vertex_targets(element, layout);
  const std::optional<FixedRecord> fixed = fixed_record(element, target, reader);
  const bool fast = fixed && n <= reader.remaining() / fixed->bytes;
  const std::size_t batch = std::min(n, kBatch);
  std::vector<Vec3> positions(batch, Vec3::Zero()), normals(layout.has_normals() ? batch : 0, Vec3::Zero());
  std::vector<std::array<uint8_t, 3>> colors(layout.has_colors() ? batch : 0, {0, 0, 0});
  for (std::size_t first = 0; first < n; first += batch) {
    const std::size_t count = std::min(batch, n - first);
    Vec3* nrm = normals.empty() ? nullptr : normals.data();
    std::array<uint8_t, 3>* col = colors.empty() ? nullptr : colors.data();
    if (fast) {
      // On every core, as the whole-file read does (one core decoded a batch while the other waited).
      const uint8_t* data = reader.here();
      const bool swap = reader.swapped();
      parallel_for_chunks(static_cast<int64_t>(count), [&](int64_t begin, int64_t end) {
        decode_fixed(*fixed, data + begin * fixed->bytes, swap, static_cast<std::size_t>(end - begin),
                     positions.data() + begin, nrm ? nrm + begin : nullptr, col ? col + begin : nullptr);
      }, 1 << 13);
      reader.advance(count * fixed->bytes);
    } else {
      QC_RETURN_IF_ERROR(read_vertices_generic(element, target, reader, first, count, n, positions.data(), nrm, col));
    }
    PointBatch b;
    b.positions = std::span<const Vec3>(positions.data(), count);
    if (nrm) b.normals = std::span<const Vec3>(nrm, count);
    if (col) b.colors = std::span<const std::array<uint8_t, 3>>(col, count);
    QC_RETURN_IF_ERROR(sink.add(b));
    if (on_batch) QC_RETURN_IF_ERROR(on_batch(reader.position()));
  }
  return Status::ok();
}

struct FaceSink {
  bool keep = false;
  int64_t vertex_count = -1;  // known once the vertex element was read; -1 before
  std::vector<int32_t>* offsets = nullptr;
  std::vector<int32_t>* indices = nullptr;
};

Status read_faces(const Element& element, int list_index, DataReader& reader, FaceSink& sink) {
  const bool store = sink.keep || sink.vertex_count < 0;
  if (store) sink.offsets->reserve(static_cast<std::size_t>(element.count) + 1);
  std::vector<int32_t> scratch;
  for (int64_t f = 0; f < element.count; ++f) {
    for (std::size_t i = 0; i < element.properties.size(); ++i) {
      const Property& p = element.properties[i];
      int64_t count = 1;
      if (p.is_list && (!reader.read_integer(p.count_type, &count) || count < 0 ||
                        !reader.may_hold(count, reader.min_bytes(p.type)))) {
        return parse_error("face " + std::to_string(f) + ": list '" + p.name + "' has a bad count or runs past the end");
      }
      if (static_cast<int>(i) != list_index) {
        if (!reader.skip(p.type, count)) return parse_error("face " + std::to_string(f) + ": data ends early");
        continue;
      }
      if (count < 3) return parse_error("face " + std::to_string(f) + " has " + std::to_string(count) + " corners (at least 3)");
      scratch.clear();
      for (int64_t c = 0; c < count; ++c) {
        int64_t index = 0;
        if (!reader.read_integer(p.type, &index)) {
          return parse_error("face " + std::to_string(f) + ": index missing or not an integer (file truncated?)");
        }
        const int64_t bound = sink.vertex_count >= 0 ? sink.vertex_count : std::numeric_limits<int32_t>::max();
        if (index < 0 || index >= bound) {
          return parse_error("face " + std::to_string(f) + " has vertex index " + std::to_string(index) +
                             (index < 0 ? " (negative)" : " (out of range)"));
        }
        scratch.push_back(static_cast<int32_t>(index));
      }
      if (store) {
        if (sink.indices->size() + scratch.size() > static_cast<std::size_t>(std::numeric_limits<int32_t>::max())) {
          return Status(StatusCode::kTooLarge, kStage, "more than 2^31 face corners");
        }
        sink.indices->insert(sink.indices->end(), scratch.begin(), scratch.end());
        sink.offsets->push_back(static_cast<int32_t>(sink.indices->size()));
      }
    }
  }
  return Status::ok();
}

Status skip_element(const Element& element, DataReader& reader) {
  if (element.properties.empty()) return Status::ok();  // items of no property take no bytes
  for (int64_t item = 0; item < element.count; ++item) {
    for (const Property& p : element.properties) {
      int64_t count = 1;
      if (p.is_list && (!reader.read_integer(p.count_type, &count) || count < 0 ||
                        !reader.may_hold(count, reader.min_bytes(p.type)))) {
        return parse_error("element '" + element.name + "' item " + std::to_string(item) + ": bad list count");
      }
      if (!reader.skip(p.type, count)) {
        return parse_error("element '" + element.name + "' item " + std::to_string(item) + ": data ends early");
      }
    }
  }
  return Status::ok();
}

int face_list_index(const Element& element) {
  for (int i = 0; i < static_cast<int>(element.properties.size()); ++i) {
    const Property& p = element.properties[i];
    if (p.is_list && (p.name == "vertex_indices" || p.name == "vertex_index")) return i;
  }
  return -1;
}

void append_scalar_le(std::vector<uint8_t>& out, const void* value, std::size_t size) {
  uint8_t raw[8];
  std::memcpy(raw, value, size);
  if constexpr (std::endian::native != std::endian::little) std::reverse(raw, raw + size);
  out.insert(out.end(), raw, raw + size);
}

void append_text(std::vector<uint8_t>& out, std::string_view s) { out.insert(out.end(), s.begin(), s.end()); }

void append_number(std::vector<uint8_t>& out, double v, bool float64) {
  char buffer[40];
  const int n = float64 ? std::snprintf(buffer, sizeof(buffer), "%.17g", v)
                        : std::snprintf(buffer, sizeof(buffer), "%.9g", static_cast<double>(static_cast<float>(v)));
  out.insert(out.end(), buffer, buffer + n);
}

std::string header_text(std::size_t vertices, bool normals, bool colors, std::size_t faces, bool wide_counts, bool binary,
                        bool float64) {
  const std::string type = float64 ? "property double " : "property float ";
  std::string h = "ply\nformat ";
  h += binary ? "binary_little_endian 1.0\n" : "ascii 1.0\n";
  h += "comment written by quadcloud\n";
  h += "element vertex " + std::to_string(vertices) + "\n";
  h += type + "x\n" + type + "y\n" + type + "z\n";
  if (normals) h += type + "nx\n" + type + "ny\n" + type + "nz\n";
  if (colors) h += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  if (faces > 0) {
    h += "element face " + std::to_string(faces) + "\n";
    h += wide_counts ? "property list int int vertex_indices\n" : "property list uchar int vertex_indices\n";
  }
  h += "end_header\n";
  return h;
}

void append_vertex(std::vector<uint8_t>& out, const PointCloud& cloud, const std::vector<Vec3>& positions,
                   std::size_t i, bool normals, bool colors, bool binary, bool float64) {
  auto put = [&](double v, bool last) {
    if (binary && float64) {
      append_scalar_le(out, &v, 8);
    } else if (binary) {
      const float f = static_cast<float>(v);
      append_scalar_le(out, &f, 4);
    } else {
      append_number(out, v, float64);
      out.push_back(last ? '\n' : ' ');
    }
  };
  const bool more = normals || colors;
  for (int a = 0; a < 3; ++a) put(positions[i][a], a == 2 && !more);
  if (normals) {
    for (int a = 0; a < 3; ++a) put(cloud.normals[i][a], a == 2 && !colors);
  }
  if (colors) {
    for (int a = 0; a < 3; ++a) {
      const uint8_t c = cloud.colors[i][a];
      if (binary) {
        out.push_back(c);
      } else {
        append_text(out, std::to_string(c));
        out.push_back(a == 2 ? '\n' : ' ');
      }
    }
  }
}

}  // namespace

namespace {

// A parsed header whose elements were checked against the bytes and the limits.
struct Prepared {
  Header header;
  int vertex_element = -1;
  int face_element = -1;
  VertexLayout layout;
};

StatusOr<Prepared> prepare(std::span<const uint8_t> bytes, const ReadLimits& limits) {
  Prepared out;
  QC_ASSIGN_OR_RETURN(out.header, parse_header(bytes));
  const Header& header = out.header;
  const DataReader reader(bytes.subspan(header.data_offset), header.encoding);

  // Every element must fit in the bytes left, each item taking at least its smallest size.
  uint64_t need = 0;
  const uint64_t room = reader.ascii() ? (reader.remaining() + 1) / 2 : reader.remaining();
  int& vertex_element = out.vertex_element;
  int& face_element = out.face_element;
  for (int e = 0; e < static_cast<int>(header.elements.size()); ++e) {
    const Element& element = header.elements[e];
    const std::size_t each = min_item_bytes(element, reader) / (reader.ascii() ? 2 : 1);
    if (each > 0 && static_cast<uint64_t>(element.count) > (room - std::min(need, room)) / each) {
      return parse_error("element '" + element.name + "' declares " + std::to_string(element.count) +
                         " items, more than the " + std::to_string(reader.remaining()) + " data bytes can hold");
    }
    need += static_cast<uint64_t>(element.count) * each;
    if (element.name == "vertex") {
      if (vertex_element >= 0) return parse_error("two vertex elements");
      vertex_element = e;
    } else if (element.name == "face" && face_list_index(element) >= 0) {
      if (face_element >= 0) return parse_error("two face elements");
      face_element = e;
    }
  }
  if (vertex_element < 0) return parse_error("no vertex element");
  const Element& vertices = header.elements[vertex_element];
  QC_ASSIGN_OR_RETURN(out.layout, vertex_layout(vertices));
  if (vertices.count > limits.max_points) {
    return Status(StatusCode::kTooLarge, kStage, std::to_string(vertices.count) + " vertices, more than the limit of " +
                                                     std::to_string(limits.max_points));
  }
  if (face_element >= 0 && header.elements[face_element].count > limits.max_faces) {
    return Status(StatusCode::kTooLarge, kStage, std::to_string(header.elements[face_element].count) +
                                                     " faces, more than the limit of " + std::to_string(limits.max_faces));
  }
  return out;
}

// Faces read before the vertices were checked only against 2^31: check them now.
Status check_early_faces(const std::vector<int32_t>& indices, int64_t n) {
  for (std::size_t i = 0; i < indices.size(); ++i) {
    if (indices[i] >= n) {
      return parse_error("a face has vertex index " + std::to_string(indices[i]) + " (out of range, " +
                         std::to_string(n) + " vertices)");
    }
  }
  return Status::ok();
}

}  // namespace

StatusOr<ParsedGeometry> read_ply(std::span<const uint8_t> bytes, const ReadLimits& limits, bool keep_faces) {
  QC_ASSIGN_OR_RETURN(const Prepared prepared, prepare(bytes, limits));
  const Header& header = prepared.header;
  DataReader reader(bytes.subspan(header.data_offset), header.encoding);
  ParsedGeometry out;
  FaceSink sink{keep_faces, -1, &out.face_offsets, &out.face_indices};
  for (int e = 0; e < static_cast<int>(header.elements.size()); ++e) {
    const Element& element = header.elements[e];
    if (e == prepared.vertex_element) {
      QC_RETURN_IF_ERROR(read_vertices(element, prepared.layout, reader, out.cloud));
      sink.vertex_count = element.count;
    } else if (e == prepared.face_element) {
      QC_RETURN_IF_ERROR(read_faces(element, face_list_index(element), reader, sink));
      out.faces_in_file = element.count;
    } else {
      QC_RETURN_IF_ERROR(skip_element(element, reader));
    }
  }
  QC_RETURN_IF_ERROR(check_early_faces(out.face_indices, static_cast<int64_t>(out.cloud.positions.size())));
  if (!keep_faces) {
    out.face_offsets.assign(1, 0);
    out.face_indices.clear();
    out.face_indices.shrink_to_fit();
  }
  return out;
}

StatusOr<int64_t> stream_ply(std::span<const uint8_t> bytes, const ReadLimits& limits, PointSink& sink,
                             const std::function<Status(std::size_t)>& on_batch) {
  QC_ASSIGN_OR_RETURN(const Prepared prepared, prepare(bytes, limits));
  const Header& header = prepared.header;
  const Element& vertices = header.elements[prepared.vertex_element];
  CloudHeader announced;
  announced.declared_points = vertices.count;
  announced.has_normals = prepared.layout.has_normals();
  announced.has_colors = prepared.layout.has_colors();
  QC_RETURN_IF_ERROR(sink.begin(announced));
  DataReader reader(bytes.subspan(header.data_offset), header.encoding);
  std::vector<int32_t> early_offsets{0}, early_indices;
  FaceSink faces{false, -1, &early_offsets, &early_indices};
  int64_t faces_in_file = 0;
  auto report = [&](std::size_t data_bytes) { return on_batch ? on_batch(header.data_offset + data_bytes) : Status::ok(); };
  for (int e = 0; e < static_cast<int>(header.elements.size()); ++e) {
    const Element& element = header.elements[e];
    if (e == prepared.vertex_element) {
      QC_RETURN_IF_ERROR(stream_vertices(element, prepared.layout, reader, sink, report));
      faces.vertex_count = element.count;
    } else if (e == prepared.face_element) {
      QC_RETURN_IF_ERROR(read_faces(element, face_list_index(element), reader, faces));
      faces_in_file = element.count;
    } else {
      QC_RETURN_IF_ERROR(skip_element(element, reader));
    }
    QC_RETURN_IF_ERROR(report(reader.position()));
  }
  QC_RETURN_IF_ERROR(check_early_faces(early_indices, vertices.count));
  return faces_in_file;
}

std::vector<uint8_t> write_ply_cloud(const PointCloud& cloud, bool binary, bool float64) {
  const bool normals = cloud.has_normals();
  const bool colors = cloud.has_colors();
  std::vector<uint8_t> out;
  append_text(out, header_text(cloud.size(), normals, colors, 0, false, binary, float64));
  out.reserve(out.size() + cloud.size() * (binary ? 51 : 80));
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    append_vertex(out, cloud, cloud.positions, i, normals, colors, binary, float64);
  }
  return out;
}

StatusOr<std::vector<uint8_t>> write_ply_mesh(const Mesh& mesh, bool binary, bool float64) {
  QC_RETURN_IF_ERROR(validate_mesh(mesh, "write_ply"));
  int max_corners = 0;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) max_corners = std::max(max_corners, mesh.face_size(f));
  const bool wide = max_corners > 255;
  std::vector<uint8_t> out;
  append_text(out, header_text(mesh.vertex_count(), false, false, mesh.face_count(), wide, binary, float64));
  const PointCloud none;
  for (std::size_t i = 0; i < mesh.vertex_count(); ++i) {
    append_vertex(out, none, mesh.vertices, i, false, false, binary, float64);
  }
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    const auto face = mesh.face(f);
    if (binary) {
      if (wide) {
        const int32_t count = static_cast<int32_t>(face.size());
        append_scalar_le(out, &count, 4);
      } else {
        out.push_back(static_cast<uint8_t>(face.size()));
      }
      for (int32_t v : face) append_scalar_le(out, &v, 4);
    } else {
      append_text(out, std::to_string(face.size()));
      for (int32_t v : face) {
        out.push_back(' ');
        append_text(out, std::to_string(v));
      }
      out.push_back('\n');
    }
  }
  return out;
}

}  // namespace quadcloud::io
