#include "stages/surface_projection.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <utility>

#include "morton.h"
#include "parallel.h"

namespace quadcloud {
namespace {

constexpr const char* kStage = "surface_projection";
constexpr int64_t kBlock = 8192;  // points between progress checks

constexpr int kMaxNeighbours = 256;

// One fit-and-project step of x over the cloud points `nb` (squared distances `d2` from x); sets
// `radius` to the fit's radius and `normal` to its plane normal (oriented by `cloud_normals` if any).
// `at` holds the positions of the `nb` (from the search, which has just read them).
Vec3 project_once(const Vec3& x, const Vec3* at, const std::vector<Vec3>& cloud_normals, const int32_t* nb,
                  const double* d2, int count, bool quadric, double& radius, Vec3& normal) {
  const double h2 = std::max(d2[count - 1], 1e-300);
  radius = std::sqrt(h2);
  double wsum = 0;
  Vec3 centre = Vec3::Zero();
  double w[kMaxNeighbours];
  for (int j = 0; j < count; ++j) {
    w[j] = std::exp(-2.0 * d2[j] / h2);
    wsum += w[j];
    centre += w[j] * at[j];
  }
  centre /= wsum;
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (int j = 0; j < count; ++j) {
    const Vec3 d = at[j] - centre;
    cov += w[j] * d * d.transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
  eig.computeDirect(cov);
  Vec3 n = eig.eigenvectors().col(0).normalized();
  if (!cloud_normals.empty()) {
    Vec3 along = Vec3::Zero();
    for (int j = 0; j < count; ++j) along += w[j] * cloud_normals[nb[j]];
    if (along.dot(n) < 0) n = -n;
  }
  normal = n;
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
    const Vec3 d = (at[j] - centre) / radius;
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

// The fit neighbourhood of x: the k nearest, or those within options.radius (at least k, at most
// kMaxNeighbours); with a reference normal `ref` (non-zero) only points whose normal is within
// `min_cos` of it. Returns the count; nb, d2 and at (their positions) have room for kMaxNeighbours.
//
// `previous` holds the candidates of the point's previous round (its `want` nearest before the
// filter, from a nearby x): any `want` cloud points within some distance of x bound the search for
// its `want` nearest, so a search bounded by the farthest of them that finds `want` finds exactly
// the unbounded search's (the same points, the same ties: KnnIndex::knn_within); it visits fewer
// tree cells. Else (fewer found) the search below runs as without it. `previous` is then updated.
struct Candidates {
  Vec3 at[kMaxNeighbours];  // their positions, nearest first
  int count = 0;
};

int neighbourhood(const KnnIndex& index, const std::vector<Vec3>& cloud_normals, const Vec3& x, const Vec3& ref,
                  double min_cos, const SurfaceProjectionOptions& options, int k, Candidates& previous, int32_t* nb,
                  double* d2, Vec3* at) {
  const bool filter = !cloud_normals.empty() && ref.squaredNorm() > 0;
  const int want = options.radius > 0 || filter ? std::max(k, std::min(options.max_k, kMaxNeighbours)) : k;
  const double r2 = options.radius > 0 ? options.radius * options.radius : 0;
  auto remember = [&](int count) {
    std::copy(at, at + count, previous.at);
    previous.count = count;
  };
  // Keep the candidates in place, nearest first: past the radius only while fewer than k are kept.
  // Returns the count kept and whether the loop stopped at a point (else it ran out of candidates).
  auto select = [&](int count, bool& stopped) {
    int kept = 0;
    stopped = false;
    for (int j = 0; j < count; ++j) {
      if (filter && cloud_normals[nb[j]].dot(ref) < min_cos) continue;
      if (kept >= k && (options.radius <= 0 || d2[j] > r2)) {
        stopped = true;
        break;
      }
      nb[kept] = nb[j];
      d2[kept] = d2[j];
      at[kept] = at[j];
      ++kept;
    }
    return kept;
  };
  bool stopped = false;
  if (previous.count >= want) {
    double bound2 = 0;
    for (int j = 0; j < want; ++j) bound2 = std::max(bound2, (previous.at[j] - x).squaredNorm());
    // Rounding: a bound a little past the farthest changes nothing (the count decides).
    const double bound = std::sqrt(bound2) * (1 + 1e-9);
    // With a fit radius: when the bound is inside it, the `want` nearest found are also the `want`
    // nearest within the radius, which the search below would take alone.
    if (bound > 0 && (options.radius <= 0 || bound < options.radius)) {
      const int count = index.knn_within(x, want, bound, nb, d2, at);
      if (count == want) {
        remember(count);
        return select(count, stopped);
      }
    }
  }
  if (options.radius > 0) {
    // The `want` nearest within the radius first (a bounded search, much cheaper when most of them
    // lie beyond it). It decides alone unless it ran out of candidates with fewer than k kept: then
    // the fit reaches past the radius, over the `want` nearest as below. Same result either way.
    const int count = index.knn_within(x, want, options.radius, nb, d2, at);
    remember(count);
    const int kept = select(count, stopped);
    if (stopped || count == want || kept >= k) return kept;
  }
  const int count = index.knn(x, want, nb, d2, at);
  remember(count);
  return select(count, stopped);
}

// Below this many points the queries go in the order given.
constexpr std::size_t kSpatialOrderMin = 1024;

}  // namespace

StatusOr<SurfaceFrames> project_to_surface_frames(const KnnIndex& index, const std::vector<Vec3>& cloud_normals,
                                                  const std::vector<Vec3>& points,
                                                  const std::vector<Vec3>& point_normals,
                                                  const SurfaceProjectionOptions& options, Progress* progress) {
  if (options.k < 3 || options.k > kMaxNeighbours || options.max_k > kMaxNeighbours || options.iterations < 1 ||
      !(options.radius >= 0)) {
    return Status(StatusCode::kInvalidArgument, kStage, "need 3 <= k <= max_k <= 256, radius >= 0, iterations >= 1");
  }
  if (index.size() < 3) return Status(StatusCode::kInvalidArgument, kStage, "fewer than 3 cloud points");
  if (!cloud_normals.empty() && cloud_normals.size() != index.size()) {
    return Status(StatusCode::kInvalidArgument, kStage, "cloud_normals must be empty or one per cloud point");
  }
  if (!point_normals.empty() && point_normals.size() != points.size()) {
    return Status(StatusCode::kInvalidArgument, kStage, "point_normals must be empty or one per point");
  }
  const double min_cos = std::cos(options.max_normal_angle_deg * 3.14159265358979323846 / 180);
  for (const Vec3& p : points) {
    if (!p.allFinite()) return Status(StatusCode::kInvalidArgument, kStage, "non-finite point");
  }
  const int k = static_cast<int>(std::min<std::size_t>(options.k, index.size()));
  SurfaceFrames result;
  result.positions.resize(points.size());
  result.normals.resize(points.size());
  const auto n = static_cast<int64_t>(points.size());
  // The points in spatial order: one query after the other finds the tree's cells in the cache
  // (mesh vertices come in the extraction's order). Each point's result is its own, so the order
  // changes nothing but the time.
  const std::vector<int32_t> order = points.size() < kSpatialOrderMin ? std::vector<int32_t>() : spatial_order(points);
  for (int64_t block = 0; block < n; block += kBlock) {
    QC_RETURN_IF_ERROR(check_progress(progress, kStage, static_cast<double>(block) / std::max<int64_t>(n, 1)));
    const int64_t end = std::min(n, block + kBlock);
    parallel_for(end - block, [&](int64_t offset) {
      const int64_t i = order.empty() ? block + offset : order[block + offset];
      int32_t nb[kMaxNeighbours];
      double d2[kMaxNeighbours];
      Vec3 at[kMaxNeighbours];
      Candidates previous;  // this point's, from its previous round
      Vec3 x = points[i];
      Vec3 normal = Vec3::UnitZ();
      for (int it = 0; it < options.iterations; ++it) {
        const Vec3 ref = point_normals.empty() ? Vec3::Zero() : point_normals[i];
        const int count = neighbourhood(index, cloud_normals, x, ref, min_cos, options, k, previous, nb, d2, at);
        if (count < 3) break;
        double radius = 0;
        const Vec3 next = project_once(x, at, cloud_normals, nb, d2, count, options.quadric, radius, normal);
        const double moved = (next - x).norm();
        x = next;
        if (moved < 1e-7 * radius) break;
      }
      result.positions[i] = x;
      result.normals[i] = normal;
    }, 64);
  }
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0));
  return result;
}

StatusOr<std::vector<Vec3>> project_to_surface(const KnnIndex& index, const std::vector<Vec3>& points,
                                               const SurfaceProjectionOptions& options, Progress* progress) {
  QC_ASSIGN_OR_RETURN(SurfaceFrames frames, project_to_surface_frames(index, {}, points, {}, options, progress));
  return std::move(frames.positions);
}

}  // namespace quadcloud
