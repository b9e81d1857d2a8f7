#include "knn_index.h"

#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <new>
#include <nanoflann.hpp>
#include <string>
#include <utility>

#include "morton.h"
#include "parallel.h"

namespace quadcloud {
namespace {

// nanoflann's dataset adaptor over a std::vector<Vec3>.
struct PointAdaptor {
  const std::vector<Vec3>* points = nullptr;
  std::size_t kdtree_get_point_count() const { return points->size(); }
  double kdtree_get_pt(std::size_t i, std::size_t dim) const { return (*points)[i][static_cast<int>(dim)]; }
  template <class Box>
  bool kdtree_get_bbox(Box&) const { return false; }
};

using Tree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<double, PointAdaptor>, PointAdaptor,
                                                 3, uint32_t>;


// Below this many points the tree is built over the points as given.
constexpr std::size_t kSpatialOrderMin = 4096;

}  // namespace

// The tree is built over a copy of the points in Morton order of a 2^21 grid over their bounding
// box, not in the caller's order: a scan's or a generator's order can be spatially random, and
// then the build's partitions and every query's leaf visits miss the caches at each step (a 1M-point
// random-order tube: the build 5x and 7-NN queries 6x slower than over the sorted copy, here). The
// tree's indices are mapped back to the caller's (`original`) before the results are ordered, so
// queries answer exactly what they did over the points as given (the k nearest, ties by index).
struct KnnIndex::Impl {
  std::vector<Vec3> points;  // as given
  std::vector<Vec3> sorted;  // in Morton order (empty: the tree is over `points`)
  std::vector<uint32_t> original;  // sorted position -> index in `points`
  PointAdaptor adaptor;
  std::unique_ptr<Tree> tree;
  uint32_t to_original(uint32_t i) const { return original.empty() ? i : original[i]; }
};

namespace {

void sort_spatially(KnnIndex::Impl& impl) {
  const std::size_t n = impl.points.size();
  if (n < kSpatialOrderMin) return;
  const std::vector<int32_t> order = spatial_order(impl.points);  // by (code, index)
  impl.sorted.resize(n);
  impl.original.resize(n);
  parallel_for(static_cast<int64_t>(n), [&](int64_t i) {
    impl.sorted[i] = impl.points[order[i]];
    impl.original[i] = static_cast<uint32_t>(order[i]);
  });
}

}  // namespace

KnnIndex::KnnIndex(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
KnnIndex::KnnIndex(KnnIndex&&) noexcept = default;
KnnIndex& KnnIndex::operator=(KnnIndex&&) noexcept = default;
KnnIndex::~KnnIndex() = default;

StatusOr<KnnIndex> KnnIndex::build(std::vector<Vec3> points) {
  for (const Vec3& p : points) {
    if (!p.allFinite()) return Status(StatusCode::kInvalidArgument, "neighborhoods", "non-finite point coordinate");
  }
  if (points.size() >= std::size_t{1} << 31) {
    return Status(StatusCode::kTooLarge, "neighborhoods", "more than 2^31 points");
  }
  try {
    auto impl = std::make_unique<Impl>();
    impl->points = std::move(points);
    sort_spatially(*impl);
    impl->adaptor.points = impl->sorted.empty() ? &impl->points : &impl->sorted;
    // Leaves of 16: nanoflann 1.4 splits a run of identical points at its midpoint, so duplicates
    // only make leaves deeper, never loop; larger leaves keep such trees shallow.
    // Built once, here: nanoflann's constructor builds the index unless told to skip it (this
    // called buildIndex() again after it, and built every tree twice).
    impl->tree = std::make_unique<Tree>(
        3, impl->adaptor,
        nanoflann::KDTreeSingleIndexAdaptorParams(16, nanoflann::KDTreeSingleIndexAdaptorFlags::SkipInitialBuildIndex));
    if (!impl->points.empty()) impl->tree->buildIndex();
    return KnnIndex(std::move(impl));
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, "neighborhoods", "out of memory building the kd-tree");
  } catch (const std::exception& e) {
    return Status(StatusCode::kInternal, "neighborhoods", std::string("kd-tree build failed: ") + e.what());
  }
}

std::size_t KnnIndex::size() const { return impl_->points.size(); }
const std::vector<Vec3>& KnnIndex::points() const { return impl_->points; }
const std::vector<uint32_t>& KnnIndex::spatial_order() const { return impl_->original; }

namespace {

// The k nearest within squared distance `bound` (all of them when `bound` is infinite), sorted.
int bounded_knn(const KnnIndex::Impl& impl, const Vec3& query, int k, double bound, int32_t* out_indices,
                double* out_sqdist, Vec3* out_points) {
  const Tree& tree = *impl.tree;
  const std::size_t size = impl.points.size();
  if (k <= 0 || size == 0) return 0;
  const std::size_t want = std::min<std::size_t>(static_cast<std::size_t>(k), size);
  // nanoflann writes uint32_t indices; int32_t has the same layout for indices < 2^31.
  static_assert(sizeof(int32_t) == sizeof(uint32_t));
  nanoflann::KNNResultSet<double, uint32_t> result(want);
  result.init(reinterpret_cast<uint32_t*>(out_indices), out_sqdist);
  // init() puts the "worst distance" sentinel in the last slot: a finite one bounds the search
  // (points are taken while closer than it, cells pruned beyond it) until k are found.
  if (bound < std::numeric_limits<double>::max()) out_sqdist[want - 1] = bound;
  tree.findNeighbors(result, query.data(), nanoflann::SearchParams());
  const int count = static_cast<int>(result.size());
  if (out_points != nullptr) {
    const std::vector<Vec3>& tree_points = *impl.adaptor.points;
    for (int m = 0; m < count; ++m) out_points[m] = tree_points[static_cast<uint32_t>(out_indices[m])];
  }
  if (!impl.original.empty()) {
    for (int m = 0; m < count; ++m) out_indices[m] = static_cast<int32_t>(impl.original[out_indices[m]]);
  }
  // Order ties by index so results do not depend on the tree's traversal.
  for (int a = 1; a < count; ++a) {
    for (int b = a; b > 0 && out_sqdist[b] == out_sqdist[b - 1] && out_indices[b] < out_indices[b - 1]; --b) {
      std::swap(out_indices[b], out_indices[b - 1]);
      if (out_points != nullptr) std::swap(out_points[b], out_points[b - 1]);
    }
  }
  return count;
}

}  // namespace

int KnnIndex::knn(const Vec3& query, int k, int32_t* out_indices, double* out_sqdist, Vec3* out_points) const {
  return bounded_knn(*impl_, query, k, std::numeric_limits<double>::max(), out_indices, out_sqdist, out_points);
}

int KnnIndex::knn_within(const Vec3& query, int k, double r, int32_t* out_indices, double* out_sqdist,
                         Vec3* out_points) const {
  if (!(r >= 0)) return 0;
  return bounded_knn(*impl_, query, k, r * r * (1 + 1e-12), out_indices, out_sqdist, out_points);
}

void KnnIndex::knn(const Vec3& query, int k, std::vector<int32_t>& out_indices, std::vector<double>& out_sqdist) const {
  out_indices.resize(std::max(k, 0));
  out_sqdist.resize(std::max(k, 0));
  const int count = knn(query, k, out_indices.data(), out_sqdist.data());
  out_indices.resize(count);
  out_sqdist.resize(count);
}

void KnnIndex::radius(const Vec3& query, double r, std::vector<int32_t>& out_indices) const {
  out_indices.clear();
  if (impl_->points.empty() || !(r >= 0)) return;
  std::vector<std::pair<uint32_t, double>> found;
  impl_->tree->radiusSearch(query.data(), r * r * (1 + 1e-12), found, nanoflann::SearchParams(32, 0, true));
  for (auto& entry : found) entry.first = impl_->to_original(entry.first);
  std::stable_sort(found.begin(), found.end(), [](const auto& a, const auto& b) {
    return a.second < b.second || (a.second == b.second && a.first < b.first);
  });
  out_indices.reserve(found.size());
  for (const auto& [index, sqdist] : found) out_indices.push_back(static_cast<int32_t>(index));
}

std::vector<int32_t> nearest_of_each(const KnnIndex& from, const KnnIndex& to) {
  const std::vector<Vec3>& points = from.points();
  const std::vector<uint32_t>& order = from.spatial_order();
  std::vector<int32_t> nearest(points.size(), 0);
  parallel_for(static_cast<int64_t>(points.size()), [&](int64_t k) {
    const std::size_t i = order.empty() ? static_cast<std::size_t>(k) : order[k];
    double d2 = 0;
    if (to.knn(points[i], 1, &nearest[i], &d2) < 1) nearest[i] = 0;
  });
  return nearest;
}

}  // namespace quadcloud
