// Surrogate triangulation: an oriented manifold triangle mesh over the subsamples of a point cloud.
//
// ENGINE.md stage 7 ("local surrogate triangulation"): meshless, no global implicit reconstruction.
// Each sample proposes the triangles of its own Delaunay umbrella in its tangent plane; triangles
// are kept by how many of their vertices agree on them, what breaks manifoldness is removed, small
// holes are closed, and the result is checked. The cut (stage 7), the seamless parameterization
// (stage 8) and the extraction (stage 9) run on this mesh, at the resolution of the samples.
#pragma once

#include <cstdint>
#include <vector>

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/knn_graph.h"
#include "stages/surface_projection.h"

namespace quadcloud {

struct SurrogateOptions {
  double spacing = 0;                // input units: the spacing s the samples were drawn at; must be > 0
  double neighbour_radius = 3.0;     // units of s: neighbours considered in a sample's tangent-plane fan
  int max_neighbours = 32;           // at most this many nearest of them
  double max_circumradius = 1.8;     // units of s: fan triangles with a larger circumcircle are not proposed
  double max_normal_angle_deg = 100; // neighbours whose normal differs more are ignored (thin parts)
  double max_plane_angle_deg = 60;   // neighbours whose offset leaves the tangent plane more are ignored
  int min_votes = 1;                 // triangles are taken by votes (3, then 2, then 1) down to this (1..3)
  double max_hole_perimeter = 40;    // units of s: boundary loops up to this length may be filled as holes,
                                     // longer ones are kept as real boundaries; 0 fills nothing
  double max_hole_gap = 0.5;         // units of s: a hole is filled only if every centre and new edge
                                     // midpoint of its fill lies this close to a cloud point (the cloud
                                     // covers it); else it is a real boundary (scan edge, open end)
  double max_hole_cap = 3;           // units of s: ... or this close to a cloud point within 1.5 max_hole_gap
                                     // of the fill's normal line (a flat fill under a curved cap, across the
                                     // base of a spike thinner than s: a fingertip, a claw, a horn)
  double max_regrow_perimeter = 12;  // units of s: a loop up to this length with no valid fill (it would fold)
                                     // loses the faces along it and is tried again (longer ones too when a
                                     // folding fill would be covered by the cloud)
  double min_component_share = 0.01; // components with fewer faces than this share of all are dropped,
                                     // unless they are pieces of surface (both of the next two):
  double min_piece_area = 16;        // units of s^2: at least this area (4 quads at the edge 2 s of the run),
  int min_piece_samples = 20;        // at least this many samples (vertices, a surface fit's worth),
  double max_piece_face_area = 1.2;  // units of s^2: faces of at most this mean area (sampled at s: a
                                     // surface's are 0.7-0.85 s^2; outliers' spread over sparse points,
                                     // 1.6-12 s^2 in the sweep's *_out1 and *_out5 clouds),
  double min_piece_gap = 2;          // units of s: and no closer than this to another component (parts
                                     // of thin handles torn off at coarse spacings lie 0.5-1 s from the
                                     // rest; separate pieces in the tests 3.8 s and more). A separate
                                     // disc of a few hundred points (a pocket's bottom whose walls were
                                     // not seen) is surface, a clump of stray points is not
  double fit_radius = 1.5;           // units of s: each sample is moved onto a local surface fit over the cloud
                                     // points this close (surface_projection.h) and takes the fit's normal,
                                     // oriented along the cloud's; denoises both. 0 = use them as they are
  double min_separation = 0.5;       // units of s: a sample the fit moved closer than this to an earlier one
                                     // (with a compatible normal) is dropped
  int flip_passes = 4;               // passes of Delaunay edge flips to improve triangle shapes; 0 = none
  // Per cloud point, or null: near an acute crease (OrientedCloud::crease). There a sample keeps its
  // own position and normal, not the fit's (one quadric does not follow the crease), and a long loop
  // may be filled as a slit (surrogate_mesh.cpp).
  const std::vector<uint8_t>* crease = nullptr;
};

// The surrogate mesh and what building it did.
struct SurrogateMesh {
  Mesh mesh;                    // triangles, counter-clockwise seen from the side the normals point to
  std::vector<int32_t> source;  // V: vertex i is cloud point source[i] (moved onto the local surface fit
                                // unless fit_radius is 0)
  std::vector<uint8_t> crease;  // V flags (with SurrogateOptions::crease, else empty): near an acute crease
  std::vector<Vec3> normals;    // V unit normals the mesh was built and oriented with (the fit's, along
                                // the cloud's normals; the cloud's own when fit_radius is 0)
  int64_t faces_proposed = 0;   // distinct triangles proposed by the fans
  int64_t faces_voted_in = 0;   // of those, accepted by votes
  int64_t faces_dropped = 0;    // proposed with enough votes but rejected (would overlap a kept face)
  int64_t nonmanifold_fixes = 0;  // faces removed to make vertices manifold
  int64_t holes_filled = 0;       // boundary loops closed
  int64_t hole_faces_added = 0;   // faces added by closing them
  int64_t hole_faces_removed = 0; // faces removed around loops that had no valid fill, before a retry
  int64_t holes_uncovered = 0;    // loops within max_hole_perimeter left open as real boundaries: the cloud
                                  // does not cover their fill
  int64_t holes_unfillable = 0;   // loops within max_hole_perimeter left open: every fill would fold, face
                                  // against the normals or repeat an edge
  int64_t edge_flips = 0;         // Delaunay flips done
  int64_t components_dropped = 0; // small components removed
  int64_t small_pieces_kept = 0;  // components under min_component_share kept as pieces of surface
  int64_t faces_in_dropped_components = 0;
  int64_t samples_merged = 0;     // samples dropped by min_separation after the surface fit
  int64_t samples_unused = 0;     // samples no kept face uses (not vertices of `mesh`)
  std::vector<int32_t> boundary_vertices;  // vertices of `mesh` on a boundary edge (one face), increasing
  int boundary_loops = 0;         // of the final mesh
  int components = 0;             // of the final mesh
};

// Build the surrogate triangle mesh over `samples` (indices into `cloud`, e.g. from
// subsample_poisson at options.spacing). `cloud` must have oriented unit normals.
// Guarantees on success: every edge used by one or two faces, in opposite directions; every vertex
// a single disk or half-disk fan; no face with a repeated vertex; faces oriented by the normals.
// Errors: kInvalidArgument (no normals, bad indices or options), kDegenerateInput (no faces could be
// made), kInternal (a verification failed), kCancelled (stage "surrogate_mesh").
StatusOr<SurrogateMesh> build_surrogate_mesh(const PointCloud& cloud, const std::vector<int32_t>& samples,
                                             const SurrogateOptions& options, Progress* progress = nullptr);
// Same with a KnnIndex over cloud.positions the caller already has (else one is built for the
// hole test).
StatusOr<SurrogateMesh> build_surrogate_mesh(const PointCloud& cloud, const KnnIndex& cloud_index,
                                             const std::vector<int32_t>& samples, const SurrogateOptions& options,
                                             Progress* progress = nullptr);

}  // namespace quadcloud
