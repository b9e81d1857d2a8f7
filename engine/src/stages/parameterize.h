// parameterize: seamless global parameterization of a cut triangle mesh, and the entry point of
// part B of the engine, triangle mesh -> quad mesh (stages 5-9 on the surrogate mesh).
//
// MIQ (Bommes, Zimmer, Kobbelt 2009): per wedge (u, v) minimizing
//   sum_f area_f * weight_f * (|grad u - d1_f / h|^2 + |grad v - d2_f / h|^2)
// with d1, d2 = n x d1 the combed cross field, h the target edge length; across every seam edge
// x(g side) = R^k x(f side) + t with k the field's quarter turns and t an integer translation;
// singular vertices at integer points; on open boundaries the coordinate across the boundary
// constant and integer per boundary edge (quads run along it). Integers by greedy rounding
// (rounding.h). Foldovers (flipped or degenerate uv triangles) are repaired by stiffening those
// faces and their neighbours and re-solving with the integers kept, a few rounds.
#pragma once

#include <array>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "quadcloud/engine/diagnostics.h"
#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/conformal_scale.h"
#include "stages/param_types.h"
#include "stages/rounding.h"

namespace quadcloud {

struct ParamOptions {
  double target_edge_length = 0;   // h, mesh units; must be > 0
  double alignment = 0.1;          // guide weight vs field smoothness (per face); 0 = smoothest field
  double boundary_alignment = 1;   // pull of boundary faces' crosses toward the boundary; 0 = free
  bool pure_quad = false;          // true: parameterize at 2 h and split every face into quads
  int foldover_repair_rounds = 4;  // stiffen-and-resolve rounds while uv triangles are flipped
  double stiffening = 4.0;         // weight factor per round on flipped faces and their neighbours
  // Set: fit the gradients to the cross field scaled by e^-s, s the conformal log-scale that makes it
  // closest to integrable (conformal_scale.h; its strength, limits), instead of to the field / h
  // everywhere.
  std::optional<param::ConformalScaleOptions> conformal;
  // F (one per triangle) or empty: a size field, the wanted local edge over target_edge_length per
  // face (size_field.h); it multiplies into the conformal scale's face_scale.
  std::vector<double> face_scale;
  param::RoundingOptions rounding; // greedy rounding batches
};

// A singular vertex of the triangle mesh's cross field.
struct ParamSingularity {
  int vertex = -1;  // index into the triangle mesh
  int index4 = 0;   // 4 x index: +1 valence 3, -1 valence 5, ...
};

// Counts of what the stages did (export_counts() copies them into Diagnostics::counts).
struct ParamCounts {
  int singularities_plus = 0, singularities_minus = 0;  // vertices with index4 > 0 / < 0
  int cut_edges = 0;               // interior cut edges
  double cut_length = 0;           // their total length, mesh units
  int wedges = 0;                  // vertex copies after the cut
  int integer_variables = 0;       // free integers to round (translations, singular and boundary coords)
  int rounded_integers = 0;        // of them fixed by rounding (all, unless the solve failed)
  int rounding_solves = 0;         // sparse factorizations, including the repair rounds
  int rounding_batches = 0;        // rounding batches (dense Schur-complement re-solves)
  double max_rounding_offset = 0;  // largest |y - round(y)| among rounded integers
  int inconsistent_constraints = 0;
  int foldovers_before = 0;        // flipped or degenerate uv triangles after rounding
  int foldovers_after = 0;         // left after repair
  int repair_rounds = 0;           // stiffening rounds used
  int grid_vertices = 0;           // integer points found on the triangles
  int traces_failed = 0;           // iso-line traces that did not reach a grid point (or not back)
  int faces_dropped = 0;           // face cycles dropped (too long, inconsistent)
  int digons_removed = 0;          // 2-edge cycles removed (foldovers), the mesh stays closed
  int cycles_split = 0;            // cycles through a vertex twice, split into simple faces
  int quads = 0, non_quads = 0;    // faces of the output, before the pure-quad split
  // The conformal scale (ParamOptions::conformal; all 1 without it): the range of the local
  // edge over h on the triangles, and the field's curl (field_curl()) unscaled and scaled.
  double conformal_min_scale = 1, conformal_max_scale = 1;
  int conformal_clamped_vertices = 0;
  double field_curl_unscaled = 0, field_curl_scaled = 0;
};

struct ParamResult {
  Mesh quads;       // oriented polygon mesh: quads, rare non-quads (none with pure_quad), mesh units
  Mesh triangles;   // `quads` with every face triangulated (quads by the shorter diagonal)
  // 3F per-corner (u, v) of the triangle mesh, in grid units (1 = one quad edge; the integer
  // iso-lines are the quad edges), in the chart of the corner's face.
  std::vector<std::array<double, 2>> corner_uv;
  std::vector<ParamSingularity> singularities;  // sorted by vertex
  ParamCounts counts;
  std::vector<std::string> warnings;            // one line each
  std::vector<StageTiming> timings;             // mesh_field, cut, [conformal_scale,] parameterize, extract_quads
};

// Adds every field of `counts` to `out` under "param_<field name>" (e.g. "param_foldovers_after").
void export_counts(const ParamCounts& counts, std::map<std::string, double>& out);

// Triangle mesh (manifold, oriented, open or closed) -> quad mesh by a seamless parameterization.
// `vertex_normals`: V (unused by the field, which lives in the face planes; may be empty).
// `guide_dirs`: V tangent directions (zero = none), `guide_weights`: V >= 0 (0 = free); both may be
// empty. Never throws; deterministic (same input, same output bytes); polls `progress` (may be null).
StatusOr<ParamResult> parameterize_and_extract(const Mesh& tri, const std::vector<Vec3>& vertex_normals,
                                               const std::vector<Vec3>& guide_dirs,
                                               const std::vector<double>& guide_weights,
                                               const ParamOptions& options, Progress* progress);

namespace param {

struct SeamlessOptions {
  double edge_length = 1;  // h, mesh units
  int repair_rounds = 4;
  double stiffening = 4.0;
  // Shrink h by the ratio measured on a relaxed solve (sqrt of uv area over target area, clamped
  // to [0.5, 1]) so that curl in the field does not make the quads larger than asked.
  bool compensate_scale = true;
  // F: the local edge at each face in units of edge_length (the gradients fit d1, d2 / (h scale));
  // empty = 1 everywhere. A conformal factor (conformal_scale.h), times a size field if any.
  std::vector<double> face_scale;
  RoundingOptions rounding;
};

struct SeamlessResult {
  std::vector<std::array<double, 2>> corner_uv;  // 3F, grid units
  ExactParam exact;                              // the same, fixed point, exact transitions
  RoundingStats rounding;
  int foldovers_before = 0, foldovers_after = 0, repair_rounds = 0;
  int translations_off_integer = 0;  // seam translations not within 1e-3 of an integer
  double scale_compensation = 1.0;   // factor applied to h (see compensate_scale)
};

// Seamless parameterization of the cut mesh with mixed-integer rounding and foldover repair.
StatusOr<SeamlessResult> solve_seamless(const Mesh& mesh, const TriTopology& topo, const CrossField& field,
                                        const CutMesh& cut, const SeamlessOptions& options,
                                        Progress* progress);

// Flipped or degenerate uv triangles among `corner_uv` (3F), given the faces' 3D areas.
int count_foldovers(const std::vector<std::array<double, 2>>& corner_uv, const std::vector<double>& area,
                    double edge_length, std::vector<char>* flipped);

}  // namespace param
}  // namespace quadcloud
