// Angle relaxation of the final quad mesh on the point-set surface (stage 9, after the clean-up).
//
// The parameterization places the vertices at the integer iso-lines of (u, v); rounding, the
// foldover repair and the projection onto the surface leave corner angles away from 90 degrees. Each
// round moves every interior vertex whose faces are all quads tangentially toward the position that
// makes its quads squares (per quad v, a, b, c, counter-clockwise: the point of the square over the
// diagonal a-c, v = (a + c) / 2 + n x (c - a) / 2, averaged over the quads), then projects it back
// onto the point-set surface. A move is taken only if no incident quad loses a convex corner or gets
// a worse smallest corner sine than before (flip-free); the connectivity, so the valences, never
// change. Boundary vertices and vertices of non-quad faces stay where they are. A vertex whose quads'
// normals spread by more than 35 degrees, where the cloud around it is not one smooth sheet (the
// surface variation of its cloud points within one edge at least 0.02), is on a crease: with
// exactly two crease edges (quads bending over 35 degrees across them) it slides only along them
// and is not projected (the point-set surface rounds the edge); otherwise it is a corner and stays.
// The vertices of filled holes (options.filled) are never taken for crease or corner vertices.
// After `rounds` rounds, up to `extra_rounds` more run while each still lowers the angle RMS by
// 1% (a slowly converging mesh, like a sphere's, gets them; one near its best does not). When the
// angle RMS comes out worse than it went in, the moves are undone (when the first round already
// made it worse, no more rounds run). Then every projected
// vertex moves a fifth of the way along its normal to the height where its quads fit the cloud
// points around it in least squares (a mesh on the point-set surface has its chords inside every
// convex bend), and a vertex whose 16 nearest cloud points fit its quads more than 10% worse than
// where it started goes back.
#pragma once

#include <vector>

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/knn_graph.h"
#include "stages/surface_projection.h"

namespace quadcloud {

struct RelaxQuadsOptions {
  int rounds = 6;           // relaxation rounds (each: move all, then project all); 0 = none
  int extra_rounds = 30;    // more rounds, each only while the last lowered the angle RMS by
  double extra_round_gain = 0.01;  // ... at least this fraction of it
  double step = 0.5;        // fraction of the way to the target per round (0..1]
  SurfaceProjectionOptions projection;  // how vertices go back onto the surface after each round
  // Vertices of filled holes (CleanMeshReport::filled_vertices): never taken for crease or corner
  // vertices (the fill's quads bend because the fill is rough, not because the surface does).
  std::vector<int32_t> filled;
};

struct RelaxQuadsReport {
  int vertices_moved = 0;     // vertices moved in the last round
  int rounds = 0;             // rounds run (one when the first raised the angle RMS: then no more)
  int moves_rejected = 0;     // moves refused in all rounds (a corner would fold or get sharper)
  double angle_rms_before_deg = 0, angle_rms_after_deg = 0;  // RMS corner-angle deviation of the quads
  bool reverted = false;      // the relaxed angles were worse: the mesh was left as it came
  int heights_fitted = 0;     // vertices moved along their normal to fit the cloud points around them
  int moves_reverted = 0;     // vertices put back at the end (the cloud around them fit their faces worse)
  int crease_vertices = 0;    // vertices on a sharp crease: moved only along it, not projected
  int corner_vertices = 0;    // vertices at a corner (or an unclear crease): not moved
  int filled_vertices = 0;    // movable vertices of filled holes (options.filled), not tested for creases
};

// Relax `mesh` (vertices in the units of `index`'s points) in place. Deterministic.
// Errors: kInvalidArgument (bad options), kCancelled (stage "relax").
Status relax_quads(Mesh& mesh, const KnnIndex& index, const RelaxQuadsOptions& options,
                   RelaxQuadsReport* report = nullptr, Progress* progress = nullptr);

// RMS of (corner angle - 90 deg) over the corners of the quads of `mesh`, degrees.
double quad_angle_rms_deg(const Mesh& mesh);

}  // namespace quadcloud
