// size_field: see size_field.h.
#include "stages/size_field.h"

#include <algorithm>
#include <cmath>
#include <queue>
#include <utility>

#include "knn_index.h"
#include "parallel.h"

namespace quadcloud {
namespace {
constexpr const char* kStage = "size_field";
// A vertex is in a thin region when its size is under this share of max_edge (at 0.99 the holey
// plate's thickness made the whole plate one region).
constexpr double kThinRegionShare = 0.9;
}  // namespace

StatusOr<SizeField> compute_size_field(const Mesh& mesh, const std::vector<Vec3>& normals,
                                       const SizeFieldOptions& options, Progress* progress) {
  const std::size_t nv = mesh.vertex_count();
  if (!(options.min_edge > 0) || !(options.max_edge >= options.min_edge) || !std::isfinite(options.max_edge) ||
      !(options.feature_factor > 0) || !(options.gradation > 0) || !(options.exclude >= 0)) {
    return Status(StatusCode::kInvalidArgument, kStage, "bad size field options");
  }
  if (normals.size() != nv) return Status(StatusCode::kInvalidArgument, kStage, "one normal per vertex needed");
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.0));
  SizeField out;
  out.vertex_size.assign(nv, options.max_edge);
  if (nv == 0) return out;
  QC_ASSIGN_OR_RETURN(KnnIndex index, KnnIndex::build(mesh.vertices));
  // Only features thinner than this matter: a larger one gets max_edge anyway.
  const double reach = 2 * options.max_edge / options.feature_factor;
  std::vector<char> thin(nv, 0);
  parallel_for_chunks(static_cast<int64_t>(nv), [&](int64_t begin, int64_t end) {
    std::vector<int32_t> near;
    for (int64_t v = begin; v < end; ++v) {
      const Vec3& p = mesh.vertices[v];
      const Vec3& n = normals[v];
      index.radius(p, reach, near);
      double best = reach;
      for (int32_t q : near) {  // sorted by distance: the first that qualifies is the nearest
        const Vec3 d = mesh.vertices[q] - p;
        const double dist = d.norm();
        if (dist <= options.exclude) continue;
        if (normals[q].dot(n) >= options.opposed_cos) continue;
        if (std::abs(n.dot(d)) < options.across_cos * dist) continue;
        best = dist;
        break;
      }
      const double size = options.feature_factor * best / 2;
      if (size < options.max_edge) {
        out.vertex_size[v] = std::max(size, options.min_edge);
        thin[v] = 1;
      }
    }
  }, 256);
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 0.6));
  for (char t : thin) out.vertices_thin += t;

  // Grading: h(v) = min(h(v), h(u) + g |u - v|) over the edges, smallest first.
  std::vector<std::vector<int32_t>> adjacent(nv);
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    const auto face = mesh.face(f);
    for (std::size_t i = 0; i < face.size(); ++i) {
      const int32_t a = face[i], b = face[(i + 1) % face.size()];
      adjacent[a].push_back(b);
      adjacent[b].push_back(a);
    }
  }
  using Entry = std::pair<double, int32_t>;
  std::priority_queue<Entry, std::vector<Entry>, std::greater<Entry>> queue;
  for (std::size_t v = 0; v < nv; ++v) {
    if (thin[v]) queue.push({out.vertex_size[v], static_cast<int32_t>(v)});
  }
  while (!queue.empty()) {
    const auto [size, u] = queue.top();
    queue.pop();
    if (size > out.vertex_size[u]) continue;
    for (int32_t w : adjacent[u]) {
      const double s = size + options.gradation * (mesh.vertices[w] - mesh.vertices[u]).norm();
      if (s < out.vertex_size[w]) {
        out.vertex_size[w] = s;
        queue.push({s, w});
      }
    }
  }
  std::vector<char> seen(nv, 0);
  std::vector<int32_t> stack;
  for (std::size_t v = 0; v < nv; ++v) {
    if (seen[v] || !(out.vertex_size[v] < kThinRegionShare * options.max_edge)) continue;
    ++out.thin_regions;
    seen[v] = 1;
    stack.assign(1, static_cast<int32_t>(v));
    while (!stack.empty()) {
      const int32_t u = stack.back();
      stack.pop_back();
      for (int32_t w : adjacent[u]) {
        if (seen[w] || !(out.vertex_size[w] < kThinRegionShare * options.max_edge)) continue;
        seen[w] = 1;
        stack.push_back(w);
      }
    }
  }
  out.min_size = out.max_size = out.vertex_size[0];
  for (double s : out.vertex_size) {
    out.min_size = std::min(out.min_size, s);
    out.max_size = std::max(out.max_size, s);
    if (s <= 1.05 * options.min_edge) ++out.vertices_fine;
  }
  QC_RETURN_IF_ERROR(check_progress(progress, kStage, 1.0));
  return out;
}

std::vector<double> size_face_scale(const Mesh& mesh, const SizeField& field, double unit) {
  std::vector<double> scale(mesh.face_count(), 1.0);
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    const auto face = mesh.face(f);
    double sum = 0;
    for (int32_t v : face) sum += field.vertex_size[v];
    if (!face.empty()) scale[f] = sum / static_cast<double>(face.size()) / unit;
  }
  return scale;
}

}  // namespace quadcloud
