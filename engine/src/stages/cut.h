// cut: combs the cross field and cuts the mesh into a topological disk (stage 7 on the surrogate mesh).
//
// Tree-cotree: a breadth-first spanning tree of the dual graph (faces across interior edges)
// combs the field, so that the period jump is 0 across every tree edge; the primal edges the tree
// does not cross, with the boundary, form a graph that contains the 2g handle loops (and paths
// joining the boundary loops); pruning its dangling branches back to the singular vertices leaves
// the cut graph. The cut surface is verified to be a disk per component (chi = 1), and on closed
// meshes the singularity indices are checked against Poincare-Hopf (sum = chi).
#pragma once

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/param_types.h"

namespace quadcloud::param {

// Combs `field` in place (angles turned by quarter turns, matchings recomputed: non-zero only
// across cut edges) and returns the cut: cut edges, wedges per corner, seams with their rotations.
// Fails with kDegenerateInput when the topology checks fail (chi of the cut surface, Poincare-Hopf).
StatusOr<CutMesh> cut_to_disk(const Mesh& mesh, const TriTopology& topo, CrossField& field,
                              Progress* progress);

}  // namespace quadcloud::param
