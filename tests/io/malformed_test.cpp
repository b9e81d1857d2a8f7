// Malformed input (../shared/docs/SERVICE.md "Bad input" items 1-4, and more): a clear error, never a
// crash, hang or unbounded allocation. Degenerate but well-formed clouds read and report truthfully.
#include "quadcloud/engine/io.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <new>
#include <random>

#include "io/allocation_budget.h"
#include "io/io_test_util.h"

namespace quadcloud {
namespace {

using testing::as_bytes;

std::string ply_header(const std::string& format, const std::string& vertex_count, const std::string& extra = "") {
  return "ply\nformat " + format + " 1.0\nelement vertex " + vertex_count +
         "\nproperty float x\nproperty float y\nproperty float z\n" + extra + "end_header\n";
}

// The status of reading `data` as a point cloud; fails the test if it is ok.
Status rejects(const std::string& data, FileFormat format = FileFormat::kUnknown) {
  // No speed assertion here (it would flake under sanitizers and a loaded ctest -j): a reader that
  // hangs is caught by ctest's timeout, one that allocates without bound by the sanitizers.
  StatusOr<LoadedCloud> result = read_point_cloud(as_bytes(data), format);
  EXPECT_FALSE(result.is_ok()) << "accepted: " << data.substr(0, 120);
  if (result.is_ok()) return Status::ok();
  EXPECT_FALSE(result.status().message().empty());
  EXPECT_EQ(result.status().message().find('\n'), std::string::npos) << "one line: " << result.status().message();
  return result.status();
}

TEST(MalformedPly, BadVertexCounts) {
  for (const char* count : {"555555555555555555555", "-1", "abc", "2147483648", "1e3", "", "0x10", "12abc"}) {
    const Status s = rejects(ply_header("ascii", count) + "1 2 3\n");
    EXPECT_EQ(s.code(), StatusCode::kParseError) << count << ": " << s.to_string();
  }
  // A huge count in a binary file is refused before anything is allocated.
  const Status s = rejects(ply_header("binary_little_endian", "2147483648") + std::string(12, '\0'));
  EXPECT_EQ(s.code(), StatusCode::kParseError) << s.to_string();
  EXPECT_NE(s.message().find("2147483648"), std::string::npos) << s.message();
}

TEST(MalformedPly, CountOverTheLimitIsTooLarge) {
  ReadLimits limits;
  limits.max_points = 10;
  std::string data = ply_header("binary_little_endian", "11") + std::string(11 * 12, '\0');
  auto r = read_point_cloud(as_bytes(data), FileFormat::kUnknown, limits);
  ASSERT_FALSE(r.is_ok());
  EXPECT_EQ(r.status().code(), StatusCode::kTooLarge) << r.status().to_string();
}

TEST(MalformedPly, HeaderProblems) {
  EXPECT_EQ(rejects("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n").code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("ply\n").code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("ply\nformat ascii 2.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n").code(),
            StatusCode::kUnsupported);
  EXPECT_EQ(rejects("ply\nformat binary_middle_endian 1.0\nend_header\n").code(), StatusCode::kUnsupported);
  EXPECT_EQ(rejects("ply\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n").code(),
            StatusCode::kParseError);  // no format line
  EXPECT_EQ(rejects("ply\nformat ascii 1.0\nproperty float x\nend_header\n").code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n").code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("ply\nformat ascii 1.0\nbogus line\nend_header\n").code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("ply\nformat ascii 1.0\nelement vertex 1\nproperty list float int x\nend_header\n").code(),
            StatusCode::kParseError);
}

TEST(MalformedPly, MissingXyzIsAParseError) {
  const std::string data =
      "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float w\nend_header\n1 2 3\n";
  const Status s = rejects(data);
  EXPECT_EQ(s.code(), StatusCode::kParseError);
  EXPECT_NE(s.message().find("x, y and z"), std::string::npos) << s.message();
  EXPECT_EQ(rejects("ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n").code(),
            StatusCode::kParseError);  // no vertex element at all
}

TEST(MalformedPly, OneMegabyteOfCommentsIsFine) {
  std::string data = "ply\nformat ascii 1.0\n";
  while (data.size() < (1 << 20)) data += "comment " + std::string(100, 'c') + "\n";
  data += "obj_info scanner 3\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n";
  auto r = read_point_cloud(as_bytes(data));
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->cloud.size(), 1u);
}

TEST(MalformedPly, CrlfAndBigEndianAndOddTypes) {
  // CRLF header, ascii data with CRLF too.
  const std::string crlf =
      "ply\r\nformat ascii 1.0\r\ncomment x\r\nelement vertex 2\r\nproperty double z\r\nproperty uchar x\r\n"
      "property short y\r\nend_header\r\n3.5 1 -2\r\n4.5 255 7\r\n";
  auto r = read_point_cloud(as_bytes(crlf));
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  ASSERT_EQ(r->cloud.size(), 2u);
  EXPECT_EQ(r->cloud.positions[0], Vec3(1, -2, 3.5));
  EXPECT_EQ(r->cloud.positions[1], Vec3(255, 7, 4.5));
  // Big endian: y as double, x as uchar, z as int, plus a skipped list between.
  std::string be = "ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty double y\nproperty uchar x\n"
                   "property list uchar short junk\nproperty int z\nend_header\n";
  const double y = -1.25;
  uint8_t ybytes[8];
  std::memcpy(ybytes, &y, 8);
  for (int i = 7; i >= 0; --i) be.push_back(static_cast<char>(ybytes[i]));
  be.push_back(static_cast<char>(200));                    // x
  be += std::string("\x02\x00\x01\x00\x02", 5);            // list of 2 shorts
  be += std::string("\xff\xff\xff\xfe", 4);                // z = -2
  r = read_point_cloud(as_bytes(be));
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  ASSERT_EQ(r->cloud.size(), 1u);
  EXPECT_EQ(r->cloud.positions[0], Vec3(200, -1.25, -2));
}

TEST(MalformedPly, ExtraElementsAndRangeGridAreSkipped) {
  // Like the Stanford scans: obj_info lines and a range_grid list element after the vertices.
  std::string data =
      "ply\nformat binary_little_endian 1.0\nobj_info num_cols 2\nobj_info num_rows 2\nelement vertex 2\n"
      "property float x\nproperty float y\nproperty float z\nproperty float confidence\n"
      "element range_grid 4\nproperty list uchar int vertex_indices\nend_header\n";
  auto put_float = [&](float f) { data.append(reinterpret_cast<const char*>(&f), 4); };
  auto put_int = [&](int32_t v) { data.append(reinterpret_cast<const char*>(&v), 4); };
  for (int v = 0; v < 2; ++v) {
    put_float(v);
    put_float(2.0f * v);
    put_float(3.0f);
    put_float(0.5f);
  }
  for (int g = 0; g < 4; ++g) {
    data.push_back(g < 2 ? 1 : 0);
    if (g < 2) put_int(g);
  }
  auto r = read_point_cloud(as_bytes(data));
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  ASSERT_EQ(r->cloud.size(), 2u);
  EXPECT_EQ(r->cloud.positions[1], Vec3(1, 2, 3));
  EXPECT_EQ(r->faces_in_file, 0);
}

TEST(MalformedPly, BinaryTruncationAndHugeLists) {
  // Fewer bytes than the vertices need.
  EXPECT_EQ(rejects(ply_header("binary_little_endian", "3") + std::string(30, '\0')).code(), StatusCode::kParseError);
  // A list count of 0xFFFFFFFF.
  std::string faces = ply_header("binary_little_endian", "3", "element face 1\nproperty list uint int vertex_indices\n");
  faces += std::string(36, '\0') + std::string("\xff\xff\xff\xff", 4) + std::string(12, '\0');
  Status s = rejects(faces);
  EXPECT_EQ(s.code(), StatusCode::kParseError) << s.to_string();
  // A list ending at EOF.
  std::string eof = ply_header("binary_little_endian", "3", "element face 1\nproperty list uchar int vertex_indices\n");
  eof += std::string(36, '\0') + "\x03" + std::string(8, '\0');
  EXPECT_EQ(rejects(eof).code(), StatusCode::kParseError);
  // ascii truncated mid-vertex.
  EXPECT_EQ(rejects(ply_header("ascii", "2") + "1 2 3\n4 5\n").code(), StatusCode::kParseError);
  EXPECT_EQ(rejects(ply_header("ascii", "1") + "1 2 abc\n").code(), StatusCode::kParseError);
  // An element of no property with a huge count neither hangs nor allocates.
  EXPECT_TRUE(read_point_cloud(as_bytes("ply\nformat ascii 1.0\nelement nothing 4000000000000000000\n" +
                                        ply_header("ascii", "1").substr(20) + "1 2 3\n"))
                  .is_ok());
}

TEST(MalformedPly, FaceIndicesOutOfRangeOrNegative) {
  const std::string head = ply_header("ascii", "3", "element face 1\nproperty list uchar int vertex_indices\n");
  const std::string verts = "0 0 0\n1 0 0\n0 1 0\n";
  EXPECT_TRUE(read_mesh(as_bytes(head + verts + "3 0 1 2\n")).is_ok());
  for (const char* face : {"3 0 1 3\n", "3 0 -1 2\n", "3 0 1 2147483648\n", "2 0 1\n", "3 0 1\n", "3 0 1 x\n"}) {
    auto mesh = read_mesh(as_bytes(head + verts + face));
    ASSERT_FALSE(mesh.is_ok()) << face;
    EXPECT_EQ(mesh.status().code(), StatusCode::kParseError) << face;
    EXPECT_EQ(rejects(head + verts + face).code(), StatusCode::kParseError) << face;
  }
  // Faces before vertices are checked once the vertices are known.
  const std::string faces_first =
      "ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nelement vertex 3\n"
      "property float x\nproperty float y\nproperty float z\nend_header\n3 0 1 5\n" + verts;
  EXPECT_EQ(read_mesh(as_bytes(faces_first)).status().code(), StatusCode::kParseError);
}

TEST(MalformedPly, FacesOfAnyTypesAndNames) {
  // vertex_index (singular), ushort count, uint indices, an extra face property before the list.
  std::string data =
      "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
      "element face 2\nproperty uchar flags\nproperty list ushort uint vertex_index\nend_header\n"
      "0 0 0\n1 0 0\n1 1 0\n0 1 0\n7 4 0 1 2 3\n7 3 0 2 3\n";
  auto mesh = read_mesh(as_bytes(data));
  ASSERT_TRUE(mesh.is_ok()) << mesh.status().to_string();
  ASSERT_EQ(mesh->face_count(), 2u);
  EXPECT_EQ(mesh->face_size(0), 4);
  EXPECT_EQ(mesh->face(1)[2], 3);
}

TEST(MalformedPly, NonFiniteAndHugeCoordinates) {
  const std::string data = ply_header("ascii", "6") + "nan 0 0\n0 inf 0\n0 0 -inf\n1e308 -1e308 0\n1e999 0 0\n1 2 3\n";
  auto r = read_point_cloud(as_bytes(data));
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->cleaning.points_in, 6);
  EXPECT_EQ(r->cleaning.non_finite_dropped, 4);
  EXPECT_EQ(r->cleaning.points_out, 2);
  EXPECT_EQ(r->cloud.positions[0], Vec3(1e308, -1e308, 0));
}

TEST(MalformedPly, RandomBytesAfterTheMagicNeverCrash) {
  std::mt19937_64 rng(5);
  const std::string base = ply_header("binary_little_endian", "4", "element face 2\nproperty list uchar int vertex_indices\n");
  for (int trial = 0; trial < 300; ++trial) {
    std::string data = base;
    const int n = static_cast<int>(rng() % 200);
    for (int i = 0; i < n; ++i) data.push_back(static_cast<char>(rng()));
    // Flip a few header bytes too.
    for (int k = 0; k < 3; ++k) data[4 + rng() % (base.size() - 4)] = static_cast<char>(rng());
    (void)read_point_cloud(as_bytes(data));
    (void)read_mesh(as_bytes(data));
  }
}

// Draco: SERVICE.md item 4.
std::vector<uint8_t> small_draco_cloud(int bits) {
  WriteOptions options;
  options.draco_position_bits = bits;
  auto bytes = encode_point_cloud(testing::random_cloud(300, 2), FileFormat::kDraco, options);
  EXPECT_TRUE(bytes.is_ok());
  return *bytes;
}

std::vector<uint8_t> small_draco_mesh() {
  auto bytes = encode_mesh(testing::mixed_mesh(), FileFormat::kDraco);
  EXPECT_TRUE(bytes.is_ok());
  return *bytes;
}

TEST(MalformedDraco, TruncatedStreamsAreParseErrors) {
  for (const std::vector<uint8_t>& full : {small_draco_cloud(0), small_draco_cloud(11), small_draco_mesh()}) {
    for (std::size_t len : {std::size_t{5}, std::size_t{8}, std::size_t{11}, std::size_t{14}, full.size() / 3,
                            full.size() / 2, full.size() - 1}) {
      const std::string data(full.begin(), full.begin() + len);
      const Status s = rejects(data);
      EXPECT_TRUE(s.code() == StatusCode::kParseError || s.code() == StatusCode::kTooLarge) << len << ": " << s.to_string();
      EXPECT_FALSE(read_mesh(as_bytes(data)).is_ok()) << len;
    }
  }
}

TEST(MalformedDraco, RandomBytesAfterTheMagic) {
  std::mt19937_64 rng(9);
  for (int trial = 0; trial < 400; ++trial) {
    std::string data = "DRACO";
    // Plausible header half of the time, so the decoders past it run too.
    if (trial % 2 == 0) data += std::string{'\x02', static_cast<char>(rng() % 4), static_cast<char>(rng() % 2), static_cast<char>(rng() % 2), '\0', '\0'};
    const int n = static_cast<int>(rng() % 400);
    for (int i = 0; i < n; ++i) data.push_back(static_cast<char>(rng()));
    (void)read_point_cloud(as_bytes(data));
    (void)read_mesh(as_bytes(data));
  }
}

TEST(MalformedDraco, MutatedValidStreamsNeverCrash) {
  std::mt19937_64 rng(21);
  for (const std::vector<uint8_t>& full : {small_draco_cloud(0), small_draco_cloud(11), small_draco_mesh()}) {
    for (int trial = 0; trial < 150; ++trial) {
      std::vector<uint8_t> data = full;
      const int flips = 1 + static_cast<int>(rng() % 4);
      for (int k = 0; k < flips; ++k) data[11 + rng() % (data.size() - 11)] = static_cast<uint8_t>(rng());
      (void)read_point_cloud(data);
      (void)read_mesh(data);
    }
  }
}

TEST(MalformedDraco, UnsupportedVersionsAndTypes) {
  std::vector<uint8_t> data = small_draco_cloud(11);
  data[5] = 3;  // major 3
  EXPECT_EQ(rejects(std::string(data.begin(), data.end())).code(), StatusCode::kUnsupported);
  data[5] = 2;
  data[6] = 9;  // 2.9
  EXPECT_EQ(rejects(std::string(data.begin(), data.end())).code(), StatusCode::kUnsupported);
  data[5] = 0;
  EXPECT_EQ(rejects(std::string(data.begin(), data.end())).code(), StatusCode::kUnsupported);
  data = small_draco_cloud(11);
  data[7] = 7;  // geometry type
  EXPECT_EQ(rejects(std::string(data.begin(), data.end())).code(), StatusCode::kUnsupported);
  EXPECT_EQ(rejects("DRAC").code(), StatusCode::kUnsupported);  // not recognised at all
  EXPECT_EQ(rejects("DRACO").code(), StatusCode::kParseError);
}

TEST(MalformedDraco, DecompressionBombsAreRefusedQuickly) {
  // A valid sequential cloud whose point count is rewritten: libdraco alone would allocate
  // gigabytes for these few bytes.
  std::vector<uint8_t> data = small_draco_cloud(0);
  for (uint32_t count : {0x7fffffffu, 50'000'000u, 3'000'000u}) {
    std::memcpy(data.data() + 11, &count, 4);
    const Status s = rejects(std::string(data.begin(), data.end()));
    EXPECT_TRUE(s.code() == StatusCode::kParseError || s.code() == StatusCode::kTooLarge) << s.to_string();
  }
  // A triangle mesh (no metadata) whose Edgebreaker vertex and face counts (one-byte varints after
  // the traversal byte) are inflated to 2^32 - 1.
  Mesh tris;
  tris.vertices = {Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(0, 1, 0), Vec3(1, 1, 0)};
  tris.add_face({0, 1, 3});
  tris.add_face({0, 3, 2});
  std::vector<uint8_t> mesh = *encode_mesh(tris, FileFormat::kDraco);
  ASSERT_EQ(mesh[9] | (mesh[10] << 8), 0) << "expected no metadata";
  std::vector<uint8_t> bomb(mesh.begin(), mesh.begin() + 12);  // header + traversal byte
  for (uint8_t b : {0xff, 0xff, 0xff, 0x0f}) bomb.push_back(b);  // vertices
  for (uint8_t b : {0xff, 0xff, 0xff, 0x0f}) bomb.push_back(b);  // faces
  bomb.insert(bomb.end(), mesh.begin() + 14, mesh.end());
  const Status s = rejects(std::string(bomb.begin(), bomb.end()));
  EXPECT_TRUE(s.code() == StatusCode::kParseError || s.code() == StatusCode::kTooLarge) << s.to_string();
  // A tight decoder budget refuses even an honest stream, with kTooLarge.
  ReadLimits tight;
  tight.max_decoder_bytes = 1 << 10;
  auto r = read_point_cloud(small_draco_cloud(11), FileFormat::kUnknown, tight);
  ASSERT_FALSE(r.is_ok());
  EXPECT_EQ(r.status().code(), StatusCode::kTooLarge) << r.status().to_string();
}

// The decoder's allocation cap is libdraco's alone: this program's operator new is its own, and an
// allocation here, on a thread with a budget, is neither refused nor counted. The Draco decode
// inside the same budget is refused.
TEST(MalformedDraco, TheAllocationCapAppliesToLibdracoOnly) {
  const std::vector<uint8_t> stream = small_draco_cloud(11);  // libdraco's encoder: before the budget
  io::AllocationBudget budget(1 << 10);
  void* p = ::operator new(std::size_t{1} << 24);
  char* q = new char[std::size_t{1} << 20];
  EXPECT_FALSE(budget.exceeded());
  EXPECT_EQ(budget.peak(), 0u);
  delete[] q;
  ::operator delete(p);
  auto r = read_point_cloud(stream);
  ASSERT_FALSE(r.is_ok());
  EXPECT_EQ(r.status().code(), StatusCode::kTooLarge) << r.status().to_string();
  EXPECT_TRUE(budget.exceeded());
}

TEST(MalformedDraco, AMeshWhereACloudIsExpectedGivesItsPoints) {
  auto r = read_point_cloud(small_draco_mesh());
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->cloud.size(), testing::mixed_mesh().vertex_count());
  EXPECT_EQ(r->faces_in_file, static_cast<int64_t>(testing::mixed_mesh().face_count()));
}

TEST(MalformedText, ObjAndXyz) {
  EXPECT_EQ(rejects("v 1 2\n", FileFormat::kObj).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("v 1 2 x\n", FileFormat::kObj).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("v 1 2 3\nf 1 2\n", FileFormat::kObj).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("v 1 2 3\nf 1 2 4\n", FileFormat::kObj).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("v 1 2 3\nf 1 0 1\n", FileFormat::kObj).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("v 1 2 3\nf 1 -2 1\n", FileFormat::kObj).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects(std::string("v 1 2 3\n\0\0", 10), FileFormat::kObj).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("1 2\n", FileFormat::kXyz).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("1 2 3 4 5 6\n1 2 3\n", FileFormat::kXyz).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("1 2 three\n", FileFormat::kXyz).code(), StatusCode::kParseError);
  EXPECT_EQ(rejects("hello world\n").code(), StatusCode::kUnsupported);  // neither PLY nor Draco
  EXPECT_EQ(rejects("").code(), StatusCode::kParseError);
}

TEST(TextFormats, ObjFormsAndXyzLayouts) {
  const std::string obj =
      "# c\nmtllib x.mtl\no thing\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0 1.0\nvt 0 0\nvn 0 0 1\n"
      "f 1/1/1 2/1/1 3/1/1 4/1/1\nf -4//1 -2//1 -1//1\ns off\n";
  auto mesh = read_mesh(as_bytes(obj), FileFormat::kObj);
  ASSERT_TRUE(mesh.is_ok()) << mesh.status().to_string();
  ASSERT_EQ(mesh->face_count(), 2u);
  EXPECT_EQ(mesh->face_size(0), 4);
  EXPECT_EQ(std::vector<int32_t>(mesh->face(1).begin(), mesh->face(1).end()), (std::vector<int32_t>{0, 2, 3}));
  const std::string pts = "3\n1 2 3 -5 10 20 30\n4 5 6 -5 40 50 60\n7 8 9 0 255 0 0\n";
  auto cloud = read_point_cloud(as_bytes(pts), FileFormat::kXyz);
  ASSERT_TRUE(cloud.is_ok()) << cloud.status().to_string();
  ASSERT_EQ(cloud->cloud.size(), 3u);
  EXPECT_TRUE(cloud->cloud.has_colors());
  EXPECT_EQ(cloud->cloud.colors[1], (std::array<uint8_t, 3>{40, 50, 60}));
  auto normals = read_point_cloud(as_bytes("// c\n# c\n\n1 2 3 0 0 1\r\n4 5 6 0 1 0\r\n"), FileFormat::kXyz);
  ASSERT_TRUE(normals.is_ok()) << normals.status().to_string();
  EXPECT_TRUE(normals->cloud.has_normals());
  EXPECT_EQ(normals->cloud.normals[1], Vec3(0, 1, 0));
}

// Degenerate but well-formed clouds: they read, and the report tells what they are.
class DegenerateClouds : public ::testing::TestWithParam<FileFormat> {};

TEST_P(DegenerateClouds, ReadAndReportTruthfully) {
  struct Case {
    const char* name;
    std::vector<Vec3> points;
    int64_t expected_out;
  };
  std::vector<Case> cases;
  cases.push_back({"empty", {}, 0});
  cases.push_back({"one", {Vec3(1, 2, 3)}, 1});
  cases.push_back({"two", {Vec3(1, 2, 3), Vec3(4, 5, 6)}, 2});
  cases.push_back({"three", {Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(0, 1, 0)}, 3});
  Case identical{"identical", {}, 1};
  identical.points.assign(100, Vec3(0.5, -0.5, 2));
  cases.push_back(identical);
  Case half{"half_duplicates", {}, 50};
  for (int i = 0; i < 100; ++i) half.points.emplace_back(i % 50, 0.5 * (i % 50), 1);
  cases.push_back(half);
  Case collinear{"collinear", {}, 64};
  for (int i = 0; i < 64; ++i) collinear.points.emplace_back(i, 2.0 * i, -3.0 * i);
  cases.push_back(collinear);
  Case coplanar{"coplanar", {}, 100};
  for (int i = 0; i < 100; ++i) coplanar.points.emplace_back(i % 10, i / 10, 0.0);
  cases.push_back(coplanar);
  for (const Case& c : cases) {
    PointCloud cloud;
    cloud.positions = c.points;
    WriteOptions options;
    options.draco_position_bits = 0;
    auto bytes = encode_point_cloud(cloud, GetParam(), options);
    ASSERT_TRUE(bytes.is_ok()) << c.name << ": " << bytes.status().to_string();
    auto r = read_point_cloud(*bytes, GetParam());
    ASSERT_TRUE(r.is_ok()) << c.name << ": " << r.status().to_string();
    EXPECT_EQ(r->cleaning.points_in, static_cast<int64_t>(c.points.size())) << c.name;
    EXPECT_EQ(r->cleaning.points_out, c.expected_out) << c.name;
    EXPECT_EQ(r->cleaning.duplicates_merged, static_cast<int64_t>(c.points.size()) - c.expected_out) << c.name;
    EXPECT_EQ(static_cast<int64_t>(r->cloud.size()), c.expected_out) << c.name;
    const BoundingBox box = bounding_box(r->cloud.positions);
    EXPECT_EQ(box.empty(), c.expected_out == 0) << c.name;
    if (c.name == std::string("coplanar")) {
      EXPECT_EQ(box.max.z(), 0.0);
    }
    if (c.name == std::string("identical")) {
      EXPECT_EQ(box.diagonal(), 0.0);
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Formats, DegenerateClouds,
                         ::testing::Values(FileFormat::kPly, FileFormat::kObj, FileFormat::kXyz, FileFormat::kDraco),
                         [](const ::testing::TestParamInfo<FileFormat>& info) {
                           return std::string(file_format_name(info.param));
                         });

TEST(Cleaning, KeepsTheFirstOfEachDuplicateAndAlignsAttributes) {
  PointCloud cloud;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  cloud.positions = {Vec3(1, 1, 1), Vec3(0, 0, 0), Vec3(nan, 0, 0), Vec3(1, 1, 1), Vec3(0, 0, 0), Vec3(2, 0, 0),
                     Vec3(-0.0, 0, 0)};
  for (int i = 0; i < 7; ++i) {
    cloud.normals.emplace_back(i, 0, 0);
    cloud.colors.push_back({static_cast<uint8_t>(i), 0, 0});
  }
  const CleaningReport report = clean_point_cloud(cloud);
  EXPECT_EQ(report.points_in, 7);
  EXPECT_EQ(report.non_finite_dropped, 1);
  EXPECT_EQ(report.duplicates_merged, 3);  // 1,1,1 again; 0,0,0 again; -0 == 0
  EXPECT_EQ(report.points_out, 3);
  ASSERT_EQ(cloud.size(), 3u);
  EXPECT_EQ(cloud.positions[0], Vec3(1, 1, 1));
  EXPECT_EQ(cloud.positions[1], Vec3(0, 0, 0));
  EXPECT_EQ(cloud.positions[2], Vec3(2, 0, 0));
  EXPECT_EQ(cloud.normals[1], Vec3(1, 0, 0));  // the first (0,0,0) was point 1
  EXPECT_EQ(cloud.colors[2][0], 5);
}

}  // namespace
}  // namespace quadcloud
