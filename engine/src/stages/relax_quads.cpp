#include "stages/relax_quads.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <limits>
#include <cmath>
#include <utility>

#include "parallel.h"

namespace quadcloud {
namespace {

constexpr double kPi = 3.14159265358979323846;
// A move may lower the smallest corner sine of an incident quad only while it stays above this
// (sin 30 deg); below it, only improvements are taken.
constexpr double kSafeCornerSine = 0.5;
// A mesh vertex whose quads bend like a crease is on one only when the cloud agrees: the surface
// variation (smallest covariance eigenvalue over their sum) of the cloud points within one mean
// edge of it (at least kCreasePoints, at most 256 nearest) is at least kCreaseVariation. A coarse
// mesh of a smooth surface bends by 35 degrees over a few quads too (kitten: 187 of its 485
// vertices, fertility 832 of 4713 were held so), where the cloud is one smooth sheet; on a
// right-angled edge the variation is 0.04-0.09 (uniform samples). Holding more costs distance as
// well as angles: a crease vertex is not projected (armadillo-1m at 0.01: 0.1019 % for 0.1014 %).
constexpr int kCreasePoints = 32;
constexpr double kCreaseVariation = 0.02;
// Distance check, last: a vertex whose kGuardPoints nearest cloud points fit its faces more than
// kGuardTolerance worse (mean squared distance) than with the vertex where the relaxation found it
// goes back there. Checked after every round at 1% instead, it held back most of the angles (spot
// 7.7 degrees for 7.1 without it); once at the end, after the height fit, it costs a little (7.23)
// and keeps points -> mesh distance under the unrelaxed mesh's where the relaxation alone went over
// it (armadillo-1m 0.1014 % without the check, 0.0995 % with it; main 0.1009 %).
constexpr int kGuardPoints = 16;
constexpr double kGuardTolerance = 0.1;
// Heights: the cloud points nearest a vertex whose least-squares fit to its quads sets its height,
// and the fraction of the way a vertex goes to that height. The whole way pulls the mesh out of
// the bends so far that its mean edge grows (spot: points -> mesh 0.087 -> 0.058 % of the diagonal,
// edge error +0.5 -> +1.0 %); at 0.2 the edge error stays as it was (+0.52 %) and the distance
// still drops (0.077 %).
constexpr int kFitPoints = 24;
constexpr double kFitStep = 0.2;
// An edge whose two quads' normals differ by more than this is a crease edge (cos 35 deg); a vertex
// whose incident quads' normals spread by more than it is on a crease or a corner.
const double kCreaseCos = std::cos(35.0 * kPi / 180.0);

Vec3 newell_normal(const Mesh& mesh, std::size_t f) {
  const auto face = mesh.face(f);
  Vec3 n = Vec3::Zero();
  for (std::size_t i = 0; i < face.size(); ++i) {
    n += mesh.vertices[face[i]].cross(mesh.vertices[face[(i + 1) % face.size()]]);
  }
  return n;
}

// Smallest corner sine of quad `f` against `normal`, with vertex `moved` at `position`.
double min_corner_sine(const Mesh& mesh, std::size_t f, const Vec3& normal, int32_t moved, const Vec3& position) {
  const auto face = mesh.face(f);
  Vec3 p[4];
  for (int i = 0; i < 4; ++i) p[i] = face[i] == moved ? position : mesh.vertices[face[i]];
  double worst = 1;
  for (int i = 0; i < 4; ++i) {
    const Vec3 e1 = p[(i + 1) % 4] - p[i], e2 = p[(i + 3) % 4] - p[i];
    const double l = e1.norm() * e2.norm();
    if (!(l > 0)) return -1;
    worst = std::min(worst, e1.cross(e2).dot(normal) / l);
  }
  return worst;
}

// The cloud points around x: its k nearest, or all within `radius` when they are more (at most 256);
// with `at`, their positions too (from the tree's copy, which the search has just read).
void neighbourhood(const KnnIndex& index, const Vec3& x, int k, double radius, std::vector<int32_t>& ids,
                   std::vector<double>& sqdist, std::vector<Vec3>* at = nullptr) {
  constexpr int kMost = 256;
  ids.resize(kMost);
  sqdist.resize(kMost);
  if (at != nullptr) at->resize(kMost);
  Vec3* out = at != nullptr ? at->data() : nullptr;
  int count = radius > 0 ? index.knn_within(x, kMost, radius, ids.data(), sqdist.data(), out) : 0;
  if (count < k) count = index.knn(x, std::min(k, kMost), ids.data(), sqdist.data(), out);
  ids.resize(count);
  sqdist.resize(count);
  if (at != nullptr) at->resize(count);
}

// Surface variation of the cloud around x (at least kCreasePoints points, all within `radius`):
// 0 on a plane.
double surface_variation(const KnnIndex& index, const Vec3& x, double radius) {
  std::vector<int32_t> ids;
  std::vector<double> sqdist;
  neighbourhood(index, x, kCreasePoints, radius, ids, sqdist);
  if (ids.size() < 3) return 0;
  Vec3 mean = Vec3::Zero();
  for (int32_t q : ids) mean += index.points()[q];
  mean /= static_cast<double>(ids.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (int32_t q : ids) {
    const Vec3 d = index.points()[q] - mean;
    cov += d * d.transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
  eig.computeDirect(cov);
  return eig.eigenvalues()[0] / std::max(eig.eigenvalues().sum(), 1e-300);
}

// Closest point to p on triangle abc as barycentric weights (wa, wb, wc) (Ericson 5.1.5).
Vec3 closest_barycentric(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c) {
  const Vec3 ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return {1, 0, 0};
  const Vec3 bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return {0, 1, 0};
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) {
    const double t = d1 / (d1 - d3);
    return {1 - t, t, 0};
  }
  const Vec3 cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return {0, 0, 1};
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) {
    const double t = d2 / (d2 - d6);
    return {1 - t, 0, t};
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    const double t = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    return {0, 1 - t, t};
  }
  const double denom = 1 / (va + vb + vc);
  return {1 - (vb + vc) * denom, vb * denom, vc * denom};
}

}  // namespace

double quad_angle_rms_deg(const Mesh& mesh) {
  double sum = 0;
  int64_t corners = 0;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    if (mesh.face_size(f) != 4) continue;
    const auto face = mesh.face(f);
    for (int i = 0; i < 4; ++i) {
      const Vec3 e1 = mesh.vertices[face[(i + 1) % 4]] - mesh.vertices[face[i]];
      const Vec3 e2 = mesh.vertices[face[(i + 3) % 4]] - mesh.vertices[face[i]];
      const double l = e1.norm() * e2.norm();
      if (!(l > 0)) continue;
      const double a = std::acos(std::clamp(e1.dot(e2) / l, -1.0, 1.0)) * 180 / kPi;
      sum += (a - 90) * (a - 90);
      ++corners;
    }
  }
  return corners > 0 ? std::sqrt(sum / static_cast<double>(corners)) : 0.0;
}

Status relax_quads(Mesh& mesh, const KnnIndex& index, const RelaxQuadsOptions& options, RelaxQuadsReport* report,
                   Progress* progress) {
  if (options.rounds < 0 || options.extra_rounds < 0 || !(options.step > 0 && options.step <= 1)) {
    return Status(StatusCode::kInvalidArgument, "relax", "rounds must be >= 0 and step in (0, 1]");
  }
  RelaxQuadsReport local;
  RelaxQuadsReport& rep = report != nullptr ? *report : local;
  rep = RelaxQuadsReport();
  rep.angle_rms_before_deg = rep.angle_rms_after_deg = quad_angle_rms_deg(mesh);
  const std::size_t nv = mesh.vertex_count(), nf = mesh.face_count();
  if (options.rounds == 0 || nf == 0) return Status::ok();

  // Incident faces per vertex (CSR), and which vertices may move: interior (every edge at them used
  // by two faces), only quads around them, at least three of them.
  std::vector<int32_t> start(nv + 1, 0);
  for (int32_t v : mesh.face_indices) ++start[v + 1];
  for (std::size_t v = 0; v < nv; ++v) start[v + 1] += start[v];
  std::vector<int32_t> incident(start[nv]);
  {
    std::vector<int32_t> fill(start.begin(), start.end() - 1);
    for (std::size_t f = 0; f < nf; ++f) {
      for (int32_t v : mesh.face(f)) incident[fill[v]++] = static_cast<int32_t>(f);
    }
  }
  std::vector<char> movable(nv, 0);
  for (std::size_t v = 0; v < nv; ++v) {
    const int count = start[v + 1] - start[v];
    if (count < 3) continue;
    bool ok = true;
    // Interior: each neighbour along an edge is shared by exactly two incident faces.
    std::vector<std::pair<int32_t, int>> edges;
    for (int32_t k = start[v]; k < start[v + 1] && ok; ++k) {
      const std::size_t f = incident[k];
      if (mesh.face_size(f) != 4) {
        ok = false;
        break;
      }
      const auto face = mesh.face(f);
      for (int i = 0; i < 4; ++i) {
        if (face[i] != static_cast<int32_t>(v)) continue;
        for (int32_t w : {face[(i + 1) % 4], face[(i + 3) % 4]}) {
          auto it = std::find_if(edges.begin(), edges.end(), [w](const auto& e) { return e.first == w; });
          if (it == edges.end()) edges.push_back({w, 1});
          else ++it->second;
        }
      }
    }
    if (!ok) continue;
    for (const auto& e : edges) ok = ok && e.second == 2;
    movable[v] = ok ? 1 : 0;
  }
  std::vector<Vec3> face_normal(nf);
  auto compute_face_normals = [&] {
    for (std::size_t f = 0; f < nf; ++f) {
      const Vec3 n = newell_normal(mesh, f);
      const double l = n.norm();
      face_normal[f] = l > 0 ? Vec3(n / l) : Vec3::Zero();
    }
  };
  // Creases and corners, from the mesh as it came: the point-set projection rounds a sharp edge, so
  // a vertex on one may only slide along the mesh's own crease edges (exactly two of them: a 1-D
  // move on that polyline, never projected), and a corner (one, or three or more crease edges, or a
  // normal spread with no crease edge pair) stays where it is.
  compute_face_normals();
  std::vector<std::array<int32_t, 2>> crease_ends(nv, {-1, -1});
  // A filled hole's vertices bend their quads because the fill is rough, not because the surface
  // has a crease there (camelhead, its fills' quads at 34 degrees RMS: of the 171 vertices of all
  // its filled holes 51 were held as corners and 30 as creases): they move and are projected
  // like any other.
  std::vector<char> filled(nv, 0);
  for (int32_t v : options.filled) {
    if (v >= 0 && static_cast<std::size_t>(v) < nv) filled[v] = 1;
  }
  for (std::size_t v = 0; v < nv; ++v) {
    if (!movable[v]) continue;
    if (filled[v]) {
      ++rep.filled_vertices;
      continue;
    }
    bool spread = false;
    for (int32_t k = start[v]; k < start[v + 1] && !spread; ++k) {
      for (int32_t l = k + 1; l < start[v + 1] && !spread; ++l) {
        spread = face_normal[incident[k]].dot(face_normal[incident[l]]) < kCreaseCos;
      }
    }
    if (!spread) continue;
    double ring_edge = 0;
    int ring_count = 0;
    for (int32_t k = start[v]; k < start[v + 1]; ++k) {
      for (int32_t w : mesh.face(incident[k])) {
        if (w == static_cast<int32_t>(v)) continue;
        ring_edge += (mesh.vertices[w] - mesh.vertices[v]).norm();
        ++ring_count;
      }
    }
    const double variation = surface_variation(index, mesh.vertices[v], ring_edge / std::max(ring_count, 1));
    if (variation < kCreaseVariation) continue;
    // Crease edges: the neighbours w along an edge whose two quads (the ones holding v and w as
    // neighbours) bend by more than the threshold.
    std::vector<int32_t> ends;
    for (int32_t k = start[v]; k < start[v + 1]; ++k) {
      const auto face = mesh.face(incident[k]);
      int i = 0;
      while (face[i] != static_cast<int32_t>(v)) ++i;
      const int32_t w = face[(i + 1) % 4];  // edge v -> w of this quad; its twin is w -> v of another
      for (int32_t l = start[v]; l < start[v + 1]; ++l) {
        if (l == k) continue;
        const auto other = mesh.face(incident[l]);
        int j = 0;
        while (other[j] != static_cast<int32_t>(v)) ++j;
        if (other[(j + 3) % 4] != w) continue;
        if (face_normal[incident[k]].dot(face_normal[incident[l]]) < kCreaseCos) ends.push_back(w);
      }
    }
    movable[v] = 0;
    if (ends.size() == 2) {
      crease_ends[v] = {ends[0], ends[1]};
      movable[v] = 2;
      ++rep.crease_vertices;
    } else {
      ++rep.corner_vertices;
    }
  }
  std::vector<int32_t> moving, projected_ids;
  for (std::size_t v = 0; v < nv; ++v) {
    if (movable[v]) moving.push_back(static_cast<int32_t>(v));
    if (movable[v] == 1) projected_ids.push_back(static_cast<int32_t>(v));
  }
  if (moving.empty()) return Status::ok();

  const std::vector<Vec3> original = mesh.vertices;
  std::vector<Vec3> points(projected_ids.size());
  // A first round that raises the angle RMS (the projection undoes more than the moves gain, as
  // on a tube that comes out of the parameterization near squares: 1M points at 32k quads) is
  // undone and ends the relaxation, so a mesh that cannot gain costs one round, not all of them.
  // Later rounds may raise it for a round and lower it after (camelhead: stopping at the first
  // rise, round 5, leaves 11.04 degrees for 10.99), so they all run.
  // Past options.rounds, a round runs only while the one before it still lowered the angle RMS
  // by options.extra_round_gain of itself: a mesh whose distortion is spread far from its
  // irregular vertices converges slowly (sphere-10k: 2.3% in round 6, 2.1% in round 7, 1% at round
  // 17, 4.77 -> 4.13 degrees), one that is near its best stops at six (round 6: torus-10k 0.6%,
  // anchor 0.1%, camelhead 0.6%). Running a seventh round on every mesh made anchor, both
  // armadillos and bunny-merged come out worse after the distance check (anchor 7.25 -> 7.29).
  // A round past the six that raises it is undone.
  double last_rms = rep.angle_rms_before_deg;
  std::vector<Vec3> before_round;
  for (int round = 0; round < options.rounds + options.extra_rounds; ++round) {
    if (round >= options.rounds) before_round = mesh.vertices;
    if (progress != nullptr) {
      progress->report("relax", std::min(1.0, static_cast<double>(round) / options.rounds));
      if (progress->cancelled()) return Status(StatusCode::kCancelled, "relax", "cancelled");
    }
    compute_face_normals();
    int moved = 0;
    // Gauss-Seidel in vertex order: each move sees the moves before it (deterministic).
    for (int32_t v : moving) {
      Vec3 normal = Vec3::Zero();
      for (int32_t k = start[v]; k < start[v + 1]; ++k) normal += face_normal[incident[k]];
      if (!(normal.norm() > 0)) continue;
      normal.normalize();
      const bool on_crease = movable[v] == 2;
      Vec3 target = Vec3::Zero();
      for (int32_t k = start[v]; k < start[v + 1]; ++k) {
        const auto face = mesh.face(incident[k]);
        int i = 0;
        while (face[i] != v) ++i;
        const Vec3& a = mesh.vertices[face[(i + 1) % 4]];
        const Vec3& c = mesh.vertices[face[(i + 3) % 4]];
        // On a crease each quad squares itself in its own plane (the mean normal is neither side's).
        const Vec3& n = on_crease ? face_normal[incident[k]] : normal;
        target += (a + c) / 2 + n.cross(c - a) / 2;
      }
      target /= static_cast<double>(start[v + 1] - start[v]);
      Vec3 d = target - mesh.vertices[v];
      Vec3 position;
      if (on_crease) {
        // Along the crease polyline only: toward whichever crease neighbour the target lies, at most
        // a third of the way to it, so the vertex stays on the segment (and never passes it).
        const Vec3& p = mesh.vertices[v];
        const Vec3 e0 = mesh.vertices[crease_ends[v][0]] - p, e1 = mesh.vertices[crease_ends[v][1]] - p;
        const double l0 = e0.norm(), l1 = e1.norm();
        if (!(l0 > 0 && l1 > 0)) continue;
        const double t0 = d.dot(e0) / l0, t1 = d.dot(e1) / l1;
        const bool first = t0 >= t1;
        const double t = std::max(first ? t0 : t1, 0.0);
        const double l = first ? l0 : l1;
        if (!(t > 0)) continue;
        position = p + (first ? e0 : e1) * (std::min(options.step * t, l / 3) / l);
      } else {
        d -= normal * normal.dot(d);
        position = mesh.vertices[v] + options.step * d;
      }
      bool ok = true;
      for (int32_t k = start[v]; k < start[v + 1] && ok; ++k) {
        const int32_t f = incident[k];
        const double before = min_corner_sine(mesh, f, face_normal[f], -1, Vec3::Zero());
        const double after = min_corner_sine(mesh, f, face_normal[f], v, position);
        ok = after >= std::min(before, kSafeCornerSine);
      }
      if (!ok) {
        ++rep.moves_rejected;
        continue;
      }
      mesh.vertices[v] = position;
      ++moved;
    }
    rep.vertices_moved = moved;
    // Crease vertices are not projected: the point-set surface is rounded there and would pull
    // them off the edge.
    for (std::size_t i = 0; i < projected_ids.size(); ++i) points[i] = mesh.vertices[projected_ids[i]];
    QC_ASSIGN_OR_RETURN(std::vector<Vec3> projected, project_to_surface(index, points, options.projection));
    for (std::size_t i = 0; i < projected_ids.size(); ++i) mesh.vertices[projected_ids[i]] = projected[i];
    ++rep.rounds;
    const double rms = quad_angle_rms_deg(mesh);
    if (round == 0 && rms > rep.angle_rms_before_deg) break;
    // From the last of the fixed rounds on, a round that gained under extra_round_gain is the last
    // (undone if it lost).
    if (round + 1 >= options.rounds && rms >= last_rms * (1 - options.extra_round_gain)) {
      if (round >= options.rounds && rms > last_rms) {
        mesh.vertices = before_round;
        --rep.rounds;
      }
      break;
    }
    last_rms = rms;
    if (moved == 0) break;
  }
  rep.angle_rms_after_deg = quad_angle_rms_deg(mesh);
  if (rep.angle_rms_after_deg > rep.angle_rms_before_deg) {
    // A mesh already near squares (a 100k-point tube at 10k quads: 1.05 -> 1.06 deg) loses more to
    // the projection than the moves gain: keep it as it was.
    mesh.vertices = original;
    rep.angle_rms_after_deg = rep.angle_rms_before_deg;
    rep.vertices_moved = 0;
    rep.reverted = true;
  }
  // Heights: a vertex on the point-set surface puts its quads' chords inside a convex bend (the
  // cloud lies all on one side of them); each vertex the relaxation projects moves kFitStep of the
  // way along its normal to the height where its quads fit its kFitPoints nearest cloud points best in
  // least squares (each point weighted by the vertex's barycentric weight at its nearest point on
  // the vertex's faces), at most a quarter of its mean edge. One Jacobi pass.
  // The nearest point to p on v's faces, as triangles fanned from v (a quad: two), and v's
  // barycentric weight there, with v at `at` (the other vertices where the mesh has them).
  struct FanPoint {
    double sqdist = std::numeric_limits<double>::infinity();
    double weight = 0;
    Vec3 foot = Vec3::Zero();
  };
  auto nearest_on_fan = [&](const Vec3& p, int32_t v, const Vec3& at_v) {
    FanPoint near;
    auto position = [&](int32_t w) -> const Vec3& { return w == v ? at_v : mesh.vertices[w]; };
    for (int32_t k = start[v]; k < start[v + 1]; ++k) {
      const auto face = mesh.face(incident[k]);
      const int size = static_cast<int>(face.size());
      int j = 0;
      while (face[j] != v) ++j;
      for (int t = 1; t + 1 < size; ++t) {
        const Vec3& a = at_v;
        const Vec3& b = position(face[(j + t) % size]);
        const Vec3& c = position(face[(j + t + 1) % size]);
        const Vec3 w = closest_barycentric(p, a, b, c);
        const Vec3 at = w[0] * a + w[1] * b + w[2] * c;
        const double d = (p - at).squaredNorm();
        if (d < near.sqdist) near = {d, w[0], at};
      }
    }
    return near;
  };
  compute_face_normals();
  // One Jacobi pass: every vertex reads the mesh as it is, so the vertices run on every core.
  std::vector<Vec3> shift(projected_ids.size(), Vec3::Zero());
  parallel_for_chunks(static_cast<int64_t>(projected_ids.size()), [&](int64_t begin, int64_t end) {
    std::vector<int32_t> fit_ids;
    std::vector<double> fit_sqdist;
    std::vector<Vec3> fit_points;
    for (int64_t i = begin; i < end; ++i) {
      const int32_t v = projected_ids[i];
      Vec3 normal = Vec3::Zero();
      double ring_edge = 0;
      int ring_count = 0;
      for (int32_t k = start[v]; k < start[v + 1]; ++k) {
        normal += face_normal[incident[k]];
        for (int32_t w : mesh.face(incident[k])) {
          if (w == v) continue;
          ring_edge += (mesh.vertices[w] - mesh.vertices[v]).norm();
          ++ring_count;
        }
      }
      if (!(normal.norm() > 0) || ring_count == 0) continue;
      normal.normalize();
      ring_edge /= ring_count;
      neighbourhood(index, mesh.vertices[v], kFitPoints, options.projection.radius, fit_ids, fit_sqdist, &fit_points);
      double sum_ws = 0, sum_ww = 0;
      for (const Vec3& p : fit_points) {
        const FanPoint near = nearest_on_fan(p, v, mesh.vertices[v]);
        sum_ws += near.weight * (p - near.foot).dot(normal);
        sum_ww += near.weight * near.weight;
      }
      if (!(sum_ww > 1e-6)) continue;
      shift[i] = kFitStep * std::clamp(sum_ws / sum_ww, -0.25 * ring_edge, 0.25 * ring_edge) * normal;
    }
  }, 256);
  for (std::size_t i = 0; i < projected_ids.size(); ++i) {
    if (shift[i] != Vec3::Zero()) ++rep.heights_fitted;
    mesh.vertices[projected_ids[i]] += shift[i];
  }
  // The distance check, in vertex order (each sees the ones before it).
  // Mean squared distance from the guard points `near` to v's faces (as triangles fanned from v, v at
  // `at_v`), over those whose nearest point there is not on the faces' outer rim (v's weight above 0:
  // the others lie over a neighbour's faces, and moving v changes which); -1 when there is none.
  auto local_error = [&](const Vec3* near, int count_near, int32_t v, const Vec3& at_v) {
    double e = 0;
    int count = 0;
    for (int q = 0; q < count_near; ++q) {
      const FanPoint fan = nearest_on_fan(near[q], v, at_v);
      if (fan.weight > 1e-9) {
        e += fan.sqdist;
        ++count;
      }
    }
    return count > 0 ? e / count : -1.0;
  };
  // Whether v goes back to where the relaxation found it, the other vertices where the mesh has
  // them (v itself is at its relaxed and height-fitted position, `now`).
  auto reverts = [&](int32_t v) {
    const Vec3& now = mesh.vertices[v];
    int32_t ids[kGuardPoints];
    double sqdist[kGuardPoints];
    Vec3 near[kGuardPoints];
    const int found = index.knn(now, kGuardPoints, ids, sqdist, near);
    const double after = local_error(near, found, v, now);
    const double before = local_error(near, found, v, original[v]);
    // Distances under a thousandth of an edge do not count (a plane's points are all on the mesh).
    double edge = 0;
    for (int32_t w : mesh.face(incident[start[v]])) {
      edge = std::max(edge, ((w == v ? original[v] : mesh.vertices[w]) - original[v]).norm());
    }
    const double slack = 1e-6 * edge * edge;
    bool revert = after >= 0 && before >= 0 && after > before * (1 + kGuardTolerance) + slack;
    // Not when going back would make a corner sharper than the flip-free bound.
    for (int32_t k = start[v]; k < start[v + 1] && revert; ++k) {
      const int32_t f = incident[k];
      revert = min_corner_sine(mesh, f, face_normal[f], v, original[v]) >= kSafeCornerSine;
    }
    return revert;
  };
  compute_face_normals();
  // Each vertex's answer depends on its faces' other vertices. First every answer with all of them
  // where they are now, on every core; then in vertex order, a vertex one of whose face neighbours
  // went back before it is asked again with the mesh as the order has left it (the same answers as
  // asking each in turn: the others are as that pass assumed).
  std::vector<char> revert(nv, 0);
  parallel_for(static_cast<int64_t>(moving.size()), [&](int64_t m) {
    const int32_t v = moving[m];
    if (mesh.vertices[v] != original[v]) revert[v] = reverts(v) ? 1 : 0;
  }, 256);
  std::vector<char> went_back(nv, 0);
  for (int32_t v : moving) {
    if (mesh.vertices[v] == original[v]) continue;
    bool neighbour_back = false;
    for (int32_t k = start[v]; k < start[v + 1] && !neighbour_back; ++k) {
      for (int32_t w : mesh.face(incident[k])) neighbour_back = neighbour_back || went_back[w];
    }
    if (neighbour_back ? reverts(v) : revert[v] != 0) {
      ++rep.moves_reverted;
      mesh.vertices[v] = original[v];
      went_back[v] = 1;
    }
  }
  return Status::ok();
}

}  // namespace quadcloud
