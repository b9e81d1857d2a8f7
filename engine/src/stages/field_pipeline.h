// Stages 2-6 in order on a cleaned point cloud: neighbourhoods and the pruned kNN graph, normals,
// curvature and principal directions, the cross field, its singularities. What the
// parameterization (stage 7 on) consumes.
#pragma once

#include "quadcloud/engine/diagnostics.h"

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/cross_field.h"
#include "stages/curvature.h"
#include "stages/knn_graph.h"
#include "stages/normals.h"
#include "stages/singularities.h"

namespace quadcloud {

struct FieldOptions {
  int fit_k = 20;                    // neighbours queried per point for the fits (normals, curvature)
  KnnGraphOptions graph;             // the pruned graph (k = 10 of the fit neighbours by default)
  NormalOptions normals;
  CurvatureOptions curvature;
  CrossFieldOptions field;
  SingularityOptions singularities;
  // Thin parts: with a dense cloud (a KnnIndex over the full cloud the points were thinned from, in
  // the same units; the points themselves when not thinned), points with another side of the surface
  // across them (find_thin_points, lengths in the cloud's units) are oriented last (orient_normals).
  const KnnIndex* dense = nullptr;
  ThinPartOptions thin;
};

// Per-stage wall-clock seconds use StageTiming of quadcloud/engine/diagnostics.h; stage names, in
// order: "neighborhoods" (kd-tree, k nearest, spacing), "normals" (fit, unoriented graph,
// orientation), "knn_graph" (the final graph, oriented normals), "curvature", "cross_field",
// "singularities".

// Everything stages 2-6 produce. N = the input cloud's size; every per-point array is indexed like
// the input's points (dropped points keep their slot and are marked by graph.component[i] == -1).
// Lengths are in the input's units (the stages work internally on the cloud centred and scaled to a
// unit bounding-box diagonal; results are invariant under rigid motion and uniform scale).
struct FieldResult {
  int64_t points_used = 0;               // points in kept graph components
  KnnGraph graph;                        // pruned symmetric CSR graph, built with the oriented normals
  std::vector<Vec3> positions;           // N points moved along their normal onto their jet fit (denoised),
                                         // input units; stages 4-6 ran on these
  std::vector<Vec3> normals;             // N unit normals, consistently oriented, outward on closed parts
  std::vector<double> spacing;           // N local spacing (mean distance to the 6 nearest), input units
  std::vector<PrincipalCurvature> curvature;  // N; kappa in 1 / input units, kappa1 >= kappa2
  std::vector<Vec3> d1;                  // N unit tangents (d1 . n = 0), the cross field's representative;
                                         // the cross is {d1, n x d1, -d1, -n x d1}
  CrossField field;                      // angles, alignment weights, per-CSR-entry matchings and transport
  SingularityResult singularities;       // positions in input units
  OrientationReport orientation;
  std::vector<uint8_t> thin;             // N flags of find_thin_points and of crease (all 0 without options.dense)
  std::vector<uint8_t> crease;           // N flags: on an acute crease (acute_crease_frames; all 0 without options.dense)
  std::vector<StageTiming> timings;      // in order of execution
  double total_seconds = 0;
};

// compute_field() in two halves, for a caller with other work once the normals are known (the
// surrogate mesh needs the normals, not the field): stages 2-3 (neighbourhoods, normals, the graph),
// then stages 4-6 on their result. After the first half `result` holds points_used, graph,
// positions, normals, spacing, orientation, thin and the first timings; the second half adds
// curvature, d1, field, singularities and its timings, and reads only what the first half left (so
// another thread may read those fields of `result` meanwhile).
struct FieldHalfway {
  FieldResult result;
  std::vector<Vec3> unit_points;     // the denoised points, centred and scaled to a unit diagonal
  std::vector<double> unit_spacing;  // spacing in those units
  Neighborhoods neighborhoods;
  Vec3 center = Vec3::Zero();
  double diagonal = 1;
};
StatusOr<FieldHalfway> compute_field_normals(const PointCloud& cloud, const FieldOptions& options = {},
                                             Progress* progress = nullptr);
// `directions_ready`, if given, is called (on the thread running this) once `result.d1` holds the
// cross field's directions, before the singularities are found: from then on another thread may
// read d1 while this one goes on (it writes curvature, field, singularities and timings only).
Status compute_field_directions(FieldHalfway& halfway, const FieldOptions& options = {}, Progress* progress = nullptr,
                                const std::function<void()>& directions_ready = {});

// Runs stages 2-6. `cloud` should be cleaned (no NaN, no duplicates: io's clean_point_cloud); its
// normals, if any, are used when consistent. Errors: kDegenerateInput (fewer than 10 points, or no
// component left), kInvalidArgument, kCancelled (through `progress`).
StatusOr<FieldResult> compute_field(const PointCloud& cloud, const FieldOptions& options = {},
                                    Progress* progress = nullptr);

}  // namespace quadcloud
