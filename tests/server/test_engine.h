// A small, honest stand-in for the engine, for service tests that must not depend on engine quality:
// the quad mesh is the cloud's bounding box (6 quads, outward), the triangle mesh the same box split
// into 12 triangles. It reports progress in `steps` steps, sleeps `step_delay` per step in small
// slices, and stops with kCancelled as soon as Progress says so.
#pragma once

#include <chrono>
#include <thread>

#include "quadcloud/engine/quadrangulate.h"

namespace quadcloud::testing {

struct BoxEngineOptions {
  int steps = 4;
  std::chrono::milliseconds step_delay{5};
};

inline StatusOr<QuadrangulateResult> box_engine(const PointCloud& cloud, const QuadrangulateOptions& options,
                                                Progress* progress, BoxEngineOptions engine = {}) {
  (void)options;
  const auto start = std::chrono::steady_clock::now();
  if (cloud.size() < 4) return Status(StatusCode::kDegenerateInput, "box", "fewer than 4 points");
  for (int i = 0; i < engine.steps; ++i) {
    QC_RETURN_IF_ERROR(check_progress(progress, "box", static_cast<double>(i) / engine.steps));
    const auto step_end = std::chrono::steady_clock::now() + engine.step_delay;
    while (std::chrono::steady_clock::now() < step_end) {
      if (progress && progress->cancelled()) return Status(StatusCode::kCancelled, "box", "cancelled");
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
  }
  QC_RETURN_IF_ERROR(check_progress(progress, "box", 1.0));
  const BoundingBox box = bounding_box(cloud.positions);
  QuadrangulateResult r;
  for (int i = 0; i < 8; ++i) {
    r.quads.vertices.emplace_back(i & 1 ? box.max.x() : box.min.x(), i & 2 ? box.max.y() : box.min.y(),
                                  i & 4 ? box.max.z() : box.min.z());
  }
  // Faces counter-clockwise seen from outside: -x, +x, -y, +y, -z, +z.
  const int32_t faces[6][4] = {{0, 4, 6, 2}, {1, 3, 7, 5}, {0, 1, 5, 4}, {2, 6, 7, 3}, {0, 2, 3, 1}, {4, 5, 7, 6}};
  r.triangles.vertices = r.quads.vertices;
  for (const auto& f : faces) {
    r.quads.add_face({f[0], f[1], f[2], f[3]});
    r.triangles.add_face({f[0], f[1], f[2]});
    r.triangles.add_face({f[0], f[2], f[3]});
  }
  r.diagnostics.counts["points"] = static_cast<double>(cloud.size());
  r.diagnostics.timings.push_back(
      {"box", std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count()});
  r.diagnostics.quad_metrics.quad_fraction = 1.0;
  r.diagnostics.quad_metrics.face_degree_histogram[4] = 6;
  return r;
}

}  // namespace quadcloud::testing
