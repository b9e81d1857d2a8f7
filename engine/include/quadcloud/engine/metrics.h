// Mesh quality metrics: the table of ENGINE.md ("Quality metrics"), computed on any polygon mesh.
#pragma once

#include <map>
#include <optional>
#include <vector>

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/point_cloud.h"

namespace quadcloud {

// Combinatorial facts of a polygon mesh. Edges are undirected vertex pairs used by >= 1 face.
struct TopologyReport {
  int vertices = 0;              // vertices used by at least one face
  int unreferenced_vertices = 0; // vertices no face uses (not counted in `vertices`)
  int edges = 0;
  int faces = 0;
  int boundary_edges = 0;        // used by exactly one face
  int nonmanifold_edges = 0;     // used by more than two faces
  int nonmanifold_vertices = 0;  // vertices whose face fan is not a single disk or half-disk
  int degenerate_faces = 0;      // faces with < 3 vertices or a repeated vertex
  int boundary_loops = 0;
  int components = 0;            // connected by shared edges
  int euler = 0;                 // chi = V - E + F
  double genus = 0;              // (2 * components - chi - loops) / 2; a half-integer means broken
  bool consistently_oriented = true;  // every interior edge used once in each direction
  bool manifold() const { return nonmanifold_edges == 0 && nonmanifold_vertices == 0 && degenerate_faces == 0; }
  bool closed() const { return boundary_edges == 0; }
};

TopologyReport compute_topology(const Mesh& mesh);

struct MeshMetrics {
  TopologyReport topology;
  std::map<int, int> face_degree_histogram;  // degree -> count
  double quad_fraction = 0;                  // quads / faces
  int irregular_vertices = 0;                // interior valence != 4, boundary valence != 3
  int valence_defect_sum = 0;                // sum over interior vertices of (4 - valence)
  double angle_rms_deviation_deg = 0;        // RMS(corner angle - 90 deg) over quad corners
  double angle_min_deg = 0, angle_max_deg = 0;
  double scaled_jacobian_mean = 0, scaled_jacobian_min = 0;
  double scaled_jacobian_below_half = 0;     // share of quads with scaled Jacobian < 0.5
  double edge_length_mean = 0;               // input units
  double edge_length_cv = 0;                 // std / mean
  // Distances, as fractions of the reference cloud's bounding-box diagonal (only with a reference;
  // points -> mesh over at most 50k evenly strided points of the reference).
  std::optional<double> points_to_mesh_rms, points_to_mesh_max;
  std::optional<double> mesh_to_points_rms, mesh_to_points_max;
};

// Metrics of `mesh`; distances to `reference` (the input cloud) when it is given.
MeshMetrics compute_metrics(const Mesh& mesh, const PointCloud* reference = nullptr);
// The same for several meshes against one reference (its search tree built once).
std::vector<MeshMetrics> compute_metrics(const std::vector<const Mesh*>& meshes, const PointCloud* reference);

}  // namespace quadcloud
