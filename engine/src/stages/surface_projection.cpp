#include "stages/surface_projection.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>

#include "parallel.h"

namespace quadcloud {
namespace {

constexpr const char* kStage = "surface_projection";
constexpr int64_t kBlock = 8192;  // points between progress checks

// One fit-and-project step of x over the cloud points `nb` (squared distances `d2` from x).
Vec3 project_once(const Vec3& x, const std::vector<Vec3>& cloud, const int32_t* nb, const double* d2, int count,
                  bool quadric, double& radius) {
  const double h2 = std::max(d2[count - 1], 1e-300);
  radius = std::sqrt(h2);
  double wsum = 0;
  Vec3 centre = Vec3::Zero();
  double w[256];
  for (int j = 0; j < count; ++j) {
    w[j] = std::exp(-2.0 * d2[j] / h2);
    wsum += w[j];
    centre += w[j] * cloud[nb[j]];
  }
  centre /= wsum;
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (int j = 0; j < count; ++j) {
    const Vec3 d = cloud[nb[j]] - centre;
    cov += w[j] * d * d.transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
  eig.computeDirect(cov);
  const Vec3 n = eig.eigenvectors().col(0).normalized();
  const Vec3 e1 = n.unitOrthogonal();
  const Vec3 e2 = n.cross(e1);
  const Vec3 rel = x - centre;
  const double u0 = rel.dot(e1) / radius, v0 = rel.dot(e2) / radius;
  Vec3 on_plane = centre + rel - rel.dot(n) * n;
  if (!quadric || count < 6 || u0 * u0 + v0 * v0 > 1.0) return on_plane;
  // Weighted least squares for z = c0 + c1 u + c2 v + c3 u^2 + c4 uv + c5 v^2 (u, v, z in units of radius).
  Eigen::Matrix<double, 6, 6> ata = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> atb = Eigen::Matrix<double, 6, 1>::Zero();
  for (int j = 0; j < count; ++j) {
    const Vec3 d = (cloud[nb[j]] - centre) / radius;
    const double u = d.dot(e1), v = d.dot(e2), z = d.dot(n);
    Eigen::Matrix<double, 6, 1> row;
    row << 1, u, v, u * u, u * v, v * v;
    ata += w[j] * row * row.transpose();
    atb += w[j] * z * row;
  }
  ata.diagonal().array() += 1e-9 * ata.trace();
  const Eigen::LDLT<Eigen::Matrix<double, 6, 6>> ldlt(ata);
  if (ldlt.info() != Eigen::Success || !ldlt.isPositive()) return on_plane;
  const Eigen::Matrix<double, 6, 1> c = ldlt.solve(atb);
  if (!c.allFinite()) return on_plane;
  const double z = c[0] + c[1] * u0 + c[2] * v0 + c[3] * u0 * u0 + c[4] * u0 * v0 + c[5] * v0 * v0;
  return centre + radius * (u0 * e1 + v0 * e2 + z * n);
}

}  // namespace

StatusOr<std::vector<Vec3>> project_to_surface(const KnnIndex& index, const std::vector<Vec3>& points,
                                               const SurfaceProjectionOptions& options, Progress* progress) {
  if (options.k < 3 || options.k > 256 || options.iterations < 1) {
    return Status(StatusCode::kInvalidArgument, kStage, "need 3 <= k <= 256 and iterations >= 1");
  }
  if (index.size() < 3) return Status(StatusCode::kInvalidArgument, kStage, "fewer than 3 cloud points");
  for (const Vec3& p : points) {
    if (!p.allFinite()) return Status(StatusCode::kInvalidArgument, kStage, "non-finite point");
  }
  const std::vector<Vec3>& cloud = index.points();
  const int k = static_cast<int>(std::min<std::size_t>(options.k, index.size()));
  std::vector<Vec3> result(points.size());
  const auto n = static_cast<int64_t>(points.size());
  for (int64_t block = 0; block < n; block += kBlock) {
    QC_RETURN_IF_ERROR(check_progress(progress, kStage, static_cast<double>(block) / std::max<int64_t>(n, 1)));
    const int64_t end = std::min(n, block + kBlock);
    parallel_for(end - block, [&](int64_t offset) {
      const int64_t i = block + offset;
      int32_t nb[256];
      double d2[256];
      Vec3 x = points[i];
      for (int it = 0; it < options.iterations; ++it) {
        const int count = index.knn(x, k, nb, d2);
        double radius = 0;
        const Vec3 next = project_once(x, cloud, nb, d2, count, options.quadric, radius);
        const double moved = (next - x).norm();
        x = next;
        if (moved < 1e-7 * radius) break;
      }
      result[i] = x;
    }, 64);
  }
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0));
  return result;
}

}  // namespace quadcloud
