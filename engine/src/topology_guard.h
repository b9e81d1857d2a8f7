// The topology guard of quadrangulate(): what the cloud's surface is at the resolution its sampling
// supports, and whether a mesh is that surface (issue 13: "never a silent bad mesh").
//
// A uniform target edge h cannot resolve a handle, tunnel, gap between sheets or thin part narrower
// than about 2h: the surrogate closes or tears it. The reference is a surrogate triangulation of the
// same oriented cloud at a fine spacing (about the spacing of the surrogate at the smallest edge the
// engine allows, 1.5 point spacings, or coarser for noise and for very large clouds); its components,
// boundary loops and Euler characteristic are the cloud's topology. quadrangulate() compares every
// result with it, meshes finer where they differ, and fails with a reason when nothing finer works.
#pragma once

#include <string>
#include <vector>

#include "quadcloud/engine/metrics.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/knn_graph.h"
#include "stages/surrogate_mesh.h"

namespace quadcloud {

// Boundary loops of the reference shorter than this many sample spacings are gaps in its sampling,
// not boundaries of the surface: the topology counts them as filled. The surrogate's own limit for
// regrowing a loop (max_regrow_perimeter); at its hole limit (40) the open ends of a 10k-point tube
// (35 spacings around) counted as holes.
constexpr double kShortLoopSpacings = 12;

struct CloudTopology {
  int components = 0;
  int boundary_loops = 0;       // long loops only (the surface's boundaries)
  int euler = 0;                // with the short loops filled
  int short_loops = 0;          // loops counted as filled
  std::vector<Vec3> boundary;   // vertices of the long loops (the real boundaries)
  double spacing = 0;  // sample spacing of the reference surrogate (units of the cloud)
  int vertices = 0;    // its vertices
  double genus() const { return (2.0 * components - euler - boundary_loops) / 2.0; }
};

// The topology of a surrogate of `oriented` (unit oriented normals) at `options.spacing`.
// Errors: those of subsample_poisson and build_surrogate_mesh.
StatusOr<CloudTopology> estimate_cloud_topology(const PointCloud& oriented, const KnnIndex& index,
                                                const SurrogateOptions& options, Progress* progress = nullptr);

// The topology of a surrogate that was already built (at `spacing`).
CloudTopology topology_of(const SurrogateMesh& surrogate, double spacing);

// True when `mesh` is a manifold with the components, loops and chi of `reference`.
bool topology_matches(const TopologyReport& mesh, const CloudTopology& reference);

// "chi -4, 2 boundary loops, 1 component" for messages.
std::string describe(int euler, int loops, int components);
std::string describe(const TopologyReport& t);
std::string describe(const CloudTopology& t);

}  // namespace quadcloud
