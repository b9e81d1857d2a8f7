// The scanners' formats (LAS, PCD, PTX, PTS, E57): files written by the specifications' layouts
// (tests/io/scan_fixtures.h) read back to the numbers put in; malformed files (truncated, lying
// counts, huge declared sizes, bad checksums) give one-line errors of the right code, quickly.
#include "quadcloud/engine/io.h"

#include <gtest/gtest.h>

#include <sys/wait.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <random>

#include "io/e57.h"
#include "io/io_test_util.h"
#include "io/pcd.h"
#include "io/scan_fixtures.h"

namespace quadcloud {
namespace {

using testing::as_bytes;

StatusOr<LoadedCloud> read(const std::string& data, FileFormat format = FileFormat::kUnknown, const ReadLimits& limits = {}) {
  return read_point_cloud(as_bytes(data), format, limits);
}

// The status of reading `data`; fails the test if it is ok, slow, or not one line.
Status rejects(const std::string& data, FileFormat format = FileFormat::kUnknown, const ReadLimits& limits = {}) {
  const auto start = std::chrono::steady_clock::now();
  StatusOr<LoadedCloud> result = read(data, format, limits);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_LT(seconds, 2.0) << "took " << seconds << " s";
  EXPECT_FALSE(result.is_ok()) << "accepted " << data.size() << " bytes";
  if (result.is_ok()) return Status::ok();
  EXPECT_FALSE(result.status().message().empty());
  EXPECT_EQ(result.status().message().find('\n'), std::string::npos) << result.status().message();
  return result.status();
}

// Every prefix of `data` (in `steps` cuts) reads or fails cleanly; those shorter than `must_fail_below` fail.
void truncations_are_clean(const std::string& data, FileFormat format, std::size_t must_fail_below, int steps = 97) {
  for (int k = 0; k < steps; ++k) {
    const std::size_t n = data.size() * static_cast<std::size_t>(k) / static_cast<std::size_t>(steps);
    StatusOr<LoadedCloud> r = read(data.substr(0, n), format);
    if (n < must_fail_below) {
      EXPECT_FALSE(r.is_ok()) << "a " << n << "-byte prefix of " << data.size() << " read";
    }
    if (!r.is_ok()) {
      EXPECT_EQ(r.status().message().find('\n'), std::string::npos) << r.status().message();
    }
  }
}

// ---------------------------------------------------------------------------------------------- LAS

std::vector<testing::LasPoint> las_points(int n) {
  std::vector<testing::LasPoint> pts;
  for (int i = 0; i < n; ++i) {
    pts.push_back({-500000 + 123457 * i, 250000 - 7919 * i, 1000 * i - 3, static_cast<uint16_t>(100 * i + 1),
                   static_cast<uint16_t>(0x1100 * (i % 15)), static_cast<uint16_t>(0xff00 - 0x100 * i),
                   static_cast<uint16_t>(0x0100 * i + 0x80)});
  }
  return pts;
}

struct LasCase {
  int minor, format, extra;
};

class LasFormats : public ::testing::TestWithParam<LasCase> {};

TEST_P(LasFormats, ScaleOffsetColoursIntensity) {
  const LasCase c = GetParam();
  const double scale[3] = {0.01, 0.001, 0.25}, offset[3] = {1000.0, -2000.0, 5.5};
  const auto pts = las_points(40);
  const std::string file = testing::las_file(c.minor, c.format, pts, scale, offset, c.extra);
  EXPECT_EQ(sniff_format(as_bytes(file)), FileFormat::kLas);
  auto r = read(file);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->format, FileFormat::kLas);
  ASSERT_EQ(r->cloud.size(), pts.size());
  for (std::size_t i = 0; i < pts.size(); ++i) {
    // The specification: X = Xrecord * x_scale + x_offset.
    EXPECT_EQ(r->cloud.positions[i], Vec3(pts[i].x * 0.01 + 1000.0, pts[i].y * 0.001 - 2000.0, pts[i].z * 0.25 + 5.5)) << i;
  }
  EXPECT_TRUE(r->has_intensity);
  const bool rgb = testing::las_rgb_offset(c.format) >= 0;
  ASSERT_EQ(r->cloud.has_colors(), rgb);
  if (rgb) {
    for (std::size_t i = 0; i < pts.size(); ++i) {
      const std::array<uint8_t, 3> want{static_cast<uint8_t>(pts[i].r >> 8), static_cast<uint8_t>(pts[i].g >> 8),
                                        static_cast<uint8_t>(pts[i].b >> 8)};
      EXPECT_EQ(r->cloud.colors[i], want) << i;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(AllPointFormats, LasFormats,
                         ::testing::Values(LasCase{2, 0, 0}, LasCase{2, 1, 0}, LasCase{2, 2, 0}, LasCase{2, 3, 0},
                                           LasCase{3, 4, 0}, LasCase{3, 5, 0}, LasCase{4, 0, 0}, LasCase{4, 6, 0},
                                           LasCase{4, 7, 0}, LasCase{4, 8, 0}, LasCase{4, 9, 0}, LasCase{4, 10, 0},
                                           LasCase{2, 3, 9}, LasCase{4, 7, 4}));

TEST(Las, EightBitColoursAreKept) {
  const double scale[3] = {1, 1, 1}, offset[3] = {0, 0, 0};
  std::vector<testing::LasPoint> pts = {{0, 0, 0, 5, 10, 200, 255}, {1, 2, 3, 6, 0, 1, 2}};
  auto r = read(testing::las_file(2, 2, pts, scale, offset));
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->cloud.colors[0], (std::array<uint8_t, 3>{10, 200, 255}));
  EXPECT_EQ(r->cloud.colors[1], (std::array<uint8_t, 3>{0, 1, 2}));
}

TEST(Las, LazIsRefusedWithAWayOut) {
  const double scale[3] = {1, 1, 1}, offset[3] = {0, 0, 0};
  std::string file = testing::las_file(2, 3, las_points(3), scale, offset);
  file[104] = static_cast<char>(3 | 0x80);  // laszip marks compressed point data so
  const Status s = rejects(file);
  EXPECT_EQ(s.code(), StatusCode::kUnsupported) << s.to_string();
  EXPECT_NE(s.message().find("LAZ"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("laszip"), std::string::npos) << s.message();
  EXPECT_EQ(format_from_extension("scan.LAZ"), FileFormat::kLas);
}

TEST(Las, MalformedHeaders) {
  const double scale[3] = {0.01, 0.01, 0.01}, offset[3] = {0, 0, 0};
  const std::string good = testing::las_file(2, 1, las_points(10), scale, offset);
  EXPECT_EQ(rejects(good.substr(0, 200)).code(), StatusCode::kParseError);
  {  // a count the records do not hold
    std::string f = good;
    testing::put_at<uint32_t>(f, 107, 1000);
    const Status s = rejects(f);
    EXPECT_EQ(s.code(), StatusCode::kParseError);
    EXPECT_NE(s.message().find("1000"), std::string::npos) << s.message();
  }
  {  // 2^32 - 1 points: refused before anything is allocated
    std::string f = good;
    testing::put_at<uint32_t>(f, 107, 0xffffffffu);
    ReadLimits limits;
    limits.max_points = int64_t{1} << 40;
    EXPECT_EQ(rejects(f, FileFormat::kUnknown, limits).code(), StatusCode::kParseError);
    EXPECT_EQ(rejects(f).code(), StatusCode::kTooLarge);
  }
  {  // a 1.4 64-bit count of 2^62
    std::string f = testing::las_file(4, 6, las_points(4), scale, offset);
    testing::put_at<uint64_t>(f, 247, uint64_t{1} << 62);
    ReadLimits limits;
    limits.max_points = int64_t{1} << 62;
    EXPECT_EQ(rejects(f, FileFormat::kUnknown, limits).code(), StatusCode::kParseError);
  }
  {
    std::string f = good;
    testing::put_at<uint16_t>(f, 105, 19);  // shorter than format 1's 28 bytes
    EXPECT_EQ(rejects(f).code(), StatusCode::kParseError);
  }
  {
    std::string f = good;
    testing::put_at<double>(f, 139, 0.0);  // y scale 0
    EXPECT_EQ(rejects(f).code(), StatusCode::kParseError);
  }
  {
    std::string f = good;
    testing::put_at<uint32_t>(f, 96, 0x7fffffff);  // point data far past the end
    EXPECT_EQ(rejects(f).code(), StatusCode::kParseError);
  }
  {
    std::string f = good;
    f[104] = 11;
    EXPECT_EQ(rejects(f).code(), StatusCode::kUnsupported);
    f = good;
    f[24] = 2;
    EXPECT_EQ(rejects(f).code(), StatusCode::kUnsupported);
  }
  truncations_are_clean(good, FileFormat::kLas, good.size());
}

// ---------------------------------------------------------------------------------------------- PCD

std::vector<testing::PcdPoint> pcd_points(int n) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-3.f, 3.f);
  std::vector<testing::PcdPoint> pts;
  for (int i = 0; i < n; ++i) {
    const Vec3 nrm = Vec3(u(rng), u(rng), u(rng)).normalized();
    pts.push_back({u(rng), u(rng), u(rng), static_cast<uint8_t>(i), static_cast<uint8_t>(255 - i),
                   static_cast<uint8_t>(3 * i), static_cast<float>(i) * 0.5f, static_cast<float>(nrm.x()),
                   static_cast<float>(nrm.y()), static_cast<float>(nrm.z())});
  }
  // Repeated values, so that LZF finds back references.
  for (int i = 0; i < n / 4; ++i) pts[static_cast<std::size_t>(i)].intensity = 1.0f;
  return pts;
}

class PcdData : public ::testing::TestWithParam<std::string> {};

TEST_P(PcdData, FieldsOfMixedSizes) {
  const auto pts = pcd_points(300);
  const std::string file = testing::pcd_file(GetParam(), pts);
  EXPECT_EQ(sniff_format(as_bytes(file)), FileFormat::kPcd);
  auto r = read(file);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->format, FileFormat::kPcd);
  ASSERT_EQ(r->cloud.size(), pts.size());
  ASSERT_TRUE(r->cloud.has_normals());
  ASSERT_TRUE(r->cloud.has_colors());
  EXPECT_TRUE(r->has_intensity);
  for (std::size_t i = 0; i < pts.size(); ++i) {
    EXPECT_EQ(r->cloud.positions[i], Vec3(pts[i].x, pts[i].y, pts[i].z)) << i;
    EXPECT_EQ(r->cloud.normals[i], Vec3(pts[i].nx, pts[i].ny, pts[i].nz)) << i;
    EXPECT_EQ(r->cloud.colors[i], (std::array<uint8_t, 3>{pts[i].r, pts[i].g, pts[i].b})) << i;
  }
}

INSTANTIATE_TEST_SUITE_P(AsciiBinaryCompressed, PcdData, ::testing::Values("ascii", "binary", "binary_compressed"));

TEST(Pcd, LzfByTheFormat) {
  // liblzf: 000LLLLL = a literal run of L + 1 bytes; LLLooooo oooooooo = L + 2 bytes from o + 1 back.
  const uint8_t abcabc[] = {0x02, 'a', 'b', 'c', 0x20, 0x02};
  std::vector<uint8_t> out(6);
  ASSERT_TRUE(io::lzf_decompress(abcabc, out));
  EXPECT_EQ(std::string(out.begin(), out.end()), "abcabc");
  // An overlapping reference (distance 1) repeats the last byte; 111ooooo LLLLLLLL oooooooo is long.
  const uint8_t runs[] = {0x00, 'z', 0xE0, 0x03, 0x00};  // 'z' then 7 + 3 + 2 = 12 more
  std::vector<uint8_t> twelve(13);
  ASSERT_TRUE(io::lzf_decompress(runs, twelve));
  EXPECT_EQ(std::string(twelve.begin(), twelve.end()), std::string(13, 'z'));
  // Malformed: a reference before the start, a literal past the input, output not filled.
  const uint8_t before[] = {0x00, 'a', 0x20, 0x05};
  std::vector<uint8_t> four(4);
  EXPECT_FALSE(io::lzf_decompress(before, four));
  const uint8_t short_literal[] = {0x05, 'a', 'b'};
  EXPECT_FALSE(io::lzf_decompress(short_literal, four));
  std::vector<uint8_t> seven(7);
  EXPECT_FALSE(io::lzf_decompress(abcabc, seven));
  std::vector<uint8_t> five(5);
  EXPECT_FALSE(io::lzf_decompress(abcabc, five));
}

TEST(Pcd, Malformed) {
  const std::string head = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n";
  EXPECT_EQ(rejects(head + "WIDTH 1\nHEIGHT 1\nPOINTS 1\n").code(), StatusCode::kParseError);  // no DATA
  EXPECT_EQ(rejects(head + "WIDTH 2\nHEIGHT 1\nPOINTS 3\nDATA ascii\n1 2 3\n").code(), StatusCode::kParseError);
  EXPECT_EQ(rejects(head + "WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n1 2\n").code(), StatusCode::kParseError);
  EXPECT_EQ(rejects(head + "WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 zz\n").code(), StatusCode::kParseError);
  EXPECT_EQ(rejects(head + "WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA lzma\n").code(), StatusCode::kUnsupported);
  EXPECT_EQ(rejects("VERSION 0.7\nFIELDS x y z\nSIZE 4 2 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n").code(),
            StatusCode::kParseError);  // a 2-byte float
  EXPECT_EQ(rejects("VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2\n").code(),
            StatusCode::kParseError);  // no z
  {  // a huge count over few bytes, binary and ascii: refused before anything is allocated
    const Status s = rejects(head + "WIDTH 4000000000\nHEIGHT 1\nPOINTS 4000000000\nDATA binary\n" + std::string(24, '\0'),
                             FileFormat::kUnknown, [] { ReadLimits l; l.max_points = int64_t{1} << 40; return l; }());
    EXPECT_EQ(s.code(), StatusCode::kParseError);
    EXPECT_NE(s.message().find("4000000000"), std::string::npos) << s.message();
    EXPECT_EQ(rejects(head + "WIDTH 4000000000\nHEIGHT 1\nPOINTS 4000000000\nDATA binary\n").code(), StatusCode::kTooLarge);
    EXPECT_EQ(rejects(head + "WIDTH 40000\nHEIGHT 1\nPOINTS 40000\nDATA ascii\n1 2 3\n").code(), StatusCode::kParseError);
  }
  {  // binary_compressed whose sizes lie
    const std::string file = testing::pcd_file("binary_compressed", pcd_points(50));
    const std::size_t at = file.find("DATA binary_compressed\n") + 23;
    std::string f = file;
    testing::put_at<uint32_t>(f, at, 0x7fffffff);  // compressed size past the end
    EXPECT_EQ(rejects(f).code(), StatusCode::kParseError);
    f = file;
    testing::put_at<uint32_t>(f, at + 4, 12345);  // not POINTS x record size
    EXPECT_EQ(rejects(f).code(), StatusCode::kParseError);
    f = file;
    f[at + 8] = static_cast<char>(0x3f);  // a back reference at the very start
    EXPECT_EQ(rejects(f).code(), StatusCode::kParseError);
    // A bomb: 50M points of 4 KiB records declared over 100 bytes of LZF.
    std::string bomb = "VERSION 0.7\nFIELDS x y z h\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1021\nWIDTH 1000\nHEIGHT 1\n"
                       "POINTS 1000\nDATA binary_compressed\n";
    testing::put<uint32_t>(bomb, 100);
    testing::put<uint32_t>(bomb, 1000 * 4096);
    bomb += std::string(100, '\0');
    EXPECT_EQ(rejects(bomb).code(), StatusCode::kParseError);
    truncations_are_clean(file, FileFormat::kPcd, file.size());
  }
  truncations_are_clean(testing::pcd_file("binary", pcd_points(40)), FileFormat::kPcd, 0);
  truncations_are_clean(testing::pcd_file("ascii", pcd_points(40)), FileFormat::kPcd, 0);
}

// PCD files written by PCL (Debian's pcl-tools): ascii, binary and binary_compressed (PCL's own LZF).
TEST(Pcd, ReadsWhatPclWrites) {
  if (!testing::have_program("pcl_ply2pcd") || !testing::have_program("pcl_convert_pcd_ascii_binary")) {
    GTEST_SKIP() << "pcl-tools is not installed";
  }
  const std::string dir = testing::temp_dir() + "/pcl";
  std::filesystem::create_directories(dir);
  PointCloud cloud = testing::random_cloud(2000, 9, false, true);
  for (Vec3& p : cloud.positions) p = p.cast<float>().cast<double>();  // PCL keeps floats
  WriteOptions ascii;
  ascii.binary = false;
  ascii.ply_float64 = false;
  ASSERT_TRUE(write_point_cloud_file(cloud, dir + "/c.ply", FileFormat::kPly, ascii).is_ok());
  ASSERT_EQ(std::system(("pcl_ply2pcd " + dir + "/c.ply " + dir + "/c.pcd >/dev/null 2>&1").c_str()), 0);
  const char* kinds[3] = {"ascii", "binary", "binary_compressed"};
  for (int mode = 0; mode < 3; ++mode) {
    const std::string out = dir + "/c" + std::to_string(mode) + ".pcd";
    ASSERT_EQ(std::system(("pcl_convert_pcd_ascii_binary " + dir + "/c.pcd " + out + " " + std::to_string(mode) +
                           " >/dev/null 2>&1").c_str()), 0);
    const std::string text = testing::read_text(out);
    ASSERT_NE(text.find(std::string("DATA ") + kinds[mode] + "\n"), std::string::npos) << kinds[mode];
    auto r = read(text);
    ASSERT_TRUE(r.is_ok()) << kinds[mode] << ": " << r.status().to_string();
    ASSERT_EQ(r->cloud.size(), cloud.size()) << kinds[mode];
    ASSERT_TRUE(r->cloud.has_colors()) << kinds[mode];
    int wrong = 0;
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      // PCL's ascii keeps about 7 significant digits.
      const double tolerance = mode == 0 ? 1e-5 * (1 + cloud.positions[i].norm()) : 0.0;
      wrong += (r->cloud.positions[i] - cloud.positions[i]).norm() > tolerance || r->cloud.colors[i] != cloud.colors[i];
    }
    EXPECT_EQ(wrong, 0) << kinds[mode];
  }
}

// ---------------------------------------------------------------------------------------------- PTX

testing::PtxScan ptx_scan(int columns, int rows, double angle, Vec3 t, int seed) {
  testing::PtxScan s{columns, rows, {}, {}};
  const double c = std::cos(angle), sn = std::sin(angle);
  // Rows of M: p_world = [p 1] M, a rotation about z by `angle` and a translation.
  const double m[4][4] = {{c, sn, 0, 0}, {-sn, c, 0, 0}, {0, 0, 1, 0}, {t.x(), t.y(), t.z(), 1}};
  std::memcpy(s.m, m, sizeof(m));
  std::mt19937 rng(static_cast<unsigned>(seed));
  std::uniform_real_distribution<double> u(-5, 5);
  for (int i = 0; i < columns * rows; ++i) {
    s.rows_.push_back({u(rng), u(rng), u(rng), 0.25 + 0.001 * i, static_cast<double>(i % 256), 7, 200});
  }
  s.rows_[1] = {0, 0, 0, 0.5, 0, 0, 0};  // a missing return
  return s;
}

Vec3 ptx_world(const testing::PtxScan& s, const std::array<double, 7>& p) {
  Vec3 w;
  for (int j = 0; j < 3; ++j) w[j] = p[0] * s.m[0][j] + p[1] * s.m[1][j] + p[2] * s.m[2][j] + s.m[3][j];
  return w;
}

// Each point numbered with its scan, in file order: 0 ... 0, 1 ... 1, ...
void expect_scan_index(const PointCloud& cloud, uint32_t scans) {
  ASSERT_TRUE(cloud.has_scan_index());
  EXPECT_TRUE(std::is_sorted(cloud.scan_index.begin(), cloud.scan_index.end()));
  EXPECT_EQ(cloud.scan_index.front(), 0u);
  EXPECT_EQ(cloud.scan_index.back(), scans - 1);
}

TEST(Ptx, ScansPosedAndMerged) {
  const std::vector<testing::PtxScan> scans = {ptx_scan(4, 3, M_PI / 2, Vec3(10, 20, 30), 1),
                                               ptx_scan(2, 5, 0.3, Vec3(-1, 0, 2), 2)};
  for (bool colors : {true, false}) {
    const std::string file = testing::ptx_file(scans, colors);
    EXPECT_EQ(sniff_format(as_bytes(file)), FileFormat::kPtx);
    auto r = read(file);
    ASSERT_TRUE(r.is_ok()) << r.status().to_string();
    EXPECT_EQ(r->format, FileFormat::kPtx);
    EXPECT_EQ(r->scans, 2);
    expect_scan_index(r->cloud, 2);
    EXPECT_TRUE(r->has_intensity);
    EXPECT_EQ(r->cloud.has_colors(), colors);
    std::vector<Vec3> want;
    std::vector<std::array<uint8_t, 3>> want_colors;
    for (const auto& s : scans) {
      for (const auto& p : s.rows_) {
        if (p[0] == 0 && p[1] == 0 && p[2] == 0) continue;
        want.push_back(ptx_world(s, p));
        want_colors.push_back({static_cast<uint8_t>(p[4]), static_cast<uint8_t>(p[5]), static_cast<uint8_t>(p[6])});
      }
    }
    ASSERT_EQ(r->cloud.size(), want.size());
    for (std::size_t i = 0; i < want.size(); ++i) {
      EXPECT_LT((r->cloud.positions[i] - want[i]).norm(), 1e-12) << i;
      if (colors) {
        EXPECT_EQ(r->cloud.colors[i], want_colors[i]) << i;
      }
    }
    // The first scan's 90-degree turn: its first point (x, y) lands at (-y + 10, x + 20).
    const auto& p0 = scans[0].rows_[0];
    EXPECT_NEAR(r->cloud.positions[0].x(), -p0[1] + 10, 1e-12);
    EXPECT_NEAR(r->cloud.positions[0].y(), p0[0] + 20, 1e-12);
  }
}

TEST(Ptx, Malformed) {
  const std::string file = testing::ptx_file({ptx_scan(3, 3, 0.1, Vec3(1, 2, 3), 3)}, true);
  const std::string header = "0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n";
  {  // huge grids: over the limit, or more lines than the file has
    const Status s = rejects("4000000000\n4000000000\n" + header);
    EXPECT_EQ(s.code(), StatusCode::kTooLarge) << s.to_string();
    ReadLimits limits;
    limits.max_points = int64_t{1} << 62;
    const Status lines = rejects("100000\n100000\n" + header + "1 2 3 0.5\n", FileFormat::kPtx, limits);
    EXPECT_EQ(lines.code(), StatusCode::kParseError) << lines.to_string();
    EXPECT_NE(lines.message().find("10000000000"), std::string::npos) << lines.message();
  }
  std::string bad = "1\n1\n" + header + "1 2 3 0.5\n";
  bad[bad.find("0 0 0 1")] = 'x';  // a letter in the matrix's last line
  EXPECT_EQ(rejects(bad, FileFormat::kPtx).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("1\n1\n" + header + "1 2\n", FileFormat::kPtx).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("1\n1\n" + header + "1 2 3 0.5\n" + "2\n", FileFormat::kPtx).code(), StatusCode::kParseError);
  truncations_are_clean(file, FileFormat::kPtx, 0);
  // Not PTX: an XYZ file, a PTS file (one count line, then points).
  EXPECT_EQ(sniff_format(as_bytes(std::string("1 2 3\n4 5 6\n"))), FileFormat::kUnknown);
  EXPECT_EQ(sniff_format(as_bytes(std::string("2\n1 2 3 4 5 6 7\n1 2 3 4 5 6 7\n"))), FileFormat::kUnknown);
}

TEST(Pts, SectionsColoursIntensity) {
  const std::string pts = "2\n1 2 3 -100 10 20 30\n4 5 6 200 40 50 60\n1\n7 8 9 0 70 80 90\n";
  EXPECT_EQ(format_from_extension("a.pts"), FileFormat::kXyz);
  auto r = read(pts, FileFormat::kXyz);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  ASSERT_EQ(r->cloud.size(), 3u);
  EXPECT_EQ(r->cloud.positions[2], Vec3(7, 8, 9));
  EXPECT_EQ(r->cloud.colors[2], (std::array<uint8_t, 3>{70, 80, 90}));
  EXPECT_TRUE(r->has_intensity);
}

// ---------------------------------------------------------------------------------------------- E57

// The standard's rotation of a unit quaternion (w, x, y, z), written out.
Vec3 rotate(const double q[4], const Vec3& p) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  const double r[3][3] = {{1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)},
                          {2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)},
                          {2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)}};
  return Vec3(r[0][0] * p.x() + r[0][1] * p.y() + r[0][2] * p.z(), r[1][0] * p.x() + r[1][1] * p.y() + r[1][2] * p.z(),
              r[2][0] * p.x() + r[2][1] * p.y() + r[2][2] * p.z());
}

struct E57Truth {
  std::vector<Vec3> points;  // world coordinates of the valid points, in order
  std::vector<std::array<uint8_t, 3>> colors;
};

// A cartesian scan: X and Y ScaledInteger (18 bits), Z a single Float, cartesianInvalidState
// (2 bits: every 7th point 1 or 2, dropped), intensity, colours (8 bits), posed by 90 degrees about z.
testing::E57Scan cartesian_scan(int n, E57Truth* truth) {
  testing::E57Scan s;
  s.name = "cartesian";
  s.quaternion[0] = std::sqrt(0.5), s.quaternion[3] = std::sqrt(0.5);
  s.translation[0] = 10, s.translation[1] = -20, s.translation[2] = 30.5;
  testing::E57Field x{"cartesianX", "type=\"ScaledInteger\" minimum=\"-100000\" maximum=\"100000\" scale=\"1.0e-4\" offset=\"2\"", 18, false, {}, {}};
  testing::E57Field y{"cartesianY", "type=\"ScaledInteger\" minimum=\"-100000\" maximum=\"100000\" scale=\"1.0e-4\"", 18, false, {}, {}};
  testing::E57Field z{"cartesianZ", "type=\"Float\" precision=\"single\"", 32, true, {}, {}};
  testing::E57Field st{"cartesianInvalidState", "type=\"Integer\" minimum=\"0\" maximum=\"2\"", 2, false, {}, {}};
  testing::E57Field in{"intensity", "type=\"Float\" precision=\"single\" minimum=\"0\" maximum=\"1\"", 32, true, {}, {}};
  testing::E57Field r{"colorRed", "type=\"Integer\" minimum=\"0\" maximum=\"255\"", 8, false, {}, {}};
  testing::E57Field g{"colorGreen", "type=\"Integer\" minimum=\"0\" maximum=\"255\"", 8, false, {}, {}};
  testing::E57Field b{"colorBlue", "type=\"Integer\" minimum=\"0\" maximum=\"255\"", 8, false, {}, {}};
  std::mt19937 rng(11);
  std::uniform_int_distribution<int> u(-100000, 100000);
  for (int i = 0; i < n; ++i) {
    const int64_t xi = u(rng), yi = u(rng);
    const float zf = static_cast<float>(i) * 0.01f - 3.0f;
    const int state = i % 7 == 3 ? 1 : i % 7 == 5 ? 2 : 0;
    x.raw.push_back(static_cast<uint64_t>(xi + 100000));
    y.raw.push_back(static_cast<uint64_t>(yi + 100000));
    z.values.push_back(zf);
    st.raw.push_back(static_cast<uint64_t>(state));
    in.values.push_back(0.5);
    r.raw.push_back(static_cast<uint64_t>(i % 256)), g.raw.push_back(7), b.raw.push_back(static_cast<uint64_t>(255 - i % 256));
    if (state == 0 && truth) {
      const Vec3 local(xi * 1.0e-4 + 2, yi * 1.0e-4, zf);
      truth->points.push_back(rotate(s.quaternion, local) + Vec3(10, -20, 30.5));
      truth->colors.push_back({static_cast<uint8_t>(i % 256), 7, static_cast<uint8_t>(255 - i % 256)});
    }
  }
  s.fields = {x, y, z, st, in, r, g, b};
  return s;
}

// A spherical scan: range and azimuth doubles, elevation ScaledInteger, a constant (0-bit)
// returnIndex, sphericalInvalidState; no colours; posed by 60 degrees about x.
testing::E57Scan spherical_scan(int n, E57Truth* truth) {
  testing::E57Scan s;
  s.name = "spherical";
  s.quaternion[0] = std::cos(M_PI / 6), s.quaternion[1] = std::sin(M_PI / 6);
  s.translation[2] = -4;
  s.packets = 2;
  testing::E57Field r{"sphericalRange", "type=\"Float\"", 64, true, {}, {}};
  testing::E57Field az{"sphericalAzimuth", "type=\"Float\" precision=\"double\"", 64, true, {}, {}};
  testing::E57Field el{"sphericalElevation", "type=\"ScaledInteger\" minimum=\"-15708\" maximum=\"15708\" scale=\"1e-4\"", 15, false, {}, {}};
  testing::E57Field ret{"returnIndex", "type=\"Integer\" minimum=\"0\" maximum=\"0\"", 0, false, {}, {}};
  testing::E57Field st{"sphericalInvalidState", "type=\"Integer\" minimum=\"0\" maximum=\"2\"", 2, false, {}, {}};
  testing::E57Field in{"intensity", "type=\"Integer\" minimum=\"0\" maximum=\"4095\"", 12, false, {}, {}};
  for (int i = 0; i < n; ++i) {
    const double range = 1.0 + 0.001 * i, azimuth = -3.0 + 0.0023 * i;
    const int64_t e = (i * 37) % 31417 - 15708;
    const int state = i % 11 == 4 ? 2 : 0;
    r.values.push_back(range), az.values.push_back(azimuth), el.raw.push_back(static_cast<uint64_t>(e + 15708));
    ret.raw.push_back(0), st.raw.push_back(static_cast<uint64_t>(state)), in.raw.push_back(static_cast<uint64_t>(i % 4096));
    if (state == 0 && truth) {
      const double elev = e * 1e-4;
      const Vec3 local(range * std::cos(elev) * std::cos(azimuth), range * std::cos(elev) * std::sin(azimuth),
                       range * std::sin(elev));
      truth->points.push_back(rotate(s.quaternion, local) + Vec3(0, 0, -4));
    }
  }
  s.fields = {r, az, el, ret, st, in};
  return s;
}

void expect_points(const LoadedCloud& c, const std::vector<Vec3>& want) {
  ASSERT_EQ(c.cloud.size(), want.size());
  for (std::size_t i = 0; i < want.size(); ++i) EXPECT_LT((c.cloud.positions[i] - want[i]).norm(), 1e-9) << i;
}

TEST(E57, Crc32cCheckValue) {
  const std::string check = "123456789";
  EXPECT_EQ(io::crc32c(as_bytes(check)), 0xE3069283u);
  EXPECT_EQ(testing::crc32c_bitwise(reinterpret_cast<const uint8_t*>(check.data()), check.size()), 0xE3069283u);
}

TEST(E57, CartesianScanWithColours) {
  E57Truth truth;
  const std::string file = testing::e57_file({cartesian_scan(3000, &truth)});
  EXPECT_EQ(sniff_format(as_bytes(file)), FileFormat::kE57);
  EXPECT_EQ(file.size() % 1024, 0u);
  auto r = read(file);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->format, FileFormat::kE57);
  EXPECT_EQ(r->scans, 1);
  EXPECT_TRUE(r->has_intensity);
  expect_points(*r, truth.points);
  ASSERT_TRUE(r->cloud.has_colors());
  for (std::size_t i = 0; i < truth.colors.size(); ++i) EXPECT_EQ(r->cloud.colors[i], truth.colors[i]) << i;
}

TEST(E57, TwoScansMergedWithTheirPoses) {
  E57Truth truth;
  const testing::E57Scan a = cartesian_scan(500, &truth);
  const testing::E57Scan b = spherical_scan(800, &truth);
  auto r = read(testing::e57_file({a, b}));
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->scans, 2);
  expect_scan_index(r->cloud, 2);
  EXPECT_FALSE(r->cloud.has_colors());  // the second scan has none
  EXPECT_TRUE(r->has_intensity);
  expect_points(*r, truth.points);
}

TEST(E57, Malformed) {
  const std::string file = testing::e57_file({cartesian_scan(400, nullptr)});
  {  // one flipped byte in the XML's page: the checksum says so
    std::string f = file;
    uint64_t xml_offset = 0;
    std::memcpy(&xml_offset, &file[24], 8);
    f[xml_offset + 10] ^= 0x20;
    const Status s = rejects(f);
    EXPECT_EQ(s.code(), StatusCode::kParseError);
    EXPECT_NE(s.message().find("checksum"), std::string::npos) << s.message();
    f = file;
    f[2000] ^= 1;  // in the binary section
    EXPECT_NE(rejects(f).message().find("checksum"), std::string::npos);
  }
  {  // record counts that lie: over the limit, more than the section holds
    testing::E57Scan s = cartesian_scan(400, nullptr);
    s.declared_records = int64_t{1} << 40;
    EXPECT_EQ(rejects(testing::e57_file({s})).code(), StatusCode::kTooLarge);
    s.declared_records = 100000;
    const Status more = rejects(testing::e57_file({s}));
    EXPECT_EQ(more.code(), StatusCode::kParseError) << more.to_string();
    s.declared_records = 401;
    EXPECT_EQ(rejects(testing::e57_file({s})).code(), StatusCode::kParseError);
  }
  {
    testing::E57Scan s = cartesian_scan(10, nullptr);
    s.fields[0].xml_attributes = "type=\"ScaledInteger\" minimum=\"abc\" maximum=\"100000\"";
    EXPECT_EQ(rejects(testing::e57_file({s})).code(), StatusCode::kParseError);
    s = cartesian_scan(10, nullptr);
    s.quaternion[0] = s.quaternion[3] = 0;  // a zero rotation quaternion
    EXPECT_EQ(rejects(testing::e57_file({s})).code(), StatusCode::kParseError);
    s.extra_xml = "<unclosed>";
    EXPECT_EQ(rejects(testing::e57_file({s})).code(), StatusCode::kParseError);
    s = cartesian_scan(10, nullptr);
    s.codecs_xml = "<vectorChild type=\"Structure\"/>";
    EXPECT_EQ(rejects(testing::e57_file({s})).code(), StatusCode::kUnsupported);
    s = cartesian_scan(10, nullptr);
    s.fields[4].xml_attributes = "type=\"String\"";
    EXPECT_EQ(rejects(testing::e57_file({s})).code(), StatusCode::kUnsupported);
  }
  {  // header fields that lie
    std::string f = file;
    testing::put_at<uint64_t>(f, 16, uint64_t{1} << 60);  // physical length (page 0's checksum is checked later)
    EXPECT_EQ(rejects(f).code(), StatusCode::kParseError);
    f = file;
    testing::put_at<uint64_t>(f, 40, 4096);
    EXPECT_EQ(rejects(f).code(), StatusCode::kUnsupported);
  }
  truncations_are_clean(file, FileFormat::kE57, file.size());
}

// ------------------------------------------------------------------------------------ merging, sniffing

TEST(ScanFormats, ExtensionsAndNames) {
  EXPECT_EQ(format_from_extension("a.las"), FileFormat::kLas);
  EXPECT_EQ(format_from_extension("a.PCD"), FileFormat::kPcd);
  EXPECT_EQ(format_from_extension("a.ptx"), FileFormat::kPtx);
  EXPECT_EQ(format_from_extension("a.e57"), FileFormat::kE57);
  EXPECT_EQ(file_format_name(FileFormat::kE57), "e57");
  EXPECT_EQ(file_format_name(FileFormat::kLas), "las");
  // No writer for the scanners' formats.
  EXPECT_FALSE(encode_point_cloud(testing::random_cloud(3, 1), FileFormat::kE57).is_ok());
}

TEST(ScanFormats, MergeClouds) {
  std::vector<LoadedCloud> parts(2);
  parts[0].cloud = testing::random_cloud(50, 1, true, true);
  parts[0].cleaning = clean_point_cloud(parts[0].cloud);
  parts[0].has_intensity = true;
  parts[1].cloud = testing::random_cloud(30, 2, false, true);
  parts[1].cloud.positions[4] = parts[0].cloud.positions[7];  // seen by both scans
  parts[1].cleaning = clean_point_cloud(parts[1].cloud);
  parts[1].scans = 2;
  const Vec3 shared = parts[0].cloud.positions[7];
  const LoadedCloud m = merge_clouds(std::move(parts));
  EXPECT_EQ(m.scans, 3);
  EXPECT_EQ(m.cloud.size(), 79u);
  EXPECT_FALSE(m.cloud.has_normals());
  EXPECT_TRUE(m.cloud.has_colors());
  EXPECT_FALSE(m.has_intensity);
  EXPECT_EQ(m.cleaning.points_in, 80);
  EXPECT_EQ(m.cleaning.duplicates_merged, 1);
  EXPECT_EQ(m.cleaning.points_out, 79);
  EXPECT_EQ(std::count(m.cloud.positions.begin(), m.cloud.positions.end(), shared), 1);
  // The second part's two scans, not told apart by its reader, count as its first.
  ASSERT_TRUE(m.cloud.has_scan_index());
  EXPECT_EQ(std::count(m.cloud.scan_index.begin(), m.cloud.scan_index.end(), 0u), 50);
  EXPECT_EQ(std::count(m.cloud.scan_index.begin(), m.cloud.scan_index.end(), 1u), 29);
}

TEST(ScanFormats, StanfordScanSet) {
  const std::string dir = testing::temp_dir() + "/scan_set";
  std::filesystem::create_directories(dir);
  testing::write_text(dir + "/a.xyz", "1 0 0\n0 1 0\n");
  testing::write_text(dir + "/b.xyz", "1 0 0\n0 0 2\n");
  // b turned by 90 degrees about z (q = (0, 0, sin 45, cos 45), w last) and moved by (5, 0, 0).
  const double h = std::sqrt(0.5);
  testing::write_text(dir + "/set.conf", "camera 0 0 0 0 0 0 1\nbmesh a.xyz 0 0 0 0 0 0 1\nbmesh b.xyz 5 0 0 0 0 " +
                                             std::to_string(h) + " " + std::to_string(h) + "\n");
  auto r = read_point_cloud_file(dir + "/set.conf");
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->scans, 2);
  ASSERT_EQ(r->cloud.size(), 4u);
  EXPECT_EQ(r->cloud.scan_index, (std::vector<uint32_t>{0, 0, 1, 1}));
  // p' = R(q)^T p + t: R^T turns (1, 0, 0) to (0, -1, 0).
  EXPECT_LT((r->cloud.positions[2] - Vec3(5, -1, 0)).norm(), 1e-5) << r->cloud.positions[2].transpose();
  EXPECT_LT((r->cloud.positions[3] - Vec3(5, 0, 2)).norm(), 1e-5);
  testing::write_text(dir + "/bad.conf", "bmesh missing.xyz 0 0 0 0 0 0 1\n");
  EXPECT_EQ(read_point_cloud_file(dir + "/bad.conf").status().code(), StatusCode::kNotFound);
  testing::write_text(dir + "/short.conf", "bmesh a.xyz 0 0 0\n");
  EXPECT_EQ(read_point_cloud_file(dir + "/short.conf").status().code(), StatusCode::kParseError);
}

// The bunny's ten range scans posed by bun.conf are the repository's registered, merged cloud.
TEST(ScanFormats, BunnyScansMatchTheRegisteredCloud) {
  const std::string root = std::string(QUADCLOUD_SHARED_DATA) + "/bunny-scans";
  if (!std::filesystem::exists(root + "/scans/bun.conf")) GTEST_SKIP() << root << " is absent";
  auto scans = read_point_cloud_file(root + "/scans/bun.conf");
  ASSERT_TRUE(scans.is_ok()) << scans.status().to_string();
  auto merged = read_point_cloud_file(root + "/derived/bunny_merged.ply");
  ASSERT_TRUE(merged.is_ok()) << merged.status().to_string();
  EXPECT_EQ(scans->scans, 10);
  EXPECT_EQ(scans->cleaning.points_in, merged->cleaning.points_in);
  const BoundingBox a = bounding_box(scans->cloud.positions), b = bounding_box(merged->cloud.positions);
  EXPECT_LT((a.min - b.min).norm(), 1e-6) << a.min.transpose() << " vs " << b.min.transpose();
  EXPECT_LT((a.max - b.max).norm(), 1e-6) << a.max.transpose() << " vs " << b.max.transpose();
}

#ifdef QUADCLOUD_CLI
class ScanFormatsCli : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!std::filesystem::exists(QUADCLOUD_CLI)) GTEST_SKIP() << QUADCLOUD_CLI << " is not built";
    dir_ = testing::temp_dir() + "/scan_cli";
    std::filesystem::create_directories(dir_);
  }
  int run(const std::string& args) {
    const int rc = std::system((std::string(QUADCLOUD_CLI) + " " + args).c_str());
    return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  }
  std::string dir_;
};

TEST_F(ScanFormatsCli, InfoReportsScansAndAttributes) {
  E57Truth truth;
  testing::write_text(dir_ + "/two.e57", testing::e57_file({cartesian_scan(300, &truth), spherical_scan(200, &truth)}));
  ASSERT_EQ(run("info " + dir_ + "/two.e57 >" + dir_ + "/out.json"), 0);
  const std::string json = testing::read_text(dir_ + "/out.json");
  EXPECT_NE(json.find("\"format\":\"e57\""), std::string::npos) << json;
  EXPECT_NE(json.find("\"scans\":2"), std::string::npos) << json;
  EXPECT_NE(json.find("\"intensities\":true"), std::string::npos) << json;
  EXPECT_NE(json.find("\"points\":" + std::to_string(truth.points.size())), std::string::npos) << json;
  // LAZ: exit 3 and the way out on stderr.
  const double scale[3] = {1, 1, 1}, offset[3] = {0, 0, 0};
  std::string laz = testing::las_file(2, 1, las_points(3), scale, offset);
  laz[104] = static_cast<char>(1 | 0x80);
  testing::write_text(dir_ + "/c.laz", laz);
  EXPECT_EQ(run("info " + dir_ + "/c.laz 2>" + dir_ + "/err.txt"), 3);
  EXPECT_NE(testing::read_text(dir_ + "/err.txt").find("laszip"), std::string::npos);
}

// Two overlapping parts of one sphere, in two files, mesh as one closed surface.
TEST_F(ScanFormatsCli, MeshMergesSeveralFiles) {
  PointCloud sphere;
  const int n = 3000;
  for (int i = 0; i < n; ++i) {  // a Fibonacci sphere, radius 1
    const double z = 1 - (2.0 * i + 1) / n, r = std::sqrt(1 - z * z), phi = i * 2.399963229728653;
    sphere.positions.emplace_back(r * std::cos(phi), r * std::sin(phi), z);
  }
  PointCloud a, b;
  for (const Vec3& p : sphere.positions) {
    if (p.z() > -0.2) a.positions.push_back(p);
    if (p.z() < 0.2) b.positions.push_back(p);
  }
  ASSERT_TRUE(write_point_cloud_file(a, dir_ + "/a.xyz").is_ok());
  ASSERT_TRUE(write_point_cloud_file(b, dir_ + "/b.ply").is_ok());
  ASSERT_EQ(run("mesh " + dir_ + "/a.xyz " + dir_ + "/b.ply -o " + dir_ + "/s.obj --faces 300 2>" + dir_ + "/err.txt"), 0)
      << testing::read_text(dir_ + "/err.txt");
  EXPECT_NE(testing::read_text(dir_ + "/err.txt").find("2 scans merged: 3000 points"), std::string::npos)
      << testing::read_text(dir_ + "/err.txt");
  auto mesh = read_mesh_file(dir_ + "/s.obj");
  ASSERT_TRUE(mesh.is_ok()) << mesh.status().to_string();
  // Closed: every edge has two faces (no seam or boundary where the parts overlap).
  std::map<std::pair<int32_t, int32_t>, int> edges;
  for (std::size_t f = 0; f < mesh->face_count(); ++f) {
    const auto face = mesh->face(f);
    for (std::size_t k = 0; k < face.size(); ++k) {
      const int32_t u = face[k], v = face[(k + 1) % face.size()];
      ++edges[{std::min(u, v), std::max(u, v)}];
    }
  }
  int open = 0;
  for (const auto& [e, count] : edges) open += count != 2;
  EXPECT_GT(mesh->face_count(), 100u);
  EXPECT_EQ(open, 0);
  for (const Vec3& v : mesh->vertices) EXPECT_NEAR(v.norm(), 1.0, 0.05);
}
#endif

}  // namespace
}  // namespace quadcloud
