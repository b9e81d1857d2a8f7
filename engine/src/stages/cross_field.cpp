#include "stages/cross_field.h"

#include <Eigen/Eigenvalues>
#include <Eigen/Sparse>
#include <Eigen/SparseCholesky>
#include <algorithm>
#include <cmath>
#include <complex>
#include <exception>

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

// The power-vector system (L + eps I) z = q on the unknowns `var`, solved by one sparse LDLT
// factorization and `options.solves` back-substitutions (or inverse iteration when nothing is salient).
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
    Eigen::SimplicialLDLT<Eigen::SparseMatrix<Complex>, Eigen::Lower> solver;
    solver.compute(a);
    if (solver.info() != Eigen::Success) {
      return Status(StatusCode::kDegenerateInput, "cross_field", "factorization of the field system failed");
    }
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
      for (int it = 0; it < options.fallback_iterations; ++it) {
        z = solver.solve(z);
        const double norm = z.norm();
        if (!(norm > 0)) break;
        z /= norm;
      }
    } else {
      // Each further solve damps the rough (noise) modes of the alignment data by another 1/lambda.
      z = solver.solve(q);
      for (int it = 1; it < options.solves; ++it) {
        z = solver.solve(z);
        const double norm = z.norm();
        if (!(norm > 0)) break;
        z /= norm;
      }
    }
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
  std::vector<uint8_t> covered(n, 0);
  std::vector<int32_t> picked;
  for (std::size_t i = 0; i < n; ++i) {
    if (var[i] < 0 || covered[i]) continue;
    picked.push_back(static_cast<int32_t>(i));
    covered[i] = 1;
    for (int32_t e = graph.offsets[i]; e < graph.offsets[i + 1]; ++e) covered[graph.neighbors[e]] = 1;
  }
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
