// Streaming ingest (issue 14): the O(N) cleaning against the sort it replaced, the PLY batch reader
// against the whole-file reader, the reducing sink against a brute-force voxel thinning, and a
// streamed cloud meshed end to end.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <tuple>
#include <sstream>
#include <sys/wait.h>

#include "io/ply.h"
#include "io/point_sink.h"
#include "io/reducing_sink.h"
#include "parallel.h"
#include "quadcloud/engine/io.h"
#include "quadcloud/engine/metrics.h"
#include "quadcloud/engine/quadrangulate.h"
#include "quadcloud/engine/stream.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

std::span<const uint8_t> bytes_of(const std::vector<uint8_t>& v) { return {v.data(), v.size()}; }

// The former cleaning: sort by position then index, keep the first of each run of equal positions.
PointCloud clean_by_sorting(const PointCloud& in) {
  std::vector<uint32_t> order;
  for (uint32_t i = 0; i < in.size(); ++i) {
    if (in.positions[i].allFinite()) order.push_back(i);
  }
  std::sort(order.begin(), order.end(), [&](uint32_t a, uint32_t b) {
    const Vec3 &p = in.positions[a], &q = in.positions[b];
    if (p.x() != q.x()) return p.x() < q.x();
    if (p.y() != q.y()) return p.y() < q.y();
    if (p.z() != q.z()) return p.z() < q.z();
    return a < b;
  });
  std::vector<bool> keep(in.size(), false);
  for (std::size_t k = 0; k < order.size(); ++k) {
    keep[order[k]] = k == 0 || in.positions[order[k]] != in.positions[order[k - 1]];
  }
  PointCloud out;
  for (std::size_t i = 0; i < in.size(); ++i) {
    if (!keep[i]) continue;
    out.positions.push_back(in.positions[i]);
    out.normals.push_back(in.normals[i]);
  }
  return out;
}

TEST(Clean, SameAsSortingWithDuplicatesSignedZerosAndNonFinite) {
  std::mt19937_64 rng(7);
  std::uniform_int_distribution<int> small(-3, 3);  // few distinct values: many exact duplicates
  PointCloud c;
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  for (int i = 0; i < 20000; ++i) {
    Vec3 p(small(rng), small(rng), small(rng) * 0.5);
    if (i % 97 == 0) p.x() = nan;
    if (i % 101 == 0) p.y() = -inf;
    if (i % 13 == 0 && p.z() == 0) p.z() = -0.0;  // -0 equals +0: one point
    if (i % 3 == 0) p += Vec3(1e-9 * i, 0, 0);    // and many distinct ones
    c.positions.push_back(p);
    c.normals.push_back(Vec3(i, 0, 0));  // tells which input point was kept
  }
  const PointCloud expected = clean_by_sorting(c);
  PointCloud got = c;
  const CleaningReport r = clean_point_cloud(got);
  ASSERT_EQ(got.size(), expected.size());
  for (std::size_t i = 0; i < got.size(); ++i) {
    ASSERT_EQ(got.positions[i], expected.positions[i]) << i;
    ASSERT_EQ(got.normals[i], expected.normals[i]) << i;
  }
  EXPECT_EQ(r.points_in, 20000);
  EXPECT_GT(r.non_finite_dropped, 0);
  EXPECT_GT(r.duplicates_merged, 1000);
  EXPECT_EQ(r.points_in - r.non_finite_dropped - r.duplicates_merged, r.points_out);
}

// Past 32k points the cleaning works partition by partition (by hash, on every core): still the
// sort's result, point for point, with duplicates far apart in the file.
TEST(Clean, SameAsSortingAcrossPartitions) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(-1, 1);
  PointCloud c;
  std::vector<Vec3> repeated;
  for (int i = 0; i < 1000; ++i) repeated.emplace_back(u(rng), u(rng), u(rng));
  for (int i = 0; i < 300000; ++i) {
    Vec3 p = i % 5 == 0 ? repeated[rng() % repeated.size()] : Vec3(u(rng), u(rng), u(rng));
    if (i % 1009 == 0) p.z() = std::numeric_limits<double>::quiet_NaN();
    c.positions.push_back(p);
    c.normals.push_back(Vec3(i, 0, 0));
  }
  const PointCloud expected = clean_by_sorting(c);
  PointCloud got = c;
  const CleaningReport r = clean_point_cloud(got);
  ASSERT_EQ(got.size(), expected.size());
  for (std::size_t i = 0; i < got.size(); ++i) {
    ASSERT_EQ(got.positions[i], expected.positions[i]) << i;
    ASSERT_EQ(got.normals[i], expected.normals[i]) << i;
  }
  EXPECT_GT(r.duplicates_merged, 50000);
  EXPECT_EQ(r.non_finite_dropped, 298);
  EXPECT_EQ(r.points_in - r.non_finite_dropped - r.duplicates_merged, r.points_out);
}

TEST(Clean, OnePointRepeatedIsLinear) {
  PointCloud c;
  c.positions.assign(300000, Vec3(1, 2, 3));  // quadratic within a bucket would take minutes
  const CleaningReport r = clean_point_cloud(c);
  EXPECT_EQ(c.size(), 1u);
  EXPECT_EQ(r.duplicates_merged, 299999);
}

// A sink that keeps every batch's size and the points.
class RecordingSink final : public io::PointSink {
 public:
  Status begin(const io::CloudHeader& h) override {
    header = h;
    ++begins;
    return Status::ok();
  }
  Status add(const io::PointBatch& b) override {
    batches.push_back(b.positions.size());
    positions.insert(positions.end(), b.positions.begin(), b.positions.end());
    normals.insert(normals.end(), b.normals.begin(), b.normals.end());
    colors.insert(colors.end(), b.colors.begin(), b.colors.end());
    return Status::ok();
  }
  io::CloudHeader header;
  int begins = 0;
  std::vector<std::size_t> batches;
  std::vector<Vec3> positions, normals;
  std::vector<std::array<uint8_t, 3>> colors;
};

PointCloud random_cloud(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-10.0, 10.0);
  PointCloud c;
  for (int i = 0; i < n; ++i) {
    c.positions.emplace_back(u(rng), u(rng), u(rng));
    c.normals.push_back(Vec3(u(rng), u(rng), u(rng)).normalized());
    c.colors.push_back({static_cast<uint8_t>(rng()), static_cast<uint8_t>(rng()), static_cast<uint8_t>(rng())});
  }
  return c;
}

class PlyStream : public ::testing::TestWithParam<std::tuple<bool, bool>> {};

TEST_P(PlyStream, BatchesGiveWhatTheWholeFileReaderGives) {
  const auto [binary, float64] = GetParam();
  const int n = binary ? 150000 : 70000;  // more than two batches of 65536 (one ascii)
  const PointCloud cloud = random_cloud(n, 3);
  const std::vector<uint8_t> file = io::write_ply_cloud(cloud, binary, float64);
  StatusOr<io::ParsedGeometry> whole = io::read_ply(bytes_of(file), ReadLimits{}, false);
  ASSERT_TRUE(whole.is_ok()) << whole.status().to_string();
  RecordingSink sink;
  std::vector<std::size_t> offsets;
  StatusOr<int64_t> faces = io::stream_ply(bytes_of(file), ReadLimits{}, sink, [&](std::size_t offset) {
    offsets.push_back(offset);
    return Status::ok();
  });
  ASSERT_TRUE(faces.is_ok()) << faces.status().to_string();
  EXPECT_EQ(*faces, 0);
  EXPECT_EQ(sink.begins, 1);
  EXPECT_EQ(sink.header.declared_points, n);
  EXPECT_TRUE(sink.header.has_normals);
  EXPECT_TRUE(sink.header.has_colors);
  EXPECT_GE(sink.batches.size(), 2u);
  for (std::size_t b : sink.batches) EXPECT_LE(b, 65536u);
  ASSERT_EQ(sink.positions.size(), whole->cloud.positions.size());
  EXPECT_TRUE(sink.positions == whole->cloud.positions);
  EXPECT_TRUE(sink.normals == whole->cloud.normals);
  EXPECT_TRUE(sink.colors == whole->cloud.colors);
  ASSERT_FALSE(offsets.empty());
  EXPECT_TRUE(std::is_sorted(offsets.begin(), offsets.end()));
  EXPECT_LE(offsets.back(), file.size());
  EXPECT_GE(offsets.back() + 1, file.size());  // ascii: all but the last newline
  // The values are the file's: doubles exactly, floats as floats.
  for (int i = 0; i < n; i += 997) {
    if (binary && float64) EXPECT_EQ(sink.positions[i], cloud.positions[i]);
    else EXPECT_NEAR((sink.positions[i] - cloud.positions[i]).norm(), 0.0, 1e-5);
  }
}

INSTANTIATE_TEST_SUITE_P(Encodings, PlyStream,
                         ::testing::Values(std::make_tuple(true, false), std::make_tuple(true, true),
                                           std::make_tuple(false, false)));

// Big-endian records with mixed types, once of fixed size (the fast path) and once with a list
// property in the vertex (value by value): both decode to the same points.
TEST(PlyStream, FixedAndVariableRecordsDecodeAlike) {
  auto be = [](std::string& out, const void* v, int size) {
    const auto* b = static_cast<const uint8_t*>(v);
    for (int i = size - 1; i >= 0; --i) out.push_back(static_cast<char>(b[i]));
  };
  std::string fixed = "ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty short id\nproperty float x\n"
                      "property double y\nproperty int z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
                      "end_header\n";
  std::string listed = "ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty short id\nproperty float x\n"
                       "property double y\nproperty int z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
                       "property list uchar int extra\nend_header\n";
  for (int i = 0; i < 3; ++i) {
    std::string rec;
    const int16_t id = static_cast<int16_t>(i);
    const float x = 1.5f * i;
    const double y = -0.25 * i;
    const int32_t z = 1000 * i - 7;
    be(rec, &id, 2);
    be(rec, &x, 4);
    be(rec, &y, 8);
    be(rec, &z, 4);
    rec += static_cast<char>(10 * i);
    rec += static_cast<char>(20 * i);
    rec += static_cast<char>(30 * i);
    fixed += rec;
    listed += rec;
    listed += static_cast<char>(1);
    const int32_t extra = 99;
    be(listed, &extra, 4);
  }
  std::vector<uint8_t> a(fixed.begin(), fixed.end()), b(listed.begin(), listed.end());
  StatusOr<io::ParsedGeometry> ra = io::read_ply(bytes_of(a), ReadLimits{}, false);
  StatusOr<io::ParsedGeometry> rb = io::read_ply(bytes_of(b), ReadLimits{}, false);
  ASSERT_TRUE(ra.is_ok() && rb.is_ok());
  EXPECT_TRUE(ra->cloud.positions == rb->cloud.positions);
  EXPECT_TRUE(ra->cloud.colors == rb->cloud.colors);
  EXPECT_EQ(ra->cloud.positions[2], Vec3(3.0, -0.5, 1993));
  EXPECT_EQ(ra->cloud.colors[2], (std::array<uint8_t, 3>{20, 40, 60}));
}

TEST(PlyStream, TruncatedAndMalformedFilesAreErrors) {
  const PointCloud cloud = random_cloud(100000, 4);
  std::vector<uint8_t> file = io::write_ply_cloud(cloud, true, false);
  file.resize(file.size() - 5);
  RecordingSink sink;
  StatusOr<int64_t> r = io::stream_ply(bytes_of(file), ReadLimits{}, sink);
  EXPECT_EQ(r.status().code(), StatusCode::kParseError);
  EXPECT_TRUE(sink.positions.empty());  // the sizes are checked before any batch
  std::vector<uint8_t> ascii = io::write_ply_cloud(cloud, false, false);
  ascii.resize(ascii.size() / 2);
  RecordingSink sink2;
  EXPECT_EQ(io::stream_ply(bytes_of(ascii), ReadLimits{}, sink2).status().code(), StatusCode::kParseError);
  const std::string junk = "ply\nformat binary_little_endian 1.0\nelement vertex 99999999999\nproperty float x\nend_header\n";
  std::vector<uint8_t> j(junk.begin(), junk.end());
  RecordingSink sink3;
  EXPECT_EQ(io::stream_ply(bytes_of(j), ReadLimits{}, sink3).status().code(), StatusCode::kParseError);
  // A sink's error stops the read and comes back unchanged.
  class Refuse final : public io::PointSink {
    Status begin(const io::CloudHeader&) override { return Status::ok(); }
    Status add(const io::PointBatch&) override { return Status(StatusCode::kCancelled, "test", "stop"); }
  } refuse;
  std::vector<uint8_t> whole = io::write_ply_cloud(cloud, true, false);
  EXPECT_EQ(io::stream_ply(bytes_of(whole), ReadLimits{}, refuse).status().code(), StatusCode::kCancelled);
}

// Brute force: of each voxel of edge `cell` the first point in order.
std::vector<Vec3> voxel_thinning(const std::vector<Vec3>& points, double cell) {
  std::map<std::tuple<int64_t, int64_t, int64_t>, bool> seen;
  std::vector<Vec3> out;
  for (const Vec3& p : points) {
    if (!p.allFinite()) continue;
    const auto key = std::make_tuple(static_cast<int64_t>(std::floor(p.x() / cell)),
                                     static_cast<int64_t>(std::floor(p.y() / cell)),
                                     static_cast<int64_t>(std::floor(p.z() / cell)));
    if (seen.emplace(key, true).second) out.push_back(p);
  }
  return out;
}

io::ReducingSink reduce(const PointCloud& cloud, std::size_t batch, int64_t max_points, double min_cell) {
  io::ReduceOptions o;
  o.max_points = max_points;
  o.min_cell = min_cell;
  o.probes = 500;
  o.seed = 11;
  io::ReducingSink sink(o);
  EXPECT_TRUE(sink.begin(io::CloudHeader{}).is_ok());
  for (std::size_t first = 0; first < cloud.size(); first += batch) {
    io::PointBatch b;
    const std::size_t count = std::min(batch, cloud.size() - first);
    b.positions = std::span<const Vec3>(cloud.positions.data() + first, count);
    b.normals = std::span<const Vec3>(cloud.normals.data() + first, count);
    EXPECT_TRUE(sink.add(b).is_ok());
  }
  return sink;
}

TEST(ReducingSink, IsTheVoxelThinningAtTheFinalEdgeWhateverTheBatches) {
  PointCloud cloud = testing::sample_sphere(60000, 1.0, 5);
  cloud.positions[10] = Vec3(std::numeric_limits<double>::quiet_NaN(), 0, 0);
  cloud.positions[20] = cloud.positions[30];  // an exact duplicate
  io::ReducingSink a = reduce(cloud, 65536, 5000, 1.0 / 1024);
  io::ReducingSink b = reduce(cloud, 777, 5000, 1.0 / 1024);
  EXPECT_EQ(a.points_read(), 60000);
  EXPECT_EQ(a.non_finite(), 1);
  EXPECT_EQ(a.cell(), b.cell());
  EXPECT_GT(a.cell(), 1.0 / 1024);  // coarsened to fit the budget
  const double cell = a.cell();
  std::vector<Vec3> finite;
  for (const Vec3& p : cloud.positions) {
    if (p.allFinite()) finite.push_back(p);
  }
  BoundingBox box = bounding_box(finite);
  EXPECT_EQ(a.box().min, box.min);
  EXPECT_EQ(a.box().max, box.max);
  const std::vector<Vec3> probes_a = a.take_probes(), probes_b = b.take_probes();
  EXPECT_EQ(probes_a.size(), 500u);
  EXPECT_TRUE(probes_a == probes_b);  // the same draw whatever the batches
  const PointCloud ka = a.take(), kb = b.take();
  const std::vector<Vec3> want = voxel_thinning(cloud.positions, cell);
  EXPECT_LE(ka.size(), 5000u);
  EXPECT_GT(ka.size(), 5000u / 8);  // and the edge is the smallest that fits: half of it does not
  EXPECT_GT(voxel_thinning(cloud.positions, cell / 2).size(), 5000u);
  EXPECT_TRUE(ka.positions == want);
  EXPECT_TRUE(kb.positions == want);
  ASSERT_EQ(ka.normals.size(), ka.size());
  // Each kept point carries its own normal.
  for (std::size_t i = 0; i < ka.size(); i += 101) EXPECT_NEAR((ka.normals[i] - ka.positions[i]).norm(), 0.0, 1e-9);
  // Every probe is an input point.
  for (std::size_t i = 0; i < probes_a.size(); i += 50) {
    EXPECT_NE(std::find(finite.begin(), finite.end(), probes_a[i]), finite.end());
  }
}

TEST(ReducingSink, KeepsTheSamePointsOnOneThreadAndTwoAndAfterAFarPoint) {
  // The voxels are keyed on every core and inserted in file order: the kept points must be those of
  // one insert after another, at any number of threads. Repeated points across batches, then a
  // point far out that makes the grid coarsen in the middle of a batch.
  PointCloud cloud = testing::sample_sphere(50000, 1.0, 9);
  for (std::size_t i = 0; i < 20000; ++i) {
    cloud.positions.push_back(cloud.positions[(i * 7919) % 50000] * (1 + 1e-9));
    cloud.normals.push_back(cloud.normals[(i * 7919) % 50000]);
  }
  for (const int threads : {1, 2}) {
    ScopedWorkerLimit limit(threads);
    io::ReducingSink fine = reduce(cloud, 4096, 1 << 20, 0);
    const double cell = fine.cell();
    const PointCloud kept = fine.take();
    EXPECT_GT(kept.size(), 40000u);
    EXPECT_TRUE(kept.positions == voxel_thinning(cloud.positions, cell)) << threads << " threads";
  }
  PointCloud far = cloud;
  far.positions[60000] = Vec3(1e15, 0, 0);
  for (const int threads : {1, 2}) {
    ScopedWorkerLimit limit(threads);
    io::ReducingSink sink = reduce(far, 4096, 1 << 20, 0);
    const double cell = sink.cell();
    EXPECT_GE(cell, 1e15 / 4e18);
    EXPECT_TRUE(sink.take().positions == voxel_thinning(far.positions, cell)) << threads << " threads";
  }
}

TEST(StreamFile, SphereStreamedAndThinnedMeshesClosed) {
  const std::string path = ::testing::TempDir() + "/stream_sphere_" + std::to_string(::getpid()) + ".ply";
  const PointCloud cloud = testing::sample_sphere(200000, 1.0, 9);
  PointCloud no_normals;
  no_normals.positions = cloud.positions;
  WriteOptions w;
  w.ply_float64 = false;
  ASSERT_TRUE(write_point_cloud_file(no_normals, path, FileFormat::kUnknown, w).is_ok());
  StatusOr<int64_t> estimate = estimate_point_count(path);
  ASSERT_TRUE(estimate.is_ok());
  EXPECT_EQ(*estimate, 200000);
  StreamOptions options;
  options.max_points = 40000;
  int64_t last = 0, total = 0;
  StatusOr<StreamedCloud> s = stream_point_cloud_file(path, options, [&](int64_t done, int64_t all) {
    EXPECT_GE(done, last);
    last = done;
    total = all;
    return Status::ok();
  });
  ASSERT_TRUE(s.is_ok()) << s.status().to_string();
  EXPECT_EQ(last, total);
  EXPECT_EQ(total, static_cast<int64_t>(std::filesystem::file_size(path)));
  EXPECT_EQ(s->summary.points, 200000);
  EXPECT_EQ(s->cleaning.points_in, 200000);
  EXPECT_LE(s->cloud.size(), 40000u);
  EXPECT_GT(s->cloud.size(), 5000u);
  EXPECT_EQ(s->summary.probes.size(), 50000u);
  EXPECT_EQ(s->format, FileFormat::kPly);
  QuadrangulateOptions q;
  q.target_faces = 600;
  StatusOr<QuadrangulateResult> r = quadrangulate(s->cloud, q, nullptr, &s->summary);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  const MeshMetrics& m = r->diagnostics.quad_metrics;
  EXPECT_EQ(m.topology.euler, 2);
  EXPECT_EQ(m.topology.boundary_loops, 0);
  EXPECT_EQ(m.topology.components, 1);
  ASSERT_TRUE(m.points_to_mesh_rms.has_value());
  EXPECT_LT(*m.points_to_mesh_rms, 0.01);  // of the diagonal, from the reservoir's probes
  ASSERT_TRUE(m.mesh_to_points_rms.has_value());
  EXPECT_LT(*m.mesh_to_points_rms, 0.02);
  // Cancelled through the progress callback: the read stops with that status.
  StatusOr<StreamedCloud> stopped = stream_point_cloud_file(path, options, [](int64_t, int64_t) {
    return Status(StatusCode::kCancelled, "read", "cancelled");
  });
  EXPECT_EQ(stopped.status().code(), StatusCode::kCancelled);
  std::filesystem::remove(path);
  EXPECT_EQ(stream_point_cloud_file(path).status().code(), StatusCode::kNotFound);
}

#ifdef QUADCLOUD_CLI
// `quadcloud mesh --stream always`: read through the reducing sink, meshed, the counts reported.
TEST(StreamCli, MeshStreamsAndReportsTheCounts) {
  if (!std::filesystem::exists(QUADCLOUD_CLI)) GTEST_SKIP() << QUADCLOUD_CLI << " is not built";
  const std::string dir = ::testing::TempDir() + "/stream_cli_" + std::to_string(::getpid());
  std::filesystem::create_directories(dir);
  PointCloud cloud;
  cloud.positions = testing::sample_torus(60000, 1.0, 0.4, 3).positions;
  ASSERT_TRUE(write_point_cloud_file(cloud, dir + "/t.ply").is_ok());
  const std::string command = std::string(QUADCLOUD_CLI) + " mesh " + dir + "/t.ply -o " + dir +
                              "/q.obj --stream always --max-points 20000 --faces 400 -q --diagnostics " + dir +
                              "/d.json 2>" + dir + "/err.txt";
  const int status = std::system(command.c_str());
  ASSERT_TRUE(WIFEXITED(status));
  ASSERT_EQ(WEXITSTATUS(status), 0) << command;
  std::ifstream f(dir + "/d.json");
  std::stringstream text;
  text << f.rdbuf();
  const std::string json = text.str();
  EXPECT_NE(json.find("\"stream_points_read\": 60000"), std::string::npos) << json.substr(0, 400);
  EXPECT_NE(json.find("\"stream_points_kept\""), std::string::npos);
  StatusOr<Mesh> mesh = read_mesh_file(dir + "/q.obj");
  ASSERT_TRUE(mesh.is_ok());
  const TopologyReport t = compute_topology(*mesh);
  EXPECT_EQ(t.euler, 0);  // a torus
  EXPECT_EQ(t.boundary_loops, 0);
  std::filesystem::remove_all(dir);
}
#endif

}  // namespace
}  // namespace quadcloud
