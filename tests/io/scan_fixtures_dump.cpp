// Writes the scanner-format fixtures of tests/io/scan_fixtures.h into a folder, with what each
// should read as (expected.json: world coordinates of every point, colours), so that independent
// readers can be run on them, and so that the fuzzers have seeds.
//   scan_fixtures_dump DIR
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <tuple>
#include <vector>

#include "io/scan_fixtures.h"

namespace t = quadcloud::testing;

namespace {

struct Expected {
  std::string file;
  std::vector<std::array<double, 3>> points;
  std::vector<std::array<int, 3>> colors;
};

void write(const std::string& path, const std::string& data) {
  std::ofstream out(path, std::ios::binary);
  out << data;
}

std::array<double, 3> rotate(const double q[4], const double p[3], const double tr[3]) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  const double r[3][3] = {{1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)},
                          {2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)},
                          {2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)}};
  std::array<double, 3> o;
  for (int i = 0; i < 3; ++i) o[static_cast<std::size_t>(i)] = r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + tr[i];
  return o;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: scan_fixtures_dump DIR\n");
    return 2;
  }
  const std::string dir = argv[1];
  std::filesystem::create_directories(dir);
  std::vector<Expected> expected;

  // LAS: 1.2 format 3, 1.3 format 5, 1.4 format 7; 20 points each.
  const double scale[3] = {0.01, 0.001, 0.25}, offset[3] = {1000.0, -2000.0, 5.5};
  std::vector<t::LasPoint> las;
  for (int i = 0; i < 20; ++i) {
    las.push_back({-50000 + 12345 * i, 25000 - 791 * i, 100 * i - 3, static_cast<uint16_t>(100 * i + 1),
                   static_cast<uint16_t>(0x1100 * (i % 15)), static_cast<uint16_t>(0xff00 - 0x100 * i),
                   static_cast<uint16_t>(0x0100 * i + 0x80)});
  }
  for (auto [minor, format, name] : {std::tuple{2, 3, "las12_format3.las"}, std::tuple{3, 5, "las13_format5.las"},
                                     std::tuple{4, 7, "las14_format7.las"}, std::tuple{2, 0, "las12_format0.las"},
                                     std::tuple{3, 2, "las13_format2.las"}}) {
    write(dir + "/" + name, t::las_file(minor, format, las, scale, offset));
    Expected e{name, {}, {}};
    for (const auto& p : las) {
      e.points.push_back({p.x * scale[0] + offset[0], p.y * scale[1] + offset[1], p.z * scale[2] + offset[2]});
      if (format != 0) e.colors.push_back({p.r >> 8, p.g >> 8, p.b >> 8});
    }
    expected.push_back(e);
  }

  // PCD: ascii, binary, binary_compressed; 30 points.
  std::vector<t::PcdPoint> pcd;
  for (int i = 0; i < 30; ++i) {
    pcd.push_back({0.5f * i, -0.25f * i, 1.0f + 0.125f * i, static_cast<uint8_t>(8 * i), static_cast<uint8_t>(255 - i),
                   7, 1.0f, 0, 0, 1});
  }
  for (auto [data, name] : {std::pair{"ascii", "pcd_ascii.pcd"}, std::pair{"binary", "pcd_binary.pcd"},
                            std::pair{"binary_compressed", "pcd_compressed.pcd"}}) {
    write(dir + "/" + name, t::pcd_file(data, pcd));
    Expected e{name, {}, {}};
    for (const auto& p : pcd) {
      e.points.push_back({p.x, p.y, p.z});
      e.colors.push_back({p.r, p.g, p.b});
    }
    expected.push_back(e);
  }

  // PTX: two 3 x 2 scans, the second turned 90 degrees about z and moved.
  {
    std::vector<t::PtxScan> scans(2);
    Expected e{"two_scans.ptx", {}, {}};
    for (int s = 0; s < 2; ++s) {
      t::PtxScan& sc = scans[static_cast<std::size_t>(s)];
      sc.columns = 3, sc.rows = 2;
      const double m0[4][4] = {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}};
      const double m1[4][4] = {{0, 1, 0, 0}, {-1, 0, 0, 0}, {0, 0, 1, 0}, {5, 6, 7, 1}};
      std::memcpy(sc.m, s == 0 ? m0 : m1, sizeof(m0));
      for (int i = 0; i < 6; ++i) {
        const double x = 1 + i, y = 2 * i - 3, z = 0.5 * i + s;
        sc.rows_.push_back({x, y, z, 0.5, static_cast<double>(40 * i), 100, static_cast<double>(200 - s)});
        e.points.push_back({x * sc.m[0][0] + y * sc.m[1][0] + z * sc.m[2][0] + sc.m[3][0],
                            x * sc.m[0][1] + y * sc.m[1][1] + z * sc.m[2][1] + sc.m[3][1],
                            x * sc.m[0][2] + y * sc.m[1][2] + z * sc.m[2][2] + sc.m[3][2]});
        e.colors.push_back({40 * i, 100, 200 - s});
      }
    }
    write(dir + "/two_scans.ptx", t::ptx_file(scans, true));
    expected.push_back(e);
  }

  // E57: two cartesian scans (ScaledInteger, and double Float) with colours and poses.
  {
    std::vector<t::E57Scan> scans(2);
    Expected e{"two_scans.e57", {}, {}};
    for (int s = 0; s < 2; ++s) {
      t::E57Scan& sc = scans[static_cast<std::size_t>(s)];
      sc.name = "scan" + std::to_string(s);
      sc.empty_packet = false;  // web-e57 (the npm reader) does not skip empty packets yet
      if (s == 1) {
        sc.quaternion[0] = std::sqrt(0.5), sc.quaternion[3] = std::sqrt(0.5);  // 90 degrees about z
        sc.translation[0] = 10, sc.translation[1] = 20, sc.translation[2] = 30;
      }
      const bool scaled = s == 0;
      const char* names[3] = {"cartesianX", "cartesianY", "cartesianZ"};
      for (int a = 0; a < 3; ++a) {
        sc.fields.push_back(scaled ? t::E57Field{names[a], "type=\"ScaledInteger\" minimum=\"-100000\" maximum=\"100000\" scale=\"0.001\"", 18, false, {}, {}}
                                   : t::E57Field{names[a], "type=\"Float\"", 64, true, {}, {}});
      }
      const char* colors[3] = {"colorRed", "colorGreen", "colorBlue"};
      for (int a = 0; a < 3; ++a) {
        sc.fields.push_back({colors[a], "type=\"Integer\" minimum=\"0\" maximum=\"255\"", 8, false, {}, {}});
      }
      sc.fields.push_back({"intensity", "type=\"Float\" precision=\"single\"", 32, true, {}, {}});
      sc.extra_xml =
          "      <colorLimits type=\"Structure\"><colorRedMinimum type=\"Integer\">0</colorRedMinimum>"
          "<colorRedMaximum type=\"Integer\">255</colorRedMaximum><colorGreenMinimum type=\"Integer\">0</colorGreenMinimum>"
          "<colorGreenMaximum type=\"Integer\">255</colorGreenMaximum><colorBlueMinimum type=\"Integer\">0</colorBlueMinimum>"
          "<colorBlueMaximum type=\"Integer\">255</colorBlueMaximum></colorLimits>\n";
      for (int i = 0; i < 200; ++i) {
        const int64_t xi = 37 * i - 3000, yi = 5000 - 23 * i, zi = 11 * i;
        const double p[3] = {xi * 0.001, yi * 0.001, zi * 0.001};
        for (int a = 0; a < 3; ++a) {
          const int64_t v = a == 0 ? xi : a == 1 ? yi : zi;
          if (scaled) sc.fields[static_cast<std::size_t>(a)].raw.push_back(static_cast<uint64_t>(v + 100000));
          else sc.fields[static_cast<std::size_t>(a)].values.push_back(p[a]);
        }
        const int c[3] = {i % 256, 128, 255 - i % 256};
        for (int a = 0; a < 3; ++a) sc.fields[static_cast<std::size_t>(3 + a)].raw.push_back(static_cast<uint64_t>(c[a]));
        sc.fields[6].values.push_back(0.5);
        e.points.push_back(rotate(sc.quaternion, p, sc.translation));
        e.colors.push_back({c[0], c[1], c[2]});
      }
    }
    write(dir + "/two_scans.e57", t::e57_file(scans));
    expected.push_back(e);
  }

  std::ofstream json(dir + "/expected.json");
  json << "{\n";
  for (std::size_t k = 0; k < expected.size(); ++k) {
    const Expected& e = expected[k];
    json << "  \"" << e.file << "\": {\"points\": [";
    char buf[128];
    for (std::size_t i = 0; i < e.points.size(); ++i) {
      std::snprintf(buf, sizeof(buf), "%s[%.17g,%.17g,%.17g]", i ? "," : "", e.points[i][0], e.points[i][1], e.points[i][2]);
      json << buf;
    }
    json << "], \"colors\": [";
    for (std::size_t i = 0; i < e.colors.size(); ++i) {
      json << (i ? "," : "") << "[" << e.colors[i][0] << "," << e.colors[i][1] << "," << e.colors[i][2] << "]";
    }
    json << "]}" << (k + 1 < expected.size() ? "," : "") << "\n";
  }
  json << "}\n";
  std::printf("wrote %zu fixtures to %s\n", expected.size(), dir.c_str());
  return 0;
}
