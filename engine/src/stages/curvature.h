// Stage 4: curvature tensor and principal directions by normal fitting (Kalogerakis et al. 2007,
// the paper's ref. [19]): per point, a least-squares 2x2 shape operator II with II * dp ~ dn over the
// neighbours (offsets and normal differences in the tangent frame), robustly reweighted, then
// smoothed over the neighbourhood. Sign convention: with outward normals a convex point has
// kappa > 0 (a sphere of radius r: kappa1 = kappa2 = 1/r).
#pragma once

#include <vector>

#include "quadcloud/engine/point_cloud.h"
#include "quadcloud/engine/progress.h"
#include "quadcloud/engine/status.h"
#include "stages/knn_graph.h"

namespace quadcloud {

struct CurvatureOptions {
  int k = 20;                   // neighbours in the fit (<= neighborhoods.k)
  int irls_iterations = 3;      // robust (Cauchy) reweighting passes after the first fit
  double min_normal_dot = 0.5;  // neighbours whose normal differs more (n_i . n_j below) are ignored
  int smoothing_passes = 3;     // passes averaging the fitted tensors over the neighbourhood (noise)
};

// Per-point principal curvatures and directions.
struct PrincipalCurvature {
  double kappa1 = 0;            // larger principal curvature, 1 / units of the points
  double kappa2 = 0;            // smaller principal curvature (kappa1 >= kappa2)
  Vec3 d1 = Vec3::UnitX();      // unit tangent direction of kappa1 (sign arbitrary)
  Vec3 d2 = Vec3::UnitY();      // unit tangent direction of kappa2, d2 = n x d1
  double anisotropy = 0;        // |kappa1 - kappa2| / (|kappa1| + |kappa2|), in [0, 1]; 0 when both are 0
  double coherence = 0;         // in [0, 1]: how much the neighbourhood's principal directions agree
                                // (|smoothed anisotropic part| / smoothed |anisotropic part|); noise ~ 0
};

// Curvature of every point from oriented unit `normals`; N results. kInvalidArgument, kCancelled.
StatusOr<std::vector<PrincipalCurvature>> estimate_curvature(const std::vector<Vec3>& points,
                                                             const Neighborhoods& neighborhoods,
                                                             const std::vector<Vec3>& normals,
                                                             const CurvatureOptions& options,
                                                             Progress* progress = nullptr);

// A deterministic unit tangent vector orthogonal to the unit normal `n` (the frame's first axis).
Vec3 tangent_basis(const Vec3& n);

}  // namespace quadcloud
