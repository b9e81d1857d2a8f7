#include "stages/mesh_field.h"

#include <Eigen/Sparse>
#include <algorithm>
#include <cmath>
#include <numbers>
#include <string>
#include <utility>
#include <complex>
#include <limits>

#include "conjugate_gradient.h"
#include "parallel.h"
#include "stages/rounding.h"

namespace quadcloud::param {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr char kStage[] = "mesh_field";

Status degenerate(const std::string& message) {
  return Status(StatusCode::kDegenerateInput, kStage, message);
}

// Angle of the 3D vector `d` in the frame (x, n x x) of a face.
double frame_angle(const Vec3& d, const Vec3& x, const Vec3& n) {
  return std::atan2(d.dot(n.cross(x)), d.dot(x));
}

int positive_mod4(long k) { return static_cast<int>(((k % 4) + 4) % 4); }

// Fill twin[] from sorted directed halfedge keys; fail on duplicates (non-manifold or flipped).
Status link_twins(TriTopology& topo) {
  const int nh = 3 * topo.num_faces;
  std::vector<std::pair<uint64_t, int>> keys(nh);
  auto key = [](int a, int b) { return (static_cast<uint64_t>(a) << 32) | static_cast<uint32_t>(b); };
  for (int h = 0; h < nh; ++h) keys[h] = {key(topo.from(h), topo.to(h)), h};
  std::sort(keys.begin(), keys.end());
  for (int i = 1; i < nh; ++i) {
    if (keys[i].first == keys[i - 1].first) {
      return degenerate("edge " + std::to_string(keys[i].first >> 32) + "-" +
                        std::to_string(keys[i].first & 0xffffffffu) +
                        " is used twice in the same direction (non-manifold or inconsistently oriented)");
    }
  }
  topo.twin.assign(nh, -1);
  for (int h = 0; h < nh; ++h) {
    const uint64_t k = key(topo.to(h), topo.from(h));
    auto it = std::lower_bound(keys.begin(), keys.end(), std::make_pair(k, -1));
    if (it != keys.end() && it->first == k) topo.twin[h] = it->second;
  }
  return Status::ok();
}

// Vertex fans: pick fan starts, check each fan is one disk or half-disk, count boundary loops.
Status build_fans(TriTopology& topo) {
  const int nh = 3 * topo.num_faces;
  std::vector<int> outgoing(topo.num_vertices, 0), boundary_out(topo.num_vertices, 0);
  topo.vertex_halfedge.assign(topo.num_vertices, -1);
  topo.boundary_vertex.assign(topo.num_vertices, 0);
  for (int h = 0; h < nh; ++h) {
    const int v = topo.from(h);
    ++outgoing[v];
    if (topo.twin[h] < 0) {
      ++boundary_out[v];
      topo.vertex_halfedge[v] = h;
      topo.boundary_vertex[v] = 1;
    } else if (topo.vertex_halfedge[v] < 0) {
      topo.vertex_halfedge[v] = h;
    }
  }
  topo.used_vertices = 0;
  for (int v = 0; v < topo.num_vertices; ++v) {
    if (outgoing[v] == 0) continue;
    ++topo.used_vertices;
    if (boundary_out[v] > 1) return degenerate("vertex " + std::to_string(v) + " is non-manifold");
    int count = 0;
    for (int h = topo.vertex_halfedge[v]; h >= 0 && count <= outgoing[v];) {
      ++count;
      h = topo.rotate_ccw(h);
      if (h == topo.vertex_halfedge[v]) break;
    }
    if (count != outgoing[v]) return degenerate("vertex " + std::to_string(v) + " is non-manifold");
  }
  std::vector<char> seen(nh, 0);
  topo.boundary_loops = 0;
  for (int h = 0; h < nh; ++h) {
    if (topo.twin[h] >= 0 || seen[h]) continue;
    ++topo.boundary_loops;
    for (int g = h; !seen[g]; g = topo.vertex_halfedge[topo.to(g)]) seen[g] = 1;
  }
  return Status::ok();
}

// Per face normal, area and frame; per interior halfedge the transport angle.
void build_frames(const Mesh& mesh, const TriTopology& topo, CrossField& field) {
  const int nf = topo.num_faces;
  field.normal.resize(nf);
  field.frame_x.resize(nf);
  field.area.resize(nf);
  for (int f = 0; f < nf; ++f) {
    const Vec3& p0 = mesh.vertices[topo.faces[f][0]];
    const Vec3 e1 = mesh.vertices[topo.faces[f][1]] - p0;
    const Vec3 e2 = mesh.vertices[topo.faces[f][2]] - p0;
    const Vec3 c = e1.cross(e2);
    const double len = c.norm();
    field.area[f] = 0.5 * len;
    field.normal[f] = len > 0 ? Vec3(c / len) : Vec3(0, 0, 1);
    field.frame_x[f] = e1.norm() > 0 ? Vec3(e1.normalized()) : Vec3(1, 0, 0);
  }
  field.transport.assign(3 * nf, 0.0);
  for (int h = 0; h < 3 * nf; ++h) {
    const int t = topo.twin[h];
    if (t < 0) continue;
    const int f = h / 3, g = t / 3;
    const Vec3 e = mesh.vertices[topo.to(h)] - mesh.vertices[topo.from(h)];
    field.transport[h] = frame_angle(e, field.frame_x[g], field.normal[g]) -
                         frame_angle(e, field.frame_x[f], field.normal[f]);
  }
}

using SpMat = Eigen::SparseMatrix<double>;

// Per halfedge the smoothness weight of its edge (0 on the boundary): 3 |e|^2 / (A_f + A_g), the
// dual-edge weight of a face-based Dirichlet energy, capped for slivers.
std::vector<double> edge_weights(const Mesh& mesh, const TriTopology& topo, const CrossField& field) {
  std::vector<double> weight(3 * topo.num_faces, 0.0);
  for (int h = 0; h < 3 * topo.num_faces; ++h) {
    const int t = topo.twin[h];
    if (t < 0) continue;
    const double len2 = (mesh.vertices[topo.to(h)] - mesh.vertices[topo.from(h)]).squaredNorm();
    const double area = field.area[h / 3] + field.area[t / 3];
    weight[h] = area > 0 ? std::min(3 * len2 / area, 1e3) : 1.0;
  }
  return weight;
}

// Smoothness matrix on the power vectors (2 reals per face): sum |z_g - rot(4 transport) z_f|^2,
// each interior edge weighted by edge_weights().
SpMat smoothness_matrix(const TriTopology& topo, const CrossField& field, const std::vector<double>& weight) {
  std::vector<Eigen::Triplet<double>> trip;
  for (int h = 0; h < 3 * topo.num_faces; ++h) {
    const int t = topo.twin[h];
    if (t < 0 || t < h) continue;
    const int f = h / 3, g = t / 3;
    const double w = weight[h];
    const double c = std::cos(4 * field.transport[h]), s = std::sin(4 * field.transport[h]);
    const double m[2][2] = {{c, -s}, {s, c}};
    for (int i = 0; i < 2; ++i) {
      trip.emplace_back(2 * f + i, 2 * f + i, w);
      trip.emplace_back(2 * g + i, 2 * g + i, w);
      for (int j = 0; j < 2; ++j) {
        trip.emplace_back(2 * g + i, 2 * f + j, -w * m[i][j]);
        trip.emplace_back(2 * f + j, 2 * g + i, -w * m[i][j]);
      }
    }
  }
  SpMat a(2 * topo.num_faces, 2 * topo.num_faces);
  a.setFromTriplets(trip.begin(), trip.end());
  return a;
}

// The same system as smoothness_matrix() plus `diag_extra` on the diagonal, applied without a
// matrix: (A z)_f = D_f z_f - sum_h w_h rot(-4 transport_h) z_g over the interior halfedges h of f
// (g across h), as complex numbers (z_f = z[2f] + i z[2f+1]).
class FieldOperator {
 public:
  FieldOperator(const TriTopology& topo, const CrossField& field, const std::vector<double>& weight,
                const Eigen::VectorXd& diag_extra)
      : topo_(topo), weight_(weight), rot_(3 * topo.num_faces), diag_(topo.num_faces) {
    for (int f = 0; f < topo.num_faces; ++f) {
      double d = diag_extra[2 * f];
      for (int h = 3 * f; h < 3 * f + 3; ++h) {
        d += weight[h];
        rot_[h] = std::polar(1.0, -4 * field.transport[h]);
      }
      diag_[f] = d;
    }
  }
  // On every core: each face's row is its own sum (the same arithmetic on any number of workers).
  void apply(const Eigen::VectorXd& x, Eigen::VectorXd& y) const {
    parallel_for_chunks(
        topo_.num_faces,
        [&](int64_t begin, int64_t end) {
          for (auto f = static_cast<int>(begin); f < end; ++f) {
            std::complex<double> sum = diag_[f] * std::complex<double>(x[2 * f], x[2 * f + 1]);
            for (int h = 3 * f; h < 3 * f + 3; ++h) {
              const int t = topo_.twin[h];
              if (t < 0) continue;
              const int g = t / 3;
              sum -= weight_[h] * rot_[h] * std::complex<double>(x[2 * g], x[2 * g + 1]);
            }
            y[2 * f] = sum.real();
            y[2 * f + 1] = sum.imag();
          }
        },
        8192);
  }
  double diagonal(int f) const { return diag_[f]; }

 private:
  const TriTopology& topo_;
  const std::vector<double>& weight_;
  std::vector<std::complex<double>> rot_;
  std::vector<double> diag_;
};

// Target power vectors q_f (weighted) and weights W_f from the guide and the boundary.
void alignment_targets(const Mesh& mesh, const TriTopology& topo, const CrossField& field,
                       const std::vector<Vec3>& guide_dirs, const std::vector<double>& guide_weights,
                       const MeshFieldOptions& options, Eigen::VectorXd& q, std::vector<double>& w) {
  const int nf = topo.num_faces;
  q = Eigen::VectorXd::Zero(2 * nf);
  w.assign(nf, 0.0);
  const bool has_guide = options.alignment > 0 && guide_dirs.size() == mesh.vertices.size() &&
                         guide_weights.size() == mesh.vertices.size();
  for (int f = 0; f < nf; ++f) {
    if (has_guide) {
      for (int k = 0; k < 3; ++k) {
        const int v = topo.faces[f][k];
        const Vec3& d = guide_dirs[v];
        const double wv = std::max(0.0, guide_weights[v]);
        const Vec3 dt = d - d.dot(field.normal[f]) * field.normal[f];
        if (wv <= 0 || !(dt.norm() > 1e-12)) continue;
        const double a = 4 * frame_angle(dt, field.frame_x[f], field.normal[f]);
        const double s = options.alignment * wv / 3.0;
        q[2 * f] += s * std::cos(a);
        q[2 * f + 1] += s * std::sin(a);
        w[f] += s;
      }
    }
    if (options.boundary_alignment <= 0) continue;
    for (int k = 0; k < 3; ++k) {
      const int h = 3 * f + k;
      if (topo.twin[h] >= 0) continue;
      const Vec3 e = mesh.vertices[topo.to(h)] - mesh.vertices[topo.from(h)];
      const double a = 4 * frame_angle(e, field.frame_x[f], field.normal[f]);
      q[2 * f] += options.boundary_alignment * std::cos(a);
      q[2 * f + 1] += options.boundary_alignment * std::sin(a);
      w[f] += options.boundary_alignment;
    }
  }
}


// Smoothest field on the components flagged in `free_comp` (the smallest eigenvector of the
// connection Laplacian there, by inverse iteration with the factorization `solver` already has),
// written into `z` on their faces. Components do not couple, so each is normalized on its own.
void smoothest_field(const SpMat& a, const Eigen::VectorXd& mass, const std::vector<int>& comp,
                     const std::vector<char>& free_comp, SpdSolver& solver, Eigen::VectorXd& z) {
  const int nf = static_cast<int>(comp.size());
  const int ncomp = static_cast<int>(free_comp.size());
  // Start from pseudo-random (fixed) crosses: a symmetric start on a symmetric mesh can miss
  // the smallest eigenvector entirely.
  Eigen::VectorXd y = Eigen::VectorXd::Zero(2 * nf);
  uint64_t state = 0x9e3779b97f4a7c15ull;
  for (int f = 0; f < nf; ++f) {
    state = state * 6364136223846793005ull + 1442695040888963407ull;
    if (!free_comp[comp[f]]) continue;
    const double a0 = 2 * kPi * static_cast<double>(state >> 11) / 9007199254740992.0;
    y[2 * f] = std::cos(a0);
    y[2 * f + 1] = std::sin(a0);
  }
  // Stop when the energy (sum of the components' Rayleigh quotients) stalls: the smallest
  // eigenvalues can be nearly equal (spheres), and then any vector of that space is as smooth.
  double previous = std::numeric_limits<double>::infinity();
  for (int it = 0; it < 300; ++it) {
    y = solver.solve(mass.cwiseProduct(y));
    std::vector<double> norm2(ncomp, 0.0);
    for (int i = 0; i < 2 * nf; ++i) norm2[comp[i / 2]] += mass[i] * y[i] * y[i];
    for (int i = 0; i < 2 * nf; ++i) {
      if (norm2[comp[i / 2]] > 0) y[i] /= std::sqrt(norm2[comp[i / 2]]);
    }
    const double lambda = y.dot(a * y);
    if (previous - lambda <= 1e-6 * lambda) break;
    previous = lambda;
  }
  for (int f = 0; f < nf; ++f) {
    if (!free_comp[comp[f]]) continue;
    z[2 * f] = y[2 * f];
    z[2 * f + 1] = y[2 * f + 1];
  }
}

}  // namespace

int face_components(const TriTopology& topo, std::vector<int>& comp) {
  comp.assign(topo.num_faces, -1);
  int n = 0;
  std::vector<int> stack;
  for (int s = 0; s < topo.num_faces; ++s) {
    if (comp[s] >= 0) continue;
    comp[s] = n;
    stack.push_back(s);
    while (!stack.empty()) {
      const int f = stack.back();
      stack.pop_back();
      for (int k = 0; k < 3; ++k) {
        const int t = topo.twin[3 * f + k];
        if (t >= 0 && comp[t / 3] < 0) {
          comp[t / 3] = n;
          stack.push_back(t / 3);
        }
      }
    }
    ++n;
  }
  return n;
}

StatusOr<TriTopology> build_tri_topology(const Mesh& mesh) {
  TriTopology topo;
  topo.num_vertices = static_cast<int>(mesh.vertex_count());
  topo.num_faces = static_cast<int>(mesh.face_count());
  if (topo.num_faces == 0) return degenerate("the triangle mesh has no faces");
  topo.faces.resize(topo.num_faces);
  for (int f = 0; f < topo.num_faces; ++f) {
    if (mesh.face_size(f) != 3) return degenerate("face " + std::to_string(f) + " is not a triangle");
    const auto vs = mesh.face(f);
    for (int k = 0; k < 3; ++k) {
      if (vs[k] < 0 || vs[k] >= topo.num_vertices) return degenerate("face index out of range");
      topo.faces[f][k] = vs[k];
    }
    if (vs[0] == vs[1] || vs[1] == vs[2] || vs[0] == vs[2]) {
      return degenerate("face " + std::to_string(f) + " repeats a vertex");
    }
  }
  QC_RETURN_IF_ERROR(link_twins(topo));
  topo.edge_of.assign(3 * topo.num_faces, -1);
  for (int h = 0; h < 3 * topo.num_faces; ++h) {
    const int t = topo.twin[h];
    if (t >= 0 && t < h) continue;
    topo.edge_of[h] = topo.num_edges;
    if (t >= 0) topo.edge_of[t] = topo.num_edges;
    topo.edge_halfedge.push_back(h);
    ++topo.num_edges;
  }
  QC_RETURN_IF_ERROR(build_fans(topo));
  return topo;
}

Vec3 field_direction(const CrossField& field, int f) {
  const Vec3& x = field.frame_x[f];
  return std::cos(field.angle[f]) * x + std::sin(field.angle[f]) * field.normal[f].cross(x);
}

void update_matchings(const TriTopology& topo, const Mesh& mesh, CrossField& field) {
  const int nh = 3 * topo.num_faces;
  field.matching.assign(nh, 0);
  for (int h = 0; h < nh; ++h) {
    const int t = topo.twin[h];
    if (t < 0) continue;
    const double r = (field.angle[h / 3] + field.transport[h] - field.angle[t / 3]) / (kPi / 2);
    field.matching[h] = positive_mod4(std::lround(r));
  }
  field.index4.assign(topo.num_vertices, 0);
  for (int v = 0; v < topo.num_vertices; ++v) {
    const int h0 = topo.vertex_halfedge[v];
    if (h0 < 0 || topo.boundary_vertex[v]) continue;
    double sum = 0, corner_sum = 0;
    int h = h0;
    do {
      const int f = h / 3;
      const Vec3& p = mesh.vertices[v];
      const Vec3 a = mesh.vertices[topo.to(h)] - p;
      const Vec3 b = mesh.vertices[topo.from(TriTopology::prev(h))] - p;
      corner_sum += std::atan2(a.cross(b).norm(), a.dot(b));
      // Rotation of the field from f into the next face of the fan, after the period jump.
      const int e = TriTopology::prev(h);
      const int g = topo.twin[e] / 3;
      const double turn = field.angle[g] - field.angle[f] - field.transport[e];
      sum += turn - std::round(turn / (kPi / 2)) * (kPi / 2);
      h = topo.rotate_ccw(h);
    } while (h != h0);
    const double defect = 2 * kPi - corner_sum;
    field.index4[v] = static_cast<int>(std::lround(4 * (sum + defect) / (2 * kPi)));
  }
}

StatusOr<CrossField> solve_mesh_field(const Mesh& mesh, const TriTopology& topo,
                                      const std::vector<Vec3>& guide_dirs,
                                      const std::vector<double>& guide_weights,
                                      const MeshFieldOptions& options, Progress* progress) {
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.0));
  CrossField field;
  build_frames(mesh, topo, field);
  const int nf = topo.num_faces;
  const std::vector<double> weight = edge_weights(mesh, topo, field);
  Eigen::VectorXd q;
  std::vector<double> w;
  alignment_targets(mesh, topo, field, guide_dirs, guide_weights, options, q, w);
  // Mass: face area over the mean face area. A tiny shift keeps the system definite on closed
  // meshes with no guide.
  double mean_area = 0;
  for (double x : field.area) mean_area += x / nf;
  if (!(mean_area > 0)) return degenerate("the triangle mesh has zero area");
  Eigen::VectorXd mass(2 * nf);
  for (int f = 0; f < nf; ++f) mass[2 * f] = mass[2 * f + 1] = field.area[f] / mean_area;
  double smooth_diagonal = 0;  // the trace of the smoothness matrix
  for (double x : weight) smooth_diagonal += 2 * x;
  const double shift = 1e-8 * (smooth_diagonal / std::max(1, 2 * nf) + 1.0);
  Eigen::VectorXd diag_extra(2 * nf);
  for (int f = 0; f < nf; ++f) {
    for (int i = 0; i < 2; ++i) {
      diag_extra[2 * f + i] = (w[f] + shift) * mass[2 * f];
      q[2 * f + i] *= mass[2 * f];
    }
  }
  // Components with a guide (or a boundary) take the solve; the others the smoothest field.
  std::vector<int> comp;
  const int ncomp = face_components(topo, comp);
  std::vector<double> comp_w(ncomp, 0.0);
  int guided = 0;
  for (int f = 0; f < nf; ++f) {
    comp_w[comp[f]] += w[f];
    guided += w[f] > 0;
  }
  std::vector<char> free_comp(ncomp, 0);
  bool any_free = false;
  for (int c = 0; c < ncomp; ++c) any_free = any_free || (free_comp[c] = comp_w[c] <= 0);
  Eigen::VectorXd z;
  bool solved = false;
  if (!any_free && guided >= options.iterative_min_guided_share * nf) {
    // From the guide itself (each face's mean guide power vector).
    z = Eigen::VectorXd::Zero(2 * nf);
    for (int f = 0; f < nf; ++f) {
      if (diag_extra[2 * f] > 0) z.segment<2>(2 * f) = q.segment<2>(2 * f) / diag_extra[2 * f];
    }
    const FieldOperator op(topo, field, weight, diag_extra);
    Eigen::VectorXd inv_diag(2 * nf);
    for (int i = 0; i < 2 * nf; ++i) inv_diag[i] = 1.0 / op.diagonal(i / 2);
    solved = conjugate_gradient(
        [&](const Eigen::VectorXd& v, Eigen::VectorXd& out) {
          out.resize(v.size());
          op.apply(v, out);
        },
        [&](const Eigen::VectorXd& r, Eigen::VectorXd& out) { out = inv_diag.cwiseProduct(r); }, q,
        options.iterative_tolerance, options.iterative_max_iterations, z);
  }
  if (!solved) {
    SpMat a = smoothness_matrix(topo, field, weight);
    for (int i = 0; i < 2 * nf; ++i) a.coeffRef(i, i) += diag_extra[i];
    a.makeCompressed();
    SpdSolver solver;
    QC_RETURN_IF_ERROR(solver.factorize(a));
    QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.5));
    z = solver.solve(q);
    if (any_free) smoothest_field(a, mass, comp, free_comp, solver, z);
  }
  if (!z.allFinite()) return Status(StatusCode::kInternal, kStage, "the field solve diverged");
  field.angle.resize(nf);
  for (int f = 0; f < nf; ++f) field.angle[f] = std::atan2(z[2 * f + 1], z[2 * f]) / 4;
  update_matchings(topo, mesh, field);
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0));
  return field;
}

}  // namespace quadcloud::param
