// quadrangulate(): the stages of ENGINE.md in order, each timed, each polled for cancellation.
//
// prepare_cloud() is stage 1 (clean, check, normalize; the sampling density and the noise, which set
// every length after it), once per call. run() is stages 2-10 on the prepared cloud at one target edge
// length, one call per stage. run_guarded() is the topology guard: it calls run() again with a
// shorter edge while the result lacks the cloud's topology (topology_guard.h), and once a shorter edge
// kept it, once more with that edge only near the thin parts (graded_or_uniform(), size_field.h).
#include "quadcloud/engine/quadrangulate.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <exception>
#include <future>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "quadcloud/engine/io.h"
#include "quadcloud/engine/metrics.h"
#include "knn_index.h"
#include "metrics_reference.h"
#include "parallel.h"
#include "stage_diagnostics.h"
#include "stages/clean_mesh.h"
#include "stages/estimate.h"
#include "stages/extract_quads.h"
#include "stages/field_pipeline.h"
#include "stages/parameterize.h"
#include "stages/size_field.h"
#include "stages/register_scans.h"
#include "stages/relax_quads.h"
#include "stages/sheets.h"
#include "stages/subsample.h"
#include "stages/surface_projection.h"
#include "stages/surrogate_mesh.h"
#include "stages/working_cloud.h"
#include "topology_guard.h"

namespace quadcloud {
namespace {

// A target edge shorter than this many point spacings aliases the grid (ENGINE.md pitfalls).
constexpr double kMinEdgeInSpacings = 3.0;
// A non-orientable band's seam (OrientationReport::seam_*) crosses the band: at least this many target
// edges long, or the mesh does not resolve it (the Moebius strip of bench/sweep_unseen.py, 0.8
// across: 4.6 edges at 100 quads, 12 at 1000).
constexpr double kSeamMinEdges = 2.0;
// A result's separate pieces that pass within this many point spacings of each other at a cloud point
// near an acute crease (its distances to both summed), at kTornCreaseMinPoints such points or more and
// kTornCreaseMinShare of those near the crease, are the crease torn apart (torn_crease). Cones on their
// base, seeds 3-39: torn meshes 59-2829 points of 3728-6333 (1.0-50%), torn references 6-57 of 681-1273
// surrogate vertices (0.8-8%). Two spheres 2 spacings apart (no crease points there, so not tested):
// their meshes come within 1 spacing of each other at 15 cloud points of 20000 (within 2: 89; the
// projection draws the vertices facing the gap toward the other sphere's points).
constexpr double kTornCreaseSpacings = 1.0;
constexpr int kTornCreaseMinPoints = 3;
constexpr double kTornCreaseMinShare = 0.005;
// Whether `torn` of `near` points near a crease between two pieces are the crease torn apart.
bool torn_crease(int torn, std::size_t near) {
  return torn >= kTornCreaseMinPoints && torn >= kTornCreaseMinShare * static_cast<double>(near);
}
// A target edge shorter than this many noise sigmas follows the noise, not the surface. Measured on
// spheres, tori, a double torus and an open cylinder with Gaussian noise of 1-2 point spacings and on
// CGAL's noisy sphere: at 4 all came out with the right topology but with up to 20 flipped parameter
// triangles left, at 5 with at most 12 (at 6 none); 3 (no noise clamp) broke most of them apart.
constexpr double kMinEdgeInNoise = 5.0;
// A boundary loop of the quad mesh is a real boundary when most of its vertices lie within this
// many target edges of a boundary vertex of the surrogate (at 1, a thin tube's end loop, 4-6 edges
// around, lay farther in places and was capped: 20k points of radius 0.05, 4 of 24 seeds at 1000
// quads, now 3; the 32 compare cases and the 97 of sweep_unseen.py mesh the same).
constexpr double kBoundaryMatchInEdges = 1.5;
// The surrogate mesh is sampled at this fraction of the target edge length.
constexpr double kSurrogateSpacingPerEdge = 0.5;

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
// Coverage: a result leaves the cloud's surface uncovered when more than kMaxUncoveredShare of the
// distance probes that lie on a sampled sheet (their kUncoveredDenseNeighbours-th nearest point within
// kUncoveredDenseSpacings point spacings: not a stray outlier) are farther from the mesh than the
// larger of kUncoveredInEdges target edges and kUncoveredInReference coarse reference spacings (4 noise
// sigmas on a noisy cloud). It is asked only where the references are in doubt (references_in_doubt).
// Parts a few point spacings across that the references read closed (the 5 handles of `gen_cloud
// pretzel_thin 40000`, tubes 3.85 point spacings across) are then dropped from the mesh: 8-10% of its
// probes lie farther, at 300 and 1000 quads; on every bench model (default and 10000 quads), the
// generated shapes, and pretzel (seeds 1-8, 300 and 1000 quads) and holey_plate (1, 2, 4, 7; 1500
// and 5000) at most 0.11% lie farther than one edge (torus 20k --noise 0.03).
constexpr double kMaxUncoveredShare = 0.01;
constexpr double kUncoveredInEdges = 1.0;
constexpr double kUncoveredInReference = 2.0;
constexpr int kUncoveredDenseNeighbours = 8;
constexpr double kUncoveredDenseSpacings = 3.0;
// Noise-limited runs (the asked edge below kMinEdgeInNoise sigmas): a result whose distance probes lie
// farther from it than this many noise sigmas (RMS) cuts the surface's curves, not its noise, and is
// meshed finer (down to kMinEdgeInNoiseRefined). `gen_cloud torus 100000 --noise 0.03` (sigma 30% of
// the tube's radius; the tube about 3.5 edges of 5 sigmas around): 1.68 sigmas, 32 faces, angles
// 30 deg RMS; at 3 sigmas 82 faces, 1.07. Every other noisy cloud measured: 0.97-1.15 (CGAL's noisy
// sphere 1.03, noisy_ellipsoid 3k-100k 0.99-1.15, spheres and tori of noise 0.003-0.02 0.97-1.12).
constexpr double kMaxFitInNoise = 1.25;
// The reference is the surrogate itself when that is at most this much coarser.
constexpr double kReferenceReuse = 1.2;
// The graded run (after a refined run kept the topology): the size field (size_field.h) from the
// refined edge up to the asked one, this many local feature sizes, growing by at most this much per
// unit distance; vertices nearer than this many surrogate spacings never count as across a thin part.
constexpr double kGradedFeatureFactor = 1.0;
constexpr double kGradedGradation = 0.5;
constexpr double kGradedExcludeSpacings = 1.0;
// A quad of the graded result is "fine" when its mean edge is at most this many refined edges.
constexpr double kGradedFineEdges = 1.25;

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point start) { return std::chrono::duration<double>(Clock::now() - start).count(); }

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

// Stage 1's result, what every run reads: the cleaned cloud in normalized units, its search tree, and
// its sampling density and noise.
struct PreparedCloud {
  const PointCloud* input = nullptr;       // as given to quadrangulate(), for the metrics
  const InputSummary* summary = nullptr;   // of a streamed input, or null
  PointCloud points;                       // cleaned, near-duplicates merged, normalized
  Normalization norm;
  KnnIndex index;                          // over `points`
  SamplingEstimate sampling;               // the area from a streamed input's reservoir, or from the noise fit
  NoiseEstimate noise;
  bool noisy = false;                      // noise sigma over kNoiseSignificantSpacings point spacings
  std::size_t sampled_from = 0;            // noisy and meshed from a sample: the cloud's points, else 0
  double noise_fit_radius = 0;             // noisy: kNoiseFitRadius sigmas, the radius of the denoising fits
  Diagnostics diagnostics;                 // stage 1's: cleaning, timings, counts, a two-sheet warning
  // Two sheets closer than the sampling resolves that came apart point by point (sheets.h): the
  // indices into `points` of each, meshed on their own (mesh_sheets()); else empty.
  std::vector<std::vector<int32_t>> sheets;

  double spacing() const { return sampling.spacing_median; }
  double sigma() const { return noise.sigma; }
  FullCloud full() const { return FullCloud{points, index, spacing(), noisy, noise_fit_radius}; }
  // The start of every run's diagnostics.
  void export_to(Diagnostics& diag) const {
    diag.cleaning = diagnostics.cleaning;
    diag.timings.insert(diag.timings.end(), diagnostics.timings.begin(), diagnostics.timings.end());
    diag.warnings.insert(diag.warnings.end(), diagnostics.warnings.begin(), diagnostics.warnings.end());
    for (const auto& [name, value] : diagnostics.counts) diag.counts[name] = value;
  }
};

std::string fixed(double x, int digits) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*g", digits, x);
  return buf;
}

// The warning of a cloud meshed as the sheets it came apart into (`scale`: input units per normalized).
std::string sheets_split_message(const NoiseEstimate& noise, double spacing, const SheetSplit& split, double scale) {
  const double gap = 2 * noise.sigma;
  std::string sizes;
  for (const std::vector<int32_t>& sheet : split.sheets) sizes += (sizes.empty() ? "" : ", ") + std::to_string(sheet.size());
  return "the points lie on " + std::to_string(split.sheets.size()) + " sheets about " + fixed(gap * scale, 3) +
         " apart (" + fixed(gap / spacing, 2) + " point spacings; fit residual kurtosis " + fixed(noise.kurtosis, 2) +
         " where noise gives about 3): the neighbourhoods of " + std::to_string(split.straddling_points) +
         " points straddle them, the points were told apart by the side of their neighbourhood's fit they lie on, " +
         "and each sheet was meshed on its own (" + sizes + " points)";
}

// Why a cloud whose normals flip along a seam from boundary to boundary (OrientationReport::seam_*,
// in the unit frame of `field`) cannot be meshed (`scale`: input units per normalized unit).
std::string non_orientable_message(const FieldHalfway& field, const Normalization& norm) {
  const OrientationReport& o = field.result.orientation;
  const Vec3 centre = norm.to_input(o.seam_centre * field.diagonal + field.center);
  return "the surface is not orientable (a Moebius-like band): its normals flip along a closed path around it, " +
         std::string("at a seam of ") + std::to_string(o.seam_edges) + " neighbour pairs across it, " +
         fixed(o.seam_length * field.diagonal * norm.scale, 3) + " long (" + fixed(o.seam_length_spacings, 3) +
         " point spacings), from the cloud's boundary to its boundary, near (" + fixed(centre.x(), 4) + ", " +
         fixed(centre.y(), 4) + ", " + fixed(centre.z(), 4) +
         "); an oriented quad mesh cannot describe it: it would come out cut open across the band there. Cut the "
         "cloud open where it should be split, or ask for uniform_size to mesh it anyway";
}

// Stage 1: clean, check, normalize to a unit bounding-box diagonal; the sampling density and the
// noise (stages/estimate.h). Near-duplicates (registered scans that overlap, re-exported points) are
// merged into one point each: they spoil every neighbourhood otherwise (a sphere with each point
// tripled 1e-7 apart came out in 20 pieces). Two sheets closer than the sampling resolves are told
// apart point by point (sheets.h) and meshed one by one (mesh_sheets()); when they do not come
// apart, the cloud fails here (with uniform_size: a warning).
StatusOr<PreparedCloud> prepare_cloud(const PointCloud& input, const InputSummary* summary,
                                      const QuadrangulateOptions& options, Progress* progress) {
  Diagnostics diag;
  StageClock clock(diag);
  PointCloud cloud = input;
  diag.cleaning = clean_point_cloud(cloud);
  QC_RETURN_IF_ERROR(check_geometry(cloud));
  const double resolution = float32_resolution(cloud);
  const BoundingBox box = bounding_box(cloud.positions);
  const Normalization norm{(box.min + box.max) / 2, box.diagonal()};
  for (Vec3& p : cloud.positions) p = (p - norm.centre) / norm.scale;
  QC_RETURN_IF_ERROR(check_progress(progress, "clean", 1.0));
  clock.lap("clean");
  // Several scans: registered to each other (or, turned off, only measured for the advice below).
  std::optional<ScanRegistration> registration;
  std::vector<uint32_t> scan_of;  // several scans: each point's, through the merges below
  if (cloud.has_scan_index()) {
    QC_ASSIGN_OR_RETURN(registration, register_scans(cloud.positions, cloud.normals, cloud.scan_index, progress,
                                                     options.register_scans));
    if (registration->scans.size() < 2) registration.reset();
    if (registration && options.register_scans) {
      report_registration(*registration, norm.scale, diag);
      clock.lap("register");
    }
    scan_of = std::move(cloud.scan_index);
    cloud.scan_index.clear();
  }
  const auto keep_scans = [&scan_of](std::vector<int32_t> keep) {
    if (scan_of.empty()) return;
    std::sort(keep.begin(), keep.end());
    std::vector<uint32_t> kept;
    kept.reserve(keep.size());
    for (int32_t i : keep) kept.push_back(scan_of[i]);
    scan_of = std::move(kept);
  };

  QC_ASSIGN_OR_RETURN(KnnIndex index, KnnIndex::build(cloud.positions));
  SamplingEstimate sampling = estimate_sampling(index);
  if (sampling.near_duplicate_probes > 0) {
    SubsampleOptions merge;
    merge.spacing = kNearDuplicate;
    merge.max_normal_angle_deg = 180;
    QC_ASSIGN_OR_RETURN(std::vector<int32_t> keep, subsample_poisson(cloud, merge, progress));
    diag.counts["near_duplicates_merged"] = static_cast<double>(cloud.size() - keep.size());
    keep_scans(keep);
    cloud = subset(cloud, std::move(keep));
    QC_RETURN_IF_ERROR(check_geometry(cloud));
    QC_ASSIGN_OR_RETURN(index, KnnIndex::build(cloud.positions));
    sampling = estimate_sampling(index);
  }
  if (sampling.paired_probes >= kPairedShare * static_cast<double>(sampling.probes)) {
    // Pairs (kPairSpacings): merged into one point each, or every spacing (the area, the edge, the
    // working cloud's) would read that of the sites' twins.
    SubsampleOptions merge;
    merge.spacing = kPairSpacings * sampling.spacing_median;
    merge.max_normal_angle_deg = 180;
    QC_ASSIGN_OR_RETURN(std::vector<int32_t> keep, subsample_poisson(cloud, merge, progress));
    diag.counts["near_pairs_merged"] = static_cast<double>(cloud.size() - keep.size());
    diag.counts["near_pairs_share"] = static_cast<double>(sampling.paired_probes) / static_cast<double>(sampling.probes);
    keep_scans(keep);
    cloud = subset(cloud, std::move(keep));
    QC_RETURN_IF_ERROR(check_geometry(cloud));
    QC_ASSIGN_OR_RETURN(index, KnnIndex::build(cloud.positions));
    sampling = estimate_sampling(index);
  }
  const double spacing = sampling.spacing_median;
  if (resolution > kCoarseResolutionSpacings * spacing * norm.scale) {
    // Quantized coordinates: what is meshed would be the float32 lattice, not the surface.
    const std::string message = "the coordinates are float32 values with a step of " + fixed(resolution, 3) +
                                " at their largest (" + fixed(std::max(box.min.cwiseAbs().maxCoeff(), box.max.cwiseAbs().maxCoeff()), 3) +
                                "), " + fixed(resolution / (spacing * norm.scale), 3) + " point spacings (" +
                                fixed(spacing * norm.scale, 3) +
                                "): the points lie on that lattice, not on their surface; store the cloud as doubles or "
                                "translated near the origin";
    if (!options.uniform_size) return Status(StatusCode::kDegenerateInput, "input", message);
    diag.warnings.push_back(message + "; uniform_size meshes the lattice");
  }
  std::optional<KnnIndex> probe_index;
  std::size_t sampled_from = 0;
  if (summary != nullptr && summary->probes.size() >= kMinAreaProbes) {
    // A streamed cloud was voxel-thinned: its spacing is the voxels', more regular than a scan's,
    // and overstates the area (by about a fifth on a tube). The reservoir is a uniform sample of every
    // input point, on which the same estimator measures the area as on the whole cloud.
    std::vector<Vec3> probes;
    probes.reserve(summary->probes.size());
    for (const Vec3& p : summary->probes) probes.push_back((p - norm.centre) / norm.scale);
    QC_ASSIGN_OR_RETURN(KnnIndex probes_index, KnnIndex::build(std::move(probes)));
    sampling.area = estimate_sampling(probes_index).area;
    probe_index.emplace(std::move(probes_index));
  }
  NoiseEstimate noise = estimate_noise(index);
  if (probe_index && noise.sigma > kNoiseSignificantSpacings * spacing) {
    // Noisy and voxel-thinned: one point per voxel flattens the noise across the surface (the noisy
    // ellipsoid at 3M points, voxels of a fifth of sigma: 0.086 for 0.05, kurtosis 2.3), the
    // reservoir samples it as it is.
    // When the reservoir holds as many points as the noise makes useful (kNoiseMaxPointsPerSigma2),
    // it is the cloud meshed.
    noise = estimate_noise(*probe_index);
    const double reservoir = static_cast<double>(probe_index->size());
    if (noise.sigma * noise.sigma >= kNoiseMaxPointsPerSigma2 * noise.area_per_point) {
      sampled_from = static_cast<std::size_t>(summary->points);
      cloud = PointCloud();
      cloud.positions = probe_index->points();
      index = std::move(*probe_index);
      sampling.spacing_median = estimate_sampling(index).spacing_median;
      diag.counts["noise_meshed_from_reservoir"] = reservoir;
    } else {
      noise.area_per_point *= reservoir / static_cast<double>(index.size());
    }
  }
  // Noisy: the local fits that follow (working cloud, surrogate, final projection) average over a
  // radius set by the noise, not by the point spacing. And the spacing is measured in 3D across
  // the noise, so the area it implies is too large (2-4x at 1-2 spacings of noise): the noise fit's
  // in-plane neighbourhood gives it instead.
  const bool noisy = noise.sigma > kNoiseSignificantSpacings * spacing;
  bool two_sheets = lies_on_two_sheets(noise, spacing);
  std::string layers_note;
  if (two_sheets || may_lie_on_sheets(noise, spacing)) {
    // Told apart point by point, each sheet is meshed on its own, prepared again (its own spacing
    // and noise): this cloud is only measured against.
    const Clock::time_point split_start = Clock::now();
    QC_ASSIGN_OR_RETURN(SheetSplit split, split_sheets(index, progress));
    // Layers that each come from scans of their own: one surface seen twice, not sheets (refused
    // below, with the scans' disagreement).
    const bool scans_apart = scan_of.size() == index.size() && sheets_are_scans(split, scan_of);
    if (scans_apart) {
      two_sheets = true;
      layers_note = "; each layer comes from scans of its own";
    }
    if (split.sheets.size() >= 2 && !scans_apart) {
      diag.warnings.push_back(sheets_split_message(noise, spacing, split, norm.scale));
      diag.counts["sheets_meshed"] = static_cast<double>(split.sheets.size());
      diag.counts["sheets_straddling_points"] = static_cast<double>(split.straddling_points);
      diag.counts["sheets_reassigned_points"] = static_cast<double>(split.reassigned_points);
      diag.counts["sheets_dropped_points"] = static_cast<double>(split.dropped_points);
      diag.counts["point_spacing_median"] = spacing * norm.scale;
      diag.counts["noise_sigma_estimate"] = noise.sigma * norm.scale;
      diag.counts["noise_kurtosis"] = noise.kurtosis;
      QC_RETURN_IF_ERROR(check_progress(progress, "sampling", 1.0));
      const double split_seconds = seconds_since(split_start);
      clock.lap("sampling");
      diag.timings.back().seconds -= split_seconds;
      diag.timings.push_back({"sheets", split_seconds});
      return PreparedCloud{&input, summary, std::move(cloud), norm, std::move(index), sampling, noise, noisy,
                           sampled_from, 0.0, std::move(diag), std::move(split.sheets)};
    }
    const double straddling_share = static_cast<double>(split.straddling_points) / static_cast<double>(index.size());
    diag.counts["sheets_straddling_share"] = straddling_share;
    if (!two_sheets && straddling_share >= kSheetStraddlingShare) {
      two_sheets = true;
      layers_note = "; the neighbourhoods of " + fixed(100 * straddling_share, 3) +
                    "% of the points straddle two layers that do not come apart (they meet, or noise joins them)";
    }
  }
  if (two_sheets) {
    // Meshing them as one would be a silent bad mesh.
    std::string message = two_sheets_message(noise, spacing, index.size(), norm.scale) + layers_note;
    if (registration) message += misregistered_advice(*registration, options.register_scans, norm.scale);
    if (!options.uniform_size) return Status(StatusCode::kDegenerateInput, "topology", message);
    diag.warnings.push_back(message + "; uniform_size meshes them as one noisy surface");
    diag.counts["topology_mismatch"] = 1;
  }
  // Noisy and denser than the fits can use (kNoiseMaxPointsPerSigma2): meshed from a sample of that
  // density, whatever the cloud's (its spacing measured again; the noise is the cloud's).
  const double keep_fraction = std::max(kNoiseMaxPointsPerSigma2 * noise.area_per_point / (noise.sigma * noise.sigma),
                                        kNoiseMinSamplePoints / static_cast<double>(cloud.size()));
  if (noisy && keep_fraction < 1) {
    std::vector<int32_t> keep;
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      if (kept_in_sample(i, keep_fraction)) keep.push_back(static_cast<int32_t>(i));
    }
    noise.area_per_point *= static_cast<double>(cloud.size()) / static_cast<double>(keep.size());
    diag.counts["noise_sample_points"] = static_cast<double>(keep.size());
    if (sampled_from == 0) sampled_from = summary != nullptr ? static_cast<std::size_t>(summary->points) : cloud.size();
    cloud = subset(cloud, std::move(keep));
    QC_ASSIGN_OR_RETURN(index, KnnIndex::build(cloud.positions));
    sampling.spacing_median = estimate_sampling(index).spacing_median;
  }
  if (noisy) sampling.area = noise.area_per_point * static_cast<double>(index.size());
  diag.counts["surface_area_estimate"] = sampling.area * norm.scale * norm.scale;
  diag.counts["point_spacing_median"] = sampling.spacing_median * norm.scale;
  diag.counts["noise_sigma_estimate"] = noise.sigma * norm.scale;
  diag.counts["noise_fit_neighbours"] = kNoiseScales[noise.scale];
  if (noise.thinning > 1) diag.counts["noise_fit_thinning"] = noise.thinning;
  diag.counts["noise_kurtosis"] = noise.kurtosis;
  QC_RETURN_IF_ERROR(check_progress(progress, "sampling", 1.0));
  clock.lap("sampling");
  const double noise_fit_radius = noisy ? kNoiseFitRadius * noise.sigma : 0.0;
  return PreparedCloud{&input, summary, std::move(cloud), norm, std::move(index), sampling, noise, noisy,
                       sampled_from, noise_fit_radius, std::move(diag), {}};
}

// One run of the pipeline at one edge length, and what the topology guard keeps between runs.
struct Attempt {
  double edge = 0;                       // in: the edge to use (normalized), 0 = from the options
  double noise_floor = kMinEdgeInNoise;  // in: h is at least this many noise sigmas
  // in/out: the cloud's topology at kReferenceSpacings and at kReferenceFineSpacings (computed by the
  // first run); a result must match one of them, and the coarser one says where real boundaries are.
  std::optional<CloudTopology> reference, fine_reference;
  double h = 0;                          // out: the edge used
  double uncovered = 0;                  // out: the share of the cloud the result leaves uncovered (kMaxUncoveredShare)
  double fit_rms = 0;                    // out: the RMS distance of the distance probes to the result (normalized)
  bool noise_limited = false;            // in: the asked edge was raised to kMinEdgeInNoise sigmas (kMaxFitInNoise)
  // in: > 0 for the guard's graded run: the parameterization follows a size field from the edge h up
  // to this one (size_field.h); out: that field's figures.
  double graded_max_edge = 0;
  SizeField size_field;
  // out: full-cloud points near an acute crease (OrientedCloud::crease), at the last run.
  std::size_t crease_points = 0;
  // out: of those, how many lie within kTornCreaseSpacings of two separate pieces of the result at
  // once (its pieces meet along the crease: the edge torn apart, not two surfaces).
  int torn_crease_points = 0;
  // out: how the result's boundary loops follow the real loops of each reference (match_boundary_loops).
  LoopMatch loops, fine_loops;
};

// A reference whose closed pieces do not each face one way (bounds_solids) is no reading of the
// cloud: its orientation crossed between two sheets closer than the sampling resolves and it meshed
// them as one. Two unit spheres touching at a point (20k points, 1000 quads): the normals of one sphere
// came out inward, the two met with their normals alike at the contact, and the coarse reference,
// one genus-2 piece, faced out of its solid on one sphere and into it on the other (48% of its probes);
// main returned that genus-2 piece with exit 0 (bench/sweep_unseen.py two_spheres_touch). A reading
// is only taken from a reference that bounds solids.
const CloudTopology* usable(const std::optional<CloudTopology>& reference) {
  return reference && bounds_solids(*reference) ? &*reference : nullptr;
}
// Whether `t` has the cloud's topology as the attempt's references read it: either reference's, or
// only the fine one's when the coarse reading depends on its bridges and the fine one's does not
// (the coarse reference then cannot tell the cloud's handles from gaps it bridged: the pretzel of
// 24000 points, seed 7, was returned with genus 0 for 3, the coarse reference's bridged reading), or
// when the coarse one is no reading (usable).
bool fine_reference_decides(const Attempt& attempt) {
  const CloudTopology* fine = usable(attempt.fine_reference);
  if (fine == nullptr) return false;
  if (usable(attempt.reference) == nullptr) return true;
  const CloudTopology& coarse = *attempt.reference;
  return bridges_change_reading(coarse) && (fine->components != coarse.components || fine->genus() != coarse.genus());
}
// Whether neither reference is a reading (usable): no mesh is the cloud's surface by matching them,
// at any edge. The touching spheres above: the fine reference faced both ways too (49% of its
// probes), and read genus 3 (2 without its bridges, the mesh's reading).
bool references_undecided(const Attempt& attempt) {
  return usable(attempt.reference) == nullptr && usable(attempt.fine_reference) == nullptr;
}
// Whether the references leave the cloud's topology in doubt: the coarse one's bridges change its
// reading and so do the fine one's (pretzel_thin 40k: chi 0 in 2 pieces, chi 114 in 57 without its
// bridges; chi 2, chi 16 in 8 pieces without them). A reading that holds without its bridges is what
// the sampling resolves (armadillo-100k's fine reference, chi 2): parts a coarse mesh leaves out there
// are detail below its edge (at 300 quads 3.5-4.1% of its probes lie farther than its edge), not
// topology.
// Also when they leave parts of the cloud out (CloudTopology::uncovered over kMaxUncoveredShare):
// pretzel_thin at 10k points, tubes 1.9 point spacings across, read chi 2 without a bridge in doubt,
// 9.9% of the cloud off the coarse reference (every bench model: at most 0.05%, the fine references
// 0; pretzel_thin 40k 0.3% and 2.4%, its bridges in doubt).
bool reference_in_doubt(const CloudTopology& reference) {
  return bridges_change_reading(reference) || reference.uncovered > kMaxUncoveredShare || !bounds_solids(reference);
}
bool references_in_doubt(const Attempt& attempt) {
  return reference_in_doubt(*attempt.reference) &&
         (!attempt.fine_reference || reference_in_doubt(*attempt.fine_reference));
}
// Whether a noise-limited attempt's result follows the surface within its noise (kMaxFitInNoise).
bool follows_surface(const Attempt& attempt, double sigma) {
  return !attempt.noise_limited || attempt.fit_rms <= kMaxFitInNoise * sigma;
}
// Whether the attempt's result covers the cloud where its references are in doubt (kMaxUncoveredShare).
bool covers_cloud(const Attempt& attempt) {
  return !references_in_doubt(attempt) || attempt.uncovered <= kMaxUncoveredShare;
}
// Whether `t`, in fewer pieces than `reference` whose pieces meet along an acute crease, has its genus
// and loops (the pieces joined along the crease).
bool torn_reference_matches(const TopologyReport& t, const CloudTopology& reference) {
  return reference.torn_crease_points > 0 && bounds_solids(reference) && t.manifold() &&
         t.components < reference.components && t.boundary_loops == reference.boundary_loops &&
         2 * t.components - t.euler - t.boundary_loops ==
             2 * reference.components - reference.euler - reference.boundary_loops;
}
// Whether the fine reference's unbridged reading may leave out fragments (topology_matches'
// `fragments`): where the coarse reading has at least its handles. Coarser, a gap of the sampling is
// bridged more often and a thin handle resolved less: camelhead's ear read genus 1-5 at the coarse
// spacing for 0-3 at the fine one in 8 orders; holey-plate-1000's through-holes 13 for 16, and
// pretzel-seed7-300's tubes 0 for 3, handles the fine reading keeps with its bridges.
bool fine_fragments_read(const Attempt& attempt) {
  return attempt.fine_reference && attempt.reference->genus() >= attempt.fine_reference->genus();
}
bool matches_references(const TopologyReport& t, const Attempt& attempt) {
  if (references_undecided(attempt)) return false;
  // Pieces that meet along an acute crease are its faces come apart (a cone on its base, seed 14 of
  // 3-39: the base and the side as two closed pieces, chi 4, both references reading 2 pieces too).
  if (attempt.torn_crease_points > 0 && torn_crease(attempt.torn_crease_points, attempt.crease_points)) return false;
  // Along an acute crease a mesh loop the references do not have is the edge torn open (the genus
  // stays that of the surface: a slit along the rim of a cone of height 0.5 on its base, chi 1 with
  // 1 loop for chi 2, passed).
  if (attempt.crease_points > 0 &&
      t.boundary_loops > std::max(attempt.reference->boundary_loops,
                                  attempt.fine_reference ? attempt.fine_reference->boundary_loops : 0)) {
    return false;
  }
  // ... and the fine reference decides there: the coarse one's surrogate, at 2.5 point spacings,
  // joins the faces of an acute edge in places only (a cone on its base read 2 or 3 pieces), with
  // no more pieces than the coarse one (two spheres touching at a point, whose gap near it reads as
  // acute creases: the fine reference read 3 pieces for the coarse one's 1, and so did the mesh).
  // ... and a reference whose pieces meet along the crease read its faces apart there (both of seed
  // 14's read the cone's base and side as 2 pieces): a result in fewer pieces of the same genus and
  // loops, not torn itself, is its reading.
  if (attempt.crease_points > 0 && (torn_reference_matches(t, *attempt.reference) ||
                                    (usable(attempt.fine_reference) != nullptr &&
                                     torn_reference_matches(t, *attempt.fine_reference)))) {
    return true;
  }
  // A reading matches only when the result joins none of its real loops (match_boundary_loops): a band
  // torn across keeps the genus and the components.
  const bool fragments = fine_fragments_read(attempt);
  const auto fine_matches = [&] { return topology_matches(t, *attempt.fine_reference, fragments) && attempt.fine_loops.ok(); };
  if (attempt.crease_points > 0 && usable(attempt.fine_reference) != nullptr) {
    return t.components <= attempt.reference->components && fine_matches();
  }
  if (fine_reference_decides(attempt)) return fine_matches();
  // Where neither decides, a loop is real when either reading has it (a reading that counts a rim as a
  // gap only lacks the evidence). Not where the fine one decides: pretzel 24000 at 1000 quads, whose
  // bridged coarse reading has a real loop on the closed pretzel.
  const CloudTopology* fine = usable(attempt.fine_reference);
  const bool loops_kept = (usable(attempt.reference) == nullptr || attempt.loops.ok()) &&
                          (fine == nullptr || attempt.fine_loops.ok());
  return loops_kept && (topology_matches(t, *attempt.reference) || (fine != nullptr && topology_matches(t, *fine, fragments)));
}

// The target edge length h of a run (normalized units): from the options, or the guard's edge; never
// below kMinEdgeInSpacings point spacings nor the attempt's noise floor (with a warning each).
double choose_edge(const PreparedCloud& cloud, const QuadrangulateOptions& options, const Attempt& attempt,
                   Diagnostics& diag) {
  const double spacing = cloud.spacing(), sigma = cloud.sigma(), scale = cloud.norm.scale;
  double h = options.target_edge_length / scale;
  if (!(h > 0)) h = std::sqrt(cloud.sampling.area / std::max(1, options.target_faces));
  if (attempt.edge > 0) h = attempt.edge;
  if (h < kMinEdgeInSpacings * spacing) {
    diag.warnings.push_back("target edge length raised to " + std::to_string(kMinEdgeInSpacings) +
                            " point spacings (" + std::to_string(kMinEdgeInSpacings * spacing * scale) +
                            "): a shorter edge aliases on this sampling density");
    h = kMinEdgeInSpacings * spacing;
  }
  if (h < attempt.noise_floor * sigma) {
    diag.warnings.push_back("target edge length raised to " + std::to_string(attempt.noise_floor) +
                            " noise sigmas (" + std::to_string(attempt.noise_floor * sigma * scale) +
                            "): the cloud's noise (sigma " + std::to_string(sigma * scale) +
                            ") hides shorter features");
    h = attempt.noise_floor * sigma;
  }
  diag.counts["target_edge_length"] = h * scale;
  return h;
}

// Work on a second thread beside the main thread's stages: started under the caller's worker limit,
// stopped on cancellation and when the run returns early (the destructor waits for it).
template <typename R>
class SideTask {
 public:
  explicit SideTask(Progress* progress) : side_progress_(progress) {}
  ~SideTask() { SideProgress::StopOnExit stop(side_progress_); }  // stops it; then future_ waits
  SideTask(const SideTask&) = delete;
  SideTask& operator=(const SideTask&) = delete;

  // Runs body(progress) on a thread of its own.
  template <typename F>
  void start(F body) {
    const int limit = t_worker_limit;
    future_ = std::async(std::launch::async, [this, limit, body = std::move(body)]() -> R {
      ScopedWorkerLimit same(limit);
      return body(&side_progress_);
    });
  }
  bool started() const { return future_.valid(); }
  R wait() { return future_.get(); }

 private:
  SideProgress side_progress_;
  std::future<R> future_;
};

// Stages 4-6 (curvature, cross field, singularities) need the working cloud and its normals; the
// transfer and the surrogate (stage 7) need the normals but not the field, and stages 7-9 only its
// directions (the surrogate's guide), not its singularities. With two workers or more they run
// beside the main thread, the singularities beside stages 7-9.
class FieldDirections {
 public:
  explicit FieldDirections(Progress* progress) : progress_(progress), side_(progress) {}

  // Starts them (or runs them here, with their status, on one worker).
  Status start(FieldHalfway& halfway, const FieldOptions& options) {
    if (worker_count() < 2) return compute_field_directions(halfway, options, progress_);
    ready_ = directions_ready_.get_future();
    side_.start([&halfway, &options, this](Progress* side) {
      const Status status = compute_field_directions(halfway, options, side, [this] { announce(true); });
      announce(false);  // no-op when the directions were announced
      return status;
    });
    return Status::ok();
  }
  // Once the directions (d1) are there: ok, or the status the stages ended with before them.
  Status wait_directions() {
    if (!ready_.valid()) return Status::ok();
    if (ready_.get()) return Status::ok();
    return side_.wait();
  }
  // Their status once they are all done.
  Status wait() { return side_.started() ? side_.wait() : Status::ok(); }

 private:
  // Tells wait_directions() once, whether the directions are there (else the stages ended before).
  void announce(bool ready) {
    if (announced_.exchange(true)) return;
    directions_ready_.set_value(ready);
  }
  Progress* progress_;
  std::promise<bool> directions_ready_;
  std::future<bool> ready_;
  std::atomic<bool> announced_{false};
  SideTask<Status> side_;
};

SurrogateOptions surrogate_options(const PreparedCloud& cloud, double spacing, const OrientedCloud& oriented) {
  SurrogateOptions options;
  options.spacing = spacing;
  if (!oriented.crease.empty()) options.crease = &oriented.crease;
  if (cloud.noisy) options.fit_radius = std::max(options.fit_radius, kSurrogateFitInNoise * cloud.sigma() / spacing);
  return options;
}

// The cloud's topology at the resolution it supports (topology_guard.h): the coarse reference at
// level 1 (kReferenceSpacings), the fine one at level 0. The run's surrogate (at spacing `s`, edge `h`)
// when it is about that fine; else a surrogate of its own, with its own normals, from working points
// at the reference spacing: normals oriented on the coarse working cloud of a long edge are wrong
// around features that edge cannot resolve.
double reference_spacing(const PreparedCloud& cloud, int level, double h) {
  const double area = cloud.sampling.area;
  double s_ref = std::max((level == 0 ? kReferenceFineSpacings : kReferenceSpacings) * cloud.spacing(),
                          std::sqrt(area / std::max(kReferenceMaxSamples, kReferenceSamplesPerQuad * area / (h * h))));
  if (cloud.noisy) s_ref = std::max(s_ref, kReferenceInNoise * cloud.sigma());
  return s_ref;
}

// Whether the reference at `level` is the run's surrogate (at spacing `s`, edge `h`) itself.
bool reference_is_surrogate(const PreparedCloud& cloud, int level, double h, double s) {
  const double s_ref = reference_spacing(cloud, level, h);
  return s <= kReferenceReuse * s_ref && s * kReferenceReuse >= s_ref;
}

// `reference` with its torn_crease_points: of its surrogate's vertices near an acute crease, those within
// kTornCreaseSpacings point spacings of two of its pieces at once.
CloudTopology with_torn_creases(CloudTopology reference, const SurrogateMesh& surrogate, double spacing) {
  if (reference.components < 2 || surrogate.crease.empty()) return reference;
  std::vector<Vec3> near_crease;
  for (std::size_t v = 0; v < surrogate.crease.size(); ++v) {
    if (surrogate.crease[v]) near_crease.push_back(surrogate.mesh.vertices[v]);
  }
  const int torn = points_between_pieces(surrogate.mesh, near_crease, kTornCreaseSpacings * spacing, nullptr);
  reference.torn_crease_points = torn_crease(torn, near_crease.size()) ? torn : 0;
  return reference;
}

StatusOr<CloudTopology> reference_topology(const PreparedCloud& cloud, int level, double h,
                                           const SurrogateMesh& surrogate, double s, Progress* progress) {
  const double s_ref = reference_spacing(cloud, level, h);
  if (reference_is_surrogate(cloud, level, h, s)) {
    return with_torn_creases(topology_of(surrogate, s, &cloud.index), surrogate, cloud.spacing());
  }
  const FullCloud full = cloud.full();
  const double h_ref = s_ref / kSurrogateSpacingPerEdge;  // the edge whose surrogate has that spacing
  QC_ASSIGN_OR_RETURN(PointCloud working, make_working_cloud(full, s_ref, progress));
  QC_ASSIGN_OR_RETURN(FieldHalfway half, compute_field_normals(working, working_field_options(full, h_ref), progress));
  QC_ASSIGN_OR_RETURN(OrientedCloud oriented, transfer_normals(full, working, half.result, h_ref));
  SurrogateMesh built;
  QC_ASSIGN_OR_RETURN(CloudTopology reference, estimate_cloud_topology(oriented.cloud, cloud.index,
                                                                       surrogate_options(cloud, s_ref, oriented),
                                                                       progress, &built));
  return with_torn_creases(std::move(reference), built, cloud.spacing());
}

// Stages 7-9 on the surrogate (parameterize.h): its field, guided by the cloud's (each surrogate vertex
// takes its cloud point's cross direction, which the kNN-graph field already made smooth everywhere,
// flat regions included), the cut, the seamless parameterization, the quads. They run in grid units
// (the target edge is 1), which keeps their tolerances scale-free; the quads come back in the cloud's.
StatusOr<ParamResult> parameterize_surrogate(const SurrogateMesh& surrogate, const std::vector<int32_t>& nearest_working,
                                             const FieldResult& field, double h, const QuadrangulateOptions& options,
                                             std::vector<double> face_scale, Progress* progress) {
  const std::size_t nv = surrogate.mesh.vertex_count();
  std::vector<Vec3> normals(nv), guide(nv);
  std::vector<double> weights(nv, 1.0);
  for (std::size_t v = 0; v < nv; ++v) {
    normals[v] = surrogate.normals[v];
    guide[v] = field.d1[nearest_working[surrogate.source[v]]];
  }
  Mesh grid_mesh = surrogate.mesh;
  for (Vec3& p : grid_mesh.vertices) p /= h;
  ParamOptions param_options;
  param_options.target_edge_length = 1.0;
  param_options.pure_quad = options.pure_quad;
  param_options.alignment *= options.alignment;
  if (options.conformal_scale > 0) {
    param_options.conformal.emplace();
    param_options.conformal->strength = options.conformal_scale;
  }
  param_options.face_scale = std::move(face_scale);
  QC_ASSIGN_OR_RETURN(ParamResult param,
                      parameterize_and_extract(grid_mesh, normals, guide, weights, param_options, progress));
  for (Vec3& p : param.quads.vertices) p *= h;
  return param;
}

// The vertices on boundary edges of the surrogate, as a search tree; none if it is closed.
StatusOr<std::optional<KnnIndex>> boundary_vertex_index(const SurrogateMesh& surrogate) {
  std::vector<Vec3> points;
  for (int32_t v : surrogate.boundary_vertices) points.push_back(surrogate.mesh.vertices[v]);
  if (points.empty()) return std::optional<KnnIndex>();
  QC_ASSIGN_OR_RETURN(KnnIndex index, KnnIndex::build(std::move(points)));
  return std::optional<KnnIndex>(std::move(index));
}

// How near a mesh boundary vertex lies to a real boundary of `reference` when it follows it, at edge h.
double loop_match_distance(const CloudTopology& reference, double h) {
  return std::max(kBoundaryMatchInEdges * h, 2 * reference.spacing);
}

// What extraction left broken (a non-manifold edge or vertex, a hole by failed traces), repaired in
// place (clean_mesh.h). A hole of any size is filled unless it follows both a real boundary of the
// cloud (the long loops of its reference surrogate) and a boundary of the run's surrogate: the surface
// has no boundary there (scan edges and open ends are boundaries of the surrogate too).
StatusOr<CleanMeshReport> clean_quads(Mesh& quads, const SurrogateMesh& surrogate, const CloudTopology& reference,
                                      double h, bool pure_quad) {
  QC_ASSIGN_OR_RETURN(std::optional<KnnIndex> surrogate_boundary, boundary_vertex_index(surrogate));
  std::optional<KnnIndex> real_boundary;
  if (!reference.boundary.empty()) {
    QC_ASSIGN_OR_RETURN(KnnIndex real_index, KnnIndex::build(reference.boundary));
    real_boundary.emplace(std::move(real_index));
  }
  // Whether at least half of the loop's vertices have a point of `index` within sqrt(r2).
  auto mostly_near = [&quads](const std::vector<int32_t>& loop, const KnnIndex& index, double r2) {
    int near = 0;
    for (int32_t v : loop) {
      int32_t nearest = 0;
      double d2 = 0;
      if (index.knn(quads.vertices[v], 1, &nearest, &d2) == 1 && d2 <= r2) ++near;
    }
    return 2 * near >= static_cast<int>(loop.size());
  };
  const double real_match = loop_match_distance(reference, h);
  CleanMeshOptions options;
  options.quads_only = pure_quad;
  // A hole along a real boundary stays open, small ones too (a tube at 100 quads, 9 edges around:
  // both ends were filled, chi 2 for 0).
  const auto on_real_boundary = [&](const std::vector<int32_t>& loop) {
    if (!surrogate_boundary || !real_boundary) return false;
    return mostly_near(loop, *real_boundary, real_match * real_match) &&
           mostly_near(loop, *surrogate_boundary, kBoundaryMatchInEdges * kBoundaryMatchInEdges * h * h);
  };
  options.fill_large_hole = [&](const std::vector<int32_t>& loop) { return !on_real_boundary(loop); };
  options.keep_small_hole = on_real_boundary;
  return clean_polygon_mesh(quads, options);
}

// The final vertices' projection onto the point-set surface: on a noisy cloud the fit averages over
// one target edge (the mesh carries nothing finer).
SurfaceProjectionOptions final_projection(const PreparedCloud& cloud, double h) {
  SurfaceProjectionOptions projection;
  if (cloud.noisy) {
    projection.radius = std::max(cloud.noise_fit_radius, h);
    projection.max_k = 256;
  }
  return projection;
}

// Stage 10: the metrics of both meshes against the input: points -> mesh from (at most 50k) probes
// of it, mesh -> points against the search tree of the cleaned cloud built in stage 1.
Status measure(const PreparedCloud& cloud, QuadrangulateResult& result, Progress* progress,
               std::vector<double>* probe_distances) {
  const InputSummary* summary = cloud.summary;
  const std::vector<Vec3> probes = summary != nullptr ? std::vector<Vec3>() : distance_probes(cloud.input->positions);
  DistanceReference reference;
  reference.probes = summary != nullptr ? &summary->probes : &probes;
  reference.index = &cloud.index;
  reference.centre = cloud.norm.centre;
  reference.scale = cloud.norm.scale;
  reference.diagonal = summary != nullptr ? summary->box.diagonal() : bounding_box(cloud.input->positions).diagonal();
  reference.first_mesh_probe_distances = probe_distances;
  std::vector<MeshMetrics> metrics = compute_metrics({&result.quads, &result.triangles}, reference);
  result.diagnostics.quad_metrics = std::move(metrics[0]);
  result.diagnostics.triangle_metrics = std::move(metrics[1]);
  return check_progress(progress, "metrics", 1.0);
}

// The graded run's size field on the surrogate (spacing `s`, edge `h`): from h where the surface is
// thin up to attempt.graded_max_edge elsewhere; per triangle in units of h.
StatusOr<std::vector<double>> graded_face_scale(const SurrogateMesh& surrogate, double h, double s, Attempt& attempt,
                                                Progress* progress) {
  SizeFieldOptions options;
  options.min_edge = h;
  options.max_edge = std::max(h, attempt.graded_max_edge);
  options.feature_factor = kGradedFeatureFactor;
  options.gradation = kGradedGradation;
  options.exclude = kGradedExcludeSpacings * s;
  QC_ASSIGN_OR_RETURN(attempt.size_field, compute_size_field(surrogate.mesh, surrogate.normals, options, progress));
  return size_face_scale(surrogate.mesh, attempt.size_field, h);
}

// How far from the result a probe is uncovered: the larger of the edge's and the reference's share.
double uncovered_distance(const CloudTopology& reference, double h) {
  return std::max(kUncoveredInEdges * h, kUncoveredInReference * reference.spacing);
}

// The share of the distance probes on a sampled sheet that lie farther from the result than
// uncovered_distance (against kMaxUncoveredShare); `distances` the probes' (input units).
double uncovered_share(const PreparedCloud& cloud, const std::vector<double>& distances, double h,
                       const CloudTopology& reference) {
  if (distances.empty()) return 0;
  const double far = uncovered_distance(reference, h) * cloud.norm.scale;
  const double dense = kUncoveredDenseSpacings * cloud.spacing();
  std::vector<Vec3> probes;  // measure()'s, made again only when a probe lies far
  const std::vector<Vec3>& p = cloud.summary != nullptr ? cloud.summary->probes : probes;
  int uncovered = 0;
  for (std::size_t i = 0; i < distances.size(); ++i) {
    if (distances[i] <= far) continue;
    if (cloud.summary == nullptr && probes.empty()) probes = distance_probes(cloud.input->positions);
    if (i >= p.size()) break;
    int32_t idx[kUncoveredDenseNeighbours];
    double d2[kUncoveredDenseNeighbours];
    const Vec3 q = (p[i] - cloud.norm.centre) / cloud.norm.scale;
    if (cloud.index.knn(q, kUncoveredDenseNeighbours, idx, d2) == kUncoveredDenseNeighbours &&
        d2[kUncoveredDenseNeighbours - 1] <= dense * dense) {
      ++uncovered;
    }
  }
  return static_cast<double>(uncovered) / static_cast<double>(distances.size());
}

double rms_distance(const std::vector<double>& distances) {
  double sum = 0;
  for (double d : distances) sum += d * d;
  return distances.empty() ? 0.0 : std::sqrt(sum / static_cast<double>(distances.size()));
}

// Stages 2-10 on the prepared cloud at one target edge length.
StatusOr<QuadrangulateResult> run(const PreparedCloud& cloud, const QuadrangulateOptions& options, Attempt& attempt,
                                  Progress* progress) {
  QuadrangulateResult result;
  Diagnostics& diag = result.diagnostics;
  cloud.export_to(diag);
  StageClock clock(diag);
  const FullCloud full = cloud.full();
  const double h = attempt.h = choose_edge(cloud, options, attempt, diag);

  // The working cloud (working_cloud.h): a few points per quad edge of a dense cloud.
  QC_ASSIGN_OR_RETURN(PointCloud working, make_working_cloud(full, working_spacing(full, h), progress));
  diag.counts["working_points"] = static_cast<double>(working.size());
  clock.lap("thin");

  // Each full-cloud point's nearest working point (the transfer's first half, positions only):
  // with two workers beside stages 2-3, whose serial stretches (the normals' orientation, the
  // graph) leave a core idle; its time then counts in theirs, the rest of the transfer in its own.
  SideTask<StatusOr<WorkingNearest>> nearest_task(progress);
  if (worker_count() >= 2) {
    nearest_task.start([&full, &working](Progress*) { return nearest_working_points(full, working); });
  }

  // Stages 2-3: neighbourhoods, normals, the kNN graph; then 4-6 beside the transfer and stage 7.
  const FieldOptions field_options = working_field_options(full, h);
  QC_ASSIGN_OR_RETURN(FieldHalfway halfway, compute_field_normals(working, field_options, progress));
  const FieldResult& field = halfway.result;
  if (field.orientation.seam_edges > 0 && field.orientation.seam_length * halfway.diagonal >= kSeamMinEdges * h) {
    // A non-orientable band: the mesh would be the band cut open across its seam, silently.
    const std::string message = non_orientable_message(halfway, cloud.norm);
    if (!options.uniform_size) return Status(StatusCode::kDegenerateInput, "topology", message);
    diag.warnings.push_back(message + "; uniform_size meshes it cut open across the seam");
    diag.counts["non_orientable_seam_edges"] = static_cast<double>(field.orientation.seam_edges);
    diag.counts["topology_mismatch"] = 1;
  }
  diag.timings.insert(diag.timings.end(), field.timings.begin(), field.timings.end());
  const std::size_t first_half_timings = field.timings.size();
  clock.restart();
  FieldDirections directions(progress);
  QC_RETURN_IF_ERROR(directions.start(halfway, field_options));

  // Every point of the full cloud takes the oriented normal of its nearest working point.
  QC_ASSIGN_OR_RETURN(WorkingNearest nearest,
                      nearest_task.started() ? nearest_task.wait() : nearest_working_points(full, working));
  QC_ASSIGN_OR_RETURN(OrientedCloud oriented, transfer_normals(full, std::move(nearest), field, h));
  oriented.export_to(diag);
  attempt.crease_points = static_cast<std::size_t>(std::count(oriented.crease.begin(), oriented.crease.end(), 1));
  if (attempt.crease_points > 0) diag.counts["acute_crease_points"] = static_cast<double>(attempt.crease_points);
  clock.lap("transfer");

  // Stage 7 structure: the surrogate triangulation at a resolution set by h, not by the input size.
  const double s = std::max(kSurrogateSpacingPerEdge * h, cloud.spacing());
  SubsampleOptions samples_options;
  samples_options.spacing = s;
  QC_ASSIGN_OR_RETURN(std::vector<int32_t> samples, subsample_poisson(oriented.cloud, samples_options, progress));
  clock.lap("subsample");
  QC_ASSIGN_OR_RETURN(SurrogateMesh surrogate, build_surrogate_mesh(oriented.cloud, cloud.index, samples,
                                                                    surrogate_options(cloud, s, oriented), progress));
  clock.lap("surrogate_mesh");
  export_to(surrogate, diag);

  // The cloud's topology, once per quadrangulate() (the first run's). Only the repair after stage 9
  // reads it. When it is the surrogate's (its loops only), with two workers it is found beside
  // stages 4-9 (the parameterization's factorization keeps one core), its timing in its place among
  // the stages all the same, a failure of it the run's as when it ran here. A reference of its own
  // (a second front end at its spacing) runs here, beside stages 4-6 as before: beside stages 7-9
  // too it gained nothing on armadillo-1m (3.20 -> 3.11, 3.32 -> 3.40, 3.23 -> 3.19 s) and held its
  // cloud and surrogate through the parameterization (peak 340 -> 440 MiB).
  struct TimedTopology {
    StatusOr<CloudTopology> topology;
    double seconds = 0;
  };
  SideTask<TimedTopology> reference(progress);
  const std::size_t reference_timing = diag.timings.size();
  if (!attempt.reference) {
    if (worker_count() < 2 || !reference_is_surrogate(cloud, 1, h, s)) {
      QC_ASSIGN_OR_RETURN(attempt.reference, reference_topology(cloud, 1, h, surrogate, s, progress));
      clock.lap("cloud_topology");
    } else {
      reference.start([&cloud, h, &surrogate, s](Progress* side) {
        const Clock::time_point start = Clock::now();
        StatusOr<CloudTopology> topology = reference_topology(cloud, 1, h, surrogate, s, side);
        return TimedTopology{std::move(topology), seconds_since(start)};
      });
    }
  }
  // Waits for it (once): its status, the later stages' otherwise.
  auto reference_ready = [&](Status later) -> Status {
    if (!reference.started()) return later;
    TimedTopology found = reference.wait();
    if (!found.topology.is_ok()) return found.topology.status();
    diag.timings.insert(diag.timings.begin() + static_cast<std::ptrdiff_t>(reference_timing),
                        {"cloud_topology", found.seconds});
    attempt.reference = std::move(*found.topology);
    return later;
  };
  std::vector<double> face_scale;  // a graded run's size field, per surrogate triangle in units of h
  if (attempt.graded_max_edge > 0) {
    QC_ASSIGN_OR_RETURN(face_scale, graded_face_scale(surrogate, h, s, attempt, progress));
    clock.lap("size_field");
  }

  if (Status done = directions.wait_directions(); !done.is_ok()) return reference_ready(done);

  // Stages 7-9: the surrogate's field, cut, seamless parameterization, mixed-integer rounding, quads.
  StatusOr<ParamResult> parameterized =
      parameterize_surrogate(surrogate, oriented.nearest_working, field, h, options,
                             std::move(face_scale), progress);
  // The singularities' status before the parameterization's, and the reference's before both (the
  // order they ran in on one worker).
  const Status singularities = directions.wait();
  QC_RETURN_IF_ERROR(reference_ready(!singularities.is_ok() ? singularities
                                     : parameterized.is_ok() ? Status::ok()
                                                             : parameterized.status()));
  export_reference(*attempt.reference, cloud.norm.scale, diag);
  diag.timings.insert(diag.timings.end(), field.timings.begin() + first_half_timings, field.timings.end());
  export_to(field, diag);
  ParamResult& param = *parameterized;
  export_to(param, diag);
  clock.restart();
  // Stage 9: what extraction left broken, repaired; holes filled except along real boundaries.
  QC_ASSIGN_OR_RETURN(const CleanMeshReport cleaned,
                      clean_quads(param.quads, surrogate, *attempt.reference, h, options.pure_quad));
  export_to(cleaned, diag);
  QC_RETURN_IF_ERROR(check_progress(progress, "clean_mesh", 1.0));
  clock.lap("clean_mesh");

  // Vertices onto the point-set surface, then back to input units. The triangle mesh shares them.
  const SurfaceProjectionOptions projection = final_projection(cloud, h);
  QC_ASSIGN_OR_RETURN(std::vector<Vec3> projected, project_to_surface(cloud.index, param.quads.vertices, projection, progress));
  result.quads = std::move(param.quads);
  result.quads.vertices = std::move(projected);
  clock.lap("project");

  // Corner angles: tangential, flip-free relaxation on the point-set surface (valences kept).
  RelaxQuadsOptions relax_options;
  relax_options.rounds = options.relax_rounds;
  relax_options.projection = projection;
  relax_options.projection.iterations = 1;  // the moved vertices start a tangential step off the surface
  relax_options.filled = cleaned.filled_vertices;  // no creases or corners in the filled holes
  RelaxQuadsReport relaxed;
  QC_RETURN_IF_ERROR(relax_quads(result.quads, cloud.index, relax_options, &relaxed, progress));
  export_to(relaxed, diag);
  QC_ASSIGN_OR_RETURN(const std::optional<KnnIndex> surrogate_rim, boundary_vertex_index(surrogate));
  const auto follow_loops = [&](const CloudTopology& reference) {
    return match_boundary_loops(result.quads, reference, surrogate_rim ? &*surrogate_rim : nullptr,
                                loop_match_distance(reference, h), h);
  };
  attempt.loops = follow_loops(*attempt.reference);
  std::vector<Vec3> normalized_quads = result.quads.vertices;  // for the fine reference's loops, once built
  for (Vec3& p : result.quads.vertices) p = cloud.norm.to_input(p);
  result.triangles = param::triangulate_polygons(result.quads);
  clock.lap("relax");

  // Stage 10: the metrics of both meshes against the input.
  std::vector<double> probe_distances;
  QC_RETURN_IF_ERROR(measure(cloud, result, progress, &probe_distances));
  clock.lap("metrics");
  attempt.uncovered = uncovered_share(cloud, probe_distances, h, *attempt.reference);
  attempt.torn_crease_points = 0;
  if (attempt.crease_points > 0 && diag.quad_metrics.topology.components > 1) {
    std::vector<Vec3> near_crease;
    near_crease.reserve(attempt.crease_points);
    for (std::size_t i = 0; i < oriented.crease.size(); ++i) {
      if (oriented.crease[i]) near_crease.push_back(cloud.norm.to_input(oriented.cloud.positions[i]));
    }
    double min_gap = 0;
    attempt.torn_crease_points = points_between_pieces(result.triangles, near_crease,
                                                       kTornCreaseSpacings * cloud.spacing() * cloud.norm.scale, &min_gap);
    diag.counts["torn_crease_points"] = attempt.torn_crease_points;
    diag.counts["torn_crease_min_gap_spacings"] = min_gap / (cloud.spacing() * cloud.norm.scale);
  }
  attempt.fit_rms = rms_distance(probe_distances) / cloud.norm.scale;

  // The fine reference only once a result differs from the coarse one, when the coarse one's
  // bridges change its reading or it is no reading, or along acute creases (matches_references).
  if (!attempt.fine_reference && (bridges_change_reading(*attempt.reference) || !bounds_solids(*attempt.reference) ||
                                  attempt.crease_points > 0 || !attempt.loops.ok() ||
                                  !topology_matches(diag.quad_metrics.topology, *attempt.reference))) {
    QC_ASSIGN_OR_RETURN(attempt.fine_reference, reference_topology(cloud, 0, h, surrogate, s, progress));
    clock.lap("cloud_topology_fine");
  }
  if (attempt.fine_reference) {
    export_fine_reference(*attempt.fine_reference, diag);
    std::swap(result.quads.vertices, normalized_quads);
    attempt.fine_loops = follow_loops(*attempt.fine_reference);
    std::swap(result.quads.vertices, normalized_quads);
  }
  if (attempt.reference->torn_crease_points > 0) {
    diag.counts["reference_torn_crease_points"] = attempt.reference->torn_crease_points;
  }
  if (attempt.fine_reference && attempt.fine_reference->torn_crease_points > 0) {
    diag.counts["reference_fine_torn_crease_points"] = attempt.fine_reference->torn_crease_points;
  }
  return result;
}

// "8.3% of the cloud's points farther than 0.22 from it" (the attempt's coverage, kMaxUncoveredShare).
std::string uncovered_clause(const PreparedCloud& cloud, const Attempt& attempt) {
  return fixed(100 * attempt.uncovered, 2) + "% of the cloud's points farther than " +
         fixed(uncovered_distance(*attempt.reference, attempt.h) * cloud.norm.scale, 3) + " from it";
}

// Why no run kept the cloud's topology (`refs`: the references, `tried`: the runs): for a noisy cloud,
// or one meshed at its noise floor, how many points it would need; else how densely to sample.
Status refusal(const PreparedCloud& cloud, const Attempt& attempt, const QuadrangulateOptions& options,
               const std::string& refs, const std::string& tried) {
  const double scale = cloud.norm.scale, spacing = cloud.spacing(), sigma = cloud.sigma();
  const double n = static_cast<double>(cloud.index.size());
  const std::string or_uniform = options.uniform_size ? "" : ", or ask for uniform_size to accept the mesh as it is";
  const std::string not_kept = "the mesh does not keep the cloud's topology (" + refs + ") at any edge down to " +
                               fixed(attempt.h * scale, 4) + " (tried " + tried + ")";
  std::string message;
  if (cloud.sampled_from > 0) {
    // More points of the same noise would be sampled down to as many again: only less noise helps.
    message = "the cloud's noise (sigma " + fixed(sigma * scale, 3) + ", " + fixed(100 * sigma, 2) +
              "% of its bounding-box diagonal) hides its surface at every edge it allows: its " +
              std::to_string(cloud.sampled_from) + " points were meshed from a sample of " +
              std::to_string(cloud.index.size()) + ", as many as the fits over that noise use, so more " +
              "points of this noise do not help; denoise the cloud or scan it with less noise (the cloud's " +
              "surface: " + refs + "; tried " + tried + ")";
  } else if (cloud.noisy || attempt.h <= attempt.noise_floor * sigma * (1 + 1e-6)) {
    // Averaging m points of noise sigma leaves sigma / sqrt(m); the finest edge tried needs that
    // under a twentieth of itself from the points within half an edge.
    const double h = attempt.h;
    const double m = std::max(1.0, 400 * sigma * sigma / (h * h));
    const double needed = m * cloud.sampling.area / (3.14159265358979323846 * h * h / 4);
    message = std::to_string(cloud.index.size()) + " points with noise sigma " + fixed(sigma * scale, 3) + " (" +
              fixed(sigma / spacing, 2) + " point spacings) are too few to mesh; need about " +
              std::to_string(static_cast<long long>(std::max(needed, 2 * n) / 100 + 1) * 100) +
              " (the cloud's surface: " + refs + "; tried " + tried + ")";
  } else if (references_undecided(attempt)) {
    message = "the cloud's sampling does not decide its topology (" + refs + "; tried " + tried +
              "): the surface it reads faces out of its solid in places and into it in others, as where two "
              "of its surfaces come closer to each other than the sampling resolves and its orientation "
              "crosses between them (parts that touch, or a gap about a point spacing across); separate "
              "the parts that touch, or sample the cloud more densely where its surfaces nearly meet" +
              or_uniform;
  } else if (!covers_cloud(attempt)) {
    // The references read the surface without the parts the mesh leaves out: thin parts (handles,
    // tubes) a few point spacings across, which no edge this sampling allows resolves.
    message = "the mesh leaves parts of the cloud uncovered at every edge down to " + fixed(attempt.h * scale, 4) +
              " (" + uncovered_clause(cloud, attempt) + "; tried " + tried + "): parts of the surface only a few " +
              "point spacings across (thin handles or tubes) are thinner than this sampling resolves, and the " +
              "cloud's topology read at it (" + refs + ") may not be the surface's; sample the thin parts " +
              "about twice as densely (about " + std::to_string(static_cast<long long>(2 * n / 100 + 1) * 100) +
              " points)" + or_uniform;
  } else if (attempt.crease_points > 0) {
    // Faces meeting at an acute edge are closer than a sample spacing near it: the surrogate tears or
    // bridges the edge there (a cone of height 0.5 on its base, rim at 26.6 degrees, at 3000 quads).
    message = not_kept + ": the surface has sharp edges where its " +
              "faces meet at under " + std::to_string(static_cast<int>(kAcuteCreaseDeg)) + " degrees, or parts " +
              "closing in on each other at such an angle (" + std::to_string(attempt.crease_points) +
              " points near them), which the mesh tears open or bridges; round those edges" +
              or_uniform;
  } else {
    message = not_kept + "; sample the thin parts about twice " +
              "as densely (about " + std::to_string(static_cast<long long>(2 * n / 100 + 1) * 100) + " points)" +
              or_uniform;
  }
  return Status(StatusCode::kDegenerateInput, "topology", message);
}

// Whether a result keeps the cloud's topology (one of the attempt's references) with enough faces,
// covers the cloud (kMaxUncoveredShare) and follows it within its noise (kMaxFitInNoise).
bool keeps_topology(const TopologyReport& t, const Attempt& attempt, double sigma) {
  return t.faces >= kMinFaces && matches_references(t, attempt) && covers_cloud(attempt) &&
         follows_surface(attempt, sigma);
}

// After a refined run kept the topology at the edge attempt.h (shorter than the asked `first_h`): the
// graded run, the same pipeline at attempt.h with the parameterization following a size field from
// attempt.h near the thin parts up to first_h elsewhere. Its result when it keeps the topology too
// (with the uniform run's counts and what the size field refined), else `uniform` with a warning.
StatusOr<QuadrangulateResult> graded_or_uniform(const PreparedCloud& cloud, const QuadrangulateOptions& options,
                                                const Attempt& attempt, double first_h, QuadrangulateResult uniform,
                                                Clock::time_point start, Progress* progress) {
  const double scale = cloud.norm.scale;
  Attempt graded = attempt;
  graded.edge = attempt.h;
  graded.graded_max_edge = first_h;
  const double uniform_seconds = seconds_since(start);
  StatusOr<QuadrangulateResult> g = run(cloud, options, graded, progress);
  if (!g.is_ok() && g.status().code() == StatusCode::kCancelled) return g;
  Diagnostics& udiag = uniform.diagnostics;
  const TopologyReport& u = udiag.quad_metrics.topology;
  const int uniform_faces = u.faces;
  // The uniform run was accepted: a graded one with other pieces, loops or chi opened or closed
  // something on its coarser parts, even where the references allow it (an open terrain on scan
  // lines 16x closer along than across: a right uniform mesh of 1 loop, a graded one with a hole of 6
  // edges, returned; sweep_unseen terrain_stripes_wide).
  const auto same_surface = [&u](const TopologyReport& t) {
    return t.components == u.components && t.boundary_loops == u.boundary_loops && t.euler == u.euler;
  };
  if (!g.is_ok() || !keeps_topology(g->diagnostics.quad_metrics.topology, graded, cloud.sigma()) ||
      !same_surface(g->diagnostics.quad_metrics.topology)) {
    udiag.counts["graded_rejected"] = 1;
    udiag.warnings.push_back("a size field graded from edge " + fixed(attempt.h * scale, 4) + " to " +
                             fixed(first_h * scale, 4) + " did not keep the topology (" +
                             (g.is_ok() ? std::to_string(g->diagnostics.quad_metrics.topology.faces) + " faces, " +
                                              describe(g->diagnostics.quad_metrics.topology)
                                        : g.status().message()) +
                             "): meshed finer everywhere");
    udiag.total_seconds = seconds_since(start);
    return uniform;
  }
  Diagnostics& diag = g->diagnostics;
  for (const char* name : {"topology_attempts", "smallest_edge_used", "refinement_seconds", "refined_edge_ratio",
                           "faces_before_refinement"}) {
    const auto it = udiag.counts.find(name);
    if (it != udiag.counts.end()) diag.counts[name] = it->second;
  }
  // Quads whose mean edge is about the refined edge.
  const Mesh& quads = g->quads;
  int fine = 0;
  for (std::size_t f = 0; f < quads.face_count(); ++f) {
    const auto face = quads.face(f);
    double length = 0;
    for (std::size_t i = 0; i < face.size(); ++i) {
      length += (quads.vertices[face[(i + 1) % face.size()]] - quads.vertices[face[i]]).norm();
    }
    if (length / static_cast<double>(face.size()) <= kGradedFineEdges * attempt.h * scale) ++fine;
  }
  const SizeField& field = graded.size_field;
  diag.counts["graded_faces_fine"] = fine;
  diag.counts["graded_faces_uniform"] = uniform_faces;
  diag.counts["graded_size_min"] = field.min_size * scale;
  diag.counts["graded_size_max"] = field.max_size * scale;
  diag.counts["graded_thin_regions"] = field.thin_regions;
  diag.counts["graded_vertices_fine"] = field.vertices_fine;
  diag.counts["graded_seconds"] = seconds_since(start) - uniform_seconds;
  // The uniform run's warning, then what the size field did.
  diag.warnings.insert(diag.warnings.end(), udiag.warnings.back());
  diag.warnings.push_back("meshed finer near " + std::to_string(field.thin_regions) + " thin parts (edge " +
                          fixed(field.min_size * scale, 4) + " there, up to " + fixed(field.max_size * scale, 4) +
                          " elsewhere): " + std::to_string(diag.quad_metrics.topology.faces) + " faces for " +
                          std::to_string(uniform_faces) + " at the refined edge everywhere");
  diag.total_seconds = seconds_since(start);
  return g;
}

StatusOr<QuadrangulateResult> run_guarded(const PointCloud& input, const QuadrangulateOptions& options,
                                          Progress* progress, const InputSummary* summary);

// A cloud that came apart into sheets (PreparedCloud::sheets): each meshed on its own, from its points
// in input units (their normals, if any), under the guard, the target faces shared by the points; the
// meshes side by side, measured against the whole cloud. The figures of sheet s (from 1) are counted
// as sheet<s>_..., the references' topologies summed; a sheet that fails fails the cloud.
StatusOr<QuadrangulateResult> mesh_sheets(const PreparedCloud& cloud, const QuadrangulateOptions& options,
                                          Clock::time_point start, Progress* progress) {
  QuadrangulateResult result;
  Diagnostics& diag = result.diagnostics;
  cloud.export_to(diag);
  double points = 0;
  for (const std::vector<int32_t>& sheet : cloud.sheets) points += static_cast<double>(sheet.size());
  double smallest_edge = 0;
  for (std::size_t s = 0; s < cloud.sheets.size(); ++s) {
    const std::vector<int32_t>& sheet = cloud.sheets[s];
    PointCloud part = subset(cloud.points, sheet);
    for (Vec3& p : part.positions) p = cloud.norm.to_input(p);
    QuadrangulateOptions part_options = options;
    part_options.target_faces = std::max(
        1, static_cast<int>(std::lround(options.target_faces * static_cast<double>(sheet.size()) / points)));
    const std::string name = "sheet" + std::to_string(s + 1);
    StatusOr<QuadrangulateResult> r = run_guarded(part, part_options, progress, nullptr);
    if (!r.is_ok()) {
      return Status(r.status().code(), r.status().stage(),
                    "sheet " + std::to_string(s + 1) + " of " + std::to_string(cloud.sheets.size()) + " (" +
                        std::to_string(sheet.size()) + " points): " + r.status().message());
    }
    for (auto [to, from] : {std::pair{&result.quads, &r->quads}, std::pair{&result.triangles, &r->triangles}}) {
      const int32_t offset = static_cast<int32_t>(to->vertices.size());
      to->vertices.insert(to->vertices.end(), from->vertices.begin(), from->vertices.end());
      for (std::size_t f = 0; f < from->face_count(); ++f) {
        std::vector<int32_t> face(from->face(f).begin(), from->face(f).end());
        for (int32_t& v : face) v += offset;
        to->add_face(face);
      }
    }
    const Diagnostics& part_diag = r->diagnostics;
    for (const StageTiming& t : part_diag.timings) diag.timings.push_back(t);
    for (const std::string& w : part_diag.warnings) diag.warnings.push_back(name + ": " + w);
    const std::map<std::string, double>& counts = part_diag.counts;
    diag.counts[name + "_points"] = static_cast<double>(sheet.size());
    diag.counts[name + "_faces"] = part_diag.quad_metrics.topology.faces;
    for (const char* key : {"target_edge_length", "smallest_edge_used", "topology_attempts"}) {
      const auto it = counts.find(key);
      if (it != counts.end()) diag.counts[name + "_" + key] = it->second;
    }
    for (const char* key : {"cloud_components", "cloud_boundary_loops", "cloud_euler"}) {
      const auto it = counts.find(key);
      if (it != counts.end()) diag.counts[key] += it->second;
    }
    // The run's edge: the largest sheet's; the smallest edge any sheet used.
    if (s == 0 && counts.count("target_edge_length") > 0) diag.counts["target_edge_length"] = counts.at("target_edge_length");
    if (const auto it = counts.find("smallest_edge_used"); it != counts.end()) {
      smallest_edge = s == 0 ? it->second : std::min(smallest_edge, it->second);
    }
  }
  diag.counts["smallest_edge_used"] = smallest_edge;
  StageClock clock(diag);
  QC_RETURN_IF_ERROR(measure(cloud, result, progress, nullptr));
  clock.lap("metrics");
  diag.total_seconds = seconds_since(start);
  return result;
}

// Prepares the cloud, then runs the pipeline until the result has the cloud's topology and enough
// faces, each time with a shorter edge (kRefineFactor) down to the smallest the sampling and the noise
// allow; then either the result, or kDegenerateInput with what was tried and what the cloud would need.
StatusOr<QuadrangulateResult> run_guarded(const PointCloud& input, const QuadrangulateOptions& options,
                                          Progress* progress, const InputSummary* summary) {
  const auto start = Clock::now();
  QC_ASSIGN_OR_RETURN(const PreparedCloud cloud, prepare_cloud(input, summary, options, progress));
  if (!cloud.sheets.empty()) return mesh_sheets(cloud, options, start, progress);
  const double scale = cloud.norm.scale, spacing = cloud.spacing(), sigma = cloud.sigma();
  const double h_floor = std::max(kMinEdgeInSpacings * spacing, kMinEdgeInNoiseRefined * sigma);
  Attempt attempt;
  std::string tried;
  double earlier_seconds = 0;
  double first_h = 0;
  int first_faces = 0;
  bool fit_refined = false;  // a run was repeated because it did not follow the surface (kMaxFitInNoise)
  // The references as the reasons and warnings quote them.
  const auto references = [&] {
    const CloudTopology& ref = *attempt.reference;
    const auto facing = [](const CloudTopology& r) {
      return bounds_solids(r) ? std::string()
                              : " (faces both ways: " + fixed(100 * r.crossed_facing, 2) + "% of its faces into its solid, the rest out)";
    };
    std::string refs = describe(ref) + facing(ref) + " at spacing " + fixed(ref.spacing * scale, 3);
    if (attempt.fine_reference) {
      refs += ", or " + describe(*attempt.fine_reference) + facing(*attempt.fine_reference) + " at " +
              fixed(attempt.fine_reference->spacing * scale, 3);
      if (references_undecided(attempt)) {
        refs += "; neither reading bounds solids";
      } else if (fine_reference_decides(attempt)) {
        refs += bounds_solids(ref) ? "; the coarse reading depends on its bridges, the fine one decides"
                                   : "; the coarse reading faces both ways, the fine one decides";
      }
    }
    return refs;
  };
  for (int k = 1;; ++k) {
    StatusOr<QuadrangulateResult> r = run(cloud, options, attempt, progress);
    const bool finer_possible = attempt.h > h_floor * (1 + 1e-6) && k < kMaxAttempts;
    if (!r.is_ok()) {
      // An edge at which the parameterization yields no quad at all (a genus-3 cloud of 2000 points
      // with noise of half a point spacing at 200 quads) is a try with no faces: finer, as for too few
      // faces, or refused with the cloud's reason. Any other failure, or uniform_size, ends the run.
      const Status& failed = r.status();
      const bool no_quads = failed.code() == StatusCode::kDegenerateInput && failed.stage() == "extract_quads";
      if (!no_quads || !attempt.reference || options.uniform_size) return r;
      if (k == 1) {
        attempt.noise_limited = cloud.noisy && attempt.h <= kMinEdgeInNoise * sigma * (1 + 1e-6);
        first_h = attempt.h;
      }
      tried += (tried.empty() ? "" : "; ") + ("edge " + fixed(attempt.h * scale, 4) + ": no quads");
      if (!finer_possible) return refusal(cloud, attempt, options, references(), tried);
      earlier_seconds = seconds_since(start);
      attempt.edge = std::max(attempt.h * kRefineFactor, h_floor);
      attempt.noise_floor = kMinEdgeInNoiseRefined;
      continue;
    }
    Diagnostics& diag = r->diagnostics;
    diag.total_seconds = seconds_since(start);
    const TopologyReport& t = diag.quad_metrics.topology;
    const std::string refs = references();
    const bool enough = t.faces >= kMinFaces;
    const bool match = matches_references(t, attempt);
    if (k == 1) attempt.noise_limited = cloud.noisy && attempt.h <= kMinEdgeInNoise * sigma * (1 + 1e-6);
    const bool covered = covers_cloud(attempt);
    const bool follows = follows_surface(attempt, sigma);
    if (k == 1) {
      first_h = attempt.h;
      first_faces = t.faces;
    }
    // The result's loops against the readings' real ones (match_boundary_loops), when they differ.
    const LoopMatch& loops = !attempt.loops.ok() ? attempt.loops : attempt.fine_loops;
    const std::string loop_clause =
        match || loops.ok() ? "" : ", " + std::to_string(loops.merged) + " of the cloud's boundary loops joined to another (torn across)";
    const std::string outcome = "edge " + fixed(attempt.h * scale, 4) + ": " + std::to_string(t.faces) +
                                " faces, " + describe(t) + loop_clause + (covered ? "" : ", " + uncovered_clause(cloud, attempt)) +
                                (follows ? "" : ", the points " + fixed(attempt.fit_rms / sigma, 3) + " noise sigmas from it (RMS)");
    tried += (tried.empty() ? "" : "; ") + outcome;
    diag.counts["topology_attempts"] = k;
    diag.counts["smallest_edge_used"] = attempt.h * scale;
    if (k > 1) {
      diag.counts["refinement_seconds"] = earlier_seconds;
      diag.counts["refined_edge_ratio"] = attempt.h / first_h;
      diag.counts["faces_before_refinement"] = first_faces;
    }
    if (enough && match && covered && follows) {
      if (k > 1) {
        diag.warnings.push_back((fit_refined ? "meshed finer than asked to follow the surface within the cloud's noise (sigma " +
                                                   fixed(sigma * scale, 3) + ") and keep its topology ("
                                             : std::string("meshed finer than asked to keep the cloud's topology (")) +
                                refs + "): tried " + tried);
        // Not graded after a run that did not follow the surface: coarser elsewhere it would not either.
        if (options.graded_refinement && !fit_refined) return graded_or_uniform(cloud, options, attempt, first_h, std::move(*r), start, progress);
      }
      return r;
    }
    if (!covered) diag.counts["points_uncovered_share"] = attempt.uncovered;
    if (!follows) diag.counts["points_to_mesh_in_noise"] = attempt.fit_rms / sigma;
    fit_refined = fit_refined || !follows;
    if (options.uniform_size && enough) {
      diag.warnings.push_back(std::string(!match     ? "the mesh does not have the cloud's topology"
                                          : !covered ? "the mesh does not cover the cloud"
                                                     : "the mesh does not follow the surface within the cloud's noise") +
                              " (" + refs + "); uniform_size keeps the asked edge: " + outcome);
      diag.counts["topology_mismatch"] = 1;
      return r;
    }
    // Undecided references stay so at any edge: refused now (a noisy cloud is refused for its noise).
    if (!finer_possible || options.uniform_size || (references_undecided(attempt) && !cloud.noisy)) {
      return refusal(cloud, attempt, options, refs, tried);
    }
    earlier_seconds = seconds_since(start);
    attempt.edge = std::max(attempt.h * kRefineFactor, h_floor);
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
  if (!(options.conformal_scale >= 0 && options.conformal_scale <= 1)) {
    return Status(StatusCode::kInvalidArgument, "options", "conformal_scale must be in [0, 1]");
  }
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
