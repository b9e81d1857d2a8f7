#include "stages/cross_field.h"

#include <Eigen/Eigenvalues>
#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cmath>
#include <complex>
#include <exception>
#include <new>

#include "conjugate_gradient.h"
#include "parallel.h"
#include "stages/knn_graph.h"

namespace quadcloud {
namespace {

constexpr double kPi = 3.14159265358979323846;
using Complex = std::complex<double>;

double wrap_pi(double a) {
  a = std::fmod(a + kPi, 2 * kPi);
  if (a < 0) a += 2 * kPi;
  return a - kPi;
}

double ramp(double x, double lo, double hi) { return hi > lo ? std::clamp((x - lo) / (hi - lo), 0.0, 1.0) : (x >= hi ? 1.0 : 0.0); }

using ComplexMatrix = Eigen::SparseMatrix<Complex>;

// y = M^H x, one output per column of M (compressed). For a Hermitian matrix stored in full this is
// the product M x. Serial: each product takes about a millisecond, and with another job running
// on the other core, starting threads for it made the solves slower, not faster (measured).
void adjoint_times(const ComplexMatrix& m, const Eigen::VectorXcd& x, Eigen::VectorXcd& y) {
  y.resize(m.cols());
  const int* outer = m.outerIndexPtr();
  const int* inner = m.innerIndexPtr();
  // As interleaved doubles: through std::complex this loop ran 5x slower (g++ 12 -O3).
  const double* value = reinterpret_cast<const double*>(m.valuePtr());
  const double* in = reinterpret_cast<const double*>(x.data());
  double* out = reinterpret_cast<double*>(y.data());
  for (Eigen::Index c = 0; c < m.cols(); ++c) {
    double re = 0, im = 0;
    for (int k = outer[c]; k < outer[c + 1]; ++k) {
      const double vr = value[2 * k], vi = value[2 * k + 1];
      const double xr = in[2 * inner[k]], xi = in[2 * inner[k] + 1];
      re += vr * xr + vi * xi;
      im += vr * xi - vi * xr;
    }
    out[2 * c] = re;
    out[2 * c + 1] = im;
  }
}

// Greedy aggregation over the graph: each active point (var >= 0) not yet taken, in index order,
// becomes a seed and takes its untaken active neighbours. Per point: its aggregate (the seed's
// position in `seeds`, -1 inactive) and the graph entry seed -> point that took it (-1 for a seed).
struct NeighbourAggregates {
  std::vector<int32_t> seeds, aggregate, via;
};

NeighbourAggregates aggregate_neighbours(const KnnGraph& graph, const std::vector<int32_t>& var) {
  const std::size_t n = var.size();
  NeighbourAggregates a;
  a.aggregate.assign(n, -1);
  a.via.assign(n, -1);
  for (std::size_t i = 0; i < n; ++i) {
    if (var[i] < 0 || a.aggregate[i] >= 0) continue;
    const int32_t c = static_cast<int32_t>(a.seeds.size());
    a.seeds.push_back(static_cast<int32_t>(i));
    a.aggregate[i] = c;
    for (int32_t e = graph.offsets[i]; e < graph.offsets[i + 1]; ++e) {
      const int32_t j = graph.neighbors[e];
      if (var[j] < 0 || a.aggregate[j] >= 0) continue;
      a.aggregate[j] = c;
      a.via[j] = e;
    }
  }
  return a;
}

// Conjugate gradients on the field system A = L + eps I (Hermitian positive definite),
// preconditioned by a two-level cycle: a Jacobi step, an exact solve on aggregates of graph
// neighbours (a coarse system about a sixth the size, P^H A P with P carrying each aggregate's
// field to its members by parallel transport), a Jacobi step. The coarse level takes the smooth
// modes Jacobi cannot reach, so the iteration count stays small as eps -> 0 and with the size
// (measured: 15-21 iterations per solve to 1e-8 on 12k-30k unknowns); the result is the direct
// solve's to the tolerance.
class TwoLevelSolver {
 public:
  static constexpr double kJacobiDamping = 2.0 / 3.0;

  // `a_lower`: the lower triangle; `var`: point -> unknown (-1 inactive); `transport`: per graph
  // entry (i -> j), rho_ij.
  bool compute(const ComplexMatrix& a_lower, const KnnGraph& graph, const std::vector<int32_t>& var,
               const std::vector<double>& transport) {
    const Eigen::Index m = a_lower.rows();
    a_ = a_lower.selfadjointView<Eigen::Lower>();
    a_.makeCompressed();
    damped_inv_diag_.resize(m);
    for (Eigen::Index i = 0; i < m; ++i) damped_inv_diag_[i] = kJacobiDamping / a_lower.coeff(i, i).real();
    // Aggregates of graph neighbours; P carries the seed's field to each member: z_j = e^{4 i rho_ij}
    // z_i for a field parallel along the edge i -> j.
    const NeighbourAggregates groups = aggregate_neighbours(graph, var);
    const int32_t nc = static_cast<int32_t>(groups.seeds.size());
    aggregate_.assign(m, -1);
    coefficient_.resize(m);
    for (std::size_t i = 0; i < var.size(); ++i) {
      if (var[i] < 0) continue;
      aggregate_[var[i]] = groups.aggregate[i];
      coefficient_[var[i]] = groups.via[i] < 0 ? Complex(1, 0) : std::polar(1.0, 4 * transport[groups.via[i]]);
    }
    std::vector<Eigen::Triplet<Complex>> trip;
    trip.reserve(m);
    for (Eigen::Index i = 0; i < m; ++i) trip.emplace_back(i, aggregate_[i], coefficient_[i]);
    p_.resize(m, nc);
    p_.setFromTriplets(trip.begin(), trip.end());
    const ComplexMatrix ap = a_ * p_;
    ap_adjoint_ = ap.adjoint();
    const ComplexMatrix coarse = ComplexMatrix(p_.adjoint()) * ap;
    coarse_.compute(coarse);
    return coarse_.info() == Eigen::Success;
  }

  // Solves A x = b from the start `x` to the relative residual `tolerance`; false if it did not.
  bool solve(const Eigen::VectorXcd& b, double tolerance, int max_iterations, Eigen::VectorXcd& x) {
    return conjugate_gradient(
        [this](const Eigen::VectorXcd& v, Eigen::VectorXcd& out) { adjoint_times(a_, v, out); },
        [this](const Eigen::VectorXcd& r, Eigen::VectorXcd& out) { precondition(r, out); }, b, tolerance,
        max_iterations, x);
  }

  // `iterations` inverse iterations toward the smoothest field on the coarse level alone, from z
  // restricted (each aggregate's mean, transported); returns the result carried to all unknowns.
  Eigen::VectorXcd coarse_inverse_iteration(const Eigen::VectorXcd& z, int iterations) {
    Eigen::VectorXcd size = Eigen::VectorXcd::Zero(p_.cols());
    for (int32_t c : aggregate_) size[c] += 1.0;
    Eigen::VectorXcd y;
    adjoint_times(p_, z, y);
    y = y.cwiseQuotient(size);
    for (int it = 0; it < iterations; ++it) {
      y = coarse_.solve(size.cwiseProduct(y));
      const double norm = y.norm();
      if (!(norm > 0)) break;
      y /= norm;
    }
    Eigen::VectorXcd out(p_.rows());
    for (Eigen::Index i = 0; i < out.size(); ++i) out[i] = coefficient_[i] * y[aggregate_[i]];
    return out;
  }

 private:
  // One symmetric two-level cycle from zero for the residual r: x = M^-1 r. The residual after
  // the coarse correction comes from A P (a third of A's entries) instead of a product with A.
  void precondition(const Eigen::VectorXcd& r, Eigen::VectorXcd& x) {
    x = damped_inv_diag_.cwiseProduct(r);
    adjoint_times(a_, x, ax_);
    residual_ = r - ax_;
    adjoint_times(p_, residual_, coarse_rhs_);
    coarse_x_ = coarse_.solve(coarse_rhs_);
    for (Eigen::Index i = 0; i < x.size(); ++i) x[i] += coefficient_[i] * coarse_x_[aggregate_[i]];
    adjoint_times(ap_adjoint_, coarse_x_, ax_);
    residual_ -= ax_;
    x += damped_inv_diag_.cwiseProduct(residual_);
  }

  ComplexMatrix a_;            // both triangles
  ComplexMatrix p_;            // m x coarse: the prolongation, one entry per row
  ComplexMatrix ap_adjoint_;   // (A P)^H, coarse x m
  std::vector<int32_t> aggregate_;   // unknown -> its aggregate (P's column)
  std::vector<Complex> coefficient_; // unknown -> its entry of P
  Eigen::VectorXcd damped_inv_diag_;
  Eigen::SimplicialLDLT<ComplexMatrix, Eigen::Lower> coarse_;
  Eigen::VectorXcd ax_, residual_, coarse_rhs_, coarse_x_;  // the preconditioner's work vectors
};

// (L + eps I)^-1 for the field: a sparse LDLT up to `max_factored` unknowns, the two-level iteration
// above (measured, the 20k working points of a 100k sphere at 10k quads: Eigen's complex LDLT 0.5-0.8
// s for its 1.49M-entry factor), with the LDLT as its fallback.
class FieldSystem {
 public:
  static constexpr double kTolerance = 1e-8;
  static constexpr int kMaxIterations = 300;

  Status compute(const ComplexMatrix& a, const KnnGraph& graph, const std::vector<int32_t>& var,
                 const std::vector<double>& transport, int32_t max_factored) {
    a_ = &a;
    if (a.rows() > max_factored && two_level_.compute(a, graph, var, transport)) {
      iterative_ = true;
      return Status::ok();
    }
    return factorize();
  }
  // A^-1 b, the iteration starting from b scaled by its Rayleigh quotient (exact for an eigenvector:
  // the inverse iterations converge toward one).
  StatusOr<Eigen::VectorXcd> solve(const Eigen::VectorXcd& b) {
    if (iterative_) {
      const double bab = b.dot(a_->selfadjointView<Eigen::Lower>() * b).real();
      Eigen::VectorXcd x = bab > 0 ? Eigen::VectorXcd(b * (b.squaredNorm() / bab)) : Eigen::VectorXcd::Zero(b.size());
      if (two_level_.solve(b, kTolerance, kMaxIterations, x)) return x;
      iterative_ = false;
      QC_RETURN_IF_ERROR(factorize());
    }
    return Eigen::VectorXcd(ldlt_.solve(b));
  }
  bool iterative() const { return iterative_; }
  Eigen::VectorXcd coarse_inverse_iteration(const Eigen::VectorXcd& z, int iterations) {
    return two_level_.coarse_inverse_iteration(z, iterations);
  }

 private:
  Status factorize() {
    ldlt_.compute(*a_);
    if (ldlt_.info() != Eigen::Success) {
      return Status(StatusCode::kDegenerateInput, "cross_field", "factorization of the field system failed");
    }
    return Status::ok();
  }

  const ComplexMatrix* a_ = nullptr;
  bool iterative_ = false;
  TwoLevelSolver two_level_;
  Eigen::SimplicialLDLT<ComplexMatrix, Eigen::Lower> ldlt_;
};

// The power-vector system (L + eps I) z = q on the unknowns `var` (FieldSystem: a sparse LDLT or the
// two-level iteration), solved `options.solves` times in a row (or by inverse iteration when nothing
// is salient).
StatusOr<Eigen::VectorXcd> solve_direct(const std::vector<Vec3>& points, const std::vector<Vec3>& normals,
                                        const KnnGraph& graph, const CrossFieldOptions& options,
                                        const std::vector<int32_t>& var, int32_t m, const std::vector<double>& transport,
                                        Eigen::VectorXcd q, double weight_sum, bool* used_fallback,
                                        Progress* progress) {
  const std::size_t n = points.size();
  // L + eps I, with L_ij = -r_ij, r_ij = e^{4 i rho_ij}, rho_ij taking frame j to frame i.
  std::vector<Eigen::Triplet<Complex>> triplets;
  triplets.reserve(graph.neighbors.size() + m);
  const double mean_degree = m > 0 ? static_cast<double>(graph.neighbors.size()) / m : 1.0;
  for (std::size_t i = 0; i < n; ++i) {
    if (var[i] < 0) continue;
    double degree = 0;
    for (int32_t e = graph.offsets[i]; e < graph.offsets[i + 1]; ++e) {
      const int32_t j = graph.neighbors[e];
      if (var[j] < 0) continue;
      degree += 1;
      // transport[e] takes frame i to frame j; row i needs frame j to frame i: -transport[e].
      if (j < static_cast<int32_t>(i)) triplets.emplace_back(var[i], var[j], -std::polar(1.0, -4 * transport[e]));
    }
    triplets.emplace_back(var[i], var[i], Complex(degree + options.regularization * mean_degree, 0));
  }
  Eigen::SparseMatrix<Complex> a(m, m);
  a.setFromTriplets(triplets.begin(), triplets.end());
  triplets.clear();
  triplets.shrink_to_fit();
  QC_RETURN_IF_ERROR(check_progress(progress, "cross_field", 0.2));
  Eigen::VectorXcd z;
  try {
    FieldSystem solver;
    QC_RETURN_IF_ERROR(solver.compute(a, graph, var, transport, options.max_factored_unknowns));
    QC_RETURN_IF_ERROR(check_progress(progress, "cross_field", 0.7));
    if (weight_sum < 1e-3 * std::max<int32_t>(m, 1)) {
      // Nothing salient: the smoothest field by inverse iteration from the cloud's main axis.
      *used_fallback = true;
      Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
      Vec3 mean = Vec3::Zero();
      for (const Vec3& p : points) mean += p;
      mean /= std::max<std::size_t>(n, 1);
      for (const Vec3& p : points) cov += (p - mean) * (p - mean).transpose();
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
      const Vec3 axis = eig.eigenvectors().col(2);
      for (std::size_t i = 0; i < n; ++i) {
        if (var[i] < 0) continue;
        const Vec3 t1 = tangent_basis(normals[i]);
        const Vec3 t2 = normals[i].cross(t1);
        const Complex c(axis.dot(t1), axis.dot(t2));
        q[var[i]] += std::pow(c, 4) + Complex(1e-9, 0);
      }
      z = q;
      int fine_iterations = options.fallback_iterations;
      if (solver.iterative()) {
        // Most of the way on the coarse level (its smooth modes are the fine level's), then as
        // many fine iterations as the salient case takes.
        z = solver.coarse_inverse_iteration(z, options.fallback_iterations);
        fine_iterations = std::max(1, options.solves);
      }
      for (int it = 0; it < fine_iterations; ++it) {
        QC_ASSIGN_OR_RETURN(z, solver.solve(z));
        const double norm = z.norm();
        if (!(norm > 0)) break;
        z /= norm;
      }
      // Unit crosses: z <- A^-1 (z / |z|) pulls toward the field of unit crosses, which spreads the
      // singularities apart (measured, spheres of 10k-200k points at 5000 quads: angle RMS 5.5-12.2
      // -> 4.0-6.1 deg with 5 iterations).
      for (int it = 0; it < options.fallback_unit_iterations; ++it) {
        for (Complex& c : z) {
          const double len = std::abs(c);
          if (len > 0) c /= len;
        }
        QC_ASSIGN_OR_RETURN(z, solver.solve(z));
      }
    } else {
      // Each further solve damps the rough (noise) modes of the alignment data by another 1/lambda.
      QC_ASSIGN_OR_RETURN(z, solver.solve(q));
      for (int it = 1; it < options.solves; ++it) {
        QC_ASSIGN_OR_RETURN(z, solver.solve(z));
        const double norm = z.norm();
        if (!(norm > 0)) break;
        z /= norm;
      }
    }
  } catch (const std::bad_alloc&) {
    throw;  // out of memory: quadrangulate() reports it as kTooLarge
  } catch (const std::exception& e) {
    return Status(StatusCode::kInternal, "cross_field", std::string("field solve failed: ") + e.what());
  }
  return z;
}

// Large inputs: solve on a subset of the points (each picked point covers its graph neighbours, about
// one in six kept, recursively while still too large), carry the coarse field to every point from
// its nearest coarse point by parallel transport, then smooth it with a few averaging sweeps.
StatusOr<Eigen::VectorXcd> solve_on_coarse_points(const std::vector<Vec3>& points, const std::vector<Vec3>& normals,
                                                  const KnnGraph& graph,
                                                  const std::vector<PrincipalCurvature>& curvature,
                                                  const CrossFieldOptions& options, const std::vector<int32_t>& var,
                                                  int32_t m, const std::vector<double>& transport, int* levels,
                                                  bool* used_fallback, Progress* progress) {
  const std::size_t n = points.size();
  const std::vector<int32_t> picked = aggregate_neighbours(graph, var).seeds;
  std::vector<Vec3> cp(picked.size()), cn(picked.size());
  std::vector<PrincipalCurvature> cc(picked.size());
  for (std::size_t c = 0; c < picked.size(); ++c) {
    cp[c] = points[picked[c]];
    cn[c] = normals[picked[c]];
    cc[c] = curvature[picked[c]];
  }
  QC_ASSIGN_OR_RETURN(KnnIndex index, KnnIndex::build(cp));
  KnnGraphOptions graph_options;
  graph_options.normals_oriented = true;
  graph_options.min_component_points = 3;
  graph_options.min_component_fraction = 0;
  QC_ASSIGN_OR_RETURN(Neighborhoods nb, compute_neighborhoods(index, graph_options.k, progress));
  const std::vector<double> cs = local_spacing(nb, 6);
  QC_ASSIGN_OR_RETURN(KnnGraph coarse_graph, build_knn_graph(cp, nb, cn, cs, graph_options, progress));
  QC_ASSIGN_OR_RETURN(CrossField coarse, solve_cross_field(cp, cn, coarse_graph, cc, cs, options, progress));
  *levels += coarse.coarse_levels;
  *used_fallback = coarse.used_fallback;

  // Prolong: each point takes the field of its nearest coarse point, transported into its frame.
  Eigen::VectorXcd z = Eigen::VectorXcd::Zero(m);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    if (var[i] < 0) return;
    int32_t c = 0;
    double d2 = 0;
    if (index.knn(points[i], 1, &c, &d2) < 1) return;
    const double theta = coarse.angle[c] + transport_angle(cp[c], cn[c], points[i], normals[i]);
    z[var[i]] = std::polar(1.0, 4 * theta);
  });
  // Smooth: z_i <- z_i + sum_j r_ij z_j, normalized (r_ij takes frame j to frame i).
  Eigen::VectorXcd next(m);
  for (int sweep = 0; sweep < options.prolongation_sweeps; ++sweep) {
    QC_RETURN_IF_ERROR(check_progress(progress, "cross_field", 0.8));
    parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
      if (var[i] < 0) return;
      Complex sum = z[var[i]];
      for (int32_t e = graph.offsets[i]; e < graph.offsets[i + 1]; ++e) {
        const int32_t j = graph.neighbors[e];
        if (var[j] >= 0) sum += std::polar(1.0, -4 * transport[e]) * z[var[j]];
      }
      const double len = std::abs(sum);
      next[var[i]] = len > 0 ? sum / len : z[var[i]];
    });
    z.swap(next);
  }
  return z;
}

}  // namespace

double transport_angle(const Vec3& pa, const Vec3& na, const Vec3& pb, const Vec3& nb) {
  const Vec3 e = pb - pa;
  const Vec3 ta = tangent_basis(na), tb = tangent_basis(nb);
  const double alpha_a = std::atan2(e.dot(na.cross(ta)), e.dot(ta));
  const double alpha_b = std::atan2(e.dot(nb.cross(tb)), e.dot(tb));
  return wrap_pi(alpha_b - alpha_a);
}

StatusOr<CrossField> solve_cross_field(const std::vector<Vec3>& points, const std::vector<Vec3>& normals,
                                       const KnnGraph& graph, const std::vector<PrincipalCurvature>& curvature,
                                       const std::vector<double>& spacing, const CrossFieldOptions& options,
                                       Progress* progress) {
  const std::size_t n = points.size();
  if (normals.size() != n || curvature.size() != n || spacing.size() != n || graph.num_points() != n) {
    return Status(StatusCode::kInvalidArgument, "cross_field", "inputs differ in size");
  }
  QC_RETURN_IF_ERROR(check_progress(progress, "cross_field", 0.0));
  CrossField f;
  f.transport.resize(graph.neighbors.size());
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    for (int32_t e = graph.offsets[i]; e < graph.offsets[i + 1]; ++e) {
      const int32_t j = graph.neighbors[e];
      f.transport[e] = transport_angle(points[i], normals[i], points[j], normals[j]);
    }
  });
  // Unknowns: active points only.
  std::vector<int32_t> var(n, -1);
  int32_t m = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (graph.active(i) && graph.degree(i) > 0) var[i] = m++;
  }
  // Right-hand side: the principal directions as power vectors, weighted by saliency.
  Eigen::VectorXcd q = Eigen::VectorXcd::Zero(m);
  f.alignment_weight.assign(n, 0.0);
  double weight_sum = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (var[i] < 0) continue;
    const PrincipalCurvature& c = curvature[i];
    const double saliency = std::abs(c.kappa1 - c.kappa2) * spacing[i];
    const double w = ramp(c.anisotropy, options.min_anisotropy, options.full_anisotropy) *
                     ramp(c.coherence, options.min_coherence, options.full_coherence) *
                     std::min(1.0, saliency / std::max(options.min_saliency, 1e-12));
    f.alignment_weight[i] = w;
    weight_sum += w;
    const Vec3 t1 = tangent_basis(normals[i]);
    const Vec3 t2 = normals[i].cross(t1);
    const double phi = std::atan2(c.d1.dot(t2), c.d1.dot(t1));
    q[var[i]] = w * std::polar(1.0, 4 * phi);
  }
  Eigen::VectorXcd z;
  if (options.max_direct_unknowns > 0 && m > options.max_direct_unknowns) {
    f.coarse_levels = 1;
    QC_ASSIGN_OR_RETURN(z, solve_on_coarse_points(points, normals, graph, curvature, options, var, m, f.transport,
                                                  &f.coarse_levels, &f.used_fallback, progress));
  } else {
    QC_ASSIGN_OR_RETURN(z, solve_direct(points, normals, graph, options, var, m, f.transport, q, weight_sum,
                                        &f.used_fallback, progress));
  }
  if (!z.allFinite()) return Status(StatusCode::kDegenerateInput, "cross_field", "field solve gave non-finite values");
  QC_RETURN_IF_ERROR(check_progress(progress, "cross_field", 0.9));

  // Angles, representatives, matchings and the energy of the unit field.
  f.d1.resize(n);
  f.angle.assign(n, 0.0);
  for (std::size_t i = 0; i < n; ++i) {
    const Vec3 t1 = tangent_basis(normals[i]);
    const Vec3 t2 = normals[i].cross(t1);
    double theta = 0;
    if (var[i] >= 0 && std::abs(z[var[i]]) > 0) theta = std::arg(z[var[i]]) / 4;
    theta = std::fmod(theta, kPi / 2);
    if (theta < 0) theta += kPi / 2;
    f.angle[i] = theta;
    f.d1[i] = std::cos(theta) * t1 + std::sin(theta) * t2;
  }
  f.matching.assign(graph.neighbors.size(), 0);
  double energy = 0;
  for (std::size_t i = 0; i < n; ++i) {
    for (int32_t e = graph.offsets[i]; e < graph.offsets[i + 1]; ++e) {
      const int32_t j = graph.neighbors[e];
      const double diff = f.angle[i] + f.transport[e] - f.angle[j];
      const long k = std::lround(diff / (kPi / 2));
      f.matching[e] = static_cast<uint8_t>(((k % 4) + 4) % 4);
      const double residual = diff - k * (kPi / 2);
      energy += 2 * (1 - std::cos(4 * residual));
    }
  }
  f.energy = energy / 2;
  return f;
}

}  // namespace quadcloud
