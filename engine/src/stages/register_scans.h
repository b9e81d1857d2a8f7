// Fine registration of several scans of one object (issue 13). Depth scans merged with a
// registration error of a point spacing or two are one surface seen twice: each scan is a clean layer,
// the layers face the same way, and read as two sheets a spacing apart (sheets.h) or as noise of that
// size. register_scans() moves each scan rigidly onto the others before anything else reads the
// cloud: point-to-plane ICP of a sample of its points against the nearest point of the other scans
// (the target's plane fitted in its own scan, which is one layer), robust (Tukey) weights, the scans
// one after the other, a few sweeps. A correction that does not lower the scans' disagreement is
// not applied (exactly registered scans stay as they are).
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "quadcloud/engine/diagnostics.h"
#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"

namespace quadcloud {

// Points of each scan whose nearest point on the other scans is sought, per sweep (at 4000 the
// sweep's cases came out alike, in about twice the time).
constexpr int kRegisterSamples = 2000;
// Sweeps over the scans at most; fewer when no scan moved more than kRegisterSettled point spacings,
// or a sweep's pairs lie no closer than kRegisterSweepGain times the sweep's before (10 scans of a
// torus 1 point spacing off: median 0.33, 0.18, 0.13, 0.10, 0.088, 0.082, 0.079, 0.078 spacings, then
// under 1% a sweep; 14 of a genus-3 chain alike).
constexpr int kRegisterSweeps = 12;
constexpr double kRegisterSettled = 0.01;
constexpr double kRegisterSweepGain = 0.98;
// A pair is a point and the nearest point of another scan within this many point spacings (the
// registration errors this fixes: up to 2-3 spacings), whose fitted normals agree within 30 degrees
// and whose offset along the target's plane is under kRegisterInPlaneSpacings (else the point lies
// beyond the other scan's edge, not on it).
constexpr double kRegisterPairSpacings = 5.0;
constexpr double kRegisterInPlaneSpacings = 2.0;
constexpr double kRegisterNormalAgreement = 0.866;
// A scan's normals face one way when this share of them lie over 0.2 (in cosine) off the plane
// normal to their principal axis (a depth scan's, turned towards the viewer, all do).
constexpr double kRegisterViewCosine = 0.2;
constexpr double kRegisterOrientedShare = 0.9;
constexpr double kRegisterViewOffset = 0.1;
// Neighbours of a fitted plane, in the point's own scan.
constexpr int kRegisterPlaneNeighbours = 12;
// The step's ridge, relative to the mean of the normal matrix's diagonal (rotations scaled by the
// scan's radius about its centroid).
constexpr double kRegisterRidge = 1e-3;
// Scans with fewer points than this are not moved (their points are targets for the others).
constexpr std::size_t kRegisterMinScanPoints = 100;
// The correction is applied when it lowers the median distance between the scans to under this
// share of what it was.
constexpr double kRegisterMinGain = 0.9;

struct ScanCorrection {
  uint32_t scan = 0;          // the scan's number (PointCloud::scan_index)
  std::size_t points = 0;
  std::size_t pairs = 0;      // pairs with other scans at the last sweep
  double shift = 0;           // how far the correction moved the scan's centroid (the cloud's units)
  double rotation_deg = 0;    // the correction's rotation
  double residual_before = 0; // median |point-to-plane distance| of its pairs, before and after
  double residual_after = 0;
};

struct ScanRegistration {
  std::vector<ScanCorrection> scans;  // by scan number
  double spacing = 0;                 // the scans' median point spacing
  double residual_before = 0;         // median |point-to-plane distance| of all pairs, before and after
  double residual_after = 0;
  std::size_t pairs_before = 0, pairs_after = 0;
  int sweeps = 0;
  bool applied = false;               // the corrected positions were written back
};

// Registers the scans of `points` (scan_index[i] says whose point i is) to each other, in place (and
// `normals`, when not empty, turned alike), when that lowers their disagreement (kRegisterMinGain).
// `apply` false: only measured (the disagreement before and after), the points left as given.
StatusOr<ScanRegistration> register_scans(std::vector<Vec3>& points, std::vector<Vec3>& normals,
                                          const std::vector<uint32_t>& scan_index, Progress* progress,
                                          bool apply = true);

// Its figures as diagnostics counts (registration_*, per scan registration_scan_N_*) and, when it
// was applied, a warning naming the scans that disagreed and by how much (`scale`: input units per
// unit of `points`).
void report_registration(const ScanRegistration& registration, double scale, Diagnostics& diag);

// What a refusal of two layers in a cloud of several scans advises: register the scans (they
// disagree by ... where they overlap), not to sample them more densely. `registered`: whether
// register_scans() ran (it is turned off by QuadrangulateOptions::register_scans).
std::string misregistered_advice(const ScanRegistration& registration, bool registered, double scale);

}  // namespace quadcloud
