#include "stages/field_pipeline.h"

#include <chrono>
#include <cmath>
#include <exception>
#include <functional>
#include <string>
#include <utility>

namespace quadcloud {
namespace {

class Stopwatch {
 public:
  double lap() {
    const auto now = std::chrono::steady_clock::now();
    const double s = std::chrono::duration<double>(now - last_).count();
    last_ = now;
    return s;
  }

 private:
  std::chrono::steady_clock::time_point last_ = std::chrono::steady_clock::now();
};

StatusOr<FieldHalfway> run_first_half(const PointCloud& cloud, const FieldOptions& options, Progress* progress) {
  const std::size_t n = cloud.size();
  if (n < 10) return Status(StatusCode::kDegenerateInput, "neighborhoods", "fewer than 10 points");
  const BoundingBox box = bounding_box(cloud.positions);
  const double diag = box.diagonal();
  if (!(diag > 0) || !std::isfinite(diag)) {
    return Status(StatusCode::kDegenerateInput, "neighborhoods", "all points coincide or are not finite");
  }
  const Vec3 center = 0.5 * (box.min + box.max);
  std::vector<Vec3> pts(n);
  for (std::size_t i = 0; i < n; ++i) pts[i] = (cloud.positions[i] - center) / diag;

  FieldHalfway h;
  FieldResult& r = h.result;
  Stopwatch clock;
  auto timed = [&](const char* stage) { r.timings.push_back({stage, clock.lap()}); };

  QC_ASSIGN_OR_RETURN(KnnIndex index, KnnIndex::build(pts));
  // With options.dense the crease frames' kCreaseNeighbours nearest come from the same queries.
  std::vector<int32_t> crease_nearest;
  QC_ASSIGN_OR_RETURN(Neighborhoods nb, compute_neighborhoods(index, options.fit_k, progress,
                                                              options.dense != nullptr ? kCreaseNeighbours : 0,
                                                              &crease_nearest));
  std::vector<double> spacing = local_spacing(nb, 6);
  timed("neighborhoods");

  // Normals, and the points moved onto their jets: the later stages work on this denoised copy.
  std::vector<Vec3> raw = pts;
  QC_ASSIGN_OR_RETURN(std::vector<Vec3> normals, estimate_normals(raw, nb, options.normals, progress, &pts));
  KnnGraphOptions unoriented = options.graph;
  unoriented.normals_oriented = false;
  QC_ASSIGN_OR_RETURN(KnnGraph first, build_knn_graph(pts, nb, normals, spacing, unoriented, progress));
  r.thin.assign(n, 0);
  if (options.dense != nullptr) r.thin = find_thin_points(*options.dense, cloud.positions, normals, options.thin);
  // Acute creases: their signs decided on their faces' normals; on a clean cloud their points are
  // refit like the thin parts' (transfer_normals: the full cloud's normals near them).
  // Only there: under noise two planes do not fit a neighbourhood better than one.
  const std::vector<CreaseFrame> creases = options.dense != nullptr ? acute_crease_frames(index, &crease_nearest) : std::vector<CreaseFrame>(n);
  std::vector<int32_t>().swap(crease_nearest);
  r.crease.assign(n, 0);
  bool any_crease = false;
  for (std::size_t i = 0; i < n; ++i) {
    if (creases[i].own.squaredNorm() > 0) r.thin[i] = r.crease[i] = 1, any_crease = true;
  }
  // Without crease points the propagation's agreement is the plain |n_i . n_j| (crease_agreement).
  QC_RETURN_IF_ERROR(orient_normals(pts, first, spacing, cloud.has_normals() ? cloud.normals : std::vector<Vec3>{},
                                    options.normals, normals, &r.orientation, progress,
                                    options.dense != nullptr ? &r.thin : nullptr, any_crease ? &creases : nullptr));
  for (std::size_t i = 0; any_crease && i < n; ++i) {
    if (r.crease[i]) normals[i] = rounded_normal(creases[i], normals[i]);
  }
  find_orientation_seam(pts, first, nb, spacing, normals, r.crease, r.orientation);
  timed("normals");

  KnnGraphOptions oriented = options.graph;
  oriented.normals_oriented = true;
  QC_ASSIGN_OR_RETURN(r.graph, build_knn_graph(pts, nb, normals, spacing, oriented, progress));
  if (r.graph.num_components == 0) {
    // Every piece of the neighbour graph is below the size a surface patch needs: the points are too
    // few, or too scattered (no neighbours that agree on a tangent plane), to describe a surface.
    const KnnGraph& g = r.graph;
    return Status(StatusCode::kDegenerateInput, "knn_graph",
                  "the " + std::to_string(n) + " points do not sample a surface: their neighbour graph falls " +
                      "apart into " + std::to_string(g.dropped_components) + " pieces of at most " +
                      std::to_string(g.largest_dropped) + " points, and a piece needs at least " +
                      std::to_string(g.min_component_size) + " points whose neighbours lie on a common " +
                      "tangent plane; give a cloud sampled densely over the surface (a few thousand " +
                      "points or more)");
  }
  timed("knn_graph");

  // The input's units for the result; the unit-frame copies for the second half.
  for (std::size_t i = 0; i < n; ++i) r.points_used += r.graph.active(i) ? 1 : 0;
  r.positions.resize(n);
  for (std::size_t i = 0; i < n; ++i) r.positions[i] = pts[i] * diag + center;
  r.spacing.resize(n);
  for (std::size_t i = 0; i < n; ++i) r.spacing[i] = spacing[i] * diag;
  r.normals = std::move(normals);
  h.unit_points = std::move(pts);
  h.unit_spacing = std::move(spacing);
  h.neighborhoods = std::move(nb);
  h.center = center;
  h.diagonal = diag;
  return h;
}

Status run_second_half(FieldHalfway& h, const FieldOptions& options, Progress* progress,
                       const std::function<void()>& directions_ready) {
  FieldResult& r = h.result;
  Stopwatch clock;
  std::vector<StageTiming> timings;
  auto timed = [&](const char* stage) { timings.push_back({stage, clock.lap()}); };
  QC_ASSIGN_OR_RETURN(std::vector<PrincipalCurvature> curvature,
                      estimate_curvature(h.unit_points, h.neighborhoods, r.normals, options.curvature, progress));
  timed("curvature");

  QC_ASSIGN_OR_RETURN(CrossField field, solve_cross_field(h.unit_points, r.normals, r.graph, curvature,
                                                          h.unit_spacing, options.field, progress));
  timed("cross_field");
  r.d1 = field.d1;
  if (directions_ready) directions_ready();

  QC_ASSIGN_OR_RETURN(SingularityResult singularities,
                      find_singularities(h.unit_points, r.normals, r.graph, h.neighborhoods, field, h.unit_spacing,
                                         options.singularities, progress));
  timed("singularities");

  // Back to the input's units.
  for (Singularity& s : singularities.singularities) s.position = s.position * h.diagonal + h.center;
  for (PrincipalCurvature& c : curvature) {
    c.kappa1 /= h.diagonal;
    c.kappa2 /= h.diagonal;
  }
  r.curvature = std::move(curvature);
  r.field = std::move(field);
  r.singularities = std::move(singularities);
  r.timings.insert(r.timings.end(), timings.begin(), timings.end());
  return Status::ok();
}

template <typename F>
auto guarded(F&& body) -> decltype(body()) {
  try {
    return body();
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, "field", "out of memory");
  } catch (const std::exception& e) {
    return Status(StatusCode::kInternal, "field", e.what());
  }
}

}  // namespace

StatusOr<FieldHalfway> compute_field_normals(const PointCloud& cloud, const FieldOptions& options, Progress* progress) {
  return guarded([&]() -> StatusOr<FieldHalfway> { return run_first_half(cloud, options, progress); });
}

Status compute_field_directions(FieldHalfway& halfway, const FieldOptions& options, Progress* progress,
                                const std::function<void()>& directions_ready) {
  return guarded([&]() -> Status { return run_second_half(halfway, options, progress, directions_ready); });
}

StatusOr<FieldResult> compute_field(const PointCloud& cloud, const FieldOptions& options, Progress* progress) {
  const auto start = std::chrono::steady_clock::now();
  QC_ASSIGN_OR_RETURN(FieldHalfway halfway, compute_field_normals(cloud, options, progress));
  QC_RETURN_IF_ERROR(compute_field_directions(halfway, options, progress));
  FieldResult r = std::move(halfway.result);
  r.total_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return r;
}

}  // namespace quadcloud
