#include "stages/knn_graph.h"

#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <numeric>
#include <utility>

#include "parallel.h"

namespace quadcloud {
namespace {

constexpr double kPi = 3.14159265358979323846;

}  // namespace

StatusOr<Neighborhoods> compute_neighborhoods(const KnnIndex& index, int k, Progress* progress, int wide_k,
                                              std::vector<int32_t>* wide) {
  const std::size_t n = index.size();
  if (k <= 0) return Status(StatusCode::kInvalidArgument, "neighborhoods", "k must be positive");
  if (wide == nullptr || wide_k <= k) wide_k = 0;
  if (wide_k > 0) wide->assign(n * wide_k, -1);
  Neighborhoods nb;
  nb.k = k;
  nb.indices.assign(n * k, -1);
  nb.sqdist.assign(n * k, 0.0);
  const std::vector<Vec3>& pts = index.points();
  const std::vector<uint32_t>& order = index.spatial_order();  // the queries walk the tree's cells in turn
  constexpr int64_t kBlock = 1 << 15;
  for (int64_t start = 0; start < static_cast<int64_t>(n); start += kBlock) {
    QC_RETURN_IF_ERROR(check_progress(progress, "neighborhoods", static_cast<double>(start) / n));
    const int64_t end = std::min<int64_t>(n, start + kBlock);
    parallel_for_chunks(end - start, [&](int64_t b, int64_t e) {
      std::vector<int32_t> idx(std::max(k + 1, wide_k));
      std::vector<double> d2(idx.size());
      for (int64_t t = b; t < e; ++t) {
        const int64_t i = order.empty() ? start + t : order[start + t];
        int count = 0;
        if (wide_k > 0) {
          // The k + 1 nearest are the first k + 1 of the wide_k (both sorted by distance, ties by
          // index) unless the (k+1)-th ties with the next: then which of them a query of k + 1 keeps
          // depends on the tree's traversal, and it is asked.
          count = index.knn(pts[i], wide_k, idx.data(), d2.data());
          std::copy(idx.begin(), idx.begin() + count, wide->begin() + i * wide_k);
          if (count > k + 1 && d2[k] == d2[k + 1]) count = index.knn(pts[i], k + 1, idx.data(), d2.data());
          count = std::min(count, k + 1);
        } else {
          count = index.knn(pts[i], k + 1, idx.data(), d2.data());
        }
        int w = 0;
        for (int c = 0; c < count && w < k; ++c) {
          if (idx[c] == i) continue;  // the point itself (a duplicate of it stays)
          nb.indices[i * k + w] = idx[c];
          nb.sqdist[i * k + w] = d2[c];
          ++w;
        }
      }
    }, 256);
  }
  return nb;
}

std::vector<double> local_spacing(const Neighborhoods& nb, int m) {
  const std::size_t n = nb.k == 0 ? 0 : nb.indices.size() / nb.k;
  std::vector<double> spacing(n, 0.0);
  m = std::clamp(m, 1, std::max(nb.k, 1));
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    double sum = 0;
    int count = 0;
    for (int c = 0; c < m; ++c) {
      if (nb.indices[i * nb.k + c] < 0) break;
      sum += std::sqrt(nb.sqdist[i * nb.k + c]);
      ++count;
    }
    spacing[i] = count > 0 ? sum / count : 0.0;
  });
  return spacing;
}

int64_t KnnGraph::find_edge(int32_t i, int32_t j) const {
  const auto begin = neighbors.begin() + offsets[i];
  const auto end = neighbors.begin() + offsets[i + 1];
  const auto it = std::lower_bound(begin, end, j);
  return (it != end && *it == j) ? static_cast<int64_t>(it - neighbors.begin()) : -1;
}

namespace {

// Label connected components by BFS over the CSR rows; returns the component sizes.
std::vector<int64_t> label_components(const std::vector<int32_t>& offsets, const std::vector<int32_t>& neighbors,
                                      std::vector<int32_t>& label) {
  const std::size_t n = offsets.size() - 1;
  label.assign(n, -1);
  std::vector<int64_t> sizes;
  std::vector<int32_t> queue;
  for (std::size_t s = 0; s < n; ++s) {
    if (label[s] >= 0) continue;
    const int32_t id = static_cast<int32_t>(sizes.size());
    queue.assign(1, static_cast<int32_t>(s));
    label[s] = id;
    for (std::size_t q = 0; q < queue.size(); ++q) {
      const int32_t v = queue[q];
      for (int32_t e = offsets[v]; e < offsets[v + 1]; ++e) {
        if (label[neighbors[e]] < 0) {
          label[neighbors[e]] = id;
          queue.push_back(neighbors[e]);
        }
      }
    }
    sizes.push_back(static_cast<int64_t>(queue.size()));
  }
  return sizes;
}

}  // namespace

StatusOr<KnnGraph> build_knn_graph(const std::vector<Vec3>& points, const Neighborhoods& nb,
                                   const std::vector<Vec3>& normals, const std::vector<double>& spacing,
                                   const KnnGraphOptions& options, Progress* progress) {
  const std::size_t n = points.size();
  if (normals.size() != n || spacing.size() != n || nb.indices.size() != n * static_cast<std::size_t>(nb.k)) {
    return Status(StatusCode::kInvalidArgument, "knn_graph", "points, normals, spacing and neighbourhoods differ in size");
  }
  if (options.k <= 0) return Status(StatusCode::kInvalidArgument, "knn_graph", "k must be positive");
  QC_RETURN_IF_ERROR(check_progress(progress, "knn_graph", 0.0));
  const int k = std::min(options.k, nb.k);
  const double cos_normal = std::cos(options.max_normal_angle_deg * kPi / 180.0);
  const double sin_tangent = std::sin(options.max_tangent_angle_deg * kPi / 180.0);

  // Candidate directed edges that pass every rule; 0 = kept, 1/2/3 = pruned by normal/length/tangent.
  std::vector<uint8_t> verdict(n * k, 4);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    for (int c = 0; c < k; ++c) {
      const int32_t j = nb.indices[i * nb.k + c];
      if (j < 0) break;
      const Vec3 d = points[j] - points[i];
      const double len = d.norm();
      const double dot = normals[i].dot(normals[j]);
      uint8_t v = 0;
      if ((options.normals_oriented ? dot : std::abs(dot)) < cos_normal) {
        v = 1;
      } else if (len > options.max_length_spacings * std::max(spacing[i], spacing[j])) {
        v = 2;
      } else if (len > 0 && (std::abs(d.dot(normals[i])) > sin_tangent * len ||
                             std::abs(d.dot(normals[j])) > sin_tangent * len)) {
        v = 3;
      }
      verdict[i * k + c] = v;
    }
  });
  KnnGraph g;
  std::vector<std::pair<int32_t, int32_t>> edges;  // accepted (i, j), one direction
  edges.reserve(n * k);
  std::vector<int32_t> offsets(n + 1, 0);
  for (std::size_t i = 0; i < n; ++i) {
    for (int c = 0; c < k; ++c) {
      const uint8_t v = verdict[i * k + c];
      if (v == 4) break;
      if (v == 1) ++g.pruned_normal;
      if (v == 2) ++g.pruned_length;
      if (v == 3) ++g.pruned_tangent;
      if (v != 0) continue;
      const int32_t j = nb.indices[i * nb.k + c];
      if (j == static_cast<int32_t>(i)) continue;
      edges.emplace_back(static_cast<int32_t>(i), j);
      ++offsets[i + 1];
      ++offsets[j + 1];
    }
  }
  QC_RETURN_IF_ERROR(check_progress(progress, "knn_graph", 0.5));
  // Rows by counting (both directions), then each row sorted and deduplicated on its own: the same
  // CSR as sorting all 2E pairs, which took 4% of a 50k-point run.
  for (std::size_t i = 0; i < n; ++i) offsets[i + 1] += offsets[i];
  std::vector<int32_t> all(offsets[n]);
  {
    std::vector<int32_t> cursor(offsets.begin(), offsets.end() - 1);
    for (const auto& [i, j] : edges) {
      all[cursor[i]++] = j;
      all[cursor[j]++] = i;
    }
  }
  edges.clear();
  edges.shrink_to_fit();
  std::vector<int32_t> row_size(n);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    int32_t* begin = all.data() + offsets[i];
    int32_t* end = all.data() + offsets[i + 1];
    std::sort(begin, end);
    row_size[i] = static_cast<int32_t>(std::unique(begin, end) - begin);
  });
  std::vector<int32_t> neighbors;
  neighbors.reserve(all.size());
  for (std::size_t i = 0; i < n; ++i) {
    neighbors.insert(neighbors.end(), all.begin() + offsets[i], all.begin() + offsets[i] + row_size[i]);
    offsets[i] = static_cast<int32_t>(neighbors.size()) - row_size[i];
  }
  offsets[n] = static_cast<int32_t>(neighbors.size());
  all.clear();
  all.shrink_to_fit();

  // Drop tiny components by rebuilding the rows without their points.
  std::vector<int32_t> label;
  const std::vector<int64_t> sizes = label_components(offsets, neighbors, label);
  const int64_t min_size = std::max<int64_t>(options.min_component_points,
                                             static_cast<int64_t>(options.min_component_fraction * n));
  g.min_component_size = min_size;
  std::vector<int32_t> remap(sizes.size(), -1);
  for (std::size_t c = 0; c < sizes.size(); ++c) {
    if (sizes[c] >= min_size) {
      remap[c] = g.num_components++;
    } else {
      ++g.dropped_components;
      g.dropped_points += sizes[c];
      g.largest_dropped = std::max(g.largest_dropped, sizes[c]);
    }
  }
  g.component.resize(n);
  g.offsets.assign(n + 1, 0);
  g.neighbors.reserve(neighbors.size());
  for (std::size_t i = 0; i < n; ++i) {
    g.component[i] = remap[label[i]];
    if (g.component[i] >= 0) {
      g.neighbors.insert(g.neighbors.end(), neighbors.begin() + offsets[i], neighbors.begin() + offsets[i + 1]);
    }
    g.offsets[i + 1] = static_cast<int32_t>(g.neighbors.size());
  }
  return g;
}

}  // namespace quadcloud
