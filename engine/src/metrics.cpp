#include "quadcloud/engine/metrics.h"

#include "parallel.h"
#include "knn_index.h"
#include "metrics_reference.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <optional>
#include <vector>

namespace quadcloud {
namespace {

constexpr double kPi = 3.14159265358979323846;
// Points of a reference cloud probed for the points -> mesh distance (evenly strided beyond this).
// Measured on armadillo-100k: RMS 0.0011823 from 50k probes against 0.0011813 from all 100k points;
// the maximum is the probes' maximum.
constexpr std::size_t kMaxDistanceProbes = 50000;

class UnionFind {
 public:
  explicit UnionFind(std::size_t n) : parent_(n) { std::iota(parent_.begin(), parent_.end(), 0); }
  // n singletons again, keeping the storage.
  void reset(std::size_t n) {
    parent_.resize(n);
    std::iota(parent_.begin(), parent_.end(), 0);
  }
  int find(int x) {
    while (parent_[x] != x) x = parent_[x] = parent_[parent_[x]];
    return x;
  }
  void unite(int a, int b) {
    a = find(a);
    b = find(b);
    if (a != b) parent_[std::max(a, b)] = std::min(a, b);
  }

 private:
  std::vector<int> parent_;
};

// One directed side of an undirected edge: key (lo, hi), `forward` when it runs lo -> hi.
struct HalfEdge {
  int32_t lo, hi;
  bool forward;
  bool operator<(const HalfEdge& o) const { return lo != o.lo ? lo < o.lo : hi < o.hi; }
};

std::vector<HalfEdge> sorted_half_edges(const Mesh& mesh) {
  std::vector<HalfEdge> h;
  h.reserve(mesh.face_indices.size());
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto vs = mesh.face(f);
    for (std::size_t i = 0; i < vs.size(); ++i) {
      int32_t a = vs[i], b = vs[(i + 1) % vs.size()];
      if (a == b) continue;
      h.push_back({std::min(a, b), std::max(a, b), a < b});
    }
  }
  // Counted into runs by lo, each run (a vertex's few edges) sorted by hi: the order of std::sort,
  // several times faster on a surrogate's half a million (the uses of an edge, next to each other,
  // in some order either way: their users count them).
  const std::size_t nv = mesh.vertices.size();
  if (h.size() >= (std::size_t{1} << 31) ||
      std::any_of(h.begin(), h.end(), [nv](const HalfEdge& e) { return e.lo < 0 || static_cast<std::size_t>(e.hi) >= nv; })) {
    std::sort(h.begin(), h.end());
    return h;
  }
  std::vector<uint32_t> start(nv + 1, 0);
  for (const HalfEdge& e : h) ++start[e.lo + 1];
  for (std::size_t v = 0; v < nv; ++v) start[v + 1] += start[v];
  std::vector<uint32_t> fill(start.begin(), start.end() - 1);
  std::vector<HalfEdge> sorted(h.size());
  for (const HalfEdge& e : h) sorted[fill[e.lo]++] = e;
  for (std::size_t v = 0; v < nv; ++v) std::sort(sorted.begin() + start[v], sorted.begin() + start[v + 1]);
  return sorted;
}

bool face_valid(const Mesh& mesh, std::size_t f) {
  auto vs = mesh.face(f);
  if (vs.size() < 3) return false;
  for (std::size_t i = 0; i < vs.size(); ++i) {
    if (vs[i] < 0 || static_cast<std::size_t>(vs[i]) >= mesh.vertices.size()) return false;
    for (std::size_t j = i + 1; j < vs.size(); ++j) {
      if (vs[i] == vs[j]) return false;
    }
  }
  return true;
}

// A vertex is manifold when the link of its faces (edges prev->next) is one path or one cycle.
int count_nonmanifold_vertices(const Mesh& mesh) {
  const std::size_t nv = mesh.vertices.size();
  std::vector<int32_t> offset(nv + 1, 0);
  for (int32_t v : mesh.face_indices) ++offset[v + 1];
  std::partial_sum(offset.begin(), offset.end(), offset.begin());
  std::vector<std::pair<int32_t, int32_t>> link(offset.back());
  std::vector<int32_t> fill(offset.begin(), offset.end() - 1);
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    auto vs = mesh.face(f);
    const std::size_t n = vs.size();
    for (std::size_t i = 0; i < n; ++i) link[fill[vs[i]]++] = {vs[(i + n - 1) % n], vs[(i + 1) % n]};
  }
  int bad = 0;
  std::vector<int32_t> ids;
  std::vector<int> degree;
  UnionFind uf(0);  // each vertex's link, one allocation for all
  for (std::size_t v = 0; v < nv; ++v) {
    const int32_t b = offset[v], e = offset[v + 1];
    if (b == e) continue;
    ids.clear();
    for (int32_t i = b; i < e; ++i) {
      ids.push_back(link[i].first);
      ids.push_back(link[i].second);
    }
    std::sort(ids.begin(), ids.end());
    ids.erase(std::unique(ids.begin(), ids.end()), ids.end());
    auto local = [&](int32_t x) { return static_cast<int>(std::lower_bound(ids.begin(), ids.end(), x) - ids.begin()); };
    uf.reset(ids.size());
    degree.assign(ids.size(), 0);
    for (int32_t i = b; i < e; ++i) {
      int a = local(link[i].first), c = local(link[i].second);
      ++degree[a];
      ++degree[c];
      uf.unite(a, c);
    }
    bool ok = std::all_of(degree.begin(), degree.end(), [](int d) { return d <= 2; });
    for (std::size_t i = 1; ok && i < ids.size(); ++i) ok = uf.find(static_cast<int>(i)) == uf.find(0);
    if (!ok) ++bad;
  }
  return bad;
}

// Closest point to p on triangle (a, b, c) (Ericson, Real-Time Collision Detection 5.1.5).
Vec3 closest_on_triangle(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c) {
  const Vec3 ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return a;
  const Vec3 bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return b;
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return a + (d1 / (d1 - d3)) * ab;
  const Vec3 cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return c;
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return a + (d2 / (d2 - d6)) * ac;
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) return b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b);
  const double denom = 1.0 / (va + vb + vc);
  return a + ab * (vb * denom) + ac * (vc * denom);
}

struct DistanceStats {
  double rms = 0, max = 0;
};

DistanceStats summarize(const std::vector<double>& d, double scale) {
  DistanceStats s;
  if (d.empty() || scale <= 0) return s;
  double sum = 0;
  for (double x : d) {
    sum += x * x;
    s.max = std::max(s.max, x);
  }
  s.rms = std::sqrt(sum / d.size()) / scale;
  s.max /= scale;
  return s;
}

// Input points -> mesh: for each probe, the nearest of the triangles whose centroids are nearest
// (each probe's distance in `each` when it is given).
DistanceStats points_to_mesh(const Mesh& mesh, const std::vector<Vec3>& probes, double scale,
                             std::vector<double>* each = nullptr) {
  std::vector<std::array<int32_t, 3>> tris;
  std::vector<Vec3> centroids;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    if (!face_valid(mesh, f)) continue;
    auto vs = mesh.face(f);
    for (std::size_t i = 1; i + 1 < vs.size(); ++i) {
      tris.push_back({vs[0], vs[i], vs[i + 1]});
      centroids.push_back((mesh.vertices[vs[0]] + mesh.vertices[vs[i]] + mesh.vertices[vs[i + 1]]) / 3.0);
    }
  }
  if (tris.empty()) return {};
  StatusOr<KnnIndex> tree = KnnIndex::build(std::move(centroids));
  if (!tree.is_ok()) return {};
  const int k = static_cast<int>(std::min<std::size_t>(12, tris.size()));
  std::vector<double> dist(probes.size());
  parallel_for(static_cast<int64_t>(dist.size()), [&](int64_t i) {
    int32_t idx[12];
    double d2[12];
    const Vec3& p = probes[i];
    const int found = tree->knn(p, k, idx, d2);
    double best = std::numeric_limits<double>::infinity();
    for (int j = 0; j < found; ++j) {
      const auto& tri = tris[idx[j]];
      Vec3 q = closest_on_triangle(p, mesh.vertices[tri[0]], mesh.vertices[tri[1]], mesh.vertices[tri[2]]);
      best = std::min(best, (q - p).norm());
    }
    dist[i] = best;
  });
  if (each != nullptr) *each = dist;
  return summarize(dist, scale);
}

// Mesh -> input points: vertices and face centroids to their nearest input point (`tree` is over
// the cloud's points, mapped by (p - centre) / tree_scale).
DistanceStats mesh_to_points(const Mesh& mesh, const KnnIndex& tree, const Vec3& centre, double tree_scale,
                             double scale) {
  std::vector<Vec3> samples;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    if (!face_valid(mesh, f)) continue;
    Vec3 c = Vec3::Zero();
    for (int32_t v : mesh.face(f)) c += mesh.vertices[v];
    samples.push_back(c / mesh.face_size(f));
  }
  for (const Vec3& v : mesh.vertices) samples.push_back(v);
  std::vector<double> dist(samples.size());
  parallel_for(static_cast<int64_t>(samples.size()), [&](int64_t i) {
    int32_t id = 0;
    double d2 = 0;
    if (tree_scale == 1 && centre.isZero()) {
      tree.knn(samples[i], 1, &id, &d2);
      dist[i] = std::sqrt(d2);
    } else {
      tree.knn((samples[i] - centre) / tree_scale, 1, &id, &d2);
      dist[i] = std::sqrt(d2) * tree_scale;
    }
  });
  return summarize(dist, scale);
}

}  // namespace

TopologyReport compute_topology(const Mesh& mesh) {
  TopologyReport t;
  const std::size_t nv = mesh.vertices.size();
  std::vector<char> used(nv, 0);
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    if (!face_valid(mesh, f)) {
      ++t.degenerate_faces;
      continue;
    }
    for (int32_t v : mesh.face(f)) used[v] = 1;
  }
  if (t.degenerate_faces > 0) {
    // Out-of-range indices make the rest meaningless; report what is known.
    t.faces = static_cast<int>(mesh.face_count());
    for (int32_t v : mesh.face_indices) {
      if (v < 0 || static_cast<std::size_t>(v) >= nv) return t;
    }
  }
  t.faces = static_cast<int>(mesh.face_count());
  t.vertices = static_cast<int>(std::count(used.begin(), used.end(), 1));
  t.unreferenced_vertices = static_cast<int>(nv) - t.vertices;

  UnionFind components(nv), boundary(nv);
  std::vector<char> on_boundary(nv, 0);
  const std::vector<HalfEdge> h = sorted_half_edges(mesh);
  for (std::size_t i = 0; i < h.size();) {
    std::size_t j = i;
    int fwd = 0;
    while (j < h.size() && h[j].lo == h[i].lo && h[j].hi == h[i].hi) fwd += h[j++].forward ? 1 : 0;
    const std::size_t uses = j - i;
    ++t.edges;
    components.unite(h[i].lo, h[i].hi);
    if (uses == 1) {
      ++t.boundary_edges;
      boundary.unite(h[i].lo, h[i].hi);
      on_boundary[h[i].lo] = on_boundary[h[i].hi] = 1;
    } else if (uses > 2) {
      ++t.nonmanifold_edges;
    } else if (fwd != 1) {
      t.consistently_oriented = false;
    }
    i = j;
  }
  for (std::size_t v = 0; v < nv; ++v) {
    if (used[v] && components.find(static_cast<int>(v)) == static_cast<int>(v)) ++t.components;
    if (on_boundary[v] && boundary.find(static_cast<int>(v)) == static_cast<int>(v)) ++t.boundary_loops;
  }
  t.nonmanifold_vertices = count_nonmanifold_vertices(mesh);
  t.euler = t.vertices - t.edges + t.faces;
  t.genus = (2.0 * t.components - t.euler - t.boundary_loops) / 2.0;
  return t;
}

namespace {

// Everything but the mesh -> points distances (they need the reference's tree).
MeshMetrics compute_one(const Mesh& mesh, const std::vector<Vec3>* probes, double diagonal,
                        std::vector<double>* probe_distances = nullptr) {
  MeshMetrics m;
  m.topology = compute_topology(mesh);
  const std::size_t nv = mesh.vertices.size();
  for (std::size_t f = 0; f < mesh.face_count(); ++f) ++m.face_degree_histogram[mesh.face_size(f)];
  if (mesh.face_count() > 0) {
    auto it = m.face_degree_histogram.find(4);
    m.quad_fraction = it == m.face_degree_histogram.end() ? 0.0 : double(it->second) / mesh.face_count();
  }
  if (m.topology.degenerate_faces > 0) {
    for (int32_t v : mesh.face_indices) {
      if (v < 0 || static_cast<std::size_t>(v) >= nv) return m;  // indices unusable
    }
  }

  // Valence and edge lengths over undirected edges.
  std::vector<int> valence(nv, 0);
  std::vector<char> boundary(nv, 0);
  const std::vector<HalfEdge> h = sorted_half_edges(mesh);
  std::vector<double> lengths;
  for (std::size_t i = 0; i < h.size();) {
    std::size_t j = i;
    while (j < h.size() && h[j].lo == h[i].lo && h[j].hi == h[i].hi) ++j;
    ++valence[h[i].lo];
    ++valence[h[i].hi];
    if (j - i == 1) boundary[h[i].lo] = boundary[h[i].hi] = 1;
    lengths.push_back((mesh.vertices[h[i].lo] - mesh.vertices[h[i].hi]).norm());
    i = j;
  }
  for (std::size_t v = 0; v < nv; ++v) {
    if (valence[v] == 0) continue;
    if (boundary[v]) {
      if (valence[v] != 3) ++m.irregular_vertices;
    } else {
      if (valence[v] != 4) ++m.irregular_vertices;
      m.valence_defect_sum += 4 - valence[v];
    }
  }
  if (!lengths.empty()) {
    double sum = std::accumulate(lengths.begin(), lengths.end(), 0.0);
    m.edge_length_mean = sum / lengths.size();
    double var = 0;
    for (double l : lengths) var += (l - m.edge_length_mean) * (l - m.edge_length_mean);
    m.edge_length_cv = m.edge_length_mean > 0 ? std::sqrt(var / lengths.size()) / m.edge_length_mean : 0;
  }

  // Corner angles and scaled Jacobian over quads.
  double angle_sq = 0, sj_sum = 0;
  int corners = 0, quads = 0, sj_low = 0;
  m.angle_min_deg = 180;
  m.angle_max_deg = 0;
  m.scaled_jacobian_min = 1;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    if (mesh.face_size(f) != 4 || !face_valid(mesh, f)) continue;
    auto vs = mesh.face(f);
    const Vec3 p[4] = {mesh.vertices[vs[0]], mesh.vertices[vs[1]], mesh.vertices[vs[2]], mesh.vertices[vs[3]]};
    Vec3 nc = (p[1] - p[0] + p[2] - p[3]).cross(p[2] - p[1] + p[3] - p[0]);
    if (nc.norm() > 0) nc.normalize();
    double sj = std::numeric_limits<double>::infinity();
    for (int i = 0; i < 4; ++i) {
      const Vec3 in = p[i] - p[(i + 3) % 4];   // L_{i-1}
      const Vec3 out = p[(i + 1) % 4] - p[i];  // L_i
      const double denom = in.norm() * out.norm();
      const double cos_a = denom > 0 ? std::clamp((-in).dot(out) / denom, -1.0, 1.0) : 1.0;
      const double angle = std::acos(cos_a) * 180.0 / kPi;
      angle_sq += (angle - 90.0) * (angle - 90.0);
      ++corners;
      m.angle_min_deg = std::min(m.angle_min_deg, angle);
      m.angle_max_deg = std::max(m.angle_max_deg, angle);
      sj = std::min(sj, denom > 0 ? in.cross(out).dot(nc) / denom : -1.0);
    }
    sj_sum += sj;
    m.scaled_jacobian_min = std::min(m.scaled_jacobian_min, sj);
    if (sj < 0.5) ++sj_low;
    ++quads;
  }
  if (corners > 0) {
    m.angle_rms_deviation_deg = std::sqrt(angle_sq / corners);
    m.scaled_jacobian_mean = sj_sum / quads;
    m.scaled_jacobian_below_half = double(sj_low) / quads;
  } else {
    m.angle_min_deg = m.angle_max_deg = 0;
    m.scaled_jacobian_min = 0;
  }

  if (probes != nullptr && !probes->empty() && mesh.face_count() > 0) {
    DistanceStats a = points_to_mesh(mesh, *probes, diagonal, probe_distances);
    m.points_to_mesh_rms = a.rms;
    m.points_to_mesh_max = a.max;
  }
  return m;
}

// Whether compute_one() got as far as the distances (it stops early on unusable indices).
bool has_distances(const Mesh& mesh, const MeshMetrics& m) {
  if (mesh.face_count() == 0) return false;
  if (m.topology.degenerate_faces > 0) {
    for (int32_t v : mesh.face_indices) {
      if (v < 0 || static_cast<std::size_t>(v) >= mesh.vertices.size()) return false;
    }
  }
  return true;
}

}  // namespace

std::vector<MeshMetrics> compute_metrics(const std::vector<const Mesh*>& meshes, const DistanceReference& reference) {
  std::vector<MeshMetrics> out(meshes.size());
  const bool with_probes = reference.probes != nullptr && !reference.probes->empty();
  parallel_for(
      static_cast<int64_t>(meshes.size()),
      [&](int64_t t) {
        ScopedWorkerLimit serial(1);
        out[t] = compute_one(*meshes[t], with_probes ? reference.probes : nullptr, reference.diagonal,
                             t == 0 ? reference.first_mesh_probe_distances : nullptr);
      },
      1);
  if (reference.index != nullptr && reference.index->size() > 0) {
    for (std::size_t i = 0; i < meshes.size(); ++i) {
      if (!has_distances(*meshes[i], out[i])) continue;
      DistanceStats b = mesh_to_points(*meshes[i], *reference.index, reference.centre, reference.scale,
                                       reference.diagonal);
      out[i].mesh_to_points_rms = b.rms;
      out[i].mesh_to_points_max = b.max;
    }
  }
  return out;
}

int points_between_pieces(const Mesh& mesh, const std::vector<Vec3>& points, double gap, double* min_gap) {
  if (min_gap != nullptr) *min_gap = std::numeric_limits<double>::infinity();
  UnionFind uf(mesh.vertices.size());
  std::vector<std::array<int32_t, 3>> tris;
  std::vector<Vec3> centroids;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    if (!face_valid(mesh, f)) continue;
    auto vs = mesh.face(f);
    for (std::size_t i = 1; i < vs.size(); ++i) uf.unite(vs[0], vs[i]);
    for (std::size_t i = 1; i + 1 < vs.size(); ++i) {
      tris.push_back({vs[0], vs[i], vs[i + 1]});
      centroids.push_back((mesh.vertices[vs[0]] + mesh.vertices[vs[i]] + mesh.vertices[vs[i + 1]]) / 3.0);
    }
  }
  if (tris.empty() || points.empty()) return 0;
  // Each triangle's piece, found here: UnionFind::find compresses paths (writes), so not in the loop below.
  std::vector<int> tri_piece(tris.size());
  for (std::size_t t = 0; t < tris.size(); ++t) tri_piece[t] = uf.find(tris[t][0]);
  StatusOr<KnnIndex> tree = KnnIndex::build(std::move(centroids));
  if (!tree.is_ok()) return 0;
  constexpr int kNearest = 48;
  const int k = static_cast<int>(std::min<std::size_t>(kNearest, tris.size()));
  std::vector<double> through(points.size());  // per point: its distances to its two nearest pieces, summed
  parallel_for(static_cast<int64_t>(points.size()), [&](int64_t i) {
    int32_t idx[kNearest];
    double d2[kNearest];
    const Vec3& p = points[i];
    const int found = tree->knn(p, k, idx, d2);
    int first_piece = -1;
    double first = std::numeric_limits<double>::infinity(), second = first;
    for (int j = 0; j < found; ++j) {
      const auto& tri = tris[idx[j]];
      const double d = (closest_on_triangle(p, mesh.vertices[tri[0]], mesh.vertices[tri[1]], mesh.vertices[tri[2]]) - p).norm();
      const int piece = tri_piece[idx[j]];
      if (piece == first_piece) {
        first = std::min(first, d);
      } else if (d < first) {
        second = first_piece >= 0 ? first : second;
        first = d;
        first_piece = piece;
      } else {
        second = std::min(second, d);
      }
    }
    through[i] = first + second;
  });
  int count = 0;
  for (double d : through) {
    count += d < gap;
    if (min_gap != nullptr) *min_gap = std::min(*min_gap, d);
  }
  return count;
}

std::vector<Vec3> distance_probes(const std::vector<Vec3>& points) {
  // A statistic: a large cloud is probed at a stride, at most kMaxDistanceProbes points.
  const std::size_t stride = std::max<std::size_t>(1, points.size() / kMaxDistanceProbes);
  std::vector<Vec3> probes;
  probes.reserve((points.size() + stride - 1) / stride);
  for (std::size_t i = 0; i < points.size(); i += stride) probes.push_back(points[i]);
  return probes;
}

std::vector<MeshMetrics> compute_metrics(const std::vector<const Mesh*>& meshes, const PointCloud* reference) {
  const bool with_reference = reference != nullptr && !reference->empty();
  const std::vector<Vec3> probes = with_reference ? distance_probes(reference->positions) : std::vector<Vec3>();
  const double diagonal = with_reference ? bounding_box(reference->positions).diagonal() : 0.0;
  // The reference's tree and each mesh's metrics are independent tasks, mostly serial code (tree
  // builds, sorts): they run side by side, each on one thread, then the mesh -> points queries
  // share the tree in parallel.
  std::optional<KnnIndex> tree;
  std::vector<MeshMetrics> out(meshes.size());
  const int64_t tasks = static_cast<int64_t>(meshes.size()) + (with_reference ? 1 : 0);
  parallel_for(
      tasks,
      [&](int64_t t) {
        ScopedWorkerLimit serial(1);
        if (t < static_cast<int64_t>(meshes.size())) {
          out[t] = compute_one(*meshes[t], with_reference ? &probes : nullptr, diagonal);
          return;
        }
        StatusOr<KnnIndex> built = KnnIndex::build(reference->positions);
        if (built.is_ok()) tree.emplace(std::move(built).value());
      },
      1);
  if (tree) {
    for (std::size_t i = 0; i < meshes.size(); ++i) {
      if (!has_distances(*meshes[i], out[i])) continue;
      DistanceStats b = mesh_to_points(*meshes[i], *tree, Vec3::Zero(), 1.0, diagonal);
      out[i].mesh_to_points_rms = b.rms;
      out[i].mesh_to_points_max = b.max;
    }
  }
  return out;
}

MeshMetrics compute_metrics(const Mesh& mesh, const PointCloud* reference) {
  return std::move(compute_metrics(std::vector<const Mesh*>{&mesh}, reference).front());
}

}  // namespace quadcloud
