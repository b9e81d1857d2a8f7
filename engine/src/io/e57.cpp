#include "io/e57.h"

#include <pugixml.hpp>

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <string_view>
#include <vector>

#include "io/binary.h"

namespace quadcloud::io {
namespace {

constexpr const char* kStage = "read_e57";
constexpr uint64_t kPage = 1024;
constexpr uint64_t kPagePayload = 1020;
constexpr std::size_t kBatch = 65536;
constexpr std::size_t kMaxQueued = std::size_t{1} << 22;  // decoded values a field may hold ahead of the others
constexpr uint64_t kMaxXmlBytes = uint64_t{256} << 20;

Status parse_error(const std::string& message) { return Status(StatusCode::kParseError, kStage, message); }
Status unsupported(const std::string& message) { return Status(StatusCode::kUnsupported, kStage, message); }

// The file's logical bytes: the pages' data without their checksums, each page checked once.
class PagedFile {
 public:
  PagedFile(std::span<const uint8_t> bytes) : bytes_(bytes), checked_(bytes.size() / kPage, 0) {}
  uint64_t logical_size() const { return bytes_.size() / kPage * kPagePayload; }
  // The logical offset of a physical one; false when it points into a checksum.
  static bool to_logical(uint64_t physical, uint64_t* logical) {
    if (physical % kPage >= kPagePayload) return false;
    *logical = physical / kPage * kPagePayload + physical % kPage;
    return true;
  }
  Status read(uint64_t logical, uint64_t length, uint8_t* out) {
    if (!in_bounds(logical, length, logical_size())) {
      return parse_error("a section reaches past the end of the file (logical offset " + std::to_string(logical) + ")");
    }
    while (length > 0) {
      const uint64_t page = logical / kPagePayload, in_page = logical % kPagePayload;
      QC_RETURN_IF_ERROR(check(page));
      const uint64_t n = std::min(length, kPagePayload - in_page);
      std::memcpy(out, bytes_.data() + page * kPage + in_page, n);
      out += n, logical += n, length -= n;
    }
    return Status::ok();
  }

 private:
  Status check(uint64_t page) {
    if (checked_[page]) return Status::ok();
    const uint8_t* p = bytes_.data() + page * kPage;
    const uint32_t stored = uint32_t{p[kPagePayload]} << 24 | uint32_t{p[kPagePayload + 1]} << 16 |
                            uint32_t{p[kPagePayload + 2]} << 8 | uint32_t{p[kPagePayload + 3]};
    if (crc32c({p, kPagePayload}) != stored) {
      return parse_error("E57 page " + std::to_string(page) + " fails its CRC-32C checksum (corrupt file)");
    }
    checked_[page] = 1;
    return Status::ok();
  }
  std::span<const uint8_t> bytes_;
  std::vector<uint8_t> checked_;
};

// What a prototype field is and how its bytestream is packed.
struct FieldCodec {
  std::string name;
  enum Kind { kInteger, kScaled, kFloat32, kFloat64 } kind = kInteger;
  int64_t minimum = 0, maximum = 0;
  double scale = 1, offset = 0;
  int bits = 0;  // per value; 0 for a constant integer (no bytes)
};

// One scan of data3D.
struct Scan {
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Vec3 translation = Vec3::Zero();
  uint64_t file_offset = 0, records = 0;
  std::vector<FieldCodec> fields;
  double color_min[3] = {0, 0, 0}, color_max[3] = {255, 255, 255};
  bool color_limits = false;
  double intensity_min = 0, intensity_max = 1;
  bool intensity_limits = false;
};

bool parse_int64(std::string_view t, int64_t* out) {
  while (!t.empty() && (t.front() == ' ' || t.front() == '\n' || t.front() == '\t' || t.front() == '\r')) t.remove_prefix(1);
  while (!t.empty() && (t.back() == ' ' || t.back() == '\n' || t.back() == '\t' || t.back() == '\r')) t.remove_suffix(1);
  if (!t.empty() && t.front() == '+') t.remove_prefix(1);
  const auto [p, ec] = std::from_chars(t.data(), t.data() + t.size(), *out);
  return ec == std::errc() && p == t.data() + t.size() && !t.empty();
}

bool parse_real(std::string_view t, double* out) {
  while (!t.empty() && (t.front() == ' ' || t.front() == '\n' || t.front() == '\t' || t.front() == '\r')) t.remove_prefix(1);
  while (!t.empty() && (t.back() == ' ' || t.back() == '\n' || t.back() == '\t' || t.back() == '\r')) t.remove_suffix(1);
  if (!t.empty() && t.front() == '+') t.remove_prefix(1);
  const auto [p, ec] = std::from_chars(t.data(), t.data() + t.size(), *out);
  return ec == std::errc() && p == t.data() + t.size() && !t.empty() && std::isfinite(*out);
}

// A numeric attribute, or `fallback` when it is absent.
template <typename T, typename Parse>
Status attribute(const pugi::xml_node& node, const char* name, T fallback, Parse parse, T* out) {
  const pugi::xml_attribute a = node.attribute(name);
  if (!a) {
    *out = fallback;
    return Status::ok();
  }
  if (!parse(a.value(), out)) {
    return parse_error(std::string("E57 element <") + node.name() + ">: attribute " + name + "=\"" +
                       std::string(a.value()).substr(0, 40) + "\" is not a number");
  }
  return Status::ok();
}

// The number held by a Float, Integer or ScaledInteger element (child `name` of `parent`), or `fallback`.
Status child_number(const pugi::xml_node& parent, const char* name, double fallback, double* out) {
  const pugi::xml_node n = parent.child(name);
  if (!n) {
    *out = fallback;
    return Status::ok();
  }
  const std::string_view type = n.attribute("type").value();
  const char* text = n.child_value();
  if (std::string_view(text).find_first_not_of(" \t\r\n") == std::string_view::npos) {
    *out = 0;
    return Status::ok();
  }
  if (type == "Integer" || type == "ScaledInteger") {
    int64_t v = 0;
    if (!parse_int64(text, &v)) return parse_error(std::string("E57 <") + name + "> is not an integer");
    double scale = 1, offset = 0;
    if (type == "ScaledInteger") {
      QC_RETURN_IF_ERROR(attribute(n, "scale", 1.0, parse_real, &scale));
      QC_RETURN_IF_ERROR(attribute(n, "offset", 0.0, parse_real, &offset));
    }
    *out = static_cast<double>(v) * scale + offset;
    return Status::ok();
  }
  if (!parse_real(text, out)) return parse_error(std::string("E57 <") + name + "> is not a finite number");
  return Status::ok();
}

int bits_needed(int64_t minimum, int64_t maximum) {
  uint64_t states_minus_1 = static_cast<uint64_t>(maximum) - static_cast<uint64_t>(minimum);
  int bits = 0;
  while (states_minus_1 > 0) ++bits, states_minus_1 >>= 1;
  return bits;
}

Status parse_prototype(const pugi::xml_node& prototype, Scan* scan, int index) {
  const std::string where = "E57 scan " + std::to_string(index + 1) + ": ";
  for (pugi::xml_node f = prototype.first_child(); f; f = f.next_sibling()) {
    if (f.type() != pugi::node_element) continue;
    if (scan->fields.size() >= 1024) return parse_error(where + "more than 1024 prototype fields");
    FieldCodec c;
    c.name = f.name();
    const std::string_view type = f.attribute("type").value();
    if (type == "Integer" || type == "ScaledInteger") {
      c.kind = type == "Integer" ? FieldCodec::kInteger : FieldCodec::kScaled;
      QC_RETURN_IF_ERROR(attribute<int64_t>(f, "minimum", std::numeric_limits<int64_t>::min(), parse_int64, &c.minimum));
      QC_RETURN_IF_ERROR(attribute<int64_t>(f, "maximum", std::numeric_limits<int64_t>::max(), parse_int64, &c.maximum));
      if (c.maximum < c.minimum) return parse_error(where + "field " + c.name + " has maximum < minimum");
      if (c.kind == FieldCodec::kScaled) {
        QC_RETURN_IF_ERROR(attribute(f, "scale", 1.0, parse_real, &c.scale));
        QC_RETURN_IF_ERROR(attribute(f, "offset", 0.0, parse_real, &c.offset));
        if (c.scale == 0) return parse_error(where + "field " + c.name + " has scale 0");
      }
      c.bits = bits_needed(c.minimum, c.maximum);
    } else if (type == "Float") {
      const std::string_view precision = f.attribute("precision").value();
      if (precision == "single") c.kind = FieldCodec::kFloat32, c.bits = 32;
      else if (precision.empty() || precision == "double") c.kind = FieldCodec::kFloat64, c.bits = 64;
      else return parse_error(where + "field " + c.name + " has precision '" + std::string(precision.substr(0, 20)) + "'");
    } else if (type == "String") {
      return unsupported(where + "String field " + c.name + " in the points' prototype");
    } else {
      return unsupported(where + "prototype field " + c.name + " of type '" + std::string(type.substr(0, 20)) +
                         "' (nested prototypes are not read)");
    }
    scan->fields.push_back(std::move(c));
  }
  if (scan->fields.empty()) return parse_error(where + "the points' prototype has no fields");
  return Status::ok();
}

Status parse_scan(const pugi::xml_node& node, Scan* scan, int index) {
  const std::string where = "E57 scan " + std::to_string(index + 1) + ": ";
  const pugi::xml_node points = node.child("points");
  if (!points || std::string_view(points.attribute("type").value()) != "CompressedVector") {
    return parse_error(where + "no <points> CompressedVector");
  }
  int64_t offset = -1, records = -1;
  QC_RETURN_IF_ERROR(attribute<int64_t>(points, "fileOffset", -1, parse_int64, &offset));
  QC_RETURN_IF_ERROR(attribute<int64_t>(points, "recordCount", -1, parse_int64, &records));
  if (offset < 0 || records < 0) return parse_error(where + "<points> needs fileOffset and recordCount");
  scan->file_offset = static_cast<uint64_t>(offset);
  scan->records = static_cast<uint64_t>(records);
  const pugi::xml_node codecs = points.child("codecs");
  if (codecs && codecs.find_child([](const pugi::xml_node& n) { return n.type() == pugi::node_element; })) {
    return unsupported(where + "codecs other than bitpack");
  }
  QC_RETURN_IF_ERROR(parse_prototype(points.child("prototype"), scan, index));
  if (const pugi::xml_node pose = node.child("pose")) {
    const pugi::xml_node r = pose.child("rotation"), t = pose.child("translation");
    double q[4] = {1, 0, 0, 0};
    if (r) {
      const char* names[4] = {"w", "x", "y", "z"};
      for (int k = 0; k < 4; ++k) QC_RETURN_IF_ERROR(child_number(r, names[k], k == 0 ? 1.0 : 0.0, &q[k]));
    }
    const Eigen::Quaterniond quat(q[0], q[1], q[2], q[3]);
    if (!(quat.norm() > 1e-9)) return parse_error(where + "the pose's rotation quaternion is zero");
    scan->rotation = quat.normalized().toRotationMatrix();
    if (t) {
      const char* names[3] = {"x", "y", "z"};
      for (int k = 0; k < 3; ++k) QC_RETURN_IF_ERROR(child_number(t, names[k], 0.0, &scan->translation[k]));
    }
  }
  if (const pugi::xml_node limits = node.child("colorLimits")) {
    const char* names[3][2] = {{"colorRedMinimum", "colorRedMaximum"},
                               {"colorGreenMinimum", "colorGreenMaximum"},
                               {"colorBlueMinimum", "colorBlueMaximum"}};
    for (int a = 0; a < 3; ++a) {
      QC_RETURN_IF_ERROR(child_number(limits, names[a][0], 0.0, &scan->color_min[a]));
      QC_RETURN_IF_ERROR(child_number(limits, names[a][1], 255.0, &scan->color_max[a]));
    }
    scan->color_limits = true;
  }
  if (const pugi::xml_node limits = node.child("intensityLimits")) {
    QC_RETURN_IF_ERROR(child_number(limits, "intensityMinimum", 0.0, &scan->intensity_min));
    QC_RETURN_IF_ERROR(child_number(limits, "intensityMaximum", 1.0, &scan->intensity_max));
    scan->intensity_limits = true;
  }
  return Status::ok();
}

// One field's bytestream: bytes as they arrive, decoded into a queue of values.
class FieldStream {
 public:
  explicit FieldStream(const FieldCodec& codec) : codec_(codec) {}
  void append(const uint8_t* data, std::size_t n) {
    // Drop the bytes already decoded, keep the partial value's.
    const std::size_t used = bit_ / 8;
    bytes_.erase(bytes_.begin(), bytes_.begin() + static_cast<std::ptrdiff_t>(used));
    bit_ -= used * 8;
    bytes_.insert(bytes_.end(), data, data + n);
  }
  // Decode what the bytes hold, up to `wanted` values queued.
  void decode(uint64_t wanted) {
    if (codec_.bits == 0) return;
    const uint64_t available_bits = bytes_.size() * 8 - bit_;
    uint64_t n = available_bits / static_cast<uint64_t>(codec_.bits);
    const uint64_t have = values_.size() - head_;
    n = wanted > have ? std::min<uint64_t>(n, wanted - have) : 0;
    for (uint64_t k = 0; k < n; ++k) values_.push_back(next_value());
  }
  // Values ready (a constant field has all of them).
  uint64_t ready(uint64_t remaining) const { return codec_.bits == 0 ? remaining : values_.size() - head_; }
  double take() {
    if (codec_.bits == 0) {
      return codec_.kind == FieldCodec::kScaled ? static_cast<double>(codec_.minimum) * codec_.scale + codec_.offset
                                                : static_cast<double>(codec_.minimum);
    }
    return values_[head_++];
  }
  void compact() {
    values_.erase(values_.begin(), values_.begin() + static_cast<std::ptrdiff_t>(head_));
    head_ = 0;
  }
  std::size_t queued() const { return values_.size() - head_; }
  std::size_t buffered_bytes() const { return bytes_.size(); }

 private:
  uint64_t bits(int count) {
    // Little-endian bit order: the value's least significant bit first.
    uint64_t v = 0;
    int got = 0;
    while (got < count) {
      const uint64_t byte = bytes_[bit_ / 8];
      const int shift = static_cast<int>(bit_ % 8);
      const int take = std::min(8 - shift, count - got);
      v |= ((byte >> shift) & ((uint64_t{1} << take) - 1)) << got;
      got += take;
      bit_ += static_cast<uint64_t>(take);
    }
    return v;
  }
  double next_value() {
    switch (codec_.kind) {
      case FieldCodec::kFloat32: {
        const uint32_t b = static_cast<uint32_t>(bits(32));
        float f;
        std::memcpy(&f, &b, 4);
        return f;
      }
      case FieldCodec::kFloat64: {
        const uint64_t b = bits(64);
        double f;
        std::memcpy(&f, &b, 8);
        return f;
      }
      case FieldCodec::kInteger:
      case FieldCodec::kScaled: {
        const uint64_t raw = bits(codec_.bits);
        const int64_t value = static_cast<int64_t>(static_cast<uint64_t>(codec_.minimum) + raw);
        return codec_.kind == FieldCodec::kScaled ? static_cast<double>(value) * codec_.scale + codec_.offset
                                                  : static_cast<double>(value);
      }
    }
    return 0;
  }
  const FieldCodec& codec_;
  std::vector<uint8_t> bytes_;
  uint64_t bit_ = 0;
  std::vector<double> values_;
  std::size_t head_ = 0;
};

// Which fields a scan's points use (-1: absent).
struct Roles {
  int cartesian[3] = {-1, -1, -1};
  int spherical[3] = {-1, -1, -1};
  int cartesian_invalid = -1, spherical_invalid = -1;
  int intensity = -1, intensity_invalid = -1;
  int color[3] = {-1, -1, -1};
  int color_invalid = -1;
  bool has_cartesian() const { return cartesian[0] >= 0 && cartesian[1] >= 0 && cartesian[2] >= 0; }
  bool has_spherical() const { return spherical[0] >= 0 && spherical[1] >= 0 && spherical[2] >= 0; }
  bool has_color() const { return color[0] >= 0 && color[1] >= 0 && color[2] >= 0; }
};

Roles find_roles(const std::vector<FieldCodec>& fields) {
  Roles r;
  const char* cart[3] = {"cartesianX", "cartesianY", "cartesianZ"};
  const char* sph[3] = {"sphericalRange", "sphericalAzimuth", "sphericalElevation"};
  const char* col[3] = {"colorRed", "colorGreen", "colorBlue"};
  for (int i = 0; i < static_cast<int>(fields.size()); ++i) {
    const std::string& n = fields[static_cast<std::size_t>(i)].name;
    for (int a = 0; a < 3; ++a) {
      if (n == cart[a]) r.cartesian[a] = i;
      if (n == sph[a]) r.spherical[a] = i;
      if (n == col[a]) r.color[a] = i;
    }
    if (n == "cartesianInvalidState") r.cartesian_invalid = i;
    if (n == "sphericalInvalidState") r.spherical_invalid = i;
    if (n == "intensity") r.intensity = i;
    if (n == "isIntensityInvalid") r.intensity_invalid = i;
    if (n == "isColorInvalid") r.color_invalid = i;
  }
  return r;
}

// Where the CloudHeader's attributes come from: every scan must have them for the cloud to.
struct Output {
  PointSink& sink;
  bool colors, intensity;
  std::vector<Vec3> positions;
  std::vector<std::array<uint8_t, 3>> color_values;
  std::vector<float> intensities;
  bool several = false;                // several scans: each point's number in scan_numbers
  std::vector<uint32_t> scan_numbers;
  Status flush() {
    if (positions.empty()) return Status::ok();
    PointBatch b;
    b.positions = positions;
    if (colors) b.colors = color_values;
    if (intensity) b.intensities = intensities;
    b.scans = scan_numbers;
    Status s = sink.add(b);
    positions.clear(), color_values.clear(), intensities.clear(), scan_numbers.clear();
    return s;
  }
};

// Decode one scan's binary section and hand its posed points to `out`.
Status read_scan(PagedFile& file, const Scan& scan, int index, Output& out) {
  const std::string where = "E57 scan " + std::to_string(index + 1) + ": ";
  if (scan.records == 0) return Status::ok();
  uint64_t start = 0;
  if (!PagedFile::to_logical(scan.file_offset, &start)) return parse_error(where + "fileOffset points into a page checksum");
  uint8_t head[32];
  QC_RETURN_IF_ERROR(file.read(start, 32, head));
  if (head[0] != 1) return parse_error(where + "fileOffset is not a compressed vector section");
  const uint64_t section_length = load_le<uint64_t>(head + 8);
  const uint64_t data_physical = load_le<uint64_t>(head + 16);
  if (section_length < 32 || !in_bounds(start, section_length, file.logical_size())) {
    return parse_error(where + "the section's length " + std::to_string(section_length) + " does not fit the file");
  }
  const uint64_t end = start + section_length;
  uint64_t bits_per_record = 0;
  for (const FieldCodec& f : scan.fields) bits_per_record += static_cast<uint64_t>(f.bits);
  if (bits_per_record == 0) return parse_error(where + "every field is constant: the points cannot differ");
  if (scan.records > (section_length * 8) / bits_per_record) {
    return parse_error(where + "recordCount " + std::to_string(scan.records) + " needs more bits than the " +
                       std::to_string(section_length) + "-byte section holds");
  }
  uint64_t pos = 0;
  if (!PagedFile::to_logical(data_physical, &pos) || pos < start + 32 || pos > end) {
    return parse_error(where + "the first data packet is outside the section");
  }
  const Roles roles = find_roles(scan.fields);
  std::vector<FieldStream> streams;
  streams.reserve(scan.fields.size());
  for (const FieldCodec& f : scan.fields) streams.emplace_back(f);
  std::vector<uint8_t> packet(65536);
  uint64_t emitted = 0;
  std::vector<double> record(scan.fields.size());
  auto normalized = [](double v, double lo, double hi) { return hi > lo ? (v - lo) / (hi - lo) : 0.0; };
  double color_lo[3], color_hi[3];
  for (int a = 0; a < 3; ++a) {
    color_lo[a] = scan.color_min[a], color_hi[a] = scan.color_max[a];
    if (!scan.color_limits && roles.has_color()) {
      const FieldCodec& c = scan.fields[static_cast<std::size_t>(roles.color[a])];
      if (c.kind == FieldCodec::kInteger) color_lo[a] = static_cast<double>(c.minimum), color_hi[a] = static_cast<double>(c.maximum);
      else if (c.kind != FieldCodec::kScaled) color_lo[a] = 0, color_hi[a] = 1;
    }
  }
  while (emitted < scan.records) {
    if (pos + 4 > end) {
      return parse_error(where + "the section ends after " + std::to_string(emitted) + " of " +
                         std::to_string(scan.records) + " records");
    }
    QC_RETURN_IF_ERROR(file.read(pos, 4, packet.data()));
    const uint64_t length = uint64_t{load_le<uint16_t>(packet.data() + 2)} + 1;
    if (length > end - pos) return parse_error(where + "a packet reaches past the end of its section");
    const uint8_t type = packet[0];
    if (type > 2) return parse_error(where + "unknown packet type " + std::to_string(type));
    if (type != 1) {  // index and empty packets carry no records
      pos += length;
      continue;
    }
    QC_RETURN_IF_ERROR(file.read(pos, length, packet.data()));
    pos += length;
    if (length < 6) return parse_error(where + "a data packet shorter than its header");
    const uint16_t count = load_le<uint16_t>(packet.data() + 4);
    if (count != scan.fields.size()) {
      return parse_error(where + "a data packet has " + std::to_string(count) + " bytestreams, the prototype " +
                         std::to_string(scan.fields.size()) + " fields");
    }
    uint64_t at = 6 + 2 * uint64_t{count};
    if (at > length) return parse_error(where + "a data packet's bytestream table is truncated");
    for (std::size_t f = 0; f < streams.size(); ++f) {
      const uint64_t n = load_le<uint16_t>(packet.data() + 6 + 2 * f);
      if (n > length - at) return parse_error(where + "a data packet's bytestreams are longer than the packet");
      streams[f].append(packet.data() + at, n);
      if (streams[f].buffered_bytes() > kMaxQueued) {
        return parse_error(where + "one bytestream runs too far ahead of the others to read in bounded memory");
      }
      at += n;
    }
    // Records whose every field has arrived.
    const uint64_t remaining = scan.records - emitted;
    uint64_t ready = remaining;
    for (FieldStream& s : streams) {
      s.decode(std::min<uint64_t>(remaining, kMaxQueued));
      ready = std::min(ready, s.ready(remaining));
    }
    for (const FieldStream& s : streams) {
      if (s.queued() >= kMaxQueued && ready == 0) {
        return parse_error(where + "one bytestream runs too far ahead of the others to read in bounded memory");
      }
    }
    for (uint64_t k = 0; k < ready; ++k) {
      for (std::size_t f = 0; f < streams.size(); ++f) record[f] = streams[f].take();
      auto value = [&](int field) { return record[static_cast<std::size_t>(field)]; };
      Vec3 p;
      if (roles.has_cartesian()) {
        if (roles.cartesian_invalid >= 0 && value(roles.cartesian_invalid) != 0) continue;
        p = Vec3(value(roles.cartesian[0]), value(roles.cartesian[1]), value(roles.cartesian[2]));
      } else {
        if (roles.spherical_invalid >= 0 && value(roles.spherical_invalid) != 0) continue;
        const double r = value(roles.spherical[0]), az = value(roles.spherical[1]), el = value(roles.spherical[2]);
        p = Vec3(r * std::cos(el) * std::cos(az), r * std::cos(el) * std::sin(az), r * std::sin(el));
      }
      out.positions.push_back(scan.rotation * p + scan.translation);
      if (out.several) out.scan_numbers.push_back(static_cast<uint32_t>(index));
      if (out.colors) {
        std::array<uint8_t, 3> c{0, 0, 0};
        if (roles.color_invalid < 0 || value(roles.color_invalid) == 0) {
          for (int a = 0; a < 3; ++a) {
            const double t = normalized(value(roles.color[a]), color_lo[a], color_hi[a]);
            c[a] = static_cast<uint8_t>(std::clamp(std::lround(255.0 * (std::isfinite(t) ? t : 0.0)), 0L, 255L));
          }
        }
        out.color_values.push_back(c);
      }
      if (out.intensity) {
        const bool valid = roles.intensity_invalid < 0 || value(roles.intensity_invalid) == 0;
        out.intensities.push_back(valid ? static_cast<float>(value(roles.intensity)) : 0.0f);
      }
      if (out.positions.size() >= kBatch) QC_RETURN_IF_ERROR(out.flush());
    }
    emitted += ready;
    for (FieldStream& s : streams) s.compact();
  }
  return Status::ok();
}

}  // namespace

uint32_t crc32c(std::span<const uint8_t> data) {
  static const std::array<uint32_t, 256> table = [] {
    std::array<uint32_t, 256> t{};
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? (c >> 1) ^ 0x82F63B78u : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  uint32_t crc = 0xFFFFFFFFu;
  for (uint8_t b : data) crc = table[(crc ^ b) & 0xFF] ^ (crc >> 8);
  return crc ^ 0xFFFFFFFFu;
}

Status read_e57(std::span<const uint8_t> bytes, const ReadLimits& limits, PointSink& sink) {
  if (bytes.size() < 8 || std::memcmp(bytes.data(), "ASTM-E57", 8) != 0) {
    return parse_error("not an E57 file (no 'ASTM-E57' signature)");
  }
  if (bytes.size() < kPage) return parse_error("truncated E57 file: " + std::to_string(bytes.size()) + " bytes, less than one page");
  const uint8_t* d = bytes.data();
  const uint32_t major = load_le<uint32_t>(d + 8);
  const uint64_t physical_length = load_le<uint64_t>(d + 16);
  const uint64_t xml_offset = load_le<uint64_t>(d + 24);
  const uint64_t xml_length = load_le<uint64_t>(d + 32);
  const uint64_t page_size = load_le<uint64_t>(d + 40);
  if (major != 1) return unsupported("E57 major version " + std::to_string(major) + " (1 is read)");
  if (page_size != kPage) return unsupported("E57 page size " + std::to_string(page_size) + " (1024 is read)");
  if (physical_length > bytes.size() || physical_length < kPage || physical_length % kPage != 0) {
    return parse_error("the E57 header declares a length of " + std::to_string(physical_length) + " bytes, the file has " +
                       std::to_string(bytes.size()));
  }
  PagedFile file(bytes.subspan(0, physical_length));
  uint64_t xml_logical = 0;
  if (!PagedFile::to_logical(xml_offset, &xml_logical) || !in_bounds(xml_logical, xml_length, file.logical_size())) {
    return parse_error("the E57 XML section (offset " + std::to_string(xml_offset) + ", " + std::to_string(xml_length) +
                       " bytes) is not inside the file");
  }
  if (xml_length > kMaxXmlBytes) return Status(StatusCode::kTooLarge, kStage, "the E57 XML section is over 256 MiB");
  std::vector<uint8_t> xml(xml_length);
  QC_RETURN_IF_ERROR(file.read(xml_logical, xml_length, xml.data()));
  pugi::xml_document doc;
  const pugi::xml_parse_result parsed = doc.load_buffer(xml.data(), xml.size(), pugi::parse_default, pugi::encoding_utf8);
  if (!parsed) return parse_error(std::string("the E57 XML section is not well-formed XML: ") + parsed.description());
  const pugi::xml_node root = doc.child("e57Root");
  if (!root) return parse_error("the E57 XML section has no <e57Root>");
  std::vector<Scan> scans;
  uint64_t total = 0;
  for (pugi::xml_node child = root.child("data3D").first_child(); child; child = child.next_sibling()) {
    if (child.type() != pugi::node_element) continue;
    if (scans.size() >= 100000) return parse_error("more than 100000 E57 scans");
    Scan scan;
    QC_RETURN_IF_ERROR(parse_scan(child, &scan, static_cast<int>(scans.size())));
    const Roles roles = find_roles(scan.fields);
    if (!roles.has_cartesian() && !roles.has_spherical()) {
      return unsupported("E57 scan " + std::to_string(scans.size() + 1) + " has neither cartesian nor spherical coordinates");
    }
    if (scan.records > static_cast<uint64_t>(limits.max_points) - total) {
      return Status(StatusCode::kTooLarge, kStage,
                    "the E57 scans declare more than the limit of " + std::to_string(limits.max_points) + " points");
    }
    total += scan.records;
    scans.push_back(std::move(scan));
  }
  if (scans.empty()) return parse_error("the E57 file has no data3D scan");
  bool colors = true, intensity = true;
  for (const Scan& s : scans) {
    const Roles r = find_roles(s.fields);
    colors = colors && r.has_color();
    intensity = intensity && r.intensity >= 0;
  }
  // Check the declared counts against the sections before the sink reserves room for them.
  for (std::size_t i = 0; i < scans.size(); ++i) {
    uint64_t bits = 0;
    for (const FieldCodec& f : scans[i].fields) bits += static_cast<uint64_t>(f.bits);
    if (bits > 0 && scans[i].records > file.logical_size() * 8 / bits) {
      return parse_error("E57 scan " + std::to_string(i + 1) + " declares " + std::to_string(scans[i].records) +
                         " records, more than the file can hold");
    }
  }
  CloudHeader header;
  header.declared_points = static_cast<int64_t>(total);
  header.scans = static_cast<int>(scans.size());
  header.has_colors = colors;
  header.has_intensity = intensity;
  QC_RETURN_IF_ERROR(sink.begin(header));
  Output out{sink, colors, intensity, {}, {}, {}, scans.size() > 1, {}};
  for (std::size_t i = 0; i < scans.size(); ++i) QC_RETURN_IF_ERROR(read_scan(file, scans[i], static_cast<int>(i), out));
  return out.flush();
}

}  // namespace quadcloud::io
