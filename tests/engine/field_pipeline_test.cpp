#include "stages/field_pipeline.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <Eigen/Geometry>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>

#include "field_debug.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

TEST(FieldPipeline, SameSingularitiesUnderRigidMotionAndUniformScale) {
  PointCloud cloud = testing::sample_double_torus(12000, 61);
  cloud.normals.clear();
  PointCloud moved = cloud;
  const Eigen::Matrix3d rot = Eigen::AngleAxisd(0.7, Vec3(1, 2, 3).normalized()).toRotationMatrix();
  const Vec3 shift(5, -3, 12);
  const double scale = 37.5;
  testing::transform(moved, rot, shift, scale);
  StatusOr<FieldResult> a = compute_field(cloud);
  StatusOr<FieldResult> b = compute_field(moved);
  ASSERT_TRUE(a.is_ok() && b.is_ok());
  const auto& sa = a->singularities;
  const auto& sb = b->singularities;
  EXPECT_EQ(sa.count_plus, sb.count_plus);
  EXPECT_EQ(sa.count_minus, sb.count_minus);
  EXPECT_EQ(a->graph.num_edges(), b->graph.num_edges());
  // Every singularity of the moved cloud maps back onto one of the original's.
  for (const Singularity& x : sb.singularities) {
    const Vec3 back = rot.transpose() * (x.position - shift) / scale;
    double best = 1e300;
    for (const Singularity& y : sa.singularities) {
      if (y.index_quarters == x.index_quarters) best = std::min(best, (y.position - back).norm());
    }
    EXPECT_LT(best, 3 * a->spacing[x.nearest_point]) << "unmatched singularity";
  }
  // Curvature scales as 1 / length.
  EXPECT_NEAR(b->curvature[100].kappa1 * scale, a->curvature[100].kappa1, 1e-6 * std::abs(a->curvature[100].kappa1) + 1e-9);
}

TEST(FieldPipeline, ReportsStagesAndDropsTinyComponents) {
  PointCloud cloud = testing::sample_sphere(4000, 1.0, 62);
  cloud.normals.clear();
  cloud.positions.push_back(Vec3(50, 0, 0));
  cloud.positions.push_back(Vec3(0, 60, 0));
  StatusOr<FieldResult> r = compute_field(cloud);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  EXPECT_EQ(r->points_used, 4000);
  EXPECT_EQ(r->graph.dropped_points, 2);
  ASSERT_EQ(r->timings.size(), 6u);
  EXPECT_EQ(r->timings.front().stage, "neighborhoods");
  EXPECT_EQ(r->timings.back().stage, "singularities");
}

TEST(FieldPipeline, DebugWriterWritesThreePlyFiles) {
  PointCloud cloud = testing::sample_sphere(3000, 1.0, 64);
  cloud.normals.clear();
  StatusOr<FieldResult> r = compute_field(cloud);
  ASSERT_TRUE(r.is_ok());
  const std::filesystem::path dir = std::filesystem::temp_directory_path() / ("qc_field_debug_" + std::to_string(::getpid()));
  ASSERT_TRUE(write_field_debug(dir.string(), cloud, *r).is_ok());
  auto header_has = [&](const char* file, const std::string& line) {
    std::ifstream in(dir / file);
    std::string l;
    while (std::getline(in, l) && l != "end_header") {
      if (l == line) return true;
    }
    return false;
  };
  EXPECT_TRUE(header_has("field_points.ply", "element vertex 3000"));
  EXPECT_TRUE(header_has("field_cross.ply", "element vertex 12000"));
  EXPECT_TRUE(header_has("field_cross.ply", "element edge 6000"));
  EXPECT_TRUE(header_has("field_singularities.ply", "element vertex " + std::to_string(r->singularities.singularities.size())));
  std::filesystem::remove_all(dir);
  EXPECT_FALSE(write_field_debug("/proc/no/such/dir", cloud, *r).is_ok());
}

TEST(FieldPipeline, RejectsDegenerateInputAndHonoursCancellation) {
  PointCloud tiny;
  tiny.positions.assign(5, Vec3(1, 2, 3));
  EXPECT_EQ(compute_field(tiny).status().code(), StatusCode::kDegenerateInput);
  // 21 points (as the Draco test file point_cloud_no_qp.drc): no piece of their neighbour graph is
  // big enough for a surface; the reason says what is wrong and what to give instead.
  PointCloud few = testing::sample_sphere(21, 1.0, 5);
  StatusOr<FieldResult> refused = compute_field(few);
  EXPECT_EQ(refused.status().code(), StatusCode::kDegenerateInput);
  EXPECT_NE(refused.status().to_string().find("the 21 points do not sample a surface"), std::string::npos)
      << refused.status().to_string();
  EXPECT_NE(refused.status().to_string().find("a piece needs at least 20 points"), std::string::npos);
  struct Cancel : Progress {
    bool cancelled() const override { return true; }
  } cancel;
  const PointCloud cloud = testing::sample_sphere(2000, 1.0, 63);
  EXPECT_EQ(compute_field(cloud, FieldOptions(), &cancel).status().code(), StatusCode::kCancelled);
}

}  // namespace
}  // namespace quadcloud
