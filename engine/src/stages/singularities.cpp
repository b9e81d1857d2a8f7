#include "stages/singularities.h"

#include <algorithm>
#include <cmath>
#include <unordered_map>

#include "parallel.h"
#include "stages/curvature.h"

namespace quadcloud {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr int64_t kMaxLoop = 100000;  // hole loops are traced up to this many edges

double wrap(double a, double period) {
  a = std::fmod(a + period / 2, period);
  if (a < 0) a += period;
  return a - period / 2;
}

// The Delaunay fan of point i in its tangent plane over the candidates `cand` (count `m`):
// consecutive pairs (a, b) such that (i, a, b) is counter-clockwise. Walks CCW from the nearest
// candidate, then CW if the fan is open. Returns whether the fan closed around i (false: i is on an
// open boundary of the cloud, as far as its neighbours tell).
bool delaunay_fan(const std::vector<Vec3>& points, const std::vector<Vec3>& normals, int32_t i, const int32_t* cand,
                  int m, std::vector<std::pair<int32_t, int32_t>>& fan) {
  fan.clear();
  if (m < 2) return false;
  const Vec3 t1 = tangent_basis(normals[i]);
  const Vec3 t2 = normals[i].cross(t1);
  struct P {
    int32_t id;
    double x, y;
  };
  P ps[64];
  m = std::min(m, 64);
  int nearest = 0;
  double best = 1e300;
  for (int c = 0; c < m; ++c) {
    const int32_t j = cand[c];
    const Vec3 d = points[j] - points[i];
    ps[c] = {j, d.dot(t1), d.dot(t2)};
    const double r2 = ps[c].x * ps[c].x + ps[c].y * ps[c].y;
    if (r2 < best) best = r2, nearest = c;
  }
  // Third vertex of the Delaunay triangle on one side of the edge (i, cur): the candidate on that
  // side seeing the edge under the largest angle.
  auto next = [&](int cur, bool left) {
    int pick = -1;
    double pick_cos = 2;
    for (int c = 0; c < m; ++c) {
      if (c == cur) continue;
      const double cross = ps[cur].x * ps[c].y - ps[cur].y * ps[c].x;
      if (left ? cross <= 0 : cross >= 0) continue;
      const double ax = -ps[c].x, ay = -ps[c].y, bx = ps[cur].x - ps[c].x, by = ps[cur].y - ps[c].y;
      const double cosang = (ax * bx + ay * by) / std::sqrt((ax * ax + ay * ay) * (bx * bx + by * by) + 1e-300);
      if (cosang < pick_cos) pick_cos = cosang, pick = c;
    }
    return pick;
  };
  int cur = nearest;
  bool closed = false;
  for (int step = 0; step < m; ++step) {
    const int nx = next(cur, true);
    if (nx < 0) break;
    fan.emplace_back(ps[cur].id, ps[nx].id);
    cur = nx;
    if (cur == nearest) {
      closed = true;
      break;
    }
  }
  if (closed) return true;
  cur = nearest;
  for (int step = 0; step < m; ++step) {
    const int nx = next(cur, false);
    if (nx < 0 || nx == nearest) break;
    fan.emplace_back(ps[nx].id, ps[cur].id);
    cur = nx;
  }
  return false;
}

// At a vertex `v` reached from `u` along a hole boundary (hole on the left), the unused outgoing
// hole edge first met turning clockwise from the direction v -> u: the one bounding the same hole.
template <class Used, class Key>
int32_t next_hole_vertex(const std::vector<Vec3>& points, const std::vector<Vec3>& normals, int32_t u, int32_t v,
                         const std::vector<int32_t>& outs, const Used& used, const Key& key) {
  const Vec3 t1 = tangent_basis(normals[v]);
  const Vec3 t2 = normals[v].cross(t1);
  const Vec3 back = points[u] - points[v];
  const double a0 = std::atan2(back.dot(t2), back.dot(t1));
  int32_t best = -1;
  double best_cw = 1e300;
  for (int32_t w : outs) {
    if (used.count(key(v, w))) continue;
    const Vec3 d = points[w] - points[v];
    double cw = a0 - std::atan2(d.dot(t2), d.dot(t1));
    while (cw <= 0) cw += 2 * kPi;
    while (cw > 2 * kPi) cw -= 2 * kPi;
    if (cw < best_cw) best_cw = cw, best = w;
  }
  return best;
}

bool fan_has(const std::vector<std::pair<int32_t, int32_t>>& fan, int32_t a, int32_t b) {
  for (const auto& p : fan) {
    if (p.first == a && p.second == b) return true;
  }
  return false;
}

}  // namespace

int cycle_index_quarters(const std::vector<Vec3>& points, const std::vector<Vec3>& normals,
                         const std::vector<double>& angle, const int32_t* cycle, int length) {
  double turn = 0, holonomy = 0;
  for (int c = 0; c < length; ++c) {
    const int32_t x = cycle[c], y = cycle[(c + 1) % length];
    const double rho = transport_angle(points[x], normals[x], points[y], normals[y]);
    holonomy += rho;
    turn += wrap(angle[y] - angle[x] - rho, kPi / 2);
  }
  const double total = turn + wrap(holonomy, 2 * kPi);
  return static_cast<int>(std::lround(total / (kPi / 2)));
}

StatusOr<SingularityResult> find_singularities(const std::vector<Vec3>& points, const std::vector<Vec3>& normals,
                                               const KnnGraph& graph, const Neighborhoods& neighborhoods,
                                               const CrossField& field, const std::vector<double>& spacing,
                                               const SingularityOptions& options, Progress* progress) {
  const std::size_t n = points.size();
  if (normals.size() != n || graph.num_points() != n || field.angle.size() != n || spacing.size() != n ||
      neighborhoods.indices.size() != n * static_cast<std::size_t>(neighborhoods.k)) {
    return Status(StatusCode::kInvalidArgument, "singularities", "inputs differ in size");
  }
  QC_RETURN_IF_ERROR(check_progress(progress, "singularities", 0.0));
  std::vector<std::vector<std::pair<int32_t, int32_t>>> fans(n);
  std::vector<uint8_t> interior(n, 0);  // the point's fan closed around it
  const double cos_normal = std::cos(options.fan_max_normal_angle_deg * kPi / 180);
  const double sin_plane = std::sin(options.fan_max_plane_angle_deg * kPi / 180);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    if (!graph.active(i)) return;
    // Candidates: the nearest neighbours on this sheet (not across a thin part), across creases too.
    int32_t cand[64];
    int m = 0;
    const int32_t* row = neighborhoods.row(i);
    for (int c = 0; c < std::min(neighborhoods.k, options.fan_k) && m < 64; ++c) {
      const int32_t j = row[c];
      if (j < 0) break;
      if (!graph.active(j) || normals[i].dot(normals[j]) < cos_normal) continue;
      const Vec3 d = points[j] - points[i];
      if (std::abs(d.dot(normals[i])) > sin_plane * d.norm()) continue;
      cand[m++] = j;
    }
    interior[i] = delaunay_fan(points, normals, static_cast<int32_t>(i), cand, m, fans[i]);
  }, 256);
  QC_RETURN_IF_ERROR(check_progress(progress, "singularities", 0.4));

  // Kept triangles (i, a, b), counted once from their smallest point, with their index.
  struct Tri {
    int32_t v[3];
    int index;
  };
  std::vector<std::vector<Tri>> per_point(n);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    for (const auto& [a, b] : fans[i]) {
      if (a < i || b < i) continue;
      if (!fan_has(fans[a], b, static_cast<int32_t>(i)) || !fan_has(fans[b], static_cast<int32_t>(i), a)) continue;
      Tri t{{static_cast<int32_t>(i), a, b}, 0};
      t.index = cycle_index_quarters(points, normals, field.angle, t.v, 3);
      per_point[i].push_back(t);
    }
  }, 256);
  SingularityResult r;
  std::vector<Singularity> raw;
  // Directed half-edges of kept triangles (sorted keys), to find the holes between them.
  std::vector<uint64_t> half_edges;
  auto key = [](int32_t a, int32_t b) { return (static_cast<uint64_t>(static_cast<uint32_t>(a)) << 32) | static_cast<uint32_t>(b); };
  for (std::size_t i = 0; i < n; ++i) {
    for (const Tri& t : per_point[i]) {
      ++r.triangles;
      for (int c = 0; c < 3; ++c) half_edges.push_back(key(t.v[c], t.v[(c + 1) % 3]));
      if (t.index != 0) {
        raw.push_back({(points[t.v[0]] + points[t.v[1]] + points[t.v[2]]) / 3, t.index, t.v[0]});
      }
    }
  }
  per_point.clear();
  std::sort(half_edges.begin(), half_edges.end());
  half_edges.erase(std::unique(half_edges.begin(), half_edges.end()), half_edges.end());
  QC_RETURN_IF_ERROR(check_progress(progress, "singularities", 0.6));
  // Hole half-edges: twins of boundary half-edges, traversed with the hole on their left.
  std::unordered_map<int32_t, std::vector<int32_t>> hole_out;
  for (const uint64_t k : half_edges) {
    const int32_t a = static_cast<int32_t>(k >> 32), b = static_cast<int32_t>(k & 0xffffffffu);
    if (!std::binary_search(half_edges.begin(), half_edges.end(), key(b, a))) hole_out[b].push_back(a);
  }
  std::unordered_map<uint64_t, uint8_t> used;
  std::vector<int32_t> loop;
  for (auto& [start, outs] : hole_out) {
    for (int32_t first : outs) {
      if (used.count(key(start, first))) continue;
      loop.assign(1, start);
      used[key(start, first)] = 1;
      int32_t cur = first;
      bool closed = false;
      while (static_cast<int64_t>(loop.size()) <= kMaxLoop) {
        if (cur == start) {
          closed = true;
          break;
        }
        loop.push_back(cur);
        const auto it = hole_out.find(cur);
        const int32_t nx = it == hole_out.end() ? -1 : 
            next_hole_vertex(points, normals, loop[loop.size() - 2], cur, it->second, used, key);
        if (nx < 0) break;
        used[key(cur, nx)] = 1;
        cur = nx;
      }
      // Measure closed loops that are short or run through interior points only (a gap in the
      // surrogate triangulation, not an open boundary of the cloud).
      const bool all_interior = std::all_of(loop.begin(), loop.end(), [&](int32_t v) { return interior[v] != 0; });
      if (!closed) {
        ++r.loops_unclosed;
        continue;
      }
      if (static_cast<int>(loop.size()) > options.max_hole_edges && !all_interior) {
        ++r.holes_skipped;
        continue;
      }
      ++r.holes_measured;
      const int index = cycle_index_quarters(points, normals, field.angle, loop.data(), static_cast<int>(loop.size()));
      if (index != 0) {
        Vec3 c = Vec3::Zero();
        for (int32_t v : loop) c += points[v];
        raw.push_back({c / static_cast<double>(loop.size()), index, loop[0]});
      }
    }
  }
  QC_RETURN_IF_ERROR(check_progress(progress, "singularities", 0.8));

  // Cancel +1/4 / -1/4 pairs closer than a few local spacings, nearest pairs first.
  std::vector<uint8_t> gone(raw.size(), 0);
  if (!raw.empty()) {
    std::vector<Vec3> pos;
    for (const Singularity& s : raw) pos.push_back(s.position);
    StatusOr<KnnIndex> index = KnnIndex::build(pos);
    if (!index.is_ok()) return index.status();
    std::vector<std::tuple<double, int32_t, int32_t>> pairs;
    std::vector<int32_t> near;
    for (std::size_t s = 0; s < raw.size(); ++s) {
      const double radius = options.cancel_distance_spacings * spacing[raw[s].nearest_point];
      index->radius(raw[s].position, radius, near);
      for (int32_t t : near) {
        if (t > static_cast<int32_t>(s) && raw[s].index_quarters + raw[t].index_quarters == 0) {
          pairs.emplace_back((raw[s].position - raw[t].position).squaredNorm(), static_cast<int32_t>(s), t);
        }
      }
    }
    std::sort(pairs.begin(), pairs.end());
    for (const auto& [d2, s, t] : pairs) {
      if (gone[s] || gone[t]) continue;
      gone[s] = gone[t] = 1;
      ++r.cancelled_pairs;
    }
  }
  for (std::size_t s = 0; s < raw.size(); ++s) {
    if (gone[s]) continue;
    r.singularities.push_back(raw[s]);
    r.index_sum_quarters += raw[s].index_quarters;
    if (raw[s].index_quarters == 1) {
      ++r.count_plus;
    } else if (raw[s].index_quarters == -1) {
      ++r.count_minus;
    } else {
      ++r.count_other;
    }
  }
  return r;
}

}  // namespace quadcloud
