#include "stages/parameterize.h"

#include <Eigen/Sparse>
#include <algorithm>
#include <new>
#include <chrono>
#include <cmath>
#include <deque>
#include <exception>
#include <string>

#include "stages/conformal_scale.h"
#include "stages/cut.h"
#include "stages/extract_quads.h"
#include "stages/mesh_field.h"

namespace quadcloud {
namespace param {
namespace {

constexpr char kStage[] = "parameterize";

// R^k applied to (x, y): k quarter turns counter-clockwise.
template <typename T>
std::array<T, 2> rotate(int k, const std::array<T, 2>& p) {
  switch (((k % 4) + 4) % 4) {
    case 1: return {-p[1], p[0]};
    case 2: return {-p[0], -p[1]};
    case 3: return {p[1], -p[0]};
    default: return p;
  }
}

// Rows of the 2x2 matrix R^k.
std::array<std::array<double, 2>, 2> rotation_matrix(int k) {
  const auto c0 = rotate<double>(k, {1, 0}), c1 = rotate<double>(k, {0, 1});
  return {{{c0[0], c1[0]}, {c0[1], c1[1]}}};
}

// Per boundary halfedge the coordinate held constant along it (0 = u, 1 = v; -1 off the
// boundary): the one whose gradient (d1 or d2) is across the edge. Along each loop, runs of one
// class shorter than `min_run` (zig-zags of a ragged boundary) are merged into their neighbours,
// so that only real corners pin both coordinates. Classes are compared across seams with the
// parity of the field's quarter turns.
std::vector<int> boundary_components(const Mesh& mesh, const TriTopology& topo, const CrossField& field,
                                     double min_run) {
  std::vector<int> comp(3 * topo.num_faces, -1);
  for (int h = 0; h < 3 * topo.num_faces; ++h) {
    if (topo.twin[h] >= 0) continue;
    const int f = h / 3;
    const Vec3 e = mesh.vertices[topo.to(h)] - mesh.vertices[topo.from(h)];
    const Vec3 d1 = field_direction(field, f), d2 = field.normal[f].cross(d1);
    comp[h] = std::abs(e.dot(d1)) >= std::abs(e.dot(d2)) ? 1 : 0;
  }
  std::vector<char> seen(3 * topo.num_faces, 0);
  for (int h0 = 0; h0 < 3 * topo.num_faces; ++h0) {
    if (comp[h0] < 0 || seen[h0]) continue;
    // The loop, with each halfedge's class in the chart of the loop's first face.
    std::vector<int> loop, cls;
    std::vector<double> len;
    int parity = 0;
    for (int h = h0; !seen[h];) {
      seen[h] = 1;
      loop.push_back(h);
      cls.push_back(comp[h] ^ parity);
      len.push_back((mesh.vertices[topo.to(h)] - mesh.vertices[topo.from(h)]).norm());
      const int next = topo.vertex_halfedge[topo.to(h)];
      // Quarter turns from face(h) to face(next), around their shared vertex.
      int turns = 0;
      for (int g = next; g / 3 != h / 3;) {
        turns += field.matching[TriTopology::prev(g)];
        g = topo.rotate_ccw(g);
        if (g < 0) break;
      }
      parity ^= turns & 1;  // matching maps face(g) -> next face; parity is symmetric
      h = next;
    }
    const int n = static_cast<int>(loop.size());
    for (int pass = 0; pass < n; ++pass) {
      // Runs of equal class, cyclic; merge the shortest one if it is too short.
      int start = 0;
      while (start < n && cls[start] == cls[(start + n - 1) % n]) ++start;
      if (start == n) break;  // one class on the whole loop
      double best = min_run;
      int best_start = -1, best_count = 0;
      for (int i = start; i < start + n;) {
        int j = i;
        double run = 0;
        while (j < start + n && cls[j % n] == cls[i % n]) run += len[j++ % n];
        if (run < best) {
          best = run;
          best_start = i;
          best_count = j - i;
        }
        i = j;
      }
      if (best_start < 0) break;
      for (int k = 0; k < best_count; ++k) cls[(best_start + k) % n] ^= 1;
    }
    // Back from the loop's chart to each face's chart.
    for (int i = 0, par = 0; i < n; ++i) {
      comp[loop[i]] = cls[i] ^ par;
      const int h = loop[i], next = loop[(i + 1) % n];
      int turns = 0;
      for (int g = next; g / 3 != h / 3;) {
        turns += field.matching[TriTopology::prev(g)];
        g = topo.rotate_ccw(g);
        if (g < 0) break;
      }
      par ^= turns & 1;
    }
  }
  return comp;
}

// Variables: wedge w has u = 2w, v = 2w + 1; seam s has its translation at 2W + 2s, 2W + 2s + 1.
void add_constraints(const Mesh& mesh, const TriTopology& topo, const CrossField& field,
                     const CutMesh& cut, double edge_length, MixedIntegerSolver& mi) {
  const int w0 = 2 * cut.num_wedges;
  for (int c = 0; c < 3 * topo.num_faces; ++c) {
    const int w = cut.corner_wedge[c];
    if (field.index4[cut.wedge_vertex[w]] != 0) {
      mi.set_integer(2 * w);
      mi.set_integer(2 * w + 1);
    }
  }
  for (int s = 0; s < static_cast<int>(cut.seams.size()); ++s) {
    mi.set_integer(w0 + 2 * s);
    mi.set_integer(w0 + 2 * s + 1);
  }
  // Boundary: the coordinate across each boundary edge is constant and integer.
  std::vector<LinearConstraint> boundary;
  const std::vector<int> comps = boundary_components(mesh, topo, field, edge_length);
  for (int h = 0; h < 3 * topo.num_faces; ++h) {
    if (topo.twin[h] >= 0) continue;
    const int comp = comps[h];
    const int wa = cut.corner_wedge[h], wb = cut.corner_wedge[TriTopology::next(h)];
    mi.set_integer(2 * wa + comp);
    mi.set_integer(2 * wb + comp);
    boundary.push_back({{{2 * wa + comp, 1.0}, {2 * wb + comp, -1.0}}, 0.0});
  }
  for (int s = 0; s < static_cast<int>(cut.seams.size()); ++s) {
    const CutMesh::Seam& seam = cut.seams[s];
    const auto r = rotation_matrix(seam.k);
    for (int j = 0; j < 2; ++j) {
      const int wf = seam.wedge_f[j], wg = seam.wedge_g[j];
      for (int row = 0; row < 2; ++row) {
        LinearConstraint lc;
        lc.terms.emplace_back(2 * wg + row, 1.0);
        if (r[row][0] != 0) lc.terms.emplace_back(2 * wf, -r[row][0]);
        if (r[row][1] != 0) lc.terms.emplace_back(2 * wf + 1, -r[row][1]);
        lc.terms.emplace_back(w0 + 2 * s + row, -1.0);
        mi.add_constraint(lc);
      }
    }
  }
  for (const LinearConstraint& lc : boundary) mi.add_constraint(lc);
  // Gauge: a global translation of u (or v) is free when no rotating seam, singularity or boundary
  // pins it. Pin it at wedge 0, or the near-null direction makes the solve ill-conditioned (and
  // the output depend on round-off).
  bool pinned[2] = {false, false};
  for (const CutMesh::Seam& seam : cut.seams) pinned[0] = pinned[1] = pinned[0] || seam.k != 0;
  for (int v = 0; v < topo.num_vertices; ++v) {
    if (field.index4[v] != 0) pinned[0] = pinned[1] = true;
  }
  for (const LinearConstraint& lc : boundary) pinned[lc.terms[0].first % 2] = true;
  for (int comp = 0; comp < 2; ++comp) {
    if (!pinned[comp] && cut.num_wedges > 0) mi.add_constraint({{{comp, 1.0}}, 0.0});
  }
}

// Energy sum_f area weight (|G u - d1/h|^2 + |G v - d2/h|^2) as x^T A x - 2 b^T x. The face
// geometry (gradients, field directions) and the pattern of A are made once; assemble() then
// writes the values for new weights or h straight into A's slots, in the order setFromTriplets
// summed them (the same matrix bit for bit).
class EnergyAssembler {
 public:
  EnergyAssembler(const Mesh& mesh, const TriTopology& topo, const CrossField& field, const CutMesh& cut,
                  int n)
      : field_(field), cut_(cut), n_(n) {
    faces_.reserve(topo.num_faces);
    for (int f = 0; f < topo.num_faces; ++f) {
      const double area = field.area[f];
      if (!(area > 1e-20)) continue;
      const Vec3& x = field.frame_x[f];
      const Vec3 y = field.normal[f].cross(x);
      std::array<Eigen::Vector2d, 3> p;
      for (int k = 0; k < 3; ++k) {
        const Vec3 d = mesh.vertices[topo.faces[f][k]] - mesh.vertices[topo.faces[f][0]];
        p[k] = Eigen::Vector2d(d.dot(x), d.dot(y));
      }
      Face face;
      face.f = f;
      for (int k = 0; k < 3; ++k) {  // gradients of the barycentric coordinates
        const Eigen::Vector2d e = p[(k + 2) % 3] - p[(k + 1) % 3];
        face.g[k] = Eigen::Vector2d(-e.y(), e.x()) / (2 * area);
      }
      face.cos = std::cos(field.angle[f]);
      face.sin = std::sin(field.angle[f]);
      for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) face.gg[3 * i + j] = face.g[i].dot(face.g[j]);
      }
      faces_.push_back(face);
    }
    // The pattern: u couples with u and v with v of the wedges that share a face, so column 2w (and
    // 2w + 1) holds the rows 2w' (2w' + 1) of the wedges w' adjacent to w, in increasing order: the
    // matrix setFromTriplets made of the assembly's triplets, built from the wedges' adjacency
    // instead of sorting 18 triplets a face. Then each triplet's slot in it, in assembly order.
    const int nw = cut.num_wedges;
    std::vector<int> adj_start(nw + 1, 0);
    for (const Face& face : faces_) {
      for (int j = 0; j < 3; ++j) adj_start[cut.corner_wedge[3 * face.f + j] + 1] += 3;
    }
    for (int w = 0; w < nw; ++w) adj_start[w + 1] += adj_start[w];
    std::vector<int> adj(adj_start[nw]);
    {
      std::vector<int> fill(adj_start.begin(), adj_start.end() - 1);
      for (const Face& face : faces_) {
        for (int j = 0; j < 3; ++j) {
          const int wj = cut.corner_wedge[3 * face.f + j];
          for (int i = 0; i < 3; ++i) adj[fill[wj]++] = cut.corner_wedge[3 * face.f + i];
        }
      }
    }
    std::vector<int> adj_count(nw, 0);  // distinct wedges adjacent to w, sorted at adj_start[w]
    for (int w = 0; w < nw; ++w) {
      int* first = adj.data() + adj_start[w];
      int* last = adj.data() + adj_start[w + 1];
      std::sort(first, last);
      adj_count[w] = static_cast<int>(std::unique(first, last) - first);
    }
    a_.resize(n, n);
    int nnz = 0;
    for (int w = 0; w < nw; ++w) nnz += 2 * adj_count[w];
    a_.resizeNonZeros(nnz);
    int* outer = a_.outerIndexPtr();
    int* inner = a_.innerIndexPtr();
    int q = 0;
    for (int c = 0; c < n; ++c) {
      outer[c] = q;
      if (c >= 2 * nw) continue;
      const int w = c / 2, parity = c % 2;
      for (int r = 0; r < adj_count[w]; ++r) inner[q++] = 2 * adj[adj_start[w] + r] + parity;
    }
    outer[n] = q;
    std::fill(a_.valuePtr(), a_.valuePtr() + nnz, 0.0);
    slot_.resize(18 * faces_.size());
    std::size_t t = 0;
    for (const Face& face : faces_) {
      for (int i = 0; i < 3; ++i) {
        const int wi = cut.corner_wedge[3 * face.f + i];
        for (int j = 0; j < 3; ++j) {
          const int wj = cut.corner_wedge[3 * face.f + j];
          const int* first = adj.data() + adj_start[wj];
          const int rank = static_cast<int>(std::lower_bound(first, first + adj_count[wj], wi) - first);
          slot_[t++] = outer[2 * wj] + rank;
          slot_[t++] = outer[2 * wj + 1] + rank;
        }
      }
    }
  }

  // matrix() and b for the face weights and h; the target gradients are d1 / (h scale_f), d2 / (h
  // scale_f) with `scale` the local edge in units of h (empty: 1).
  void assemble(double h, const std::vector<double>& weight, const std::vector<double>& scale,
                Eigen::VectorXd& b) {
    double* values = a_.valuePtr();
    std::fill(values, values + a_.nonZeros(), 0.0);
    b = Eigen::VectorXd::Zero(n_);
    std::size_t t = 0;
    for (const Face& face : faces_) {
      const double hf = scale.empty() ? h : h * scale[face.f];
      const Eigen::Vector2d t1(face.cos / hf, face.sin / hf), t2(-face.sin / hf, face.cos / hf);
      const double s = field_.area[face.f] * weight[face.f];
      for (int i = 0; i < 3; ++i) {
        const int wi = cut_.corner_wedge[3 * face.f + i];
        for (int j = 0; j < 3; ++j) {
          const double kij = s * face.gg[3 * i + j];
          values[slot_[t++]] += kij;
          values[slot_[t++]] += kij;
        }
        b[2 * wi] += s * face.g[i].dot(t1);
        b[2 * wi + 1] += s * face.g[i].dot(t2);
      }
    }
  }
  const Eigen::SparseMatrix<double>& matrix() const { return a_; }

 private:
  struct Face {
    int f = 0;
    std::array<Eigen::Vector2d, 3> g;
    std::array<double, 9> gg{};
    double cos = 1, sin = 0;
  };
  const CrossField& field_;
  const CutMesh& cut_;
  int n_;
  std::vector<Face> faces_;
  Eigen::SparseMatrix<double> a_;
  std::vector<int> slot_;  // per triplet, in assembly order
};

std::vector<std::array<double, 2>> corner_values(const TriTopology& topo, const CutMesh& cut,
                                                 const Eigen::VectorXd& x) {
  std::vector<std::array<double, 2>> uv(3 * topo.num_faces);
  for (int c = 0; c < 3 * topo.num_faces; ++c) {
    const int w = cut.corner_wedge[c];
    uv[c] = {x[2 * w], x[2 * w + 1]};
  }
  return uv;
}

// Fixed-point wedge values with the seam relations enforced exactly, and the transitions.
ExactParam make_exact(const TriTopology& topo, const CutMesh& cut, const Eigen::VectorXd& x,
                      int& off_integer) {
  constexpr int64_t kS = ExactParam::kUvScale;
  const int nw = cut.num_wedges;
  ExactParam ex;
  ex.transition.assign(3 * topo.num_faces, Transition{});
  struct Link { int other; int k; std::array<int64_t, 2> t; };  // x(other) = R^k x(this) + t
  std::vector<std::vector<Link>> links(nw);
  off_integer = 0;
  for (int s = 0; s < static_cast<int>(cut.seams.size()); ++s) {
    const CutMesh::Seam& seam = cut.seams[s];
    const double tu = x[2 * nw + 2 * s], tv = x[2 * nw + 2 * s + 1];
    if (std::abs(tu - std::round(tu)) > 1e-3 || std::abs(tv - std::round(tv)) > 1e-3) ++off_integer;
    const std::array<int64_t, 2> t = {std::llround(tu) * kS, std::llround(tv) * kS};
    const auto rt = rotate<int64_t>(-seam.k, t);
    const std::array<int64_t, 2> tinv = {-rt[0], -rt[1]};
    ex.transition[seam.halfedge] = {seam.k, t[0], t[1]};
    ex.transition[topo.twin[seam.halfedge]] = {(4 - seam.k) % 4, tinv[0], tinv[1]};
    for (int j = 0; j < 2; ++j) {
      links[seam.wedge_f[j]].push_back({seam.wedge_g[j], seam.k, t});
      links[seam.wedge_g[j]].push_back({seam.wedge_f[j], (4 - seam.k) % 4, tinv});
    }
  }
  std::vector<std::array<int64_t, 2>> wedge(nw);
  std::vector<char> done(nw, 0);
  std::deque<int> queue;
  for (int w = 0; w < nw; ++w) {
    if (done[w]) continue;
    wedge[w] = {std::llround(x[2 * w] * kS), std::llround(x[2 * w + 1] * kS)};
    done[w] = 1;
    queue.push_back(w);
    while (!queue.empty()) {
      const int a = queue.front();
      queue.pop_front();
      for (const Link& l : links[a]) {
        if (done[l.other]) continue;
        const auto r = rotate<int64_t>(l.k, wedge[a]);
        wedge[l.other] = {r[0] + l.t[0], r[1] + l.t[1]};
        done[l.other] = 1;
        queue.push_back(l.other);
      }
    }
  }
  ex.corner_uv.resize(3 * topo.num_faces);
  ex.face_valid.assign(topo.num_faces, 0);
  for (int c = 0; c < 3 * topo.num_faces; ++c) ex.corner_uv[c] = wedge[cut.corner_wedge[c]];
  for (int f = 0; f < topo.num_faces; ++f) {
    const auto& p0 = ex.corner_uv[3 * f];
    const auto& p1 = ex.corner_uv[3 * f + 1];
    const auto& p2 = ex.corner_uv[3 * f + 2];
    const __int128 o = static_cast<__int128>(p1[0] - p0[0]) * (p2[1] - p0[1]) -
                       static_cast<__int128>(p2[0] - p0[0]) * (p1[1] - p0[1]);
    ex.face_valid[f] = o > 0;
  }
  return ex;
}

// Multiply the weight of flipped faces and of their edge neighbours.
void stiffen(const TriTopology& topo, const std::vector<char>& flipped, double factor,
             std::vector<double>& weight) {
  std::vector<char> mark(topo.num_faces, 0);
  for (int f = 0; f < topo.num_faces; ++f) {
    if (!flipped[f]) continue;
    mark[f] = 1;
    for (int k = 0; k < 3; ++k) {
      if (topo.twin[3 * f + k] >= 0) mark[topo.twin[3 * f + k] / 3] = 1;
    }
  }
  for (int f = 0; f < topo.num_faces; ++f) {
    if (mark[f]) weight[f] *= factor;
  }
}

}  // namespace

int count_foldovers(const std::vector<std::array<double, 2>>& corner_uv, const std::vector<double>& area,
                    double edge_length, std::vector<char>* flipped) {
  const int nf = static_cast<int>(area.size());
  if (flipped) flipped->assign(nf, 0);
  int count = 0;
  for (int f = 0; f < nf; ++f) {
    const auto& p0 = corner_uv[3 * f];
    const auto& p1 = corner_uv[3 * f + 1];
    const auto& p2 = corner_uv[3 * f + 2];
    const double o = 0.5 * ((p1[0] - p0[0]) * (p2[1] - p0[1]) - (p2[0] - p0[0]) * (p1[1] - p0[1]));
    const double expected = area[f] / (edge_length * edge_length);
    if (o <= 1e-3 * expected) {
      ++count;
      if (flipped) (*flipped)[f] = 1;
    }
  }
  return count;
}

StatusOr<SeamlessResult> solve_seamless(const Mesh& mesh, const TriTopology& topo, const CrossField& field,
                                        const CutMesh& cut, const SeamlessOptions& options,
                                        Progress* progress) {
  if (!(options.edge_length > 0)) {
    return Status(StatusCode::kInvalidArgument, kStage, "target edge length must be > 0");
  }
  if (!options.face_scale.empty() && static_cast<int>(options.face_scale.size()) != topo.num_faces) {
    return Status(StatusCode::kInvalidArgument, kStage, "face_scale must have one entry per face");
  }
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.0));
  const int n = 2 * cut.num_wedges + 2 * static_cast<int>(cut.seams.size());
  MixedIntegerSolver mi(n);
  add_constraints(mesh, topo, field, cut, options.edge_length, mi);
  std::vector<double> weight(topo.num_faces, 1.0);
  EnergyAssembler energy(mesh, topo, field, cut, n);
  Eigen::VectorXd b;
  SeamlessResult result;
  // The least-squares gradients of a curled field come out shorter than the target: measure the
  // shrinkage on the relaxed solution and compensate, so the quads meet the requested size.
  // b is proportional to 1/h, so the relaxed solution of the same factorization gives the factor,
  // and the rounding runs on b / factor.
  double h = options.edge_length;
  MixedIntegerSolver::RhsScale compensate;
  if (options.compensate_scale) {
    compensate = [&](const Eigen::VectorXd& relaxed) {
      const auto uv = corner_values(topo, cut, relaxed);
      double uv_area = 0, target_area = 0;
      for (int f = 0; f < topo.num_faces; ++f) {
        const auto& p0 = uv[3 * f];
        const auto& p1 = uv[3 * f + 1];
        const auto& p2 = uv[3 * f + 2];
        uv_area += 0.5 * ((p1[0] - p0[0]) * (p2[1] - p0[1]) - (p2[0] - p0[0]) * (p1[1] - p0[1]));
        const double hf = options.face_scale.empty() ? h : h * options.face_scale[f];
        target_area += field.area[f] / (hf * hf);
      }
      if (!(uv_area > 0 && target_area > 0)) return 1.0;
      result.scale_compensation = std::clamp(std::sqrt(uv_area / target_area), 0.5, 1.0);
      h *= result.scale_compensation;
      return 1.0 / result.scale_compensation;
    };
  }
  energy.assemble(h, weight, options.face_scale, b);
  QC_ASSIGN_OR_RETURN(Eigen::VectorXd x,
                      mi.solve(energy.matrix(), b, true, options.rounding, progress, compensate));
  result.corner_uv = corner_values(topo, cut, x);
  std::vector<char> flipped;
  result.foldovers_before = count_foldovers(result.corner_uv, field.area, h, &flipped);
  result.foldovers_after = result.foldovers_before;
  Eigen::VectorXd best = x;
  for (int round = 0; round < options.repair_rounds && result.foldovers_after > 0; ++round) {
    QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.9));
    stiffen(topo, flipped, options.stiffening, weight);
    energy.assemble(h, weight, options.face_scale, b);
    QC_ASSIGN_OR_RETURN(x, mi.solve(energy.matrix(), b, false, options.rounding, progress));
    const auto uv = corner_values(topo, cut, x);
    std::vector<char> now;
    const int count = count_foldovers(uv, field.area, h, &now);
    ++result.repair_rounds;
    // Stiffen the faces flipped in any round so far.
    for (int f = 0; f < topo.num_faces; ++f) flipped[f] = now[f];
    if (count >= result.foldovers_after) break;  // stiffening stopped helping: more rounds rarely do
    const bool slowing = 4 * count > 3 * result.foldovers_after;  // less than a quarter removed
    result.foldovers_after = count;
    result.corner_uv = uv;
    best = x;
    // Measured on the benchmark models: the first round removes most of what stiffening can
    // (armadillo 43 -> 34, then 33, 37; anchor 8 -> 6, then 5); each round costs a factorization.
    if (slowing) break;
  }
  result.rounding = mi.stats();
  result.exact = make_exact(topo, cut, best, result.translations_off_integer);
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0));
  return result;
}

}  // namespace param

namespace {

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

StatusOr<ParamResult> run_param(const Mesh& tri, const std::vector<Vec3>& guide_dirs,
                                const std::vector<double>& guide_weights, const ParamOptions& options,
                                Progress* progress) {
  using namespace param;
  if (!(options.target_edge_length > 0)) {
    return Status(StatusCode::kInvalidArgument, "parameterize", "target_edge_length must be > 0");
  }
  ParamResult out;
  auto t0 = std::chrono::steady_clock::now();
  QC_ASSIGN_OR_RETURN(TriTopology topo, build_tri_topology(tri));
  MeshFieldOptions field_options;
  field_options.alignment = options.alignment;
  field_options.boundary_alignment = options.boundary_alignment;
  QC_ASSIGN_OR_RETURN(CrossField field,
                      solve_mesh_field(tri, topo, guide_dirs, guide_weights, field_options, progress));
  out.timings.push_back({"mesh_field", seconds_since(t0)});

  t0 = std::chrono::steady_clock::now();
  QC_ASSIGN_OR_RETURN(CutMesh cut, cut_to_disk(tri, topo, field, progress));
  out.timings.push_back({"cut", seconds_since(t0)});
  ParamCounts& counts = out.counts;
  for (int v = 0; v < topo.num_vertices; ++v) {
    if (field.index4[v] == 0) continue;
    out.singularities.push_back({v, field.index4[v]});
    (field.index4[v] > 0 ? counts.singularities_plus : counts.singularities_minus) += 1;
  }
  counts.cut_edges = cut.cut_edges;
  counts.wedges = cut.num_wedges;
  for (int e = 0; e < topo.num_edges; ++e) {
    if (!cut.edge_cut[e]) continue;
    const int h = topo.edge_halfedge[e];
    counts.cut_length += (tri.vertices[topo.to(h)] - tri.vertices[topo.from(h)]).norm();
  }

  SeamlessOptions seamless;
  seamless.edge_length = options.pure_quad ? 2 * options.target_edge_length : options.target_edge_length;
  seamless.repair_rounds = options.foldover_repair_rounds;
  seamless.stiffening = options.stiffening;
  seamless.rounding = options.rounding;
  counts.field_curl_unscaled = field_curl(tri, topo, field, {});
  counts.field_curl_scaled = counts.field_curl_unscaled;
  if (options.conformal) {
    t0 = std::chrono::steady_clock::now();
    QC_ASSIGN_OR_RETURN(ConformalScale scale, solve_conformal_scale(tri, topo, field, *options.conformal));
    counts.conformal_min_scale = scale.min_scale;
    counts.conformal_max_scale = scale.max_scale;
    counts.conformal_clamped_vertices = scale.clamped_vertices;
    counts.field_curl_scaled = scale.curl_scaled;
    seamless.face_scale = std::move(scale.face_scale);
    out.timings.push_back({"conformal_scale", seconds_since(t0)});
  }
  if (!options.face_scale.empty()) {
    if (options.face_scale.size() != tri.face_count()) {
      return Status(StatusCode::kInvalidArgument, "parameterize", "face_scale must have one entry per face");
    }
    if (seamless.face_scale.empty()) {
      seamless.face_scale = options.face_scale;
    } else {
      for (std::size_t f = 0; f < tri.face_count(); ++f) seamless.face_scale[f] *= options.face_scale[f];
    }
  }
  t0 = std::chrono::steady_clock::now();
  QC_ASSIGN_OR_RETURN(SeamlessResult param, solve_seamless(tri, topo, field, cut, seamless, progress));
  out.timings.push_back({"parameterize", seconds_since(t0)});
  out.corner_uv = param.corner_uv;
  counts.integer_variables = param.rounding.integer_variables;
  counts.rounded_integers = param.rounding.rounded;
  counts.rounding_solves = param.rounding.solves;
  counts.rounding_batches = param.rounding.batches;
  counts.max_rounding_offset = param.rounding.max_rounding_offset;
  counts.inconsistent_constraints = param.rounding.inconsistent_constraints;
  counts.foldovers_before = param.foldovers_before;
  counts.foldovers_after = param.foldovers_after;
  counts.repair_rounds = param.repair_rounds;
  if (param.translations_off_integer > 0) {
    out.warnings.push_back(std::to_string(param.translations_off_integer) +
                           " seam translations were not integer after rounding");
  }
  if (param.rounding.inconsistent_constraints > 0) {
    out.warnings.push_back(std::to_string(param.rounding.inconsistent_constraints) +
                           " contradictory parameterization constraints were ignored");
  }
  if (param.foldovers_after > 0) {
    out.warnings.push_back(std::to_string(param.foldovers_after) +
                           " flipped or degenerate parameter triangles remain after repair");
  }

  t0 = std::chrono::steady_clock::now();
  ExtractStats stats;
  QC_ASSIGN_OR_RETURN(Mesh quads, extract_quads(tri, topo, param.exact, &stats, progress));
  counts.grid_vertices = stats.grid_vertices;
  counts.traces_failed = stats.traces_failed;
  counts.faces_dropped = stats.faces_dropped;
  counts.digons_removed = stats.digons_removed;
  counts.cycles_split = stats.cycles_split;
  for (std::size_t f = 0; f < quads.face_count(); ++f) {
    (quads.face_size(f) == 4 ? counts.quads : counts.non_quads) += 1;
  }
  if (quads.face_count() == 0) {
    return Status(StatusCode::kDegenerateInput, "extract_quads",
                  "no quads extracted: target edge length too large for the mesh?");
  }
  if (stats.traces_failed > 0) {
    out.warnings.push_back(std::to_string(stats.traces_failed) + " iso-line traces failed");
  }
  out.quads = options.pure_quad ? split_into_quads(quads) : std::move(quads);
  out.triangles = triangulate_polygons(out.quads);
  out.timings.push_back({"extract_quads", seconds_since(t0)});
  return out;
}

}  // namespace

void export_counts(const ParamCounts& c, std::map<std::string, double>& out) {
  const std::pair<const char*, double> rows[] = {
      {"singularities_plus", c.singularities_plus}, {"singularities_minus", c.singularities_minus},
      {"cut_edges", c.cut_edges}, {"cut_length", c.cut_length}, {"wedges", c.wedges},
      {"integer_variables", c.integer_variables}, {"rounded_integers", c.rounded_integers},
      {"rounding_solves", c.rounding_solves}, {"rounding_batches", c.rounding_batches},
      {"max_rounding_offset", c.max_rounding_offset}, {"inconsistent_constraints", c.inconsistent_constraints},
      {"foldovers_before", c.foldovers_before}, {"foldovers_after", c.foldovers_after},
      {"repair_rounds", c.repair_rounds}, {"grid_vertices", c.grid_vertices},
      {"traces_failed", c.traces_failed}, {"faces_dropped", c.faces_dropped},
      {"digons_removed", c.digons_removed}, {"cycles_split", c.cycles_split}, {"quads", c.quads},
      {"non_quads", c.non_quads}, {"conformal_min_scale", c.conformal_min_scale},
      {"conformal_max_scale", c.conformal_max_scale}, {"conformal_clamped_vertices", c.conformal_clamped_vertices},
      {"field_curl_unscaled", c.field_curl_unscaled}, {"field_curl_scaled", c.field_curl_scaled}};
  for (const auto& [name, value] : rows) out[std::string("param_") + name] = value;
}

StatusOr<ParamResult> parameterize_and_extract(const Mesh& tri, const std::vector<Vec3>& vertex_normals,
                                               const std::vector<Vec3>& guide_dirs,
                                               const std::vector<double>& guide_weights,
                                               const ParamOptions& options, Progress* progress) {
  (void)vertex_normals;
  try {
    return run_param(tri, guide_dirs, guide_weights, options, progress);
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, "parameterize", "out of memory");
  } catch (const std::exception& e) {
    return Status(StatusCode::kInternal, "parameterize", std::string("exception: ") + e.what());
  }
}

}  // namespace quadcloud
