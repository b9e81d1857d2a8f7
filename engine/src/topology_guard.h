// The topology guard of quadrangulate(): what the cloud's surface is at the resolution its sampling
// supports, and whether a mesh is that surface (issue 13: "never a silent bad mesh").
//
// A uniform target edge h cannot resolve a handle, tunnel, gap between sheets or thin part narrower
// than about 2h: the surrogate closes or tears it. The reference is a surrogate triangulation of the
// same oriented cloud at a fine spacing (about the spacing of the surrogate at the smallest edge the
// engine allows, 1.5 point spacings, or coarser for noise and for very large clouds); its components,
// boundary loops and Euler characteristic are the cloud's topology. quadrangulate() compares every
// result with it, meshes finer where they differ, and fails with a reason when nothing finer works.
#pragma once

#include <string>
#include <vector>

#include "quadcloud/engine/metrics.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/knn_graph.h"
#include "stages/surrogate_mesh.h"

namespace quadcloud {

// Boundary loops of the reference shorter than this many sample spacings are gaps in its sampling,
// not boundaries of the surface: the topology counts them as filled. The surrogate's own limit for
// regrowing a loop (max_regrow_perimeter); at its hole limit (40) the open ends of a 10k-point tube
// (35 spacings around) counted as holes.
constexpr double kShortLoopSpacings = 12;
// ... unless the loop bounds a disc of the cloud's surface with no point within this many point
// spacings of its centre: no gap of the sampling (in a uniform random sampling an empty disc of radius
// r spacings has a chance of about exp(-pi r^2) per spacing^2 of area: 5e-13 at 3) but a hole. A
// sphere with a cap 8 point spacings across removed (its loop 10 reference spacings long) read 3.8 and
// was closed by the length alone; the short loops of the bench runs (bench/compare_outputs.py: scan
// gaps, loops around the pretzel's and the holey plate's thin tubes, camelhead's curls) read at most
// 2.5 (topology_guard.cpp, empty_disc_spacings).
constexpr double kEmptyDiscSpacings = 3;

struct CloudTopology {
  int components = 0;
  int boundary_loops = 0;       // long loops only (the surface's boundaries)
  int euler = 0;                // with the short loops filled
  int short_loops = 0;          // loops counted as filled (short and around no empty disc, or not one-sided)
  std::vector<Vec3> boundary;   // vertices of the long loops (the real boundaries)
  std::vector<int> boundary_loop_sizes;  // how many of `boundary`'s vertices each real loop has, in order
  double spacing = 0;  // sample spacing of the reference surrogate (units of the cloud)
  int vertices = 0;    // its vertices
  // The same without the bridges (kBridgeAngleDeg): faces across a gap the sampling cannot resolve.
  int bridge_faces = 0;
  int components_unbridged = 0, boundary_loops_unbridged = 0, euler_unbridged = 0;
  // When the unbridged surrogate has more pieces than the bridged one: the share of its vertices
  // outside its `components` largest pieces (the fragments the bridges alone joined), else 0.
  double unbridged_fragment_share = 0;
  // The share of the cloud's points on a sampled sheet (kCoverDenseNeighbours within a spacing) that
  // lie farther than kCoverSpacings spacings from every vertex of the surrogate (with `cloud` only):
  // parts of the cloud the reading leaves out.
  double uncovered = 0;
  // The share of probes (kFacingProbes faces) of the reference's closed pieces (but for short loops)
  // that face the other way from most probes of their piece: from a face's centroid along its
  // normal a ray crosses the reference an even number of times when the face faces out of the solid
  // its piece bounds, odd when into it. A closed embedded surface faces out of its solid (or into
  // it) everywhere; a piece whose faces do both is none (kMaxCrossedFacing): its orientation crossed
  // between two sheets closer than the sampling resolves, where it meshed them as one.
  double crossed_facing = 0;
  // Set by the engine on clouds with acute creases: the reference's vertices near one that lie within
  // a point spacing of two of its pieces at once, when enough to be the crease torn apart (its pieces
  // meet there; quadrangulate.cpp torn_crease), else 0.
  int torn_crease_points = 0;
  double genus() const { return (2.0 * components - euler - boundary_loops) / 2.0; }
};

// A face of the reference surrogate is a bridge when its normal is at more than this angle to one of
// its vertices' normals: it spans a gap narrower than the sampling resolves, across to another sheet
// (the two sides of a part thinner than about a spacing, or a curl touching itself: camelhead's ear,
// 1.6 spacings thick, is bridged into two handles at both reference spacings). At a crease of 90
// degrees a face is about 45 degrees off its vertices' fitted normals. The cloud supports both
// readings of a bridged gap, so a result may match the reference with or without its bridges (with
// the same components). camelhead: at 75 degrees 46 bridges, one handle left; at 65 both handles
// gone; at 55 the unbridged reference falls into 3 pieces (then it is not used).
constexpr double kBridgeAngleDeg = 65;
// An unbridged reading in more pieces than the bridged one can be a reading of the cloud (its genus
// the sum over its pieces; topology_matches' `fragments`) when the pieces beyond the bridged
// reading's count hold at most this share of its vertices: fragments of a curl whose only joins
// were bridges. camelhead in 8 random orders of its points (bench/order_check.py): the fine
// reference read chi -5 to -1 (genus 1-3) with its 92-113 bridges and, in 7 of 8, chi 3 or 5 in 2 or
// 3 pieces without them (genus 0, the cloud's; the extra pieces 0.06-0.19% of its vertices, closed
// fragments of the ear); in the file's order genus 0 in one piece without them. Not a test by
// itself: holey-plate-1000's fine reference (genus 16, right) reads genus 15 in 2 pieces without its
// bridges, the extra piece 0.05% (a through-hole's wall cut off), so quadrangulate.cpp reads
// fragments only where the coarser reading has at least the fine one's handles (bench/README.md,
// 2026-12-26, camelhead's references over point orders).
constexpr double kMaxBridgeFragmentShare = 0.01;

// The topology of a surrogate of `oriented` (unit oriented normals) at `options.spacing`.
// Errors: those of subsample_poisson and build_surrogate_mesh.
StatusOr<CloudTopology> estimate_cloud_topology(const PointCloud& oriented, const KnnIndex& index,
                                                const SurrogateOptions& options, Progress* progress = nullptr,
                                                SurrogateMesh* built = nullptr);  // out, when set: the surrogate

// The topology of a surrogate that was already built (at `spacing`). With `cloud` (an index over the
// cloud's points) a loop is a real boundary only if the cloud is one-sided along it: at most of its
// vertices the cloud points near it (the kLoopProbeNeighbours nearest, or all within
// kLoopProbeSpacings sample spacings when those are nearer) have their centroid off the vertex by more
// than kOneSidedOffset of their RMS radius (a half-disk: 0.6, a full disk: 0); else it is a gap of
// the sampling and counted as filled, like the short ones.
// ... and at most kOtherSheetShare of them lie farther than kOtherSheetOffset sample spacings off its
// tangent plane (else the vertex is on the rim of a part thinner than the sampling, two sheets).
// Isolated vertices (kIsolatedPoints) do not vote; a vertex whose centroid alone fails, between two
// loop neighbours that pass, is a notch of the loop and is read at their midpoint instead
// (topology_guard.cpp, one_sided_loop).
// The reach: on a dense cloud (the reference spacing 4-10 point spacings: 3M points, a reference capped
// at kReferenceMaxSamples) the 32 nearest span under a spacing and see a full disk around a boundary
// vertex a little inside the rim: the open ends of a 3M-point tube (streamed) had sided shares 0.26
// and 0.60 and one counted as a gap; within 1.5 spacings 0.82-0.97 at 300k-3M points. At 2 spacings
// the other-sheet test takes two parallel sheets 1.7 spacings apart (4 point spacings) for one thin
// part; with the centroid over 2 spacings and the other side looked for within 1-1.4 only, camelhead
// lost its one loop; 1.3, 1.5 and 1.7 keep both (topology_guard_test).
constexpr int kLoopProbeNeighbours = 32;
constexpr double kLoopProbeSpacings = 1.5;
constexpr double kOneSidedOffset = 0.3;
constexpr double kOtherSheetShare = 0.2;
constexpr double kOtherSheetOffset = 0.6;
// A loop vertex whose cloud point has at most kIsolatedPoints cloud points (itself included) within
// kIsolatedSpacings point spacings is an outlier the reference took in: it does not vote. On a sampled
// sheet, even on its rim, about 14 lie that close (a half disc); the loop vertices of the bench runs had
// at least 2 (bunny-merged's sparse scan lines), the outliers of a tube with 1% uniform outliers 1.
constexpr int kIsolatedPoints = 1;
constexpr double kIsolatedSpacings = 3.0;
constexpr double kCoverSpacings = 2.0;
constexpr int kCoverDenseNeighbours = 8;
constexpr std::size_t kCoverProbes = 20000;  // cloud points probed (evenly strided)
constexpr std::size_t kFacingProbes = 256;  // faces probed (evenly strided over the closed pieces)
constexpr double kFacingMarchSpacings = 4;  // a probe's ray tests the faces within this many spacings of it
CloudTopology topology_of(const SurrogateMesh& surrogate, double spacing, const KnnIndex* cloud = nullptr);

// True when `mesh` is a manifold with the components and the genus of `reference`. Loops are not
// compared: the mesh's loops are those that follow the reference's real boundaries (the clean-up
// fills the others), and on raw scans the reference keeps scan holes as loops (bunny-merged: 6 loops
// in both references, genus 0 like the mesh's one loop; comparing loops failed it after 4 runs).
// With `fragments`, also the unbridged reading in more pieces when they are fragments
// (kMaxBridgeFragmentShare), its genus summed over its pieces, the mesh in the bridged one's pieces.
bool topology_matches(const TopologyReport& mesh, const CloudTopology& reference, bool fragments = false);

// Whether a mesh's boundary loops join real loops of a reference (CloudTopology::boundary): a band
// torn across keeps the genus and the components, its two rims one loop (the narrow annulus r 0.9-1.0
// of 5000 points at 500-2000 quads: chi 1, 1 loop for chi 0, 2 loops, exit 0). A real loop counts when
// the run's surrogate also has it (most of its vertices within `tolerance` of a surrogate boundary
// vertex) and it is at least kTornLoopMinTolerances tolerances long; a mesh loop runs along it when
// at least kTornRunShare of its length in edges `h` of the mesh loop's vertices have their nearest
// real boundary vertex (within `tolerance`) on it; a mesh loop that runs along two of them joins them.
// The length floor: the raw bunny scans' ragged rims have real loops of 4-15 vertices (5-13
// tolerances long) within a tolerance of the long rim loop, and their meshes' one rim loop passes
// both (at 20 tolerances bun045 was refined from chi 2, 2 loops to chi 1, 3 loops). A minimum distance
// between the joined loops does not tell a tear: a torn annulus' rims come within a tolerance of
// each other where its band is sampled thinnest, which is where it tears.
// Not counted: a real loop the mesh caps (thin tubes at 500 quads). Tried: capped when fewer than
// half of its vertices have a mesh boundary vertex within `tolerance`; it refused 4 of the 6 raw
// bunny scans main meshes, also only where the surface meets the loop's plane at over 45 degrees
// (bench/README.md, 2026-12-26).
struct LoopMatch {
  int followed = 0;  // long real loops the surrogate has
  int merged = 0;    // real loops joined to another
  bool ok() const { return merged == 0; }
};
constexpr double kTornLoopMinTolerances = 50;
constexpr double kTornRunShare = 0.3;
LoopMatch match_boundary_loops(const Mesh& mesh, const CloudTopology& reference, const KnnIndex* surrogate_boundary,
                               double tolerance, double h);

// True when the bridges change `reference`'s reading (its components, loops or chi differ without
// them): the sampling at its spacing does not tell a handle from a gap. The pretzel of 24000 points
// (tubes 2.5 point spacings in radius, 2 reference spacings across at 2.5) read genus 0 (seed 7)
// and 1 (seed 1) for 3 at the coarse spacing, with 55 and 67 bridge faces; at 1.5 spacings, genus 3.
bool bridges_change_reading(const CloudTopology& reference);

// True when each closed piece of `reference` faces one way (CloudTopology::crossed_facing at most
// kMaxCrossedFacing): it bounds solids, as a reading of a cloud must. Measured (256 probes): at most
// 0.040 on the 32 runs of bench/compare_outputs.py (torus-noise-03; the pretzels and the holey plate
// 0.004-0.012, the others 0.000) and 0.064 on the right runs of bench/sweep_unseen.py (the torus
// with 5% outliers); 0.44-0.49 on two unit spheres touching and 1 or 2 point spacings apart, read as
// one piece (one sphere's normals inward: the orientation crossed between them); 0.137 on two nested
// boxes 3 spacings apart read as one piece of genus 44 (the fine reference, 0.000, reads the two
// boxes); 0.174 on a sparse noisy torus read as two pieces (refused for its noise).
constexpr double kMaxCrossedFacing = 0.1;
bool bounds_solids(const CloudTopology& reference);

// "chi -4, 2 boundary loops, 1 component" for messages.
std::string describe(int euler, int loops, int components);
std::string describe(const TopologyReport& t);
std::string describe(const CloudTopology& t);

}  // namespace quadcloud
