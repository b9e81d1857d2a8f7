// Micro-benchmarks of the engine's hot kernels (Google Benchmark). Outside CI:
//   build/bench/micro_bench [--benchmark_repetitions=5 --benchmark_report_aggregates_only=true]
#include <benchmark/benchmark.h>

#include "quadcloud/engine/library_threads.h"
#include "quadcloud/engine/metrics.h"
#include "quadcloud/engine/quadrangulate.h"
#include "stages/field_pipeline.h"
#include "stages/knn_graph.h"
#include "stages/mesh_field.h"
#include "stages/normals.h"
#include "stages/parameterize.h"
#include "stages/rounding.h"
#include "stages/subsample.h"
#include "stages/surface_projection.h"
#include "stages/surrogate_mesh.h"
#include "support/shapes.h"

namespace quadcloud {
namespace {

PointCloud torus_cloud(int n) {
  PointCloud c = testing::sample_torus(n, 1.0, 0.4, 1);
  c.normals.clear();
  return c;
}

void BM_KnnBuild(benchmark::State& state) {
  PointCloud c = torus_cloud(static_cast<int>(state.range(0)));
  for (auto _ : state) benchmark::DoNotOptimize(KnnIndex::build(c.positions));
  state.SetComplexityN(state.range(0));
}
BENCHMARK(BM_KnnBuild)->Arg(100'000)->Arg(1'000'000)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_KnnAllPoints(benchmark::State& state) {
  PointCloud c = torus_cloud(static_cast<int>(state.range(0)));
  StatusOr<KnnIndex> index = KnnIndex::build(c.positions);
  for (auto _ : state) benchmark::DoNotOptimize(compute_neighborhoods(*index, 20));
}
BENCHMARK(BM_KnnAllPoints)->Arg(100'000)->Arg(1'000'000)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_EstimateNormals(benchmark::State& state) {
  PointCloud c = torus_cloud(static_cast<int>(state.range(0)));
  StatusOr<KnnIndex> index = KnnIndex::build(c.positions);
  StatusOr<Neighborhoods> nb = compute_neighborhoods(*index, 20);
  for (auto _ : state) benchmark::DoNotOptimize(estimate_normals(c.positions, *nb, NormalOptions{}));
}
BENCHMARK(BM_EstimateNormals)->Arg(100'000)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_FieldStages(benchmark::State& state) {
  PointCloud c = torus_cloud(static_cast<int>(state.range(0)));
  for (auto _ : state) benchmark::DoNotOptimize(compute_field(c));
}
BENCHMARK(BM_FieldStages)->Arg(100'000)->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(2);

void BM_SurrogateMesh(benchmark::State& state) {
  PointCloud c = testing::sample_torus(100'000, 1.0, 0.4, 1);  // exact normals
  SubsampleOptions so;
  so.spacing = 0.02;
  StatusOr<std::vector<int32_t>> samples = subsample_poisson(c, so);
  SurrogateOptions su;
  su.spacing = so.spacing;
  for (auto _ : state) benchmark::DoNotOptimize(build_surrogate_mesh(c, *samples, su));
  state.counters["samples"] = static_cast<double>(samples->size());
}
BENCHMARK(BM_SurrogateMesh)->Unit(benchmark::kMillisecond)->UseRealTime();

// Poisson-disk subsampling of a torus cloud of args[1] thousand points (spacing about 0.0126 at
// 100k) at spacing args[0] / 1000, with normals (the surrogate's samples) and, at args[0] = 0, at
// 1e-5 without (like the near-duplicate merge: a grid too fine to be dense).
void BM_SubsamplePoisson(benchmark::State& state) {
  PointCloud c = testing::sample_torus(static_cast<int>(state.range(1)) * 1000, 1.0, 0.4, 1);
  SubsampleOptions so;
  so.spacing = static_cast<double>(state.range(0)) / 1000;
  if (state.range(0) == 0) {
    so.spacing = 1e-5;
    so.max_normal_angle_deg = 180;
  }
  std::size_t kept = 0;
  for (auto _ : state) {
    StatusOr<std::vector<int32_t>> samples = subsample_poisson(c, so);
    kept = samples.is_ok() ? samples->size() : 0;
    benchmark::DoNotOptimize(samples);
  }
  state.counters["samples"] = static_cast<double>(kept);
}
BENCHMARK(BM_SubsamplePoisson)
    ->Args({20, 100})
    ->Args({40, 100})
    ->Args({0, 100})
    ->Args({40, 1000})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

// Projection of 10k points, 0.005 off a 100k torus cloud (spacing about 0.0126), onto it: arg 0 as
// the final vertices (20 nearest, 3 rounds), arg 1 as the surrogate's samples (radius 0.03, at most
// 64, the cloud's normals, 2 rounds).
void BM_ProjectToSurface(benchmark::State& state) {
  const PointCloud c = testing::sample_torus(100'000, 1.0, 0.4, 1);
  StatusOr<KnnIndex> index = KnnIndex::build(c.positions);
  std::vector<Vec3> points, normals;
  for (std::size_t i = 0; i < c.size(); i += 10) {
    points.push_back(c.positions[i] + 0.005 * c.normals[i]);
    normals.push_back(c.normals[i]);
  }
  SurfaceProjectionOptions options;
  if (state.range(0) == 1) options = {.k = 10, .radius = 0.03, .max_k = 64, .iterations = 2, .quadric = true};
  for (auto _ : state) {
    if (state.range(0) == 1) {
      benchmark::DoNotOptimize(project_to_surface_frames(*index, c.normals, points, normals, options));
    } else {
      benchmark::DoNotOptimize(project_to_surface(*index, points, options));
    }
  }
}
BENCHMARK(BM_ProjectToSurface)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

// The engine's stage 10 on a quad mesh and its triangulation (36k quads, 72k triangles) against a 100k cloud.
void BM_MetricsQuadsAndTriangles(benchmark::State& state) {
  const Mesh tris = testing::make_torus_mesh(300, 120, 1.0, 0.4);
  Mesh quads;
  quads.vertices = tris.vertices;
  for (std::size_t f = 0; f + 1 < tris.face_count(); f += 2) {
    // A grid cell's triangles are (a, b, c) and (a, c, d): its quad is (a, b, c, d).
    auto t1 = tris.face(f), t2 = tris.face(f + 1);
    quads.add_face({t1[0], t1[1], t1[2], t2[2]});
  }
  PointCloud c = torus_cloud(static_cast<int>(state.range(0)));
  for (auto _ : state) benchmark::DoNotOptimize(compute_metrics({&quads, &tris}, &c));
}
BENCHMARK(BM_MetricsQuadsAndTriangles)->Arg(100'000)->Unit(benchmark::kMillisecond)->UseRealTime();

// Parameterization + extraction on a torus triangle mesh of about 2 * nu * nv faces, in grid units.
void BM_ParameterizeExtract(benchmark::State& state) {
  const int nu = static_cast<int>(state.range(0));
  Mesh tri = testing::make_torus_mesh(nu, nu * 2 / 5, 1.0, 0.4);
  const double h = 2 * 3.14159265 / nu * 2;  // two triangle rows per quad
  for (Vec3& p : tri.vertices) p /= h;
  ParamOptions options;
  options.target_edge_length = 1.0;
  for (auto _ : state) benchmark::DoNotOptimize(parameterize_and_extract(tri, {}, {}, {}, options, nullptr));
  state.counters["faces"] = static_cast<double>(tri.face_count());
}
BENCHMARK(BM_ParameterizeExtract)->Arg(100)->Arg(200)->Unit(benchmark::kMillisecond)->UseRealTime();

// The sparse kernels of the rounding: factorization of a grid Laplacian (side^2 unknowns, CHOLMOD
// above 20k) and the Schur complement B^T A^-1 B of 300 local columns by sparse forward solves.
Eigen::SparseMatrix<double> grid_laplacian(int side) {
  std::vector<Eigen::Triplet<double>> t;
  for (int y = 0; y < side; ++y) {
    for (int x = 0; x < side; ++x) {
      const int i = y * side + x;
      const int nb[4] = {x > 0 ? i - 1 : -1, x + 1 < side ? i + 1 : -1, y > 0 ? i - side : -1,
                         y + 1 < side ? i + side : -1};
      double degree = 1e-3;
      for (int j : nb) {
        if (j < 0) continue;
        t.emplace_back(i, j, -1.0);
        degree += 1;
      }
      t.emplace_back(i, i, degree);
    }
  }
  Eigen::SparseMatrix<double> a(side * side, side * side);
  a.setFromTriplets(t.begin(), t.end());
  a.makeCompressed();
  return a;
}

void BM_Factorize(benchmark::State& state) {
  const Eigen::SparseMatrix<double> a = grid_laplacian(static_cast<int>(state.range(0)));
  for (auto _ : state) {
    param::SpdSolver solver;
    benchmark::DoNotOptimize(solver.factorize(a));
  }
  state.counters["unknowns"] = static_cast<double>(a.rows());
}
BENCHMARK(BM_Factorize)->Arg(100)->Arg(200)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_SchurComplement(benchmark::State& state) {
  const Eigen::SparseMatrix<double> a = grid_laplacian(static_cast<int>(state.range(0)));
  const int n = static_cast<int>(a.rows()), k = 300;
  std::vector<Eigen::Triplet<double>> t;
  for (int c = 0; c < k; ++c) {
    const int row = static_cast<int>((static_cast<int64_t>(c) * 7919) % (n - 2));
    t.emplace_back(row, c, 1.0);
    t.emplace_back(row + 1, c, -1.0);
  }
  Eigen::SparseMatrix<double> b(n, k);
  b.setFromTriplets(t.begin(), t.end());
  param::SpdSolver solver;
  if (!solver.factorize(a).is_ok()) state.SkipWithError("factorization failed");
  for (auto _ : state) benchmark::DoNotOptimize(solver.inverse_form(b));
}
BENCHMARK(BM_SchurComplement)->Arg(100)->Arg(200)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_Metrics(benchmark::State& state) {
  Mesh m = testing::make_torus_mesh(300, 120, 1.0, 0.4);
  PointCloud c = torus_cloud(static_cast<int>(state.range(0)));
  for (auto _ : state) benchmark::DoNotOptimize(compute_metrics(m, &c));
}
BENCHMARK(BM_Metrics)->Arg(100'000)->Unit(benchmark::kMillisecond)->UseRealTime();

// The cross-field solve on the kNN graph of a 20k-point torus: arg 0 a sparse LDLT of the system,
// arg 1 conjugate gradients with the two-level preconditioner (the default above 6000 unknowns).
void BM_CrossFieldSolve(benchmark::State& state) {
  const PointCloud c = torus_cloud(20'000);
  StatusOr<FieldHalfway> h = compute_field_normals(c);
  StatusOr<std::vector<PrincipalCurvature>> curvature =
      estimate_curvature(h->unit_points, h->neighborhoods, h->result.normals, CurvatureOptions{});
  CrossFieldOptions options;
  if (state.range(0) == 0) options.max_factored_unknowns = 1 << 30;
  for (auto _ : state) {
    benchmark::DoNotOptimize(solve_cross_field(h->unit_points, h->result.normals, h->result.graph, *curvature,
                                               h->unit_spacing, options));
  }
}
BENCHMARK(BM_CrossFieldSolve)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

// The per-face field on a 40k-face torus mesh guided along its rings: arg 0 the factorization,
// arg 1 matrix-free conjugate gradients (the default when the faces are guided).
void BM_MeshFieldSolve(benchmark::State& state) {
  const Mesh tri = testing::make_torus_mesh(200, 100, 1.0, 0.4);
  StatusOr<param::TriTopology> topo = param::build_tri_topology(tri);
  std::vector<Vec3> dirs;
  for (const Vec3& p : tri.vertices) dirs.push_back(Vec3(-p.y(), p.x(), 0).normalized());
  const std::vector<double> weights(tri.vertex_count(), 1.0);
  param::MeshFieldOptions options;
  if (state.range(0) == 0) options.iterative_min_guided_share = 2;
  for (auto _ : state) benchmark::DoNotOptimize(param::solve_mesh_field(tri, *topo, dirs, weights, options, nullptr));
}
BENCHMARK(BM_MeshFieldSolve)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace quadcloud

// BENCHMARK_MAIN, after the quadcloud programs' process policy.
int main(int argc, char** argv) {
  quadcloud::limit_library_threads();
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
