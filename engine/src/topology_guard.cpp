#include "topology_guard.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <map>
#include <utility>
#include <vector>

#include <Eigen/Eigenvalues>

#include "stages/clean_mesh.h"
#include "stages/estimate.h"
#include "stages/subsample.h"

namespace quadcloud {

namespace {

// How the cloud reads at `p` (normal `n`): one-sided when the centroid of its points near `p` lies
// off it and they are one sheet (not a thin part whose other side lies across the normal: an ear
// thinner than the sampling looks like the rim of a sheet, and its rim is no boundary). Near: the
// kLoopProbeNeighbours nearest, or every point within `reach` when those are closer (a dense cloud).
// `scratch` holds them.
enum class Sidedness { kOneSided, kCentred, kOtherSheet };
Sidedness sidedness(const KnnIndex& cloud, const Vec3& p, const Vec3& n, double sheet_offset, double reach,
                    std::vector<int32_t>& scratch) {
  int32_t idx[kLoopProbeNeighbours];
  double d2[kLoopProbeNeighbours];
  int found = cloud.knn(p, kLoopProbeNeighbours, idx, d2);
  const int32_t* near = idx;
  if (found == kLoopProbeNeighbours && d2[found - 1] < reach * reach) {
    cloud.radius(p, reach, scratch);
    near = scratch.data();
    found = static_cast<int>(scratch.size());
  }
  if (found < 8) return Sidedness::kOneSided;
  Vec3 c = Vec3::Zero();
  double r2 = 0;
  int off_sheet = 0;
  for (int j = 0; j < found; ++j) {
    const Vec3& q = cloud.points()[near[j]];
    c += q;
    r2 += (q - p).squaredNorm();
    if (std::abs((q - p).dot(n)) > sheet_offset) ++off_sheet;
  }
  if (off_sheet >= kOtherSheetShare * found) return Sidedness::kOtherSheet;
  c /= found;
  const double rms = std::sqrt(r2 / found);
  return (c - p).norm() > kOneSidedOffset * rms ? Sidedness::kOneSided : Sidedness::kCentred;
}

// Whether the cloud is one-sided along `loop` (vertices of `surrogate`, a real boundary) or the loop is
// a gap of the sampling (topology_of): most of its voting vertices read one-sided (sidedness). A
// vertex does not vote when its cloud point is isolated (at most kIsolatedPoints cloud points within
// kIsolatedSpacings point spacings: an outlier the reference took in; 1% outliers on a tube, its rim
// loop detoured through 12 of them that read as another sheet). A vertex that reads centred between
// two loop neighbours that read one-sided is a notch of the loop (a missing rim triangle: the thin
// tube's rim loop went in and out by 1.1-1.3 spacings, and 5 of its 12 vertices, the inner ones, had
// the cloud on both sides within the probe); it reads as the cloud does at its neighbours' midpoint,
// where the loop passes without the notch.
bool one_sided_loop(const KnnIndex& cloud, double point_spacing, const SurrogateMesh& surrogate, double spacing,
                    const std::vector<int32_t>& loop) {
  const Mesh& mesh = surrogate.mesh;
  const std::size_t n = loop.size();
  const double sheet_offset = kOtherSheetOffset * spacing, reach = kLoopProbeSpacings * spacing;
  std::vector<int32_t> scratch;
  std::vector<char> votes(n, 1);
  std::vector<Sidedness> read(n, Sidedness::kCentred);
  for (std::size_t i = 0; i < n; ++i) {
    const Vec3& p = mesh.vertices[loop[i]];
    int32_t idx[kIsolatedPoints + 1];
    double d2[kIsolatedPoints + 1];
    if (point_spacing > 0 &&
        cloud.knn_within(p, kIsolatedPoints + 1, kIsolatedSpacings * point_spacing, idx, d2) <= kIsolatedPoints) {
      votes[i] = 0;
      continue;
    }
    read[i] = sidedness(cloud, p, surrogate.normals[loop[i]], sheet_offset, reach, scratch);
  }
  int voters = 0, sided = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (!votes[i]) continue;
    ++voters;
    if (read[i] == Sidedness::kOneSided) {
      ++sided;
      continue;
    }
    const std::size_t a = (i + n - 1) % n, b = (i + 1) % n;
    if (read[i] != Sidedness::kCentred || a == i || !votes[a] || !votes[b] || read[a] != Sidedness::kOneSided ||
        read[b] != Sidedness::kOneSided) {
      continue;
    }
    const Vec3 mid = 0.5 * (mesh.vertices[loop[a]] + mesh.vertices[loop[b]]);
    const Vec3 sum = surrogate.normals[loop[a]] + surrogate.normals[loop[b]];
    const Vec3 normal = sum.norm() > 0 ? Vec3(sum.normalized()) : surrogate.normals[loop[i]];
    if (sidedness(cloud, mid, normal, sheet_offset, reach, scratch) == Sidedness::kOneSided) ++sided;
  }
  return 2 * sided > voters;
}

// The radius of the largest empty disc of the cloud that `loop` (vertices of `mesh`) bounds, in point
// spacings: the greatest distance to the nearest cloud point from probes on a 12 x 12 grid over the loop
// projected onto its plane (PCA of its vertices), those inside it; a probe counts only when that
// nearest point lies within 30 degrees of the plane (a disc of the surface has its nearest points on
// its rim; where the plane cuts through a curled part they lie across it: camelhead's short loops
// read 3.5 spacings without this, 2.2 with it). The spacing: the cloud's (`global_spacing`), or where
// the loop's vertices are farther apart (a sparser part) their local one, the median of the mean
// distance to their 6 nearest (estimate_sampling's) over sqrt(2) (a rim vertex sees half a disc).
double empty_disc_spacings(const KnnIndex& cloud, double global_spacing, const Mesh& mesh,
                           const std::vector<int32_t>& loop) {
  if (loop.size() < 3) return 0;
  Vec3 c = Vec3::Zero();
  std::vector<double> local;
  for (int32_t w : loop) {
    c += mesh.vertices[w];
    int32_t idx[7];
    double d2[7];
    const int found = cloud.knn(mesh.vertices[w], 7, idx, d2);
    double sum = 0;
    int counted = 0;
    for (int m = 0; m < found; ++m) {
      if (d2[m] <= 0) continue;  // the vertex's own point
      sum += std::sqrt(d2[m]);
      ++counted;
    }
    if (counted > 0) local.push_back(sum / counted);
  }
  c /= static_cast<double>(loop.size());
  double point_spacing = global_spacing;
  if (!local.empty()) {
    std::nth_element(local.begin(), local.begin() + local.size() / 2, local.end());
    point_spacing = std::max(point_spacing, local[local.size() / 2] / std::sqrt(2.0));
  }
  if (point_spacing <= 0) return 0;
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (int32_t w : loop) cov += (mesh.vertices[w] - c) * (mesh.vertices[w] - c).transpose();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
  const Vec3 u = eig.eigenvectors().col(2), v = eig.eigenvectors().col(1), n = u.cross(v);
  std::vector<double> x, y;
  double x0 = 0, x1 = 0, y0 = 0, y1 = 0;
  for (int32_t w : loop) {
    x.push_back((mesh.vertices[w] - c).dot(u));
    y.push_back((mesh.vertices[w] - c).dot(v));
    x0 = std::min(x0, x.back()), x1 = std::max(x1, x.back());
    y0 = std::min(y0, y.back()), y1 = std::max(y1, y.back());
  }
  const auto inside = [&](double px, double py) {  // even-odd rule
    bool in = false;
    for (std::size_t i = 0, j = x.size() - 1; i < x.size(); j = i++) {
      if ((y[i] > py) != (y[j] > py) && px < x[j] + (py - y[j]) * (x[i] - x[j]) / (y[i] - y[j])) in = !in;
    }
    return in;
  };
  constexpr int kGrid = 12;
  double empty2 = 0;
  for (int i = 0; i < kGrid; ++i) {
    for (int j = 0; j < kGrid; ++j) {
      const double px = x0 + (i + 0.5) * (x1 - x0) / kGrid, py = y0 + (j + 0.5) * (y1 - y0) / kGrid;
      if (!inside(px, py)) continue;
      const Vec3 p = c + px * u + py * v;
      int32_t nearest = 0;
      double d2 = 0;
      if (cloud.knn(p, 1, &nearest, &d2) != 1) continue;
      const Vec3 to = cloud.points()[nearest] - p;
      if (std::abs(to.dot(n)) <= 0.5 * to.norm()) empty2 = std::max(empty2, d2);
    }
  }
  return std::sqrt(empty2) / point_spacing;
}

// Edge keys (a << 32 | b, both under nv) in increasing order, as std::sort gives them: counted into
// runs by a, then each run (a vertex's few edges) sorted; several times faster than std::sort of the
// surrogate's half a million.
void sort_edge_keys(std::vector<uint64_t>& keys, std::size_t nv) {
  if (keys.size() >= (std::size_t{1} << 32) || nv >= (std::size_t{1} << 32) ||
      std::any_of(keys.begin(), keys.end(), [nv](uint64_t k) { return (k >> 32) >= nv; })) {
    std::sort(keys.begin(), keys.end());
    return;
  }
  std::vector<uint32_t> start(nv + 1, 0);
  for (const uint64_t k : keys) ++start[(k >> 32) + 1];
  for (std::size_t v = 0; v < nv; ++v) start[v + 1] += start[v];
  std::vector<uint32_t> fill(start.begin(), start.end() - 1);
  std::vector<uint64_t> sorted(keys.size());
  for (const uint64_t k : keys) sorted[fill[k >> 32]++] = k;
  for (std::size_t v = 0; v < nv; ++v) std::sort(sorted.begin() + start[v], sorted.begin() + start[v + 1]);
  keys.swap(sorted);
}

// Boundary half-edges of `mesh` (a -> b in a face, b -> a in none): the successor b of each vertex a
// that starts one, else -1. On the surrogate (manifold, disk or half-disk fans) each boundary vertex
// starts exactly one. The half-edges as sorted (a, b) keys: b -> a is a binary search. The successor
// of a vertex that starts several boundary half-edges is its last in that order (the greatest b), as
// a map assigned in key order would give.
std::vector<int32_t> boundary_successors(const Mesh& mesh) {
  std::vector<uint64_t> directed;
  directed.reserve(mesh.face_indices.size());
  const auto key = [](int32_t a, int32_t b) {
    return (static_cast<uint64_t>(static_cast<uint32_t>(a)) << 32) | static_cast<uint32_t>(b);
  };
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    const auto face = mesh.face(f);
    for (std::size_t i = 0; i < face.size(); ++i) directed.push_back(key(face[i], face[(i + 1) % face.size()]));
  }
  sort_edge_keys(directed, mesh.vertices.size());
  directed.erase(std::unique(directed.begin(), directed.end()), directed.end());
  std::vector<int32_t> next(mesh.vertices.size(), -1);
  for (const uint64_t e : directed) {
    const int32_t a = static_cast<int32_t>(e >> 32);
    const int32_t b = static_cast<int32_t>(e & 0xffffffffu);
    if (!std::binary_search(directed.begin(), directed.end(), key(b, a))) next[a] = b;
  }
  return next;
}

// The loops of `surrogate` (short ones and those not one-sided in the cloud counted as filled); loops
// are walked from their least start vertex up.
CloudTopology loop_topology(const SurrogateMesh& surrogate, double spacing, const KnnIndex* cloud);

// `surrogate` without its bridge faces (kBridgeAngleDeg), made manifold again (a vertex whose faces
// fell into two fans split in two, as clean_polygon_mesh does) with area-weighted vertex normals;
// how many bridges there were.
int remove_bridges(const SurrogateMesh& surrogate, SurrogateMesh* out) {
  const double min_cos = std::cos(kBridgeAngleDeg * 3.14159265358979323846 / 180);
  const Mesh& mesh = surrogate.mesh;
  out->mesh.clear();
  out->mesh.vertices = mesh.vertices;
  int bridges = 0;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    const auto face = mesh.face(f);
    bool bridge = false;
    if (face.size() == 3) {
      const Vec3 n = (mesh.vertices[face[1]] - mesh.vertices[face[0]]).cross(mesh.vertices[face[2]] - mesh.vertices[face[0]]);
      const double len = n.norm();
      if (len > 0) {
        for (int32_t v : face) bridge = bridge || n.dot(surrogate.normals[v]) < min_cos * len;
      }
    }
    if (bridge) {
      ++bridges;
    } else {
      out->mesh.add_face(face);
    }
  }
  if (bridges == 0) return 0;
  CleanMeshOptions manifold;
  manifold.max_hole_edges = 0;
  manifold.max_large_hole_edges = 0;
  clean_polygon_mesh(out->mesh, manifold);
  out->normals.assign(out->mesh.vertex_count(), Vec3::Zero());
  for (std::size_t f = 0; f < out->mesh.face_count(); ++f) {
    const auto face = out->mesh.face(f);
    if (face.size() < 3) continue;
    const Vec3 n = (out->mesh.vertices[face[1]] - out->mesh.vertices[face[0]])
                       .cross(out->mesh.vertices[face[2]] - out->mesh.vertices[face[0]]);
    for (int32_t v : face) out->normals[v] += n;
  }
  for (Vec3& n : out->normals) {
    const double len = n.norm();
    n = len > 0 ? Vec3(n / len) : Vec3(Vec3::UnitZ());
  }
  return bridges;
}

}  // namespace

namespace {

// Whether the ray from `o` along `d` crosses triangle (a, b, c) at a parameter over `t_min`
// (Moller-Trumbore).
bool ray_crosses(const Vec3& o, const Vec3& d, const Vec3& a, const Vec3& b, const Vec3& c, double t_min) {
  const Vec3 e1 = b - a, e2 = c - a, p = d.cross(e2);
  const double det = e1.dot(p);
  if (std::abs(det) < 1e-300) return false;
  const Vec3 s = o - a;
  const double u = s.dot(p) / det;
  if (u < 0 || u > 1) return false;
  const Vec3 q = s.cross(e1);
  const double v = d.dot(q) / det;
  if (v < 0 || u + v > 1) return false;
  return e2.dot(q) / det > t_min;
}

// CloudTopology::crossed_facing of `mesh` (triangles); `real_boundary`: the vertices of its real
// boundary loops (CloudTopology::boundary), whose pieces are not probed.
double crossed_facing_share(const Mesh& mesh, double spacing, std::vector<Vec3> real_boundary) {
  const std::size_t nf = mesh.face_count(), nv = mesh.vertices.size();
  if (nf == 0) return 0;
  // Pieces: faces joined through their vertices.
  std::vector<int32_t> parent(nv);
  for (std::size_t v = 0; v < nv; ++v) parent[v] = static_cast<int32_t>(v);
  const auto find = [&](int32_t v) {
    while (parent[v] != v) v = parent[v] = parent[parent[v]];
    return v;
  };
  std::vector<uint64_t> edges;
  edges.reserve(mesh.face_indices.size());
  const auto key = [](int32_t a, int32_t b) {
    if (a > b) std::swap(a, b);
    return (static_cast<uint64_t>(static_cast<uint32_t>(a)) << 32) | static_cast<uint32_t>(b);
  };
  for (std::size_t f = 0; f < nf; ++f) {
    const auto face = mesh.face(f);
    for (std::size_t i = 0; i < face.size(); ++i) {
      const int32_t a = find(face[i]), b = find(face[(i + 1) % face.size()]);
      if (a != b) parent[a] = b;
      edges.push_back(key(face[i], face[(i + 1) % face.size()]));
    }
  }
  sort_edge_keys(edges, nv);
  // A piece is probed when it is closed but for short loops (those counted as filled: a ray seldom
  // leaves through one): none of its edges on a real boundary loop, none with more than two faces.
  const auto less = [](const Vec3& a, const Vec3& b) {
    return a.x() != b.x() ? a.x() < b.x() : a.y() != b.y() ? a.y() < b.y() : a.z() < b.z();
  };
  std::sort(real_boundary.begin(), real_boundary.end(), less);
  const auto on_real_boundary = [&](int32_t v) {
    return std::binary_search(real_boundary.begin(), real_boundary.end(), mesh.vertices[v], less);
  };
  std::vector<char> open(nv, 0);
  for (std::size_t i = 0; i < edges.size();) {
    std::size_t j = i;
    while (j < edges.size() && edges[j] == edges[i]) ++j;
    const int32_t a = static_cast<int32_t>(edges[i] >> 32), b = static_cast<int32_t>(edges[i] & 0xffffffffu);
    if (j - i > 2 || (j - i == 1 && (on_real_boundary(a) || on_real_boundary(b)))) open[find(a)] = 1;
    i = j;
  }
  std::vector<std::size_t> probes;  // faces of closed pieces, evenly strided
  std::size_t closed_faces = 0;
  for (std::size_t f = 0; f < nf; ++f) closed_faces += mesh.face_size(f) == 3 && !open[find(mesh.face(f)[0])] ? 1 : 0;
  if (closed_faces == 0) return 0;
  const std::size_t stride = std::max<std::size_t>(1, closed_faces / kFacingProbes);
  for (std::size_t f = 0, k = 0; f < nf; ++f) {
    if (mesh.face_size(f) != 3 || open[find(mesh.face(f)[0])]) continue;
    if (k++ % stride == 0) probes.push_back(f);
  }
  // Candidate faces along a ray: those whose centroid lies within `reach` of one of its points
  // marched `reach` apart (which finds every face of circumradius up to reach / 2), and the larger ones.
  const double reach = kFacingMarchSpacings * spacing;
  std::vector<Vec3> centroids;
  std::vector<int32_t> centroid_face, large;
  Vec3 lo = mesh.vertices.empty() ? Vec3::Zero() : mesh.vertices[0], hi = lo;
  for (const Vec3& p : mesh.vertices) lo = lo.cwiseMin(p), hi = hi.cwiseMax(p);
  for (std::size_t g = 0; g < nf; ++g) {
    if (mesh.face_size(g) != 3) continue;
    const auto face = mesh.face(g);
    const Vec3 c = (mesh.vertices[face[0]] + mesh.vertices[face[1]] + mesh.vertices[face[2]]) / 3.0;
    double r = 0;
    for (int32_t v : face) r = std::max(r, (mesh.vertices[v] - c).norm());
    if (r > reach / 2) {
      large.push_back(static_cast<int32_t>(g));
    } else {
      centroids.push_back(c);
      centroid_face.push_back(static_cast<int32_t>(g));
    }
  }
  StatusOr<KnnIndex> tree = KnnIndex::build(std::move(centroids));
  if (!tree.is_ok()) return 0;
  const double length = (hi - lo).norm() + reach;
  std::vector<int32_t> stamp(nf, -1), near;
  // Per piece: probes whose ray crosses the mesh an odd number of times (facing into the solid), and all.
  std::vector<int> odd(nv, 0), all(nv, 0);
  for (std::size_t k = 0; k < probes.size(); ++k) {
    const std::size_t f = probes[k];
    const auto face = mesh.face(f);
    const Vec3 &a = mesh.vertices[face[0]], &b = mesh.vertices[face[1]], &c = mesh.vertices[face[2]];
    const Vec3 n = (b - a).cross(c - a);
    const double len = n.norm();
    if (!(len > 0)) continue;
    const Vec3 o = (a + b + c) / 3.0, d = n / len;
    const double t_min = 1e-6 * std::sqrt(len);
    int crossings = 0;
    const auto test = [&](int32_t g) {
      if (static_cast<std::size_t>(g) == f || stamp[g] == static_cast<int32_t>(k)) return;
      stamp[g] = static_cast<int32_t>(k);
      const auto other = mesh.face(g);
      crossings += ray_crosses(o, d, mesh.vertices[other[0]], mesh.vertices[other[1]], mesh.vertices[other[2]], t_min) ? 1 : 0;
    };
    for (int32_t g : large) test(g);
    for (double t = 0; t <= length; t += reach) {
      tree->radius(o + t * d, reach, near);
      for (int32_t i : near) test(centroid_face[i]);
    }
    const int32_t piece = find(face[0]);
    ++all[piece];
    odd[piece] += crossings % 2;
  }
  int crossed = 0, counted = 0;
  for (std::size_t v = 0; v < nv; ++v) {
    crossed += std::min(odd[v], all[v] - odd[v]);
    counted += all[v];
  }
  return counted > 0 ? static_cast<double>(crossed) / counted : 0.0;
}

// CloudTopology::uncovered of `surrogate` over `cloud`.
double uncovered_share(const SurrogateMesh& surrogate, double spacing, const KnnIndex& cloud) {
  const Mesh& mesh = surrogate.mesh;
  std::vector<char> used(mesh.vertices.size(), 0);
  for (int32_t v : mesh.face_indices) used[v] = 1;
  std::vector<Vec3> vertices;
  for (std::size_t v = 0; v < used.size(); ++v) {
    if (used[v]) vertices.push_back(mesh.vertices[v]);
  }
  if (vertices.empty() || cloud.size() == 0) return 0;
  StatusOr<KnnIndex> tree = KnnIndex::build(std::move(vertices));
  if (!tree.is_ok()) return 0;
  const std::size_t stride = std::max<std::size_t>(1, cloud.size() / kCoverProbes);
  const double far2 = kCoverSpacings * kCoverSpacings * spacing * spacing;
  int probes = 0, uncovered = 0;
  for (std::size_t i = 0; i < cloud.size(); i += stride) {
    ++probes;
    const Vec3& p = cloud.points()[i];
    int32_t nearest = 0;
    double d2 = 0;
    if (tree->knn(p, 1, &nearest, &d2) == 1 && d2 <= far2) continue;
    int32_t idx[kCoverDenseNeighbours];
    double nd2[kCoverDenseNeighbours];
    if (cloud.knn(p, kCoverDenseNeighbours, idx, nd2) == kCoverDenseNeighbours &&
        nd2[kCoverDenseNeighbours - 1] <= spacing * spacing) {
      ++uncovered;
    }
  }
  return probes > 0 ? static_cast<double>(uncovered) / probes : 0.0;
}

}  // namespace

namespace {

// The share of `mesh`'s face vertices outside its `kept` largest pieces (by vertices; pieces joined
// through vertices or edges).
double fragment_share(const Mesh& mesh, int kept) {
  std::vector<int32_t> parent(mesh.vertices.size());
  for (std::size_t v = 0; v < parent.size(); ++v) parent[v] = static_cast<int32_t>(v);
  const auto find = [&](int32_t v) {
    while (parent[v] != v) v = parent[v] = parent[parent[v]];
    return v;
  };
  std::vector<char> used(parent.size(), 0);
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    const auto face = mesh.face(f);
    for (int32_t v : face) {
      used[v] = 1;
      parent[find(v)] = find(face[0]);
    }
  }
  std::map<int32_t, int> sizes;
  int total = 0;
  for (std::size_t v = 0; v < parent.size(); ++v) {
    if (!used[v]) continue;
    ++sizes[find(static_cast<int32_t>(v))];
    ++total;
  }
  std::vector<int> by_size;
  for (const auto& [root, n] : sizes) by_size.push_back(n);
  std::sort(by_size.begin(), by_size.end(), std::greater<int>());
  int rest = 0;
  for (std::size_t i = static_cast<std::size_t>(std::max(kept, 0)); i < by_size.size(); ++i) rest += by_size[i];
  return total > 0 ? static_cast<double>(rest) / total : 0.0;
}

}  // namespace

CloudTopology topology_of(const SurrogateMesh& surrogate, double spacing, const KnnIndex* cloud) {
  CloudTopology c = loop_topology(surrogate, spacing, cloud);
  if (cloud != nullptr) c.uncovered = uncovered_share(surrogate, spacing, *cloud);
  c.crossed_facing = crossed_facing_share(surrogate.mesh, spacing, c.boundary);
  c.components_unbridged = c.components;
  c.boundary_loops_unbridged = c.boundary_loops;
  c.euler_unbridged = c.euler;
  SurrogateMesh unbridged;
  c.bridge_faces = remove_bridges(surrogate, &unbridged);
  if (c.bridge_faces > 0) {
    const CloudTopology u = loop_topology(unbridged, spacing, cloud);
    c.components_unbridged = u.components;
    c.boundary_loops_unbridged = u.boundary_loops;
    c.euler_unbridged = u.euler;
    if (u.components > c.components) c.unbridged_fragment_share = fragment_share(unbridged.mesh, c.components);
  }
  return c;
}

namespace {

CloudTopology loop_topology(const SurrogateMesh& surrogate, double spacing, const KnnIndex* cloud) {
  const Mesh& mesh = surrogate.mesh;
  const TopologyReport t = compute_topology(mesh);
  CloudTopology c;
  c.components = t.components;
  c.boundary_loops = t.boundary_loops;
  c.euler = t.euler;
  c.spacing = spacing;
  c.vertices = t.vertices;
  const std::size_t nv = mesh.vertices.size();
  const std::vector<int32_t> next = boundary_successors(mesh);
  std::vector<char> seen(nv, 0);
  double global_spacing = -1;  // the cloud's point spacing, at the first loop
  for (std::size_t start = 0; start < nv; ++start) {
    if (next[start] < 0 || seen[start]) continue;
    std::vector<int32_t> loop;
    double length = 0;
    int32_t v = static_cast<int32_t>(start);
    while (!seen[v]) {
      seen[v] = 1;
      loop.push_back(v);
      if (next[v] < 0) break;
      length += (mesh.vertices[next[v]] - mesh.vertices[v]).norm();
      v = next[v];
    }
    bool real = length >= kShortLoopSpacings * spacing;
    if (cloud != nullptr && global_spacing < 0) global_spacing = estimate_sampling(*cloud).spacing_median;
    if (!real && cloud != nullptr) real = empty_disc_spacings(*cloud, global_spacing, mesh, loop) >= kEmptyDiscSpacings;
    if (real && cloud != nullptr) real = one_sided_loop(*cloud, global_spacing, surrogate, spacing, loop);
    if (real && !surrogate.crease.empty()) {
      // Along an acute crease (SurrogateOptions::crease) a loop is a slit the surrogate did not
      // close, the cloud's surface going on across the edge: no boundary.
      std::size_t on_crease = 0;
      for (int32_t w : loop) on_crease += surrogate.crease[w] != 0;
      real = 2 * on_crease < loop.size();
    }
    if (!real) {
      ++c.short_loops;
      --c.boundary_loops;
      ++c.euler;
    } else {
      for (int32_t w : loop) c.boundary.push_back(mesh.vertices[w]);
      c.boundary_loop_sizes.push_back(static_cast<int>(loop.size()));
    }
  }
  return c;
}

}  // namespace

StatusOr<CloudTopology> estimate_cloud_topology(const PointCloud& oriented, const KnnIndex& index,
                                                const SurrogateOptions& options, Progress* progress,
                                                SurrogateMesh* built) {
  SubsampleOptions sub;
  sub.spacing = options.spacing;
  QC_ASSIGN_OR_RETURN(std::vector<int32_t> samples, subsample_poisson(oriented, sub, progress));
  QC_ASSIGN_OR_RETURN(SurrogateMesh surrogate, build_surrogate_mesh(oriented, index, samples, options, progress));
  CloudTopology topology = topology_of(surrogate, options.spacing, &index);
  if (built != nullptr) *built = std::move(surrogate);
  return topology;
}

bool topology_matches(const TopologyReport& mesh, const CloudTopology& reference, bool fragments) {
  const int mesh_genus2 = 2 * mesh.components - mesh.euler - mesh.boundary_loops;
  const int ref_genus2 = 2 * reference.components - reference.euler - reference.boundary_loops;
  const int unbridged_genus2 =
      2 * reference.components_unbridged - reference.euler_unbridged - reference.boundary_loops_unbridged;
  // Bridges join sheets of one piece: an unbridged reference with other components is no reading of
  // the cloud (bridges cut off a part), only one with fewer handles is.
  // ... but for fragments the bridges alone joined (kMaxBridgeFragmentShare).
  const bool unbridged_valid =
      reference.components_unbridged == reference.components ||
      (fragments && reference.components_unbridged > reference.components &&
       reference.unbridged_fragment_share <= kMaxBridgeFragmentShare);
  return mesh.manifold() && mesh.components == reference.components &&
         (mesh_genus2 == ref_genus2 || (unbridged_valid && mesh_genus2 == unbridged_genus2));
}

LoopMatch match_boundary_loops(const Mesh& mesh, const CloudTopology& reference, const KnnIndex* surrogate_boundary,
                               double tolerance, double h) {
  LoopMatch m;
  if (reference.boundary_loop_sizes.empty()) return m;
  // The mesh's boundary loops, walked from each unseen start.
  const std::size_t nv = mesh.vertices.size();
  const std::vector<int32_t> next = boundary_successors(mesh);
  std::vector<int> loop_of(nv, -1);
  std::vector<Vec3> points;
  std::vector<int> point_loop;
  int loops = 0;
  for (std::size_t start = 0; start < nv; ++start) {
    if (next[start] < 0 || loop_of[start] >= 0) continue;
    for (int32_t v = static_cast<int32_t>(start); v >= 0 && loop_of[v] < 0; v = next[v]) {
      loop_of[v] = loops;
      points.push_back(mesh.vertices[v]);
      point_loop.push_back(loops);
    }
    ++loops;
  }
  // The real loops' vertices, each with its loop.
  std::vector<int> ref_loop;
  for (std::size_t r = 0; r < reference.boundary_loop_sizes.size(); ++r) {
    ref_loop.insert(ref_loop.end(), static_cast<std::size_t>(reference.boundary_loop_sizes[r]), static_cast<int>(r));
  }
  StatusOr<KnnIndex> ref_index = KnnIndex::build(std::vector<Vec3>(reference.boundary));
  const double t2 = tolerance * tolerance;
  // run[(mesh loop, real loop)]: the mesh loop's vertices whose nearest real boundary vertex (within
  // the tolerance) is on that real loop.
  std::map<std::pair<int, int>, int> run;
  if (ref_index.is_ok()) {
    for (std::size_t i = 0; i < points.size(); ++i) {
      int32_t nearest = 0;
      double d2 = 0;
      if (ref_index->knn(points[i], 1, &nearest, &d2) == 1 && d2 <= t2) ++run[{point_loop[i], ref_loop[nearest]}];
    }
  }
  std::vector<std::vector<int>> follows(static_cast<std::size_t>(loops));  // long real loops each mesh loop runs along
  std::vector<std::size_t> start(reference.boundary_loop_sizes.size() + 1, 0);
  for (std::size_t r = 0; r < reference.boundary_loop_sizes.size(); ++r) {
    const int size = reference.boundary_loop_sizes[r];
    start[r + 1] = start[r] + static_cast<std::size_t>(size);
    int on_surrogate = 0;
    double length = 0;
    for (std::size_t i = start[r]; i < start[r + 1]; ++i) {
      const Vec3& p = reference.boundary[i];
      length += (reference.boundary[i + 1 < start[r + 1] ? i + 1 : start[r]] - p).norm();
      int32_t nearest = 0;
      double d2 = 0;
      if (surrogate_boundary == nullptr || (surrogate_boundary->knn(p, 1, &nearest, &d2) == 1 && d2 <= t2)) {
        ++on_surrogate;
      }
    }
    if (2 * on_surrogate < size || length < kTornLoopMinTolerances * tolerance) continue;
    ++m.followed;
    // The mesh loops that run along it: kTornRunShare of its length in edges of their vertices or more.
    for (int l = 0; l < loops; ++l) {
      const auto it = run.find({l, static_cast<int>(r)});
      if (it != run.end() && it->second >= kTornRunShare * length / h) follows[static_cast<std::size_t>(l)].push_back(static_cast<int>(r));
    }
  }
  // A mesh loop that runs along two long real loops joins them (a band torn across).
  for (const std::vector<int>& along : follows) m.merged += std::max(0, static_cast<int>(along.size()) - 1);
  return m;
}

bool bridges_change_reading(const CloudTopology& reference) {
  return reference.bridge_faces > 0 &&
         (reference.components_unbridged != reference.components || reference.euler_unbridged != reference.euler ||
          reference.boundary_loops_unbridged != reference.boundary_loops);
}

bool bounds_solids(const CloudTopology& reference) { return reference.crossed_facing <= kMaxCrossedFacing; }

std::string describe(int euler, int loops, int components) {
  return "chi " + std::to_string(euler) + ", " + std::to_string(loops) + (loops == 1 ? " boundary loop, " : " boundary loops, ") +
         std::to_string(components) + (components == 1 ? " component" : " components");
}

std::string describe(const TopologyReport& t) {
  std::string s = describe(t.euler, t.boundary_loops, t.components);
  if (!t.manifold()) s += ", not manifold";
  return s;
}

std::string describe(const CloudTopology& t) {
  std::string s = describe(t.euler, t.boundary_loops, t.components);
  if (t.euler_unbridged != t.euler || t.boundary_loops_unbridged != t.boundary_loops ||
      t.components_unbridged != t.components) {
    s += " (" + describe(t.euler_unbridged, t.boundary_loops_unbridged, t.components_unbridged) + " without its " +
         std::to_string(t.bridge_faces) + " bridge faces)";
  }
  return s;
}

}  // namespace quadcloud
