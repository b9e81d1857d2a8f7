#include "stages/parameterize.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <random>

#include "engine/param_test_meshes.h"
#include "quadcloud/engine/metrics.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

using testing::kParamPi;

// Principal direction of the torus around z: along the big circle.
std::vector<Vec3> ring_directions(const Mesh& mesh) {
  std::vector<Vec3> d;
  for (const Vec3& p : mesh.vertices) d.push_back(Vec3(-p.y(), p.x(), 0).normalized());
  return d;
}

struct ParamRun {
  ParamResult result;
  MeshMetrics metrics;
};

ParamRun run(const Mesh& tri, const std::vector<Vec3>& dirs, double weight, const ParamOptions& options,
        const std::string& name) {
  std::vector<double> weights(dirs.empty() ? 0 : tri.vertex_count(), weight);
  auto r = parameterize_and_extract(tri, {}, dirs, weights, options, nullptr);
  EXPECT_TRUE(r.is_ok()) << r.status().to_string();
  if (!r.is_ok()) return {};
  ParamRun out{std::move(r).value(), {}};
  out.metrics = compute_metrics(out.result.quads);
  testing::maybe_write_obj(out.result.quads, name);
  const auto& m = out.metrics;
  const auto& c = out.result.counts;
  std::printf(
      "[%s] V %d F %d chi %d loops %d quads %.4f irregular %d defect %d angle_rms %.2f sj_mean %.3f "
      "sj_min %.3f edge %.4f cv %.3f | sing +%d -%d cut %d ints %d solves %d fold %d->%d traces_failed %d "
      "dropped %d | field %.3fs cut %.3fs param %.3fs extract %.3fs\n",
      name.c_str(), m.topology.vertices, m.topology.faces, m.topology.euler, m.topology.boundary_loops,
      m.quad_fraction, m.irregular_vertices, m.valence_defect_sum, m.angle_rms_deviation_deg,
      m.scaled_jacobian_mean, m.scaled_jacobian_min, m.edge_length_mean, m.edge_length_cv,
      c.singularities_plus, c.singularities_minus, c.cut_edges, c.integer_variables, c.rounding_solves,
      c.foldovers_before, c.foldovers_after, c.traces_failed, c.faces_dropped,
      out.result.timings[0].seconds, out.result.timings[1].seconds, out.result.timings[2].seconds,
      out.result.timings[3].seconds);
  return out;
}

void expect_closed_manifold(const TopologyReport& t, int chi) {
  EXPECT_TRUE(t.manifold()) << "nonmanifold edges " << t.nonmanifold_edges << " vertices "
                            << t.nonmanifold_vertices << " degenerate " << t.degenerate_faces;
  EXPECT_TRUE(t.closed()) << t.boundary_edges << " boundary edges";
  EXPECT_TRUE(t.consistently_oriented);
  EXPECT_EQ(t.components, 1);
  EXPECT_EQ(t.euler, chi);
}

TEST(Parameterize, TorusGivesRegularQuadMesh) {
  const Mesh tri = testing::make_torus_mesh(72, 28, 1.0, 0.4);
  ParamOptions options;
  options.target_edge_length = 0.15;
  const ParamRun r = run(tri, ring_directions(tri), 1.0, options, "torus");
  const auto& m = r.metrics;
  expect_closed_manifold(m.topology, 0);
  EXPECT_LE(m.irregular_vertices, 0.01 * m.topology.vertices);
  EXPECT_LT(m.angle_rms_deviation_deg, 10.0);
  EXPECT_GT(m.scaled_jacobian_mean, 0.9);
  EXPECT_NEAR(m.edge_length_mean, options.target_edge_length, 0.15 * options.target_edge_length);
  EXPECT_EQ(m.quad_fraction, 1.0);
  std::map<std::string, double> counts;
  export_counts(r.result.counts, counts);
  EXPECT_EQ(counts.at("param_quads"), static_cast<double>(r.result.quads.face_count()));
  EXPECT_EQ(counts.at("param_singularities_plus"), 0.0);
}

// ParamOptions::face_scale, a size field: the local edge grows from 1x to 2x the target along x, so
// the quads are about (1.2 / 1.8)^2 as dense at the far end (x > 0.7) as at the near one (x < -0.7).
TEST(Parameterize, FaceScaleGradesTheQuadSize) {
  const Mesh tri = testing::make_torus_mesh(72, 28, 1.0, 0.4);
  ParamOptions options;
  options.target_edge_length = 0.1;
  const ParamRun uniform = run(tri, ring_directions(tri), 1.0, options, "torus_uniform_scale");
  for (std::size_t f = 0; f < tri.face_count(); ++f) {
    Vec3 c = Vec3::Zero();
    for (int32_t v : tri.face(f)) c += tri.vertices[v] / 3.0;
    options.face_scale.push_back(1.5 + 0.5 * c.x() / 1.4);
  }
  const ParamRun graded = run(tri, ring_directions(tri), 1.0, options, "torus_graded_scale");
  expect_closed_manifold(graded.metrics.topology, 0);
  auto count = [](const Mesh& quads, double lo, double hi) {
    int n = 0;
    for (std::size_t f = 0; f < quads.face_count(); ++f) {
      Vec3 c = Vec3::Zero();
      for (int32_t v : quads.face(f)) c += quads.vertices[v] / static_cast<double>(quads.face_size(f));
      n += c.x() > lo && c.x() < hi;
    }
    return n;
  };
  const int near = count(graded.result.quads, -2, -0.7), far = count(graded.result.quads, 0.7, 2);
  const int near_uniform = count(uniform.result.quads, -2, -0.7), far_uniform = count(uniform.result.quads, 0.7, 2);
  EXPECT_NEAR(static_cast<double>(far_uniform) / near_uniform, 1.0, 0.1);
  EXPECT_GT(static_cast<double>(far) / near, 0.3) << far << " / " << near;
  EXPECT_LT(static_cast<double>(far) / near, 0.6) << far << " / " << near;
  EXPECT_LT(graded.result.quads.face_count(), uniform.result.quads.face_count() / 2);
  options.face_scale.pop_back();
  EXPECT_EQ(parameterize_and_extract(tri, {}, ring_directions(tri), std::vector<double>(tri.vertex_count(), 1.0),
                                     options, nullptr).status().code(),
            StatusCode::kInvalidArgument);
}

TEST(Parameterize, IcosphereHasEightValenceThreeCorners) {
  const Mesh tri = testing::make_icosphere(4, 1.0);
  ParamOptions options;
  options.target_edge_length = 0.2;
  const ParamRun r = run(tri, {}, 0.0, options, "icosphere");
  const auto& m = r.metrics;
  expect_closed_manifold(m.topology, 2);
  EXPECT_EQ(m.valence_defect_sum, 8);
  EXPECT_GE(m.quad_fraction, 0.95);
  EXPECT_NEAR(m.edge_length_mean, options.target_edge_length, 0.15 * options.target_edge_length);
}

TEST(Parameterize, Genus2MeshKeepsItsGenus) {
  const Mesh tri = testing::make_genus2_mesh(48, 20, 1.0, 0.4, 0.3);
  ParamOptions options;
  options.target_edge_length = 0.15;
  const ParamRun r = run(tri, {}, 0.0, options, "genus2");
  const auto& m = r.metrics;
  expect_closed_manifold(m.topology, -2);
  EXPECT_EQ(m.valence_defect_sum, -8);
  EXPECT_GE(m.quad_fraction, 0.9);
}

TEST(Parameterize, OpenCylinderKeepsTwoBoundaryLoops) {
  const Mesh tri = testing::make_open_cylinder(60, 30, 1.0, 2.0);
  ParamOptions options;
  options.target_edge_length = 0.2;
  const ParamRun r = run(tri, ring_directions(tri), 1.0, options, "cylinder");
  const auto& t = r.metrics.topology;
  EXPECT_TRUE(t.manifold());
  EXPECT_TRUE(t.consistently_oriented);
  EXPECT_EQ(t.components, 1);
  EXPECT_EQ(t.boundary_loops, 2);
  EXPECT_EQ(t.euler, 0);
  EXPECT_EQ(r.metrics.quad_fraction, 1.0);
  EXPECT_EQ(r.metrics.irregular_vertices, 0);
}

TEST(Parameterize, RaggedOpenPlaneGivesQuadsAlongTheBoundary) {
  Mesh tri = testing::make_plane_grid(40, 30, 4.0, 3.0);
  std::mt19937_64 rng(11);
  std::normal_distribution<double> jitter(0.0, 0.02);
  for (Vec3& p : tri.vertices) p += Vec3(jitter(rng), jitter(rng), 0.0);
  ParamOptions options;
  options.target_edge_length = 0.2;
  const ParamRun r = run(tri, {}, 0.0, options, "plane_jitter");
  const auto& t = r.metrics.topology;
  EXPECT_TRUE(t.manifold());
  EXPECT_TRUE(t.consistently_oriented);
  EXPECT_EQ(t.boundary_loops, 1);
  EXPECT_EQ(t.euler, 1);
  EXPECT_EQ(r.metrics.quad_fraction, 1.0);
  EXPECT_EQ(r.result.counts.foldovers_after, 0);
  EXPECT_NEAR(r.metrics.edge_length_mean, options.target_edge_length, 0.1 * options.target_edge_length);
}

TEST(Parameterize, FoldoverRepairKeepsTheMeshClosed) {
  // A random guide: a noisy field with many singularities and flipped triangles.
  const Mesh tri = testing::make_torus_mesh(90, 36, 1.0, 0.4);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<Vec3> dirs;
  for (std::size_t i = 0; i < tri.vertex_count(); ++i) dirs.emplace_back(u(rng), u(rng), u(rng));
  ParamOptions options;
  options.target_edge_length = 0.12;
  const ParamRun r = run(tri, dirs, 1.0, options, "torus_random_guide");
  const ParamCounts& c = r.result.counts;
  EXPECT_GT(c.foldovers_before, 0);
  EXPECT_LT(c.foldovers_after, c.foldovers_before);
  EXPECT_GT(c.repair_rounds, 0);
  expect_closed_manifold(r.metrics.topology, 0);
  EXPECT_GE(r.metrics.quad_fraction, 0.95);
}

TEST(Parameterize, TwoComponentsGuidedAndFree) {
  // A guided torus and an unguided sphere in one mesh: each component gets its own field.
  Mesh tri = testing::make_torus_mesh(72, 28, 1.0, 0.4);
  const Mesh sphere = testing::make_icosphere(3, 1.0);
  const int offset = static_cast<int>(tri.vertex_count());
  for (const Vec3& p : sphere.vertices) tri.vertices.push_back(p + Vec3(4, 0, 0));
  for (std::size_t f = 0; f < sphere.face_count(); ++f) {
    const auto v = sphere.face(f);
    tri.add_face({v[0] + offset, v[1] + offset, v[2] + offset});
  }
  std::vector<Vec3> dirs = ring_directions(tri);
  std::vector<double> weights(tri.vertex_count(), 0.0);
  std::fill(weights.begin(), weights.begin() + offset, 1.0);
  ParamOptions options;
  options.target_edge_length = 0.2;
  auto r = parameterize_and_extract(tri, {}, dirs, weights, options, nullptr);
  ASSERT_TRUE(r.is_ok()) << r.status().to_string();
  const MeshMetrics m = compute_metrics(r->quads);
  EXPECT_EQ(m.topology.components, 2);
  EXPECT_EQ(m.topology.euler, 2);  // 0 + 2
  EXPECT_TRUE(m.topology.closed());
  EXPECT_TRUE(m.topology.manifold());
  EXPECT_EQ(m.valence_defect_sum, 8);
  EXPECT_EQ(r->counts.singularities_plus, 8);
}

TEST(Parameterize, PureQuadOptionGivesOnlyQuads) {
  const Mesh tri = testing::make_icosphere(4, 1.0);
  ParamOptions options;
  options.target_edge_length = 0.15;
  options.pure_quad = true;
  const ParamRun r = run(tri, {}, 0.0, options, "icosphere_pure");
  expect_closed_manifold(r.metrics.topology, 2);
  EXPECT_EQ(r.metrics.quad_fraction, 1.0);
  EXPECT_NEAR(r.metrics.edge_length_mean, options.target_edge_length, 0.2 * options.target_edge_length);
}

TEST(Parameterize, SameInputSameOutput) {
  const Mesh tri = testing::make_icosphere(3, 1.0);
  ParamOptions options;
  options.target_edge_length = 0.3;
  auto a = parameterize_and_extract(tri, {}, {}, {}, options, nullptr);
  auto b = parameterize_and_extract(tri, {}, {}, {}, options, nullptr);
  ASSERT_TRUE(a.is_ok() && b.is_ok());
  EXPECT_EQ(a->quads.vertices, b->quads.vertices);
  EXPECT_EQ(a->quads.face_indices, b->quads.face_indices);
  EXPECT_EQ(a->corner_uv, b->corner_uv);
}

TEST(Parameterize, RejectsBadInput) {
  const Mesh tri = testing::make_icosphere(2, 1.0);
  ParamOptions options;  // no edge length
  auto r = parameterize_and_extract(tri, {}, {}, {}, options, nullptr);
  ASSERT_FALSE(r.is_ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
  Mesh broken = tri;
  broken.face_indices[1] = broken.face_indices[0];  // a face repeating a vertex
  options.target_edge_length = 0.3;
  auto s = parameterize_and_extract(broken, {}, {}, {}, options, nullptr);
  ASSERT_FALSE(s.is_ok());
  EXPECT_EQ(s.status().code(), StatusCode::kDegenerateInput) << s.status().to_string();
}

class CancelAtOnce : public Progress {
 public:
  bool cancelled() const override { return true; }
};

TEST(Parameterize, HonoursCancellation) {
  const Mesh tri = testing::make_icosphere(2, 1.0);
  ParamOptions options;
  options.target_edge_length = 0.3;
  CancelAtOnce cancel;
  auto r = parameterize_and_extract(tri, {}, {}, {}, options, &cancel);
  ASSERT_FALSE(r.is_ok());
  EXPECT_EQ(r.status().code(), StatusCode::kCancelled);
}

}  // namespace
}  // namespace quadcloud
