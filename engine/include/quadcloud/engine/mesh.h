// Mesh: a polygon mesh with faces of any degree (triangles and quads, mixed), stored flat.
//
// Face f has vertex indices face_indices[face_offsets[f] .. face_offsets[f+1]), counter-clockwise
// seen from outside (the side the surface normal points to).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <initializer_list>
#include <span>
#include <vector>

namespace quadcloud {

struct Mesh {
  std::vector<Eigen::Vector3d> vertices;  // V positions, input units
  std::vector<int32_t> face_offsets{0};   // F + 1 offsets into face_indices, first is 0
  std::vector<int32_t> face_indices;      // vertex indices of all faces, face after face

  std::size_t vertex_count() const { return vertices.size(); }
  std::size_t face_count() const { return face_offsets.size() - 1; }
  int face_size(std::size_t f) const { return face_offsets[f + 1] - face_offsets[f]; }
  std::span<const int32_t> face(std::size_t f) const {
    return {face_indices.data() + face_offsets[f], static_cast<std::size_t>(face_size(f))};
  }

  void add_face(std::span<const int32_t> vs) {
    face_indices.insert(face_indices.end(), vs.begin(), vs.end());
    face_offsets.push_back(static_cast<int32_t>(face_indices.size()));
  }
  void add_face(std::initializer_list<int32_t> vs) {
    add_face(std::span<const int32_t>(vs.begin(), vs.size()));
  }
  void clear() {
    vertices.clear();
    face_offsets.assign(1, 0);
    face_indices.clear();
  }
};

}  // namespace quadcloud
