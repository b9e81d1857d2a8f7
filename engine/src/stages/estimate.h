// Estimators of stage 1: whether a cleaned cloud can be meshed at all (check_geometry), its sampling
// density (estimate_sampling: point spacing, surface area) and its noise (estimate_noise: the scatter
// of the points about their surface, and whether they lie on two sheets instead). quadrangulate()
// derives the target edge length and the radii of every later local fit from them.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Eigenvalues>

#include "knn_index.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/status.h"

namespace quadcloud {

constexpr int kMinPoints = 10;

// The middle value of `v` (the upper one of an even count; 0 when empty).
double median(std::vector<double> v);

// The centre of pts[0..k) and the eigen-decomposition of their scatter about it (eigenvalues
// ascending: axes.eigenvectors().col(0) is the normal of the points' plane). k >= 1.
struct PointsPca {
  Vec3 centre;
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> axes;
};
PointsPca points_pca(const Vec3* pts, int k);

// kDegenerateInput (stage "input") for fewer than kMinPoints points, identical or collinear points.
Status check_geometry(const PointCloud& cloud);

// Coordinates stored as float32 far from the origin are quantized: at 1e7 a float32 step is 1.0, and a
// unit-sized cloud there lies on a few planes (a 20k-point sphere at (1e7, 0, 0) came out as 3 discs with
// 4 boundary loops, exit 0; from 2^20 on, at 5 point spacings, the guard refused it as too thin). A cloud
// whose every coordinate is a float32 value, with a float32 step at its largest coordinate on some axis
// over kCoarseResolutionSpacings point spacings, is refused (with uniform_size: a warning); measured
// right up to 2.6 spacings (sphere, torus, tube of 20k points at 2^19).
constexpr double kCoarseResolutionSpacings = 4.0;

// The largest float32 step over the axes at the cloud's largest coordinate on that axis, when every
// coordinate of `cloud` (input units) is a float32 value; 0 otherwise (a double cloud, empty).
double float32_resolution(const PointCloud& cloud);

// Points closer than this (units of the bounding-box diagonal) are one point.
constexpr double kNearDuplicate = 1e-6;
// Near-duplicate pairs (overlapping scans registered to within their noise, a cloud exported twice
// with an offset): a point's nearest neighbour closer than this share of its spacing (the mean
// distance to its 6 nearest) is its twin. Each point's twin counts among its 6 neighbours, so the
// spacing reads about 0.59 of the sites' and the area 0.69 of the surface's (a sphere of 20k points,
// each twice 1e-5 apart: 1312 faces for 943). Of a uniform random sample about 7% of the points
// have a neighbour that close (1 - exp(-(0.15 * 1.73)^2)), of a scan's lines (dense along the
// line) up to a quarter, of a cloud of pairs nearly all.
constexpr double kPairSpacings = 0.15;
// A cloud is of pairs when at least this share of its probes is; they are merged (prepare_cloud)
// into one point each, within kPairSpacings of the median spacing.
constexpr double kPairedShare = 0.5;
// A point whose spacing exceeds this many median spacings is an outlier to the area estimate (a
// tenfold density fall-off in a scan is about 3 spacings).
constexpr double kOutlierSpacings = 6.0;
// Points probed for the sampling density.
constexpr std::size_t kSamplingProbes = 20000;
// A streamed input's area is estimated from its reservoir when it has at least this many probes.
constexpr std::size_t kMinAreaProbes = 1000;
// Area per point of a uniform random sample, in units of its mean distance to 6 neighbours squared
// (2D Poisson process: E[mean d_1..6] = 1.733 / sqrt(pi rho)).
constexpr double kAreaPerSpacingSquared = 1.046;

// Sampling density of a cloud from a strided subset of its points: the median spacing (mean
// distance to the 6 nearest neighbours) and the surface area it implies.
struct SamplingEstimate {
  int64_t near_duplicate_probes = 0;  // probes with a neighbour closer than kNearDuplicate
  int64_t paired_probes = 0;          // probes whose nearest neighbour is closer than kPairSpacings of their spacing
  int64_t probes = 0;
  double spacing_median = 0;          // units of the index's points
  double area = 0;                    // their square
};

// At most about kSamplingProbes points of `index`, evenly strided in index order; points farther
// from their neighbours than kOutlierSpacings median spacings own no area.
SamplingEstimate estimate_sampling(const KnnIndex& index);

// A cloud is noisy when its noise estimate exceeds this many point spacings (clean models measure
// under 0.06, the raw merged bunny scans 0.24; Gaussian noise of 0.5 / 1 / 2 true spacings measures
// 0.43 / 0.72 / 1.15 spacings, the measured spacing growing with the noise). Then the working cloud is
// always thinned and projected onto fits of the full cloud over kNoiseFitRadius noise sigmas (at most
// kNoiseFitMaxNeighbours points), the surrogate fits over at least kSurrogateFitInNoise sigmas, the
// final vertices are projected onto fits over one target edge, and the surface area comes from the
// noise fit's in-plane neighbourhoods.
constexpr double kNoiseSignificantSpacings = 0.35;
constexpr double kNoiseFitRadius = 3.0;
constexpr double kSurrogateFitInNoise = 4.5;

// Noise: the scatter of the points about their surface, normal to it. Per probe point (strided, like
// the sampling probe) a local quadric height fit (an order-2 jet over the PCA plane) over its k nearest
// neighbours at a few scales; its RMS residual (with the fit's degrees of freedom taken out) is the noise
// there plus what a quadric misses of the shape. A quadric absorbs curvature, so on a clean cloud the
// residual is a tiny fraction of the spacing; but under noise comparable to the neighbourhood's radius
// the PCA plane is ill-determined (the neighbourhood is a blob, the fit follows the noise) and the
// residual underestimates. So the scales grow until the median residual is small against the median
// in-plane radius of the neighbourhood: the first such scale gives the estimate (if none does: the
// scale before the residual bends, kNoiseBentStep; else a sample's, kNoiseThinning). Measured ratios: clean clouds 0.00-0.03 at k = 24; noise of 1-2 spacings 0.42-0.52 at 24,
// 0.18-0.33 at 192, 0.25 at 384, where the estimate is within 3% of the true sigma.
constexpr std::size_t kNoiseProbes = 3000;
constexpr std::size_t kNoiseProbeNeighbours = 3000 * 48;  // probes * k at the larger scales
constexpr int kNoiseScales[] = {24, 48, 96, 192, 384};
constexpr int kNoiseScaleCount = 5;
constexpr int kNoiseMaxK = 384;
// A scale resolves the surface when median residual <= this * median RMS in-plane radius.
constexpr double kNoiseResolvedRatio = 0.2;
// When no scale does, the scales run again on one point in kNoiseThinning (a fixed hash of the index),
// and so on while one does not and at least kNoiseMinThinnedPoints remain: under noise the largest
// scale of a dense cloud is a blob a few sigmas across, whose residual follows its radius, not the
// noise. Measured on the noisy ellipsoid (sigma 0.05, gen_cloud noisy_ellipsoid), without samples:
// 0.047 at 20k points, 0.035 at 100k (the reference surrogate, built at 2 estimated sigmas, came out in
// 14 pieces); with them 0.050-0.053 from 20k to 3M points (sphere and torus of noise 1% of the
// diagonal at 100k and 1M: within 5% of the truth).
constexpr int kNoiseThinning = 2;
// A sample's scale resolves the surface at this ratio: at 0.2 the patches of the tests' noisy torus
// (30k points, noise of 2 spacings) were a tube radius across and the estimate 33% high (0.26 without
// a sample, 0.27 on the noisy ellipsoid at 100k: 4% high).
constexpr double kNoiseSampleResolvedRatio = 0.27;
constexpr double kNoiseMinThinnedPoints = 2000;
// ... and a sample's estimate replaces the whole cloud's only when it is this much larger (the
// underestimates it corrects: 0.035 for 0.05 at 100k points, 0.019 at 1M; the noisy ellipsoid at 20k,
// 0.047 whole and 0.050 sampled, and sphere-noisy keep their whole-cloud estimate).
constexpr double kNoiseSampleGain = 1.1;
// Curvature, not noise: when no scale resolves the surface, a median residual that grows by more than
// kNoiseBentStep from one scale to the next, faster than from the scale before (or at the second scale,
// from a first one under kNoiseBentFirstRatio of its radius), is the shape entering the fit (the
// neighbourhood wider than a thin tube's radius bends round it; a quadric misses it, and the residual
// climbs with a high power of the radius), not the noise: the estimate is the scale before. Under noise
// alone the residual climbs ever slower towards the noise as the neighbourhood outgrows it (a blob, of
// ratio 0.5 at the first scale: steps 1.16-1.28 then slowing, on spheres, a torus and the noisy
// ellipsoid of 20k-100k points, noise 2-3 spacings). Measured (bench/README.md, "noise against
// curvature"): fused tori of tube radius 3 spacings, 2000-3000 points, noise 0.5 spacings, read
// 3.3-4x the truth at the largest scale (steps 1.19-1.42, then 1.66-1.8).
constexpr double kNoiseBentStep = 1.25;
constexpr double kNoiseBentFirstRatio = 0.4;
constexpr double kNoiseBentShare = 0.25;

struct NoiseEstimate {
  double sigma = 0;  // units of the index's points
  int scale = 0;     // index into kNoiseScales of the scale used
  double residual[kNoiseScaleCount] = {};  // per scale: median residual, median RMS in-plane radius
  double radius[kNoiseScaleCount] = {};
  double area_per_point = 0;  // surface area per point implied by the radius at the scale used
  double kurtosis = 3;        // median kurtosis of the fit's residuals at the scale used (normal: 3)
  double kurtosis_at[kNoiseScaleCount] = {3, 3, 3, 3, 3};  // per scale
  double thinning = 1;        // the estimate is of one point in this many (kNoiseThinning's powers)
};

NoiseEstimate estimate_noise(const KnnIndex& index);

// Whether point i belongs to a sample of about `fraction` of the points: a fixed hash of the index, so
// a uniform sample whatever the points' order (scan lines included), and nested (a smaller fraction
// keeps a subset of a larger one's points).
bool kept_in_sample(std::size_t i, double fraction);

// A noisy cloud denser than this many points per sigma squared of noise (the area per point under
// sigma^2 / kNoiseMaxPointsPerSigma2) is meshed from a sample of that density: the local fits that
// denoise it (working cloud, surrogate) average at most 64-128 nearest points, which at a higher
// density lie within a sigma or two and follow the noise (the noisy ellipsoid of gen_cloud, sigma
// 0.05, about 6 true spacings at 100k points: the reference surrogate came out in 11 pieces, every run
// in 19-74; at 8 points per sigma^2 the 1M-point one and a sphere of noise 1% of the diagonal at 100k
// were still refused). A sample keeps at least kNoiseMinSamplePoints points (a sparse noisy cloud is
// never thinned).
constexpr double kNoiseMaxPointsPerSigma2 = 4.0;
constexpr double kNoiseMinSamplePoints = 3000;

// A noisy cloud whose fit residuals have a kurtosis under this is two sheets closer than the
// sampling resolves (two sheets 2 spacings apart: 1.07; Gaussian noise: 3, measured 2.97-3.33 on
// sphere-noisy, a noisy sphere and the sparse noisy ellipsoid; uniform across a slab: 1.8) ...
constexpr double kTwoSheetKurtosis = 1.5;
// ... and they need about this many point spacings across the gap to come apart.
constexpr double kTwoSheetSpacingsPerGap = 3;

// Offsets from the local fit that cluster at +-sigma, not around 0: two sheets about 2 sigma apart,
// not one noisy surface (a noisy cloud, `spacing` its point spacing, with kurtosis < kTwoSheetKurtosis).
bool lies_on_two_sheets(const NoiseEstimate& noise, double spacing);
// What to tell the user about it: the gap (times `scale`, in input units) and how densely to sample
// (`points` the cloud's points).
std::string two_sheets_message(const NoiseEstimate& noise, double spacing, std::size_t points, double scale);

}  // namespace quadcloud
