// quadrangulate(): the engine's one entry point, point cloud -> quad mesh + triangle mesh.
//
// Li, Levy et al., "Meshless quadrangulation by global parameterization" (2011); see
// ../shared/docs/ENGINE.md for the stages.
#pragma once

#include <cstdint>
#include <vector>

#include "quadcloud/engine/diagnostics.h"
#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"

namespace quadcloud {

struct QuadrangulateOptions {
  double target_edge_length = 0;  // input units; 0 = derive from target_faces
  int target_faces = 5000;        // wanted number of quads, used when target_edge_length == 0
  bool pure_quad = false;         // true: every face a quad; false: quad-dominant
  double alignment = 1.0;         // weight of principal-direction alignment vs smoothness; 0 = smooth only
  int threads = 0;                // worker threads for parallel stages; 0 = all cores
  // The output must have the topology of the cloud's surface (components, boundary loops and chi of
  // a fine surrogate at the resolution the sampling supports) and at least a few dozen faces. When it
  // does not, the engine meshes again with shorter edges (down to 3 point spacings, or 3 noise sigmas),
  // and fails with kDegenerateInput and a reason when no size works. true: keep the asked edge length
  // (the behaviour before issue 13); a topology mismatch is then a warning, too few faces still fail.
  bool uniform_size = false;
  // When the guard meshed finer: true: one more run at that finer edge whose parameterization follows
  // a size field (the finer edge near thin parts, the asked one elsewhere), kept when it has the
  // cloud's topology too; false: the finer edge everywhere (the behaviour before the size field).
  bool graded_refinement = true;
  int relax_rounds = 6;           // rounds of angle relaxation of the final quads on the surface; 0 = none
  // The parameterization follows the cross field scaled by a conformal factor: the local edge varies
  // (within [0.5, 2] x the target, the mean edge stays the target) so that the scaled field is nearly
  // integrable and the quads squarer. The fraction of the factor applied: 0 = none (the field over
  // the one target edge everywhere), 1 = all of it.
  double conformal_scale = 0;
  // A cloud of several scans (PointCloud::scan_index): each scan is moved rigidly onto the others
  // (point-to-plane ICP, stages/register_scans.h) before meshing, when that brings them closer. false:
  // meshed as given.
  bool register_scans = true;
};

struct QuadrangulateResult {
  Mesh quads;        // quad-dominant (or pure quad) mesh, input units
  Mesh triangles;    // triangle mesh from the same parameterization
  Diagnostics diagnostics;
};

// Point cloud -> quad and triangle meshes. Never throws; `progress` may be null and is polled for
// cancellation in every stage.
StatusOr<QuadrangulateResult> quadrangulate(const PointCloud& cloud, const QuadrangulateOptions& options,
                                            Progress* progress = nullptr);

// What a streamed input keeps of the full cloud it was reduced from (quadcloud/engine/stream.h makes
// one), for the metrics: the points -> mesh distances are measured from `probes` and every distance
// is a fraction of `box`'s diagonal.
struct InputSummary {
  std::vector<Vec3> probes;  // a uniform sample of the input's points, input units
  BoundingBox box;           // of every finite input point
  int64_t points = 0;        // points read
};

// The same for a cloud reduced from a larger input (`input` not null): the meshes come from `cloud`,
// the distances of the metrics are measured against it and `input`'s probes.
StatusOr<QuadrangulateResult> quadrangulate(const PointCloud& cloud, const QuadrangulateOptions& options,
                                            Progress* progress, const InputSummary* input);

}  // namespace quadcloud
