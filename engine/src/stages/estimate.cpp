#include "stages/estimate.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <vector>

#include "morton.h"
#include "parallel.h"

namespace quadcloud {

PointsPca points_pca(const Vec3* pts, int k) {
  PointsPca pca;
  Vec3 c = Vec3::Zero();
  for (int j = 0; j < k; ++j) c += pts[j];
  c /= k;
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (int j = 0; j < k; ++j) cov += (pts[j] - c) * (pts[j] - c).transpose();
  pca.centre = c;
  pca.axes.computeDirect(cov);
  return pca;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

namespace {

// RMS residual of the quadric height fit over pts[0..k) and their RMS distance from the fit's axis.
void quadric_residual(const Vec3* pts, int k, double& residual, double& radius, double& kurtosis) {
  const PointsPca pca = points_pca(pts, k);
  const Vec3& c = pca.centre;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>& eig = pca.axes;
  const Vec3 n = eig.eigenvectors().col(0), e1 = eig.eigenvectors().col(2), e2 = eig.eigenvectors().col(1);
  radius = std::sqrt(std::max(0.0, eig.eigenvalues()(1) + eig.eigenvalues()(2)) / k);
  residual = 0;
  kurtosis = 3;
  if (!(radius > 0) || k <= 6) return;
  // z = a0 + a1 u + a2 v + a3 u^2 + a4 uv + a5 v^2, u, v, z in units of the radius.
  auto row = [&](const Vec3& p, double& z) {
    const Vec3 d = (p - c) / radius;
    const double u = d.dot(e1), v = d.dot(e2);
    z = d.dot(n);
    Eigen::Matrix<double, 6, 1> r;
    r << 1, u, v, u * u, u * v, v * v;
    return r;
  };
  Eigen::Matrix<double, 6, 6> ata = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> atz = Eigen::Matrix<double, 6, 1>::Zero();
  double z = 0;
  for (int j = 0; j < k; ++j) {
    const Eigen::Matrix<double, 6, 1> r = row(pts[j], z);
    ata += r * r.transpose();
    atz += r * z;
  }
  ata.diagonal().array() += 1e-12 * ata.trace();
  const Eigen::Matrix<double, 6, 1> a = ata.ldlt().solve(atz);
  if (!a.allFinite()) return;
  double ssr = 0, s4 = 0;
  for (int j = 0; j < k; ++j) {
    const Eigen::Matrix<double, 6, 1> r = row(pts[j], z);
    const double e = z - r.dot(a);
    ssr += e * e;
    s4 += e * e * e * e;
  }
  residual = radius * std::sqrt(ssr / (k - 6));
  if (ssr > 0) kurtosis = s4 * k / (ssr * ssr);
}

}  // namespace

double float32_resolution(const PointCloud& cloud) {
  if (cloud.positions.empty()) return 0;
  Vec3 largest = Vec3::Zero();
  for (const Vec3& p : cloud.positions) {
    for (int a = 0; a < 3; ++a) {
      if (static_cast<double>(static_cast<float>(p[a])) != p[a]) return 0;
      largest[a] = std::max(largest[a], std::abs(p[a]));
    }
  }
  double step = 0;
  for (int a = 0; a < 3; ++a) {
    const float x = static_cast<float>(largest[a]);
    step = std::max(step, static_cast<double>(std::nextafter(x, std::numeric_limits<float>::infinity()) - x));
  }
  return step;
}

Status check_geometry(const PointCloud& cloud) {
  if (cloud.size() < static_cast<std::size_t>(kMinPoints)) {
    return Status(StatusCode::kDegenerateInput, "input",
                  "need at least " + std::to_string(kMinPoints) + " distinct finite points, got " +
                      std::to_string(cloud.size()));
  }
  Vec3 mean = Vec3::Zero();
  for (const Vec3& p : cloud.positions) mean += p;
  mean /= static_cast<double>(cloud.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const Vec3& p : cloud.positions) cov += (p - mean) * (p - mean).transpose();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
  const Vec3 ev = eig.eigenvalues();  // ascending
  if (!(ev(2) > 0)) return Status(StatusCode::kDegenerateInput, "input", "all points are identical");
  if (ev(1) < 1e-12 * ev(2)) return Status(StatusCode::kDegenerateInput, "input", "the points are collinear");
  return Status::ok();
}


SamplingEstimate estimate_sampling(const KnnIndex& index) {
  const std::size_t n = index.size();
  const std::size_t stride = std::max<std::size_t>(1, n / kSamplingProbes);
  std::vector<double> spacing;
  for (std::size_t i = 0; i < n; i += stride) spacing.push_back(0.0);
  std::vector<char> near(spacing.size(), 0), paired(spacing.size(), 0);
  // The probes queried in their Morton order: one after the other they visit neighbouring tree
  // cells (in the input's order, a scanner's or a shuffled file's, they did not).
  std::vector<Vec3> probes(spacing.size());
  for (std::size_t j = 0; j < probes.size(); ++j) probes[j] = index.points()[j * stride];
  const std::vector<int32_t> order = spatial_order(probes);
  parallel_for(static_cast<int64_t>(spacing.size()), [&](int64_t q) {
    const int64_t j = order[q];
    int32_t idx[7];
    double d2[7];
    const int found = index.knn(probes[j], 7, idx, d2);
    if (found > 1 && d2[1] < kNearDuplicate * kNearDuplicate) near[j] = 1;
    double sum = 0;
    for (int m = 1; m < found; ++m) sum += std::sqrt(d2[m]);
    spacing[j] = found > 1 ? sum / (found - 1) : 0.0;
    if (found > 1 && std::sqrt(d2[1]) < kPairSpacings * spacing[j]) paired[j] = 1;
  });
  SamplingEstimate e;
  for (char c : near) e.near_duplicate_probes += c;
  for (char c : paired) e.paired_probes += c;
  e.probes = static_cast<int64_t>(spacing.size());
  e.spacing_median = median(spacing);
  // Area: each point's share is ~ its spacing squared. Points much farther from their neighbours
  // than the median are outliers (stray returns, speckle), not sparse surface: they own no area
  // (1% of scattered outliers otherwise inflated the area tenfold and cut the quads to a fifth).
  double sum_square = 0;
  std::size_t inliers = 0;
  for (double s : spacing) {
    if (s > kOutlierSpacings * e.spacing_median) continue;
    sum_square += s * s;
    ++inliers;
  }
  const double mean_square = inliers > 0 ? sum_square / static_cast<double>(inliers) : 0.0;
  e.area = kAreaPerSpacingSquared * mean_square * static_cast<double>(n) * static_cast<double>(inliers) /
           static_cast<double>(spacing.size());
  return e;
}


namespace {

// estimate_noise() at the scales of kNoiseScales over the points of `index`; `resolved` says whether
// one of them resolved the surface (residual <= `ratio` * radius).
NoiseEstimate noise_at_scales(const KnnIndex& index, double ratio, bool& resolved) {
  const std::size_t n = index.size();
  NoiseEstimate e;
  resolved = false;
  if (n < 7) return e;
  const std::size_t stride = std::max<std::size_t>(1, n / kNoiseProbes);
  const std::size_t probes = (n + stride - 1) / stride;
  std::vector<double> residual(probes), radius(probes), kurtosis(probes);
  // Scale by scale, the larger ones only while the smaller do not resolve the surface.
  for (int s = 0; s < kNoiseScaleCount; ++s) {
    e.scale = s;
    const int k = static_cast<int>(std::min<std::size_t>(kNoiseScales[s], n));
    // Fewer probes at the larger scales (a kNN query costs about k^2 there); medians of RMS
    // residuals over many points each vary little from probe to probe.
    const std::size_t used = std::min(probes, std::max<std::size_t>(200, kNoiseProbeNeighbours / k));
    const std::size_t step = probes / used;
    residual.assign(used, 0.0);
    radius.assign(used, 0.0);
    kurtosis.assign(used, 3.0);
    parallel_for(static_cast<int64_t>(used), [&](int64_t i) {
      const int64_t j = i * static_cast<int64_t>(step);
      int32_t idx[kNoiseMaxK];
      double d2[kNoiseMaxK];
      Vec3 pts[kNoiseMaxK];
      const int found = index.knn(index.points()[j * stride], k, idx, d2);
      for (int m = 0; m < found; ++m) pts[m] = index.points()[idx[m]];
      quadric_residual(pts, found, residual[i], radius[i], kurtosis[i]);
    });
    e.residual[s] = median(residual);
    e.radius[s] = median(radius);
    e.kurtosis = e.kurtosis_at[s] = median(kurtosis);
    resolved = e.residual[s] <= ratio * e.radius[s];
    if (resolved || k == static_cast<int>(n)) break;
  }
  e.sigma = e.residual[e.scale];
  // k points spread evenly over a disc have an RMS distance from its centre of R / sqrt(2).
  const double k = static_cast<double>(std::min<std::size_t>(kNoiseScales[e.scale], n));
  e.area_per_point = 2 * 3.14159265358979323846 * e.radius[e.scale] * e.radius[e.scale] / k;
  return e;
}

// The first scale whose residual is the shape's curvature entering the fit (kNoiseBentStep), 0 if none.
int bent_scale(const NoiseEstimate& e) {
  double step_before = 0;
  for (int s = 1; s < kNoiseScaleCount && e.radius[s] > 0; ++s) {
    if (!(e.residual[s - 1] > 0)) return 0;
    const double step = e.residual[s] / e.residual[s - 1];
    const bool faster = s == 1 ? e.residual[0] <= kNoiseBentFirstRatio * e.radius[0] : step > step_before;
    if (step > kNoiseBentStep && faster) return s;
    step_before = step;
  }
  return 0;
}

}  // namespace

bool kept_in_sample(std::size_t i, double fraction) {
  uint64_t x = static_cast<uint64_t>(i) + 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  x ^= x >> 31;
  return static_cast<double>(x >> 11) * 0x1.0p-53 < fraction;
}

NoiseEstimate estimate_noise(const KnnIndex& index) {
  bool resolved = false;
  NoiseEstimate e = noise_at_scales(index, kNoiseResolvedRatio, resolved);
  if (resolved) return e;
  if (const int bent = bent_scale(e); bent > 0) {
    // A sample's wider neighbourhoods would bend the more: the scale before the curvature stands.
    // The scale before holds some of it: a quadric's misfit of a tube grows as the radius^4 (its
    // square as ^8), so the step's excess, carried back, comes off in quadrature (a higher power would
    // take off less; at most kNoiseBentShare of the square).
    e.scale = bent - 1;
    const double r0 = e.residual[e.scale], r1 = e.residual[bent];
    const double grow = std::pow(e.radius[bent] / e.radius[e.scale], 8) - 1;
    const double bend = grow > 0 ? (r1 * r1 - r0 * r0) / grow : 0;
    e.sigma = std::sqrt(r0 * r0 - std::min(bend, kNoiseBentShare * r0 * r0));
    e.kurtosis = e.kurtosis_at[e.scale];
    const double k = static_cast<double>(std::min<std::size_t>(kNoiseScales[e.scale], index.size()));
    e.area_per_point = 2 * 3.14159265358979323846 * e.radius[e.scale] * e.radius[e.scale] / k;
    return e;
  }
  const NoiseEstimate whole = e;
  // Unresolved at the largest scale: under noise the k nearest points of a dense cloud lie within a
  // few sigmas (a blob, whose residual grows with its radius, not with the noise), so the same scales
  // run on a sample, its neighbourhoods wider by sqrt(kNoiseThinning) at each step. None resolving,
  // the scale of the smallest ratio is the estimate.
  const double n = static_cast<double>(index.size());
  double best_ratio = 0;
  NoiseEstimate best;
  for (double fraction = 1.0 / kNoiseThinning; !resolved && n * fraction >= kNoiseMinThinnedPoints;
       fraction /= kNoiseThinning) {
    std::vector<Vec3> points;
    for (std::size_t i = 0; i < index.size(); ++i) {
      if (kept_in_sample(i, fraction)) points.push_back(index.points()[i]);
    }
    const double kept = static_cast<double>(points.size()) / n;
    StatusOr<KnnIndex> sample = KnnIndex::build(std::move(points));
    if (!sample.is_ok()) break;  // not reached: the points are the index's, finite
    e = noise_at_scales(*sample, kNoiseSampleResolvedRatio, resolved);
    e.area_per_point *= kept;
    e.thinning = 1 / kept;
    for (int s = 0; s <= e.scale; ++s) {
      const double ratio = e.radius[s] > 0 ? e.residual[s] / e.radius[s] : 1e300;
      if (best_ratio == 0 || ratio < best_ratio) {
        best_ratio = ratio;
        best = e;
        best.scale = s;
        best.sigma = e.residual[s];
        best.area_per_point = 2 * 3.14159265358979323846 * e.radius[s] * e.radius[s] / kNoiseScales[s] * kept;
      }
    }
  }
  if (!resolved && best_ratio > 0) e = best;
  // The samples correct an underestimate (the blob reads less than the noise): a sample that does not
  // read clearly more noise than the whole cloud is no correction, and the whole cloud's estimate,
  // over twice the points, stands (sphere-noisy, 20k points: 0.0397 whole, 0.0393 from half of them).
  return e.sigma > kNoiseSampleGain * whole.sigma ? e : whole;
}

bool lies_on_two_sheets(const NoiseEstimate& noise, double spacing) {
  return noise.sigma > kNoiseSignificantSpacings * spacing && noise.kurtosis < kTwoSheetKurtosis;
}

std::string two_sheets_message(const NoiseEstimate& noise, double spacing, std::size_t points, double scale) {
  const double gap = 2 * noise.sigma;
  const double denser = std::max(2.0, (kTwoSheetSpacingsPerGap * spacing / gap) * (kTwoSheetSpacingsPerGap * spacing / gap));
  char text[512];
  std::snprintf(text, sizeof text,
                "the points lie on two sheets about %.3g apart (%.2g point spacings; fit residual kurtosis "
                "%.2g where noise gives about 3), closer than the sampling resolves: sample them about %.2g "
                "times as densely (about %lld points)",
                gap * scale, gap / spacing, noise.kurtosis, denser,
                static_cast<long long>(denser * static_cast<double>(points) / 100 + 1) * 100);
  return text;
}

}  // namespace quadcloud
