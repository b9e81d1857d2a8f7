// Shared types of the parameterization stages (mesh_field -> cut -> parameterize/rounding ->
// extract_quads): halfedge connectivity of the surrogate triangle mesh, the cross field, the cut.
//
// Conventions used by all of these stages:
// - Halfedge h = 3 f + k of face f goes from corner k to corner (k + 1) % 3; twin[h] is the
//   opposite halfedge or -1 on the boundary. Corner c = 3 f + k is the corner at faces[f][k].
// - Each face has a tangent frame (frame_x, normal x frame_x); angles are measured in it.
// - "Quarter turns" k mean a rotation by k * 90 degrees counter-clockwise about the face normal.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <vector>

namespace quadcloud::param {

using Vec3 = Eigen::Vector3d;

// Halfedge connectivity of a manifold, consistently oriented triangle mesh.
struct TriTopology {
  int num_vertices = 0;       // V, including unreferenced vertices
  int used_vertices = 0;      // vertices used by a face
  int num_faces = 0;
  int num_edges = 0;
  int boundary_loops = 0;
  std::vector<std::array<int, 3>> faces;  // F triangles, counter-clockwise
  std::vector<int> twin;                  // 3F, -1 on the boundary
  std::vector<int> edge_of;               // 3F halfedge -> undirected edge id
  std::vector<int> edge_halfedge;         // E -> its halfedge with the smaller index
  // V -> an outgoing halfedge starting the counter-clockwise fan (-1 if unreferenced); on a boundary
  // vertex the outgoing boundary halfedge, so that walking h -> twin(prev(h)) visits the fan in order.
  std::vector<int> vertex_halfedge;
  std::vector<char> boundary_vertex;      // V flags

  static int face_of(int h) { return h / 3; }
  static int next(int h) { return h - h % 3 + (h + 1) % 3; }
  static int prev(int h) { return h - h % 3 + (h + 2) % 3; }
  int from(int h) const { return faces[h / 3][h % 3]; }
  int to(int h) const { return faces[h / 3][(h + 1) % 3]; }
  // Next outgoing halfedge of from(h), counter-clockwise; -1 past the boundary.
  int rotate_ccw(int h) const { return twin[prev(h)]; }
  int euler() const { return used_vertices - num_edges + num_faces; }
};

// A 4-RoSy field, one cross per face, with its period jumps and singular vertices.
struct CrossField {
  std::vector<Vec3> normal;    // F unit face normals
  std::vector<Vec3> frame_x;   // F unit tangent, the frame's first axis
  std::vector<double> area;    // F face areas, mesh units^2
  std::vector<double> angle;   // F angle of the representative direction d1 in the face frame, rad
  // 3F: transport angle of halfedge h: a direction at angle a in face(h) lies at a + transport[h]
  // in face(twin h) (discrete Levi-Civita connection across the shared edge). 0 on the boundary.
  std::vector<double> transport;
  // 3F: period jump k in 0..3 with transported d1(face h) ~ d1(face twin h) rotated by k quarter
  // turns. Then chart coordinates map as uv(twin) = R^k uv(face). 0 on the boundary.
  std::vector<int> matching;
  // V: 4 x index of the vertex (0 regular, +1 a valence-3 corner, -1 a valence-5 one). 0 on the boundary.
  std::vector<int> index4;
};

// The cut that opens the mesh into a topological disk, and the wedges (vertex copies) it makes.
struct CutMesh {
  std::vector<char> edge_cut;      // E: 1 if the edge is an interior cut edge (not the boundary)
  std::vector<int> corner_wedge;   // 3F: corner -> wedge id
  std::vector<int> wedge_vertex;   // W: wedge -> mesh vertex
  int num_wedges = 0;
  int cut_edges = 0;               // interior cut edges
  int cut_chi = 0;                 // Euler characteristic of the cut surface (1 for a disk)
  // Per interior cut edge, the seam: faces f (of `halfedge`) and g (of its twin), the quarter
  // turns k of the combed field f -> g, and for both endpoints (from, to of `halfedge`) the wedge
  // on the f side and on the g side: x(wedge_g) = R^k x(wedge_f) + t, one integer t per seam edge.
  struct Seam {
    int halfedge = -1;
    int k = 0;
    std::array<int, 2> wedge_f{}, wedge_g{};
  };
  std::vector<Seam> seams;
};

// Chart change across a halfedge: uv(face twin h) = R^rot uv(face h) + (tx, ty), exact.
struct Transition {
  int rot = 0;          // quarter turns, 0..3
  int64_t tx = 0, ty = 0;  // fixed-point units (a multiple of kUvScale)
};

// The rounded parameterization in exact fixed point, for the extraction: integer iso-lines are
// the multiples of kUvScale, and the charts of adjacent faces differ exactly by `transition`.
struct ExactParam {
  static constexpr int64_t kUvScale = int64_t{1} << 20;  // fixed-point units per grid unit
  std::vector<std::array<int64_t, 2>> corner_uv;  // 3F corner -> (u, v) in its face's chart
  std::vector<Transition> transition;             // 3F halfedge -> chart change to the twin face
  std::vector<char> face_valid;                   // F: 1 if the uv triangle is positively oriented
};

}  // namespace quadcloud::param
