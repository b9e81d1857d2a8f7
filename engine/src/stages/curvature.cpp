#include "stages/curvature.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "parallel.h"

namespace quadcloud {
namespace {

// Symmetric 2x2 shape operator [[a, b], [b, c]] in the frame (t1, t2) of point i.
struct Shape2 {
  double a = 0, b = 0, c = 0;
};

Shape2 fit_shape(const std::vector<Vec3>& points, const std::vector<Vec3>& normals, const int32_t* row, int k,
                 std::size_t i, const Vec3& t1, const Vec3& t2, const CurvatureOptions& options) {
  const Vec3& ni = normals[i];
  struct Sample {
    double x, y, nx, ny, w;
  };
  Sample samples[64];
  int m = 0;
  double h2 = 0;
  for (int c = 0; c < k && row[c] >= 0 && m < 64; ++c) {
    const int32_t j = row[c];
    if (normals[j].dot(ni) < options.min_normal_dot) continue;
    const Vec3 dp = points[j] - points[i];
    const Vec3 dn = normals[j] - ni;
    samples[m++] = {dp.dot(t1), dp.dot(t2), dn.dot(t1), dn.dot(t2), 1.0};
    h2 = std::max(h2, dp.squaredNorm());
  }
  Shape2 s;
  if (m < 3 || h2 <= 0) return s;
  // Spatial weights: nearer neighbours count more.
  for (int q = 0; q < m; ++q) samples[q].w = std::exp(-(samples[q].x * samples[q].x + samples[q].y * samples[q].y) / h2);
  double base[64], res[64], sorted[64];  // on the stack: this runs once per point
  for (int q = 0; q < m; ++q) base[q] = samples[q].w;
  for (int it = 0; it <= options.irls_iterations; ++it) {
    Eigen::Matrix3d ata = Eigen::Matrix3d::Zero();
    Eigen::Vector3d atb = Eigen::Vector3d::Zero();
    for (int q = 0; q < m; ++q) {
      const Sample& p = samples[q];
      // Rows: [x y 0] . (a b c) = nx and [0 x y] . (a b c) = ny.
      const Eigen::Vector3d r1(p.x, p.y, 0), r2(0, p.x, p.y);
      ata += p.w * (r1 * r1.transpose() + r2 * r2.transpose());
      atb += p.w * (r1 * p.nx + r2 * p.ny);
    }
    ata.diagonal().array() += 1e-12 * (ata.trace() + 1e-30);
    const Eigen::Vector3d x = ata.ldlt().solve(atb);
    if (!x.allFinite()) return s;
    s = {x[0], x[1], x[2]};
    if (it == options.irls_iterations) break;
    // Cauchy weights on the residuals relative to their median.
    for (int q = 0; q < m; ++q) {
      const Sample& p = samples[q];
      res[q] = std::hypot(s.a * p.x + s.b * p.y - p.nx, s.b * p.x + s.c * p.y - p.ny);
    }
    std::copy(res, res + m, sorted);
    std::nth_element(sorted, sorted + m / 2, sorted + m);
    const double scale = 2.5 * std::max(sorted[m / 2], 1e-12);
    for (int q = 0; q < m; ++q) samples[q].w = base[q] / (1 + (res[q] / scale) * (res[q] / scale));
  }
  return s;
}

// Magnitude of the anisotropic (traceless) part of a tangent tensor: (kappa1 - kappa2) / 2.
double deviator(const Eigen::Matrix3d& tensor, const Vec3& n) {
  const Vec3 t1 = tangent_basis(n);
  const Vec3 t2 = n.cross(t1);
  const double a = t1.dot(tensor * t1), b = t1.dot(tensor * t2), c = t2.dot(tensor * t2);
  return std::hypot(0.5 * (a - c), b);
}

PrincipalCurvature decompose(const Eigen::Matrix3d& tensor, const Vec3& n) {
  // Eigen-decompose the tangential part of a symmetric 3x3 tensor in the frame of n.
  const Vec3 t1 = tangent_basis(n);
  const Vec3 t2 = n.cross(t1);
  const double a = t1.dot(tensor * t1), b = t1.dot(tensor * t2), c = t2.dot(tensor * t2);
  const double mean = 0.5 * (a + c);
  const double dev = std::hypot(0.5 * (a - c), b);
  PrincipalCurvature pc;
  pc.kappa1 = mean + dev;
  pc.kappa2 = mean - dev;
  const double phi = 0.5 * std::atan2(2 * b, a - c);
  pc.d1 = std::cos(phi) * t1 + std::sin(phi) * t2;
  pc.d2 = n.cross(pc.d1);
  const double denom = std::abs(pc.kappa1) + std::abs(pc.kappa2);
  pc.anisotropy = denom > 0 ? std::clamp((pc.kappa1 - pc.kappa2) / denom, 0.0, 1.0) : 0.0;
  return pc;
}

}  // namespace

Vec3 tangent_basis(const Vec3& n) {
  const Vec3 axis = std::abs(n.x()) < 0.6 ? Vec3::UnitX() : (std::abs(n.y()) < 0.6 ? Vec3::UnitY() : Vec3::UnitZ());
  return (axis - axis.dot(n) * n).normalized();
}

StatusOr<std::vector<PrincipalCurvature>> estimate_curvature(const std::vector<Vec3>& points, const Neighborhoods& nb,
                                                             const std::vector<Vec3>& normals,
                                                             const CurvatureOptions& options, Progress* progress) {
  const std::size_t n = points.size();
  if (normals.size() != n || nb.indices.size() != n * static_cast<std::size_t>(nb.k)) {
    return Status(StatusCode::kInvalidArgument, "curvature", "points, normals and neighbourhoods differ in size");
  }
  QC_RETURN_IF_ERROR(check_progress(progress, "curvature", 0.0));
  const int k = std::clamp(options.k, 3, std::max(nb.k, 3));
  // Fit per point, stored as a 3D tangent tensor so that neighbours can be averaged frame-free.
  std::vector<Eigen::Matrix3d> tensors(n);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    const Vec3 t1 = tangent_basis(normals[i]);
    const Vec3 t2 = normals[i].cross(t1);
    const Shape2 s = fit_shape(points, normals, nb.row(i), std::min(k, nb.k), i, t1, t2, options);
    tensors[i] = s.a * t1 * t1.transpose() + s.b * (t1 * t2.transpose() + t2 * t1.transpose()) + s.c * t2 * t2.transpose();
  });
  QC_RETURN_IF_ERROR(check_progress(progress, "curvature", 0.6));
  // Average with the neighbours' tensors, projected into this tangent plane, a few passes; the
  // magnitudes of the anisotropic parts are averaged alongside to measure coherence.
  std::vector<double> magnitude(n), next_magnitude(n);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) { magnitude[i] = deviator(tensors[i], normals[i]); });
  std::vector<Eigen::Matrix3d> next(n);
  const int kk = std::min(k, nb.k);
  for (int pass = 0; pass < options.smoothing_passes; ++pass) {
    QC_RETURN_IF_ERROR(check_progress(progress, "curvature", 0.6 + 0.1 * pass));
    parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
      Eigen::Matrix3d t = tensors[i];
      double mag = magnitude[i];
      double wsum = 1;
      const int32_t* row = nb.row(i);
      const double h2 = nb.sqdist[i * nb.k + kk - 1];
      for (int c = 0; c < kk && row[c] >= 0; ++c) {
        const int32_t j = row[c];
        if (normals[j].dot(normals[i]) < options.min_normal_dot) continue;
        const double w = h2 > 0 ? std::exp(-nb.sqdist[i * nb.k + c] / h2) : 1.0;
        t += w * tensors[j];
        mag += w * magnitude[j];
        wsum += w;
      }
      next_magnitude[i] = mag / wsum;
      const Eigen::Matrix3d proj = Eigen::Matrix3d::Identity() - normals[i] * normals[i].transpose();
      next[i] = proj * (t / wsum) * proj;
    });
    tensors.swap(next);
    magnitude.swap(next_magnitude);
  }
  std::vector<PrincipalCurvature> result(n);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    result[i] = decompose(tensors[i], normals[i]);
    const double dev = 0.5 * (result[i].kappa1 - result[i].kappa2);
    result[i].coherence = magnitude[i] > 0 ? std::clamp(dev / magnitude[i], 0.0, 1.0) : 0.0;
  });
  return result;
}

}  // namespace quadcloud
