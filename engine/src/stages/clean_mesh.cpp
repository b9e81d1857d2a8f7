#include "stages/clean_mesh.h"

#include <algorithm>
#include <array>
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
  // Every side of a valid face as (lo, hi, runs lo -> hi, face), sorted: the uses of one edge are a run.
  struct Side {
    int32_t lo, hi;
    bool forward;
    int32_t face;
    bool operator<(const Side& o) const { return lo != o.lo ? lo < o.lo : hi < o.hi; }
  };
  std::vector<char> keep(mesh.face_count(), 1);
  std::vector<Side> sides;
  sides.reserve(mesh.face_indices.size());
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto v = mesh.face(f);
    if (degenerate(v, mesh.vertices.size())) {
      keep[f] = 0;
      continue;
    }
    for (std::size_t i = 0; i < v.size(); ++i) {
      const int32_t a = v[i], b = v[(i + 1) % v.size()];
      sides.push_back({std::min(a, b), std::max(a, b), a < b, static_cast<int32_t>(f)});
    }
  }
  std::sort(sides.begin(), sides.end());
  for (std::size_t i = 0; i < sides.size();) {
    std::size_t j = i + 1;
    while (j < sides.size() && sides[j].lo == sides[i].lo && sides[j].hi == sides[i].hi) ++j;
    // More than two faces, or two running the same way.
    if (j - i > 2 || (j - i == 2 && sides[i].forward == sides[i + 1].forward)) {
      for (std::size_t k = i; k < j; ++k) keep[sides[k].face] = 0;
    }
    i = j;
  }
  const auto removed = static_cast<int64_t>(std::count(keep.begin(), keep.end(), 0));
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
  // (vertex, neighbour, corner) for both edges of every corner, sorted: the corners at a vertex on
  // one edge are a run.
  std::vector<std::array<int32_t, 3>> corner_edges;
  corner_edges.reserve(2 * nc);
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    const int32_t begin = mesh.face_offsets[f], n = mesh.face_size(f);
    for (int32_t i = 0; i < n; ++i) {
      const int32_t c = begin + i;
      const int32_t v = mesh.face_indices[c];
      corner_edges.push_back({v, mesh.face_indices[begin + (i + 1) % n], c});
      corner_edges.push_back({v, mesh.face_indices[begin + (i + n - 1) % n], c});
    }
  }
  std::sort(corner_edges.begin(), corner_edges.end());
  for (std::size_t i = 1; i < corner_edges.size(); ++i) {
    const auto &a = corner_edges[i - 1], &b = corner_edges[i];
    if (a[0] == b[0] && a[1] == b[1]) parent[find(b[2])] = find(a[2]);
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
  std::vector<Edge> directed;  // every directed face edge, sorted, once
  directed.reserve(mesh.face_indices.size());
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto v = mesh.face(f);
    for (std::size_t i = 0; i < v.size(); ++i) directed.emplace_back(v[i], v[(i + 1) % v.size()]);
  }
  std::sort(directed.begin(), directed.end());
  directed.erase(std::unique(directed.begin(), directed.end()), directed.end());
  // A hole edge b -> a runs against a face edge a -> b that has no twin; one per loop vertex (the
  // last in edge order if a vertex had more).
  const std::size_t nv = mesh.vertices.size();
  std::vector<int32_t> hole_next(nv, -1);
  for (const Edge& e : directed) {
    if (!std::binary_search(directed.begin(), directed.end(), Edge{e.second, e.first})) hole_next[e.second] = e.first;
  }
  std::vector<char> visited(nv, 0);
  for (std::size_t s = 0; s < nv; ++s) {
    const auto start = static_cast<int32_t>(s);
    if (hole_next[start] < 0 || visited[start]) continue;
    std::vector<int32_t> loop;
    int32_t v = start;
    const int longest = std::max(options.max_hole_edges, options.fill_large_hole ? options.max_large_hole_edges : 0);
    while (!visited[v] && static_cast<int>(loop.size()) <= longest) {
      visited[v] = 1;
      loop.push_back(v);
      if (hole_next[v] < 0) break;
      v = hole_next[v];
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
  // A fill can touch a loop vertex twice (figure-eight loops are skipped, but be sure), or add an
  // edge a third face already has; the faces so removed leave a hole that one more pass closes
  // (camelhead's mouth: a 6-edge loop stayed open).
  for (int pass = 0; pass < 2; ++pass) {
    const int64_t removed = remove_bad_faces(mesh);
    report.faces_removed += removed;
    report.vertices_split += split_nonmanifold_vertices(mesh);
    if (removed == 0 || pass == 1 || options.max_hole_edges < 3) break;
    fill_small_holes(mesh, options, report);
  }
  report.vertices_removed = remove_unused_vertices(mesh);
  return report;
}

}  // namespace quadcloud
