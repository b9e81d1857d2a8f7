#include "stages/working_cloud.h"

#include <algorithm>
#include <optional>
#include <utility>

#include "parallel.h"
#include "stages/subsample.h"
#include "stages/surface_projection.h"

namespace quadcloud {

PointCloud subset(const PointCloud& cloud, std::vector<int32_t> keep) {
  std::sort(keep.begin(), keep.end());
  PointCloud out;
  out.positions.reserve(keep.size());
  for (int32_t i : keep) {
    out.positions.push_back(cloud.positions[i]);
    if (cloud.has_normals()) out.normals.push_back(cloud.normals[i]);
  }
  return out;
}

double working_spacing(const FullCloud& cloud, double h) {
  const double spacing = kWorkingSpacingPerEdge * h;
  if (spacing > kThinningDensityRatio * cloud.spacing || (cloud.noisy && spacing > cloud.spacing)) return spacing;
  return 0;
}

StatusOr<PointCloud> make_working_cloud(const FullCloud& cloud, double spacing, Progress* progress) {
  PointCloud working;
  if (spacing > 0) {
    SubsampleOptions thin;
    thin.spacing = spacing;
    QC_ASSIGN_OR_RETURN(std::vector<int32_t> keep, subsample_poisson(cloud.points, thin, progress));
    working = subset(cloud.points, std::move(keep));
  } else {
    working = cloud.points;
  }
  if (cloud.noisy) {
    // The field stages fit over a few working points: give them points on the surface.
    SurfaceProjectionOptions denoise;
    denoise.radius = cloud.noise_fit_radius;
    denoise.max_k = kNoiseFitMaxNeighbours;
    QC_ASSIGN_OR_RETURN(working.positions, project_to_surface(cloud.index, working.positions, denoise, progress));
  }
  return working;
}

FieldOptions working_field_options(const FullCloud& cloud, double h) {
  FieldOptions options;
  if (!cloud.noisy) {
    options.dense = &cloud.index;
    options.thin.radius = kThinPartRadiusPerEdge * h;
    options.thin.min_offset = kThinPartMinOffsetInSpacings * cloud.spacing;
  }
  return options;
}

void OrientedCloud::export_to(Diagnostics& diag) const {
  if (!thin_parts_refit) return;
  diag.counts["thin_part_working_points"] = static_cast<double>(thin.working_thin);
  diag.counts["thin_part_points_refit"] = static_cast<double>(thin.points_refit);
  diag.counts["thin_part_points_flipped"] = static_cast<double>(thin.points_flipped);
}

StatusOr<WorkingNearest> nearest_working_points(const FullCloud& cloud, const PointCloud& working) {
  const std::size_t n = cloud.points.size();
  WorkingNearest out;
  if (working.size() == n) {
    out.nearest.resize(n);
    for (std::size_t i = 0; i < n; ++i) out.nearest[i] = static_cast<int32_t>(i);
    return out;
  }
  QC_ASSIGN_OR_RETURN(KnnIndex index, KnnIndex::build(working.positions));
  // Queried in the full index's spatial order (cloud.index is over cloud.points.positions).
  out.nearest = nearest_of_each(cloud.index, index);
  out.index.emplace(std::move(index));
  return out;
}

StatusOr<OrientedCloud> transfer_normals(const FullCloud& cloud, WorkingNearest nearest, const FieldResult& field,
                                         double h) {
  const std::size_t n = cloud.points.size();
  OrientedCloud out;
  out.nearest_working = std::move(nearest.nearest);
  // The copy and the gather on every core: they first touch 2 x 24 MB at 1M points, and on this
  // VM a fresh page costs 5-20 us (resize() of Vec3 writes nothing: Eigen leaves them unset).
  out.cloud.positions.resize(n);
  out.cloud.normals.resize(n);
  parallel_for_chunks(static_cast<int64_t>(n), [&](int64_t begin, int64_t end) {
    std::copy(cloud.points.positions.begin() + begin, cloud.points.positions.begin() + end,
              out.cloud.positions.begin() + begin);
    for (int64_t i = begin; i < end; ++i) out.cloud.normals[i] = field.normals[out.nearest_working[i]];
  }, 1 << 14);
  std::vector<Vec3> crease_points;
  for (std::size_t w = 0; w < field.crease.size(); ++w) {
    if (field.crease[w]) crease_points.push_back(field.positions[w]);
  }
  if (!crease_points.empty()) {
    QC_ASSIGN_OR_RETURN(const KnnIndex crease_index, KnnIndex::build(std::move(crease_points)));
    const double reach2 = kCreaseReachPerEdge * kCreaseReachPerEdge * h * h;
    out.crease.assign(n, 0);
    parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
      int32_t q = 0;
      double d2 = 0;
      out.crease[i] = crease_index.knn(cloud.points.positions[i], 1, &q, &d2) == 1 && d2 <= reach2;
    }, 1024);
  }
  if (!cloud.noisy) {
    ThinPartOptions thin_parts;
    thin_parts.margin = kThinPartMarginPerEdge * h;
    QC_RETURN_IF_ERROR(refit_thin_parts(cloud.index, nearest.index ? *nearest.index : cloud.index, field.thin,
                                        out.nearest_working, thin_parts, out.cloud.normals, &out.thin,
                                        out.crease.empty() ? nullptr : &out.crease));
    out.thin_parts_refit = true;
  }
  return out;
}

StatusOr<OrientedCloud> transfer_normals(const FullCloud& cloud, const PointCloud& working, const FieldResult& field,
                                         double h) {
  QC_ASSIGN_OR_RETURN(WorkingNearest nearest, nearest_working_points(cloud, working));
  return transfer_normals(cloud, std::move(nearest), field, h);
}

}  // namespace quadcloud
