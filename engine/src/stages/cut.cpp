#include "stages/cut.h"

#include <cmath>
#include <deque>
#include <numbers>
#include <string>

#include "stages/mesh_field.h"

namespace quadcloud::param {
namespace {

constexpr char kStage[] = "cut";
constexpr double kPi = std::numbers::pi;

// Breadth-first dual spanning forest; turns each newly reached face's cross by whole quarter turns
// so that the period jump across the tree edge is 0. Returns per edge whether the tree crosses it.
std::vector<char> comb_along_dual_tree(const TriTopology& topo, CrossField& field) {
  std::vector<char> in_tree(topo.num_edges, 0), seen(topo.num_faces, 0);
  std::deque<int> queue;
  for (int seed = 0; seed < topo.num_faces; ++seed) {
    if (seen[seed]) continue;
    seen[seed] = 1;
    queue.push_back(seed);
    while (!queue.empty()) {
      const int f = queue.front();
      queue.pop_front();
      for (int k = 0; k < 3; ++k) {
        const int h = 3 * f + k, t = topo.twin[h];
        if (t < 0 || seen[t / 3]) continue;
        const int g = t / 3;
        const double r = (field.angle[f] + field.transport[h] - field.angle[g]) / (kPi / 2);
        field.angle[g] += std::round(r) * (kPi / 2);
        seen[g] = 1;
        in_tree[topo.edge_of[h]] = 1;
        queue.push_back(g);
      }
    }
  }
  return in_tree;
}

// Removes dangling cut branches that end at regular interior vertices.
void prune_cut(const TriTopology& topo, const CrossField& field, std::vector<char>& cut) {
  std::vector<int> degree(topo.num_vertices, 0);
  for (int e = 0; e < topo.num_edges; ++e) {
    if (!cut[e]) continue;
    const int h = topo.edge_halfedge[e];
    ++degree[topo.from(h)];
    ++degree[topo.to(h)];
  }
  std::deque<int> queue;
  auto prunable = [&](int v) {
    return degree[v] == 1 && !topo.boundary_vertex[v] && field.index4[v] == 0;
  };
  for (int v = 0; v < topo.num_vertices; ++v) {
    if (prunable(v)) queue.push_back(v);
  }
  while (!queue.empty()) {
    const int v = queue.front();
    queue.pop_front();
    if (!prunable(v)) continue;
    const int h0 = topo.vertex_halfedge[v];
    int h = h0;
    do {
      const int e = topo.edge_of[h];
      if (cut[e]) {
        cut[e] = 0;
        --degree[v];
        const int u = topo.to(h);
        if (--degree[u] == 1 && prunable(u)) queue.push_back(u);
        break;
      }
      h = topo.rotate_ccw(h);
    } while (h != h0 && h >= 0);
  }
}

// Wedges: corners around each vertex grouped into fan segments between cut (or boundary) edges.
void assign_wedges(const TriTopology& topo, CutMesh& cut) {
  cut.corner_wedge.assign(3 * topo.num_faces, -1);
  cut.wedge_vertex.clear();
  for (int v = 0; v < topo.num_vertices; ++v) {
    int h0 = topo.vertex_halfedge[v];
    if (h0 < 0) continue;
    if (!topo.boundary_vertex[v]) {
      // Start right after a cut edge if there is one.
      for (int h = h0;;) {
        if (cut.edge_cut[topo.edge_of[h]]) {
          h0 = h;
          break;
        }
        h = topo.rotate_ccw(h);
        if (h == h0) break;
      }
    }
    int wedge = static_cast<int>(cut.wedge_vertex.size());
    cut.wedge_vertex.push_back(v);
    for (int h = h0;;) {
      cut.corner_wedge[h] = wedge;
      const int e = TriTopology::prev(h);
      const int next = topo.twin[e];
      if (next < 0 || next == h0) break;
      if (cut.edge_cut[topo.edge_of[e]]) {
        wedge = static_cast<int>(cut.wedge_vertex.size());
        cut.wedge_vertex.push_back(v);
      }
      h = next;
    }
  }
  cut.num_wedges = static_cast<int>(cut.wedge_vertex.size());
}

void build_seams(const TriTopology& topo, const CrossField& field, CutMesh& cut) {
  cut.seams.clear();
  for (int e = 0; e < topo.num_edges; ++e) {
    if (!cut.edge_cut[e]) continue;
    CutMesh::Seam s;
    s.halfedge = topo.edge_halfedge[e];
    const int t = topo.twin[s.halfedge];
    s.k = field.matching[s.halfedge];
    s.wedge_f = {cut.corner_wedge[s.halfedge], cut.corner_wedge[TriTopology::next(s.halfedge)]};
    s.wedge_g = {cut.corner_wedge[TriTopology::next(t)], cut.corner_wedge[t]};
    cut.seams.push_back(s);
  }
}

}  // namespace

StatusOr<CutMesh> cut_to_disk(const Mesh& mesh, const TriTopology& topo, CrossField& field,
                              Progress* progress) {
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.0));
  std::vector<int> face_component;
  const int components = face_components(topo, face_component);
  if (topo.boundary_loops == 0) {
    int sum = 0;
    for (int v = 0; v < topo.num_vertices; ++v) sum += field.index4[v];
    if (sum != 4 * topo.euler()) {
      return Status(StatusCode::kDegenerateInput, kStage,
                    "singularity indices sum to " + std::to_string(sum / 4.0) + ", not chi = " +
                        std::to_string(topo.euler()) + " (Poincare-Hopf); degenerate triangles?");
    }
  }
  const std::vector<char> in_tree = comb_along_dual_tree(topo, field);
  update_matchings(topo, mesh, field);
  CutMesh cut;
  cut.edge_cut.assign(topo.num_edges, 0);
  for (int e = 0; e < topo.num_edges; ++e) {
    cut.edge_cut[e] = !in_tree[e] && topo.twin[topo.edge_halfedge[e]] >= 0;
  }
  prune_cut(topo, field, cut.edge_cut);
  for (int e = 0; e < topo.num_edges; ++e) {
    if (cut.edge_cut[e]) {
      ++cut.cut_edges;
    } else if (field.matching[topo.edge_halfedge[e]] != 0) {
      return Status(StatusCode::kInternal, kStage, "combing left a period jump off the cut");
    }
  }
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.5));
  assign_wedges(topo, cut);
  cut.cut_chi = cut.num_wedges - (topo.num_edges + cut.cut_edges) + topo.num_faces;
  if (cut.cut_chi != components) {
    return Status(StatusCode::kDegenerateInput, kStage,
                  "the cut surface has chi " + std::to_string(cut.cut_chi) + ", not " +
                      std::to_string(components) + " (one disk per component)");
  }
  build_seams(topo, field, cut);
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0));
  return cut;
}

}  // namespace quadcloud::param
