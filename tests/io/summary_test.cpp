// summarize_point_cloud_file() (what `quadcloud info` prints) against the whole-file read and clean:
// the same counts, box and attributes, whether the file streams or not.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <limits>

#include "io/io_test_util.h"
#include "io/scan_fixtures.h"
#include "io/summary_sink.h"
#include "quadcloud/engine/stream.h"

namespace quadcloud {
namespace {

namespace fs = std::filesystem;

void expect_same_as_whole_read(const std::string& path, bool streamed) {
  StatusOr<LoadedCloud> whole = read_point_cloud_file(path);
  ASSERT_TRUE(whole.is_ok()) << whole.status().to_string();
  StatusOr<CloudSummary> s = summarize_point_cloud_file(path);
  ASSERT_TRUE(s.is_ok()) << s.status().to_string();
  EXPECT_EQ(s->streamed, streamed) << path;
  EXPECT_EQ(s->format, whole->format);
  EXPECT_EQ(s->scans, whole->scans);
  EXPECT_EQ(s->normals, whole->cloud.has_normals());
  EXPECT_EQ(s->colors, whole->cloud.has_colors());
  EXPECT_EQ(s->intensities, whole->has_intensity);
  EXPECT_EQ(s->faces_in_file, whole->faces_in_file);
  EXPECT_EQ(s->cleaning.points_in, whole->cleaning.points_in);
  EXPECT_EQ(s->cleaning.non_finite_dropped, whole->cleaning.non_finite_dropped);
  EXPECT_EQ(s->cleaning.duplicates_merged, whole->cleaning.duplicates_merged);
  EXPECT_EQ(s->cleaning.points_out, whole->cleaning.points_out);
  const BoundingBox box = bounding_box(whole->cloud.positions);
  EXPECT_EQ(s->box.min, box.min);
  EXPECT_EQ(s->box.max, box.max);
}

// Random points, some repeated (one with -0 for +0), some NaN or infinite.
PointCloud cloud_with_repeats(int n, uint64_t seed) {
  PointCloud c = testing::random_cloud(n, seed, true, true);
  c.positions[5] = Vec3(0.0, 1.5, 2.5);
  for (int i = 0; i < n / 10; ++i) {
    c.positions.push_back(c.positions[i * 7 % n]);
    c.normals.push_back(c.normals[i]);
    c.colors.push_back(c.colors[i]);
  }
  c.positions.push_back(Vec3(-0.0, 1.5, 2.5));
  c.positions.push_back(Vec3(std::numeric_limits<double>::quiet_NaN(), 1, 2));
  c.positions.push_back(Vec3(1, std::numeric_limits<double>::infinity(), 2));
  for (int k = 0; k < 3; ++k) {
    c.normals.push_back(Vec3(0, 0, 1));
    c.colors.push_back({1, 2, 3});
  }
  return c;
}

class Summary : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = testing::temp_dir(); }
  void TearDown() override { fs::remove_all(dir_); }
  std::string dir_;
};

TEST_F(Summary, PlyBinaryAndAsciiStreamedAsReadWhole) {
  const PointCloud cloud = cloud_with_repeats(3000, 4);
  for (bool binary : {true, false}) {
    WriteOptions options;
    options.binary = binary;
    const std::string path = dir_ + (binary ? "/b.ply" : "/a.ply");
    ASSERT_TRUE(write_point_cloud_file(cloud, path, FileFormat::kPly, options).is_ok());
    expect_same_as_whole_read(path, true);
  }
  StatusOr<CloudSummary> s = summarize_point_cloud_file(dir_ + "/b.ply");
  ASSERT_TRUE(s.is_ok());
  EXPECT_EQ(s->cleaning.non_finite_dropped, 2);
  EXPECT_EQ(s->cleaning.duplicates_merged, 300 + 1);
  EXPECT_TRUE(s->normals);
  EXPECT_TRUE(s->colors);
}

TEST_F(Summary, PtxScansStreamedAsReadWhole) {
  testing::PtxScan scan{3, 4, {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0.5, 0, 0, 1}}, {}};
  for (int i = 0; i < 12; ++i) scan.rows_.push_back({0.1 * i, 0.2 * (i % 3), 1.0, 0.5, 10, 20, 30});
  scan.rows_[4] = {0, 0, 0, 0.5, 0, 0, 0};  // a missing return
  const std::vector<testing::PtxScan> scans = {scan, scan};  // the second repeats the first
  testing::write_text(dir_ + "/s.ptx", testing::ptx_file(scans, true));
  expect_same_as_whole_read(dir_ + "/s.ptx", true);
}

TEST_F(Summary, OtherFormatsAreReadWhole) {
  const PointCloud cloud = cloud_with_repeats(500, 5);
  PointCloud finite;
  for (const Vec3& p : cloud.positions) {
    if (p.allFinite()) finite.positions.push_back(p);
  }
  ASSERT_TRUE(write_point_cloud_file(finite, dir_ + "/c.xyz").is_ok());
  expect_same_as_whole_read(dir_ + "/c.xyz", false);
}

TEST(RepeatSink, CountsOnlyExactlyEqualPoints) {
  // Candidates whose points turn out distinct (what a hash collision looks like) count nothing;
  // equal points, -0 and +0 alike, count every repeat.
  const Vec3 a(1, 2, 3), b(-0.0, 2, 3), c(0.0, 2, 3), d(4, 5, 6);
  std::vector<uint64_t> hashes = {io::SummarySink::hash(a), io::SummarySink::hash(c), io::SummarySink::hash(d)};
  std::sort(hashes.begin(), hashes.end());
  io::RepeatSink sink(hashes);
  const std::vector<Vec3> points = {a, b, d, c, a, Vec3(7, 8, 9), c};
  io::PointBatch batch;
  batch.positions = points;
  ASSERT_TRUE(sink.add(batch).is_ok());
  EXPECT_EQ(sink.duplicates(), 1 + 2);  // a twice; b, c, c are one point
}

}  // namespace
}  // namespace quadcloud
