// Writers of small LAS, PCD, PTX and E57 files, by the formats' specifications, for the scanner
// format tests (and, through scan_fixtures_dump, for the fuzz seeds and for checks by independent
// readers). Each writer builds the bytes field by field from the specification's layout tables; the
// readers under test share no code with them.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

namespace quadcloud::testing {

// Little-endian appends.
template <typename T>
inline void put(std::string& out, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  out.append(b, sizeof(T));
}
template <typename T>
inline void put_at(std::string& out, std::size_t at, T v) {
  std::memcpy(&out[at], &v, sizeof(T));
}

// ---- LAS (ASPRS LAS 1.4 R15; 1.2 and 1.3 headers are its first 227 and 235 bytes) ----

struct LasPoint {
  int32_t x, y, z;  // the record's integers
  uint16_t intensity;
  uint16_t r, g, b;
};

// Record lengths of formats 0-10 (tables 7-17) and where RGB sits (-1: none).
inline int las_record_length(int format) {
  static const int kLength[] = {20, 28, 26, 34, 57, 63, 30, 36, 38, 59, 67};
  return kLength[format];
}
inline int las_rgb_offset(int format) {
  static const int kRgb[] = {-1, -1, 20, 28, -1, 28, -1, 30, 30, -1, 30};
  return kRgb[format];
}

// A LAS 1.`minor` file with point format `format`, `extra` bytes after each record, one VLR.
inline std::string las_file(int minor, int format, const std::vector<LasPoint>& points, const double scale[3],
                            const double offset[3], int extra = 0) {
  const int header_size = minor <= 2 ? 227 : minor == 3 ? 235 : 375;
  std::string h(static_cast<std::size_t>(header_size), '\0');
  std::memcpy(&h[0], "LASF", 4);
  h[24] = 1;
  h[25] = static_cast<char>(minor);
  std::memcpy(&h[26], "quadcloud test", 14);
  put_at<uint16_t>(h, 94, static_cast<uint16_t>(header_size));
  const std::string vlr_data = "hello";
  const uint32_t vlr_size = 54 + static_cast<uint32_t>(vlr_data.size());
  put_at<uint32_t>(h, 96, static_cast<uint32_t>(header_size) + vlr_size);  // offset to point data
  put_at<uint32_t>(h, 100, 1);                                              // number of VLRs
  h[104] = static_cast<char>(format);
  const int length = las_record_length(format) + extra;
  put_at<uint16_t>(h, 105, static_cast<uint16_t>(length));
  const uint32_t legacy = format <= 5 ? static_cast<uint32_t>(points.size()) : 0;
  put_at<uint32_t>(h, 107, legacy);
  if (legacy) put_at<uint32_t>(h, 111, legacy);  // all first returns
  for (int a = 0; a < 3; ++a) {
    put_at<double>(h, 131 + 8 * a, scale[a]);
    put_at<double>(h, 155 + 8 * a, offset[a]);
  }
  double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
  for (const LasPoint& p : points) {
    const int32_t c[3] = {p.x, p.y, p.z};
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], c[a] * scale[a] + offset[a]);
      hi[a] = std::max(hi[a], c[a] * scale[a] + offset[a]);
    }
  }
  for (int a = 0; a < 3; ++a) {
    put_at<double>(h, 179 + 16 * a, hi[a]);
    put_at<double>(h, 187 + 16 * a, lo[a]);
  }
  if (minor >= 4) put_at<uint64_t>(h, 247, points.size());
  // One VLR: reserved, user id (16), record id, length after header, description (32).
  std::string vlr(54, '\0');
  std::memcpy(&vlr[2], "quadcloud", 9);
  put_at<uint16_t>(vlr, 18, 7);
  put_at<uint16_t>(vlr, 20, static_cast<uint16_t>(vlr_data.size()));
  vlr += vlr_data;
  std::string out = h + vlr;
  const int rgb = las_rgb_offset(format);
  for (const LasPoint& p : points) {
    std::string r(static_cast<std::size_t>(length), '\0');
    put_at<int32_t>(r, 0, p.x);
    put_at<int32_t>(r, 4, p.y);
    put_at<int32_t>(r, 8, p.z);
    put_at<uint16_t>(r, 12, p.intensity);
    r[14] = format <= 5 ? 0x09 : 0x11;  // return 1 of 1
    if (format >= 6) put_at<double>(r, 22, 1234.5);  // GPS time
    if (rgb >= 0) {
      put_at<uint16_t>(r, static_cast<std::size_t>(rgb), p.r);
      put_at<uint16_t>(r, static_cast<std::size_t>(rgb) + 2, p.g);
      put_at<uint16_t>(r, static_cast<std::size_t>(rgb) + 4, p.b);
    }
    out += r;
  }
  return out;
}

// ---- PCD (PCL's point cloud data format, v0.7) ----

// Greedy LZF compression (liblzf's format): literal runs of up to 32 bytes and back references of
// 3..264 bytes at distances 1..8192.
inline std::string lzf_compress(const std::string& in) {
  std::string out;
  std::string literal;
  auto flush = [&]() {
    for (std::size_t i = 0; i < literal.size(); i += 32) {
      const std::size_t n = std::min<std::size_t>(32, literal.size() - i);
      out.push_back(static_cast<char>(n - 1));
      out.append(literal, i, n);
    }
    literal.clear();
  };
  std::size_t i = 0;
  while (i < in.size()) {
    std::size_t best_len = 0, best_dist = 0;
    for (std::size_t d = 1; d <= std::min<std::size_t>(i, 8192); ++d) {
      std::size_t len = 0;
      while (len < 264 && i + len < in.size() && in[i + len] == in[i + len - d]) ++len;
      if (len > best_len) best_len = len, best_dist = d;
    }
    if (best_len >= 3) {
      flush();
      const std::size_t len = best_len - 2, dist = best_dist - 1;
      if (len < 7) {
        out.push_back(static_cast<char>((len << 5) | (dist >> 8)));
      } else {
        out.push_back(static_cast<char>((7 << 5) | (dist >> 8)));
        out.push_back(static_cast<char>(len - 7));
      }
      out.push_back(static_cast<char>(dist & 0xff));
      i += best_len;
    } else {
      literal.push_back(in[i++]);
    }
  }
  flush();
  return out;
}

struct PcdPoint {
  float x, y, z;
  uint8_t r, g, b;
  float intensity;
  float nx, ny, nz;
};

// Fields x y z (F4), rgb (F4, packed 0x00RRGGBB bits), a skipped 2-count U2 field `ring`,
// intensity (F4), normal_x/y/z (F8): sizes mixed on purpose.
inline std::string pcd_file(const std::string& data, const std::vector<PcdPoint>& points) {
  std::string out = "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
                    "FIELDS x y z rgb ring intensity normal_x normal_y normal_z\n"
                    "SIZE 4 4 4 4 2 4 8 8 8\nTYPE F F F F U F F F F\nCOUNT 1 1 1 1 2 1 1 1 1\n";
  out += "WIDTH " + std::to_string(points.size()) + "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n";
  out += "POINTS " + std::to_string(points.size()) + "\nDATA " + data + "\n";
  auto rgb_bits = [](const PcdPoint& p) {
    return uint32_t{p.r} << 16 | uint32_t{p.g} << 8 | uint32_t{p.b};
  };
  if (data == "ascii") {
    char line[512];
    for (const PcdPoint& p : points) {
      const uint32_t bits = rgb_bits(p);
      float rgb;
      std::memcpy(&rgb, &bits, 4);
      std::snprintf(line, sizeof(line), "%.9g %.9g %.9g %.9g 7 8 %.9g %.17g %.17g %.17g\n", p.x, p.y, p.z, rgb,
                    p.intensity, static_cast<double>(p.nx), static_cast<double>(p.ny), static_cast<double>(p.nz));
      out += line;
    }
    return out;
  }
  auto field = [&](std::string& o, const PcdPoint& p, int f) {
    switch (f) {
      case 0: put<float>(o, p.x); break;
      case 1: put<float>(o, p.y); break;
      case 2: put<float>(o, p.z); break;
      case 3: put<uint32_t>(o, rgb_bits(p)); break;
      case 4: put<uint16_t>(o, 7), put<uint16_t>(o, 8); break;
      case 5: put<float>(o, p.intensity); break;
      case 6: put<double>(o, p.nx); break;
      case 7: put<double>(o, p.ny); break;
      case 8: put<double>(o, p.nz); break;
    }
  };
  std::string body;
  if (data == "binary") {
    for (const PcdPoint& p : points) {
      for (int f = 0; f < 9; ++f) field(body, p, f);
    }
    return out + body;
  }
  for (int f = 0; f < 9; ++f) {  // binary_compressed: field-major before compression
    for (const PcdPoint& p : points) field(body, p, f);
  }
  const std::string packed = lzf_compress(body);
  put<uint32_t>(out, static_cast<uint32_t>(packed.size()));
  put<uint32_t>(out, static_cast<uint32_t>(body.size()));
  return out + packed;
}

// ---- PTX (Leica) ----

struct PtxScan {
  int columns, rows;
  double m[4][4];                           // as written: the last line is the translation
  std::vector<std::array<double, 7>> rows_; // x y z intensity r g b, columns * rows of them
};

inline std::string ptx_file(const std::vector<PtxScan>& scans, bool colors) {
  std::string out;
  char line[256];
  for (const PtxScan& s : scans) {
    out += std::to_string(s.columns) + "\n" + std::to_string(s.rows) + "\n";
    std::snprintf(line, sizeof(line), "%.17g %.17g %.17g\n", s.m[3][0], s.m[3][1], s.m[3][2]);
    out += line;
    for (int r = 0; r < 3; ++r) {
      std::snprintf(line, sizeof(line), "%.17g %.17g %.17g\n", s.m[r][0], s.m[r][1], s.m[r][2]);
      out += line;
    }
    for (int r = 0; r < 4; ++r) {
      std::snprintf(line, sizeof(line), "%.17g %.17g %.17g %.17g\n", s.m[r][0], s.m[r][1], s.m[r][2], s.m[r][3]);
      out += line;
    }
    for (const auto& p : s.rows_) {
      if (colors) {
        std::snprintf(line, sizeof(line), "%.17g %.17g %.17g %.6g %d %d %d\n", p[0], p[1], p[2], p[3],
                      static_cast<int>(p[4]), static_cast<int>(p[5]), static_cast<int>(p[6]));
      } else {
        std::snprintf(line, sizeof(line), "%.17g %.17g %.17g %.6g\n", p[0], p[1], p[2], p[3]);
      }
      out += line;
    }
  }
  return out;
}

// ---- E57 (ASTM E2807-11) ----

// CRC-32C, bit by bit (the readers' table version is checked against it and the standard check value).
inline uint32_t crc32c_bitwise(const uint8_t* data, std::size_t n) {
  uint32_t crc = 0xFFFFFFFFu;
  for (std::size_t i = 0; i < n; ++i) {
    crc ^= data[i];
    for (int k = 0; k < 8; ++k) crc = (crc >> 1) ^ (0x82F63B78u & (0u - (crc & 1u)));
  }
  return ~crc;
}

// One prototype field and its values: integers as raw (value - minimum) in `bits` bits, floats as
// IEEE singles (`bits` 32) or doubles (64).
struct E57Field {
  std::string name;
  std::string xml_attributes;  // e.g. type="ScaledInteger" minimum="-1000" maximum="1000" scale="0.001"
  int bits;
  bool is_float;
  std::vector<uint64_t> raw;     // integer fields
  std::vector<double> values;    // float fields
};

struct E57Scan {
  std::string name;
  double quaternion[4] = {1, 0, 0, 0};  // w x y z
  double translation[3] = {0, 0, 0};
  std::vector<E57Field> fields;
  int packets = 3;           // each bytestream is cut into this many data packets
  bool empty_packet = true;  // an empty packet after the first data packet (readers skip it)
  std::string extra_xml;     // more children of the scan (colorLimits, ...)
  std::string codecs_xml;    // children of <codecs> (none: bitpack)
  int64_t declared_records = -1;  // recordCount to write, when not the true one (malformed files)
  uint64_t record_count() const {
    if (declared_records >= 0) return static_cast<uint64_t>(declared_records);
    const E57Field& f = fields.front();
    return f.is_float ? f.values.size() : f.raw.size();
  }
};

// LSB-first bit packing of a field's values (the bitpack codec).
inline std::string e57_bytestream(const E57Field& f) {
  std::string out;
  uint64_t acc = 0;
  int have = 0;
  auto push_bits = [&](uint64_t v, int bits) {
    for (int b = 0; b < bits; ++b) {
      acc |= ((v >> b) & 1u) << have;
      if (++have == 8) out.push_back(static_cast<char>(acc)), acc = 0, have = 0;
    }
  };
  if (f.is_float) {
    for (double v : f.values) {
      if (f.bits == 32) {
        const float s = static_cast<float>(v);
        uint32_t b;
        std::memcpy(&b, &s, 4);
        push_bits(b, 32);
      } else {
        uint64_t b;
        std::memcpy(&b, &v, 8);
        push_bits(b, 64);
      }
    }
  } else {
    for (uint64_t v : f.raw) push_bits(v, f.bits);
  }
  if (have > 0) out.push_back(static_cast<char>(acc));
  return out;
}

// A whole E57 file: the header, one compressed vector section per scan, the XML section; paged
// with a CRC-32C (big endian) at the end of each 1024-byte page.
inline std::string e57_file(const std::vector<E57Scan>& scans) {
  std::string logical(48, '\0');  // the header, filled in at the end
  auto physical = [](uint64_t l) { return l / 1020 * 1024 + l % 1020; };
  auto align = [&](std::size_t a) {
    while (logical.size() % a) logical.push_back('\0');
  };
  std::vector<uint64_t> offsets;
  for (const E57Scan& s : scans) {
    align(4);
    const std::size_t start = logical.size();
    offsets.push_back(physical(start));
    std::string header(32, '\0');
    header[0] = 1;  // compressed vector section
    logical += header;
    const uint64_t data_start = logical.size();
    std::vector<std::string> streams;
    for (const E57Field& f : s.fields) streams.push_back(e57_bytestream(f));
    for (int k = 0; k < s.packets; ++k) {
      std::string packet;
      packet.push_back(1);  // data packet
      packet.push_back(0);
      put<uint16_t>(packet, 0);  // length - 1, below
      put<uint16_t>(packet, static_cast<uint16_t>(streams.size()));
      std::string body;
      for (const std::string& st : streams) {
        // Cut each stream at its own place (not at value boundaries).
        const std::size_t a = st.size() * static_cast<std::size_t>(k) / static_cast<std::size_t>(s.packets);
        const std::size_t b = st.size() * static_cast<std::size_t>(k + 1) / static_cast<std::size_t>(s.packets);
        put<uint16_t>(packet, static_cast<uint16_t>(b - a));
        body += st.substr(a, b - a);
      }
      packet += body;
      while (packet.size() % 4) packet.push_back('\0');
      put_at<uint16_t>(packet, 2, static_cast<uint16_t>(packet.size() - 1));
      logical += packet;
      if (k == 0 && s.empty_packet) {  // an empty packet between data packets, which a reader skips
        std::string empty(8, '\0');
        empty[0] = 2;
        put_at<uint16_t>(empty, 2, 7);
        logical += empty;
      }
    }
    put_at<uint64_t>(logical, start + 8, logical.size() - start);  // section logical length
    put_at<uint64_t>(logical, start + 16, physical(data_start));   // first data packet
  }
  std::string xml =
      "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
      "<e57Root type=\"Structure\" xmlns=\"http://www.astm.org/COMMIT/E57/2010-e57-v1.0\">\n"
      "  <formatName type=\"String\"><![CDATA[ASTM E57 3D Imaging Data File]]></formatName>\n"
      "  <guid type=\"String\"><![CDATA[{quadcloud-test-file}]]></guid>\n"
      "  <versionMajor type=\"Integer\">1</versionMajor>\n  <versionMinor type=\"Integer\"/>\n"
      "  <coordinateMetadata type=\"String\"/>\n"
      "  <data3D type=\"Vector\" allowHeterogeneousChildren=\"1\">\n";
  char num[64];
  auto real = [&](double v) {
    std::snprintf(num, sizeof(num), "%.17e", v);
    return std::string(num);
  };
  for (std::size_t i = 0; i < scans.size(); ++i) {
    const E57Scan& s = scans[i];
    xml += "    <vectorChild type=\"Structure\">\n";
    xml += "      <guid type=\"String\"><![CDATA[{scan-" + std::to_string(i) + "}]]></guid>\n";
    xml += "      <name type=\"String\"><![CDATA[" + s.name + "]]></name>\n";
    xml += "      <pose type=\"Structure\">\n        <rotation type=\"Structure\">\n";
    const char* q[4] = {"w", "x", "y", "z"};
    for (int k = 0; k < 4; ++k) {
      xml += std::string("          <") + q[k] + " type=\"Float\">" + real(s.quaternion[k]) + "</" + q[k] + ">\n";
    }
    xml += "        </rotation>\n        <translation type=\"Structure\">\n";
    for (int k = 0; k < 3; ++k) {
      xml += std::string("          <") + q[k + 1] + " type=\"Float\">" + real(s.translation[k]) + "</" + q[k + 1] + ">\n";
    }
    xml += "        </translation>\n      </pose>\n" + s.extra_xml;
    xml += "      <points type=\"CompressedVector\" fileOffset=\"" + std::to_string(offsets[i]) + "\" recordCount=\"" +
           std::to_string(s.record_count()) + "\">\n        <prototype type=\"Structure\">\n";
    for (const E57Field& f : s.fields) xml += "          <" + f.name + " " + f.xml_attributes + "/>\n";
    xml += "        </prototype>\n        <codecs type=\"Vector\" allowHeterogeneousChildren=\"1\">" + s.codecs_xml +
           "</codecs>\n      </points>\n    </vectorChild>\n";
  }
  xml += "  </data3D>\n  <images2D type=\"Vector\" allowHeterogeneousChildren=\"1\"/>\n</e57Root>\n";
  align(4);
  const uint64_t xml_logical = logical.size();
  logical += xml;
  while (logical.size() % 1020) logical.push_back('\0');
  const uint64_t pages = logical.size() / 1020;
  std::memcpy(&logical[0], "ASTM-E57", 8);
  put_at<uint32_t>(logical, 8, 1);   // major version
  put_at<uint32_t>(logical, 12, 0);  // minor version
  put_at<uint64_t>(logical, 16, pages * 1024);
  put_at<uint64_t>(logical, 24, physical(xml_logical));
  put_at<uint64_t>(logical, 32, xml.size());
  put_at<uint64_t>(logical, 40, 1024);
  std::string out;
  for (uint64_t p = 0; p < pages; ++p) {
    const std::string page = logical.substr(p * 1020, 1020);
    const uint32_t crc = crc32c_bitwise(reinterpret_cast<const uint8_t*>(page.data()), page.size());
    out += page;
    out.push_back(static_cast<char>(crc >> 24));
    out.push_back(static_cast<char>(crc >> 16));
    out.push_back(static_cast<char>(crc >> 8));
    out.push_back(static_cast<char>(crc));
  }
  return out;
}

}  // namespace quadcloud::testing
