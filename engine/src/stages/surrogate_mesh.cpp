#include "stages/surrogate_mesh.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <numbers>
#include <numeric>
#include <string>
#include <utility>

#include <Eigen/Geometry>

#include "parallel.h"
#include "stages/knn_graph.h"

namespace quadcloud {
namespace {

constexpr const char* kStage = "surrogate_mesh";
using Tri = std::array<int32_t, 3>;
using Vec2 = Eigen::Vector2d;

double radians(double degrees) { return degrees * std::numbers::pi / 180; }

// Rotate so the smallest index comes first, keeping the cyclic order (and so the orientation).
Tri canonical(Tri t) {
  const int m = t[0] < t[1] ? (t[0] < t[2] ? 0 : 2) : (t[1] < t[2] ? 1 : 2);
  return {t[m], t[(m + 1) % 3], t[(m + 2) % 3]};
}

// Neighbours of every sample within `radius`, nearest first (ties by index), at most `max_k`.
StatusOr<std::vector<std::vector<int32_t>>> gather_neighbours(const std::vector<Vec3>& points, double radius,
                                                              int max_k) {
  QC_ASSIGN_OR_RETURN(const KnnIndex index, KnnIndex::build(points));
  std::vector<std::vector<int32_t>> result(points.size());
  parallel_for_chunks(static_cast<int64_t>(points.size()), [&](int64_t begin, int64_t end) {
    // The max_k + 1 nearest within the radius (the sample itself among them), by a bounded search:
    // the radius is set by the sparsest sample and holds far more than max_k samples elsewhere.
    std::vector<int32_t> found(max_k + 1);
    std::vector<double> d2(max_k + 1);
    for (int64_t i = begin; i < end; ++i) {
      const int count = index.knn_within(points[i], max_k + 1, radius, found.data(), d2.data());
      result[i].reserve(std::min(count, max_k));
      for (int c = 0; c < count && static_cast<int>(result[i].size()) < max_k; ++c) {
        if (found[c] != i) result[i].push_back(found[c]);
      }
    }
  }, 256);
  return result;
}

// Drop samples that the surface fit moved within options.min_separation of an earlier kept one with
// a compatible normal (noise made them look apart): they lose their neighbour lists and vanish from
// all others. Returns how many were dropped.
int64_t thin_out(const std::vector<Vec3>& pos, const std::vector<Vec3>& nrm, const SurrogateOptions& options,
                 std::vector<std::vector<int32_t>>& neighbours) {
  const double min_d2 = std::pow(options.min_separation * options.spacing, 2);
  const double min_cos = std::cos(radians(options.max_normal_angle_deg));
  std::vector<char> dropped(pos.size(), 0);
  int64_t count = 0;
  for (std::size_t i = 0; i < pos.size(); ++i) {
    for (int32_t j : neighbours[i]) {
      if ((pos[j] - pos[i]).squaredNorm() >= min_d2) break;
      if (static_cast<std::size_t>(j) < i && !dropped[j] && nrm[j].dot(nrm[i]) >= min_cos) {
        dropped[i] = 1;
        ++count;
        break;
      }
    }
  }
  if (count == 0) return 0;
  for (std::size_t i = 0; i < pos.size(); ++i) {
    if (dropped[i]) {
      neighbours[i].clear();
      continue;
    }
    std::erase_if(neighbours[i], [&](int32_t j) { return dropped[j] != 0; });
  }
  return count;
}

// Convex polygon whose edge k runs from vertex k to vertex k+1 and lies on the bisector of
// neighbour label[k] (or on the bounding square when label[k] < 0).
struct Cell {
  std::vector<Vec2> vertex;
  std::vector<int32_t> label;
};

// Clip `cell` by the half-plane of points closer to the origin than to q (bisector of label `j`).
void clip_cell(Cell& cell, const Vec2& q, int32_t j, Cell& scratch) {
  scratch.vertex.clear();
  scratch.label.clear();
  const double c = 0.5 * q.squaredNorm();
  const std::size_t n = cell.vertex.size();
  for (std::size_t k = 0; k < n; ++k) {
    const Vec2& p0 = cell.vertex[k];
    const Vec2& p1 = cell.vertex[(k + 1) % n];
    const double h0 = p0.dot(q) - c, h1 = p1.dot(q) - c;
    if (h0 <= 0) {
      scratch.vertex.push_back(p0);
      scratch.label.push_back(cell.label[k]);
      if (h1 > 0) {
        scratch.vertex.push_back(p0 + (p1 - p0) * (h0 / (h0 - h1)));
        scratch.label.push_back(j);
      }
    } else if (h1 <= 0) {
      scratch.vertex.push_back(p0 + (p1 - p0) * (h0 / (h0 - h1)));
      scratch.label.push_back(cell.label[k]);
    }
  }
  std::swap(cell, scratch);
}

// Local scale of a sample: the mean distance of its nearest cloud points to this many neighbours over
// kSampleSpacingRatio (that mean over the Poisson-disk radius, for samples drawn at s), at least s and
// at most kMaxLocalScale s.
constexpr int kLocalSpacingNeighbours = 6;
constexpr double kSampleSpacingRatio = 1.3;
constexpr double kMaxLocalScale = 3.0;

// Triangles of sample i's Delaunay umbrella in its tangent plane, counter-clockwise about its normal.
// They are the corners of i's Voronoi cell among its (filtered, projected) neighbours; the corner's
// distance from i is the triangle's circumradius, so corners beyond `max_circumradius` are skipped.
void propose_fan(int32_t i, const std::vector<Vec3>& pos, const std::vector<Vec3>& nrm,
                 const std::vector<int32_t>& neighbours, const SurrogateOptions& options, double s,
                 std::vector<Tri>& out) {
  const Vec3& p = pos[i];
  const Vec3& n = nrm[i];
  const Vec3 e1 = n.unitOrthogonal();
  const Vec3 e2 = n.cross(e1);
  const double rho = options.max_circumradius * s;
  const double min_normal_cos = std::cos(radians(options.max_normal_angle_deg));
  const double max_plane_sin = std::sin(radians(options.max_plane_angle_deg));
  const double half = rho * 1.01;
  Cell cell{{Vec2(-half, -half), Vec2(half, -half), Vec2(half, half), Vec2(-half, half)}, {-1, -1, -1, -1}};
  Cell scratch;
  double reach = half * std::sqrt(2.0);  // farthest cell corner from the origin
  for (int32_t j : neighbours) {
    const Vec3 d = pos[j] - p;
    const double len = d.norm();
    if (len >= 2 * reach) break;  // its bisector cannot cut the cell any more
    if (len <= 0 || nrm[j].dot(n) < min_normal_cos) continue;
    if (std::abs(d.dot(n)) > max_plane_sin * len) continue;
    Vec2 q(d.dot(e1), d.dot(e2));
    const double qlen = q.norm();
    if (qlen <= 1e-12 * len) continue;
    q *= len / qlen;  // keep the 3D distance: less distortion on curved parts
    clip_cell(cell, q, j, scratch);
    reach = 0;
    for (const Vec2& v : cell.vertex) reach = std::max(reach, v.norm());
  }
  const std::size_t m = cell.vertex.size();
  for (std::size_t k = 0; k < m; ++k) {
    const int32_t a = cell.label[(k + m - 1) % m], b = cell.label[k];
    if (a < 0 || b < 0 || a == b || cell.vertex[k].norm() > rho) continue;
    out.push_back({i, a, b});
  }
}

struct Candidate {
  Tri tri;
  int votes;
  double shape;  // circumradius / shortest edge, >= 1/sqrt(3); smaller is better
};

double shape_ratio(const Vec3& a, const Vec3& b, const Vec3& c) {
  const double la = (b - c).norm(), lb = (c - a).norm(), lc = (a - b).norm();
  const double area2 = (b - a).cross(c - a).norm();
  if (area2 <= 0) return std::numeric_limits<double>::infinity();
  const double circumradius = la * lb * lc / (2 * area2);
  return circumradius / std::min({la, lb, lc});
}

// Triangles with their vote counts (how many of their vertices proposed them, same orientation).
std::vector<Candidate> count_votes(std::vector<Tri> proposals, const std::vector<Vec3>& pos) {
  for (Tri& t : proposals) t = canonical(t);
  std::sort(proposals.begin(), proposals.end());
  std::vector<Candidate> result;
  for (std::size_t k = 0; k < proposals.size();) {
    std::size_t e = k;
    while (e < proposals.size() && proposals[e] == proposals[k]) ++e;
    const Tri& t = proposals[k];
    result.push_back({t, static_cast<int>(e - k), shape_ratio(pos[t[0]], pos[t[1]], pos[t[2]])});
    k = e;
  }
  return result;
}

// A triangle set with at most one face per directed edge, so every edge has one or two faces and
// two faces on an edge are consistently oriented.
class TriangleSet {
 public:
  explicit TriangleSet(std::size_t vertices) : vertex_faces_(vertices) {}

  bool can_add(const Tri& t) const {
    if (t[0] == t[1] || t[1] == t[2] || t[2] == t[0]) return false;
    for (int k = 0; k < 3; ++k) {
      if (face_of(t[k], t[(k + 1) % 3]) >= 0) return false;
    }
    return true;
  }
  int32_t add(const Tri& t) {
    const auto f = static_cast<int32_t>(faces_.size());
    faces_.push_back(t);
    alive_.push_back(1);
    for (int k = 0; k < 3; ++k) vertex_faces_[t[k]].push_back(f);
    ++alive_count_;
    return f;
  }
  void remove(int32_t f) {
    if (!alive_[f]) return;
    alive_[f] = 0;
    const Tri& t = faces_[f];
    for (int k = 0; k < 3; ++k) {
      auto& vf = vertex_faces_[t[k]];
      vf.erase(std::find(vf.begin(), vf.end(), f));
    }
    --alive_count_;
  }
  // Face using the directed edge u -> v, or -1: a scan of u's few faces (a hash map of half-edges
  // cost more, mostly in the edge flips).
  int32_t face_of(int32_t u, int32_t v) const {
    for (const int32_t f : vertex_faces_[u]) {
      const Tri& t = faces_[f];
      if ((t[0] == u && t[1] == v) || (t[1] == u && t[2] == v) || (t[2] == u && t[0] == v)) return f;
    }
    return -1;
  }
  bool has_edge(int32_t u, int32_t v) const { return face_of(u, v) >= 0 || face_of(v, u) >= 0; }
  bool alive(int32_t f) const { return alive_[f] != 0; }
  const Tri& face(int32_t f) const { return faces_[f]; }
  std::size_t face_slots() const { return faces_.size(); }
  std::size_t alive_count() const { return alive_count_; }
  std::size_t vertex_count() const { return vertex_faces_.size(); }
  const std::vector<int32_t>& faces_at(int32_t v) const { return vertex_faces_[v]; }

 private:
  std::vector<Tri> faces_;
  std::vector<char> alive_;
  std::vector<std::vector<int32_t>> vertex_faces_;  // alive faces only
  std::size_t alive_count_ = 0;
};

// Accept candidates in tiers of decreasing votes, better shapes first; returns faces rejected.
// Unit normal of a triangle, or zero when degenerate.
Vec3 face_normal(const Tri& t, const std::vector<Vec3>& pos) {
  const Vec3 n = (pos[t[1]] - pos[t[0]]).cross(pos[t[2]] - pos[t[0]]);
  const double len = n.norm();
  return len > 0 ? Vec3(n / len) : Vec3::Zero();
}

// A face fits when it faces along its vertices' normals and folds by less than `max_fold` (radians)
// against the faces already on its edges.
bool fits(const Tri& t, const std::vector<Vec3>& pos, const std::vector<Vec3>& nrm, const TriangleSet& set,
          double max_fold) {
  const Vec3 n = face_normal(t, pos);
  if (n.dot((nrm[t[0]] + nrm[t[1]] + nrm[t[2]]).normalized()) < 0.5) return false;
  const double min_cos = std::cos(max_fold);
  for (int k = 0; k < 3; ++k) {
    const int32_t g = set.face_of(t[(k + 1) % 3], t[k]);
    if (g >= 0 && face_normal(set.face(g), pos).dot(n) < min_cos) return false;
  }
  return true;
}

int64_t accept_by_votes(std::vector<Candidate>& candidates, int min_votes, const std::vector<Vec3>& pos,
                        const std::vector<Vec3>& nrm, TriangleSet& set) {
  std::sort(candidates.begin(), candidates.end(), [](const Candidate& a, const Candidate& b) {
    if (a.votes != b.votes) return a.votes > b.votes;
    if (a.shape != b.shape) return a.shape < b.shape;
    return a.tri < b.tri;
  });
  int64_t rejected = 0;
  for (const Candidate& c : candidates) {
    if (c.votes < min_votes) break;
    // Faces all three vertices agree on only need to fit the normals; the others also must not fold.
    const double max_fold = radians(c.votes == 3 ? 120 : 90);
    if (set.can_add(c.tri) && fits(c.tri, pos, nrm, set, max_fold)) {
      set.add(c.tri);
    } else {
      ++rejected;
    }
  }
  return rejected;
}

// The faces around v split into fans (connected through edges at v); index of each face's fan.
int fans_at(const TriangleSet& set, int32_t v, std::vector<int>& fan_of) {
  const std::vector<int32_t>& faces = set.faces_at(v);
  const int n = static_cast<int>(faces.size());
  // Union-find over the faces, on the stack for the usual few (this runs for every vertex).
  constexpr int kOnStack = 32;
  int parent_stack[kOnStack], id_stack[kOnStack];
  std::vector<int> parent_heap, id_heap;
  if (n > kOnStack) {
    parent_heap.resize(n);
    id_heap.resize(n);
  }
  int* parent = n > kOnStack ? parent_heap.data() : parent_stack;
  int* id = n > kOnStack ? id_heap.data() : id_stack;
  std::iota(parent, parent + n, 0);
  auto find = [&](int x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  for (int a = 0; a < n; ++a) {
    const Tri& ta = set.face(faces[a]);
    for (int b = a + 1; b < n; ++b) {
      const Tri& tb = set.face(faces[b]);
      int shared = 0;
      for (int x : ta) shared += (x != v && (x == tb[0] || x == tb[1] || x == tb[2]));
      if (shared > 0) parent[find(a)] = find(b);
    }
  }
  fan_of.assign(n, -1);
  int fans = 0;
  std::fill(id, id + n, -1);
  for (int a = 0; a < n; ++a) {
    const int r = find(a);
    if (id[r] < 0) id[r] = fans++;
    fan_of[a] = id[r];
  }
  return fans;
}

// Make every vertex a single fan by removing all but its largest fan; returns faces removed.
int64_t fix_nonmanifold_vertices(TriangleSet& set) {
  int64_t removed = 0;
  std::vector<int32_t> work(set.vertex_count());
  std::iota(work.begin(), work.end(), 0);
  std::vector<char> queued(set.vertex_count(), 1);
  std::vector<int> fan_of;
  while (!work.empty()) {
    const int32_t v = work.back();
    work.pop_back();
    queued[v] = 0;
    const int fans = fans_at(set, v, fan_of);
    if (fans <= 1) continue;
    const std::vector<int32_t> faces = set.faces_at(v);
    std::vector<int> size(fans, 0);
    for (int f : fan_of) ++size[f];
    const int keep = static_cast<int>(std::max_element(size.begin(), size.end()) - size.begin());
    for (std::size_t a = 0; a < faces.size(); ++a) {
      if (fan_of[a] == keep) continue;
      for (int32_t u : set.face(faces[a])) {
        if (!queued[u]) {
          queued[u] = 1;
          work.push_back(u);
        }
      }
      set.remove(faces[a]);
      ++removed;
    }
  }
  return removed;
}

// Boundary loops as vertex sequences following the boundary half-edges (vertices must be single fans).
std::vector<std::vector<int32_t>> boundary_loops(const TriangleSet& set) {
  std::vector<int32_t> next(set.vertex_count(), -1);
  std::vector<int32_t> starts;
  for (std::size_t f = 0; f < set.face_slots(); ++f) {
    if (!set.alive(static_cast<int32_t>(f))) continue;
    const Tri& t = set.face(static_cast<int32_t>(f));
    for (int k = 0; k < 3; ++k) {
      const int32_t u = t[k], v = t[(k + 1) % 3];
      if (set.face_of(v, u) < 0) {
        next[u] = v;
        starts.push_back(u);
      }
    }
  }
  std::sort(starts.begin(), starts.end());
  std::vector<char> seen(set.vertex_count(), 0);
  std::vector<std::vector<int32_t>> loops;
  for (int32_t s : starts) {
    if (seen[s]) continue;
    std::vector<int32_t> loop;
    for (int32_t v = s; v >= 0 && !seen[v]; v = next[v]) {
      seen[v] = 1;
      loop.push_back(v);
    }
    loops.push_back(std::move(loop));
  }
  return loops;
}

enum class FillResult { kFilled, kImpossible, kUncovered };

// Close a boundary loop by the triangulation of least total shape cost (dynamic programming over
// the polygon), never adding an edge the mesh already has, and only where the cloud covers the fill:
// every face centre and new edge midpoint within `max_gap` of a cloud point, or within `max_cap` of
// one that lies within 1.5 `max_gap` of its normal line (a chord under a cap, across a spike's base).
// With `trial`, folds are allowed and nothing is added: would an unfolded fill be covered?
FillResult fill_loop(const std::vector<int32_t>& loop, const std::vector<Vec3>& pos, const std::vector<Vec3>& nrm,
                     const KnnIndex& cloud_index, double max_gap, double max_cap, TriangleSet& set,
                     int64_t& faces_added, bool trial = false) {
  const int n = static_cast<int>(loop.size());
  if (n < 3) return FillResult::kImpossible;
  constexpr double kInf = std::numeric_limits<double>::infinity();
  // Fill faces fold at most 90 degrees against their neighbours, 135 around a loop whose normals
  // turn by more than 90 degrees (a slit along the rim of a part thinner than s).
  double min_normal_dot = 1;
  for (int a = 0; a < n; ++a) {
    for (int b = a + 1; b < n; ++b) min_normal_dot = std::min(min_normal_dot, nrm[loop[a]].dot(nrm[loop[b]]));
  }
  const double min_fold_cos = trial ? -2.0 : min_normal_dot < 0 ? -std::sqrt(0.5) : 0.0;
  // Face (i, j, k) for i < k < j is emitted as loop[i], loop[j], loop[k]: opposite to the boundary.
  auto cost = [&](int i, int k, int j) {
    const Vec3 &a = pos[loop[i]], &b = pos[loop[j]], &c = pos[loop[k]];
    const Vec3 normal = (b - a).cross(c - a);
    const double area2 = normal.norm();
    if (area2 <= 0) return kInf;
    const double ratio = ((b - a).squaredNorm() + (c - b).squaredNorm() + (a - c).squaredNorm()) /
                         (2 * std::sqrt(3.0) * area2);
    const Vec3 vertex_normal = nrm[loop[i]] + nrm[loop[j]] + nrm[loop[k]];
    if (normal.dot(vertex_normal) <= 0) return kInf;  // a fill facing against the normals is no hole
    // No fold against the face already on a loop edge (i, k) or (k, j): its half-edge runs forward.
    for (const auto& [p, q] : {std::pair{i, k}, std::pair{k, j}, std::pair{j, i}}) {
      const int32_t g = set.face_of(loop[p], loop[q]);
      if (g >= 0 && face_normal(set.face(g), pos).dot(normal) < min_fold_cos * area2) return kInf;
    }
    return ratio;
  };
  auto chord_ok = [&](int i, int j) {
    return j - i == 1 || (i == 0 && j == n - 1) || !set.has_edge(loop[i], loop[j]);
  };
  std::vector<double> w(static_cast<std::size_t>(n) * n, 0);
  std::vector<int> split(static_cast<std::size_t>(n) * n, -1);
  for (int len = 2; len < n; ++len) {
    for (int i = 0; i + len < n; ++i) {
      const int j = i + len;
      double best = kInf;
      int arg = -1;
      if (chord_ok(i, j)) {
        for (int k = i + 1; k < j; ++k) {
          const double c = w[i * n + k] + w[k * n + j] + cost(i, k, j);
          if (c < best) {
            best = c;
            arg = k;
          }
        }
      }
      w[i * n + j] = best;
      split[i * n + j] = arg;
    }
  }
  if (!(w[n - 1] < kInf)) return FillResult::kImpossible;
  std::vector<Tri> tris;
  std::vector<std::pair<Vec3, Vec3>> probes;  // point, unit normal of its fill face
  std::vector<std::pair<int, int>> stack{{0, n - 1}};
  while (!stack.empty()) {
    const auto [i, j] = stack.back();
    stack.pop_back();
    if (j - i < 2) continue;
    const int k = split[i * n + j];
    tris.push_back({loop[i], loop[j], loop[k]});
    const Vec3 fn = face_normal(tris.back(), pos);
    probes.emplace_back((pos[loop[i]] + pos[loop[j]] + pos[loop[k]]) / 3, fn);
    if (!(i == 0 && j == n - 1)) probes.emplace_back((pos[loop[i]] + pos[loop[j]]) / 2, fn);
    stack.emplace_back(i, k);
    stack.emplace_back(k, j);
  }
  for (const Tri& t : tris) {
    if (!set.can_add(t)) return FillResult::kImpossible;  // not for a simple loop; checked before any change
  }
  // Covered: a cloud point near each probe, or on its normal line not too far off (the fill is a
  // chord under a curved cap or across the base of a thin spike: a fingertip, a claw).
  int32_t nearest = 0;
  double d2 = 0;
  std::vector<int32_t> around;
  for (const auto& [q, fn] : probes) {
    if (cloud_index.knn(q, 1, &nearest, &d2) < 1) return FillResult::kUncovered;
    if (d2 <= max_gap * max_gap) continue;
    cloud_index.radius(q, max_cap, around);
    bool on_line = false;
    for (int32_t c : around) {
      const Vec3 offset = cloud_index.points()[c] - q;
      const double along = offset.dot(fn);
      if ((offset - along * fn).squaredNorm() <= 2.25 * max_gap * max_gap) {
        on_line = true;
        break;
      }
    }
    if (!on_line) return FillResult::kUncovered;
  }
  if (trial) return FillResult::kFilled;
  for (const Tri& t : tris) set.add(t);
  faces_added += static_cast<int64_t>(tris.size());
  return FillResult::kFilled;
}

// Loop length in input units.
double perimeter(const std::vector<int32_t>& loop, const std::vector<Vec3>& pos) {
  double total = 0;
  for (std::size_t k = 0; k < loop.size(); ++k) total += (pos[loop[(k + 1) % loop.size()]] - pos[loop[k]]).norm();
  return total;
}

// Connected components through shared edges; component id per face slot (-1 for dead faces).
int face_components(const TriangleSet& set, std::vector<int>& component) {
  component.assign(set.face_slots(), -1);
  int count = 0;
  std::vector<int32_t> stack;
  for (std::size_t f0 = 0; f0 < set.face_slots(); ++f0) {
    if (!set.alive(static_cast<int32_t>(f0)) || component[f0] >= 0) continue;
    component[f0] = count;
    stack.assign(1, static_cast<int32_t>(f0));
    while (!stack.empty()) {
      const int32_t f = stack.back();
      stack.pop_back();
      const Tri& t = set.face(f);
      for (int k = 0; k < 3; ++k) {
        const int32_t g = set.face_of(t[(k + 1) % 3], t[k]);
        if (g >= 0 && component[g] < 0) {
          component[g] = count;
          stack.push_back(g);
        }
      }
    }
    ++count;
  }
  return count;
}

// Remove components with fewer than `min_share` of all faces, unless they are pieces of surface
// (SurrogateOptions::min_piece_area, _samples, max_piece_face_area, min_piece_gap).
struct ComponentDrop {
  int64_t components = 0, faces = 0;  // removed
  int64_t kept = 0;                   // under the share, kept as pieces of surface
};
StatusOr<ComponentDrop> drop_small_components(TriangleSet& set, const std::vector<Vec3>& pos,
                                              const SurrogateOptions& options) {
  std::vector<int> component;
  const int count = face_components(set, component);
  std::vector<int64_t> size(count, 0);
  std::vector<double> area(count, 0);
  for (std::size_t f = 0; f < component.size(); ++f) {
    const int c = component[f];
    if (c < 0) continue;
    ++size[c];
    const Tri& t = set.face(static_cast<int32_t>(f));
    area[c] += 0.5 * (pos[t[1]] - pos[t[0]]).cross(pos[t[2]] - pos[t[0]]).norm();
  }
  const int64_t largest = count > 0 ? *std::max_element(size.begin(), size.end()) : 0;
  const double limit = options.min_component_share * static_cast<double>(set.alive_count());
  std::vector<int> vertex_component(set.vertex_count(), -1);
  std::vector<int64_t> samples(count, 0);
  for (std::size_t v = 0; v < set.vertex_count(); ++v) {
    const std::vector<int32_t>& faces = set.faces_at(static_cast<int32_t>(v));
    if (faces.empty()) continue;
    vertex_component[v] = component[faces.front()];
    ++samples[vertex_component[v]];
  }
  const double s2 = options.spacing * options.spacing;
  std::vector<char> drop(count, 0), candidate(count, 0);
  bool any_candidate = false;
  for (int c = 0; c < count; ++c) {
    if (size[c] >= limit || size[c] >= largest) continue;
    drop[c] = 1;
    candidate[c] = area[c] >= options.min_piece_area * s2 && samples[c] >= options.min_piece_samples &&
                   area[c] <= options.max_piece_face_area * s2 * static_cast<double>(size[c]);
    any_candidate = any_candidate || candidate[c];
  }
  // A piece within min_piece_gap of another component is a part of it torn off at this spacing (a
  // thin handle's, a tube's): dropped, as the share rule does.
  if (any_candidate) {
    std::vector<Vec3> used;
    std::vector<int> used_component;
    for (std::size_t v = 0; v < set.vertex_count(); ++v) {
      if (vertex_component[v] < 0) continue;
      used.push_back(pos[v]);
      used_component.push_back(vertex_component[v]);
    }
    QC_ASSIGN_OR_RETURN(const KnnIndex index, KnnIndex::build(used));
    std::vector<int32_t> near;
    for (std::size_t i = 0; i < used.size(); ++i) {
      const int c = used_component[i];
      if (!candidate[c]) continue;
      index.radius(used[i], options.min_piece_gap * options.spacing, near);
      for (int32_t j : near) {
        if (used_component[j] != c) {
          candidate[c] = 0;
          break;
        }
      }
    }
  }
  ComponentDrop out;
  for (int c = 0; c < count; ++c) {
    if (!drop[c]) continue;
    if (candidate[c]) {
      drop[c] = 0;
      ++out.kept;
      continue;
    }
    ++out.components;
    out.faces += size[c];
  }
  for (std::size_t f = 0; f < component.size(); ++f) {
    if (component[f] >= 0 && drop[component[f]]) set.remove(static_cast<int32_t>(f));
  }
  return out;
}

double corner_angle(const Vec3& at, const Vec3& a, const Vec3& b) {
  const Vec3 u = a - at, v = b - at;
  return std::atan2(u.cross(v).norm(), u.dot(v));
}

// Flip interior edges whose opposite angles sum past pi (Delaunay), when the flip keeps the mesh
// manifold and unfolded; returns the number of flips.
int64_t flip_edges(TriangleSet& set, const std::vector<Vec3>& pos, const std::vector<Vec3>& nrm, int passes) {
  const double min_cos = std::cos(radians(60));
  auto agrees = [&](const Tri& t) {
    const Vec3 fn = (pos[t[1]] - pos[t[0]]).cross(pos[t[2]] - pos[t[0]]);
    const double len = fn.norm();
    if (len <= 0) return false;
    const Vec3 vn = (nrm[t[0]] + nrm[t[1]] + nrm[t[2]]).normalized();
    return fn.dot(vn) > min_cos * len;
  };
  int64_t flips = 0;
  // The last pass that flipped an edge at each vertex. An edge's test reads only its two faces, the
  // faces' vertices and their face counts, so it cannot change unless a flip touched a vertex of
  // one of them: a face none of whose vertices was touched in the last pass or so far in this one
  // was tested last pass, with the same outcome (no flip). Later passes test only the others.
  std::vector<int> touched(set.vertex_count(), 0);
  for (int pass = 1; pass <= passes; ++pass) {
    int64_t flips_this_pass = 0;
    const std::size_t slots = set.face_slots();
    for (std::size_t f1 = 0; f1 < slots; ++f1) {
      if (!set.alive(static_cast<int32_t>(f1))) continue;
      const Tri& t0 = set.face(static_cast<int32_t>(f1));
      if (touched[t0[0]] < pass - 1 && touched[t0[1]] < pass - 1 && touched[t0[2]] < pass - 1) continue;
      for (int k = 0; k < 3 && set.alive(static_cast<int32_t>(f1)); ++k) {
        const Tri t1 = set.face(static_cast<int32_t>(f1));
        const int32_t a = t1[k], b = t1[(k + 1) % 3], c = t1[(k + 2) % 3];
        const int32_t f2 = set.face_of(b, a);
        if (f2 < 0 || f2 < static_cast<int32_t>(f1)) continue;  // each interior edge once per pass
        const Tri& t2 = set.face(f2);
        const int32_t d = t2[0] != a && t2[0] != b ? t2[0] : (t2[1] != a && t2[1] != b ? t2[1] : t2[2]);
        // The angle test first (it rejects most edges): two acute opposite angles sum below pi.
        if ((pos[a] - pos[c]).dot(pos[b] - pos[c]) > 0 && (pos[b] - pos[d]).dot(pos[a] - pos[d]) > 0) continue;
        const double opposite = corner_angle(pos[c], pos[a], pos[b]) + corner_angle(pos[d], pos[b], pos[a]);
        if (opposite <= std::numbers::pi + 1e-9) continue;
        if (c == d || set.has_edge(c, d)) continue;
        if (set.faces_at(a).size() < 4 || set.faces_at(b).size() < 4) continue;
        const Tri n1{a, d, c}, n2{d, b, c};
        if (!agrees(n1) || !agrees(n2)) continue;
        set.remove(static_cast<int32_t>(f1));
        set.remove(f2);
        set.add(n1);
        set.add(n2);
        touched[a] = touched[b] = touched[c] = touched[d] = pass;
        ++flips_this_pass;
      }
    }
    flips += flips_this_pass;
    if (flips_this_pass == 0) break;
  }
  return flips;
}

// A loop longer than max_hole_perimeter may still be a slit: the two sides of a gap under
// kSlitWidth sample spacings, as along an acute edge, where the faces are closer than a spacing for
// a spacing or two out from the edge and the fans of one face do not reach the other (a prism of 30
// degrees: a slit 53 samples long the length of the edge; a cone of height 0.5 on its base disc: 201
// vertices around its rim). Most of its vertices (kSlitShare) have a loop vertex at least 3 steps
// away along the loop within kSlitWidth; loops of up to kSlitMaxVertices only (the fill is a cubic
// dynamic programme). Its fill must still be covered by the cloud, as every hole's.
constexpr double kSlitWidth = 1.5;
constexpr double kSlitShare = 0.9;
constexpr std::size_t kSlitMaxVertices = 256;
// ... and at least this share of its vertices near an acute crease (SurrogateOptions::crease).
constexpr double kSlitCreaseShare = 0.5;

bool is_slit(const std::vector<int32_t>& loop, const std::vector<Vec3>& pos, double s,
             const std::vector<uint8_t>& crease) {
  const std::size_t n = loop.size();
  if (n < 8 || n > kSlitMaxVertices || crease.empty()) return false;
  std::size_t on_crease = 0;
  for (int32_t v : loop) on_crease += crease[v] != 0;
  if (static_cast<double>(on_crease) < kSlitCreaseShare * static_cast<double>(n)) return false;
  const double width2 = kSlitWidth * kSlitWidth * s * s;
  std::size_t paired = 0;
  for (std::size_t i = 0; i < n; ++i) {
    for (std::size_t j = 0; j < n; ++j) {
      const std::size_t steps = std::min((i + n - j) % n, (j + n - i) % n);
      if (steps >= 3 && (pos[loop[i]] - pos[loop[j]]).squaredNorm() <= width2) {
        ++paired;
        break;
      }
    }
  }
  return static_cast<double>(paired) >= kSlitShare * static_cast<double>(n);
}

// Fill the boundary loops up to options.max_hole_perimeter that the cloud covers (and slits). A loop with no
// valid fill (it would fold or repeat an edge) loses the faces along it and is tried again, up to
// kHoleRounds times, if it is at most options.max_regrow_perimeter long or a folding fill would be
// covered (never an outer boundary: its fill faces against the normals).
void close_holes(TriangleSet& set, const std::vector<Vec3>& pos, const std::vector<Vec3>& nrm,
                 const std::vector<uint8_t>& crease,
                 const std::vector<double>& scale, const KnnIndex& cloud_index, const SurrogateOptions& options,
                 SurrogateMesh& out) {
  constexpr int kHoleRounds = 3;
  for (int round = 0; round < kHoleRounds; ++round) {
    bool grown = false;
    out.holes_uncovered = out.holes_unfillable = 0;  // as left by the last round
    for (const std::vector<int32_t>& loop : boundary_loops(set)) {
      double s = 0;  // the loop's scale: the largest of its vertices'
      for (int32_t v : loop) s = std::max(s, scale[v]);
      const double length = perimeter(loop, pos);
      if (length > options.max_hole_perimeter * s && !is_slit(loop, pos, s, crease)) continue;
      const FillResult r = fill_loop(loop, pos, nrm, cloud_index, options.max_hole_gap * s,
                                     options.max_hole_cap * s, set, out.hole_faces_added);
      if (r == FillResult::kFilled) ++out.holes_filled;
      if (r == FillResult::kUncovered) ++out.holes_uncovered;
      if (r != FillResult::kImpossible) continue;
      // Regrow short loops, and longer ones whose fill would be covered but folds (a slit along a rim).
      int64_t unused = 0;
      const bool regrow =
          length <= options.max_regrow_perimeter * s ||
          fill_loop(loop, pos, nrm, cloud_index, options.max_hole_gap * s, options.max_hole_cap * s, set, unused,
                    /*trial=*/true) == FillResult::kFilled;
      if (round + 1 == kHoleRounds || !regrow) {
        ++out.holes_unfillable;
        continue;
      }
      for (std::size_t k = 0; k < loop.size(); ++k) {
        const int32_t f = set.face_of(loop[k], loop[(k + 1) % loop.size()]);
        if (f >= 0) {
          set.remove(f);
          ++out.hole_faces_removed;
        }
      }
      grown = true;
    }
    if (!grown) break;
    out.nonmanifold_fixes += fix_nonmanifold_vertices(set);
  }
}

Status check_options(const PointCloud& cloud, const std::vector<int32_t>& samples, const SurrogateOptions& o) {
  if (!cloud.has_normals()) return Status(StatusCode::kInvalidArgument, kStage, "oriented normals required");
  if (!(o.spacing > 0) || !std::isfinite(o.spacing)) {
    return Status(StatusCode::kInvalidArgument, kStage, "spacing must be a positive finite length");
  }
  if (o.crease != nullptr && o.crease->size() != cloud.size()) {
    return Status(StatusCode::kInvalidArgument, kStage, "crease flags must be one per cloud point");
  }
  if (!(o.neighbour_radius > 0) || !(o.max_circumradius > 0) || o.max_neighbours < 3 || o.min_votes < 1 ||
      o.min_votes > 3 || !(o.max_hole_perimeter >= 0) || !(o.max_hole_gap >= 0) || !(o.max_hole_cap >= 0) || !(o.fit_radius >= 0) ||
      !(o.min_separation >= 0) || !(o.min_component_share >= 0) || !(o.min_piece_area >= 0) ||
      o.min_piece_samples < 0 || !(o.max_piece_face_area >= 0) || !(o.min_piece_gap >= 0) || o.flip_passes < 0) {
    return Status(StatusCode::kInvalidArgument, kStage, "invalid surrogate options");
  }
  for (int32_t i : samples) {
    if (i < 0 || static_cast<std::size_t>(i) >= cloud.size()) {
      return Status(StatusCode::kInvalidArgument, kStage, "sample index out of range");
    }
  }
  return Status::ok();
}

// Compact the alive faces into `out.mesh` over the vertices they use; checks the guarantees.
Status emit_mesh(const TriangleSet& set, const std::vector<Vec3>& pos, const std::vector<Vec3>& nrm,
                 const std::vector<int32_t>& samples, SurrogateMesh& out) {
  std::vector<int32_t> remap(set.vertex_count(), -1);
  std::vector<int> fan_of;
  for (std::size_t v = 0; v < set.vertex_count(); ++v) {
    if (set.faces_at(static_cast<int32_t>(v)).empty()) continue;
    if (fans_at(set, static_cast<int32_t>(v), fan_of) != 1) {
      return Status(StatusCode::kInternal, kStage, "non-manifold vertex left after repair");
    }
    remap[v] = static_cast<int32_t>(out.mesh.vertices.size());
    out.mesh.vertices.push_back(pos[v]);
    out.source.push_back(samples[v]);
    out.normals.push_back(nrm[v]);
  }
  out.samples_unused = static_cast<int64_t>(set.vertex_count() - out.mesh.vertices.size());
  for (std::size_t f = 0; f < set.face_slots(); ++f) {
    if (!set.alive(static_cast<int32_t>(f))) continue;
    const Tri& t = set.face(static_cast<int32_t>(f));
    out.mesh.add_face({remap[t[0]], remap[t[1]], remap[t[2]]});
  }
  const std::vector<std::vector<int32_t>> loops = boundary_loops(set);
  out.boundary_loops = static_cast<int>(loops.size());
  for (const std::vector<int32_t>& loop : loops) {
    for (int32_t v : loop) out.boundary_vertices.push_back(remap[v]);
  }
  std::sort(out.boundary_vertices.begin(), out.boundary_vertices.end());
  std::vector<int> component;
  out.components = face_components(set, component);
  return Status::ok();
}

}  // namespace

StatusOr<SurrogateMesh> build_surrogate_mesh(const PointCloud& cloud, const std::vector<int32_t>& samples,
                                             const SurrogateOptions& options, Progress* progress) {
  QC_RETURN_IF_ERROR(check_options(cloud, samples, options));
  QC_ASSIGN_OR_RETURN(const KnnIndex cloud_index, KnnIndex::build(cloud.positions));
  return build_surrogate_mesh(cloud, cloud_index, samples, options, progress);
}

StatusOr<SurrogateMesh> build_surrogate_mesh(const PointCloud& cloud, const KnnIndex& cloud_index,
                                             const std::vector<int32_t>& samples, const SurrogateOptions& options,
                                             Progress* progress) {
  QC_RETURN_IF_ERROR(check_options(cloud, samples, options));
  if (cloud_index.size() != cloud.size()) {
    return Status(StatusCode::kInvalidArgument, kStage, "cloud_index is not over the cloud's points");
  }
  const double s = options.spacing;
  const std::size_t m = samples.size();
  std::vector<Vec3> pos(m), nrm(m);
  for (std::size_t i = 0; i < m; ++i) {
    pos[i] = cloud.positions[samples[i]];
    nrm[i] = cloud.normals[samples[i]].normalized();
  }
  // Where the cloud is sparser than s (an uneven scan), the samples are its points, as far apart as
  // they are: the fan and hole sizes follow the local spacing there.
  std::vector<double> scale(m, s);
  parallel_for(static_cast<int64_t>(m), [&](int64_t i) {
    int32_t idx[kLocalSpacingNeighbours + 1];
    double d2[kLocalSpacingNeighbours + 1];
    const int found = cloud_index.knn(pos[i], kLocalSpacingNeighbours + 1, idx, d2);
    double local = 0;
    for (int k = 1; k < found; ++k) local += std::sqrt(d2[k]);
    if (found > 1) scale[i] = std::clamp(local / (found - 1) / kSampleSpacingRatio, s, kMaxLocalScale * s);
  });
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.0));
  // Denoise: each sample onto the local surface fit, with the fit's normal.
  if (options.fit_radius > 0) {
    const SurfaceProjectionOptions fit{
        .k = 10, .radius = options.fit_radius * s, .max_k = 64, .iterations = 2, .quadric = true};
    QC_ASSIGN_OR_RETURN(SurfaceFrames frames,
                        project_to_surface_frames(cloud_index, cloud.normals, pos, nrm, fit, progress));
    // Near an acute crease one quadric does not follow the surface: its fit over both faces lies
    // across the wedge, its normal tilted (on the cone of height 1 on its base disc the rim's turned
    // up to 90 degrees, its sign a toss-up) and its position off the faces, and the samples whose fit
    // is taken and those whose is not tear apart where they meet. There a sample stays as it was, a
    // cloud point with its normal (the crease's rounded one, refit_thin_parts): cones on their base
    // torn or bridged at 1000 quads, seeds 3-39, 5 -> 2 (fits kept unless they turned over 60 degrees).
    const auto on_crease = [&](std::size_t i) {
      return options.crease != nullptr && (*options.crease)[samples[i]] != 0;
    };
    for (std::size_t i = 0; i < m; ++i) {
      if (on_crease(i)) continue;
      pos[i] = frames.positions[i];
      nrm[i] = frames.normals[i];
    }
  }
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.1));

  // Each sample proposes the triangles of its tangent-plane Delaunay umbrella.
  QC_ASSIGN_OR_RETURN(std::vector<std::vector<int32_t>> neighbours,
                      gather_neighbours(pos, options.neighbour_radius * *std::max_element(scale.begin(), scale.end()),
                                        options.max_neighbours));
  SurrogateMesh out;
  out.samples_merged = thin_out(pos, nrm, options, neighbours);
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.2));
  std::vector<std::vector<Tri>> fans(m);
  parallel_for(static_cast<int64_t>(m), [&](int64_t i) {
    if (!neighbours[i].empty()) propose_fan(static_cast<int32_t>(i), pos, nrm, neighbours[i], options, scale[i], fans[i]);
  }, 256);
  std::vector<Tri> proposals;
  for (const auto& fan : fans) proposals.insert(proposals.end(), fan.begin(), fan.end());
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.4));

  // Keep triangles the vertices agree on, then repair to a manifold and close small holes.
  std::vector<Candidate> candidates = count_votes(std::move(proposals), pos);
  out.faces_proposed = static_cast<int64_t>(candidates.size());
  TriangleSet set(m);
  out.faces_dropped = accept_by_votes(candidates, options.min_votes, pos, nrm, set);
  out.faces_voted_in = static_cast<int64_t>(set.alive_count());
  if (set.alive_count() == 0) {
    return Status(StatusCode::kDegenerateInput, kStage, "no triangle was agreed on; spacing too small or too large?");
  }
  out.nonmanifold_fixes = fix_nonmanifold_vertices(set);
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.6));

  std::vector<uint8_t> crease;  // per sample: near an acute crease
  if (options.crease != nullptr) {
    crease.resize(m);
    for (std::size_t i = 0; i < m; ++i) crease[i] = (*options.crease)[samples[i]];
  }
  close_holes(set, pos, nrm, crease, scale, cloud_index, options, out);
  QC_ASSIGN_OR_RETURN(const ComponentDrop drop, drop_small_components(set, pos, options));
  out.components_dropped = drop.components;
  out.faces_in_dropped_components = drop.faces;
  out.small_pieces_kept = drop.kept;
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.8));

  out.edge_flips = flip_edges(set, pos, nrm, options.flip_passes);
  if (set.alive_count() == 0) return Status(StatusCode::kDegenerateInput, kStage, "no faces left after repair");
  QC_RETURN_IF_ERROR(emit_mesh(set, pos, nrm, samples, out));
  if (options.crease != nullptr) {
    out.crease.resize(out.source.size());
    for (std::size_t v = 0; v < out.source.size(); ++v) out.crease[v] = (*options.crease)[out.source[v]];
  }
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0));
  return out;
}

}  // namespace quadcloud
