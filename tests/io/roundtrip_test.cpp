// Every writer through every reader: bit-exact where the format allows it.
//
// PLY (binary: float64 coordinates and normals; ascii: %.17g), OBJ and XYZ (%.17g) and lossless
// Draco (float64, sequential) keep every coordinate bit for bit. Quantized Draco keeps positions
// within half a quantization step and reorders points (kd-tree); quad meshes keep their quads
// through `added_edges`.
#include "quadcloud/engine/io.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "io/io_test_util.h"

namespace quadcloud {
namespace {

using testing::as_bytes;

WriteOptions lossless() {
  WriteOptions options;
  options.draco_position_bits = 0;
  return options;
}

struct CloudCase {
  const char* name;
  FileFormat format;
  bool binary;
  int draco_bits;
  bool keeps_normals;
  bool keeps_colors;
};

class CloudRoundTrip : public ::testing::TestWithParam<CloudCase> {};

TEST_P(CloudRoundTrip, BitExact) {
  const CloudCase& c = GetParam();
  const PointCloud cloud = testing::random_cloud(500, 7);
  WriteOptions options;
  options.binary = c.binary;
  options.draco_position_bits = c.draco_bits;
  StatusOr<std::vector<uint8_t>> bytes = encode_point_cloud(cloud, c.format, options);
  ASSERT_TRUE(bytes.is_ok()) << bytes.status().to_string();
  StatusOr<LoadedCloud> back = read_point_cloud(*bytes, c.format);
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_EQ(back->format, c.format);
  ASSERT_EQ(back->cloud.size(), cloud.size());
  EXPECT_EQ(back->cleaning.points_in, 500);
  EXPECT_EQ(back->cleaning.points_out, 500);
  EXPECT_EQ(back->cloud.has_normals(), c.keeps_normals);
  EXPECT_EQ(back->cloud.has_colors(), c.keeps_colors);
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    ASSERT_EQ(back->cloud.positions[i], cloud.positions[i]) << "point " << i;
    if (c.keeps_normals) {
      ASSERT_EQ(back->cloud.normals[i], cloud.normals[i]) << "normal " << i;
    }
    if (c.keeps_colors) {
      ASSERT_EQ(back->cloud.colors[i], cloud.colors[i]) << "colour " << i;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(
    Formats, CloudRoundTrip,
    ::testing::Values(CloudCase{"ply_binary", FileFormat::kPly, true, 0, true, true},
                      CloudCase{"ply_ascii", FileFormat::kPly, false, 0, true, true},
                      CloudCase{"obj", FileFormat::kObj, true, 0, true, true},
                      CloudCase{"xyz", FileFormat::kXyz, true, 0, true, false},
                      CloudCase{"draco_lossless", FileFormat::kDraco, true, 0, true, true}),
    [](const ::testing::TestParamInfo<CloudCase>& info) { return std::string(info.param.name); });

TEST(CloudRoundTrip, ExtremeValuesSurviveBinaryAndAsciiPly) {
  PointCloud cloud;
  const double tiny = std::numeric_limits<double>::denorm_min();
  cloud.positions = {Vec3(-0.0, 1e308, -1e308), Vec3(tiny, -tiny, 0.1), Vec3(1.0 / 3.0, 2e-300, 123456789.123456789)};
  for (bool binary : {true, false}) {
    WriteOptions options;
    options.binary = binary;
    auto bytes = encode_point_cloud(cloud, FileFormat::kPly, options);
    ASSERT_TRUE(bytes.is_ok());
    auto back = read_mesh(*bytes);  // read_mesh does not clean: compare raw
    ASSERT_TRUE(back.is_ok()) << back.status().to_string();
    ASSERT_EQ(back->vertices.size(), 3u);
    for (int i = 0; i < 3; ++i) {
      for (int a = 0; a < 3; ++a) {
        EXPECT_EQ(std::signbit(back->vertices[i][a]), std::signbit(cloud.positions[i][a]));
        EXPECT_EQ(back->vertices[i][a], cloud.positions[i][a]) << (binary ? "binary" : "ascii");
      }
    }
  }
}

TEST(CloudRoundTrip, QuantizedDracoIsCloseAndComplete) {
  const PointCloud cloud = testing::random_cloud(2000, 11);
  WriteOptions options;
  options.draco_position_bits = 14;
  auto bytes = encode_point_cloud(cloud, FileFormat::kDraco, options);
  ASSERT_TRUE(bytes.is_ok()) << bytes.status().to_string();
  auto exact = encode_point_cloud(cloud, FileFormat::kDraco, lossless());
  ASSERT_TRUE(exact.is_ok());
  EXPECT_LT(bytes->size(), exact->size() / 3);
  auto back = read_point_cloud(*bytes);
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  ASSERT_EQ(back->cloud.size(), cloud.size());
  EXPECT_TRUE(back->cloud.has_normals());
  EXPECT_TRUE(back->cloud.has_colors());
  // The kd-tree reorders points: match each decoded point to its nearest original.
  const double step = 20.0 / (1 << 14);
  for (std::size_t i = 0; i < back->cloud.size(); i += 7) {
    double best = std::numeric_limits<double>::infinity();
    for (const Vec3& p : cloud.positions) best = std::min(best, (p - back->cloud.positions[i]).cwiseAbs().maxCoeff());
    ASSERT_LE(best, step) << "decoded point " << i;
  }
}

struct MeshCase {
  const char* name;
  FileFormat format;
  bool binary;
};

class MeshRoundTrip : public ::testing::TestWithParam<MeshCase> {};

TEST_P(MeshRoundTrip, PolygonsExact) {
  const Mesh mesh = testing::mixed_mesh();
  WriteOptions options;
  options.binary = GetParam().binary;
  auto bytes = encode_mesh(mesh, GetParam().format, options);
  ASSERT_TRUE(bytes.is_ok()) << bytes.status().to_string();
  auto back = read_mesh(*bytes, GetParam().format);
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_EQ(back->vertices, mesh.vertices);
  EXPECT_EQ(back->face_offsets, mesh.face_offsets);
  EXPECT_EQ(back->face_indices, mesh.face_indices);
  // As a point cloud the mesh gives its vertices and reports its faces.
  auto cloud = read_point_cloud(*bytes, GetParam().format);
  ASSERT_TRUE(cloud.is_ok()) << cloud.status().to_string();
  EXPECT_EQ(cloud->cloud.size(), mesh.vertex_count());
  EXPECT_EQ(cloud->faces_in_file, static_cast<int64_t>(mesh.face_count()));
}

INSTANTIATE_TEST_SUITE_P(Formats, MeshRoundTrip,
                         ::testing::Values(MeshCase{"ply_binary", FileFormat::kPly, true},
                                           MeshCase{"ply_ascii", FileFormat::kPly, false},
                                           MeshCase{"obj", FileFormat::kObj, true}),
                         [](const ::testing::TestParamInfo<MeshCase>& info) { return std::string(info.param.name); });

TEST(MeshRoundTrip, DracoLosslessKeepsEveryPolygon) {
  const Mesh mesh = testing::mixed_mesh();
  auto bytes = encode_mesh(mesh, FileFormat::kDraco, lossless());
  ASSERT_TRUE(bytes.is_ok()) << bytes.status().to_string();
  auto back = read_mesh(*bytes);
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_EQ(back->vertex_count(), mesh.vertex_count());
  EXPECT_EQ(testing::count_faces_of_size(*back, 4), testing::count_faces_of_size(mesh, 4));
  EXPECT_EQ(testing::count_faces_of_size(*back, 3), 2);
  EXPECT_EQ(testing::count_faces_of_size(*back, 5), 1);
  // Same polygons, corner order and orientation kept (up to rotation), whatever Draco's ordering.
  EXPECT_EQ(testing::canonical_faces(*back), testing::canonical_faces(mesh));
}

TEST(MeshRoundTrip, DracoQuantizedKeepsQuadsOnALargerMesh) {
  const int n = 40;
  Mesh mesh;
  for (int j = 0; j <= n; ++j) {
    for (int i = 0; i <= n; ++i) mesh.vertices.emplace_back(i, j, std::sin(0.3 * i) * std::cos(0.2 * j));
  }
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      const int a = j * (n + 1) + i;
      mesh.add_face({a, a + 1, a + n + 2, a + n + 1});
    }
  }
  for (int speed : {0, 5, 10}) {
    WriteOptions options;
    options.draco_speed = speed;
    auto bytes = encode_mesh(mesh, FileFormat::kDraco, options);
    ASSERT_TRUE(bytes.is_ok()) << bytes.status().to_string();
    auto back = read_mesh(*bytes);
    ASSERT_TRUE(back.is_ok()) << back.status().to_string();
    EXPECT_EQ(back->face_count(), mesh.face_count()) << "speed " << speed;
    EXPECT_EQ(testing::count_faces_of_size(*back, 4), n * n) << "speed " << speed;
    EXPECT_EQ(back->vertex_count(), mesh.vertex_count());
  }
}

TEST(MeshRoundTrip, TriangleMeshThroughDracoHasNoAddedEdges) {
  Mesh mesh;
  mesh.vertices = {Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(0, 1, 0), Vec3(1, 1, 0)};
  mesh.add_face({0, 1, 3});
  mesh.add_face({0, 3, 2});
  auto bytes = encode_mesh(mesh, FileFormat::kDraco, lossless());
  ASSERT_TRUE(bytes.is_ok());
  auto back = read_mesh(*bytes);
  ASSERT_TRUE(back.is_ok());
  EXPECT_EQ(testing::count_faces_of_size(*back, 3), 2);  // triangles stay triangles
  EXPECT_EQ(testing::canonical_faces(*back), testing::canonical_faces(mesh));
}

TEST(FileRoundTrip, WritesAtomicallyAndReadsByExtension) {
  const std::string dir = testing::temp_dir();
  const PointCloud cloud = testing::random_cloud(50, 3, true, false);
  for (const char* ext : {".ply", ".obj", ".xyz", ".drc"}) {
    const std::string path = dir + "/cloud" + ext;
    WriteOptions options;
    options.draco_position_bits = 0;
    ASSERT_TRUE(write_point_cloud_file(cloud, path, FileFormat::kUnknown, options).is_ok()) << ext;
    auto back = read_point_cloud_file(path);
    ASSERT_TRUE(back.is_ok()) << ext << ": " << back.status().to_string();
    EXPECT_EQ(back->format, format_from_extension(path));
    EXPECT_EQ(back->cloud.positions, cloud.positions) << ext;
  }
  const Mesh mesh = testing::mixed_mesh();
  ASSERT_TRUE(write_mesh_file(mesh, dir + "/mesh.obj").is_ok());
  auto back = read_mesh_file(dir + "/mesh.obj");
  ASSERT_TRUE(back.is_ok());
  EXPECT_EQ(back->face_indices, mesh.face_indices);
  // No temporary file is left behind.
  int entries = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    EXPECT_EQ(e.path().string().find(".tmp-"), std::string::npos) << e.path();
    ++entries;
  }
  EXPECT_EQ(entries, 5);
  EXPECT_EQ(write_mesh_file(mesh, dir + "/mesh.unknown").code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(write_mesh_file(mesh, dir + "/no/such/dir/mesh.ply").code(), StatusCode::kIoError);
  EXPECT_EQ(read_point_cloud_file(dir + "/missing.ply").status().code(), StatusCode::kNotFound);
  std::filesystem::remove_all(dir);
}

TEST(Formats, SniffAndExtension) {
  EXPECT_EQ(sniff_format(as_bytes("ply\nformat ascii 1.0\n")), FileFormat::kPly);
  EXPECT_EQ(sniff_format(as_bytes("ply\r\nformat ascii 1.0\n")), FileFormat::kPly);
  EXPECT_EQ(sniff_format(as_bytes("DRACO\x02\x02")), FileFormat::kDraco);
  EXPECT_EQ(sniff_format(as_bytes("plyx")), FileFormat::kUnknown);
  EXPECT_EQ(sniff_format(as_bytes("")), FileFormat::kUnknown);
  EXPECT_EQ(format_from_extension("a/b.PLY"), FileFormat::kPly);
  EXPECT_EQ(format_from_extension("x.drc"), FileFormat::kDraco);
  EXPECT_EQ(format_from_extension("x.Obj"), FileFormat::kObj);
  EXPECT_EQ(format_from_extension("x.pts"), FileFormat::kXyz);
  EXPECT_EQ(format_from_extension("x.stl"), FileFormat::kUnknown);
  EXPECT_EQ(file_format_name(FileFormat::kDraco), "draco");
}

}  // namespace
}  // namespace quadcloud
