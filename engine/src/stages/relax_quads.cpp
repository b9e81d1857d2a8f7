#include "stages/relax_quads.h"

#include <algorithm>
#include <cmath>
#include <utility>

namespace quadcloud {
namespace {

constexpr double kPi = 3.14159265358979323846;
// A move may lower the smallest corner sine of an incident quad only while it stays above this
// (sin 30 deg); below it, only improvements are taken.
constexpr double kSafeCornerSine = 0.5;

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
  if (options.rounds < 0 || !(options.step > 0 && options.step <= 1)) {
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
  std::vector<int32_t> moving;
  for (std::size_t v = 0; v < nv; ++v) {
    if (movable[v]) moving.push_back(static_cast<int32_t>(v));
  }
  if (moving.empty()) return Status::ok();

  const std::vector<Vec3> original = mesh.vertices;
  std::vector<Vec3> face_normal(nf);
  std::vector<Vec3> points(moving.size());
  for (int round = 0; round < options.rounds; ++round) {
    if (progress != nullptr) {
      progress->report("relax", static_cast<double>(round) / options.rounds);
      if (progress->cancelled()) return Status(StatusCode::kCancelled, "relax", "cancelled");
    }
    for (std::size_t f = 0; f < nf; ++f) {
      const Vec3 n = newell_normal(mesh, f);
      const double l = n.norm();
      face_normal[f] = l > 0 ? Vec3(n / l) : Vec3::Zero();
    }
    int moved = 0;
    // Gauss-Seidel in vertex order: each move sees the moves before it (deterministic).
    for (int32_t v : moving) {
      Vec3 normal = Vec3::Zero();
      for (int32_t k = start[v]; k < start[v + 1]; ++k) normal += face_normal[incident[k]];
      if (!(normal.norm() > 0)) continue;
      normal.normalize();
      Vec3 target = Vec3::Zero();
      for (int32_t k = start[v]; k < start[v + 1]; ++k) {
        const auto face = mesh.face(incident[k]);
        int i = 0;
        while (face[i] != v) ++i;
        const Vec3& a = mesh.vertices[face[(i + 1) % 4]];
        const Vec3& c = mesh.vertices[face[(i + 3) % 4]];
        target += (a + c) / 2 + normal.cross(c - a) / 2;
      }
      target /= static_cast<double>(start[v + 1] - start[v]);
      Vec3 d = target - mesh.vertices[v];
      d -= normal * normal.dot(d);
      const Vec3 position = mesh.vertices[v] + options.step * d;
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
    for (std::size_t i = 0; i < moving.size(); ++i) points[i] = mesh.vertices[moving[i]];
    QC_ASSIGN_OR_RETURN(std::vector<Vec3> projected, project_to_surface(index, points, options.projection));
    for (std::size_t i = 0; i < moving.size(); ++i) mesh.vertices[moving[i]] = projected[i];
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
  return Status::ok();
}

}  // namespace quadcloud
