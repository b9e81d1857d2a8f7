// mesh_field: a smooth 4-RoSy cross field on a triangle mesh (stage 5 on the surrogate mesh).
//
// Face-based: one cross per face, so that the parameterization (whose gradients are constant per
// face) can follow it directly, and singularities land on vertices, where the cut passes and
// where the mixed-integer rounding puts them on integer points (as in MIQ, Bommes et al. 2009).
// One global sparse solve in the power-vector form of Knoppel et al. 2013: z_f = exp(4 i theta_f),
// smoothness sum over interior edges |z_g - exp(4 i transport) z_f|^2, plus a soft alignment
// toward per-vertex guide directions. With no guide at all, the smoothest field (smallest
// eigenvector, by inverse iteration). Then the period jumps per edge and the vertex indices.
#pragma once

#include <vector>

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/param_types.h"

namespace quadcloud::param {

// Halfedge connectivity of `mesh`. Fails (kDegenerateInput) on non-triangles, out-of-range or
// repeated indices, edges with more than two faces, inconsistent orientation, non-manifold vertices.
StatusOr<TriTopology> build_tri_topology(const Mesh& mesh);

// Face -> connected component across interior edges (`comp`, F entries); returns the count.
int face_components(const TriTopology& topo, std::vector<int>& comp);

struct MeshFieldOptions {
  // Weight of the guide term relative to the smoothness term (per face, guide weights in [0, 1]).
  // 0 = smoothest field, ignoring the guide.
  double alignment = 1.0;
  // Weight pulling boundary faces toward their boundary edge (so that quads run along open
  // boundaries). 0 = free boundary.
  double boundary_alignment = 1.0;
  // When at least this share of the faces carries a guide or boundary weight, the system is well
  // conditioned (the data term bounds its smallest eigenvalue) and is solved by conjugate gradients
  // from the guide itself; otherwise, or if CG does not converge, by a sparse factorization.
  // Above 1: always the factorization.
  double iterative_min_guided_share = 0.9;
  double iterative_tolerance = 1e-6;  // relative residual |b - A z| / |b|
  int iterative_max_iterations = 1000;
};

// Cross field on `mesh`. `guide_dirs`: V tangent directions (any length, zero = none) and
// `guide_weights`: V weights >= 0 (0 = free); both may be empty (no guide). Vertex normals are not
// needed: the field lives in the face planes. Deterministic.
StatusOr<CrossField> solve_mesh_field(const Mesh& mesh, const TriTopology& topo,
                                      const std::vector<Vec3>& guide_dirs,
                                      const std::vector<double>& guide_weights,
                                      const MeshFieldOptions& options, Progress* progress);

// Recompute `field.matching` and `field.index4` from `field.angle` (after solving or combing).
void update_matchings(const TriTopology& topo, const Mesh& mesh, CrossField& field);

// Unit direction d1 of face f in 3D.
Vec3 field_direction(const CrossField& field, int f);

}  // namespace quadcloud::param
