// extract_quads: the quad mesh of the integer iso-lines of a seamless parameterization (stage 9),
// QEx-style (Ebke, Bommes, Chen, Kobbelt 2013), in exact fixed-point arithmetic.
//
// 1. Grid vertices: the integer points (u, v) of every triangle's chart, classified exactly as lying
//    on a mesh vertex, in an edge or inside a face, each found once (charts of neighbouring faces
//    differ by exact rotations and integer translations, so an edge's points agree on both sides).
// 2. Ports: the outgoing iso-line directions of each grid vertex, in counter-clockwise order
//    around it (3 at a valence-3 singularity, 5 at a valence-5 one), each owned by the face whose
//    half-open sector contains it.
// 3. Tracing: from each port, walk the iso-line through the triangles (across seams by the
//    transitions, through mesh vertices by their sectors) to the next grid vertex. Links that are
//    not traced the same way back (foldovers) are dropped.
// 4. Faces: cycles of links, turning left at each vertex; cycles that cross an open boundary
//    (outside) and ones longer than 64 are dropped, digons removed, cycles through a vertex twice
//    split into simple faces.
// Positions: barycentric interpolation on the triangle holding each grid vertex.
#pragma once

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/param_types.h"

namespace quadcloud::param {

struct ExtractStats {
  int grid_vertices = 0;   // integer points found
  int ports = 0;           // outgoing iso-line directions
  int traces_failed = 0;   // traces that left the surface, met a flipped triangle, or were not symmetric
  int faces_dropped = 0;   // face cycles dropped (too long, degenerate, inconsistent)
  int outside_cycles = 0;  // walks that left through an open boundary (the outside, not a face)
  int digons_removed = 0;  // 2-edge cycles (foldovers): removed, their neighbours then share an edge
  int cycles_split = 0;    // cycles through a vertex twice, split into simple faces
};

// Oriented polygon mesh (mostly quads) of the iso-lines of `param` on `tri`; unused grid vertices
// are removed. Fails only on cancellation or when the grid is absurdly large (> 20M points).
StatusOr<Mesh> extract_quads(const Mesh& tri, const TriTopology& topo, const ExactParam& param,
                             ExtractStats* stats, Progress* progress);

// Every n-gon split into n quads (edge midpoints, face centroid): a pure quad mesh with half the
// edge length. Orientation kept.
Mesh split_into_quads(const Mesh& polys);

// Quads split along their shorter diagonal, other polygons fanned from their first vertex.
Mesh triangulate_polygons(const Mesh& polys);

}  // namespace quadcloud::param
