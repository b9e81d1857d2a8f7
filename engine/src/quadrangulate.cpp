// quadrangulate(): the stages of ENGINE.md in order, each timed, each polled for cancellation.
#include "quadcloud/engine/quadrangulate.h"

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
#include "stages/estimate.h"
#include "stages/extract_quads.h"
#include "stages/field_pipeline.h"
#include "stages/knn_graph.h"
#include "stages/mesh_field.h"
#include "stages/normals.h"
#include "stages/parameterize.h"
#include "stages/subsample.h"
#include "stages/surface_projection.h"
#include "stages/surrogate_mesh.h"
#include "stages/working_cloud.h"
#include "stages/relax_quads.h"
#include "topology_guard.h"

namespace quadcloud {
namespace {

// A target edge shorter than this many point spacings aliases the grid (ENGINE.md pitfalls).
constexpr double kMinEdgeInSpacings = 3.0;
// A target edge shorter than this many noise sigmas follows the noise, not the surface. Measured on
// spheres, tori, a double torus and an open cylinder with Gaussian noise of 1-2 point spacings and on
// CGAL's noisy sphere: at 4 all came out with the right topology but with up to 20 flipped parameter
// triangles left, at 5 with at most 12 (at 6 none); 3 (no noise clamp) broke most of them apart.
constexpr double kMinEdgeInNoise = 5.0;
// A boundary loop of the quad mesh is a real boundary when most of its vertices lie within this
// many target edges of a boundary vertex of the surrogate.
constexpr double kBoundaryMatchInEdges = 1.0;
// The surrogate mesh is sampled at this fraction of the target edge length.
constexpr double kSurrogateSpacingPerEdge = 0.5;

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

// The vertices on boundary edges of the surrogate, as a search tree; none if it is closed.
StatusOr<std::optional<KnnIndex>> boundary_vertex_index(const SurrogateMesh& surrogate) {
  std::vector<Vec3> points;
  for (int32_t v : surrogate.boundary_vertices) points.push_back(surrogate.mesh.vertices[v]);
  if (points.empty()) return std::optional<KnnIndex>();
  QC_ASSIGN_OR_RETURN(KnnIndex index, KnnIndex::build(std::move(points)));
  return std::optional<KnnIndex>(std::move(index));
}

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
  if (lies_on_two_sheets(noise, spacing)) {
    // Meshing them as one would be a silent bad mesh.
    const std::string message = two_sheets_message(noise, spacing, index.size(), norm.scale);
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

  // The working cloud (working_cloud.h): a few points per quad edge of a dense cloud.
  const FullCloud full{cloud, index, spacing, noisy, noise_fit_radius};
  QC_ASSIGN_OR_RETURN(PointCloud working, make_working_cloud(full, working_spacing(full, h), progress));
  diag.counts["working_points"] = static_cast<double>(working.size());
  clock.lap("thin");

  // Stages 2-6: neighbourhoods, normals, curvature, cross field, singularities.
  const FieldOptions field_options = working_field_options(full, h);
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

  // Every point of the full cloud takes the oriented normal of its nearest working point.
  QC_ASSIGN_OR_RETURN(OrientedCloud oriented, transfer_normals(full, working, field, h));
  oriented.export_to(diag);
  clock.lap("transfer");

  // Stage 7 structure: the surrogate triangulation at a resolution set by h, not by the input size.
  const double s = std::max(kSurrogateSpacingPerEdge * h, spacing);
  SubsampleOptions sub_options;
  sub_options.spacing = s;
  QC_ASSIGN_OR_RETURN(std::vector<int32_t> samples, subsample_poisson(oriented.cloud, sub_options, progress));
  clock.lap("subsample");
  SurrogateOptions sur_options;
  sur_options.spacing = s;
  if (noisy) sur_options.fit_radius = std::max(sur_options.fit_radius, kSurrogateFitInNoise * sigma / s);
  QC_ASSIGN_OR_RETURN(SurrogateMesh surrogate, build_surrogate_mesh(oriented.cloud, index, samples, sur_options, progress));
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
      const double h_ref = s_ref / kSurrogateSpacingPerEdge;  // the edge whose surrogate has that spacing
      QC_ASSIGN_OR_RETURN(PointCloud ref_working, make_working_cloud(full, s_ref, progress));
      QC_ASSIGN_OR_RETURN(FieldHalfway ref_half,
                          compute_field_normals(ref_working, working_field_options(full, h_ref), progress));
      QC_ASSIGN_OR_RETURN(OrientedCloud ref_oriented, transfer_normals(full, ref_working, ref_half.result, h_ref));
      SurrogateOptions ref_options = sur_options;
      ref_options.spacing = s_ref;
      ref_options.fit_radius = SurrogateOptions().fit_radius;
      if (noisy) ref_options.fit_radius = std::max(ref_options.fit_radius, kSurrogateFitInNoise * sigma / s_ref);
      QC_ASSIGN_OR_RETURN(CloudTopology reference, estimate_cloud_topology(ref_oriented.cloud, index, ref_options, progress));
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
    guide[v] = field.d1[oriented.nearest_working[i]];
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
