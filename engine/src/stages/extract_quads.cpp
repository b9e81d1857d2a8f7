#include "stages/extract_quads.h"

#include <algorithm>
#include <map>
#include <string>
#include <tuple>

namespace quadcloud::param {
namespace {

using I64 = int64_t;
using I128 = __int128;
using P2 = std::array<I64, 2>;
constexpr I64 kS = ExactParam::kUvScale;
constexpr char kStage[] = "extract_quads";
constexpr int kMaxFaceDegree = 64;
constexpr int64_t kMaxGridPoints = 20'000'000;

P2 rot(int k, const P2& p) {
  switch (((k % 4) + 4) % 4) {
    case 1: return {-p[1], p[0]};
    case 2: return {-p[0], -p[1]};
    case 3: return {p[1], -p[0]};
    default: return p;
  }
}
P2 sub(const P2& a, const P2& b) { return {a[0] - b[0], a[1] - b[1]}; }
I128 cross(const P2& a, const P2& b) { return static_cast<I128>(a[0]) * b[1] - static_cast<I128>(a[1]) * b[0]; }
I128 dot(const P2& a, const P2& b) { return static_cast<I128>(a[0]) * b[0] + static_cast<I128>(a[1]) * b[1]; }
P2 apply(const Transition& t, const P2& p) {
  const P2 r = rot(t.rot, p);
  return {r[0] + t.tx, r[1] + t.ty};
}
P2 axis(int d) { return rot(d, {1, 0}); }
I128 floor_div(I128 a, I128 b) {  // b > 0
  I128 q = a / b;
  if (a % b != 0 && a < 0) --q;
  return q;
}
I64 ceil_div(I64 a, I64 b) { return -static_cast<I64>(floor_div(-static_cast<I128>(a), b)); }

enum class Where { kOutside, kVertex, kEdge, kInterior };
struct Location {
  Where where = Where::kOutside;
  int k = 0;  // corner (kVertex) or halfedge 3f + k (kEdge)
};

struct Port {
  int face = -1;
  int dir = 0;  // axis direction in the face's chart: quarter turns from +u
  P2 point{};   // the grid vertex in that chart
  int to_vertex = -1, to_port = -1;  // trace result
  bool linked = false;
};

struct GridVertex {
  Where where = Where::kInterior;
  int id = -1;  // mesh vertex, canonical halfedge, or face
  Vec3 position = Vec3::Zero();
  bool boundary = false;  // the port list is open (a gap after the last port)
  std::vector<Port> ports;
};

using Key = std::tuple<int, int, I64, I64>;

// Where direction `d` lies relative to the sector from `e1` counter-clockwise: group 0 is the
// half-open half-plane [e1, -e1), group 1 the rest.
int half_of(const P2& e1, const P2& d) {
  const I128 c = cross(e1, d);
  return (c > 0 || (c == 0 && dot(e1, d) > 0)) ? 0 : 1;
}

class Extractor {
 public:
  Extractor(const Mesh& tri, const TriTopology& topo, const ExactParam& param)
      : tri_(tri), topo_(topo), param_(param) {}

  Status find_grid_vertices(Progress* progress);
  void trace_all(ExtractStats& stats);
  Mesh build_faces(ExtractStats& stats);
  int grid_vertex_count() const { return static_cast<int>(gvs_.size()); }

 private:
  P2 corner(int f, int k) const { return param_.corner_uv[3 * f + ((k % 3) + 3) % 3]; }
  int orientation(int f) const;
  Location locate(int f, const P2& p) const;
  Key key_of(int f, const P2& p, const Location& loc) const;
  int find_or_add(int f, const P2& p, const Location& loc);
  void add_sector_ports(GridVertex& gv, int f, const P2& p, const P2& e1, const P2& e2, bool half_plane,
                        bool closed) const;
  bool in_sector(const P2& e1, const P2& e2, const P2& d, bool half_plane, bool closed) const;
  bool sector_at_corner(int h, int dir) const;
  bool continue_through_vertex(int f, int k, int d, int* f_out, int* k_out, int* d_out) const;
  bool trace(const Port& port, int* out_vertex, int* out_port) const;
  int resolve(int gv, int f, int dir) const;

  const Mesh& tri_;
  const TriTopology& topo_;
  const ExactParam& param_;
  std::map<Key, int> index_;
  std::vector<GridVertex> gvs_;
};

int Extractor::orientation(int f) const {
  const I128 o = cross(sub(corner(f, 1), corner(f, 0)), sub(corner(f, 2), corner(f, 0)));
  return o > 0 ? 1 : (o < 0 ? -1 : 0);
}

Location Extractor::locate(int f, const P2& p) const {
  const std::array<P2, 3> q = {corner(f, 0), corner(f, 1), corner(f, 2)};
  for (int k = 0; k < 3; ++k) {
    if (p == q[k]) return {Where::kVertex, k};
  }
  std::array<I128, 3> o;
  for (int k = 0; k < 3; ++k) o[k] = cross(sub(q[(k + 1) % 3], q[k]), sub(p, q[k]));
  const int s = orientation(f);
  if (s == 0) {
    for (int k = 0; k < 3; ++k) {
      const P2& a = q[k];
      const P2& b = q[(k + 1) % 3];
      if (o[k] == 0 && dot(sub(p, a), sub(b, a)) > 0 && dot(sub(p, b), sub(a, b)) > 0) return {Where::kEdge, k};
    }
    return {};
  }
  int zeros = 0, zero_k = 0;
  for (int k = 0; k < 3; ++k) {
    if (s * o[k] < 0) return {};
    if (o[k] == 0) {
      ++zeros;
      zero_k = k;
    }
  }
  if (zeros == 1) return {Where::kEdge, zero_k};
  if (zeros == 0) return {Where::kInterior, 0};
  return {};
}

Key Extractor::key_of(int f, const P2& p, const Location& loc) const {
  if (loc.where == Where::kVertex) return {0, topo_.faces[f][loc.k], 0, 0};
  if (loc.where == Where::kEdge) {
    const int h = 3 * f + loc.k, t = topo_.twin[h];
    if (t >= 0 && t < h) {
      const P2 q = apply(param_.transition[h], p);
      return {1, t, q[0], q[1]};
    }
    return {1, h, p[0], p[1]};
  }
  return {2, f, p[0], p[1]};
}

bool Extractor::in_sector(const P2& e1, const P2& e2, const P2& d, bool half_plane, bool closed) const {
  const I128 c1 = cross(e1, d);
  if (half_plane) return c1 > 0 || (c1 == 0 && dot(e1, d) > 0) || (closed && c1 == 0 && dot(e1, d) < 0);
  const bool start_ok = c1 > 0 || (c1 == 0 && dot(e1, d) > 0);
  const I128 c2 = cross(d, e2);
  const bool end_ok = c2 > 0 || (closed && c2 == 0 && dot(d, e2) > 0);
  return start_ok && end_ok;
}

void Extractor::add_sector_ports(GridVertex& gv, int f, const P2& p, const P2& e1, const P2& e2,
                                 bool half_plane, bool closed) const {
  std::vector<int> dirs;
  for (int d = 0; d < 4; ++d) {
    if (in_sector(e1, e2, axis(d), half_plane, closed)) dirs.push_back(d);
  }
  std::sort(dirs.begin(), dirs.end(), [&](int a, int b) {
    const int ga = half_of(e1, axis(a)), gb = half_of(e1, axis(b));
    if (ga != gb) return ga < gb;
    return cross(axis(a), axis(b)) > 0;
  });
  for (int d : dirs) gv.ports.push_back({f, d, p});
}

int Extractor::find_or_add(int f, const P2& p, const Location& loc) {
  const Key key = key_of(f, p, loc);
  auto it = index_.find(key);
  if (it != index_.end()) return it->second;
  GridVertex gv;
  gv.where = loc.where;
  // Position: barycentric interpolation on f.
  const std::array<P2, 3> q = {corner(f, 0), corner(f, 1), corner(f, 2)};
  const double total = static_cast<double>(cross(sub(q[1], q[0]), sub(q[2], q[0])));
  if (loc.where == Where::kVertex || total == 0) {
    const int k = loc.where == Where::kVertex ? loc.k : 0;
    gv.position = tri_.vertices[topo_.faces[f][k]];
  } else {
    for (int k = 0; k < 3; ++k) {
      const double lam = static_cast<double>(cross(sub(q[(k + 2) % 3], q[(k + 1) % 3]), sub(p, q[(k + 1) % 3]))) / total;
      gv.position += lam * tri_.vertices[topo_.faces[f][k]];
    }
  }
  if (loc.where == Where::kInterior) {
    gv.id = f;
    for (int d = 0; d < 4; ++d) gv.ports.push_back({f, d, p});
  } else if (loc.where == Where::kEdge) {
    const int h = 3 * f + loc.k, t = topo_.twin[h];
    gv.id = std::get<1>(key);
    gv.boundary = t < 0;
    const P2 e = sub(corner(f, loc.k + 1), corner(f, loc.k));
    if (orientation(f) > 0) add_sector_ports(gv, f, p, e, {-e[0], -e[1]}, true, t < 0);
    if (t >= 0 && orientation(t / 3) > 0) {
      const int g = t / 3, kt = t % 3;
      const P2 eg = sub(corner(g, kt + 1), corner(g, kt));
      add_sector_ports(gv, g, apply(param_.transition[h], p), eg, {-eg[0], -eg[1]}, true, false);
    }
  } else {
    const int v = topo_.faces[f][loc.k];
    gv.id = v;
    gv.boundary = topo_.boundary_vertex[v] != 0;
    const int h0 = topo_.vertex_halfedge[v];
    for (int h = h0;;) {
      const int g = h / 3, k = h % 3;
      const bool last = topo_.twin[TriTopology::prev(h)] < 0;
      if (orientation(g) > 0) {
        const P2 c = corner(g, k);
        add_sector_ports(gv, g, c, sub(corner(g, k + 1), c), sub(corner(g, k + 2), c), false, last);
      }
      h = topo_.rotate_ccw(h);
      if (h < 0 || h == h0) break;
    }
  }
  const int id = static_cast<int>(gvs_.size());
  gvs_.push_back(std::move(gv));
  index_.emplace(key, id);
  return id;
}

Status Extractor::find_grid_vertices(Progress* progress) {
  // Mesh vertices at integer points (all corners of a vertex agree, transitions being integer).
  for (int v = 0; v < topo_.num_vertices; ++v) {
    const int h = topo_.vertex_halfedge[v];
    if (h < 0) continue;
    const P2 p = param_.corner_uv[h];
    if (p[0] % kS == 0 && p[1] % kS == 0) find_or_add(h / 3, p, {Where::kVertex, h % 3});
  }
  int64_t visited = 0;
  for (int f = 0; f < topo_.num_faces; ++f) {
    if ((f & 4095) == 0) {
      QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.3 * f / topo_.num_faces));
    }
    if (orientation(f) <= 0) continue;
    const std::array<P2, 3> q = {corner(f, 0), corner(f, 1), corner(f, 2)};
    const I64 u0 = std::min({q[0][0], q[1][0], q[2][0]}), u1 = std::max({q[0][0], q[1][0], q[2][0]});
    const I64 v0 = std::min({q[0][1], q[1][1], q[2][1]}), v1 = std::max({q[0][1], q[1][1], q[2][1]});
    const I64 i0 = ceil_div(u0, kS), i1 = static_cast<I64>(floor_div(u1, kS));
    const I64 j0 = ceil_div(v0, kS), j1 = static_cast<I64>(floor_div(v1, kS));
    visited += std::max<I64>(0, i1 - i0 + 1) * std::max<I64>(0, j1 - j0 + 1);
    if (visited > kMaxGridPoints) {
      return Status(StatusCode::kDegenerateInput, kStage, "the parameterization spans too many grid points");
    }
    for (I64 i = i0; i <= i1; ++i) {
      for (I64 j = j0; j <= j1; ++j) {
        const P2 p = {i * kS, j * kS};
        const Location loc = locate(f, p);
        if (loc.where == Where::kEdge || loc.where == Where::kInterior) find_or_add(f, p, loc);
      }
    }
  }
  return Status::ok();
}

// Whether axis direction `dir` (chart of face h/3) leaves the corner of outgoing halfedge h
// into that face, under the half-open sector rule (closed at the last face of a boundary fan).
bool Extractor::sector_at_corner(int h, int dir) const {
  const int g = h / 3, k = h % 3;
  if (orientation(g) <= 0) return false;
  const P2 c = corner(g, k);
  const bool last = topo_.twin[TriTopology::prev(h)] < 0;
  return in_sector(sub(corner(g, k + 1), c), sub(corner(g, k + 2), c), axis(dir), false, last);
}

bool Extractor::continue_through_vertex(int f, int k, int d, int* f_out, int* k_out, int* d_out) const {
  const int h0 = 3 * f + k;
  int r = 0;
  for (int h = h0;;) {  // counter-clockwise
    const int e = TriTopology::prev(h), t = topo_.twin[e];
    if (t < 0) break;
    r = (r + param_.transition[e].rot) % 4;
    h = t;
    if (h == h0) return false;
    if (sector_at_corner(h, (d + r) % 4)) {
      *f_out = h / 3;
      *k_out = h % 3;
      *d_out = (d + r) % 4;
      return true;
    }
  }
  r = 0;
  for (int h = h0;;) {  // clockwise, on boundary vertices
    const int t = topo_.twin[h];
    if (t < 0) break;
    r = (r + param_.transition[h].rot) % 4;
    h = TriTopology::next(t);
    if (h == h0) break;
    if (sector_at_corner(h, (d + r) % 4)) {
      *f_out = h / 3;
      *k_out = h % 3;
      *d_out = (d + r) % 4;
      return true;
    }
  }
  return false;
}

int Extractor::resolve(int gv, int f, int dir) const {
  const GridVertex& g = gvs_[gv];
  auto find = [&](int face, int d) {
    for (int i = 0; i < static_cast<int>(g.ports.size()); ++i) {
      if (g.ports[i].face == face && g.ports[i].dir == d) return i;
    }
    return -1;
  };
  const int direct = find(f, dir);
  if (direct >= 0) return direct;
  int across = -1;  // the halfedge of f whose neighbour owns the direction
  if (g.where == Where::kVertex) {
    for (int k = 0; k < 3; ++k) {
      if (topo_.faces[f][k] == g.id) across = TriTopology::prev(3 * f + k);
    }
  } else if (g.where == Where::kEdge) {
    const int h = g.id, t = topo_.twin[h];
    across = h / 3 == f ? h : (t >= 0 && t / 3 == f ? t : -1);
  }
  if (across < 0 || topo_.twin[across] < 0) return -1;
  return find(topo_.twin[across] / 3, (dir + param_.transition[across].rot) % 4);
}

bool Extractor::trace(const Port& port, int* out_vertex, int* out_port) const {
  int f = port.face, d = port.dir;
  P2 lp = rot(-d, port.point);
  I128 c = lp[1];
  I128 num = lp[0], den = 1;  // entry position along the line, num / den
  const int max_steps = 4 * topo_.num_faces + 16;
  for (int step = 0; step < max_steps; ++step) {
    std::array<P2, 3> q;
    for (int k = 0; k < 3; ++k) q[k] = rot(-d, corner(f, k));
    bool found = false, at_vertex = false;
    I128 en = 0, ed = 1;
    int ek = -1;
    auto consider = [&](I128 n, I128 dd, bool vertex, int k) {
      const I128 lhs = n * ed, rhs = en * dd;
      if (!found || lhs > rhs || (lhs == rhs && vertex && !at_vertex)) {
        found = true;
        en = n;
        ed = dd;
        at_vertex = vertex;
        ek = k;
      }
    };
    for (int k = 0; k < 3; ++k) {
      if (q[k][1] == c) consider(q[k][0], 1, true, k);
    }
    for (int k = 0; k < 3; ++k) {
      const P2& a = q[k];
      const P2& b = q[(k + 1) % 3];
      const I128 da = a[1] - c, db = b[1] - c;
      if ((da < 0 && db > 0) || (da > 0 && db < 0)) {
        I128 dv = static_cast<I128>(b[1]) - a[1];
        I128 nn = static_cast<I128>(a[0]) * dv + (c - a[1]) * (static_cast<I128>(b[0]) - a[0]);
        if (dv < 0) {
          nn = -nn;
          dv = -dv;
        }
        consider(nn, dv, false, k);
      }
    }
    if (!found || !(en * den > num * ed)) return false;
    const I128 gu = (floor_div(num, den * kS) + 1) * kS;
    if (gu * ed <= en) {
      const P2 p = rot(d, {static_cast<I64>(gu), static_cast<I64>(c)});
      const Location loc = locate(f, p);
      if (loc.where == Where::kOutside) return false;
      auto it = index_.find(key_of(f, p, loc));
      if (it == index_.end()) return false;
      *out_vertex = it->second;
      *out_port = resolve(it->second, f, (d + 2) % 4);
      return *out_port >= 0;
    }
    if (!at_vertex) {
      const int h = 3 * f + ek, t = topo_.twin[h];
      if (t < 0) return false;  // the iso-line leaves through the boundary
      const Transition& tr = param_.transition[h];
      const int d2 = (d + tr.rot) % 4;
      const P2 shift = rot(-d2, {tr.tx, tr.ty});
      num = en + static_cast<I128>(shift[0]) * ed;
      den = ed;
      c += shift[1];
      f = t / 3;
      d = d2;
      continue;
    }
    int f2, k2, d2;
    if (!continue_through_vertex(f, ek, d, &f2, &k2, &d2)) return false;
    const P2 lw = rot(-d2, corner(f2, k2));
    f = f2;
    d = d2;
    num = lw[0];
    den = 1;
    c = lw[1];
  }
  return false;
}

void Extractor::trace_all(ExtractStats& stats) {
  for (GridVertex& gv : gvs_) {
    for (Port& p : gv.ports) {
      ++stats.ports;
      if (!trace(p, &p.to_vertex, &p.to_port)) p.to_vertex = p.to_port = -1;
    }
  }
  // Keep the links traced the same way back.
  for (int a = 0; a < static_cast<int>(gvs_.size()); ++a) {
    for (int i = 0; i < static_cast<int>(gvs_[a].ports.size()); ++i) {
      Port& p = gvs_[a].ports[i];
      if (p.to_vertex >= 0 && p.to_vertex != a) {
        const Port& back = gvs_[p.to_vertex].ports[p.to_port];
        p.linked = back.to_vertex == a && back.to_port == i;
      }
      if (!p.linked) ++stats.traces_failed;
    }
  }
}

// Split a face cycle that passes a vertex twice into simple cycles; drop digons (their two edges
// then pair up the faces on either side: the mesh stays closed) and single edges.
void split_simple(const std::vector<int>& cycle, std::vector<std::vector<int>>& faces, ExtractStats& stats) {
  std::vector<int> stack;
  for (int v : cycle) {
    auto it = std::find(stack.begin(), stack.end(), v);
    if (it != stack.end()) {
      std::vector<int> loop(it, stack.end());
      stack.erase(it + 1, stack.end());
      if (loop.size() >= 3) {
        faces.push_back(std::move(loop));
        ++stats.cycles_split;
      } else {
        ++stats.digons_removed;
      }
      continue;
    }
    stack.push_back(v);
  }
  if (stack.size() >= 3) {
    faces.push_back(std::move(stack));
  } else {
    ++stats.digons_removed;
  }
}

Mesh Extractor::build_faces(ExtractStats& stats) {
  std::vector<std::vector<char>> used(gvs_.size());
  for (std::size_t a = 0; a < gvs_.size(); ++a) used[a].assign(gvs_[a].ports.size(), 0);
  std::vector<std::vector<int>> faces;
  for (int a = 0; a < static_cast<int>(gvs_.size()); ++a) {
    for (int i = 0; i < static_cast<int>(gvs_[a].ports.size()); ++i) {
      if (!gvs_[a].ports[i].linked || used[a][i]) continue;
      std::vector<int> cycle;
      bool valid = true, outside = false;
      int va = a, pa = i;
      for (;;) {
        used[va][pa] = 1;
        cycle.push_back(va);
        const Port& p = gvs_[va].ports[pa];
        const int vb = p.to_vertex;
        const GridVertex& g = gvs_[vb];
        const int n = static_cast<int>(g.ports.size());
        // Turn left: the linked port just before the one back to va, counter-clockwise.
        int next = -1;
        for (int s = 1; s <= n; ++s) {
          int j = p.to_port - s;
          if (j < 0) {
            if (g.boundary) break;
            j += n;
          }
          if (g.ports[j].linked) {
            next = j;
            break;
          }
        }
        if (next < 0) {
          valid = false;
          outside = g.boundary;
          break;
        }
        if (vb == a && next == i) break;
        if (used[vb][next] || static_cast<int>(cycle.size()) > kMaxFaceDegree) {
          valid = false;
          break;
        }
        va = vb;
        pa = next;
      }
      if (valid) {
        split_simple(cycle, faces, stats);
      } else if (outside) {
        ++stats.outside_cycles;
      } else {
        ++stats.faces_dropped;
      }
    }
  }
  Mesh mesh;
  std::vector<int> remap(gvs_.size(), -1);
  for (const auto& face : faces) {
    for (int v : face) remap[v] = 0;
  }
  for (std::size_t v = 0; v < gvs_.size(); ++v) {
    if (remap[v] < 0) continue;
    remap[v] = static_cast<int>(mesh.vertices.size());
    mesh.vertices.push_back(gvs_[v].position);
  }
  std::vector<int32_t> ids;
  for (const auto& face : faces) {
    ids.clear();
    for (int v : face) ids.push_back(remap[v]);
    mesh.add_face(ids);
  }
  return mesh;
}

}  // namespace

StatusOr<Mesh> extract_quads(const Mesh& tri, const TriTopology& topo, const ExactParam& param,
                             ExtractStats* stats, Progress* progress) {
  ExtractStats local;
  ExtractStats& s = stats ? *stats : local;
  s = ExtractStats{};
  Extractor ex(tri, topo, param);
  QC_RETURN_IF_ERROR(ex.find_grid_vertices(progress));
  s.grid_vertices = ex.grid_vertex_count();
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.4));
  ex.trace_all(s);
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.8));
  Mesh mesh = ex.build_faces(s);
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0));
  return mesh;
}

Mesh split_into_quads(const Mesh& polys) {
  Mesh out;
  out.vertices = polys.vertices;
  std::map<std::pair<int, int>, int> midpoint;
  auto mid = [&](int a, int b) {
    const auto key = std::minmax(a, b);
    auto it = midpoint.find(key);
    if (it != midpoint.end()) return it->second;
    const int id = static_cast<int>(out.vertices.size());
    out.vertices.push_back(0.5 * (polys.vertices[a] + polys.vertices[b]));
    midpoint.emplace(key, id);
    return id;
  };
  for (std::size_t f = 0; f < polys.face_count(); ++f) {
    const auto vs = polys.face(f);
    const int n = static_cast<int>(vs.size());
    Vec3 centroid = Vec3::Zero();
    for (int v : vs) centroid += polys.vertices[v];
    const int c = static_cast<int>(out.vertices.size());
    out.vertices.push_back(centroid / n);
    for (int i = 0; i < n; ++i) {
      const int v = vs[i], next = vs[(i + 1) % n], prev = vs[(i + n - 1) % n];
      out.add_face({v, mid(v, next), c, mid(prev, v)});
    }
  }
  return out;
}

Mesh triangulate_polygons(const Mesh& polys) {
  Mesh out;
  out.vertices = polys.vertices;
  for (std::size_t f = 0; f < polys.face_count(); ++f) {
    const auto vs = polys.face(f);
    if (vs.size() == 4) {
      const double d02 = (polys.vertices[vs[0]] - polys.vertices[vs[2]]).squaredNorm();
      const double d13 = (polys.vertices[vs[1]] - polys.vertices[vs[3]]).squaredNorm();
      if (d02 <= d13) {
        out.add_face({vs[0], vs[1], vs[2]});
        out.add_face({vs[0], vs[2], vs[3]});
      } else {
        out.add_face({vs[1], vs[2], vs[3]});
        out.add_face({vs[1], vs[3], vs[0]});
      }
      continue;
    }
    for (std::size_t i = 1; i + 1 < vs.size(); ++i) out.add_face({vs[0], vs[i], vs[i + 1]});
  }
  return out;
}

}  // namespace quadcloud::param
