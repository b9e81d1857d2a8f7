// conformal_scale: a size field that makes the cross field integrable (stage 8, before the
// parameterization).
//
// The parameterization fits grad u, grad v to d1 / h, d2 / h per face. On a curved surface a unit
// cross field is not the gradient of anything: its tangential components jump across the edges
// (the field's "curl"), and the least-squares fit spreads that error as skewed, non-square quads.
// Scaled by e^-s, with s the log of the local edge in units of h, the field d1 e^-s can be closed
// where  grad s = -J grad(theta)  (theta the field's angle against a parallel frame, J the quarter
// turn): the curl correction of periodic global parameterization (Ray et al. 2006), the conformal
// factor of a cone metric with the field's singularities for cones. On the triangle mesh: per
// interior edge the field's rotation across it (the dual edge) is what the change of s along the
// edge, times the cotangent weight, must match; the least-squares s solves a cotangent Poisson
// system L s = b (one SPD solve on the vertices). What is left is the part no s can remove (the
// field's divergence, which turns the quads instead of growing them).
//
// s is normalized so that the mean quad edge stays h (area weighted, with e^-2s as the quads'
// density: the integral of e^-s equals that of e^-2s), per connected component, and clamped to
// [log min_scale, log max_scale]; `strength` scales it first. A size field (a wanted local edge) multiplies into face_scale.
#pragma once

#include <vector>

#include "quadcloud/engine/mesh.h"
#include "quadcloud/engine/status.h"
#include "stages/param_types.h"

namespace quadcloud::param {

struct ConformalScaleOptions {
  // The fraction of the solved log-scale applied (before the normalization and the clamp): 1 = the
  // conformal factor, 0 = none (every scale 1); in between, part of the angle gain for less variation
  // of the edge length.
  double strength = 1.0;
  double min_scale = 0.5;  // the local edge stays within [min_scale, max_scale] h
  double max_scale = 2.0;
};

struct ConformalScale {
  std::vector<double> vertex_log_scale;  // V: s at the vertices (0 at unused ones)
  std::vector<double> face_scale;        // F: e^s at the face (s the mean of its corners'), in units of h
  double min_scale = 1, max_scale = 1;   // of face_scale
  int clamped_vertices = 0;              // vertices whose s was clamped
  double curl_unscaled = 0;              // field_curl() with every scale 1
  double curl_scaled = 0;                // field_curl() with face_scale
};

// The log-scale for `field` on `mesh`. Deterministic.
StatusOr<ConformalScale> solve_conformal_scale(const Mesh& mesh, const TriTopology& topo, const CrossField& field,
                                               const ConformalScaleOptions& options);

// How far the per-face 1-forms w = d1 / scale_f and d2 / scale_f are from closed: their discrete curl
// per face, half the sum of the jumps (w_g - w_f) . e of their tangential components along its three
// edges e (counter-clockwise; g across e, its cross matched to f's by the period jump), is zero for
// the gradients of a piecewise-linear chart. Returned: its RMS relative to |w_f| per unit area,
//   sqrt(sum_f scale_f^2 (curl_f(d1)^2 + curl_f(d2)^2) / sum_f area_f),
// over the faces away from the boundary and from singular vertices (the quarter turn around one is
// the cone: no scale removes it). Relative, so that it measures the quads' shape error wherever they
// are small or large. `face_scale` empty: every scale 1.
double field_curl(const Mesh& mesh, const TriTopology& topo, const CrossField& field,
                  const std::vector<double>& face_scale);

}  // namespace quadcloud::param
