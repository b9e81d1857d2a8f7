#include "stages/clean_mesh.h"

#include <algorithm>
#include <map>
#include <numeric>
#include <utility>
#include <vector>

namespace quadcloud {
namespace {

using Edge = std::pair<int32_t, int32_t>;  // directed a -> b

bool degenerate(std::span<const int32_t> f, std::size_t nv) {
  if (f.size() < 3) return true;
  for (std::size_t i = 0; i < f.size(); ++i) {
    if (f[i] < 0 || static_cast<std::size_t>(f[i]) >= nv) return true;
    for (std::size_t j = i + 1; j < f.size(); ++j) {
      if (f[i] == f[j]) return true;
    }
  }
  return false;
}

Mesh keep_faces(const Mesh& mesh, const std::vector<char>& keep) {
  Mesh out;
  out.vertices = mesh.vertices;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    if (keep[f]) out.add_face(mesh.face(f));
  }
  return out;
}

// Drop degenerate faces and faces on an edge used by > 2 faces or twice in one direction.
int64_t remove_bad_faces(Mesh& mesh) {
  std::map<Edge, int> undirected, directed;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto v = mesh.face(f);
    if (degenerate(v, mesh.vertices.size())) continue;
    for (std::size_t i = 0; i < v.size(); ++i) {
      const int32_t a = v[i], b = v[(i + 1) % v.size()];
      ++undirected[std::minmax(a, b)];
      ++directed[{a, b}];
    }
  }
  std::vector<char> keep(mesh.face_count(), 1);
  int64_t removed = 0;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto v = mesh.face(f);
    bool bad = degenerate(v, mesh.vertices.size());
    for (std::size_t i = 0; !bad && i < v.size(); ++i) {
      const int32_t a = v[i], b = v[(i + 1) % v.size()];
      bad = undirected[std::minmax(a, b)] > 2 || directed[{a, b}] > 1;
    }
    if (bad) {
      keep[f] = 0;
      ++removed;
    }
  }
  if (removed > 0) mesh = keep_faces(mesh, keep);
  return removed;
}

// Give every face fan around a vertex its own copy of the vertex.
int64_t split_nonmanifold_vertices(Mesh& mesh) {
  // Corners c = position in face_indices; corners at one vertex joined when their faces share an
  // edge at that vertex.
  const std::size_t nc = mesh.face_indices.size();
  std::vector<int32_t> parent(nc);
  std::iota(parent.begin(), parent.end(), 0);
  auto find = [&](int32_t x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  std::map<Edge, int32_t> corner_of_edge;  // (vertex, neighbour) -> a corner at vertex using that edge
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    const int32_t begin = mesh.face_offsets[f], n = mesh.face_size(f);
    for (int32_t i = 0; i < n; ++i) {
      const int32_t c = begin + i;
      const int32_t v = mesh.face_indices[c];
      for (int32_t w : {mesh.face_indices[begin + (i + 1) % n], mesh.face_indices[begin + (i + n - 1) % n]}) {
        auto [it, fresh] = corner_of_edge.emplace(Edge{v, w}, c);
        if (!fresh) parent[find(c)] = find(it->second);
      }
    }
  }
  std::vector<int32_t> group_vertex(nc, -1);
  std::vector<char> vertex_taken(mesh.vertices.size(), 0);
  int64_t split = 0;
  for (std::size_t c = 0; c < nc; ++c) {
    const int32_t root = find(static_cast<int32_t>(c));
    const int32_t v = mesh.face_indices[c];
    if (group_vertex[root] < 0) {
      if (!vertex_taken[v]) {
        vertex_taken[v] = 1;
        group_vertex[root] = v;
      } else {
        mesh.vertices.push_back(mesh.vertices[v]);
        group_vertex[root] = static_cast<int32_t>(mesh.vertices.size() - 1);
        ++split;
      }
    }
    mesh.face_indices[c] = group_vertex[root];
  }
  return split;
}

// Closes a loop with a vertex at its centroid (the caller projects it) and quads (loop[j],
// loop[j + 1], loop[j + 2], centre) over pairs of its edges; an odd loop's last edge gets a triangle.
void fill_around_centre(Mesh& mesh, const std::vector<int32_t>& loop, CleanMeshReport& report) {
  const int n = static_cast<int>(loop.size());
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (int32_t u : loop) centre += mesh.vertices[u];
  const int32_t c = static_cast<int32_t>(mesh.vertices.size());
  mesh.vertices.push_back(centre / n);
  for (int j = 0; j + 1 < n; j += 2) {
    mesh.add_face({loop[j], loop[j + 1], loop[(j + 2) % n], c});
    ++report.hole_faces_added;
  }
  if (n % 2 == 1) {
    mesh.add_face({loop[n - 1], loop[0], c});
    ++report.hole_faces_added;
  }
  ++report.large_holes_filled;
}

// Fill boundary loops of at most `max_edges` edges, oriented against the faces around them.
void fill_small_holes(Mesh& mesh, const CleanMeshOptions& options, CleanMeshReport& report) {
  std::map<Edge, int> directed;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto v = mesh.face(f);
    for (std::size_t i = 0; i < v.size(); ++i) ++directed[{v[i], v[(i + 1) % v.size()]}];
  }
  // A hole edge b -> a runs against a face edge a -> b that has no twin; one per loop vertex.
  std::map<int32_t, int32_t> hole_next;
  for (const auto& [e, count] : directed) {
    if (!directed.count({e.second, e.first})) hole_next[e.second] = e.first;
  }
  std::map<int32_t, char> visited;
  for (const auto& [start, unused] : hole_next) {
    if (visited[start]) continue;
    std::vector<int32_t> loop;
    int32_t v = start;
    const int longest = std::max(options.max_hole_edges, options.fill_large_hole ? options.max_large_hole_edges : 0);
    while (!visited[v] && static_cast<int>(loop.size()) <= longest) {
      visited[v] = 1;
      loop.push_back(v);
      auto it = hole_next.find(v);
      if (it == hole_next.end()) break;
      v = it->second;
    }
    const int n = static_cast<int>(loop.size());
    if (v != start || n < 3 || n > longest) continue;  // long, or not a simple loop
    if (options.quads_only && n % 2 == 1) continue;
    if (n > options.max_hole_edges) {
      if (options.fill_large_hole(loop)) fill_around_centre(mesh, loop, report);
      continue;
    }
    int32_t i = 1;
    for (; i + 2 < n; i += 2) {
      mesh.add_face({loop[0], loop[i], loop[i + 1], loop[i + 2]});
      ++report.hole_faces_added;
    }
    if (i + 1 < n) {
      mesh.add_face({loop[0], loop[i], loop[i + 1]});
      ++report.hole_faces_added;
    }
    ++report.holes_filled;
  }
}

int64_t remove_unused_vertices(Mesh& mesh) {
  std::vector<int32_t> remap(mesh.vertices.size(), -1);
  for (int32_t v : mesh.face_indices) remap[v] = 0;
  std::vector<Eigen::Vector3d> kept;
  for (std::size_t v = 0; v < remap.size(); ++v) {
    if (remap[v] < 0) continue;
    remap[v] = static_cast<int32_t>(kept.size());
    kept.push_back(mesh.vertices[v]);
  }
  const int64_t removed = static_cast<int64_t>(mesh.vertices.size() - kept.size());
  for (int32_t& v : mesh.face_indices) v = remap[v];
  mesh.vertices = std::move(kept);
  return removed;
}

}  // namespace

CleanMeshReport clean_polygon_mesh(Mesh& mesh, const CleanMeshOptions& options) {
  CleanMeshReport report;
  report.faces_removed = remove_bad_faces(mesh);
  report.vertices_split = split_nonmanifold_vertices(mesh);
  if (options.max_hole_edges >= 3) fill_small_holes(mesh, options, report);
  // A fill can touch a loop vertex twice (figure-eight loops are skipped, but be sure).
  report.faces_removed += remove_bad_faces(mesh);
  report.vertices_split += split_nonmanifold_vertices(mesh);
  report.vertices_removed = remove_unused_vertices(mesh);
  return report;
}

}  // namespace quadcloud
