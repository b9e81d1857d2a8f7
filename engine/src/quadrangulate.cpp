// quadrangulate(): the stages of ENGINE.md in order, each timed, each polled for cancellation.
#include "quadcloud/engine/quadrangulate.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cmath>
#include <atomic>
#include <exception>
#include <future>
#include <mutex>
#include <string>
#include <optional>

#include "quadcloud/engine/io.h"
#include "quadcloud/engine/metrics.h"
#include "metrics_reference.h"
#include "parallel.h"
#include "stages/clean_mesh.h"
#include "stages/extract_quads.h"
#include "stages/field_pipeline.h"
#include "stages/knn_graph.h"
#include "stages/mesh_field.h"
#include "stages/normals.h"
#include "stages/parameterize.h"
#include "stages/subsample.h"
#include "stages/surface_projection.h"
#include "stages/surrogate_mesh.h"
#include "stages/relax_quads.h"
#include "topology_guard.h"

namespace quadcloud {
namespace {

constexpr int kMinPoints = 10;
// A target edge shorter than this many point spacings aliases the grid (ENGINE.md pitfalls).
constexpr double kMinEdgeInSpacings = 3.0;
// A target edge shorter than this many noise sigmas follows the noise, not the surface. Measured on
// spheres, tori, a double torus and an open cylinder with Gaussian noise of 1-2 point spacings and on
// CGAL's noisy sphere: at 4 all came out with the right topology but with up to 20 flipped parameter
// triangles left, at 5 with at most 12 (at 6 none); 3 (no noise clamp) broke most of them apart.
constexpr double kMinEdgeInNoise = 5.0;
// A cloud is noisy when its noise estimate exceeds this many point spacings (clean models measure
// under 0.06, the raw merged bunny scans 0.24; Gaussian noise of 0.5 / 1 / 2 true spacings measures
// 0.43 / 0.72 / 1.15 spacings, the measured spacing growing with the noise). Then the working cloud is
// always thinned and projected onto fits of the full cloud over kNoiseFitRadius noise sigmas (at most
// kNoiseFitMaxNeighbours points), the surrogate fits over at least kSurrogateFitInNoise sigmas, the
// final vertices are projected onto fits over one target edge, and the surface area comes from the
// noise fit's in-plane neighbourhoods.
constexpr double kNoiseSignificantSpacings = 0.35;
constexpr double kNoiseFitRadius = 3.0;
constexpr int kNoiseFitMaxNeighbours = 128;
constexpr double kSurrogateFitInNoise = 4.5;
// A boundary loop of the quad mesh is a real boundary when most of its vertices lie within this
// many target edges of a boundary vertex of the surrogate.
constexpr double kBoundaryMatchInEdges = 1.0;
// Points closer than this (units of the bounding-box diagonal) are one point.
constexpr double kNearDuplicate = 1e-6;
// A point whose spacing exceeds this many median spacings is an outlier to the area estimate (a
// tenfold density fall-off in a scan is about 3 spacings).
constexpr double kOutlierSpacings = 6.0;
// The field stages work on points this fraction of the target edge length apart ...
constexpr double kWorkingSpacingPerEdge = 0.5;
// ... when the input is at least this much denser (in spacing); else on all points.
constexpr double kThinningDensityRatio = 1.5;
// Thin parts: a working point is thin when the full cloud has another side of the surface across
// it, closer than this many target edges (the working neighbourhoods reach about that far) ...
constexpr double kThinPartRadiusPerEdge = 1.0;
// ... and farther than this many point spacings along its normal;
constexpr double kThinPartMinOffsetInSpacings = 1.5;
// working points this close to a thin one are refit with it and give it its orientation.
constexpr double kThinPartMarginPerEdge = 1.0;
// Points probed for the sampling density.
constexpr std::size_t kSamplingProbes = 20000;
// The surrogate mesh is sampled at this fraction of the target edge length.
constexpr double kSurrogateSpacingPerEdge = 0.5;
// A streamed input's area is estimated from its reservoir when it has at least this many probes.
constexpr std::size_t kMinAreaProbes = 1000;
// Area per point of a uniform random sample, in units of its mean distance to 6 neighbours squared
// (2D Poisson process: E[mean d_1..6] = 1.733 / sqrt(pi rho)).
constexpr double kAreaPerSpacingSquared = 1.046;

using Clock = std::chrono::steady_clock;

// Progress for work on a second thread: it passes on only the start of each of its stages (the
// main thread's stages report the fractions, so that a display does not flicker between the two),
// and it is cancelled when the caller cancels or when the main thread gives up (StopOnExit).
class SideProgress : public Progress {
 public:
  explicit SideProgress(Progress* caller) : caller_(caller) {}
  void report(std::string_view stage, double fraction) override {
    if (caller_ == nullptr) return;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (stage == stage_) return;
      stage_.assign(stage);
    }
    caller_->report(stage, fraction);
  }
  bool cancelled() const override { return stop_.load() || (caller_ != nullptr && caller_->cancelled()); }
  class StopOnExit {
   public:
    explicit StopOnExit(SideProgress& p) : p_(p) {}
    ~StopOnExit() { p_.stop_.store(true); }
    StopOnExit(const StopOnExit&) = delete;
    StopOnExit& operator=(const StopOnExit&) = delete;

   private:
    SideProgress& p_;
  };

 private:
  Progress* caller_;
  std::mutex mutex_;
  std::string stage_;
  std::atomic<bool> stop_{false};
};

class StageClock {
 public:
  explicit StageClock(Diagnostics& d) : d_(d), start_(Clock::now()) {}
  void lap(const std::string& stage) {
    const Clock::time_point now = Clock::now();
    d_.timings.push_back({stage, std::chrono::duration<double>(now - start_).count()});
    start_ = now;
  }
  // Restart after a sub-pipeline that timed its own stages.
  void restart() { start_ = Clock::now(); }

 private:
  Diagnostics& d_;
  Clock::time_point start_;
};

// Centre the cloud on its bounding box and scale it to a unit diagonal; `to_input` maps back.
struct Normalization {
  Vec3 centre = Vec3::Zero();
  double scale = 1;  // input units per normalized unit (the bounding-box diagonal)
  Vec3 to_input(const Vec3& p) const { return centre + scale * p; }
};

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

// Sampling density of a cloud from a strided subset of its points: the median spacing (mean
// distance to the 6 nearest neighbours) and the surface area it implies.
struct SamplingEstimate {
  int64_t near_duplicate_probes = 0;  // probes with a neighbour closer than kNearDuplicate
  double spacing_median = 0;
  double area = 0;
};

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

// The vertices on boundary edges of the surrogate, as a search tree; none if it is closed.
StatusOr<std::optional<KnnIndex>> boundary_vertex_index(const SurrogateMesh& surrogate) {
  std::vector<Vec3> points;
  for (int32_t v : surrogate.boundary_vertices) points.push_back(surrogate.mesh.vertices[v]);
  if (points.empty()) return std::optional<KnnIndex>();
  QC_ASSIGN_OR_RETURN(KnnIndex index, KnnIndex::build(std::move(points)));
  return std::optional<KnnIndex>(std::move(index));
}

// The points of `cloud` (and their normals) at `keep`, in index order.
PointCloud subset(const PointCloud& cloud, std::vector<int32_t> keep) {
  std::sort(keep.begin(), keep.end());
  PointCloud out;
  out.positions.reserve(keep.size());
  for (int32_t i : keep) {
    out.positions.push_back(cloud.positions[i]);
    if (cloud.has_normals()) out.normals.push_back(cloud.normals[i]);
  }
  return out;
}

SamplingEstimate estimate_sampling(const KnnIndex& index) {
  const std::size_t n = index.size();
  const std::size_t stride = std::max<std::size_t>(1, n / kSamplingProbes);
  std::vector<double> spacing;
  for (std::size_t i = 0; i < n; i += stride) spacing.push_back(0.0);
  std::vector<char> near(spacing.size(), 0);
  parallel_for(static_cast<int64_t>(spacing.size()), [&](int64_t j) {
    int32_t idx[7];
    double d2[7];
    const int found = index.knn(index.points()[j * stride], 7, idx, d2);
    if (found > 1 && d2[1] < kNearDuplicate * kNearDuplicate) near[j] = 1;
    double sum = 0;
    for (int m = 1; m < found; ++m) sum += std::sqrt(d2[m]);
    spacing[j] = found > 1 ? sum / (found - 1) : 0.0;
  });
  SamplingEstimate e;
  for (char c : near) e.near_duplicate_probes += c;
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


// Noise: the scatter of the points about their surface, normal to it. Per probe point (strided, like
// the sampling probe) a local quadric height fit (an order-2 jet over the PCA plane) over its k nearest
// neighbours at a few scales; its RMS residual (with the fit's degrees of freedom taken out) is the noise
// there plus what a quadric misses of the shape. A quadric absorbs curvature, so on a clean cloud the
// residual is a tiny fraction of the spacing; but under noise comparable to the neighbourhood's radius
// the PCA plane is ill-determined (the neighbourhood is a blob, the fit follows the noise) and the
// residual underestimates. So the scales grow until the median residual is small against the median
// in-plane radius of the neighbourhood: the first such scale gives the estimate (the largest if none
// does). Measured ratios: clean clouds 0.00-0.03 at k = 24; noise of 1-2 spacings 0.42-0.52 at 24,
// 0.18-0.33 at 192, 0.25 at 384, where the estimate is within 3% of the true sigma.
constexpr std::size_t kNoiseProbes = 3000;
constexpr std::size_t kNoiseProbeNeighbours = 3000 * 48;  // probes * k at the larger scales
constexpr int kNoiseScales[] = {24, 48, 96, 192, 384};
constexpr int kNoiseScaleCount = 5;
constexpr int kNoiseMaxK = 384;
// A scale resolves the surface when median residual <= this * median RMS in-plane radius.
constexpr double kNoiseResolvedRatio = 0.2;

struct NoiseEstimate {
  double sigma = 0;  // normalized units
  int scale = 0;     // index into kNoiseScales of the scale used
  double residual[kNoiseScaleCount] = {};  // per scale: median residual, median RMS in-plane radius
  double radius[kNoiseScaleCount] = {};
  double area_per_point = 0;  // surface area per point implied by the radius at the scale used
  double kurtosis = 3;        // median kurtosis of the fit's residuals at the scale used (normal: 3)
};

// RMS residual of the quadric height fit over pts[0..k) and their RMS distance from the fit's axis.
void quadric_residual(const Vec3* pts, int k, double& residual, double& radius, double& kurtosis) {
  Vec3 c = Vec3::Zero();
  for (int j = 0; j < k; ++j) c += pts[j];
  c /= k;
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (int j = 0; j < k; ++j) cov += (pts[j] - c) * (pts[j] - c).transpose();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
  eig.computeDirect(cov);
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

NoiseEstimate estimate_noise(const KnnIndex& index) {
  const std::size_t n = index.size();
  NoiseEstimate e;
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
    e.kurtosis = median(kurtosis);
    if (e.residual[s] <= kNoiseResolvedRatio * e.radius[s] || k == static_cast<int>(n)) break;
  }
  e.sigma = e.residual[e.scale];
  // k points spread evenly over a disc have an RMS distance from its centre of R / sqrt(2).
  const double k = static_cast<double>(std::min<std::size_t>(kNoiseScales[e.scale], n));
  e.area_per_point = 2 * 3.14159265358979323846 * e.radius[e.scale] * e.radius[e.scale] / k;
  return e;
}

// A noisy cloud whose fit residuals have a kurtosis under this is two sheets closer than the
// sampling resolves (two sheets 2 spacings apart: 1.07; Gaussian noise: 3, measured 2.97-3.33 on
// sphere-noisy, a noisy sphere and the sparse noisy ellipsoid; uniform across a slab: 1.8) ...
constexpr double kTwoSheetKurtosis = 1.5;
// ... and they need about this many point spacings across the gap to come apart.
constexpr double kTwoSheetSpacingsPerGap = 3;

// The topology guard (topology_guard.h): a result must be a manifold with the components, loops and
// chi of the cloud's surface and at least this many faces ...
constexpr int kMinFaces = 24;
// ... else the run is repeated with the edge shorter by this factor, at most this many runs in all,
constexpr double kRefineFactor = 0.7;
constexpr int kMaxAttempts = 4;
// and a repeated run may go down to this many noise sigmas (4-5 keeps the flips few; the topology
// held at 4 on every noisy shape measured, see kMinEdgeInNoise).
constexpr double kMinEdgeInNoiseRefined = 3.0;
// The reference surrogate's spacing: this many point spacings (at 1.5, the surrogate's spacing at the
// smallest edge, random sampling gaps and sharp edges open holes and handles in it: a 16-hole plate
// came out with chi -39 and 9 loops for -30 and 0; at 2.5 armadillo-100k is closed, the plate and
// the pretzel right), at least this many noise sigmas, and coarse enough for at most this many samples.
constexpr double kReferenceSpacings = 2.5;
// But at 2.5 the reference misses what the mesh at the smallest edge still resolves (holes of radius
// 2.5 spacings in a 24k-point plate, handles of 6 spacings' radius): a result may also match the
// reference at this spacing, the surrogate's at the smallest edge, built with normals of its own.
constexpr double kReferenceFineSpacings = kMinEdgeInSpacings * kSurrogateSpacingPerEdge;
constexpr double kReferenceInNoise = 2.0;
// The samples are capped at the larger of these two: a flat cap and a number per quad of the run
// (the reference then stays 1.4x finer than the run's surrogate, never reused). At a flat 150000 the
// reference took 44 of armadillo-1m's 75 s (and 9 of bunny-merged's 19 s); at 50000, 11 s, same meshes.
constexpr double kReferenceMaxSamples = 50000;
constexpr double kReferenceSamplesPerQuad = 8;
// The reference is the surrogate itself when that is at most this much coarser.
constexpr double kReferenceReuse = 1.2;

// One run of the pipeline at one edge length, and what the topology guard needs from it.
struct Attempt {
  double edge = 0;              // in: the edge to use (normalized), 0 = from the options
  double noise_floor = kMinEdgeInNoise;  // in: h is at least this many noise sigmas
  // in/out: the cloud's topology at kReferenceSpacings and at kReferenceFineSpacings (computed by the
  // first run); a result must match one of them, and the coarser one says where real boundaries are.
  std::optional<CloudTopology> reference, fine_reference;
  // out:
  double h = 0, h_floor = 0;    // the edge used; the smallest a refined run may use
  double spacing = 0, sigma = 0, area = 0, scale = 1;
  bool noisy = false;
  std::size_t points = 0;
};

StatusOr<QuadrangulateResult> run(const PointCloud& input, const QuadrangulateOptions& options, Progress* progress,
                                  const InputSummary* summary, Attempt& attempt) {
  QuadrangulateResult result;
  Diagnostics& diag = result.diagnostics;
  StageClock clock(diag);
  const auto run_start = std::chrono::steady_clock::now();

  // Stage 1: clean, check, normalize to a unit bounding-box diagonal.
  PointCloud cloud = input;
  diag.cleaning = clean_point_cloud(cloud);
  QC_RETURN_IF_ERROR(check_geometry(cloud));
  const BoundingBox box = bounding_box(cloud.positions);
  Normalization norm{(box.min + box.max) / 2, box.diagonal()};
  for (Vec3& p : cloud.positions) p = (p - norm.centre) / norm.scale;
  QC_RETURN_IF_ERROR(check_progress(progress, "clean", 1.0));
  clock.lap("clean");

  // The target edge length h (normalized units) from the sampling density, never below a few
  // point spacings.
  QC_ASSIGN_OR_RETURN(KnnIndex index, KnnIndex::build(cloud.positions));
  SamplingEstimate sampling = estimate_sampling(index);
  if (sampling.near_duplicate_probes > 0) {
    // Near-duplicates (registered scans that overlap, re-exported points): one point each; they
    // spoil every neighbourhood otherwise (a sphere with each point tripled 1e-7 apart came out in
    // 20 pieces).
    SubsampleOptions merge;
    merge.spacing = kNearDuplicate;
    merge.max_normal_angle_deg = 180;
    QC_ASSIGN_OR_RETURN(std::vector<int32_t> keep, subsample_poisson(cloud, merge, progress));
    diag.counts["near_duplicates_merged"] = static_cast<double>(cloud.size() - keep.size());
    cloud = subset(cloud, std::move(keep));
    QC_RETURN_IF_ERROR(check_geometry(cloud));
    QC_ASSIGN_OR_RETURN(index, KnnIndex::build(cloud.positions));
    sampling = estimate_sampling(index);
  }
  const double spacing = sampling.spacing_median;
  if (summary != nullptr && summary->probes.size() >= kMinAreaProbes) {
    // A streamed cloud was voxel-thinned: its spacing is the voxels', more regular than a scan's,
    // and overstates the area (by about a fifth on a tube). The reservoir is a uniform sample of every
    // input point, on which the same estimator measures the area as on the whole cloud.
    std::vector<Vec3> probes;
    probes.reserve(summary->probes.size());
    for (const Vec3& p : summary->probes) probes.push_back((p - norm.centre) / norm.scale);
    QC_ASSIGN_OR_RETURN(KnnIndex probe_index, KnnIndex::build(std::move(probes)));
    sampling.area = estimate_sampling(probe_index).area;
  }
  const NoiseEstimate noise = estimate_noise(index);
  const double sigma = noise.sigma;
  // Noisy: the local fits that follow (working cloud, surrogate, final projection) average over a
  // radius set by the noise, not by the point spacing. And the spacing is measured in 3D across
  // the noise, so the area it implies is too large (2-4x at 1-2 spacings of noise): the noise fit's
  // in-plane neighbourhood gives it instead.
  const bool noisy = sigma > kNoiseSignificantSpacings * spacing;
  if (noisy && noise.kurtosis < kTwoSheetKurtosis) {
    // Offsets from the local fit that cluster at +-sigma, not around 0: two sheets about 2 sigma
    // apart, not one noisy surface. Meshing them as one would be a silent bad mesh.
    const double gap = 2 * sigma;
    const double denser = std::max(2.0, (kTwoSheetSpacingsPerGap * spacing / gap) * (kTwoSheetSpacingsPerGap * spacing / gap));
    char text[512];
    std::snprintf(text, sizeof text,
                  "the points lie on two sheets about %.3g apart (%.2g point spacings; fit residual kurtosis "
                  "%.2g where noise gives about 3), closer than the sampling resolves: sample them about %.2g "
                  "times as densely (about %lld points)",
                  gap * norm.scale, gap / spacing, noise.kurtosis, denser,
                  static_cast<long long>(denser * static_cast<double>(index.size()) / 100 + 1) * 100);
    const std::string message = text;
    if (!options.uniform_size) return Status(StatusCode::kDegenerateInput, "topology", message);
    diag.warnings.push_back(message + "; uniform_size meshes them as one noisy surface");
    diag.counts["topology_mismatch"] = 1;
  }
  const double noise_fit_radius = noisy ? kNoiseFitRadius * sigma : 0.0;
  if (noisy) sampling.area = noise.area_per_point * static_cast<double>(index.size());
  double h = options.target_edge_length / norm.scale;
  if (!(h > 0)) h = std::sqrt(sampling.area / std::max(1, options.target_faces));
  diag.counts["surface_area_estimate"] = sampling.area * norm.scale * norm.scale;
  if (attempt.edge > 0) h = attempt.edge;
  attempt.h_floor = std::max(kMinEdgeInSpacings * spacing, kMinEdgeInNoiseRefined * sigma);
  if (h < kMinEdgeInSpacings * spacing) {
    diag.warnings.push_back("target edge length raised to " + std::to_string(kMinEdgeInSpacings) +
                            " point spacings (" + std::to_string(kMinEdgeInSpacings * spacing * norm.scale) +
                            "): a shorter edge aliases on this sampling density");
    h = kMinEdgeInSpacings * spacing;
  }
  if (h < attempt.noise_floor * sigma) {
    diag.warnings.push_back("target edge length raised to " + std::to_string(attempt.noise_floor) +
                            " noise sigmas (" + std::to_string(attempt.noise_floor * sigma * norm.scale) +
                            "): the cloud's noise (sigma " + std::to_string(sigma * norm.scale) +
                            ") hides shorter features");
    h = attempt.noise_floor * sigma;
  }
  attempt.h = h;
  attempt.spacing = spacing;
  attempt.sigma = sigma;
  attempt.area = sampling.area;
  attempt.scale = norm.scale;
  attempt.noisy = noisy;
  attempt.points = index.size();
  diag.counts["target_edge_length"] = h * norm.scale;
  diag.counts["point_spacing_median"] = spacing * norm.scale;
  diag.counts["noise_sigma_estimate"] = sigma * norm.scale;
  diag.counts["noise_fit_neighbours"] = kNoiseScales[noise.scale];
  diag.counts["noise_kurtosis"] = noise.kurtosis;
  QC_RETURN_IF_ERROR(check_progress(progress, "sampling", 1.0));
  clock.lap("sampling");

  // The working cloud: the field needs a few points per quad edge, not every point of a dense scan,
  // so a cloud much denser than that is thinned (Poisson-disk, input points kept as they are).
  PointCloud working;
  const double working_spacing = kWorkingSpacingPerEdge * h;
  if (working_spacing > kThinningDensityRatio * spacing || (noisy && working_spacing > spacing)) {
    SubsampleOptions thin;
    thin.spacing = working_spacing;
    QC_ASSIGN_OR_RETURN(std::vector<int32_t> keep, subsample_poisson(cloud, thin, progress));
    working = subset(cloud, std::move(keep));
  } else {
    working = cloud;
  }
  if (noisy) {
    // The field stages fit over a few working points: give them points on the surface, each
    // projected onto a local fit of the full cloud over the noise-set radius.
    SurfaceProjectionOptions denoise;
    denoise.radius = noise_fit_radius;
    denoise.max_k = kNoiseFitMaxNeighbours;
    QC_ASSIGN_OR_RETURN(working.positions, project_to_surface(index, working.positions, denoise, progress));
  }
  diag.counts["working_points"] = static_cast<double>(working.size());
  clock.lap("thin");

  // Stages 2-6: neighbourhoods, normals, curvature, cross field, singularities.
  FieldOptions field_options;
  if (!noisy) {
    field_options.dense = &index;
    field_options.thin.radius = kThinPartRadiusPerEdge * h;
    field_options.thin.min_offset = kThinPartMinOffsetInSpacings * spacing;
  }
  QC_ASSIGN_OR_RETURN(FieldHalfway halfway, compute_field_normals(working, field_options, progress));
  const FieldResult& field = halfway.result;
  for (const StageTiming& t : field.timings) diag.timings.push_back(t);
  const std::size_t first_half_timings = field.timings.size();
  clock.restart();
  diag.counts["points_used"] = static_cast<double>(field.points_used);
  diag.counts["graph_edges"] = static_cast<double>(field.graph.num_edges());
  diag.counts["graph_components_dropped"] = field.graph.dropped_components;
  diag.counts["graph_points_dropped"] = static_cast<double>(field.graph.dropped_points);
  // Stages 4-6 (curvature, cross field, singularities) need the working cloud and its normals; the
  // transfer and the surrogate (stage 7) need the normals but not the field, which only the
  // surrogate's guide reads. With two workers or more the two run side by side; the side thread
  // stops on cancellation, and when this function returns early.
  SideProgress side_progress(progress);
  std::future<Status> directions;
  const bool side_by_side = worker_count() >= 2;
  if (side_by_side) {
    const int limit = t_worker_limit;
    directions = std::async(std::launch::async, [&halfway, &field_options, &side_progress, limit] {
      ScopedWorkerLimit same(limit);
      return compute_field_directions(halfway, field_options, &side_progress);
    });
  } else {
    QC_RETURN_IF_ERROR(compute_field_directions(halfway, field_options, progress));
  }
  SideProgress::StopOnExit stop_side(side_progress);

  // Every input point takes the oriented normal and the cross direction of its nearest working
  // point: the surrogate samples the full cloud, whose density its surface fits and hole tests need
  // (they refit the normals; these orient them).
  std::vector<int32_t> nearest_working(cloud.size());
  std::optional<KnnIndex> thinned_index;
  if (working.size() == cloud.size()) {
    for (std::size_t i = 0; i < cloud.size(); ++i) nearest_working[i] = static_cast<int32_t>(i);
  } else {
    QC_ASSIGN_OR_RETURN(KnnIndex working_index, KnnIndex::build(working.positions));
    parallel_for(static_cast<int64_t>(cloud.size()), [&](int64_t i) {
      double d2 = 0;
      if (working_index.knn(cloud.positions[i], 1, &nearest_working[i], &d2) < 1) nearest_working[i] = 0;
    });
    thinned_index.emplace(std::move(working_index));
  }
  PointCloud oriented;
  oriented.positions = cloud.positions;
  oriented.normals.resize(cloud.size());
  for (std::size_t i = 0; i < cloud.size(); ++i) oriented.normals[i] = field.normals[nearest_working[i]];
  // Thin parts: refit and orient the full cloud's normals where the working neighbourhoods reach
  // across to the other side of the surface.
  if (!noisy) {
    ThinPartOptions thin_parts;
    thin_parts.margin = kThinPartMarginPerEdge * h;
    ThinPartReport thin_report;
    QC_RETURN_IF_ERROR(refit_thin_parts(index, thinned_index ? *thinned_index : index, field.thin, nearest_working,
                                        thin_parts, oriented.normals, &thin_report));
    diag.counts["thin_part_working_points"] = static_cast<double>(thin_report.working_thin);
    diag.counts["thin_part_points_refit"] = static_cast<double>(thin_report.points_refit);
    diag.counts["thin_part_points_flipped"] = static_cast<double>(thin_report.points_flipped);
  }
  clock.lap("transfer");

  // Stage 7 structure: the surrogate triangulation at a resolution set by h, not by the input size.
  const double s = std::max(kSurrogateSpacingPerEdge * h, spacing);
  SubsampleOptions sub_options;
  sub_options.spacing = s;
  QC_ASSIGN_OR_RETURN(std::vector<int32_t> samples, subsample_poisson(oriented, sub_options, progress));
  clock.lap("subsample");
  SurrogateOptions sur_options;
  sur_options.spacing = s;
  if (noisy) sur_options.fit_radius = std::max(sur_options.fit_radius, kSurrogateFitInNoise * sigma / s);
  QC_ASSIGN_OR_RETURN(SurrogateMesh surrogate, build_surrogate_mesh(oriented, index, samples, sur_options, progress));
  clock.lap("surrogate_mesh");
  diag.counts["surrogate_vertices"] = static_cast<double>(surrogate.mesh.vertex_count());
  diag.counts["surrogate_faces"] = static_cast<double>(surrogate.mesh.face_count());
  diag.counts["surrogate_holes_filled"] = static_cast<double>(surrogate.holes_filled);
  diag.counts["surrogate_nonmanifold_fixes"] = static_cast<double>(surrogate.nonmanifold_fixes);
  diag.counts["surrogate_components_dropped"] = static_cast<double>(surrogate.components_dropped);
  diag.counts["surrogate_holes_left_open"] = static_cast<double>(surrogate.holes_uncovered);
  diag.counts["surrogate_holes_unfillable"] = static_cast<double>(surrogate.holes_unfillable);
  diag.counts["surrogate_samples_merged"] = static_cast<double>(surrogate.samples_merged);

  // The cloud's topology at the resolution it supports (once per quadrangulate(): the first run's);
  // the fine reference (level 0) only once a result differs from the coarse one (level 1).
  auto build_reference = [&](int level) -> Status {
    double s_ref = std::max((level == 0 ? kReferenceFineSpacings : kReferenceSpacings) * spacing,
                            std::sqrt(sampling.area / std::max(kReferenceMaxSamples,
                                                               kReferenceSamplesPerQuad * sampling.area / (h * h))));
    if (noisy) s_ref = std::max(s_ref, kReferenceInNoise * sigma);
    std::optional<CloudTopology>& slot = level == 0 ? attempt.fine_reference : attempt.reference;
    if (s <= kReferenceReuse * s_ref && s * kReferenceReuse >= s_ref) {
      slot = topology_of(surrogate, s, &index);
    } else {
      // Its own normals, from working points at the reference spacing: normals oriented on the
      // coarse working cloud of a long edge are wrong around features that edge cannot resolve.
      SubsampleOptions ref_thin;
      ref_thin.spacing = s_ref;
      QC_ASSIGN_OR_RETURN(std::vector<int32_t> ref_keep, subsample_poisson(cloud, ref_thin, progress));
      PointCloud ref_working = subset(cloud, std::move(ref_keep));
      if (noisy) {
        SurfaceProjectionOptions denoise;
        denoise.radius = noise_fit_radius;
        denoise.max_k = kNoiseFitMaxNeighbours;
        QC_ASSIGN_OR_RETURN(ref_working.positions, project_to_surface(index, ref_working.positions, denoise, progress));
      }
      FieldOptions ref_field;
      if (!noisy) {
        ref_field.dense = &index;
        ref_field.thin.radius = kThinPartRadiusPerEdge * s_ref / kSurrogateSpacingPerEdge;
        ref_field.thin.min_offset = kThinPartMinOffsetInSpacings * spacing;
      }
      QC_ASSIGN_OR_RETURN(FieldHalfway ref_half, compute_field_normals(ref_working, ref_field, progress));
      QC_ASSIGN_OR_RETURN(KnnIndex ref_index, KnnIndex::build(ref_working.positions));
      PointCloud ref_oriented;
      ref_oriented.positions = cloud.positions;
      ref_oriented.normals.resize(cloud.size());
      std::vector<int32_t> ref_nearest(cloud.size(), 0);
      parallel_for(static_cast<int64_t>(cloud.size()), [&](int64_t i) {
        double d2 = 0;
        if (ref_index.knn(cloud.positions[i], 1, &ref_nearest[i], &d2) < 1) ref_nearest[i] = 0;
      });
      for (std::size_t i = 0; i < cloud.size(); ++i) ref_oriented.normals[i] = ref_half.result.normals[ref_nearest[i]];
      if (!noisy) {
        ThinPartOptions thin_parts;
        thin_parts.margin = kThinPartMarginPerEdge * s_ref / kSurrogateSpacingPerEdge;
        ThinPartReport thin_report;
        QC_RETURN_IF_ERROR(refit_thin_parts(index, ref_index, ref_half.result.thin, ref_nearest, thin_parts,
                                            ref_oriented.normals, &thin_report));
      }
      SurrogateOptions ref_options = sur_options;
      ref_options.spacing = s_ref;
      ref_options.fit_radius = SurrogateOptions().fit_radius;
      if (noisy) ref_options.fit_radius = std::max(ref_options.fit_radius, kSurrogateFitInNoise * sigma / s_ref);
      QC_ASSIGN_OR_RETURN(CloudTopology reference, estimate_cloud_topology(ref_oriented, index, ref_options, progress));
      slot = reference;
    }
    return Status::ok();
  };
  if (!attempt.reference) {
    QC_RETURN_IF_ERROR(build_reference(1));
    clock.lap("cloud_topology");
  }
  diag.counts["cloud_components"] = attempt.reference->components;
  diag.counts["cloud_boundary_loops"] = attempt.reference->boundary_loops;
  diag.counts["cloud_euler"] = attempt.reference->euler;
  diag.counts["cloud_topology_spacing"] = attempt.reference->spacing * norm.scale;
  diag.counts["cloud_short_loops_filled"] = attempt.reference->short_loops;
  diag.counts["cloud_bridge_faces"] = attempt.reference->bridge_faces;
  diag.counts["cloud_euler_unbridged"] = attempt.reference->euler_unbridged;
  const TopologyReport surrogate_topology = compute_topology(surrogate.mesh);
  diag.counts["surrogate_euler"] = surrogate_topology.euler;
  diag.counts["surrogate_boundary_loops"] = surrogate_topology.boundary_loops;
  diag.counts["surrogate_components"] = surrogate_topology.components;

  if (side_by_side) QC_RETURN_IF_ERROR(directions.get());
  for (std::size_t t = first_half_timings; t < field.timings.size(); ++t) diag.timings.push_back(field.timings[t]);
  diag.counts["field_singularities_plus"] = field.singularities.count_plus;
  diag.counts["field_singularities_minus"] = field.singularities.count_minus;
  diag.counts["field_singularities_other"] = field.singularities.count_other;

  // The guide of the parameterization: each surrogate vertex takes its cloud point's cross
  // direction, which the kNN-graph field already made smooth everywhere (flat regions included).
  const std::size_t nv = surrogate.mesh.vertex_count();
  std::vector<Vec3> normals(nv), guide(nv);
  std::vector<double> weights(nv, 1.0);
  for (std::size_t v = 0; v < nv; ++v) {
    const int32_t i = surrogate.source[v];
    normals[v] = surrogate.normals[v];
    guide[v] = field.d1[nearest_working[i]];
  }

  // Stages 7-9: cut, seamless parameterization, mixed-integer rounding, quad extraction.
  // They run in grid units (the target edge is 1), which keeps their tolerances scale-free.
  Mesh grid_mesh = surrogate.mesh;
  for (Vec3& p : grid_mesh.vertices) p /= h;
  ParamOptions param_options;
  param_options.target_edge_length = 1.0;
  param_options.pure_quad = options.pure_quad;
  param_options.alignment *= options.alignment;
  QC_ASSIGN_OR_RETURN(ParamResult param,
                      parameterize_and_extract(grid_mesh, normals, guide, weights, param_options, progress));
  for (Vec3& p : param.quads.vertices) p *= h;
  for (const StageTiming& t : param.timings) diag.timings.push_back(t);
  for (const std::string& w : param.warnings) diag.warnings.push_back(w);
  const ParamCounts& pc = param.counts;
  diag.counts["singularities_plus"] = pc.singularities_plus;
  diag.counts["singularities_minus"] = pc.singularities_minus;
  diag.counts["cut_edges"] = pc.cut_edges;
  diag.counts["integer_variables"] = pc.integer_variables;
  diag.counts["rounded_integers"] = pc.rounded_integers;
  diag.counts["foldovers_before_repair"] = pc.foldovers_before;
  diag.counts["foldovers_after_repair"] = pc.foldovers_after;
  diag.counts["traces_failed"] = pc.traces_failed;
  diag.counts["faces_dropped"] = pc.faces_dropped;
  clock.restart();

  // What extraction left broken (a non-manifold edge or vertex, a hole by failed traces). A hole
  // of any size is filled when it is not along a boundary of the surrogate: the surface has no
  // boundary there (scan edges and open ends are boundaries of the surrogate too).
  QC_ASSIGN_OR_RETURN(std::optional<KnnIndex> surrogate_boundary, boundary_vertex_index(surrogate));
  CleanMeshOptions clean_options;
  clean_options.quads_only = options.pure_quad;
  // And one that does not follow a real boundary of the cloud's reference surrogate (its long loops).
  std::optional<KnnIndex> real_boundary;
  if (!attempt.reference->boundary.empty()) {
    QC_ASSIGN_OR_RETURN(KnnIndex real_index, KnnIndex::build(attempt.reference->boundary));
    real_boundary.emplace(std::move(real_index));
  }
  const double real_match = std::max(kBoundaryMatchInEdges * h, 2 * attempt.reference->spacing);
  clean_options.fill_large_hole = [&](const std::vector<int32_t>& loop) {
    if (!surrogate_boundary || !real_boundary) return true;
    int near_real = 0;
    for (int32_t v : loop) {
      int32_t nearest = 0;
      double d2 = 0;
      if (real_boundary->knn(param.quads.vertices[v], 1, &nearest, &d2) == 1 && d2 <= real_match * real_match) {
        ++near_real;
      }
    }
    if (2 * near_real < static_cast<int>(loop.size())) return true;
    int near = 0;
    for (int32_t v : loop) {
      int32_t nearest = 0;
      double d2 = 0;
      if (surrogate_boundary->knn(param.quads.vertices[v], 1, &nearest, &d2) == 1 &&
          d2 <= kBoundaryMatchInEdges * kBoundaryMatchInEdges * h * h) {
        ++near;
      }
    }
    return 2 * near < static_cast<int>(loop.size());
  };
  const CleanMeshReport cleaned = clean_polygon_mesh(param.quads, clean_options);
  diag.counts["clean_faces_removed"] = static_cast<double>(cleaned.faces_removed);
  diag.counts["clean_vertices_split"] = static_cast<double>(cleaned.vertices_split);
  diag.counts["clean_holes_filled"] = static_cast<double>(cleaned.holes_filled);
  diag.counts["clean_large_holes_filled"] = static_cast<double>(cleaned.large_holes_filled);
  QC_RETURN_IF_ERROR(check_progress(progress, "clean_mesh", 1.0));
  clock.lap("clean_mesh");

  // Vertices onto the point-set surface, then back to input units. The triangle mesh shares them.
  // On a noisy cloud the fit averages over one target edge (the mesh carries nothing finer).
  SurfaceProjectionOptions final_projection;
  if (noisy) {
    final_projection.radius = std::max(noise_fit_radius, h);
    final_projection.max_k = 256;
  }
  QC_ASSIGN_OR_RETURN(std::vector<Vec3> projected, project_to_surface(index, param.quads.vertices, final_projection, progress));
  result.quads = std::move(param.quads);
  result.quads.vertices = std::move(projected);
  clock.lap("project");

  // Corner angles: tangential, flip-free relaxation on the point-set surface (valences kept).
  RelaxQuadsOptions relax_options;
  relax_options.rounds = options.relax_rounds;
  relax_options.projection = final_projection;
  relax_options.projection.iterations = 1;  // the moved vertices start a tangential step off the surface
  RelaxQuadsReport relaxed;
  QC_RETURN_IF_ERROR(relax_quads(result.quads, index, relax_options, &relaxed, progress));
  diag.counts["relax_angle_rms_before_deg"] = relaxed.angle_rms_before_deg;
  diag.counts["relax_moves_rejected"] = relaxed.moves_rejected;
  diag.counts["relax_moves_reverted"] = relaxed.moves_reverted;
  diag.counts["relax_heights_fitted"] = relaxed.heights_fitted;
  diag.counts["relax_reverted"] = relaxed.reverted ? 1 : 0;
  diag.counts["relax_crease_vertices"] = relaxed.crease_vertices;
  diag.counts["relax_corner_vertices"] = relaxed.corner_vertices;
  for (Vec3& p : result.quads.vertices) p = norm.to_input(p);
  result.triangles = param::triangulate_polygons(result.quads);
  clock.lap("relax");

  // Stage 10: the metrics of both meshes against the input: points -> mesh from (at most 50k) probes
  // of it, mesh -> points against the search tree of the cleaned cloud built in stage 1.
  const std::vector<Vec3> probes = summary != nullptr ? std::vector<Vec3>() : distance_probes(input.positions);
  DistanceReference reference;
  reference.probes = summary != nullptr ? &summary->probes : &probes;
  reference.index = &index;
  reference.centre = norm.centre;
  reference.scale = norm.scale;
  reference.diagonal = summary != nullptr ? summary->box.diagonal() : bounding_box(input.positions).diagonal();
  std::vector<MeshMetrics> metrics = compute_metrics({&result.quads, &result.triangles}, reference);
  diag.quad_metrics = std::move(metrics[0]);
  diag.triangle_metrics = std::move(metrics[1]);
  QC_RETURN_IF_ERROR(check_progress(progress, "metrics", 1.0));
  clock.lap("metrics");
  if (!attempt.fine_reference && !topology_matches(diag.quad_metrics.topology, *attempt.reference)) {
    QC_RETURN_IF_ERROR(build_reference(0));
    clock.lap("cloud_topology_fine");
  }
  if (attempt.fine_reference) {
    diag.counts["cloud_fine_components"] = attempt.fine_reference->components;
    diag.counts["cloud_fine_boundary_loops"] = attempt.fine_reference->boundary_loops;
    diag.counts["cloud_fine_euler"] = attempt.fine_reference->euler;
  }
  diag.total_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - run_start).count();
  return result;
}

std::string fixed(double x, int digits) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*g", digits, x);
  return buf;
}

// Runs the pipeline until the result has the cloud's topology and enough faces, each time with a
// shorter edge (kRefineFactor) down to the smallest the sampling and the noise allow; then either
// the result, or kDegenerateInput with what was tried and what the cloud would need.
StatusOr<QuadrangulateResult> run_guarded(const PointCloud& cloud, const QuadrangulateOptions& options,
                                          Progress* progress, const InputSummary* summary) {
  Attempt attempt;
  std::string tried;
  const auto start = Clock::now();
  double earlier_seconds = 0;
  double first_h = 0;
  int first_faces = 0;
  for (int k = 1;; ++k) {
    StatusOr<QuadrangulateResult> r = run(cloud, options, progress, summary, attempt);
    if (!r.is_ok()) return r;
    Diagnostics& diag = r->diagnostics;
    const TopologyReport& t = diag.quad_metrics.topology;
    const CloudTopology& ref = *attempt.reference;
    std::string refs = describe(ref) + " at spacing " + fixed(ref.spacing * attempt.scale, 3);
    if (attempt.fine_reference) {
      refs += ", or " + describe(*attempt.fine_reference) + " at " + fixed(attempt.fine_reference->spacing * attempt.scale, 3);
    }
    const bool enough = t.faces >= kMinFaces;
    const bool match =
        topology_matches(t, ref) || (attempt.fine_reference && topology_matches(t, *attempt.fine_reference));
    if (k == 1) {
      first_h = attempt.h;
      first_faces = t.faces;
    }
    const std::string outcome = "edge " + fixed(attempt.h * attempt.scale, 4) + ": " + std::to_string(t.faces) +
                                " faces, " + describe(t);
    tried += (tried.empty() ? "" : "; ") + outcome;
    diag.counts["topology_attempts"] = k;
    diag.counts["smallest_edge_used"] = attempt.h * attempt.scale;
    if (k > 1) {
      diag.counts["refinement_seconds"] = earlier_seconds;
      diag.total_seconds = std::chrono::duration<double>(Clock::now() - start).count();
      diag.counts["refined_edge_ratio"] = attempt.h / first_h;
      diag.counts["faces_before_refinement"] = first_faces;
    }
    if (enough && match) {
      if (k > 1) {
        diag.warnings.push_back("meshed finer than asked to keep the cloud's topology (" + refs + "): tried " + tried);
      }
      return r;
    }
    const bool finer_possible = attempt.h > attempt.h_floor * (1 + 1e-6) && k < kMaxAttempts;
    if (options.uniform_size && enough) {
      diag.warnings.push_back("the mesh does not have the cloud's topology (" + refs + "); uniform_size keeps the asked edge: " + outcome);
      diag.counts["topology_mismatch"] = 1;
      return r;
    }
    if (!finer_possible || options.uniform_size) {
      const double n = static_cast<double>(attempt.points);
      std::string message;
      if (attempt.noisy || attempt.h <= attempt.noise_floor * attempt.sigma * (1 + 1e-6)) {
        // Averaging m points of noise sigma leaves sigma / sqrt(m); the finest edge tried needs that
        // under a twentieth of itself from the points within half an edge.
        const double h = attempt.h;
        const double m = std::max(1.0, 400 * attempt.sigma * attempt.sigma / (h * h));
        const double needed = m * attempt.area / (3.14159265358979323846 * h * h / 4);
        message = std::to_string(attempt.points) + " points with noise sigma " +
                  fixed(attempt.sigma * attempt.scale, 3) + " (" + fixed(attempt.sigma / attempt.spacing, 2) +
                  " point spacings) are too few to mesh; need about " + std::to_string(static_cast<long long>(
                      std::max(needed, 2 * n) / 100 + 1) * 100) + " (the cloud's surface: " + refs + "; tried " +
                  tried + ")";
      } else {
        message = "the mesh does not keep the cloud's topology (" + refs + ") at any edge down to " +
                  fixed(attempt.h * attempt.scale, 4) + " (tried " + tried + "); sample the thin parts about twice " +
                  "as densely (about " + std::to_string(static_cast<long long>(2 * n / 100 + 1) * 100) + " points)" +
                  (options.uniform_size ? "" : ", or ask for uniform_size to accept the mesh as it is");
      }
      return Status(StatusCode::kDegenerateInput, "topology", message);
    }
    earlier_seconds = std::chrono::duration<double>(Clock::now() - start).count();
    attempt.edge = std::max(attempt.h * kRefineFactor, attempt.h_floor);
    attempt.noise_floor = kMinEdgeInNoiseRefined;
  }
}

}  // namespace

StatusOr<QuadrangulateResult> quadrangulate(const PointCloud& cloud, const QuadrangulateOptions& options,
                                            Progress* progress) {
  return quadrangulate(cloud, options, progress, nullptr);
}

StatusOr<QuadrangulateResult> quadrangulate(const PointCloud& cloud, const QuadrangulateOptions& options,
                                            Progress* progress, const InputSummary* input) {
  if (options.target_edge_length < 0 || !std::isfinite(options.target_edge_length)) {
    return Status(StatusCode::kInvalidArgument, "options", "target_edge_length must be >= 0 and finite");
  }
  if (options.target_edge_length == 0 && options.target_faces <= 0) {
    return Status(StatusCode::kInvalidArgument, "options", "target_faces must be positive");
  }
  if (options.alignment < 0 || !std::isfinite(options.alignment)) {
    return Status(StatusCode::kInvalidArgument, "options", "alignment must be >= 0 and finite");
  }
  if (options.threads < 0) return Status(StatusCode::kInvalidArgument, "options", "threads must be >= 0");
  if (options.relax_rounds < 0) return Status(StatusCode::kInvalidArgument, "options", "relax_rounds must be >= 0");
  ScopedWorkerLimit limit(options.threads);
  try {
    return run_guarded(cloud, options, progress, input);
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, "engine", "out of memory");
  } catch (const std::exception& e) {
    return Status(StatusCode::kInternal, "engine", e.what());
  }
}

}  // namespace quadcloud
