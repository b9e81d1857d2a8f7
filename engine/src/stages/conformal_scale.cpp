#include "stages/conformal_scale.h"

#include <Eigen/Sparse>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

#include "spd_solver.h"
#include "stages/mesh_field.h"

namespace quadcloud::param {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr char kStage[] = "conformal_scale";
// Cotangent weights below this (obtuse pairs of triangles) are raised to it: the system stays
// definite and a sliver does not pull its edge's two vertices together.
constexpr double kMinCotanWeight = 0.05;

// The rotation of the field from face(h) into face(twin h) across h, after the period jump:
// in (-pi/4, pi/4].
double rotation_across(const CrossField& field, const TriTopology& topo, int h) {
  const int g = topo.twin[h] / 3;
  const double turn = field.angle[g] - field.angle[h / 3] - field.transport[h];
  return turn - std::round(turn / (kPi / 2)) * (kPi / 2);
}

// cot of the corner opposite halfedge h in its face.
double opposite_cot(const Mesh& mesh, const TriTopology& topo, int h) {
  const Vec3& p = mesh.vertices[topo.from(TriTopology::prev(h))];
  const Vec3 a = mesh.vertices[topo.from(h)] - p, b = mesh.vertices[topo.to(h)] - p;
  const double cross = a.cross(b).norm();
  return cross > 0 ? a.dot(b) / cross : 0.0;
}

// Per face the mean of its corners' s.
std::vector<double> face_log_scale(const TriTopology& topo, const std::vector<double>& s) {
  std::vector<double> sf(topo.num_faces);
  for (int f = 0; f < topo.num_faces; ++f) {
    sf[f] = (s[topo.faces[f][0]] + s[topo.faces[f][1]] + s[topo.faces[f][2]]) / 3;
  }
  return sf;
}

// Shift s on each component so that the integral of e^-s equals that of e^-2s (the mean edge of
// quads of density e^-2s / h^2 is h there).
void normalize(const TriTopology& topo, const CrossField& field, const std::vector<int>& face_comp,
               const std::vector<int>& vertex_comp, int ncomp, std::vector<double>& s) {
  const std::vector<double> sf = face_log_scale(topo, s);
  std::vector<double> e1(ncomp, 0.0), e2(ncomp, 0.0);
  for (int f = 0; f < topo.num_faces; ++f) {
    e1[face_comp[f]] += field.area[f] * std::exp(-sf[f]);
    e2[face_comp[f]] += field.area[f] * std::exp(-2 * sf[f]);
  }
  for (int v = 0; v < topo.num_vertices; ++v) {
    const int c = vertex_comp[v];
    if (c >= 0 && e1[c] > 0 && e2[c] > 0) s[v] += std::log(e2[c] / e1[c]);
  }
}

}  // namespace

double field_curl(const Mesh& mesh, const TriTopology& topo, const CrossField& field,
                  const std::vector<double>& face_scale) {
  double sum = 0, area = 0;
  for (int f = 0; f < topo.num_faces; ++f) {
    bool singular = false, boundary = false;
    for (int k = 0; k < 3; ++k) {
      singular = singular || field.index4[topo.faces[f][k]] != 0;
      boundary = boundary || topo.twin[3 * f + k] < 0;
    }
    if (singular || boundary) continue;
    const double sf = face_scale.empty() ? 1.0 : face_scale[f];
    const Vec3 d1f = field_direction(field, f), d2f = field.normal[f].cross(d1f);
    double c1 = 0, c2 = 0;  // half the jumps of (d1, d2) / scale along the edges, around f
    for (int h = 3 * f; h < 3 * f + 3; ++h) {
      const int g = topo.twin[h] / 3;
      const double sg = face_scale.empty() ? 1.0 : face_scale[g];
      const Vec3 e = mesh.vertices[topo.to(h)] - mesh.vertices[topo.from(h)];
      // g's cross turned by the period jump onto f's.
      const Vec3 d1g0 = field_direction(field, g), d2g0 = field.normal[g].cross(d1g0);
      const double c = std::cos(field.matching[h] * kPi / 2), s = std::sin(field.matching[h] * kPi / 2);
      const Vec3 d1g = c * d1g0 + s * d2g0;
      const Vec3 d2g = field.normal[g].cross(d1g);
      c1 += 0.5 * (d1g.dot(e) / sg - d1f.dot(e) / sf);
      c2 += 0.5 * (d2g.dot(e) / sg - d2f.dot(e) / sf);
    }
    sum += sf * sf * (c1 * c1 + c2 * c2);
    area += field.area[f];
  }
  return area > 0 ? std::sqrt(sum / area) : 0.0;
}

StatusOr<ConformalScale> solve_conformal_scale(const Mesh& mesh, const TriTopology& topo, const CrossField& field,
                                               const ConformalScaleOptions& options) {
  if (!(options.min_scale > 0 && options.min_scale <= 1 && options.max_scale >= 1)) {
    return Status(StatusCode::kInvalidArgument, kStage, "scale limits must satisfy 0 < min <= 1 <= max");
  }
  if (!(options.strength >= 0 && options.strength <= 1)) {
    return Status(StatusCode::kInvalidArgument, kStage, "strength must be in [0, 1]");
  }
  const int nv = topo.num_vertices;
  // The cotangent Laplacian over the interior edges, and b: per edge, the field's rotation across
  // it (along its dual edge), which the change of s along the edge, times its weight, must match.
  std::vector<Eigen::Triplet<double>> trip;
  Eigen::VectorXd b = Eigen::VectorXd::Zero(nv);
  std::vector<double> vertex_area(nv, 0.0);
  for (int f = 0; f < topo.num_faces; ++f) {
    for (int k = 0; k < 3; ++k) vertex_area[topo.faces[f][k]] += field.area[f] / 3;
  }
  double diagonal = 0;
  for (int h = 0; h < 3 * topo.num_faces; ++h) {
    const int t = topo.twin[h];
    if (t < h) continue;
    const double w = std::max(kMinCotanWeight, 0.5 * (opposite_cot(mesh, topo, h) + opposite_cot(mesh, topo, t)));
    const int i = topo.from(h), j = topo.to(h);
    trip.emplace_back(i, i, w);
    trip.emplace_back(j, j, w);
    trip.emplace_back(i, j, -w);
    trip.emplace_back(j, i, -w);
    diagonal += 2 * w;
    // grad s = -J (field rotation): along the edge i -> j, s rises by the rotation along the dual
    // edge from the face on its right (twin h's) into the one on its left (h's; J turns the edge's
    // direction toward it), over the cotangent weight (the dual edge's length over the edge's).
    const double rho = rotation_across(field, topo, h);
    b[j] -= rho;
    b[i] += rho;
  }
  // A small mass term fixes the constant on each component (closed meshes); normalize() then sets it.
  double total_area = 0;
  for (double a : vertex_area) total_area += a;
  if (!(total_area > 0)) return Status(StatusCode::kDegenerateInput, kStage, "the triangle mesh has zero area");
  const double eps = 1e-9 * diagonal / total_area;
  for (int v = 0; v < nv; ++v) trip.emplace_back(v, v, vertex_area[v] > 0 ? eps * vertex_area[v] : 1.0);
  Eigen::SparseMatrix<double> a(nv, nv);
  a.setFromTriplets(trip.begin(), trip.end());
  a.makeCompressed();
  SpdSolver solver;
  QC_RETURN_IF_ERROR(solver.factorize(a));
  const Eigen::VectorXd x = solver.solve(b);
  if (!x.allFinite()) return Status(StatusCode::kInternal, kStage, "the log-scale solve diverged");

  ConformalScale out;
  out.vertex_log_scale.assign(x.data(), x.data() + nv);
  for (double& v : out.vertex_log_scale) v *= options.strength;
  std::vector<int> face_comp;
  const int ncomp = face_components(topo, face_comp);
  std::vector<int> vertex_comp(nv, -1);
  for (int f = 0; f < topo.num_faces; ++f) {
    for (int k = 0; k < 3; ++k) vertex_comp[topo.faces[f][k]] = face_comp[f];
  }
  for (int v = 0; v < nv; ++v) {
    if (vertex_comp[v] < 0) out.vertex_log_scale[v] = 0;
  }
  // Normalize, clamp, and again (the clamp moves the mean): a few rounds settle it.
  const double lo = std::log(options.min_scale), hi = std::log(options.max_scale);
  for (int round = 0; round < 4; ++round) {
    normalize(topo, field, face_comp, vertex_comp, ncomp, out.vertex_log_scale);
    out.clamped_vertices = 0;
    for (int v = 0; v < nv; ++v) {
      double& s = out.vertex_log_scale[v];
      if (s < lo || s > hi) ++out.clamped_vertices;
      s = std::clamp(s, lo, hi);
    }
    if (out.clamped_vertices == 0) break;
  }
  const std::vector<double> sf = face_log_scale(topo, out.vertex_log_scale);
  out.face_scale.resize(topo.num_faces);
  out.min_scale = std::numeric_limits<double>::infinity();
  out.max_scale = 0;
  for (int f = 0; f < topo.num_faces; ++f) {
    out.face_scale[f] = std::exp(sf[f]);
    out.min_scale = std::min(out.min_scale, out.face_scale[f]);
    out.max_scale = std::max(out.max_scale, out.face_scale[f]);
  }
  out.curl_unscaled = field_curl(mesh, topo, field, {});
  out.curl_scaled = field_curl(mesh, topo, field, out.face_scale);
  return out;
}

}  // namespace quadcloud::param
