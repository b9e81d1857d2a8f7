// Stage 3: normals. Unoriented estimation by PCA of each point's neighbourhood (refined by a jet fit), then a consistent
// orientation over every graph component: propagation over a minimum spanning tree weighted by
// 1 - |n_i . n_j| (Hoppe 1992), then one global sign per component (outward on closed surfaces).
#pragma once

#include <cstdint>
#include <vector>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/knn_graph.h"

namespace quadcloud {

struct NormalOptions {
  int k = 16;                           // neighbours in the PCA fit (<= neighborhoods.k)
  bool jet = true;                      // refine the PCA normal by a quadratic height fit (order-2 jet)
  bool use_input_normals = true;        // consider the input's normals when it has them
  double input_agreement_deg = 20.0;    // an input normal's direction is used where it is this close to the fit
  double input_trust_fraction = 0.9;    // ... and only if at least this fraction of the cloud is that close
  double input_orientation_consistency = 0.95;  // input signs followed only if this fraction agree with propagation
  double closed_volume_ratio = 0.25;    // |sum (p-c).n a| / sum |(p-c).n| a above this: closed, make it outward
};

// Unit normals by PCA (smallest-eigenvalue eigenvector of the neighbourhood covariance), refined by an
// order-2 jet fit when options.jet; unoriented. `points` N, `neighborhoods` over the same points.
// Returns N unit vectors. If `projected` is given it receives each point moved along its normal onto
// its jet (a denoised copy of the points; the points themselves without the jet). kCancelled.
StatusOr<std::vector<Vec3>> estimate_normals(const std::vector<Vec3>& points, const Neighborhoods& neighborhoods,
                                             const NormalOptions& options, Progress* progress = nullptr,
                                             std::vector<Vec3>* projected = nullptr);

// What orientation did.
struct OrientationReport {
  bool input_directions_used = false;   // input normals replaced the fit where they agreed
  bool input_orientation_used = false;  // some component took its sign from the input's normals
  int components_closed = 0;            // components oriented outward by the signed-volume test
  int components_other = 0;             // open components: input vote or the farthest-point rule
  int64_t points_inconsistent = 0;      // points whose propagated normal disagrees with their input sign
  // A non-orientable piece (a Moebius-like band): after propagation, graph edges whose normals point
  // opposite ways between points on one tangent plane (a seam) that run from the cloud's boundary to
  // its boundary. The longest such seam, else all 0 (find_orientation_seam fills them).
  int64_t seam_edges = 0;               // its flipped edges
  int64_t seam_points = 0;              // their end points
  double seam_length = 0;               // the largest distance between two of its points (the points' units)
  double seam_length_spacings = 0;      // ... in local point spacings (their median)
  Vec3 seam_centre = Vec3::Zero();      // the mean of its points (the points' units)
};

// Acute creases (issue 13): where two faces meet at an edge whose half-planes open at under
// kAcuteCreaseDeg, a point's neighbourhood holds both faces, its fitted normal lies across the wedge,
// and Hoppe's rule (neighbouring normals agree) orients the two faces' normals the same way, though
// their outward normals are more than 90 degrees apart (a cone of height 1 on a disc of radius 1:
// its whole base came out facing inward; a triangular prism of 30-45 degrees: one face along the edge).
// acute_crease_frames() gives each such point the unit normal (unoriented) of its own face and the
// other face's, signed to be consistent with it, by a two-plane fit of the point and its nearest
// (kCreaseNeighbours with itself, in `index`), zeros elsewhere; orient_normals decides the signs at
// those points on them.
constexpr double kAcuteCreaseDeg = 80;
struct CreaseFrame {
  Vec3 own = Vec3::Zero();    // zero: no acute crease here
  Vec3 other = Vec3::Zero();  // the other face's normal, consistent with +own
  double offset = 1;          // distance from the crease line over the neighbourhood's RMS radius, at most 1
};
// The normal of the crease rounded over the neighbourhood (its faces' normals blended, half and half
// on the crease line, the own face's alone from an RMS radius out), signed like `oriented`: where
// the surface turns by more than 90 degrees within a point spacing, the surrogate's fans join the
// faces across the edge only with normals that turn gradually (the two faces' normals are too far
// apart, a fit across the wedge is one face's normal turned inward for the other).
Vec3 rounded_normal(const CreaseFrame& frame, const Vec3& oriented);
constexpr int kCreaseNeighbours = 32;
constexpr int kCreaseMinNeighbours = 8;
// `nearest`: each point's kCreaseNeighbours nearest in `index` as index.knn() gives them (N rows,
// -1 padding short ones; compute_neighborhoods' `wide`), else they are queried.
std::vector<CreaseFrame> acute_crease_frames(const KnnIndex& index, const std::vector<int32_t>* nearest = nullptr);
// How the normal nb at a point agrees with na at a neighbour, each point with its crease frame or
// null: na . nb off creases; at a crease, b's normal (its own face's, signed like nb) against the
// nearer of a's two faces' normals, signed like na (> 0: consistent; < 0: nb should be flipped).
double crease_agreement(const Vec3& na, const CreaseFrame* fa, const Vec3& nb, const CreaseFrame* fb);

// With `last` (N flags, e.g. find_thin_points), the propagation enters flagged points only after
// all others it can reach without them, and seeds off them. With `crease_normals` (N, from
// acute_crease_frames) the signs at crease points are decided on their faces' normals.
// Orients `normals` (N unit vectors, modified in place) consistently over each component of `graph`
// (points of dropped components keep their fit, oriented away from the cloud's centroid). When
// `input_normals` is N long and trusted (see NormalOptions) its directions and signs are used.
// kInvalidArgument on mismatched sizes; kCancelled.
Status orient_normals(const std::vector<Vec3>& points, const KnnGraph& graph, const std::vector<double>& spacing,
                      const std::vector<Vec3>& input_normals, const NormalOptions& options,
                      std::vector<Vec3>& normals, OrientationReport* report = nullptr, Progress* progress = nullptr,
                      const std::vector<uint8_t>* last = nullptr, const std::vector<CreaseFrame>* crease_normals = nullptr);

// The longest orientation seam that runs from the cloud's boundary to its boundary (OrientationReport::seam_*,
// normals.cpp) of the oriented `normals` over `graph` (the one orient_normals propagated over), into `rep`; a point
// is on the boundary when its `neighborhoods` leave a gap around it in its tangent plane, unless `crease` (N
// long, or empty) marks it: along an acute crease the points of one face leave that gap too.
void find_orientation_seam(const std::vector<Vec3>& points, const KnnGraph& graph, const Neighborhoods& neighborhoods,
                           const std::vector<double>& spacing, const std::vector<Vec3>& normals,
                           const std::vector<uint8_t>& crease, OrientationReport& rep);

}  // namespace quadcloud

namespace quadcloud {

// Thin parts (ENGINE.md stage 3, with the field stages on a thinned working cloud): a part thinner
// than the working neighbourhoods (an ear, a fin, a leaf) has both of its sides in the same working
// neighbourhoods, and Hoppe's propagation crosses from one side to the other there at no cost (the
// unoriented normals are parallel): a whole side, thin or not beyond, ends up with the other side's
// normals (armadillo_1m's left ear: the surrogate mesh came out open). find_thin_points flags the
// working points with another side of the surface across them in the full cloud; orient_normals
// enters them last, so the rest of each side takes its orientation around them; refit_thin_parts
// then refits the full cloud's normals around them (PCA over full-cloud neighbours near the tangent
// plane, oriented over a full-cloud graph whose edges stay near the tangent planes, one sign per
// connected piece from the transferred normals around the thin part, or outward when the piece is
// all thin and closes on itself).
struct ThinPartOptions {
  double radius = 0;      // find_thin_points: another side closer than this makes a point thin (> 0)
  double min_offset = 0;  // find_thin_points: ... and farther than this along its normal (spacings)
  double margin = 0;      // refit_thin_parts: working points this close to a thin one are refit too
                          // and give the refit pieces their sign
  int k = 16;             // full-cloud neighbours in each PCA fit and graph
  double max_plane_angle_deg = 40;  // graph edges and fit points leave the tangent plane by at most this
  double min_facing_cos = 0.8;      // the other side's normal is this close to parallel or antiparallel
};

struct ThinPartReport {
  int64_t working_thin = 0;   // working points with another side across them
  int64_t points_refit = 0;   // full-cloud points whose normal was refit
  int64_t points_flipped = 0; // of those, whose refit normal points against the transferred one
  int pieces = 0;             // connected pieces of refit points
};

// Working points (`points`, with unit `normals` of either sign) with another side of the surface
// across them in `dense` (the full cloud, same units): options.radius, min_offset, min_facing_cos.
std::vector<uint8_t> find_thin_points(const KnnIndex& dense, const std::vector<Vec3>& points,
                                      const std::vector<Vec3>& normals, const ThinPartOptions& options);

// Refits around the `thin` working points (find_thin_points; `working_index` over the working
// points): `nearest_working[i]` is the working point of full-cloud point i, `normals` (one per
// full-cloud point, the transferred ones) are refit in place. Points flagged in `near_crease` (one
// per full-cloud point, or null: near a working point on an acute crease) that sit on one (their
// kCreaseNeighbours nearest fit two planes) take its rounded normal, their signs decided on its
// faces' normals. kInvalidArgument on bad sizes.
Status refit_thin_parts(const KnnIndex& cloud_index, const KnnIndex& working_index, const std::vector<uint8_t>& thin,
                        const std::vector<int32_t>& nearest_working, const ThinPartOptions& options,
                        std::vector<Vec3>& normals, ThinPartReport* report = nullptr,
                        const std::vector<uint8_t>* near_crease = nullptr);

}  // namespace quadcloud
