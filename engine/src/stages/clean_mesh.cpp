#include "stages/clean_mesh.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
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
}

// Closes an even loop with a grid of quads, a x b, whose four sides are runs of a, b, a and b loop
// edges: the corners are the loop vertices whose turning is nearest a right angle, the opposite
// sides as long as each other, and the inner vertices a Coons patch of the four sides (the caller
// projects them). A fan around one vertex gives its centre a valence of half the loop (camelhead's
// holes: corners of 36 degrees); the grid's inner vertices have four. Of the best few corner
// choices the one whose quads are squarest is taken; none is taken (returns false) when every one
// has a quad that is not convex in the loop's mean plane.
bool fill_with_grid(Mesh& mesh, const std::vector<int32_t>& loop, CleanMeshReport& report) {
  const int n = static_cast<int>(loop.size());
  if (n < 4 || n % 2 != 0) return false;
  const int half = n / 2;
  using V = Eigen::Vector3d;
  std::vector<V> p(n);
  for (int i = 0; i < n; ++i) p[i] = mesh.vertices[loop[i]];
  V normal = V::Zero();
  for (int i = 0; i < n; ++i) normal += p[i].cross(p[(i + 1) % n]);
  if (!(normal.norm() > 0)) return false;
  normal.normalize();
  // Interior angle at each loop vertex (degrees, 0..360) in the plane of `normal`, the faces going
  // round the loop in its order; a corner pays (angle - 90)^2 instead of (angle - 180)^2.
  constexpr double kDeg = 180.0 / 3.14159265358979323846;
  std::vector<double> corner_cost(n), prefix(n + 1, 0.0);
  for (int i = 0; i < n; ++i) {
    const V next = p[(i + 1) % n] - p[i], prev = p[(i + n - 1) % n] - p[i];
    double angle = std::atan2(normal.dot(next.cross(prev)), next.dot(prev)) * kDeg;
    if (angle < 0) angle += 360;
    corner_cost[i] = (angle - 90) * (angle - 90) - (angle - 180) * (angle - 180);
    prefix[i + 1] = prefix[i] + (p[(i + 1) % n] - p[i]).norm();
  }
  const double edge = prefix[n] / n;
  if (!(edge > 0)) return false;
  auto run_length = [&](int from, int count) {  // length of `count` loop edges from vertex `from`
    const int to = from + count;
    return to <= n ? prefix[to] - prefix[from] : prefix[n] - prefix[from] + prefix[to - n];
  };
  // A side length mismatch of one edge costs as much as a corner 10 degrees off.
  constexpr double kMismatchWeight = 100;
  struct Candidate {
    double cost;
    int s, a;
  };
  std::vector<Candidate> candidates;
  for (int s = 0; s < n; ++s) {
    for (int a = 1; a < half; ++a) {
      const int b = half - a;
      if (a > b || (a == b && s >= half)) continue;  // the same grid from another corner
      const double m0 = (run_length(s, a) - run_length((s + half) % n, a)) / edge;
      const double m1 = (run_length((s + a) % n, b) - run_length((s + half + a) % n, b)) / edge;
      const double cost = corner_cost[s] + corner_cost[(s + a) % n] + corner_cost[(s + half) % n] +
                          corner_cost[(s + half + a) % n] + kMismatchWeight * (m0 * m0 + m1 * m1);
      candidates.push_back({cost, s, a});
    }
  }
  if (candidates.empty()) return false;  // n == 4 has a == b == 1 for s < 2: not empty
  constexpr std::size_t kTried = 8;
  const std::size_t tried = std::min(kTried, candidates.size());
  std::partial_sort(candidates.begin(), candidates.begin() + static_cast<std::ptrdiff_t>(tried), candidates.end(),
                    [](const Candidate& x, const Candidate& y) {
                      return x.cost != y.cost ? x.cost < y.cost : (x.s != y.s ? x.s < y.s : x.a < y.a);
                    });
  // Grid of candidate (s, a): point (i, j), 0 <= i <= a, 0 <= j <= b; the loop runs along j = 0
  // (i up), i = a (j up), j = b (i down), i = 0 (j down).
  auto boundary_index = [&](int s, int a, int b, int i, int j) {
    int k;
    if (j == 0) k = s + i;
    else if (i == a) k = s + a + j;
    else if (j == b) k = s + a + b + (a - i);
    else k = s + 2 * a + b + (b - j);
    return k % n;
  };
  double best_rms = std::numeric_limits<double>::infinity();
  int best = -1;
  std::vector<V> best_points;
  for (std::size_t c = 0; c < tried; ++c) {
    const int s = candidates[c].s, a = candidates[c].a, b = half - a;
    std::vector<V> g((a + 1) * (b + 1));
    auto at = [&](int i, int j) -> V& { return g[j * (a + 1) + i]; };
    for (int i = 0; i <= a; ++i) {
      for (int j = 0; j <= b; ++j) {
        if (i == 0 || j == 0 || i == a || j == b) at(i, j) = p[boundary_index(s, a, b, i, j)];
      }
    }
    for (int i = 1; i < a; ++i) {
      for (int j = 1; j < b; ++j) {
        const double u = static_cast<double>(i) / a, v = static_cast<double>(j) / b;
        at(i, j) = (1 - v) * at(i, 0) + v * at(i, b) + (1 - u) * at(0, j) + u * at(a, j) -
                   ((1 - u) * (1 - v) * at(0, 0) + u * (1 - v) * at(a, 0) + (1 - u) * v * at(0, b) + u * v * at(a, b));
      }
    }
    double sum = 0;
    bool convex = true;
    for (int i = 0; i < a && convex; ++i) {
      for (int j = 0; j < b && convex; ++j) {
        const V q[4] = {at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)};
        V face_normal = V::Zero();
        for (int k = 0; k < 4; ++k) face_normal += q[k].cross(q[(k + 1) % 4]);
        if (!(face_normal.dot(normal) > 0)) {
          convex = false;
          break;
        }
        face_normal.normalize();
        for (int k = 0; k < 4; ++k) {
          const V e1 = q[(k + 1) % 4] - q[k], e2 = q[(k + 3) % 4] - q[k];
          const double l = e1.norm() * e2.norm();
          if (!(l > 0) || e1.cross(e2).dot(face_normal) <= 0.05 * l) {
            convex = false;
            break;
          }
          const double angle = std::acos(std::clamp(e1.dot(e2) / l, -1.0, 1.0)) * kDeg - 90;
          sum += angle * angle;
        }
      }
    }
    const double rms = std::sqrt(sum / (4.0 * a * b));
    if (convex && rms < best_rms) {
      best_rms = rms;
      best = static_cast<int>(c);
      best_points = std::move(g);
    }
  }
  if (best < 0) return false;
  const int s = candidates[best].s, a = candidates[best].a, b = half - a;
  std::vector<int32_t> id((a + 1) * (b + 1));
  for (int j = 0; j <= b; ++j) {
    for (int i = 0; i <= a; ++i) {
      if (i == 0 || j == 0 || i == a || j == b) {
        id[j * (a + 1) + i] = loop[boundary_index(s, a, b, i, j)];
      } else {
        id[j * (a + 1) + i] = static_cast<int32_t>(mesh.vertices.size());
        mesh.vertices.push_back(best_points[j * (a + 1) + i]);
      }
    }
  }
  for (int j = 0; j < b; ++j) {
    for (int i = 0; i < a; ++i) {
      mesh.add_face({id[j * (a + 1) + i], id[j * (a + 1) + i + 1], id[(j + 1) * (a + 1) + i + 1],
                     id[(j + 1) * (a + 1) + i]});
      ++report.hole_faces_added;
    }
  }
  return true;
}

// An odd loop: a triangle at its sharpest vertex, then a grid over the rest (false, and nothing
// added, when the grid cannot be made).
bool fill_odd_with_grid(Mesh& mesh, const std::vector<int32_t>& loop, CleanMeshReport& report) {
  const int n = static_cast<int>(loop.size());
  if (n < 5 || n % 2 == 0) return false;
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();
  for (int i = 0; i < n; ++i) normal += mesh.vertices[loop[i]].cross(mesh.vertices[loop[(i + 1) % n]]);
  int sharpest = -1;
  double smallest = std::numeric_limits<double>::infinity();
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d& v = mesh.vertices[loop[i]];
    const Eigen::Vector3d next = mesh.vertices[loop[(i + 1) % n]] - v, prev = mesh.vertices[loop[(i + n - 1) % n]] - v;
    double angle = std::atan2(normal.dot(next.cross(prev)), normal.norm() * next.dot(prev));
    if (angle < 0) angle += 2 * 3.14159265358979323846;
    if (angle < smallest) {
      smallest = angle;
      sharpest = i;
    }
  }
  std::vector<int32_t> rest;
  for (int i = 1; i < n; ++i) rest.push_back(loop[(sharpest + i) % n]);
  if (!fill_with_grid(mesh, rest, report)) return false;
  mesh.add_face({loop[(sharpest + n - 1) % n], loop[sharpest], loop[(sharpest + 1) % n]});
  ++report.hole_faces_added;
  return true;
}

// Clips quads off a loop where four consecutive loop vertices a, b, c, d make a good one (every
// corner within 60 degrees of square in the quad's own plane, the quad facing like the faces
// around a..d, the new edge d-a at most 2.5 mean loop edges and not an edge already): the notches
// and slits of a ragged hole, best first, until none is left or the loop has four vertices. `loop`
// keeps what is still open. A fan over a ragged loop has long spokes and thin quads (camelhead).
void clip_quad_ears(Mesh& mesh, std::vector<int32_t>& loop, const std::vector<Eigen::Vector3d>& vertex_normals,
                    std::vector<Edge>& edges, CleanMeshReport& report) {
  using V = Eigen::Vector3d;
  constexpr double kDeg = 180.0 / 3.14159265358979323846;
  // Wider ears close more of a ragged hole: on camelhead (a 73-edge and a 22-edge loop) corners up
  // to 60 degrees off and new edges up to 2.5 loop edges give an angle RMS of 11.44 degrees before
  // the relaxation, 45 and 1.75 give 11.58.
  constexpr double kMaxCornerDeviation = 60, kMaxNewEdge = 2.5;
  auto has_edge = [&](int32_t a, int32_t b) {
    return std::binary_search(edges.begin(), edges.end(), Edge{std::min(a, b), std::max(a, b)});
  };
  double perimeter = 0;
  const int n0 = static_cast<int>(loop.size());
  for (int i = 0; i < n0; ++i) perimeter += (mesh.vertices[loop[(i + 1) % n0]] - mesh.vertices[loop[i]]).norm();
  const double edge = perimeter / n0;
  if (!(edge > 0)) return;
  // The ear's cost (squared corner deviation, degrees, plus the new edge's length mismatch), or
  // infinity when it may not be taken.
  auto ear_cost = [&](int32_t a, int32_t b, int32_t c, int32_t d) {
    const V q[4] = {mesh.vertices[a], mesh.vertices[b], mesh.vertices[c], mesh.vertices[d]};
    const double inf = std::numeric_limits<double>::infinity();
    V normal = V::Zero();
    for (int k = 0; k < 4; ++k) normal += q[k].cross(q[(k + 1) % 4]);
    const V around = vertex_normals[a] + vertex_normals[b] + vertex_normals[c] + vertex_normals[d];
    if (!(normal.norm() > 0) || !(normal.dot(around) > std::cos(45 / kDeg) * normal.norm() * around.norm())) return inf;
    normal.normalize();
    double sum = 0;
    for (int k = 0; k < 4; ++k) {
      const V e1 = q[(k + 1) % 4] - q[k], e2 = q[(k + 3) % 4] - q[k];
      const double l = e1.norm() * e2.norm();
      if (!(l > 0) || !(e1.cross(e2).dot(normal) > 0)) return inf;
      const double deviation = std::acos(std::clamp(e1.dot(e2) / l, -1.0, 1.0)) * kDeg - 90;
      if (std::abs(deviation) > kMaxCornerDeviation) return inf;
      sum += deviation * deviation;
    }
    const double closing = (q[3] - q[0]).norm() / edge;
    if (closing > kMaxNewEdge || has_edge(a, d)) return inf;
    return sum / 4 + 900 * (closing - 1) * (closing - 1);
  };
  while (loop.size() > 4) {
    const int n = static_cast<int>(loop.size());
    double best_cost = std::numeric_limits<double>::infinity();
    int best = -1;
    for (int i = 0; i < n; ++i) {
      const double cost = ear_cost(loop[i], loop[(i + 1) % n], loop[(i + 2) % n], loop[(i + 3) % n]);
      if (cost < best_cost) {
        best_cost = cost;
        best = i;
      }
    }
    if (best < 0) return;
    const int32_t a = loop[best], b = loop[(best + 1) % n], c = loop[(best + 2) % n], d = loop[(best + 3) % n];
    mesh.add_face({a, b, c, d});
    ++report.hole_faces_added;
    edges.insert(std::lower_bound(edges.begin(), edges.end(), Edge{std::min(a, d), std::max(a, d)}),
                 Edge{std::min(a, d), std::max(a, d)});
    std::vector<int32_t> rest;
    rest.reserve(n - 2);
    for (int k = 0; k < n; ++k) {
      if (k != (best + 1) % n && k != (best + 2) % n) rest.push_back(loop[k]);
    }
    loop = std::move(rest);
  }
}

// Quads (a triangle last when the loop is odd) fanned from the loop's first vertex.
void fill_from_first(Mesh& mesh, const std::vector<int32_t>& loop, CleanMeshReport& report) {
  const int n = static_cast<int>(loop.size());
  int i = 1;
  for (; i + 2 < n; i += 2) {
    mesh.add_face({loop[0], loop[i], loop[i + 1], loop[i + 2]});
    ++report.hole_faces_added;
  }
  if (i + 1 < n) {
    mesh.add_face({loop[0], loop[i], loop[i + 1]});
    ++report.hole_faces_added;
  }
}

// Splits a ragged loop along its shortest chord between vertices i and j at least three loop
// edges apart (at most 2 mean loop edges long, not an edge already, inside the loop's corner at
// both ends, both parts even when the loop is): the two parts, each in loop order, share the chord.
// False when there is none.
bool split_by_chord(const Mesh& mesh, const std::vector<int32_t>& loop, const std::vector<Eigen::Vector3d>& vertex_normals,
                    const std::vector<Edge>& edges, std::vector<int32_t>& first, std::vector<int32_t>& second) {
  using V = Eigen::Vector3d;
  const int n = static_cast<int>(loop.size());
  if (n < 8) return false;
  double perimeter = 0;
  for (int i = 0; i < n; ++i) perimeter += (mesh.vertices[loop[(i + 1) % n]] - mesh.vertices[loop[i]]).norm();
  const double edge = perimeter / n;
  // Whether direction d leaves loop vertex i into the hole: inside the loop's corner there, turning
  // from the next edge toward the previous one around the vertex normal.
  auto inside = [&](int i, const V& d) {
    const V& p = mesh.vertices[loop[i]];
    const V next = mesh.vertices[loop[(i + 1) % n]] - p, prev = mesh.vertices[loop[(i + n - 1) % n]] - p;
    const V& normal = vertex_normals[loop[i]];
    auto angle = [&](const V& to) {
      double a = std::atan2(normal.dot(next.cross(to)), normal.norm() * next.dot(to));
      return a < 0 ? a + 2 * 3.14159265358979323846 : a;
    };
    const double a = angle(d);
    return a > 0 && a < angle(prev);
  };
  double best = 2.0 * edge;
  int bi = -1, bj = -1;
  for (int i = 0; i < n; ++i) {
    for (int k = 3; k <= n - 3; ++k) {
      if (n % 2 == 0 && k % 2 == 0) continue;  // both parts even
      const int j = (i + k) % n;
      if (j < i) continue;  // each chord once
      const V d = mesh.vertices[loop[j]] - mesh.vertices[loop[i]];
      const double length = d.norm();
      if (!(length < best)) continue;
      const int32_t a = std::min(loop[i], loop[j]), b = std::max(loop[i], loop[j]);
      if (std::binary_search(edges.begin(), edges.end(), Edge{a, b})) continue;
      if (!inside(i, d) || !inside(j, -d)) continue;
      best = length;
      bi = i;
      bj = j;
    }
  }
  if (bi < 0) return false;
  first.assign(loop.begin() + bi, loop.begin() + bj + 1);
  second.assign(loop.begin() + bj, loop.end());
  second.insert(second.end(), loop.begin(), loop.begin() + bi + 1);
  return true;
}

// Closes a loop of six edges or more: a grid; else quad ears off its notches, then a grid over
// what is left, else split along a short chord and each part the same way; a fan last (around a
// centre vertex when still longer than `max_small_edges`, from one loop vertex when not).
void fill_shaped(Mesh& mesh, std::vector<int32_t> loop, const std::vector<Eigen::Vector3d>& vertex_normals,
                 std::vector<Edge>& edges, int max_small_edges, CleanMeshReport& report, int depth = 0) {
  auto grid = [&] {
    return loop.size() % 2 == 0 ? fill_with_grid(mesh, loop, report) : fill_odd_with_grid(mesh, loop, report);
  };
  if (loop.size() <= 4) {
    mesh.add_face(loop);
    ++report.hole_faces_added;
    return;
  }
  if (grid()) return;
  const std::size_t n = loop.size();
  clip_quad_ears(mesh, loop, vertex_normals, edges, report);
  if (loop.size() <= 4) {
    mesh.add_face(loop);
    ++report.hole_faces_added;
    return;
  }
  if (loop.size() < n && grid()) return;
  constexpr int kMaxDepth = 16;
  std::vector<int32_t> first, second;
  if (depth < kMaxDepth && split_by_chord(mesh, loop, vertex_normals, edges, first, second)) {
    const int32_t a = std::min(first.front(), first.back()), b = std::max(first.front(), first.back());
    edges.insert(std::lower_bound(edges.begin(), edges.end(), Edge{a, b}), Edge{a, b});
    ++report.hole_chord_splits;
    fill_shaped(mesh, std::move(first), vertex_normals, edges, max_small_edges, report, depth + 1);
    fill_shaped(mesh, std::move(second), vertex_normals, edges, max_small_edges, report, depth + 1);
    return;
  }
  if (static_cast<int>(loop.size()) > max_small_edges) fill_around_centre(mesh, loop, report);
  else fill_from_first(mesh, loop, report);
}

// Fill boundary loops of at most `max_edges` edges, oriented against the faces around them.
// `filled` (one flag per vertex, grown with the mesh) gets the loop vertices of every large hole
// filled (longer than options.max_hole_edges) and the vertices its fill adds.
void fill_small_holes(Mesh& mesh, const CleanMeshOptions& options, CleanMeshReport& report, std::vector<char>& filled) {
  filled.resize(mesh.vertices.size(), 0);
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
  std::vector<Eigen::Vector3d> vertex_normals;  // of the faces around, when a fill needs them
  std::vector<Edge> undirected;                 // (lo, hi), sorted, with them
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
    const bool large = n > options.max_hole_edges;
    if (large && !options.fill_large_hole(loop)) continue;
    if (!large && options.keep_small_hole && options.keep_small_hole(loop)) continue;
    // Loops of six edges or more: fill_shaped; shorter ones a fan from their first vertex.
    const bool shaped = large || n >= 6;
    const std::size_t added_from = mesh.vertices.size();
    // Only the large holes' (the caller's word): flagging the small ones too (camelhead 10.64
    // degrees for 10.74) made bunny-merged's angles worse, 7.84 -> 7.95.
    auto mark = [&] {
      filled.resize(mesh.vertices.size(), 0);
      if (!large) return;
      for (int32_t u : loop) filled[u] = 1;
      for (std::size_t u = added_from; u < mesh.vertices.size(); ++u) filled[u] = 1;
    };
    if (shaped) {
      if (vertex_normals.empty()) {
        vertex_normals.assign(nv, Eigen::Vector3d::Zero());
        for (std::size_t f = 0; f < mesh.face_count(); ++f) {
          const auto fv = mesh.face(f);
          Eigen::Vector3d fn = Eigen::Vector3d::Zero();
          for (std::size_t k = 0; k < fv.size(); ++k) {
            fn += mesh.vertices[fv[k]].cross(mesh.vertices[fv[(k + 1) % fv.size()]]);
          }
          for (int32_t u : fv) vertex_normals[u] += fn;
        }
        for (const Edge& e : directed) {
          undirected.emplace_back(std::min(e.first, e.second), std::max(e.first, e.second));
        }
        std::sort(undirected.begin(), undirected.end());
        undirected.erase(std::unique(undirected.begin(), undirected.end()), undirected.end());
      }
      if (large) ++report.large_holes_filled;
      else ++report.holes_filled;
      fill_shaped(mesh, loop, vertex_normals, undirected, options.max_hole_edges, report);
      mark();
      continue;
    }
    fill_from_first(mesh, loop, report);
    mark();
    ++report.holes_filled;
  }
}

// Also returns, in `flagged`, the new indices of the kept vertices whose `flags` entry is set.
int64_t remove_unused_vertices(Mesh& mesh, const std::vector<char>& flags, std::vector<int32_t>& flagged) {
  std::vector<int32_t> remap(mesh.vertices.size(), -1);
  for (int32_t v : mesh.face_indices) remap[v] = 0;
  std::vector<Eigen::Vector3d> kept;
  for (std::size_t v = 0; v < remap.size(); ++v) {
    if (remap[v] < 0) continue;
    remap[v] = static_cast<int32_t>(kept.size());
    if (v < flags.size() && flags[v]) flagged.push_back(remap[v]);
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
  std::vector<char> filled;
  if (options.max_hole_edges >= 3) fill_small_holes(mesh, options, report, filled);
  // A fill can touch a loop vertex twice (figure-eight loops are skipped, but be sure), or add an
  // edge a third face already has; the faces so removed leave a hole that one more pass closes
  // (camelhead's mouth: a 6-edge loop stayed open).
  for (int pass = 0; pass < 2; ++pass) {
    const int64_t removed = remove_bad_faces(mesh);
    report.faces_removed += removed;
    report.vertices_split += split_nonmanifold_vertices(mesh);
    if (removed == 0 || pass == 1 || options.max_hole_edges < 3) break;
    fill_small_holes(mesh, options, report, filled);
  }
  report.vertices_removed = remove_unused_vertices(mesh, filled, report.filled_vertices);
  return report;
}

}  // namespace quadcloud
