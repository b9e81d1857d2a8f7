// Interoperability with tools nobody here wrote (Debian's draco_encoder and draco_decoder), the
// Draco files of ../shared/data, and the `quadcloud info` command line. Each test that needs a
// tool or the shared data skips with a message when it is absent.
#include "quadcloud/engine/io.h"

#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cstdio>
#include <filesystem>
#include <limits>

#include "io/io_test_util.h"

namespace quadcloud {
namespace {

namespace fs = std::filesystem;

int run(const std::string& command) {
  const int status = std::system(command.c_str());
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

class Interop : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = testing::temp_dir(); }
  void TearDown() override { fs::remove_all(dir_); }
  std::string dir_;
};

TEST_F(Interop, DracoEncoderPointCloudDecodesHere) {
  if (!testing::have_program("draco_encoder")) GTEST_SKIP() << "draco_encoder not installed (apt-get install draco)";
  const PointCloud cloud = testing::random_cloud(1000, 17, true, false);
  // float32 PLY, the common scanner output; draco_encoder quantizes positions to 11 bits by default.
  WriteOptions options;
  options.ply_float64 = false;  // draco_encoder reads float32 or int32 x/y/z only
  ASSERT_TRUE(write_point_cloud_file(cloud, dir_ + "/in.ply", FileFormat::kPly, options).is_ok());
  ASSERT_EQ(run("draco_encoder -point_cloud -i " + dir_ + "/in.ply -o " + dir_ + "/out.drc -qp 16 >/dev/null 2>&1"), 0);
  auto back = read_point_cloud_file(dir_ + "/out.drc");
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_EQ(back->format, FileFormat::kDraco);
  EXPECT_EQ(back->cleaning.points_in, 1000);
  EXPECT_TRUE(back->cloud.has_normals());
  // Every decoded point is within a quantization step of an original one.
  const double step = 20.0 / (1 << 16) * 1.01;
  for (const Vec3& q : back->cloud.positions) {
    double best = std::numeric_limits<double>::infinity();
    for (const Vec3& p : cloud.positions) best = std::min(best, (p - q).cwiseAbs().maxCoeff());
    ASSERT_LE(best, step);
  }
}

TEST_F(Interop, QuadMeshEncodedHereDecodesWithDracoDecoder) {
  if (!testing::have_program("draco_decoder")) GTEST_SKIP() << "draco_decoder not installed (apt-get install draco)";
  const Mesh mesh = testing::mixed_mesh();
  ASSERT_TRUE(write_mesh_file(mesh, dir_ + "/quads.drc").is_ok());
  ASSERT_EQ(run("draco_decoder -i " + dir_ + "/quads.drc -o " + dir_ + "/quads.obj >/dev/null 2>&1"), 0);
  // draco_decoder writes polygons restored from added_edges; read its OBJ back.
  auto back = read_mesh_file(dir_ + "/quads.obj");
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_EQ(back->face_count(), mesh.face_count());
  EXPECT_EQ(testing::count_faces_of_size(*back, 4), testing::count_faces_of_size(mesh, 4));
  EXPECT_EQ(testing::count_faces_of_size(*back, 5), 1);
  EXPECT_EQ(testing::count_faces_of_size(*back, 3), 2);
}

TEST_F(Interop, DracoDecoderAgreesOnALargeQuadGrid) {
  if (!testing::have_program("draco_decoder")) GTEST_SKIP() << "draco_decoder not installed (apt-get install draco)";
  Mesh mesh;
  const int n = 30;
  for (int j = 0; j <= n; ++j) {
    for (int i = 0; i <= n; ++i) mesh.vertices.emplace_back(i * 0.1, j * 0.1, 0.05 * ((i * j) % 3));
  }
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      const int a = j * (n + 1) + i;
      mesh.add_face({a, a + 1, a + n + 2, a + n + 1});
    }
  }
  ASSERT_TRUE(write_mesh_file(mesh, dir_ + "/grid.drc").is_ok());
  ASSERT_EQ(run("draco_decoder -i " + dir_ + "/grid.drc -o " + dir_ + "/grid.obj >/dev/null 2>&1"), 0);
  auto theirs = read_mesh_file(dir_ + "/grid.obj");
  auto ours = read_mesh_file(dir_ + "/grid.drc");
  ASSERT_TRUE(theirs.is_ok() && ours.is_ok());
  EXPECT_EQ(testing::count_faces_of_size(*theirs, 4), n * n);
  EXPECT_EQ(testing::count_faces_of_size(*ours, 4), n * n);
}

TEST_F(Interop, PolygonsFromDracoEncoderComeBackHere) {
  if (!testing::have_program("draco_encoder")) GTEST_SKIP() << "draco_encoder not installed (apt-get install draco)";
  // Google's encoder writes the added_edges attribute itself with -preserve_polygons.
  const Mesh mesh = testing::mixed_mesh();
  ASSERT_TRUE(write_mesh_file(mesh, dir_ + "/in.obj").is_ok());
  ASSERT_EQ(run("draco_encoder -preserve_polygons -i " + dir_ + "/in.obj -o " + dir_ + "/out.drc >/dev/null 2>&1"), 0);
  auto back = read_mesh_file(dir_ + "/out.drc");
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  EXPECT_EQ(back->vertex_count(), mesh.vertex_count());
  EXPECT_EQ(back->face_count(), mesh.face_count());
  EXPECT_EQ(testing::count_faces_of_size(*back, 4), testing::count_faces_of_size(mesh, 4));
  EXPECT_EQ(testing::count_faces_of_size(*back, 5), 1);
}

// Every .drc in ../shared/data reads (bitstreams 1.1, 2.2, 2.3; sequential, kd-tree, Edgebreaker).
TEST(SharedData, EveryDracoFileReads) {
  const fs::path root = QUADCLOUD_SHARED_DATA;
  if (!fs::exists(root)) GTEST_SKIP() << root << " is absent";
  int files = 0;
  for (const auto& entry : fs::recursive_directory_iterator(root)) {
    if (entry.path().extension() != ".drc") continue;
    ++files;
    auto cloud = read_point_cloud_file(entry.path().string());
    ASSERT_TRUE(cloud.is_ok()) << entry.path() << ": " << cloud.status().to_string();
    EXPECT_GT(cloud->cloud.size(), 0u) << entry.path();
    EXPECT_EQ(cloud->format, FileFormat::kDraco);
    auto mesh = read_mesh_file(entry.path().string());
    ASSERT_TRUE(mesh.is_ok()) << entry.path() << ": " << mesh.status().to_string();
    EXPECT_EQ(static_cast<int64_t>(mesh->face_count()), cloud->faces_in_file) << entry.path();
    if (entry.path().filename() == "bunny.drc") {
      EXPECT_EQ(mesh->face_count(), 69451u);
      EXPECT_EQ(cloud->cloud.size(), 34834u);
    }
    if (entry.path().filename() == "cube_pc.drc") {
      EXPECT_EQ(cloud->cleaning.points_in, 24);
      EXPECT_TRUE(cloud->cloud.has_normals());
    }
  }
  EXPECT_GE(files, 6);
}

TEST(SharedData, StanfordScansWithRangeGrid) {
  const fs::path scan = fs::path(QUADCLOUD_SHARED_DATA) / "bunny-scans/scans/bun000.ply";
  if (!fs::exists(scan)) GTEST_SKIP() << scan << " is absent";
  auto cloud = read_point_cloud_file(scan.string());
  ASSERT_TRUE(cloud.is_ok()) << cloud.status().to_string();
  EXPECT_EQ(cloud->cloud.size(), 40256u);
}

#ifdef QUADCLOUD_CLI
class Cli : public Interop {
 protected:
  void SetUp() override {
    if (!fs::exists(QUADCLOUD_CLI)) GTEST_SKIP() << QUADCLOUD_CLI << " is not built";
    Interop::SetUp();
  }
};

TEST_F(Cli, InfoPrintsOneJsonObject) {
  const PointCloud cloud = testing::random_cloud(10, 1, true, false);
  ASSERT_TRUE(write_point_cloud_file(cloud, dir_ + "/c.ply").is_ok());
  ASSERT_EQ(run(std::string(QUADCLOUD_CLI) + " info " + dir_ + "/c.ply >" + dir_ + "/out.json 2>" + dir_ + "/err.txt"), 0);
  const std::string out = testing::read_text(dir_ + "/out.json");
  EXPECT_EQ(out.front(), '{');
  EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 1);
  EXPECT_NE(out.find("\"points\":10"), std::string::npos) << out;
  EXPECT_NE(out.find("\"normals\":true"), std::string::npos) << out;
  EXPECT_NE(out.find("\"format\":\"ply\""), std::string::npos) << out;
  EXPECT_NE(out.find("\"non_finite_dropped\":0"), std::string::npos) << out;
}

TEST_F(Cli, InfoExitsThreeWithOneLineOnABadFile) {
  testing::write_text(dir_ + "/bad.ply", "ply\nformat ascii 1.0\nelement vertex 555555555555555555555\nend_header\n");
  ASSERT_EQ(run(std::string(QUADCLOUD_CLI) + " info " + dir_ + "/bad.ply >" + dir_ + "/out.txt 2>" + dir_ + "/err.txt"), 3);
  const std::string err = testing::read_text(dir_ + "/err.txt");
  EXPECT_EQ(std::count(err.begin(), err.end(), '\n'), 1) << err;
  EXPECT_NE(err.find("555555555555555555555"), std::string::npos) << err;
  EXPECT_TRUE(testing::read_text(dir_ + "/out.txt").empty());
  EXPECT_EQ(run(std::string(QUADCLOUD_CLI) + " info " + dir_ + "/missing.ply 2>/dev/null"), 3);
  EXPECT_EQ(run(std::string(QUADCLOUD_CLI) + " info 2>/dev/null"), 2);
}

TEST_F(Cli, ConvertKeepsMeshesAndClouds) {
  ASSERT_TRUE(write_mesh_file(testing::mixed_mesh(), dir_ + "/m.ply").is_ok());
  ASSERT_EQ(run(std::string(QUADCLOUD_CLI) + " convert " + dir_ + "/m.ply " + dir_ + "/m.drc >/dev/null"), 0);
  auto mesh = read_mesh_file(dir_ + "/m.drc");
  ASSERT_TRUE(mesh.is_ok());
  EXPECT_EQ(testing::count_faces_of_size(*mesh, 4), testing::count_faces_of_size(testing::mixed_mesh(), 4));
  ASSERT_TRUE(write_point_cloud_file(testing::random_cloud(20, 4), dir_ + "/c.xyz").is_ok());
  ASSERT_EQ(run(std::string(QUADCLOUD_CLI) + " convert " + dir_ + "/c.xyz " + dir_ + "/c.obj >/dev/null"), 0);
  auto cloud = read_point_cloud_file(dir_ + "/c.obj");
  ASSERT_TRUE(cloud.is_ok());
  EXPECT_EQ(cloud->cloud.size(), 20u);
  EXPECT_EQ(cloud->faces_in_file, 0);
  EXPECT_EQ(run(std::string(QUADCLOUD_CLI) + " convert " + dir_ + "/c.xyz " + dir_ + "/c.stl 2>/dev/null"), 2);
  EXPECT_EQ(run(std::string(QUADCLOUD_CLI) + " convert " + dir_ + "/nope.ply " + dir_ + "/c.ply 2>/dev/null"), 3);
}
#endif

}  // namespace
}  // namespace quadcloud
